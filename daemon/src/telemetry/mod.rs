//! Telemetry off the hot path: counters and latency histograms from the control thread's [`TickRecord`] ring,
//! Prometheus text on `127.0.0.1:9464/metrics`, and the flight recorder (SPEC §5 "Flight recorder", §6).
//!
//! # Threads
//!
//! The control thread pushes one [`TickRecord`] per tick into an `rtrb` ring and never waits: a full ring drops the
//! record and counts it (`LoopCounters::telemetry_dropped`). [`spawn_telemetry`] starts the telemetry thread,
//! which owns a [`Telemetry`], drains the ring, takes extra samples from other threads through a
//! [`TelemetrySender`] (policy latency per chunk, QP solve and Ruckig times), writes flight recordings, forwards the
//! supervisor's transitions ([`TelemetryHandle::take_transitions`], for the run script and the log), and every
//! `publish_interval` puts a fresh [`TelemetrySnapshot`] into a [`SharedSnapshot`]. The [`MetricsServer`]'s one
//! thread reads only that snapshot (a mutex held for the swap of an `Arc`), so a slow scraper never slows
//! ingestion and the control thread never touches either. The telemetry loop runs inside `catch_unwind`: a panic
//! raises [`TelemetryHandle::panicked`] (and `SharedFlags::thread_panicked` when
//! [`TelemetrySettings::raise_on_panic`] is given), which the supervisor turns into a protective stop.
//!
//! # Metrics
//!
//! Counters (`_total`): `hvla_ticks_total`, `hvla_state_ticks_total{state}`, `hvla_projected_ticks_total`,
//! `hvla_projection_failures_total`, `hvla_accel_relaxed_ticks_total`, `hvla_jerk_relaxed_ticks_total`,
//! `hvla_collision_rows_overflow_ticks_total`, `hvla_sanity_rejects_total{arm}`, `hvla_starved_ticks_total`,
//! `hvla_chunks_accepted_total`, `hvla_chunks_rejected_total{reason}`, `hvla_transitions_total{from,to,reason}`,
//! `hvla_flight_recorder_writes_total`, `hvla_flight_recorder_write_errors_total`,
//! `hvla_flight_recorder_deferred_total`, `hvla_flight_recorder_suppressed_total`,
//! `hvla_telemetry_records_dropped_total`, `hvla_telemetry_samples_dropped_total`. Gauge: `hvla_state{state}` (1 for
//! the current state). Histograms (seconds): `hvla_loop_period_seconds` (difference of consecutive tick times; a
//! dropped record shows as a double period), `hvla_tick_compute_seconds`, `hvla_policy_latency_seconds`, `hvla_chunk_age_seconds`,
//! `hvla_qp_solve_seconds`, `hvla_ruckig_update_seconds`. Bucket counts are exact; the snapshot's quantiles are
//! HdrHistogram's (0.1 %).
//!
//! # Flight-recorder format (version 1)
//!
//! A recording holds the last `flight_recorder_s` (SPEC: 2 s) of ticks, written when a [`TickRecord`] has
//! `write_flight_recorder` set (a fault, an e-stop, a thread panic) or on request. It is one file
//! `DIR/flight-<t_fault_ns, 20 digits>-<reason>.jsonl` (`DIR` = `telemetry.flight_recorder_dir`; `-1`, `-2`, …
//! appended if the name exists), UTF-8, one JSON object per line ([JSON Lines](https://jsonlines.org/)). It is
//! written to a temporary `.flight-….tmp-<pid>` name, fsynced and renamed, so it is complete or absent.
//!
//! Line 1, the header ([`FlightRecorderHeader`]):
//!
//! | key | meaning |
//! | --- | --- |
//! | `format` | `"hvla-flight-recorder"` |
//! | `version` | `1`; bumped when a key changes meaning or disappears (keys may be added) |
//! | `reason` | the fault's SPEC §9 reason (`tracking_error`, `estop_button`, …), `supervisor_request` without a transition, or the caller's word |
//! | `t_fault_s` | the fault's tick time on the daemon's clock (`MonoTime`), s |
//! | `ticks` | tick lines that follow |
//! | `capacity_ticks` | the recorder's capacity (flight_recorder_s × tick_hz); `ticks < capacity_ticks` only early in a run |
//! | `t_first_s`, `t_last_s` | the first and last tick's time, s (`null` without ticks) |
//! | `records_dropped` | tick records lost before telemetry so far (non-zero: the window may have gaps) |
//! | `written_unix_s` | wall-clock time of the write, s since the Unix epoch |
//!
//! Lines 2…, one per tick, oldest first ([`FlightRecorderTick`]). Joint arrays have 12 entries, the left arm's
//! J1–J6 then the right's, in firmware coordinates; a non-finite number is `null`.
//!
//! | key | meaning |
//! | --- | --- |
//! | `t_s` | the tick's time, s (daemon clock) |
//! | `state` | the pair's state after the supervisor's step (`Disabled`, `Enabling`, `Holding`, `Running`, `Stopping`, `Parking`, `Faulted`, `EmergencyStopped`) |
//! | `motion` | what was sent: `nothing`, `enable`, `enable_after_reset`, `hold`, `track`, `stop`, `park`, `disable` |
//! | `reference_rad` | the executor's reference r(τ + σ·T_la), Ruckig's target (the last command when there is none), rad |
//! | `q_ref_rad` | Ruckig's output q_r, rad |
//! | `q_cmd_rad`, `qd_cmd_rad_s` | the command sent (unquantized), rad, and its velocity, rad/s |
//! | `q_meas_rad` | measured joints (the last command where feedback is missing), rad |
//! | `gripper_stroke_cmd_m` | commanded gripper strokes `[left, right]`, m |
//! | `sigma` | the chunk clock's rate σ ∈ [0, 1] |
//! | `projected`, `projection_failed` | the projection QP changed the command / failed |
//! | `sanity_rejected` | `[left, right]`: command sanity rejected that arm's command |
//! | `accel_relaxed`, `jerk_relaxed`, `collision_rows_overflow`, `starved` | the tick's other flags |
//! | `first_active_row` | the QP's first active row in words (`joint limit (upper) of left J2`), `null` when not projected |
//! | `switched_to_chunk` | hand-off sequence number of the chunk switched to this tick, or `null` |
//! | `chunk_accepted` | a chunk was accepted this tick |
//! | `chunk_rejection` | a rejected chunk's reason (`stale_chunk`, …) or `null` |
//! | `transition` | `null`, or `{t_s, from, to, arm, reason, action}` (SPEC §9 spellings; `arm` `none` for pair-wide causes, `action` `null` for operator commands) |
//! | `write_flight_recorder` | the supervisor asked for a recording this tick |
//! | `compute_us` | the tick's computation time, µs |
//!
//! Rate limit: after a write, requests within `flight_recorder_min_interval_ns` (1 s) of it are coalesced into one
//! deferred write, made once the interval has passed on the tick clock (its window then still holds the deferred
//! fault) or at shutdown; after `flight_recorder_max_writes` writes further requests are only counted. So a fault
//! that re-requests every tick cannot fill the disk, and a second fault shortly after the first is not lost.
//! [`read_flight_recording`] reads a file back.

mod flight_recorder;
mod histogram;
mod prometheus;
mod server;
mod thread;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use hvla_safety::supervisor::{Reason, State};
use serde::Serialize;

use crate::control::{SharedFlags, TickRecord};

pub use flight_recorder::{
    FLIGHT_RECORDER_FORMAT, FLIGHT_RECORDER_VERSION, FlightRecorder, FlightRecorderHeader, FlightRecorderTick,
    TransitionLine, motion_name, read_flight_recording,
};
pub use histogram::{
    BucketCount, COMPUTE_BOUNDS_NS, HistogramSnapshot, LatencyHistogram, POLICY_LATENCY_BOUNDS_NS, period_bounds_ns,
};
pub use prometheus::{CONTENT_TYPE, escape_label_value};
pub use server::{DEFAULT_METRICS_PORT, MetricsError, MetricsOptions, MetricsServer, MetricsServerStats, metrics_addr};
pub use thread::{SharedSnapshot, TelemetryEnd, TelemetryEvent, TelemetryHandle, TelemetrySender, spawn_telemetry};

/// What the telemetry needs to know, resolved from the config (see [`TelemetrySettings::from_config`]).
#[derive(Clone, Debug)]
pub struct TelemetrySettings {
    /// The nominal tick rate (the loop-period histogram's buckets are around 1/tick_hz), Hz.
    pub tick_hz: u32,
    /// Where flight recordings go.
    pub flight_recorder_dir: PathBuf,
    /// The flight recorder's capacity, ticks (SPEC: 2 s × tick_hz).
    pub flight_recorder_ticks: usize,
    /// Requests within this long after a write are coalesced into one deferred write, ns of tick time.
    pub flight_recorder_min_interval_ns: u64,
    /// Writes per run at most; later requests are counted, not written.
    pub flight_recorder_max_writes: u32,
    /// How long the telemetry thread sleeps when the ring is empty.
    pub poll_interval: Duration,
    /// How often the thread publishes a snapshot for the metrics endpoint and the status line.
    pub publish_interval: Duration,
    /// Extra samples (policy latency, QP, Ruckig) queued at most; more are dropped and counted.
    pub sample_queue: usize,
    /// When given, a panic on the telemetry thread also raises `thread_panicked` here.
    pub raise_on_panic: Option<Arc<SharedFlags>>,
    /// Test hook: panic while ingesting the record with this 1-based index (exercises the `catch_unwind` path).
    #[doc(hidden)]
    pub test_panic_at_record: Option<u64>,
}

impl TelemetrySettings {
    /// SPEC defaults at `tick_hz`, recordings into `flight_recorder_dir`.
    pub fn new(tick_hz: u32, flight_recorder_dir: impl Into<PathBuf>) -> Self {
        TelemetrySettings {
            tick_hz,
            flight_recorder_dir: flight_recorder_dir.into(),
            flight_recorder_ticks: FlightRecorder::capacity_for(2.0, tick_hz),
            flight_recorder_min_interval_ns: 1_000_000_000,
            flight_recorder_max_writes: 200,
            poll_interval: Duration::from_millis(5),
            publish_interval: Duration::from_millis(100),
            sample_queue: 1024,
            raise_on_panic: None,
            test_panic_at_record: None,
        }
    }

    /// From `[telemetry]` and `control.tick_hz`.
    pub fn from_config(telemetry: &crate::config::TelemetryConfig, tick_hz: u32) -> Self {
        TelemetrySettings {
            flight_recorder_ticks: FlightRecorder::capacity_for(telemetry.flight_recorder_s, tick_hz),
            ..TelemetrySettings::new(tick_hz, telemetry.flight_recorder_dir.clone())
        }
    }
}

/// Ticks spent in one state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct StateTicks {
    pub state: State,
    pub ticks: u64,
}

/// Chunks rejected for one reason.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RejectionCount {
    pub reason: String,
    pub chunks: u64,
}

/// Transitions between two states for one reason.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct TransitionCount {
    pub from: State,
    pub to: State,
    pub reason: Reason,
    pub count: u64,
}

/// Everything telemetry knows, as plain data (the status line, the closing summary, the metrics endpoint).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TelemetrySnapshot {
    /// Tick records ingested.
    pub ticks: u64,
    /// The newest record's time, ns, and its state.
    pub last_t_ns: Option<u64>,
    pub state: Option<State>,
    /// Ticks per state, every state in `State::ALL` order.
    pub state_ticks: Vec<StateTicks>,
    pub projected_ticks: u64,
    pub projection_failures: u64,
    pub accel_relaxed_ticks: u64,
    pub jerk_relaxed_ticks: u64,
    pub collision_rows_overflow_ticks: u64,
    /// Command-sanity rejects, left and right.
    pub sanity_rejects: [u64; 2],
    pub starved_ticks: u64,
    pub chunks_accepted: u64,
    /// By reason, sorted by reason.
    pub chunks_rejected: Vec<RejectionCount>,
    /// By (from, to, reason), sorted.
    pub transitions: Vec<TransitionCount>,
    pub flight_recorder_writes: u64,
    pub flight_recorder_write_errors: u64,
    /// Requests folded into a deferred write by the rate limit.
    pub flight_recorder_deferred: u64,
    /// Requests past `flight_recorder_max_writes`.
    pub flight_recorder_suppressed: u64,
    /// A deferred write is waiting for the interval to pass.
    pub flight_recorder_pending: bool,
    /// Recordings written, oldest first.
    pub flight_recordings: Vec<PathBuf>,
    /// The last write error, with its path.
    pub flight_recorder_last_error: Option<String>,
    /// Tick records the control thread dropped (its ring was full), as last reported.
    pub records_dropped: u64,
    /// Extra samples dropped (the sample queue was full).
    pub samples_dropped: u64,
    pub loop_period: HistogramSnapshot,
    pub tick_compute: HistogramSnapshot,
    pub policy_latency: HistogramSnapshot,
    /// Age of the executed chunk's observation at each tick that executes one (t − t_obs).
    pub chunk_age: HistogramSnapshot,
    pub qp_solve: HistogramSnapshot,
    pub ruckig_update: HistogramSnapshot,
}

impl TelemetrySnapshot {
    /// Ticks spent in `state`.
    pub fn ticks_in(&self, state: State) -> u64 {
        self.state_ticks.iter().find(|s| s.state == state).map_or(0, |s| s.ticks)
    }

    /// Chunks rejected for `reason`.
    pub fn chunks_rejected_for(&self, reason: &str) -> u64 {
        self.chunks_rejected.iter().find(|r| r.reason == reason).map_or(0, |r| r.chunks)
    }

    /// All rejected chunks.
    pub fn chunks_rejected_total(&self) -> u64 {
        self.chunks_rejected.iter().map(|r| r.chunks).sum()
    }

    /// Transitions `from` → `to` for `reason`.
    pub fn transitions_of(&self, from: State, to: State, reason: Reason) -> u64 {
        self.transitions.iter().find(|t| t.from == from && t.to == to && t.reason == reason).map_or(0, |t| t.count)
    }

    /// The Prometheus text exposition (format 0.0.4) of this snapshot.
    pub fn prometheus_text(&self) -> String {
        prometheus::render(self)
    }
}

/// A flight recording asked for and not yet written (the rate limit deferred it).
#[derive(Clone, Debug)]
struct PendingRecording {
    reason: String,
    t_fault_ns: u64,
}

/// Telemetry's state: counters, histograms and the flight recorder. Owned by one thread ([`spawn_telemetry`]),
/// or driven by hand in tests and simulations.
#[derive(Debug)]
pub struct Telemetry {
    settings: TelemetrySettings,
    ticks: u64,
    last_t_ns: Option<u64>,
    state: Option<State>,
    state_ticks: [u64; State::ALL.len()],
    projected_ticks: u64,
    projection_failures: u64,
    accel_relaxed_ticks: u64,
    jerk_relaxed_ticks: u64,
    collision_rows_overflow_ticks: u64,
    sanity_rejects: [u64; 2],
    starved_ticks: u64,
    chunks_accepted: u64,
    chunks_rejected: BTreeMap<&'static str, u64>,
    transitions: BTreeMap<(State, State, Reason), u64>,
    records_dropped: u64,
    samples_dropped: u64,
    loop_period: LatencyHistogram,
    tick_compute: LatencyHistogram,
    policy_latency: LatencyHistogram,
    chunk_age: LatencyHistogram,
    qp_solve: LatencyHistogram,
    ruckig_update: LatencyHistogram,
    recorder: FlightRecorder,
    recorder_writes: u64,
    recorder_write_errors: u64,
    recorder_deferred: u64,
    recorder_suppressed: u64,
    recorder_last_attempt_ns: Option<u64>,
    recorder_pending: Option<PendingRecording>,
    recordings: Vec<PathBuf>,
    recorder_last_error: Option<String>,
}

/// The reason a recording gets when the record that asks for it has no transition.
const SUPERVISOR_REQUEST: &str = "supervisor_request";

fn state_index(state: State) -> usize {
    // `State::ALL` is in declaration order, so the discriminant is the index.
    state as usize
}

impl Telemetry {
    /// Empty counters and histograms, an empty flight recorder of `settings.flight_recorder_ticks`.
    pub fn new(settings: TelemetrySettings) -> Self {
        let nominal_ns = 1_000_000_000 / u64::from(settings.tick_hz.max(1));
        Telemetry {
            ticks: 0,
            last_t_ns: None,
            state: None,
            state_ticks: [0; State::ALL.len()],
            projected_ticks: 0,
            projection_failures: 0,
            accel_relaxed_ticks: 0,
            jerk_relaxed_ticks: 0,
            collision_rows_overflow_ticks: 0,
            sanity_rejects: [0; 2],
            starved_ticks: 0,
            chunks_accepted: 0,
            chunks_rejected: BTreeMap::new(),
            transitions: BTreeMap::new(),
            records_dropped: 0,
            samples_dropped: 0,
            loop_period: LatencyHistogram::new(&period_bounds_ns(nominal_ns)),
            tick_compute: LatencyHistogram::new(COMPUTE_BOUNDS_NS),
            policy_latency: LatencyHistogram::new(POLICY_LATENCY_BOUNDS_NS),
            // The same 10 ms … 5 s range: a chunk of 16 steps at 30 Hz is ~0.53 s long, plus the latency.
            chunk_age: LatencyHistogram::new(POLICY_LATENCY_BOUNDS_NS),
            qp_solve: LatencyHistogram::new(COMPUTE_BOUNDS_NS),
            ruckig_update: LatencyHistogram::new(COMPUTE_BOUNDS_NS),
            recorder: FlightRecorder::new(settings.flight_recorder_ticks),
            recorder_writes: 0,
            recorder_write_errors: 0,
            recorder_deferred: 0,
            recorder_suppressed: 0,
            recorder_last_attempt_ns: None,
            recorder_pending: None,
            recordings: Vec::new(),
            recorder_last_error: None,
            settings,
        }
    }

    /// The settings in use.
    pub fn settings(&self) -> &TelemetrySettings {
        &self.settings
    }

    /// One tick: counters, histograms, the flight recorder (written now if the record asks for it and the rate
    /// limit allows, or a deferred write whose interval has passed).
    pub fn ingest(&mut self, rec: &TickRecord) {
        self.ticks += 1;
        if self.settings.test_panic_at_record == Some(self.ticks) {
            panic!("telemetry test hook: panic while ingesting record {}", self.ticks);
        }
        if let Some(prev) = self.last_t_ns
            && rec.t_ns > prev
        {
            self.loop_period.record_ns(rec.t_ns - prev);
        }
        self.last_t_ns = Some(rec.t_ns);
        self.state = Some(rec.state);
        self.state_ticks[state_index(rec.state)] += 1;
        self.tick_compute.record_ns(rec.compute_ns);
        if let Some(t_obs_ns) = rec.chunk_t_obs_ns {
            self.chunk_age.record_ns(rec.t_ns.saturating_sub(t_obs_ns));
        }
        let f = &rec.flags;
        self.projected_ticks += u64::from(f.projected);
        self.projection_failures += u64::from(f.projection_failed);
        self.accel_relaxed_ticks += u64::from(f.accel_relaxed);
        self.jerk_relaxed_ticks += u64::from(f.jerk_relaxed);
        self.collision_rows_overflow_ticks += u64::from(f.collision_rows_overflow);
        for arm in 0..2 {
            self.sanity_rejects[arm] += u64::from(f.sanity_rejected[arm]);
        }
        self.starved_ticks += u64::from(f.starved);
        self.chunks_accepted += u64::from(f.chunk_accepted);
        if f.chunk_rejected || rec.chunk_rejection.is_some() {
            *self.chunks_rejected.entry(rec.chunk_rejection.unwrap_or("unknown")).or_insert(0) += 1;
        }
        if let Some(t) = rec.transition {
            *self.transitions.entry((t.from, t.to, t.reason)).or_insert(0) += 1;
        }

        // The fault's own tick is in the window: push before writing.
        self.recorder.push(rec);
        if rec.write_flight_recorder {
            let reason = rec.transition.map_or(SUPERVISOR_REQUEST, |t| t.reason.as_str());
            self.request_recording_at(reason, rec.t_ns);
        }
        self.write_due_recording(rec.t_ns);
    }

    /// One policy latency (trigger → hand-off, IK included), ns.
    pub fn observe_policy_latency_ns(&mut self, latency_ns: u64) {
        self.policy_latency.record_ns(latency_ns);
    }

    /// One projection QP solve, ns.
    pub fn observe_qp_solve_ns(&mut self, solve_ns: u64) {
        self.qp_solve.record_ns(solve_ns);
    }

    /// One Ruckig update (both arms), ns.
    pub fn observe_ruckig_ns(&mut self, update_ns: u64) {
        self.ruckig_update.record_ns(update_ns);
    }

    /// The control thread's count of dropped tick records so far (`LoopCounters::telemetry_dropped`). A counter
    /// never goes back: a smaller value than one seen is ignored.
    pub fn set_records_dropped(&mut self, total: u64) {
        self.records_dropped = self.records_dropped.max(total);
    }

    /// Adds to the count of extra samples that never arrived (the sample queue was full).
    pub fn add_samples_dropped(&mut self, n: u64) {
        self.samples_dropped += n;
    }

    /// Asks for a flight recording now (`reason` goes into the header and the file name), with the fault at the
    /// newest tick; subject to the same rate limit as the supervisor's requests.
    pub fn request_flight_recording(&mut self, reason: &str) {
        let t = self.last_t_ns.unwrap_or(0);
        self.request_recording_at(reason, t);
    }

    /// Writes a deferred recording now, whatever the rate limit (at shutdown, so it is not lost).
    pub fn flush(&mut self) {
        if let Some(p) = self.recorder_pending.take() {
            let t = self.last_t_ns.unwrap_or(p.t_fault_ns);
            self.write_recording(&p, t);
        }
    }

    /// The flight recorder's window.
    pub fn flight_recorder(&self) -> &FlightRecorder {
        &self.recorder
    }

    /// Everything as plain data.
    pub fn snapshot(&self) -> TelemetrySnapshot {
        TelemetrySnapshot {
            ticks: self.ticks,
            last_t_ns: self.last_t_ns,
            state: self.state,
            state_ticks: State::ALL
                .iter()
                .map(|&state| StateTicks { state, ticks: self.state_ticks[state_index(state)] })
                .collect(),
            projected_ticks: self.projected_ticks,
            projection_failures: self.projection_failures,
            accel_relaxed_ticks: self.accel_relaxed_ticks,
            jerk_relaxed_ticks: self.jerk_relaxed_ticks,
            collision_rows_overflow_ticks: self.collision_rows_overflow_ticks,
            sanity_rejects: self.sanity_rejects,
            starved_ticks: self.starved_ticks,
            chunks_accepted: self.chunks_accepted,
            chunks_rejected: self
                .chunks_rejected
                .iter()
                .map(|(&reason, &chunks)| RejectionCount { reason: reason.to_owned(), chunks })
                .collect(),
            transitions: self
                .transitions
                .iter()
                .map(|(&(from, to, reason), &count)| TransitionCount { from, to, reason, count })
                .collect(),
            flight_recorder_writes: self.recorder_writes,
            flight_recorder_write_errors: self.recorder_write_errors,
            flight_recorder_deferred: self.recorder_deferred,
            flight_recorder_suppressed: self.recorder_suppressed,
            flight_recorder_pending: self.recorder_pending.is_some(),
            flight_recordings: self.recordings.clone(),
            flight_recorder_last_error: self.recorder_last_error.clone(),
            records_dropped: self.records_dropped,
            samples_dropped: self.samples_dropped,
            loop_period: self.loop_period.snapshot(),
            tick_compute: self.tick_compute.snapshot(),
            policy_latency: self.policy_latency.snapshot(),
            chunk_age: self.chunk_age.snapshot(),
            qp_solve: self.qp_solve.snapshot(),
            ruckig_update: self.ruckig_update.snapshot(),
        }
    }

    /// The Prometheus text exposition (format 0.0.4).
    pub fn prometheus_text(&self) -> String {
        self.snapshot().prometheus_text()
    }

    fn attempts(&self) -> u64 {
        self.recorder_writes + self.recorder_write_errors
    }

    fn request_recording_at(&mut self, reason: &str, t_fault_ns: u64) {
        if self.attempts() >= u64::from(self.settings.flight_recorder_max_writes) {
            self.recorder_suppressed += 1;
            return;
        }
        let due = self
            .recorder_last_attempt_ns
            .is_none_or(|last| t_fault_ns.saturating_sub(last) >= self.settings.flight_recorder_min_interval_ns);
        if due && self.recorder_pending.is_none() {
            self.write_recording(&PendingRecording { reason: reason.to_owned(), t_fault_ns }, t_fault_ns);
        } else {
            // Coalesce: one deferred write carries the first deferred reason; its window covers the later ones.
            self.recorder_deferred += 1;
            if self.recorder_pending.is_none() {
                self.recorder_pending = Some(PendingRecording { reason: reason.to_owned(), t_fault_ns });
            }
        }
    }

    fn write_due_recording(&mut self, now_ns: u64) {
        let due = self
            .recorder_last_attempt_ns
            .is_none_or(|last| now_ns.saturating_sub(last) >= self.settings.flight_recorder_min_interval_ns);
        if due && let Some(p) = self.recorder_pending.take() {
            self.write_recording(&p, now_ns);
        }
    }

    fn write_recording(&mut self, p: &PendingRecording, now_ns: u64) {
        self.recorder_last_attempt_ns = Some(now_ns);
        let dir: &Path = &self.settings.flight_recorder_dir;
        match self.recorder.write_fault(dir, &p.reason, p.t_fault_ns, self.records_dropped) {
            Ok(path) => {
                self.recorder_writes += 1;
                self.recordings.push(path);
            }
            Err(e) => {
                self.recorder_write_errors += 1;
                self.recorder_last_error = Some(e.to_string());
            }
        }
    }
}
