//! The 200 Hz control thread: one tick = drain rings → feedback → supervisor → executor → rsruckig → projection → command sanity → TX (SPEC section 5).
//!
//! # The control-loop contract
//!
//! [`ControlLoop::tick`] is the whole tick. It is called once per period by a [`pacer::Pacer`] (absolute
//! deadlines on CLOCK_MONOTONIC live, or a simulated clock that steps the in-process world between ticks). Inside
//! a tick nothing allocates, locks, logs or waits: buses are drained with `try_recv` and written with
//! non-blocking `send`; chunks come through the policy's wait-free hand-off; inference requests are atomics;
//! everything the rest of the daemon wants to know leaves through bounded rings ([`TickRecord`], state samples)
//! whose overflow is counted. All of this is proved by `daemon/tests/control_no_alloc.rs` under a counting
//! allocator (clarabel's own allocations inside the projection are attributed separately and bounded).
//!
//! Start-up (opening buses, the firmware/limit queries, loading the models, building the QP) happens before the
//! first tick, in [`startup`], where allocation is allowed.
//!
//! Joint arrays of both arms are 12 long: the left arm's six joints, then the right's (firmware coordinates).

#![allow(non_snake_case)] // frame names: world_T_base, base_T_ee, cam_T_base

pub mod arm_io;
pub mod driver;
pub mod gripper;
pub mod pacer;
pub mod rt;
pub mod sim;
pub mod startup;
pub mod teleop_io;

use hvla_drivers::arm::commands::{FollowerCommand, disable_all, push_tick_commands};
use hvla_drivers::arm::{EnableConfig, EnableGate, EnableSequence, Holding, ResetConfirmation, ResetSequence, Step};
use hvla_drivers::protocol::GripperCode;
use hvla_drivers::time::MonoTime;
use hvla_policy::frames::{StateSample, StateSampleSender};
use hvla_policy::handoff::ChunkConsumer;
use hvla_policy::observation::JointState;
use hvla_safety::collision::{CandidateBuffer, CollisionScene, PairNormals};
use hvla_safety::kinematics::{ArmFrames, ArmModel, ArmSide};
use hvla_safety::projection::{FailureAction, ProjectionInput, ProjectionOutput, Projector};
use hvla_safety::supervisor::{
    EnableReport, Motion, OperatorCommand, Reason, State, Supervisor, SupervisorInput, SupervisorOutput,
};
use nalgebra::Isometry3;

use crate::executor::{Executor, ExecutorInput, ExecutorOutput};
use crate::teleop::{FollowerMotion, TeleopArmOutput, TeleopArmState, TeleopCommand};
use crate::trajectory::{ArmTrajectory, JointMotion};
use arm_io::ArmIo;
use gripper::GripperState;
use teleop_io::{TeleopCounters, TeleopLink, TeleopTick};

/// Joints of both arms.
pub const JOINTS: usize = 12;

/// Collision candidates a tick can hold (at least the scene's pair count, checked at start-up).
pub const CANDIDATES: usize = 256;

/// How the daemon asks for inferences (the policy runner's `InferenceTrigger`, or a scripted one in tests and
/// scenarios). Every method must be allocation- and lock-free: the control thread calls them.
pub trait InferenceRequests: Send {
    /// Ask for an inference stamped `t_trigger_ns`.
    fn request(&self, t_trigger_ns: u64);
    /// An inference is being served.
    fn busy(&self) -> bool;
    /// p95 trigger → hand-off latency, cold start excluded.
    fn latency_p95_ns(&self) -> Option<u64>;
}

impl InferenceRequests for hvla_policy::runner::InferenceTrigger {
    fn request(&self, t_trigger_ns: u64) {
        hvla_policy::runner::InferenceTrigger::request(self, t_trigger_ns)
    }
    fn busy(&self) -> bool {
        hvla_policy::runner::InferenceTrigger::busy(self)
    }
    fn latency_p95_ns(&self) -> Option<u64> {
        hvla_policy::runner::InferenceTrigger::latency_p95_ns(self)
    }
}

/// The start-up gate of one arm ("Entering Holding" asks it before sending anything; it reads the loop's clock
/// for its feedback-age checks).
pub type ArmGate = dyn EnableGate + Send;

/// Flags other threads raise for the supervisor (atomics: read once per tick).
#[derive(Debug, Default)]
pub struct SharedFlags {
    /// The third-person camera has failed (the frame store's watchdog).
    pub camera_lost: std::sync::atomic::AtomicBool,
    /// A non-real-time thread panicked (caught by `catch_unwind`).
    pub thread_panicked: std::sync::atomic::AtomicBool,
}

/// Settings the tick needs, resolved at start-up (seconds turned into what the tick uses).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LoopSettings {
    /// The control period, s.
    pub dt_s: f64,
    /// Ruckig's minimum duration and the executor's lookahead T_la, s.
    pub lookahead_s: f64,
    /// Ruckig's velocity limit in normal motion, rad/s.
    pub velocity_rad_s: f64,
    /// Ruckig's acceleration limit a_max, rad/s².
    pub accel_rad_s2: f64,
    /// Ruckig's jerk limit j_max, rad/s³.
    pub jerk_rad_s3: f64,
    /// v_hw: the velocity rows' bound, also the sanity check's step limit (×1.01·dt), rad/s.
    pub v_hw_rad_s: f64,
    /// Parking: the pose, the speed, the rest-side margin and the speed inside the margin band.
    pub park_pose_rad: [f64; 6],
    pub park_speed_rad_s: f64,
    pub park_margin_rad: f64,
    pub park_band_speed_rad_s: f64,
    /// The projection's joint margin m (parking moves its band edge to `park_margin_rad`), rad.
    pub joint_margin_rad: f64,
    /// Driver settings of "Entering Holding".
    pub enable: EnableConfig,
    /// 0x151 speed while following (MOVE J; the firmware's own profile should not shape our trajectory).
    pub follow_speed_pct: u8,
    /// How long the arm gets to report again after a supervised reset before enabling.
    pub reset_settle_s: f64,
}

/// Why a tick's command is what it is (telemetry and the flight recorder).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TickFlags {
    pub projected: bool,
    pub projection_failed: bool,
    pub sanity_rejected: [bool; 2],
    pub accel_relaxed: bool,
    pub jerk_relaxed: bool,
    pub collision_rows_overflow: bool,
    pub starved: bool,
    pub chunk_rejected: bool,
    pub chunk_accepted: bool,
}

/// One tick, as the telemetry thread and the flight recorder see it (plain data, copied into a ring).
#[derive(Clone, Copy, Debug)]
pub struct TickRecord {
    pub t_ns: u64,
    pub state: State,
    pub motion: Motion,
    /// The executor's reference this tick (Ruckig's target: r(τ + τ̇·T_la)); the last sent command when it has
    /// none, rad.
    pub reference_rad: [f64; JOINTS],
    /// Ruckig's output, the projection's q_r, rad.
    pub q_ref_rad: [f64; JOINTS],
    pub q_cmd_rad: [f64; JOINTS],
    pub qd_cmd_rad_s: [f64; JOINTS],
    pub q_meas_rad: [f64; JOINTS],
    pub gripper_stroke_cmd_m: [f64; 2],
    pub sigma: f64,
    pub flags: TickFlags,
    /// The chunk switched to this tick (its hand-off seq).
    pub switched_to: Option<u64>,
    /// A rejected chunk's reason (`stale_chunk`, …).
    pub chunk_rejection: Option<&'static str>,
    /// The projection's first active row, for "why was this projected".
    pub first_active_row: Option<hvla_safety::projection::RowReason>,
    /// The supervisor's state change this tick, if any.
    pub transition: Option<hvla_safety::supervisor::Transition>,
    /// The operator command this tick carried to the supervisor, and its refusal if it was refused.
    pub operator: Option<OperatorCommand>,
    pub command_refused: Option<hvla_safety::supervisor::CommandRefusal>,
    /// The protective stop running, if any (arm, reason, latched).
    pub protective_stop: Option<hvla_safety::supervisor::ProtectiveStop>,
    /// A `reset` in EmergencyStopped waits for `confirm`.
    pub awaiting_reset_confirmation: bool,
    /// How the process must end, once decided.
    pub exit: Option<hvla_safety::supervisor::Exit>,
    /// Age of each arm's assembled joint feedback at this tick, ns (`None`: none ever arrived).
    pub feedback_age_ns: [Option<u64>; 2],
    /// The capture time of the active chunk's observation, ns (its age is `t_ns` minus this).
    pub chunk_t_obs_ns: Option<u64>,
    /// The supervisor asks for the flight recorder to be written (a fault, an e-stop, a thread panic).
    pub write_flight_recorder: bool,
    /// Wall or simulated time the tick's computation took, ns (filled by the pacer's caller).
    pub compute_ns: u64,
    /// How late the tick woke after its deadline (the loop's period jitter), ns (filled by the pacer's caller).
    pub wake_late_ns: u64,
    /// The previous tick overran its period (what the supervisor counts toward `deadline_miss_limit`).
    pub deadline_missed: bool,
    /// Records the telemetry ring has dropped so far (it was full).
    pub telemetry_dropped: u64,
    /// Wall time of both arms' Ruckig updates this tick, ns (0 when nothing was sent).
    pub ruckig_ns: u64,
    /// Wall time of the projection step (query, QP, checks, encode) when the tick was projected, ns.
    pub qp_ns: Option<u64>,
    /// Teleop's view of this tick (`hvla teleop` only).
    pub teleop: Option<TeleopTick>,
    /// Measured joint velocities (0x251–0x256), rad/s, and gripper strokes (0x2A8), m: the recorder's state.
    pub qd_meas_rad_s: [f64; JOINTS],
    pub gripper_stroke_meas_m: [f64; 2],
    /// The chunk the executor accepted this tick (a rollout's record).
    pub accepted_chunk: Option<AcceptedChunk>,
}

/// A chunk the executor took, as a rollout recording keeps it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AcceptedChunk {
    pub seq: u64,
    pub obs_id: u64,
    /// The key-action the chunk was conditioned on (camera frame, both arms), if the policy gave one.
    pub key_action: Option<hvla_policy::DualVector>,
}

impl TickRecord {
    /// A record of nothing: Disabled, sending nothing, all zeros (the value before the first tick).
    pub const EMPTY: TickRecord = TickRecord {
        t_ns: 0,
        state: State::Disabled,
        motion: Motion::Nothing,
        reference_rad: [0.0; JOINTS],
        q_ref_rad: [0.0; JOINTS],
        q_cmd_rad: [0.0; JOINTS],
        qd_cmd_rad_s: [0.0; JOINTS],
        q_meas_rad: [0.0; JOINTS],
        gripper_stroke_cmd_m: [0.0; 2],
        sigma: 1.0,
        flags: TickFlags {
            projected: false,
            projection_failed: false,
            sanity_rejected: [false; 2],
            accel_relaxed: false,
            jerk_relaxed: false,
            collision_rows_overflow: false,
            starved: false,
            chunk_rejected: false,
            chunk_accepted: false,
        },
        switched_to: None,
        chunk_rejection: None,
        first_active_row: None,
        transition: None,
        operator: None,
        command_refused: None,
        protective_stop: None,
        awaiting_reset_confirmation: false,
        exit: None,
        feedback_age_ns: [None, None],
        chunk_t_obs_ns: None,
        write_flight_recorder: false,
        compute_ns: 0,
        wake_late_ns: 0,
        deadline_missed: false,
        telemetry_dropped: 0,
        ruckig_ns: 0,
        qp_ns: None,
        teleop: None,
        qd_meas_rad_s: [0.0; JOINTS],
        gripper_stroke_meas_m: [0.0; 2],
        accepted_chunk: None,
    };
}

/// Running totals (read by the status line and the closing summary).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LoopCounters {
    pub ticks: u64,
    pub projected_ticks: u64,
    pub projection_failures: u64,
    /// The projection failed while a protective stop was already running (the last target is repeated).
    pub stop_projection_failures: u64,
    pub accel_relaxed_ticks: u64,
    pub jerk_relaxed_ticks: u64,
    pub collision_rows_overflow_ticks: u64,
    pub sanity_rejects: u64,
    pub starved_ticks: u64,
    pub chunks_received: u64,
    pub chunks_rejected: u64,
    pub chunks_dropped_not_running: u64,
    pub inference_requests: u64,
    pub pause_timeouts: u64,
    pub trajectory_errors: u64,
    pub telemetry_dropped: u64,
    pub deadline_misses: u64,
    pub decode_errors: u64,
}

/// Everything the loop owns. Built by [`startup::build`]; moved onto the control thread.
pub struct ControlLoop {
    pub(crate) s: LoopSettings,
    pub(crate) arms: [ArmIo; 2],
    pub(crate) gates: [Box<ArmGate>; 2],
    pub(crate) models: [ArmModel; 2],
    pub(crate) world_T_base: [Isometry3<f64>; 2],
    pub(crate) hard_limits: [[(f64, f64); 6]; 2],
    pub(crate) q_min_rad: [f64; JOINTS],
    pub(crate) q_max_rad: [f64; JOINTS],
    pub(crate) supervisor: Supervisor,
    pub(crate) sup_input: SupervisorInput,
    pub(crate) executor: Executor,
    pub(crate) otg: [ArmTrajectory; 2],
    pub(crate) projector: Projector,
    pub(crate) projection: ProjectionOutput,
    pub(crate) scene: CollisionScene,
    pub(crate) normals: PairNormals,
    pub(crate) normals_measured: PairNormals,
    pub(crate) candidates: Box<CandidateBuffer<CANDIDATES>>,
    pub(crate) consumer: ChunkConsumer,
    pub(crate) trigger: Box<dyn InferenceRequests>,
    pub(crate) state_tx: Option<StateSampleSender>,
    pub(crate) telemetry: Option<rtrb::Producer<TickRecord>>,
    pub(crate) flags: std::sync::Arc<SharedFlags>,
    pub(crate) grippers: [GripperState; 2],
    // The sent state (unquantized).
    pub(crate) q_sent_rad: [f64; JOINTS],
    pub(crate) qd_sent_prev_rad_s: [f64; JOINTS],
    pub(crate) qd_sent_prev2_rad_s: [f64; JOINTS],
    pub(crate) hold_rad: [f64; JOINTS],
    // Enabling.
    pub(crate) enabling: [Option<EnableSequence>; 2],
    pub(crate) resetting: [Option<ResetSequence>; 2],
    pub(crate) enable_report: [EnableReport; 2],
    pub(crate) enable_started: bool,
    // Last tick's results the supervisor reads this tick.
    pub(crate) last_motion: Motion,
    pub(crate) last_starved: bool,
    pub(crate) last_solver_failed: bool,
    /// Fault injection (`hvla scenario`'s `solver_fail`): the projection fails while set.
    pub(crate) solver_failure_injected: bool,
    pub(crate) last_sanity_rejected: [bool; 2],
    pub(crate) last_projected: bool,
    pub(crate) record: TickRecord,
    pub(crate) counters: LoopCounters,
    /// The leaders (`hvla teleop`): they replace the executor's reference in Track.
    pub(crate) teleop: Option<Box<TeleopLink>>,
    pub(crate) teleop_out: [Option<TeleopArmOutput>; 2],
}

impl std::fmt::Debug for ControlLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlLoop")
            .field("state", &self.supervisor.state())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn split(q: &[f64; JOINTS]) -> [[f64; 6]; 2] {
    [std::array::from_fn(|i| q[i]), std::array::from_fn(|i| q[6 + i])]
}

fn join(q: &[[f64; 6]; 2]) -> [f64; JOINTS] {
    std::array::from_fn(|i| q[i / 6][i % 6])
}

/// The supervisor's reason for an enable failure (a reason the driver names but the supervisor does not know would
/// be a bug; it is reported as `sanity_reject`, which stops everything).
fn enable_reason(error: &hvla_drivers::arm::EnableError) -> Reason {
    crate::gate::reason_of(error).unwrap_or(Reason::SanityReject)
}

impl ControlLoop {
    /// The supervisor's output of the last tick.
    pub fn supervisor_output(&self) -> &SupervisorOutput {
        self.supervisor.output()
    }

    /// What the pre-flight list must say about the supervisor's checks.
    pub fn supervisor_preflight_notes(&self) -> &'static [hvla_safety::supervisor::PreflightNote] {
        self.supervisor.preflight_notes()
    }

    /// The pair's state.
    pub fn state(&self) -> State {
        self.supervisor.state()
    }

    /// Running totals.
    pub fn counters(&self) -> &LoopCounters {
        &self.counters
    }

    /// The last tick's record.
    pub fn record(&self) -> &TickRecord {
        &self.record
    }

    /// The executor (tests and scenario metrics read it).
    pub fn executor(&self) -> &Executor {
        &self.executor
    }

    /// The last command sent, unquantized, rad.
    pub fn q_sent_rad(&self) -> &[f64; JOINTS] {
        &self.q_sent_rad
    }

    /// The last tick's projection output.
    pub fn projection(&self) -> &ProjectionOutput {
        &self.projection
    }

    /// The measured feedback of `arm`.
    pub fn arm_io(&self, arm: usize) -> &ArmIo {
        &self.arms[arm]
    }

    /// The operator's speed override (the chunk clock's rate).
    pub fn set_speed_scale(&mut self, speed_scale: f64) -> Result<(), crate::config::ConfigKeyError> {
        self.executor.set_speed_scale(speed_scale)
    }

    /// One control tick at `now`. `deadline_missed`: the previous tick overran its period. Allocation-free.
    /// Fault injection for simulated runs: while `on`, the projection step fails as if the QP had (SPEC section 7,
    /// `solver_fail`). Never set in `hvla run`.
    pub fn inject_solver_failure(&mut self, on: bool) {
        self.solver_failure_injected = on;
    }

    /// Attaches the leaders (start-up, before the first tick): from now on Running follows them, not chunks.
    pub fn attach_teleop(&mut self, link: TeleopLink) {
        self.teleop = Some(Box::new(link));
    }

    /// A teleop command for arm `arm` (0 left, 1 right) or both, applied at the next tick (its record says whether
    /// it was refused). Ignored without leaders.
    pub fn teleop_command(&mut self, command: TeleopCommand, arm: Option<usize>) {
        if let Some(t) = self.teleop.as_mut() {
            t.pending = Some((command, arm));
        }
    }

    /// Sends the leaders home (0x191) at the next tick, and back to drag once they are there.
    pub fn request_leader_home(&mut self) {
        if let Some(t) = self.teleop.as_mut() {
            t.home_requested = true;
        }
    }

    /// Drains the leaders' buses outside a tick (start-up: the pre-flight list reports what they emit).
    pub fn drain_leaders(&mut self) {
        if let Some(t) = self.teleop.as_mut() {
            t.drain();
        }
    }

    /// Teleop's totals, with leaders attached.
    pub fn teleop_counters(&self) -> Option<TeleopCounters> {
        self.teleop.as_ref().map(|t| t.counters)
    }

    /// The leaders' readers (counters, emission rate), with leaders attached.
    pub fn teleop_link(&self) -> Option<&TeleopLink> {
        self.teleop.as_deref()
    }

    pub fn tick(&mut self, now: MonoTime, operator: Option<OperatorCommand>, deadline_missed: bool) -> &TickRecord {
        let t_ns = now.as_nanos();
        self.counters.ticks += 1;
        if deadline_missed {
            self.counters.deadline_misses += 1;
        }
        let mut flags = TickFlags::default();

        // 1. Drain the rings into the feedback state.
        for arm in &mut self.arms {
            arm.drain();
        }
        if let Some(t) = self.teleop.as_mut() {
            t.drain();
        }
        self.counters.decode_errors = self.arms[0].decode_errors + self.arms[1].decode_errors;

        // 2. Feedback → the supervisor's input.
        let q_meas = self.fill_supervisor_input(now, operator, deadline_missed);

        // 3. The supervisor decides what to send.
        let out = *self.supervisor.step(&self.sup_input);
        let motion = out.motion;
        if out.state != State::Running {
            self.executor.clear();
        }
        // Teleop decides per arm what Track means this tick (the leaders replace the executor).
        let teleop_tick = match self.teleop.as_mut() {
            Some(t) => {
                let running = out.state == State::Running && motion == Motion::Track;
                let (outputs, tick) = t.step(running, now, &q_meas);
                self.teleop_out = outputs.map(Some);
                Some(tick)
            }
            None => None,
        };

        // 4. The executor (keeps its clock every tick; follows only in Track).
        let mut rejection = None;
        let mut accepted_chunk = None;
        if let Some(chunk) = self.consumer.poll() {
            if out.state == State::Running {
                self.counters.chunks_received += 1;
                let note = AcceptedChunk { seq: chunk.seq, obs_id: chunk.obs_id, key_action: chunk.key_action };
                match self.executor.offer(chunk, t_ns) {
                    Ok(_) => {
                        flags.chunk_accepted = true;
                        accepted_chunk = Some(note);
                    }
                    Err(e) => {
                        self.counters.chunks_rejected += 1;
                        flags.chunk_rejected = true;
                        rejection = Some(e.reason());
                    }
                }
            } else {
                self.counters.chunks_dropped_not_running += 1;
            }
        }
        let exec_in = ExecutorInput {
            t_ns,
            running: motion == Motion::Track && self.teleop.is_none(),
            projected: self.last_projected,
            latency_p95_ns: self.trigger.latency_p95_ns(),
            inference_in_flight: self.trigger.busy(),
        };
        let exec: ExecutorOutput = *self.executor.step(&exec_in);
        if exec.request_inference && motion == Motion::Track {
            self.trigger.request(t_ns);
            self.counters.inference_requests += 1;
        }
        if exec.pause_timeout {
            self.counters.pause_timeouts += 1;
        }
        // Starvation is the executor's view within a run (also while a transient stop holds the clock), so the
        // supervisor can turn a lasting one into Holding.
        flags.starved = exec.starved && out.state == State::Running;
        if flags.starved {
            self.counters.starved_ticks += 1;
        }

        // 5. What to send this tick.
        let mut q_ref = self.q_sent_rad;
        let mut ruckig_ns = 0u64;
        let mut qp_ns = None;
        match motion {
            Motion::Nothing => {}
            Motion::Enable { reset_first } => self.step_enable(now, reset_first),
            Motion::Disable => {
                for arm in &mut self.arms {
                    let _ = arm.batch.push(disable_all());
                }
            }
            Motion::Hold | Motion::Track | Motion::Stop | Motion::Park => {
                if self.last_motion != motion && motion == Motion::Hold {
                    self.hold_rad = self.q_sent_rad;
                }
                // Wall time of the two costly steps, for telemetry (a vDSO clock read: no syscall, no allocation).
                let t0 = std::time::Instant::now();
                q_ref = self.reference_for(motion, &exec, t_ns);
                let t1 = std::time::Instant::now();
                self.project_and_send(&q_ref, motion, &out, &mut flags);
                ruckig_ns = t1.duration_since(t0).as_nanos() as u64;
                if flags.projected {
                    qp_ns = Some(t1.elapsed().as_nanos() as u64);
                }
            }
        }
        if matches!(motion, Motion::Nothing | Motion::Disable) {
            self.enable_started = false;
        }

        // 6. TX: every frame of the tick, non-blocking.
        for arm in &mut self.arms {
            arm.flush();
        }
        self.executor.record_sent(t_ns, &self.q_sent_rad);
        self.publish_state(now, &q_meas);

        self.last_motion = motion;
        self.last_starved = flags.starved;
        self.last_solver_failed = flags.projection_failed;
        self.last_sanity_rejected = flags.sanity_rejected;
        self.last_projected = flags.projected;
        self.record = TickRecord {
            t_ns,
            state: out.state,
            motion,
            reference_rad: exec.reference.map_or(self.q_sent_rad, |r| r.q_rad),
            q_ref_rad: q_ref,
            q_cmd_rad: self.q_sent_rad,
            qd_cmd_rad_s: self.qd_sent_prev_rad_s,
            q_meas_rad: join(&q_meas),
            gripper_stroke_cmd_m: [self.grippers[0].command().stroke_m, self.grippers[1].command().stroke_m],
            sigma: exec.sigma,
            flags,
            switched_to: exec.switched_to,
            chunk_rejection: rejection,
            first_active_row: if flags.projected { self.projection.active.as_slice().first().copied() } else { None },
            transition: out.transition,
            operator,
            command_refused: out.command_refused,
            protective_stop: out.protective_stop,
            awaiting_reset_confirmation: out.awaiting_reset_confirmation,
            exit: out.exit,
            feedback_age_ns: [
                self.sup_input.arms[0].joint_feedback_age_ns,
                self.sup_input.arms[1].joint_feedback_age_ns,
            ],
            chunk_t_obs_ns: self.executor.active().map(|a| a.t_obs_ns),
            write_flight_recorder: out.write_flight_recorder,
            compute_ns: 0,
            wake_late_ns: 0,
            deadline_missed,
            telemetry_dropped: self.counters.telemetry_dropped,
            ruckig_ns,
            qp_ns,
            teleop: teleop_tick,
            qd_meas_rad_s: join(&[self.arms[0].measured_velocity_rad_s(), self.arms[1].measured_velocity_rad_s()]),
            gripper_stroke_meas_m: self.measured_strokes(),
            accepted_chunk,
        };
        &self.record
    }

    /// Hands the last tick's record (with its `compute_ns` filled in by the driver) to the telemetry ring; a full
    /// ring drops it and counts it. Allocation- and lock-free.
    pub fn publish_record(&mut self) {
        if let Some(tx) = self.telemetry.as_mut()
            && tx.push(self.record).is_err()
        {
            self.counters.telemetry_dropped += 1;
        }
    }

    fn fill_supervisor_input(
        &mut self,
        now: MonoTime,
        operator: Option<OperatorCommand>,
        deadline_missed: bool,
    ) -> [[f64; 6]; 2] {
        use std::sync::atomic::Ordering;
        let q_sent = split(&self.q_sent_rad);
        let qd_sent = split(&self.qd_sent_prev_rad_s);
        let mut q_meas = q_sent;
        for i in 0..2 {
            let a = &mut self.sup_input.arms[i];
            self.arms[i].fill_arm_input(now, a);
            a.q_cmd_rad = q_sent[i];
            a.qd_cmd_rad_s = qd_sent[i];
            a.sanity_rejected = self.last_sanity_rejected[i];
            a.measured_distance_violation = false;
            if a.joint_feedback_age_ns.is_some() {
                q_meas[i] = a.q_meas_rad;
            }
        }
        // Distances at the measured configuration (SPEC: d_measured < d_safe/2 → protective stop).
        if self.sup_input.arms.iter().all(|a| a.joint_feedback_age_ns.is_some()) {
            let frames = self.frames_at(&q_meas);
            let strokes = self.measured_strokes();
            self.scene.query(&frames, &strokes, &mut self.normals_measured, &mut self.candidates);
            for c in self.candidates.as_slice() {
                let limit = 0.5 * c.params.d_safe_m;
                if c.distance_m.is_nan() || c.distance_m < limit {
                    self.sup_input.arms[c.link_a.arm.index()].measured_distance_violation = true;
                    if let Some(b) = c.link_b {
                        self.sup_input.arms[b.arm.index()].measured_distance_violation = true;
                    }
                }
            }
        }
        self.sup_input.t_ns = now.as_nanos();
        self.sup_input.deadline_missed = deadline_missed;
        self.sup_input.starved = self.last_starved;
        self.sup_input.solver_failed = self.last_solver_failed;
        self.sup_input.camera_lost = self.flags.camera_lost.load(Ordering::Relaxed);
        self.sup_input.thread_panicked = self.flags.thread_panicked.load(Ordering::Relaxed);
        self.sup_input.operator = operator;
        self.sup_input.enable = self.enable_report;
        q_meas
    }

    fn frames_at(&self, q: &[[f64; 6]; 2]) -> [ArmFrames; 2] {
        [self.models[0].frames(&q[0], &self.world_T_base[0]), self.models[1].frames(&q[1], &self.world_T_base[1])]
    }

    fn measured_strokes(&self) -> [f64; 2] {
        std::array::from_fn(|i| self.arms[i].feedback.gripper_stroke_m().unwrap_or(0.0).max(0.0))
    }

    /// "Entering Holding" for both arms (SPEC section 5), or the supervised reset first after an e-stop.
    fn step_enable(&mut self, now: MonoTime, reset_first: bool) {
        if !self.enable_started {
            // The first tick of Enable: (re)start both sequences; gate both before stepping either, so a refusal
            // means nothing was sent to either arm.
            self.enable_started = true;
            self.enable_report = [EnableReport::Pending; 2];
            for i in 0..2 {
                if let Err(e) = self.gates[i].check(&self.arms[i].feedback) {
                    self.enable_report[i] = EnableReport::Refused(enable_reason(&e));
                }
            }
            if self.enable_report.iter().any(|r| matches!(r, EnableReport::Refused(_))) {
                self.enabling = [None, None];
                self.resetting = [None, None];
                return;
            }
            for i in 0..2 {
                if reset_first {
                    self.resetting[i] = Some(ResetSequence::new(
                        ResetConfirmation::operator_confirmed_arm_may_drop(),
                        self.s.enable,
                        self.hard_limits[i],
                        std::time::Duration::from_secs_f64(self.s.reset_settle_s),
                        now,
                    ));
                    self.enabling[i] = None;
                } else {
                    self.enabling[i] = Some(EnableSequence::new(self.s.enable, self.hard_limits[i]));
                    self.resetting[i] = None;
                }
            }
        }
        for i in 0..2 {
            if !matches!(self.enable_report[i], EnableReport::Pending) {
                continue;
            }
            let arm = &mut self.arms[i];
            let gate: &dyn EnableGate = self.gates[i].as_ref();
            let step = if let Some(seq) = self.resetting[i].as_mut() {
                seq.step(now, &arm.feedback, gate, &arm.profile, &mut arm.batch)
            } else if let Some(seq) = self.enabling[i].as_mut() {
                seq.step(now, &arm.feedback, gate, &arm.profile, &mut arm.batch)
            } else {
                continue;
            };
            match step {
                Step::Pending => {}
                Step::Done(holding) => {
                    self.enable_report[i] = EnableReport::Done;
                    self.enabled(i, &holding, now);
                }
                Step::Failed(e) => self.enable_report[i] = EnableReport::Failed(enable_reason(&e)),
            }
        }
    }

    /// Arm `i` holds `holding` now: the sent state and Ruckig start at the measured pose (SPEC: Ruckig state =
    /// (q_meas, q̇_meas, 0); q̇_sent_prev = q̇_sent_prev2 = q̇_meas).
    fn enabled(&mut self, i: usize, holding: &Holding, now: MonoTime) {
        let qd_meas = self.arms[i].measured_velocity_rad_s();
        let q_meas = self.arms[i].feedback.joint_state().map_or(holding.hold_q_rad, |j| j.q_rad);
        for j in 0..6 {
            self.q_sent_rad[6 * i + j] = holding.hold_q_rad[j];
            self.hold_rad[6 * i + j] = holding.hold_q_rad[j];
            self.qd_sent_prev_rad_s[6 * i + j] = qd_meas[j];
            self.qd_sent_prev2_rad_s[6 * i + j] = qd_meas[j];
        }
        self.otg[i].reset(&JointMotion { q_rad: q_meas, qd_rad_s: qd_meas, qdd_rad_s2: [0.0; 6] });
        self.grippers[i].hold(holding.gripper_stroke_m, now.as_nanos());
    }

    /// Ruckig's output for this tick's motion: the position target handed to the projection.
    fn reference_for(&mut self, motion: Motion, exec: &ExecutorOutput, t_ns: u64) -> [f64; JOINTS] {
        let mut q_r = [[0.0; 6]; 2];
        for i in 0..2 {
            let result = match motion {
                Motion::Stop => self.otg[i].stop(),
                Motion::Track if self.teleop.is_some() => self.teleop_reference(i, t_ns),
                Motion::Track => match exec.reference {
                    Some(r) => {
                        let q: [f64; 6] = std::array::from_fn(|j| r.q_rad[6 * i + j]);
                        let qd: [f64; 6] = std::array::from_fn(|j| r.qd_rad_s[6 * i + j]);
                        let qd = crate::trajectory::reachable_target_velocity(
                            self.otg[i].state(),
                            &q,
                            &qd,
                            self.s.accel_rad_s2,
                            self.s.jerk_rad_s3,
                        );
                        self.grippers[i].follow(r.gripper[i], t_ns);
                        self.otg[i].track(&q, &qd, self.s.lookahead_s, self.s.velocity_rad_s)
                    }
                    None => {
                        // Nothing to follow (the chunk ended, or none yet): stop where the command is.
                        let hold: [f64; 6] = std::array::from_fn(|j| self.q_sent_rad[6 * i + j]);
                        self.otg[i].track(&hold, &[0.0; 6], self.s.lookahead_s, self.s.velocity_rad_s)
                    }
                },
                Motion::Park => {
                    let (target, speed) = self.park_target(i);
                    self.otg[i].track(&target, &[0.0; 6], self.s.lookahead_s, speed)
                }
                _ => {
                    let hold: [f64; 6] = std::array::from_fn(|j| self.hold_rad[6 * i + j]);
                    self.otg[i].track(&hold, &[0.0; 6], self.s.lookahead_s, self.s.velocity_rad_s)
                }
            };
            q_r[i] = match result {
                Ok(m) => m.q_rad,
                Err(_) => {
                    // A trajectory that cannot be computed repeats the last target at rest; the projection and the
                    // supervisor see a still arm. Counted.
                    self.counters.trajectory_errors += 1;
                    let q = split(&self.q_sent_rad)[i];
                    self.otg[i].reset(&JointMotion { q_rad: q, qd_rad_s: [0.0; 6], qdd_rad_s2: [0.0; 6] });
                    q
                }
            };
        }
        join(&q_r)
    }

    /// Teleop's Ruckig step for arm `i` this tick: follow the leader (its velocity capped to what the gap allows,
    /// as for a chunk), move to it at the align speed, stop, or hold.
    fn teleop_reference(&mut self, i: usize, _t_ns: u64) -> Result<JointMotion, crate::trajectory::TrajectoryError> {
        let out = self.teleop_out[i];
        let hold: [f64; 6] = std::array::from_fn(|j| self.q_sent_rad[6 * i + j]);
        // The leader's angles saturate `teleop.limit_margin_rad` inside the hard limits (outside the projection's
        // band, which stays the backstop), as the preparer refuses chunk waypoints past the limits: a hand pushing
        // a leader past its follower's limit asks for the limit, and Ruckig arrives there at rest instead of the
        // projection braking a reference that runs on.
        // Approaching the edge, the target's velocity is capped to what stops at the edge with half the
        // acceleration limit (the other half is the jerk phase's), so the follower slows down with the hand instead
        // of overshooting a target that stopped.
        let accel = 0.5 * self.s.accel_rad_s2;
        let limit_margin_rad = self.teleop.as_ref().map_or(self.s.joint_margin_rad, |t| t.config.limit_margin_rad);
        let band = |q: [f64; 6], qd: [f64; 6]| -> ([f64; 6], [f64; 6]) {
            let mut out = (q, qd);
            for j in 0..6 {
                let k = 6 * i + j;
                let edge = limit_margin_rad;
                let (lo, hi) = (self.q_min_rad[k] + edge, self.q_max_rad[k] - edge);
                let hi = hi.max(lo);
                out.0[j] = q[j].clamp(lo, hi);
                let room = if qd[j] > 0.0 { hi - out.0[j] } else { out.0[j] - lo };
                let cap = (2.0 * accel * room.max(0.0)).sqrt();
                out.1[j] = qd[j].clamp(-cap, cap);
            }
            out
        };
        match out.map(|o| (o.motion, o.gripper)) {
            Some((FollowerMotion::Track { q_rad, qd_rad_s }, gripper)) => {
                let (q_rad, qd_rad_s) = band(q_rad, qd_rad_s);
                if let Some(g) = gripper {
                    self.grippers[i].follow_stroke(g.stroke_m, g.effort_n_m);
                }
                let qd = crate::trajectory::reachable_target_velocity(
                    self.otg[i].state(),
                    &q_rad,
                    &qd_rad_s,
                    self.s.accel_rad_s2,
                    self.s.jerk_rad_s3,
                );
                // rsruckig 3.0.1 finds no plan for some inputs where the follower must overshoot a target that
                // stopped at the band edge (ErrorExecutionTimeCalculation, −110). Then this tick brakes on the
                // velocity interface, which always has a plan, instead of the loop's reset at rest.
                self.otg[i]
                    .track(&q_rad, &qd, self.s.lookahead_s, self.s.velocity_rad_s)
                    .or_else(|_| self.otg[i].stop())
            }
            Some((FollowerMotion::Align { q_rad, speed_rad_s }, _)) => {
                let (q_rad, _) = band(q_rad, [0.0; 6]);
                self.otg[i].track(&q_rad, &[0.0; 6], self.s.lookahead_s, speed_rad_s.min(self.s.velocity_rad_s))
            }
            Some((FollowerMotion::Stop, _)) => self.otg[i].stop(),
            Some((FollowerMotion::Hold, _)) | None => {
                self.otg[i].track(&hold, &[0.0; 6], self.s.lookahead_s, self.s.velocity_rad_s)
            }
        }
    }

    /// Whether arm `i` is engaged to its leader this tick (teleop only).
    pub fn teleop_engaged(&self, i: usize) -> bool {
        self.teleop_out[i].is_some_and(|o| o.state == TeleopArmState::Engaged)
    }

    /// The park pose kept `park_margin_rad` inside the hard limits, and the speed for this tick: the park speed,
    /// or the band speed while any joint is inside the projection's margin band moving toward its limit.
    fn park_target(&self, i: usize) -> ([f64; 6], f64) {
        let mut target = [0.0; 6];
        let mut in_band = false;
        for j in 0..6 {
            let (lo, hi) = self.hard_limits[i][j];
            let m = self.s.park_margin_rad;
            target[j] = self.s.park_pose_rad[j].clamp(lo + m, hi - m);
            let q = self.q_sent_rad[6 * i + j];
            let toward_lower = target[j] < q && q - lo < self.s.joint_margin_rad;
            let toward_upper = target[j] > q && hi - q < self.s.joint_margin_rad;
            in_band |= toward_lower || toward_upper;
        }
        let speed = if in_band { self.s.park_band_speed_rad_s } else { self.s.park_speed_rad_s };
        (target, speed.min(self.s.velocity_rad_s))
    }

    /// Projection (with the bypass), command sanity, write-back, and this tick's frames.
    fn project_and_send(
        &mut self,
        q_ref: &[f64; JOINTS],
        motion: Motion,
        out: &SupervisorOutput,
        flags: &mut TickFlags,
    ) {
        let dt = self.s.dt_s;
        let q_prev = self.q_sent_rad;
        let frames = self.frames_at(&split(&q_prev));
        let strokes = self.measured_strokes();
        self.scene.query(&frames, &strokes, &mut self.normals, &mut self.candidates);
        // Parking moves the rest-side band edge to park_margin_rad: the QP brakes to q_min + m, so it is given
        // limits shifted by (park_margin − m).
        let (mut q_min, mut q_max) = (self.q_min_rad, self.q_max_rad);
        if motion == Motion::Park {
            let shift = self.s.park_margin_rad - self.s.joint_margin_rad;
            for k in 0..JOINTS {
                q_min[k] += shift;
                q_max[k] -= shift;
            }
        }
        let input = ProjectionInput {
            dt_s: dt,
            q_sent_prev_rad: q_prev,
            qd_sent_prev_rad_s: self.qd_sent_prev_rad_s,
            qd_sent_prev2_rad_s: self.qd_sent_prev2_rad_s,
            q_ref_rad: *q_ref,
            q_min_rad: q_min,
            q_max_rad: q_max,
            frames: &frames,
            candidates: self.candidates.as_slice(),
            protective_stop: out.protective_stop.is_some() || motion == Motion::Stop,
        };
        let result = if self.solver_failure_injected {
            // A scenario's `solver_fail`: the QP "reports failure" on every tick it is consulted, bypass included,
            // so the fallback (repeat the last target, protective stop) is what runs.
            Err(hvla_safety::projection::ProjectionFailure::NonFiniteSolution)
        } else {
            self.projector.project(&input, &mut self.projection)
        };
        let mut q_cmd = self.projection.q_cmd_rad;
        match result {
            Ok(()) => {
                flags.projected = self.projection.projected;
                flags.accel_relaxed = self.projection.accel_relaxed;
                flags.jerk_relaxed = self.projection.jerk_relaxed;
                flags.collision_rows_overflow = self.projection.collision_rows_overflow;
                if let Some(restart) = self.projection.ruckig_restart {
                    for i in 0..2 {
                        let m = JointMotion {
                            q_rad: std::array::from_fn(|j| restart.q_rad[6 * i + j]),
                            qd_rad_s: std::array::from_fn(|j| restart.qd_rad_s[6 * i + j]),
                            qdd_rad_s2: std::array::from_fn(|j| restart.qdd_rad_s2[6 * i + j]),
                        };
                        self.otg[i].reset(&m);
                    }
                }
            }
            Err(failure) => {
                flags.projection_failed = true;
                flags.projected = true;
                self.counters.projection_failures += 1;
                // Either way the last target is repeated this tick (the projector's fallback); with
                // `ProtectiveStop` the supervisor starts the stop next tick (solver_failed); when the stop itself
                // failed the last target simply keeps being repeated.
                if failure.action(out.protective_stop.is_some()) == FailureAction::RepeatLastSentTarget {
                    self.counters.stop_projection_failures += 1;
                }
                q_cmd = q_prev;
                self.reset_ruckig_at(&q_prev);
            }
        }
        // Command sanity (SPEC step 4), per arm.
        let step_limit = 1.01 * self.s.v_hw_rad_s * dt;
        for i in 0..2 {
            let mut ok = true;
            for j in 0..6 {
                let k = 6 * i + j;
                let (q, p) = (q_cmd[k], q_prev[k]);
                let (lo, hi) = (self.q_min_rad[k], self.q_max_rad[k]);
                let inside = q >= lo && q <= hi;
                let not_further_out = (q < lo && q >= p) || (q > hi && q <= p);
                if !q.is_finite() || !(inside || not_further_out) || (q - p).abs() > step_limit {
                    ok = false;
                }
            }
            if !ok {
                flags.sanity_rejected[i] = true;
                self.counters.sanity_rejects += 1;
                for j in 0..6 {
                    q_cmd[6 * i + j] = q_prev[6 * i + j];
                }
                let q: [f64; 6] = std::array::from_fn(|j| q_prev[6 * i + j]);
                self.otg[i].reset(&JointMotion { q_rad: q, qd_rad_s: [0.0; 6], qdd_rad_s2: [0.0; 6] });
            }
        }
        if flags.projected {
            self.counters.projected_ticks += 1;
        }
        if flags.accel_relaxed {
            self.counters.accel_relaxed_ticks += 1;
        }
        if flags.jerk_relaxed {
            self.counters.jerk_relaxed_ticks += 1;
        }
        if flags.collision_rows_overflow {
            self.counters.collision_rows_overflow_ticks += 1;
        }
        // Write-back (end of tick): the sent state the next tick linearizes at.
        self.qd_sent_prev2_rad_s = self.qd_sent_prev_rad_s;
        for k in 0..JOINTS {
            self.qd_sent_prev_rad_s[k] = (q_cmd[k] - q_prev[k]) / dt;
        }
        self.q_sent_rad = q_cmd;
        // The frames: 0x151 MOVE J + 0x155–0x157 + 0x159 per arm.
        // The gripper freezes during a protective stop by construction: it follows the policy only in Track.
        for i in 0..2 {
            let g = self.grippers[i].command();
            let code = if out.gripper_clear_error { GripperCode::EnableClearError } else { GripperCode::Enable };
            let cmd = FollowerCommand {
                q_rad: std::array::from_fn(|j| q_cmd[6 * i + j]),
                gripper_stroke_m: g.stroke_m,
                gripper_effort_n_m: g.effort_n_m,
                gripper_code: code,
                speed_pct: self.s.follow_speed_pct,
            };
            let arm = &mut self.arms[i];
            // An unencodable command (a value outside what the protocol carries) sends nothing for that arm this
            // tick; the sanity check above makes this unreachable for joints.
            if push_tick_commands(&mut arm.batch, &cmd, &arm.profile).is_err() {
                flags.sanity_rejected[i] = true;
            }
        }
    }

    fn reset_ruckig_at(&mut self, q: &[f64; JOINTS]) {
        let q = split(q);
        for i in 0..2 {
            self.otg[i].reset(&JointMotion { q_rad: q[i], qd_rad_s: [0.0; 6], qdd_rad_s2: [0.0; 6] });
        }
    }

    /// The state sample for the observation builder: measured joints, their FK, the commanded gripper.
    fn publish_state(&mut self, now: MonoTime, q_meas: &[[f64; 6]; 2]) {
        if self.state_tx.is_none() {
            return;
        }
        let (Some(l), Some(r)) = (self.arms[0].feedback.joint_state(), self.arms[1].feedback.joint_state()) else {
            return;
        };
        let t_ns = l.t_newest.max(r.t_newest).as_nanos().min(now.as_nanos());
        let joints = JointState {
            q_rad: *q_meas,
            qd_rad_s: [self.arms[0].measured_velocity_rad_s(), self.arms[1].measured_velocity_rad_s()],
            gripper_stroke_m: self.measured_strokes(),
        };
        let base_T_ee = [self.models[0].base_T_ee(&q_meas[0]), self.models[1].base_T_ee(&q_meas[1])];
        let gripper_commanded = [self.grippers[0].commanded_g(), self.grippers[1].commanded_g()];
        if let Some(tx) = self.state_tx.as_mut() {
            tx.push(StateSample { t_ns, joints, base_T_ee, gripper_commanded });
        }
    }
}

/// The arm side for index `i` (0 left, 1 right).
pub fn side(i: usize) -> ArmSide {
    if i == 0 { ArmSide::Left } else { ArmSide::Right }
}
