//! The policy runner thread: on the executor's trigger it takes the latest observation, asks the backend (on a worker thread, with a timeout), validates the reply, has it prepared into joint waypoints and hands them to the control thread lock-free.
//!
//! Failure handling, each reported as a [`RunnerEvent`] with a named reason and counted in
//! [`RunnerStats`], none of which stops the runner:
//! - a backend call that **panics** is caught on the worker (`catch_unwind`) → `backend_panic`;
//! - one that **hangs** past [`RunnerConfig::backend_timeout`] → `backend_timeout`; while it is
//!   still stuck every further trigger is answered at once with `backend_hung` (a thread cannot be
//!   killed in Rust, so the worker is left to finish; its late reply is discarded and counted);
//! - **garbage** (NaN, wrong shape, wrong obs_id or rate, steps over the limits) → `chunk_invalid`;
//! - the preparer's rejections keep their reasons (`ik_unreachable`, `ik_branch_jump`, …); a
//!   preparer panic is caught → `preparer_panic`;
//! - no third-person frame → `camera_lost` (the daemon turns it into a protective stop).
//!
//! The control thread touches only [`InferenceTrigger`] and [`ChunkConsumer`], both lock-free and
//! allocation-free. Latency is measured from trigger to hand-off (IK included); p50/p95 over the
//! last [`RunnerConfig::latency_window`] successful queries, the first
//! [`RunnerConfig::cold_start_queries`] excluded.

use core::fmt;
use std::any::Any;
use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;

use crate::Arm;
use crate::chunk::{BackendError, PolicyBackend, RawChunk};
use crate::frames::{ObservationError, ObservationSource};
use crate::handoff::{ChunkConsumer, ChunkPublisher, PreparedChunk, chunk_handoff};
use crate::latency::LatencyTracker;
use crate::observation::Observation;
use crate::prepare::{
    ChunkInvalid, ChunkPreparer, PrepareRejection, PrepareRequest, ValidationLimits, chunk_targets, first_non_finite,
    validate_chunk,
};

/// The daemon's one monotonic clock (ns). The daemon implements it with its `MonoTime`.
pub trait MonoClock: Send + Sync {
    fn now_ns(&self) -> u64;
}

/// A [`MonoClock`] from [`Instant`], counting from its creation (tests, tools).
#[derive(Clone, Copy, Debug)]
pub struct InstantClock {
    origin: Instant,
}

impl InstantClock {
    pub fn new() -> Self {
        InstantClock { origin: Instant::now() }
    }
}

impl Default for InstantClock {
    fn default() -> Self {
        Self::new()
    }
}

impl MonoClock for InstantClock {
    fn now_ns(&self) -> u64 {
        u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }
}

/// Runner settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunnerConfig {
    /// Chunk validation (rate from the contract, step limits).
    pub limits: ValidationLimits,
    /// `cam_T_base` per arm `[left, right]`, to put pose targets in each base frame.
    pub cam_T_base: [Isometry3<f64>; 2],
    /// A backend call longer than this is reported as `backend_timeout`.
    pub backend_timeout: Duration,
    /// Successful queries in the latency window (SPEC: 50).
    pub latency_window: usize,
    /// First successful queries left out of the latency window.
    pub cold_start_queries: usize,
    /// Events queued for the telemetry side before new ones are dropped (and counted).
    pub event_capacity: usize,
    /// How long the idle runner sleeps between looks at the stop flag (a trigger wakes it at once).
    pub idle_poll: Duration,
}

impl RunnerConfig {
    /// Defaults: 5 s backend timeout (the embedded heads on CPU take seconds), 50-query window,
    /// 1 cold-start query, 256 events.
    pub fn new(limits: ValidationLimits, cam_T_base: [Isometry3<f64>; 2]) -> Self {
        RunnerConfig {
            limits,
            cam_T_base,
            backend_timeout: Duration::from_secs(5),
            latency_window: 50,
            cold_start_queries: 1,
            event_capacity: 256,
            idle_poll: Duration::from_millis(20),
        }
    }
}

/// Why a trigger produced no chunk.
#[derive(Clone, Debug, PartialEq)]
pub enum RunnerError {
    /// No observation (`camera_lost`, `state_unavailable`, …: the inner reason).
    Observation(ObservationError),
    ObservationPanicked {
        message: String,
    },
    BackendFailed {
        backend: String,
        error: BackendError,
    },
    BackendPanicked {
        backend: String,
        message: String,
    },
    BackendTimeout {
        backend: String,
        obs_id: u64,
        timeout_ns: u64,
    },
    /// A previous call is still running; this trigger was not sent to the backend.
    BackendHung {
        backend: String,
        obs_id: u64,
        stuck_for_ns: u64,
    },
    /// The backend worker thread is gone (it cannot be restarted without a new runner).
    BackendGone {
        backend: String,
    },
    ChunkInvalid(ChunkInvalid),
    Rejected(PrepareRejection),
    PreparerPanicked {
        message: String,
    },
    /// The preparer returned a non-finite waypoint.
    PreparerInvalid {
        arm: Arm,
        step: usize,
        joint: usize,
    },
}

impl RunnerError {
    /// The reason named in events, counters and scenario reports.
    pub fn reason(&self) -> &'static str {
        match self {
            RunnerError::Observation(e) => e.reason(),
            RunnerError::ObservationPanicked { .. } => "observation_panic",
            RunnerError::BackendFailed { error, .. } => error.reason(),
            RunnerError::BackendPanicked { .. } => "backend_panic",
            RunnerError::BackendTimeout { .. } => "backend_timeout",
            RunnerError::BackendHung { .. } => "backend_hung",
            RunnerError::BackendGone { .. } => "backend_gone",
            RunnerError::ChunkInvalid(_) => "chunk_invalid",
            RunnerError::Rejected(r) => r.reason(),
            RunnerError::PreparerPanicked { .. } => "preparer_panic",
            RunnerError::PreparerInvalid { .. } => "chunk_invalid",
        }
    }
}

impl fmt::Display for RunnerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RunnerError::Observation(e) => write!(f, "no observation: {e}"),
            RunnerError::ObservationPanicked { message } => {
                write!(f, "building the observation panicked ({message}); this is a bug, please report it")
            }
            RunnerError::BackendFailed { error, .. } => write!(f, "policy backend failed: {error}"),
            RunnerError::BackendPanicked { backend, message } => write!(
                f,
                "policy backend `{backend}` panicked ({message}); the runner goes on, but a backend that panics \
                 repeatedly should be restarted (policy.isolation = \"process\" contains crashes)"
            ),
            RunnerError::BackendTimeout { backend, obs_id, timeout_ns } => write!(
                f,
                "policy backend `{backend}` did not answer obs {obs_id} within {:.3} s; check the policy server \
                 or GPU, or raise the backend timeout",
                *timeout_ns as f64 / 1e9
            ),
            RunnerError::BackendHung { backend, obs_id, stuck_for_ns } => write!(
                f,
                "policy backend `{backend}` is still busy with obs {obs_id} ({:.3} s); this request was not sent",
                *stuck_for_ns as f64 / 1e9
            ),
            RunnerError::BackendGone { backend } => {
                write!(f, "policy backend `{backend}`'s worker thread is gone; restart the policy")
            }
            RunnerError::ChunkInvalid(e) => write!(f, "chunk rejected: {e}"),
            RunnerError::Rejected(r) => write!(f, "chunk rejected by preparation: {r}"),
            RunnerError::PreparerPanicked { message } => {
                write!(f, "chunk preparation (IK) panicked ({message}); this is a bug, please report it")
            }
            RunnerError::PreparerInvalid { arm, step, joint } => write!(
                f,
                "chunk preparation returned a non-finite joint {joint} for the {arm} arm at step {step}; this is a \
                 bug in the preparer"
            ),
        }
    }
}

impl std::error::Error for RunnerError {}

/// A successful hand-off.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Handoff {
    pub seq: u64,
    pub obs_id: u64,
    /// Trigger → hand-off (ns).
    pub latency_ns: u64,
    pub wrist_mask: [bool; 2],
}

/// What one trigger produced.
#[derive(Clone, Debug, PartialEq)]
pub struct RunnerEvent {
    /// When the runner finished with this trigger (ns).
    pub t_ns: u64,
    pub t_trigger_ns: u64,
    pub outcome: Result<Handoff, RunnerError>,
}

/// Counters and latency figures, for telemetry (not the control thread).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunnerStats {
    /// Triggers the runner acted on.
    pub triggers_served: u64,
    /// Triggers that arrived while one was being served and were merged into the next.
    pub triggers_coalesced: u64,
    pub chunks_handed_off: u64,
    /// Failures by reason.
    pub errors: BTreeMap<&'static str, u64>,
    /// Replies from a timed-out call that arrived later and were discarded.
    pub late_replies: u64,
    pub latency_p50_ns: Option<u64>,
    pub latency_p95_ns: Option<u64>,
    pub latency_samples: usize,
    pub near_gimbal_chunks: u64,
    pub near_singular_chunks: u64,
    /// Observations with a wrist camera masked out, `[left, right]`.
    pub wrist_masked_observations: [u64; 2],
    pub events_dropped: u64,
}

impl RunnerStats {
    /// Failures counted under `reason`.
    pub fn errors_of(&self, reason: &str) -> u64 {
        self.errors.get(reason).copied().unwrap_or(0)
    }
}

const NO_LATENCY: u64 = u64::MAX;

#[derive(Debug)]
struct Shared {
    requested_seq: AtomicU64,
    t_trigger_ns: AtomicU64,
    latency_p95_ns: AtomicU64,
    busy: AtomicBool,
    stop: AtomicBool,
}

/// The executor's handle to request an inference.
///
/// **Real-time contract:** every method only touches atomics; [`InferenceTrigger::request`] also
/// unparks the runner thread (on Linux one futex wake, no lock, no allocation). Safe to call from
/// the 200 Hz thread (proved allocation-free by `tests/no_alloc.rs`).
#[derive(Clone, Debug)]
pub struct InferenceTrigger {
    shared: Arc<Shared>,
    runner: Thread,
}

impl InferenceTrigger {
    /// Requests an inference, stamped `t_trigger_ns` (the daemon clock). Requests made while one is
    /// being served are merged: the runner serves the newest once it is free.
    pub fn request(&self, t_trigger_ns: u64) {
        self.shared.t_trigger_ns.store(t_trigger_ns, Ordering::Relaxed);
        self.shared.requested_seq.fetch_add(1, Ordering::Release);
        self.runner.unpark();
    }

    /// p95 latency over the window, cold start excluded (`None` before the first counted query).
    pub fn latency_p95_ns(&self) -> Option<u64> {
        match self.shared.latency_p95_ns.load(Ordering::Relaxed) {
            NO_LATENCY => None,
            v => Some(v),
        }
    }

    /// Whether the runner is serving a trigger right now.
    pub fn busy(&self) -> bool {
        self.shared.busy.load(Ordering::Relaxed)
    }
}

/// The non-real-time side's handle: stats, events, shutdown.
#[derive(Debug)]
pub struct RunnerHandle {
    shared: Arc<Shared>,
    stats: Arc<Mutex<RunnerStats>>,
    events: Receiver<RunnerEvent>,
    thread: Option<JoinHandle<()>>,
}

impl RunnerHandle {
    /// A copy of the counters.
    pub fn stats(&self) -> RunnerStats {
        self.stats.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    /// Events, one per served trigger (bounded; overflow counted in `events_dropped`).
    pub fn events(&self) -> &Receiver<RunnerEvent> {
        &self.events
    }

    /// Stops the runner and waits for its thread (at most about one backend timeout). A backend
    /// call that is still hung is left to finish on its own worker thread, which then exits.
    pub fn shutdown(mut self) -> RunnerStats {
        self.stop_and_join();
        self.stats()
    }

    fn stop_and_join(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(thread) = self.thread.take() {
            thread.thread().unpark();
            // A panic in the runner loop itself was already reported through its events; nothing
            // more to do with it here.
            let _ = thread.join();
        }
    }
}

impl Drop for RunnerHandle {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

/// What [`spawn_runner`] hands back: keep `handle` on a non-real-time thread, give `trigger` and
/// `consumer` to the control thread.
#[derive(Debug)]
pub struct RunnerParts {
    pub handle: RunnerHandle,
    pub trigger: InferenceTrigger,
    pub consumer: ChunkConsumer,
}

enum WorkerFailure {
    Backend(BackendError),
    Panicked(String),
}

struct WorkerReply {
    obs_id: u64,
    result: Result<RawChunk, WorkerFailure>,
}

#[derive(Clone, Copy)]
struct Pending {
    obs_id: u64,
    since_ns: u64,
}

struct Runner {
    config: RunnerConfig,
    backend_name: String,
    requests: SyncSender<Arc<Observation>>,
    replies: Receiver<WorkerReply>,
    pending: Option<Pending>,
    source: Box<dyn ObservationSource>,
    preparer: Box<dyn ChunkPreparer>,
    publisher: ChunkPublisher,
    clock: Arc<dyn MonoClock>,
    latency: LatencyTracker,
    shared: Arc<Shared>,
    stats: Arc<Mutex<RunnerStats>>,
    events: SyncSender<RunnerEvent>,
}

fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "non-string panic payload".to_string()
    }
}

/// Starts the runner thread and its backend worker thread.
pub fn spawn_runner(
    config: RunnerConfig,
    backend: Box<dyn PolicyBackend>,
    preparer: Box<dyn ChunkPreparer>,
    source: Box<dyn ObservationSource>,
    clock: Arc<dyn MonoClock>,
) -> std::io::Result<RunnerParts> {
    let backend_name = backend.name().to_string();
    // One request in flight at a time, so a 1-slot request queue never fills while the worker is idle.
    let (request_tx, request_rx) = mpsc::sync_channel::<Arc<Observation>>(1);
    let (reply_tx, reply_rx) = mpsc::channel::<WorkerReply>();
    let mut backend = backend;
    thread::Builder::new().name(format!("policy-{backend_name}")).spawn(move || {
        for observation in request_rx {
            let result = match catch_unwind(AssertUnwindSafe(|| backend.infer(&observation))) {
                Ok(Ok(raw)) => Ok(raw),
                Ok(Err(e)) => Err(WorkerFailure::Backend(e)),
                Err(payload) => Err(WorkerFailure::Panicked(panic_message(payload.as_ref()))),
            };
            if reply_tx.send(WorkerReply { obs_id: observation.obs_id, result }).is_err() {
                break; // the runner is gone
            }
        }
    })?;

    let shared = Arc::new(Shared {
        requested_seq: AtomicU64::new(0),
        t_trigger_ns: AtomicU64::new(0),
        latency_p95_ns: AtomicU64::new(NO_LATENCY),
        busy: AtomicBool::new(false),
        stop: AtomicBool::new(false),
    });
    let stats = Arc::new(Mutex::new(RunnerStats::default()));
    let (event_tx, event_rx) = mpsc::sync_channel(config.event_capacity.max(1));
    let (publisher, consumer) = chunk_handoff();
    let runner = Runner {
        config,
        backend_name,
        requests: request_tx,
        replies: reply_rx,
        pending: None,
        source,
        preparer,
        publisher,
        clock,
        latency: LatencyTracker::new(config.latency_window, config.cold_start_queries),
        shared: Arc::clone(&shared),
        stats: Arc::clone(&stats),
        events: event_tx,
    };
    let thread = thread::Builder::new().name("policy-runner".to_string()).spawn(move || runner.run())?;
    let trigger = InferenceTrigger { shared: Arc::clone(&shared), runner: thread.thread().clone() };
    Ok(RunnerParts {
        handle: RunnerHandle { shared, stats, events: event_rx, thread: Some(thread) },
        trigger,
        consumer,
    })
}

impl Runner {
    fn run(mut self) {
        let mut served_seq = 0u64;
        while !self.shared.stop.load(Ordering::Acquire) {
            let seq = self.shared.requested_seq.load(Ordering::Acquire);
            if seq == served_seq {
                thread::park_timeout(self.config.idle_poll);
                continue;
            }
            let coalesced = seq - served_seq - 1;
            served_seq = seq;
            let t_trigger_ns = self.shared.t_trigger_ns.load(Ordering::Relaxed);
            self.shared.busy.store(true, Ordering::Relaxed);
            let outcome = self.serve(t_trigger_ns);
            self.shared.busy.store(false, Ordering::Relaxed);
            self.finish(t_trigger_ns, coalesced, outcome);
        }
    }

    fn finish(&mut self, t_trigger_ns: u64, coalesced: u64, outcome: Result<Handoff, RunnerError>) {
        let dropped = {
            let event = RunnerEvent { t_ns: self.clock.now_ns(), t_trigger_ns, outcome: outcome.clone() };
            matches!(self.events.try_send(event), Err(TrySendError::Full(_)))
        };
        let mut stats = self.stats.lock().unwrap_or_else(PoisonError::into_inner);
        stats.triggers_served += 1;
        stats.triggers_coalesced += coalesced;
        if dropped {
            stats.events_dropped += 1;
        }
        match &outcome {
            Ok(_) => stats.chunks_handed_off += 1,
            Err(e) => *stats.errors.entry(e.reason()).or_insert(0) += 1,
        }
        stats.latency_p50_ns = self.latency.p50_ns();
        stats.latency_p95_ns = self.latency.p95_ns();
        stats.latency_samples = self.latency.len();
    }

    fn gone(&self) -> RunnerError {
        RunnerError::BackendGone { backend: self.backend_name.clone() }
    }

    fn bump(&self, f: impl FnOnce(&mut RunnerStats)) {
        f(&mut self.stats.lock().unwrap_or_else(PoisonError::into_inner));
    }

    /// Takes the late reply of a timed-out call if it has arrived; `Err` while it is still running.
    fn settle_pending(&mut self) -> Result<(), RunnerError> {
        let Some(Pending { obs_id, since_ns }) = self.pending else {
            return Ok(());
        };
        loop {
            match self.replies.try_recv() {
                Ok(reply) => {
                    self.bump(|s| s.late_replies += 1);
                    if reply.obs_id == obs_id {
                        self.pending = None;
                        return Ok(());
                    }
                }
                Err(TryRecvError::Empty) => {
                    return Err(RunnerError::BackendHung {
                        backend: self.backend_name.clone(),
                        obs_id,
                        stuck_for_ns: self.clock.now_ns().saturating_sub(since_ns),
                    });
                }
                Err(TryRecvError::Disconnected) => return Err(self.gone()),
            }
        }
    }

    fn serve(&mut self, t_trigger_ns: u64) -> Result<Handoff, RunnerError> {
        self.settle_pending()?;

        let now_ns = self.clock.now_ns();
        let observation = match catch_unwind(AssertUnwindSafe(|| self.source.observe(now_ns))) {
            Ok(Ok(o)) => Arc::new(o),
            Ok(Err(e)) => return Err(RunnerError::Observation(e)),
            Err(p) => return Err(RunnerError::ObservationPanicked { message: panic_message(p.as_ref()) }),
        };
        let mask = observation.wrist_mask;
        if !mask[0] || !mask[1] {
            self.bump(|s| {
                for (count, &present) in s.wrist_masked_observations.iter_mut().zip(mask.iter()) {
                    *count += u64::from(!present);
                }
            });
        }

        match self.requests.try_send(Arc::clone(&observation)) {
            Ok(()) => {}
            // Full cannot happen (no request is outstanding here); treat it like a stuck worker.
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => return Err(self.gone()),
        }
        let sent_ns = self.clock.now_ns();
        let reply = match self.replies.recv_timeout(self.config.backend_timeout) {
            Ok(reply) => reply,
            Err(RecvTimeoutError::Timeout) => {
                self.pending = Some(Pending { obs_id: observation.obs_id, since_ns: sent_ns });
                return Err(RunnerError::BackendTimeout {
                    backend: self.backend_name.clone(),
                    obs_id: observation.obs_id,
                    timeout_ns: u64::try_from(self.config.backend_timeout.as_nanos()).unwrap_or(u64::MAX),
                });
            }
            Err(RecvTimeoutError::Disconnected) => return Err(self.gone()),
        };
        let raw = match reply.result {
            Ok(raw) => raw,
            Err(WorkerFailure::Backend(error)) => {
                return Err(RunnerError::BackendFailed { backend: self.backend_name.clone(), error });
            }
            Err(WorkerFailure::Panicked(message)) => {
                return Err(RunnerError::BackendPanicked { backend: self.backend_name.clone(), message });
            }
        };

        let preparation = PreparationStep {
            limits: &self.config.limits,
            cam_T_base: &self.config.cam_T_base,
            preparer: &mut *self.preparer,
            latency: &mut self.latency,
            clock: &*self.clock,
        };
        let (prepared, near_gimbal) = preparation.run(&raw, &observation, t_trigger_ns)?;
        let latency_ns = prepared.t_handoff_ns.saturating_sub(t_trigger_ns);
        self.shared.latency_p95_ns.store(prepared.latency_p95_ns.unwrap_or(NO_LATENCY), Ordering::Relaxed);
        let waypoints_near_singular = prepared.near_singular;
        let seq = self.publisher.publish(&prepared);
        self.bump(|s| {
            s.near_gimbal_chunks += u64::from(near_gimbal);
            s.near_singular_chunks += u64::from(waypoints_near_singular.iter().any(|&b| b));
        });
        Ok(Handoff { seq, obs_id: prepared.obs_id, latency_ns, wrist_mask: mask })
    }
}

/// A backend's reply → a chunk ready for the control thread: validation, targets, preparation (IK), the
/// non-finite check, the latency sample. The runner thread runs it after every reply; `hvla scenario` runs the
/// same step in simulated time, so a scripted chunk meets exactly the checks a model's does.
pub struct PreparationStep<'a> {
    pub limits: &'a ValidationLimits,
    pub cam_T_base: &'a [Isometry3<f64>; 2],
    pub preparer: &'a mut dyn ChunkPreparer,
    pub latency: &'a mut LatencyTracker,
    pub clock: &'a dyn MonoClock,
}

impl fmt::Debug for PreparationStep<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PreparationStep").field("limits", self.limits).finish_non_exhaustive()
    }
}

impl PreparationStep<'_> {
    /// The prepared chunk (its `seq` still 0: the publisher assigns it) and whether an anchor was near gimbal lock.
    pub fn run(
        self,
        raw: &RawChunk,
        observation: &Observation,
        t_trigger_ns: u64,
    ) -> Result<(PreparedChunk, bool), RunnerError> {
        let validated = validate_chunk(raw, observation, self.limits).map_err(RunnerError::ChunkInvalid)?;
        let chunk = validated.chunk;
        let targets = chunk_targets(&chunk, self.cam_T_base);
        let request = PrepareRequest { chunk: &chunk, observation, targets: &targets };
        let preparer = self.preparer;
        let waypoints = match catch_unwind(AssertUnwindSafe(|| preparer.prepare(&request))) {
            Ok(Ok(w)) => w,
            Ok(Err(rejection)) => return Err(RunnerError::Rejected(rejection)),
            Err(p) => return Err(RunnerError::PreparerPanicked { message: panic_message(p.as_ref()) }),
        };
        if let Some((arm, step, joint)) = first_non_finite(&waypoints) {
            return Err(RunnerError::PreparerInvalid { arm, step, joint });
        }
        let t_handoff_ns = self.clock.now_ns();
        self.latency.record(t_handoff_ns.saturating_sub(t_trigger_ns));
        let prepared = PreparedChunk {
            seq: 0,
            obs_id: chunk.obs_id,
            t_obs_ns: chunk.t_obs_ns,
            action_hz: chunk.action_hz,
            t_trigger_ns,
            t_handoff_ns,
            joints_at_obs: chunk.joints_at_obs,
            q_rad: waypoints.q_rad,
            gripper: *targets.gripper(),
            anchor_u: chunk.anchor_u,
            key_action: chunk.key_action,
            latency_p95_ns: self.latency.p95_ns(),
            near_singular: waypoints.near_singular,
            near_gimbal: validated.near_gimbal,
        };
        Ok((prepared, validated.near_gimbal))
    }
}
