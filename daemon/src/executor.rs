//! The chunk executor: turns prepared joint chunks into the joint reference r(t) the control thread follows (SPEC section 5 "Executor", "Chunk clock").
//!
//! Pure logic in simulated time: every input carries its `t_ns`, nothing reads a clock. After
//! [`Executor::new`] nothing allocates, locks or blocks (`tests/executor_no_alloc.rs`).
//!
//! # Per tick
//! The control thread, each tick at `t`: if the hand-off has a new chunk, [`Executor::offer`] it
//! (`now_ns = t`); [`Executor::step`]; follow the output (Ruckig's target is `reference`, or hold
//! when `None`); send; [`Executor::record_sent`] with the command actually sent. `request_inference`
//! → `InferenceTrigger::request(t)`; `starved` → `SupervisorInput::starved`.
//!
//! # Times
//! Every chunk time is on the chunk clock τ (τ̇ = σ·speed_scale; the `clock` submodule). A chunk's step j is due
//! at τ(t_obs) + j/action_hz, where τ(t_obs) is what τ read at the capture instant (the history
//! keeps τ per tick), or at τ(now) + j/action_hz when the chunk is re-timed. With σ = 1, speed 1 and
//! no stop, τ = t. Staleness and the trigger rule compare chunk-clock times; with τ̇ ≤ 1 the real
//! time left is never less than the chunk-clock time left, so the trigger errs early.
//!
//! # Runs and stops
//! A *run* starts at the first tick with `running` (Motion::Track) after [`Executor::new`] or
//! [`Executor::clear`] and lasts until `clear` (leaving Running: a latched stop, Holding, parking).
//! Inside a run `running` can drop for a transient protective stop (feedback_stale, starvation, …).
//! Then τ is held (the reference would otherwise run on without the arm), no reference is output,
//! but offers, the trigger and starvation go on: a starvation stop must see the chunk that ends it,
//! and a starved flag that cleared itself whenever the stop began would never let the supervisor's
//! `starvation_to_holding_s` elapse. When `running` returns the executor starts afresh: the plan it
//! had was made before the arm stopped, so it drops every chunk, holds, and asks at once for an
//! observation taken at rest (which then re-times from standstill). Entering a run does the same
//! ("first entry to Running: request at once"). A dropped chunk after `max_pause_s` at σ = 0 too.
//!
//! # Starvation (`starved`)
//! The executor has nothing it may follow while something is needed, inside a run:
//! - async and ensemble: the newest accepted chunk has ended (τ past its last due time) and no newer
//!   one was accepted; an inference in flight does not help, async means the next chunk is due
//!   before the end.
//! - sync: the chunk has ended and no inference is in flight (waiting at rest for the next one is
//!   what sync does).
//! - before the first chunk of a run (or after a drop): no inference is in flight. Waiting for one
//!   is not starvation.
//!
//! "In flight" is this executor's own request from the tick it was made until the runner has served
//! it (busy seen, then idle for 2 ticks so the hand-off is polled) or a chunk answers it
//! (`t_trigger_ns ≥` the request's time), or 0.1 s passed without the runner picking it up; or the
//! runner is busy. Where waiting excuses starvation, it stops doing so once an inference for this
//! need has failed (served without an accepted chunk), even while a retry is in flight: otherwise a
//! failing policy would toggle `starved` every retry and never reach Holding. A chunk rejected as
//! "moved, then stopped" is the designed path to a fresh observation, not a failure.
//!
//! # Ensemble mode (wiring)
//! CogACT's adaptive ensemble, here in joint space: the chunks are absolute joint waypoints after
//! IK, so what is combined is each chunk's reference at τ (its Hermite, which at a row's due time is
//! exactly that row's waypoint), weighted by exp(α·cos(Δ_c, Δ_newest)), with Δ_c the chunk's joint
//! step into its row round((τ − τ(t_obs,c))·action_hz), the newest chunk's weight exp(α). The
//! gripper is the same weighted mean, re-thresholded at 0.5. The last K accepted chunks take part
//! while they cover τ. Weights change per row and per arrival, so the reference can step by a
//! fraction of the chunks' disagreement; Ruckig smooths it. The heads issue may refine this (SPEC's
//! "ensembled Δ applied to the last commanded target").

mod clock;
mod history;
mod spline;

use std::fmt;

use hvla_policy::handoff::PreparedChunk;
use serde::{Deserialize, Serialize};

use crate::config::ConfigKeyError;
use clock::ChunkClock;
use history::CommandHistory;
pub use spline::{ChunkSpline, EndTangent, KNOTS, check_chunk, monotone_tangents};

/// Joint arrays of the executor's API: the left arm's 6 joints, then the right arm's.
pub const TWO_ARM_JOINTS: usize = 12;

/// Layers of the blend chain (the base and up to three blends in progress). A new chunk every
/// blend_s would need two; more than three at once cannot come from the trigger rule.
const MAX_LAYERS: usize = 4;

/// The gripper is binary: a blended or ensembled command at or above this is "open" (1).
const GRIPPER_THRESHOLD: f64 = 0.5;

/// A request the runner has not picked up (busy) nor answered after this long is taken as lost.
const REQUEST_PICKUP_NS: u64 = 100_000_000;

/// Ticks the runner must be idle after serving before a request counts as answered without a
/// chunk: the runner publishes before it clears `busy`, but the control thread may read `busy`
/// before it polls the hand-off.
const HANDOFF_GRACE_TICKS: u32 = 2;

/// How chunks are requested and combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExecutionMode {
    /// Request the next chunk only when the active one has ended (step 16 tangent 0).
    Sync,
    /// Request the next chunk while the active one still runs (trigger rule with latency, margin and blend).
    Async,
    /// CogACT's adaptive ensemble over overlapping chunks (query every step; the heads issue owns its maths).
    Ensemble,
}

/// `[executor]`: every number of SPEC section 5's executor and chunk clock, SPEC defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutorConfig {
    /// sync, async or ensemble.
    pub mode: ExecutionMode,
    /// The blend from the old reference into the new one, w(s) = 3s² − 2s³ over this [blend_s], s.
    pub blend_s: f64,
    /// Extra time the trigger rule keeps in hand besides p95 latency and the blend [trigger_margin_s], s.
    pub trigger_margin_s: f64,
    /// Ruckig's target is the reference this far ahead on the chunk clock [lookahead_s], s.
    pub lookahead_s: f64,
    /// "The arm was still": commanded joints moved less than this (∞-norm) over [t_obs, now], rad.
    pub still_threshold_rad: f64,
    /// A chunk is stale once now ≥ t_obs + this many steps / action_hz (SPEC: 15).
    pub stale_after_steps: u32,
    /// Consecutive projected ticks before the chunk clock pauses [pause_after_ticks].
    pub pause_after_ticks: u32,
    /// σ ramps to 0 (and back to 1) over this [pause_ramp_s], s.
    pub pause_ramp_s: f64,
    /// Consecutive unprojected ticks before the chunk clock resumes [resume_after_ticks].
    pub resume_after_ticks: u32,
    /// After this long at σ = 0 the chunk is dropped and the arm holds [max_pause_s], s.
    pub max_pause_s: f64,
    /// The global speed override: the chunk clock's rate [speed_scale], 0.1–1.0.
    pub speed_scale: f64,
    /// Latency window for the trigger rule's p95 (last N queries, cold start excluded).
    pub latency_window: usize,
    /// Queries excluded from the latency window at start (cold start).
    pub cold_start_queries: usize,
    /// Adaptive ensemble α (ensemble mode only).
    pub ensemble_alpha: f64,
    /// Adaptive ensemble K, chunks combined (ensemble mode only).
    pub ensemble_k: usize,
    /// "The arm has stopped": commanded joints moved less than this (∞-norm, peak to peak) over the last
    /// rest_window_s. A chunk whose arm moved during [t_obs, now] and has since stopped is rejected and a new
    /// observation is taken at rest. Far below any speed a chunk moves at (2e-5 rad in 50 ms = 0.4 mrad/s).
    pub rest_threshold_rad: f64,
    /// The window of the rest test [rest_window_s], s.
    pub rest_window_s: f64,
    /// Sent commands kept for the stillness test and τ(t_obs) [history_s], s. A chunk whose t_obs is older
    /// is rejected as stale; it must cover stale_after_steps/action_hz/speed_scale plus any pause.
    pub history_s: f64,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            mode: ExecutionMode::Async,
            blend_s: 0.1,
            trigger_margin_s: 0.05,
            lookahead_s: 0.02,
            still_threshold_rad: 2e-3,
            stale_after_steps: 15,
            pause_after_ticks: 2,
            pause_ramp_s: 0.1,
            resume_after_ticks: 10,
            max_pause_s: 0.5,
            speed_scale: 1.0,
            latency_window: 50,
            cold_start_queries: 1,
            ensemble_alpha: 0.1,
            ensemble_k: 2,
            rest_threshold_rad: 2e-5,
            rest_window_s: 0.05,
            history_s: 6.0,
        }
    }
}

impl ExecutorConfig {
    /// Checks every value; the error names the key (under `executor.`), the value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigKeyError> {
        let positive = [
            ("executor.blend_s", self.blend_s),
            ("executor.pause_ramp_s", self.pause_ramp_s),
            ("executor.max_pause_s", self.max_pause_s),
            ("executor.lookahead_s", self.lookahead_s),
            ("executor.still_threshold_rad", self.still_threshold_rad),
            ("executor.rest_threshold_rad", self.rest_threshold_rad),
            ("executor.rest_window_s", self.rest_window_s),
        ];
        for (key, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigKeyError::new(key, value, "a finite number > 0"));
            }
        }
        if !(self.trigger_margin_s.is_finite() && self.trigger_margin_s >= 0.0) {
            return Err(ConfigKeyError::new("executor.trigger_margin_s", self.trigger_margin_s, "a finite number ≥ 0"));
        }
        if !(0.1..=1.0).contains(&self.speed_scale) {
            return Err(ConfigKeyError::new("executor.speed_scale", self.speed_scale, "0.1 to 1.0"));
        }
        if !(1..=16).contains(&self.stale_after_steps) {
            return Err(ConfigKeyError::new("executor.stale_after_steps", self.stale_after_steps, "1 to 16"));
        }
        if self.pause_after_ticks == 0 || self.resume_after_ticks == 0 {
            return Err(ConfigKeyError::new(
                "executor.pause_after_ticks / resume_after_ticks",
                format!("{} / {}", self.pause_after_ticks, self.resume_after_ticks),
                "at least 1 tick each",
            ));
        }
        if self.latency_window == 0 {
            return Err(ConfigKeyError::new("executor.latency_window", self.latency_window, "at least 1"));
        }
        if !(self.ensemble_alpha.is_finite() && self.ensemble_alpha >= 0.0) {
            return Err(ConfigKeyError::new("executor.ensemble_alpha", self.ensemble_alpha, "a finite number ≥ 0"));
        }
        if !(1..=16).contains(&self.ensemble_k) {
            return Err(ConfigKeyError::new(
                "executor.ensemble_k",
                self.ensemble_k,
                "1 to 16 (a chunk covers 16 steps)",
            ));
        }
        if self.rest_threshold_rad >= self.still_threshold_rad {
            return Err(ConfigKeyError::new(
                "executor.rest_threshold_rad",
                self.rest_threshold_rad,
                format!("less than executor.still_threshold_rad ({})", self.still_threshold_rad),
            ));
        }
        if !(self.history_s.is_finite() && self.history_s >= 1.0 && self.history_s <= 600.0) {
            return Err(ConfigKeyError::new("executor.history_s", self.history_s, "1 to 600 s"));
        }
        if self.rest_window_s >= self.history_s {
            return Err(ConfigKeyError::new(
                "executor.rest_window_s",
                self.rest_window_s,
                format!("less than executor.history_s ({} s)", self.history_s),
            ));
        }
        Ok(())
    }
}

/// One tick's input to [`Executor::step`].
#[derive(Clone, Copy, Debug, Default)]
pub struct ExecutorInput {
    pub t_ns: u64,
    /// The supervisor says follow the reference (Motion::Track). When false the executor only keeps its clock
    /// (τ is held inside a run; offers, the trigger and starvation go on; see the module doc).
    pub running: bool,
    /// The previous tick's command was projected (drives σ's pause/resume).
    pub projected: bool,
    /// p95 trigger→hand-off latency (cold start excluded), if known (`InferenceTrigger::latency_p95_ns`).
    pub latency_p95_ns: Option<u64>,
    /// An inference is being served right now (`InferenceTrigger::busy`).
    pub inference_in_flight: bool,
}

/// A joint reference: position, velocity and the binary gripper command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointReference {
    pub q_rad: [f64; TWO_ARM_JOINTS],
    pub qd_rad_s: [f64; TWO_ARM_JOINTS],
    /// `[left, right]`, 1 open, 0 closed.
    pub gripper: [f64; 2],
}

/// One tick's output of [`Executor::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExecutorOutput {
    /// Ruckig's target this tick: r(τ + τ̇·T_la) and τ̇·ṙ(τ + τ̇·T_la) (τ̇ = σ·speed_scale), gripper of that step
    /// (binary, absolute); None when there is nothing to follow (hold the last sent command). While σ or
    /// the speed ramps, the look-ahead point is where τ will be T_la from now and the velocity is that
    /// point's rate (the same formula when nothing ramps; see the `clock` submodule).
    pub reference: Option<JointReference>,
    /// Ask for the next inference this tick (edge: once per need; the control thread calls trigger.request(t)).
    pub request_inference: bool,
    /// No reference while one is needed (feeds SupervisorInput::starved); defined in the module doc.
    pub starved: bool,
    pub sigma: f64,
    /// The chunk clock, ns.
    pub tau_ns: u64,
    /// A chunk switch happened this tick (its seq) — for seam metrics.
    pub switched_to: Option<u64>,
    /// Dropped after max_pause_s at σ = 0 this tick (reason `pause_timeout`).
    pub pause_timeout: bool,
}

impl ExecutorOutput {
    const IDLE: ExecutorOutput = ExecutorOutput {
        reference: None,
        request_inference: false,
        starved: false,
        sigma: 1.0,
        tau_ns: 0,
        switched_to: None,
        pause_timeout: false,
    };
}

/// How an offered chunk was taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ChunkAccepted {
    /// Re-timed to start now (the arm was still): step j due at now + j/action_hz on τ.
    Immediate,
    /// Blends in from the tick at `t_switch_ns` (the next tick) over blend_s.
    Blend { t_switch_ns: u64 },
}

/// Why an offered chunk was not taken. `reason()` is the metric / event name.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ChunkRejection {
    /// Its numbers cannot be followed.
    Invalid { seq: u64, what: &'static str },
    /// No run is in progress: a new observation is taken when the next run starts.
    NotRunning { seq: u64 },
    /// t_obs is after now.
    FromFuture { seq: u64, t_obs_ns: u64, now_ns: u64 },
    /// t_obs is not after the newest accepted chunk's.
    NotNewer { seq: u64, t_obs_ns: u64, newest_t_obs_ns: u64 },
    /// now ≥ t_obs + stale_after_steps/action_hz on the chunk clock.
    TooOld { seq: u64, age_s: f64, limit_s: f64, stale_after_steps: u32 },
    /// t_obs is before the kept command history, so neither τ(t_obs) nor the stillness test is known.
    BeyondHistory { seq: u64, t_obs_ns: u64, oldest_ns: Option<u64>, history_s: f64 },
    /// The arm moved during [t_obs, now] and has stopped since: the plan starts from where it was.
    MovedThenStopped { seq: u64, moved_rad: f64, rest_range_rad: f64, rest_window_s: f64 },
    /// Too many blends in progress at once (cannot come from the trigger rule).
    BlendBacklog { seq: u64, blends: usize },
}

impl ChunkRejection {
    /// The name for metrics and events.
    pub fn reason(&self) -> &'static str {
        match self {
            ChunkRejection::Invalid { .. } => "chunk_invalid",
            ChunkRejection::NotRunning { .. } => "not_running",
            ChunkRejection::BlendBacklog { .. } => "blend_backlog",
            ChunkRejection::FromFuture { .. }
            | ChunkRejection::NotNewer { .. }
            | ChunkRejection::TooOld { .. }
            | ChunkRejection::BeyondHistory { .. }
            | ChunkRejection::MovedThenStopped { .. } => "stale_chunk",
        }
    }

    /// The rejected chunk's hand-off sequence number.
    pub fn seq(&self) -> u64 {
        match *self {
            ChunkRejection::Invalid { seq, .. }
            | ChunkRejection::NotRunning { seq }
            | ChunkRejection::FromFuture { seq, .. }
            | ChunkRejection::NotNewer { seq, .. }
            | ChunkRejection::TooOld { seq, .. }
            | ChunkRejection::BeyondHistory { seq, .. }
            | ChunkRejection::MovedThenStopped { seq, .. }
            | ChunkRejection::BlendBacklog { seq, .. } => seq,
        }
    }
}

impl fmt::Display for ChunkRejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ChunkRejection::Invalid { seq, what } => write!(f, "chunk {seq} rejected (chunk_invalid): {what}"),
            ChunkRejection::NotRunning { seq } => write!(
                f,
                "chunk {seq} rejected (not_running): no run in progress; a new observation is taken when the next \
                 run starts"
            ),
            ChunkRejection::FromFuture { seq, t_obs_ns, now_ns } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): its observation is from the future (t_obs {t_obs_ns} ns is \
                 {:.6} s after now {now_ns} ns); the observation and the executor must share one clock",
                (t_obs_ns - now_ns) as f64 * 1e-9
            ),
            ChunkRejection::NotNewer { seq, t_obs_ns, newest_t_obs_ns } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): its observation (t_obs {t_obs_ns} ns) is not newer than the \
                 newest accepted chunk's (t_obs {newest_t_obs_ns} ns)"
            ),
            ChunkRejection::TooOld { seq, age_s, limit_s, stale_after_steps } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): too old, {age_s:.3} s since its observation on the chunk clock, \
                 limit {limit_s:.3} s ({stale_after_steps} steps); the policy latency is too high for this chunk"
            ),
            ChunkRejection::BeyondHistory { seq, t_obs_ns, oldest_ns: Some(oldest), history_s } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): its observation (t_obs {t_obs_ns} ns) is older than the \
                 {history_s} s of sent commands kept (oldest {oldest} ns); raise executor.history_s only if such \
                 old chunks are meant to run"
            ),
            ChunkRejection::BeyondHistory { seq, t_obs_ns, oldest_ns: None, .. } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): no sent command is recorded yet (t_obs {t_obs_ns} ns); \
                 record_sent must be called every tick"
            ),
            ChunkRejection::MovedThenStopped { seq, moved_rad, rest_range_rad, rest_window_s } => write!(
                f,
                "chunk {seq} rejected (stale_chunk): the arm moved {moved_rad:.4} rad since the observation and has \
                 stopped since (moved {rest_range_rad:.2e} rad in the last {rest_window_s} s); a new observation \
                 is taken at rest"
            ),
            ChunkRejection::BlendBacklog { seq, blends } => write!(
                f,
                "chunk {seq} rejected (blend_backlog): {blends} blends already in progress; chunks arrive faster \
                 than one per blend_s"
            ),
        }
    }
}

impl std::error::Error for ChunkRejection {}

/// The newest accepted chunk, on the chunk clock (ns, daemon clock frame, rounded).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActiveChunk {
    pub seq: u64,
    pub obs_id: u64,
    pub t_obs_ns: u64,
    pub action_hz: f64,
    /// τ at which step 0 is due (τ(t_obs), or the offer's τ when re-timed).
    pub step0_tau_ns: u64,
    /// τ at which the last step is due.
    pub end_tau_ns: u64,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    /// A fixed position (the last sent command) with no gripper command of its own.
    Hold([f64; TWO_ARM_JOINTS]),
    /// One chunk (a slot).
    Chunk(usize),
    /// The ensemble of the last K chunks.
    Ensemble,
}

/// One element of the blend chain: its reference blends in from `switch_tau_ns` over blend_s.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Layer {
    source: Source,
    switch_tau_ns: f64,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Request {
    Idle,
    /// Asked at `t_ns`, the runner not seen busy yet.
    Asked {
        t_ns: u64,
    },
    /// The runner was seen busy after the request; idle for `idle_ticks` since.
    Serving {
        t_ns: u64,
        idle_ticks: u32,
    },
}

/// The chunk executor (SPEC §5). Start-up: [`Executor::new`]; per tick: [`Executor::offer`],
/// [`Executor::step`], [`Executor::record_sent`]; none of them allocate.
pub struct Executor {
    config: ExecutorConfig,
    tick_ns: u64,
    blend_ns: f64,
    lookahead_ns: f64,
    max_pause_ns: u64,
    rest_window_ns: u64,
    end_tangent: EndTangent,
    clock: ChunkClock,
    history: CommandHistory,
    /// Chunk buffers, referenced by the blend chain and the ensemble.
    slots: Box<[ChunkSpline]>,
    layers: [Layer; MAX_LAYERS],
    n_layers: usize,
    /// Slots of the ensemble's chunks, oldest first.
    ensemble: Box<[usize]>,
    n_ensemble: usize,
    /// The newest accepted chunk's slot.
    newest: Option<usize>,
    /// The newest t_obs ever accepted (kept across `clear`: an older observation never runs).
    newest_t_obs_ns: Option<u64>,
    in_run: bool,
    was_running: bool,
    /// No chunk accepted since the run started or the chunks were dropped.
    awaiting_first: bool,
    /// Request at the next step whatever the trigger rule says (a fresh start, or "moved, then stopped").
    force_request: bool,
    /// An inference for the current need failed (see the module doc on starvation).
    need_failed: bool,
    request: Request,
    /// A switch to report (seq, from t_ns).
    pending_switch: Option<(u64, u64)>,
    /// The last gripper command output: what a chain without a chunk gripper (never in practice) keeps.
    last_gripper: [f64; 2],
    out: ExecutorOutput,
}

impl fmt::Debug for Executor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Executor")
            .field("mode", &self.config.mode)
            .field("in_run", &self.in_run)
            .field("layers", &&self.layers[..self.n_layers])
            .field("active", &self.active())
            .field("request", &self.request)
            .field("clock", &self.clock)
            .field("out", &self.out)
            .finish_non_exhaustive()
    }
}

fn smoothstep(s: f64) -> (f64, f64) {
    if s <= 0.0 {
        (0.0, 0.0)
    } else if s >= 1.0 {
        (1.0, 0.0)
    } else {
        (s * s * (3.0 - 2.0 * s), 6.0 * s * (1.0 - s))
    }
}

fn binary(g: f64) -> f64 {
    if g >= GRIPPER_THRESHOLD { 1.0 } else { 0.0 }
}

impl Executor {
    /// Start-up only (allocates its fixed buffers). tick_s = control period (0.005).
    pub fn new(config: &ExecutorConfig, tick_s: f64) -> Result<Self, ConfigKeyError> {
        config.validate()?;
        if !(tick_s.is_finite() && tick_s > 0.0 && tick_s <= config.blend_s) {
            return Err(ConfigKeyError::new(
                "control tick (executor tick_s)",
                tick_s,
                format!("a finite period > 0 s and ≤ executor.blend_s ({} s)", config.blend_s),
            ));
        }
        let tick_ns = (tick_s * 1e9).round() as u64;
        let history_len = (config.history_s / tick_s).ceil() as usize + 2;
        Ok(Executor {
            config: config.clone(),
            tick_ns,
            blend_ns: config.blend_s * 1e9,
            lookahead_ns: config.lookahead_s * 1e9,
            max_pause_ns: (config.max_pause_s * 1e9).round() as u64,
            rest_window_ns: (config.rest_window_s * 1e9).round() as u64,
            end_tangent: match config.mode {
                ExecutionMode::Sync => EndTangent::Zero,
                ExecutionMode::Async | ExecutionMode::Ensemble => EndTangent::OneSided,
            },
            clock: ChunkClock::new(
                config.pause_ramp_s,
                config.pause_after_ticks,
                config.resume_after_ticks,
                config.speed_scale,
            ),
            history: CommandHistory::new(history_len),
            slots: vec![ChunkSpline::EMPTY; MAX_LAYERS + config.ensemble_k + 1].into_boxed_slice(),
            layers: [Layer { source: Source::Hold([0.0; TWO_ARM_JOINTS]), switch_tau_ns: 0.0 }; MAX_LAYERS],
            n_layers: 0,
            ensemble: vec![0; config.ensemble_k].into_boxed_slice(),
            n_ensemble: 0,
            newest: None,
            newest_t_obs_ns: None,
            in_run: false,
            was_running: false,
            awaiting_first: true,
            force_request: false,
            need_failed: false,
            request: Request::Idle,
            pending_switch: None,
            last_gripper: [1.0; 2],
            out: ExecutorOutput::IDLE,
        })
    }

    /// The configuration in force (speed_scale as last set).
    pub fn config(&self) -> &ExecutorConfig {
        &self.config
    }

    /// The last [`Executor::step`]'s output.
    pub fn output(&self) -> &ExecutorOutput {
        &self.out
    }

    /// Whether a run is in progress (see the module doc).
    pub fn in_run(&self) -> bool {
        self.in_run
    }

    /// The newest accepted chunk, if any is held.
    pub fn active(&self) -> Option<ActiveChunk> {
        let c = &self.slots[self.newest?];
        Some(ActiveChunk {
            seq: c.seq(),
            obs_id: c.obs_id(),
            t_obs_ns: c.t_obs_ns(),
            action_hz: c.action_hz(),
            step0_tau_ns: self.clock.to_abs_ns(c.due_ns(0)),
            end_tau_ns: self.clock.to_abs_ns(c.end_ns()),
        })
    }

    /// Every tick, after sending: the command actually sent (unquantized), for the stillness test ("commanded
    /// joints moved < still_threshold_rad over [t_obs, now]") and as the hold/blend source. Fixed-size history.
    /// A non-finite command is not recorded (command sanity never lets one out).
    pub fn record_sent(&mut self, t_ns: u64, q_sent_rad: &[f64; TWO_ARM_JOINTS]) {
        if !q_sent_rad.iter().all(|q| q.is_finite()) {
            return;
        }
        self.clock.start(t_ns);
        let tau = self.clock.tau_at(t_ns);
        self.history.push(t_ns, tau, q_sent_rad);
    }

    /// A newly handed-off chunk (the control thread calls this when the hand-off has a new one).
    pub fn offer(&mut self, chunk: &PreparedChunk, now_ns: u64) -> Result<ChunkAccepted, ChunkRejection> {
        self.clock.start(now_ns);
        let answered = self.answers_request(chunk.t_trigger_ns);
        let result = self.try_accept(chunk, now_ns);
        match &result {
            Ok(_) => self.need_failed = false,
            Err(ChunkRejection::MovedThenStopped { .. }) => self.force_request = true,
            Err(_) if answered => self.need_failed = true,
            Err(_) => {}
        }
        result
    }

    /// One tick.
    pub fn step(&mut self, input: &ExecutorInput) -> &ExecutorOutput {
        self.clock.start(input.t_ns);
        let t = input.t_ns.max(self.clock.t_ns());
        self.clock.advance_to(t);
        if input.running && !self.was_running {
            self.in_run = true;
            self.restart();
        }
        self.was_running = input.running;
        self.clock.set_advancing(!self.in_run || input.running);

        let mut pause_timeout = false;
        if input.running {
            self.clock.observe_projection(input.projected);
            if self.clock.paused_for_ns(t).is_some_and(|p| p >= self.max_pause_ns) {
                self.restart();
                pause_timeout = true;
            }
        }
        let tau = self.clock.tau_rel_ns();
        self.prune(tau);

        self.track_request(input.inference_in_flight, t);
        let in_flight = self.request != Request::Idle || input.inference_in_flight;
        let request =
            self.in_run && (self.force_request || (self.needs_chunk(tau, input.latency_p95_ns) && !in_flight));
        if request {
            self.request = Request::Asked { t_ns: t };
            self.force_request = false;
        }
        let in_flight = in_flight || request;
        let starved = self.starved(tau, in_flight);

        let reference = if input.running && self.n_layers > 0 {
            let (lookahead_tau, rate) = self.clock.lookahead(self.lookahead_ns);
            let mut r = self.reference_on_clock_rel(lookahead_tau);
            for qd in &mut r.qd_rad_s {
                *qd *= rate;
            }
            self.last_gripper = r.gripper;
            Some(r)
        } else {
            None
        };
        let switched_to = match self.pending_switch {
            Some((seq, t_switch)) if t >= t_switch => {
                self.pending_switch = None;
                Some(seq)
            }
            _ => None,
        };
        self.out = ExecutorOutput {
            reference,
            request_inference: request,
            starved,
            sigma: self.clock.sigma(),
            tau_ns: self.clock.to_abs_ns(tau),
            switched_to,
            pause_timeout,
        };
        &self.out
    }

    /// Drop every chunk and hold (leaving Running, a latched stop, parking). The run ends; the next
    /// tick with `running` starts a new one.
    pub fn clear(&mut self) {
        self.drop_chunks();
        self.in_run = false;
        self.was_running = false;
        self.awaiting_first = true;
        self.force_request = false;
        self.need_failed = false;
        self.pending_switch = None;
        self.clock.reset_sigma();
        self.clock.set_advancing(true);
    }

    /// The operator's speed override (0.1–1.0), same mechanism as σ: it scales τ̇, ramping to the new
    /// value at 1/pause_ramp_s so the reference's velocity does not step.
    pub fn set_speed_scale(&mut self, speed_scale: f64) -> Result<(), ConfigKeyError> {
        if !(0.1..=1.0).contains(&speed_scale) {
            return Err(ConfigKeyError::new("executor.speed_scale", speed_scale, "0.1 to 1.0"));
        }
        self.config.speed_scale = speed_scale;
        self.clock.set_speed_target(speed_scale);
        Ok(())
    }

    /// The speed override being ramped to.
    pub fn speed_scale(&self) -> f64 {
        self.clock.speed_target()
    }

    /// The blended reference at chunk-clock time `tau_ns` with dR/dτ (rad per second of chunk time, not
    /// scaled by τ̇), as the last step left the chunks; `None` when nothing is held. For the flight
    /// recorder, seam metrics and tests; no side effects.
    pub fn reference_on_clock(&self, tau_ns: u64) -> Option<JointReference> {
        (self.n_layers > 0).then(|| self.reference_on_clock_rel(self.clock.to_rel_ns(tau_ns)))
    }

    fn reference_on_clock_rel(&self, tau: f64) -> JointReference {
        let mut q = [0.0; TWO_ARM_JOINTS];
        let mut qd = [0.0; TWO_ARM_JOINTS];
        let mut gripper: Option<[f64; 2]> = None;
        for (i, layer) in self.layers[..self.n_layers].iter().enumerate() {
            let mut qn = [0.0; TWO_ARM_JOINTS];
            let mut qdn = [0.0; TWO_ARM_JOINTS];
            let gn = self.eval_source(layer.source, tau, &mut qn, &mut qdn);
            if i == 0 {
                (q, qd, gripper) = (qn, qdn, gn);
                continue;
            }
            let (w, dw_ds) = smoothstep((tau - layer.switch_tau_ns) / self.blend_ns);
            let dw_dtau_per_s = dw_ds / self.config.blend_s;
            for j in 0..TWO_ARM_JOINTS {
                let diff = qn[j] - q[j];
                qd[j] = (1.0 - w) * qd[j] + w * qdn[j] + dw_dtau_per_s * diff;
                q[j] += w * diff;
            }
            gripper = match (gripper, gn) {
                (Some(a), Some(b)) => Some([(1.0 - w) * a[0] + w * b[0], (1.0 - w) * a[1] + w * b[1]]),
                (None, b) => b,
                (a, None) => a,
            };
        }
        let gripper = gripper.map_or(self.last_gripper, |g| [binary(g[0]), binary(g[1])]);
        JointReference { q_rad: q, qd_rad_s: qd, gripper }
    }

    /// One source's position, dq/dτ and (continuous, not yet thresholded) gripper at τ.
    fn eval_source(
        &self,
        source: Source,
        tau: f64,
        q: &mut [f64; TWO_ARM_JOINTS],
        qd: &mut [f64; TWO_ARM_JOINTS],
    ) -> Option<[f64; 2]> {
        match source {
            Source::Hold(hold) => {
                *q = hold;
                *qd = [0.0; TWO_ARM_JOINTS];
                None
            }
            Source::Chunk(slot) => {
                let c = &self.slots[slot];
                c.eval(tau, q, qd);
                Some(c.gripper_at(tau))
            }
            Source::Ensemble => self.eval_ensemble(tau, q, qd),
        }
    }

    /// CogACT's adaptive ensemble in joint space (module doc).
    fn eval_ensemble(
        &self,
        tau: f64,
        q: &mut [f64; TWO_ARM_JOINTS],
        qd: &mut [f64; TWO_ARM_JOINTS],
    ) -> Option<[f64; 2]> {
        if self.n_ensemble == 0 {
            return None;
        }
        let newest_index = self.n_ensemble - 1;
        let newest_delta = self.row_delta(self.ensemble[newest_index], tau);
        *q = [0.0; TWO_ARM_JOINTS];
        *qd = [0.0; TWO_ARM_JOINTS];
        let mut gripper = [0.0; 2];
        let mut weight_sum = 0.0;
        for (i, &slot) in self.ensemble[..self.n_ensemble].iter().enumerate() {
            let c = &self.slots[slot];
            if i != newest_index && tau > c.end_ns() {
                continue;
            }
            let cos = if i == newest_index { 1.0 } else { cosine(&self.row_delta(slot, tau), &newest_delta) };
            let w = (self.config.ensemble_alpha * cos).exp();
            let mut qc = [0.0; TWO_ARM_JOINTS];
            let mut qdc = [0.0; TWO_ARM_JOINTS];
            c.eval(tau, &mut qc, &mut qdc);
            for j in 0..TWO_ARM_JOINTS {
                q[j] += w * qc[j];
                qd[j] += w * qdc[j];
            }
            let g = c.gripper_of_row(c.row_at(tau));
            gripper[0] += w * g[0];
            gripper[1] += w * g[1];
            weight_sum += w;
        }
        for j in 0..TWO_ARM_JOINTS {
            q[j] /= weight_sum;
            qd[j] /= weight_sum;
        }
        Some([gripper[0] / weight_sum, gripper[1] / weight_sum])
    }

    /// A chunk's joint step into its row at τ (row 0 uses step 1's): the "action" the ensemble compares.
    fn row_delta(&self, slot: usize, tau: f64) -> [f64; TWO_ARM_JOINTS] {
        let c = &self.slots[slot];
        let row = c.row_at(tau).max(1);
        let (a, b) = (c.waypoint(row - 1), c.waypoint(row));
        let mut d = [0.0; TWO_ARM_JOINTS];
        for j in 0..TWO_ARM_JOINTS {
            d[j] = b[j] - a[j];
        }
        d
    }

    fn try_accept(&mut self, chunk: &PreparedChunk, now_ns: u64) -> Result<ChunkAccepted, ChunkRejection> {
        let seq = chunk.seq;
        check_chunk(chunk).map_err(|what| ChunkRejection::Invalid { seq, what })?;
        if !self.in_run {
            return Err(ChunkRejection::NotRunning { seq });
        }
        let t_obs_ns = chunk.t_obs_ns;
        if t_obs_ns > now_ns {
            return Err(ChunkRejection::FromFuture { seq, t_obs_ns, now_ns });
        }
        if let Some(newest_t_obs_ns) = self.newest_t_obs_ns
            && t_obs_ns <= newest_t_obs_ns
        {
            return Err(ChunkRejection::NotNewer { seq, t_obs_ns, newest_t_obs_ns });
        }
        let beyond_history = ChunkRejection::BeyondHistory {
            seq,
            t_obs_ns,
            oldest_ns: self.history.oldest_t_ns(),
            history_s: self.config.history_s,
        };
        let tau_now = self.clock.tau_at(now_ns);
        let tau_obs = self.tau_of_past(t_obs_ns).ok_or(beyond_history)?;
        let limit_ns = f64::from(self.config.stale_after_steps) * 1e9 / chunk.action_hz;
        if tau_now - tau_obs >= limit_ns {
            return Err(ChunkRejection::TooOld {
                seq,
                age_s: (tau_now - tau_obs) / 1e9,
                limit_s: limit_ns / 1e9,
                stale_after_steps: self.config.stale_after_steps,
            });
        }
        let moved = self.history.excursion_since(t_obs_ns);
        if !moved.covered {
            return Err(beyond_history);
        }
        let hold = *self.history.last_q().unwrap_or(&chunk_anchor(chunk));
        if moved.range_rad < self.config.still_threshold_rad {
            // The arm was still: start the chunk now, from where the arm is.
            self.drop_chunks();
            let slot = self.free_slot();
            self.slots[slot].fill(chunk, tau_now, self.end_tangent);
            self.layers[0] = Layer { source: Source::Hold(hold), switch_tau_ns: tau_now };
            self.layers[1] = Layer { source: self.source_for_new(slot), switch_tau_ns: tau_now };
            self.n_layers = 2;
            self.accepted(slot, t_obs_ns, seq, now_ns);
            return Ok(ChunkAccepted::Immediate);
        }
        let rest = self.history.excursion_since(now_ns.saturating_sub(self.rest_window_ns));
        if rest.range_rad < self.config.rest_threshold_rad {
            return Err(ChunkRejection::MovedThenStopped {
                seq,
                moved_rad: moved.range_rad,
                rest_range_rad: rest.range_rad,
                rest_window_s: self.config.rest_window_s,
            });
        }
        let ensemble = self.config.mode == ExecutionMode::Ensemble;
        let joins_ensemble = ensemble && self.n_layers > 0;
        if !joins_ensemble && self.n_layers == MAX_LAYERS {
            return Err(ChunkRejection::BlendBacklog { seq, blends: self.n_layers - 1 });
        }
        let t_switch_ns = now_ns + self.tick_ns;
        let tau_switch = self.clock.tau_at(t_switch_ns);
        let slot = self.free_slot();
        self.slots[slot].fill(chunk, tau_obs, self.end_tangent);
        if !joins_ensemble {
            if self.n_layers == 0 {
                self.layers[0] = Layer { source: Source::Hold(hold), switch_tau_ns: tau_switch };
                self.n_layers = 1;
            }
            self.layers[self.n_layers] = Layer { source: self.source_for_new(slot), switch_tau_ns: tau_switch };
            self.n_layers += 1;
        }
        self.accepted(slot, t_obs_ns, seq, t_switch_ns);
        Ok(ChunkAccepted::Blend { t_switch_ns })
    }

    /// The layer source for a newly filled slot: the chunk itself, or in ensemble mode the ensemble (which
    /// the slot joins in [`Executor::accepted`]).
    fn source_for_new(&self, slot: usize) -> Source {
        match self.config.mode {
            ExecutionMode::Ensemble => Source::Ensemble,
            ExecutionMode::Sync | ExecutionMode::Async => Source::Chunk(slot),
        }
    }

    /// Book-keeping of an accepted chunk; in ensemble mode it joins the ensemble (the oldest leaves when K
    /// are held).
    fn accepted(&mut self, slot: usize, t_obs_ns: u64, seq: u64, t_switch_ns: u64) {
        if self.config.mode == ExecutionMode::Ensemble {
            if self.n_ensemble == self.ensemble.len() {
                self.ensemble.copy_within(1.., 0);
                self.n_ensemble -= 1;
            }
            self.ensemble[self.n_ensemble] = slot;
            self.n_ensemble += 1;
        }
        self.newest = Some(slot);
        self.newest_t_obs_ns = Some(t_obs_ns);
        self.awaiting_first = false;
        self.pending_switch = Some((seq, t_switch_ns));
    }

    /// A slot no layer and no ensemble member uses. A slot is filled only while fewer than MAX_LAYERS
    /// layers exist (async, sync: at most MAX_LAYERS − 1 chunk layers) or with only the ensemble's K
    /// members in use (ensemble mode: no chunk layers); of MAX_LAYERS + K + 1 slots one is always free.
    fn free_slot(&self) -> usize {
        // A full ensemble's oldest member leaves only after the new one is filled: the spare slot.
        let in_use = |s: usize| {
            self.layers[..self.n_layers].iter().any(|l| l.source == Source::Chunk(s))
                || self.ensemble[..self.n_ensemble].contains(&s)
        };
        (0..self.slots.len()).find(|&s| !in_use(s)).unwrap_or(self.slots.len() - 1)
    }

    /// τ at a past instant (interpolated in the history, or between its newest entry and the clock).
    fn tau_of_past(&self, t_ns: u64) -> Option<f64> {
        let (t_clock, tau_clock) = (self.clock.t_ns(), self.clock.tau_rel_ns());
        if t_ns >= t_clock {
            return Some(self.clock.tau_at(t_ns));
        }
        match self.history.newest_point() {
            Some((t_e, tau_e)) if t_ns >= t_e && t_clock > t_e => {
                let f = (t_ns - t_e) as f64 / (t_clock - t_e) as f64;
                Some(tau_e + f * (tau_clock - tau_e))
            }
            _ => self.history.tau_at(t_ns),
        }
    }

    fn drop_chunks(&mut self) {
        self.n_layers = 0;
        self.n_ensemble = 0;
        self.newest = None;
    }

    /// A fresh start inside the run: drop, hold, σ = 1, ask for an observation at once.
    fn restart(&mut self) {
        self.drop_chunks();
        self.awaiting_first = true;
        self.force_request = true;
        self.need_failed = false;
        self.pending_switch = None;
        self.clock.reset_sigma();
    }

    /// Drops the layers whose successor has fully blended in by τ.
    fn prune(&mut self, tau: f64) {
        let mut base = 0;
        for i in 1..self.n_layers {
            if tau >= self.layers[i].switch_tau_ns + self.blend_ns {
                base = i;
            }
        }
        if base > 0 {
            self.layers.copy_within(base..self.n_layers, 0);
            self.n_layers -= base;
        }
    }

    fn answers_request(&mut self, t_trigger_ns: u64) -> bool {
        match self.request {
            Request::Asked { t_ns } | Request::Serving { t_ns, .. } if t_trigger_ns >= t_ns => {
                self.request = Request::Idle;
                true
            }
            _ => false,
        }
    }

    /// Follows the request through the runner's `busy`; a request served or lost without a chunk fails the need.
    fn track_request(&mut self, busy: bool, t_ns: u64) {
        self.request = match self.request {
            Request::Idle => Request::Idle,
            Request::Asked { t_ns: asked } if busy => Request::Serving { t_ns: asked, idle_ticks: 0 },
            Request::Asked { t_ns: asked } if t_ns.saturating_sub(asked) >= REQUEST_PICKUP_NS => {
                self.need_failed = true;
                Request::Idle
            }
            Request::Asked { t_ns: asked } => Request::Asked { t_ns: asked },
            Request::Serving { t_ns: asked, .. } if busy => Request::Serving { t_ns: asked, idle_ticks: 0 },
            Request::Serving { t_ns: asked, idle_ticks } => {
                if idle_ticks + 1 >= HANDOFF_GRACE_TICKS {
                    self.need_failed = true;
                    Request::Idle
                } else {
                    Request::Serving { t_ns: asked, idle_ticks: idle_ticks + 1 }
                }
            }
        };
    }

    /// The trigger rule (SPEC §5), per mode, at chunk-clock time τ.
    fn needs_chunk(&self, tau: f64, latency_p95_ns: Option<u64>) -> bool {
        if !self.in_run {
            return false;
        }
        let Some(slot) = self.newest.filter(|_| !self.awaiting_first) else {
            return true;
        };
        let c = &self.slots[slot];
        match self.config.mode {
            // (due time of the last step) − now < p95 latency + trigger margin + blend; unknown latency: at once.
            ExecutionMode::Async => latency_p95_ns.is_none_or(|p95| {
                c.end_ns() - tau < p95 as f64 + (self.config.trigger_margin_s + self.config.blend_s) * 1e9
            }),
            ExecutionMode::Sync => tau >= c.end_ns(),
            // Every action step: once the newest chunk's first step is due.
            ExecutionMode::Ensemble => tau >= c.due_ns(1),
        }
    }

    fn starved(&self, tau: f64, in_flight: bool) -> bool {
        if !self.in_run {
            return false;
        }
        let waiting = in_flight && !self.need_failed;
        let Some(slot) = self.newest.filter(|_| !self.awaiting_first) else {
            return !waiting;
        };
        let end = self.slots[slot].end_ns();
        match self.config.mode {
            ExecutionMode::Sync => tau >= end && !waiting,
            ExecutionMode::Async | ExecutionMode::Ensemble => tau > end,
        }
    }
}

/// A chunk's step 0 as 12 joints (the hold source when no command was ever recorded).
fn chunk_anchor(chunk: &PreparedChunk) -> [f64; TWO_ARM_JOINTS] {
    let mut q = [0.0; TWO_ARM_JOINTS];
    for arm in 0..2 {
        q[arm * 6..arm * 6 + 6].copy_from_slice(&chunk.joints_at_obs.q_rad[arm]);
    }
    q
}

/// cos of the angle between two joint steps; 0 when either is (numerically) no motion.
fn cosine(a: &[f64; TWO_ARM_JOINTS], b: &[f64; TWO_ARM_JOINTS]) -> f64 {
    let (mut dot, mut na, mut nb) = (0.0, 0.0, 0.0);
    for j in 0..TWO_ARM_JOINTS {
        dot += a[j] * b[j];
        na += a[j] * a[j];
        nb += b[j] * b[j];
    }
    let norms = (na * nb).sqrt();
    if norms < 1e-24 { 0.0 } else { (dot / norms).clamp(-1.0, 1.0) }
}
