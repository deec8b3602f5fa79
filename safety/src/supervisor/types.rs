//! The supervisor's vocabulary: arms, states, reasons, actions, and the records and per-tick input/output it speaks in.
//!
//! Everything here is `Copy` and fixed-size so a tick never allocates. Times are `u64` nanoseconds on the daemon's
//! one clock (`MonoTime`, SPEC §2); every duration in an input is `*_ns`.

use std::fmt;

use serde::{Serialize, Serializer};

use crate::kinematics::{ArmSide, JOINT_COUNT};

/// Declares a fieldless enum with its SPEC spelling, `ALL`, `Display` and `Serialize` as that spelling.
macro_rules! named_enum {
    ($(#[$meta:meta])* $vis:vis enum $name:ident { $($(#[$vmeta:meta])* $variant:ident => $text:literal,)* }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
        $vis enum $name {
            $($(#[$vmeta])* $variant,)*
        }

        impl $name {
            /// Every value, in declaration order.
            pub const ALL: &'static [$name] = &[$($name::$variant,)*];

            /// The spelling used in reports, logs and the operator API.
            pub const fn as_str(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)*
                }
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.as_str())
            }
        }
    };
}

/// Which arm an event or transition is about (SPEC §9: `left | right | left_leader | right_leader | null`).
///
/// The supervisor itself only names the followers or `None` (pair-wide causes: deadline misses, the QP, the
/// camera); the leader tags exist so the daemon's teleop events (`leader_stale`, `leader_jump`) use the same type.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ArmTag {
    /// The left follower.
    Left,
    /// The right follower.
    Right,
    /// The left leader.
    LeftLeader,
    /// The right leader.
    RightLeader,
    /// Not about one arm; the report writes `null`.
    None,
}

impl ArmTag {
    /// The follower at index 0 (left) or 1 (right), the order of every per-arm array here.
    pub const fn follower(index: usize) -> Self {
        if index == 0 { Self::Left } else { Self::Right }
    }

    /// `left`, `right`, `left_leader`, `right_leader` or `none`.
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Left => "left",
            Self::Right => "right",
            Self::LeftLeader => "left_leader",
            Self::RightLeader => "right_leader",
            Self::None => "none",
        }
    }

    /// The report's value: the name, or `None` for JSON `null`.
    pub const fn report_value(self) -> Option<&'static str> {
        match self {
            Self::None => None,
            other => Some(other.as_str()),
        }
    }
}

impl From<ArmSide> for ArmTag {
    fn from(side: ArmSide) -> Self {
        Self::follower(side.index())
    }
}

impl fmt::Display for ArmTag {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl Serialize for ArmTag {
    /// As the report wants it: the name, or `null` for [`ArmTag::None`].
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self.report_value() {
            Some(name) => s.serialize_str(name),
            None => s.serialize_none(),
        }
    }
}

named_enum! {
    /// Why something happened. The first block is SPEC §9's list of event reasons, spelled as the report spells
    /// them; the second block names operator commands and progress that only appear on transitions (SPEC §9 has
    /// no reason for "the operator pressed start" or "the stop finished"); [`Reason::is_event_reason`] tells them
    /// apart.
    pub enum Reason {
        /// Assembled joint feedback older than `feedback_stale_s`.
        FeedbackStale => "feedback_stale",
        /// Assembled joint feedback older than `feedback_lost_s`.
        FeedbackLost => "feedback_lost",
        /// |q_cmd − q_meas| beyond `track_err_base_rad + track_lag_s·|q̇_cmd|`.
        TrackingError => "tracking_error",
        /// All six joint angles bit-identical while the command moves.
        FrozenFeedback => "frozen_feedback",
        /// Joint angle and motor position disagree (commissioning profile only).
        SilentDrift => "silent_drift",
        /// A joint current stays high while the command is still.
        SilentDriftSuspected => "silent_drift_suspected",
        /// 0x2A1: arm status code, control mode, angle-limit or comm-error bits.
        FirmwareStatus => "firmware_status",
        /// 0x261–0x266 byte 5 driver status bits.
        DriverFault => "driver_fault",
        /// 0x2A8 byte 6 gripper status bits, or an unconfigured gripper at start-up.
        GripperFault => "gripper_fault",
        /// The arm reports its e-stop (0x2A1 status 0x01).
        EstopButton => "estop_button",
        /// The bus is error-passive.
        BusErrorPassive => "bus_error_passive",
        /// The bus is off or down: nothing can be sent.
        BusOff => "bus_off",
        /// More TX drops than `tx_drop_limit_per_s` within one second.
        TxDropped => "tx_dropped",
        /// `deadline_miss_limit` ticks in a row overran.
        DeadlineMisses => "deadline_misses",
        /// The projection QP failed.
        QpInfeasible => "qp_infeasible",
        /// Command sanity rejected a command.
        SanityReject => "sanity_reject",
        /// IK found no solution within tolerance (chunk preparation).
        IkUnreachable => "ik_unreachable",
        /// IK jumped branches (chunk preparation).
        IkBranchJump => "ik_branch_jump",
        /// A non-finite or mis-shaped chunk.
        ChunkInvalid => "chunk_invalid",
        /// A chunk too old or out of order.
        StaleChunk => "stale_chunk",
        /// The executor had no reference while running.
        Starvation => "starvation",
        /// The chunk clock stayed paused too long.
        PauseTimeout => "pause_timeout",
        /// A leader stopped emitting.
        LeaderStale => "leader_stale",
        /// A leader jumped.
        LeaderJump => "leader_jump",
        /// A measured distance below half its d_safe.
        MeasuredDistance => "measured_distance",
        /// Firmware or asset limits insane or apart by more than the tolerance.
        LimitsInvalid => "limits_invalid",
        /// FK and the arm's end pose disagree: the J2/J3 zero variant is wrong.
        ZeroVariantMismatch => "zero_variant_mismatch",
        /// Enabling did not finish in time.
        EnableTimeout => "enable_timeout",
        /// Joint angle and motor position disagree at start-up.
        FeedbackDisagree => "feedback_disagree",
        /// The third-person camera failed.
        CameraLost => "camera_lost",
        /// A non-real-time thread panicked.
        ThreadPanic => "thread_panic",
        /// The operator sent `stop`.
        OperatorStop => "operator_stop",
        /// The operator sent `estop`.
        OperatorEstop => "operator_estop",
        /// SIGINT or SIGTERM.
        Signal => "signal",

        /// Transition only: the operator sent `start`.
        OperatorStart => "operator_start",
        /// Transition only: the operator sent `park` (shutdown by the operator API).
        OperatorPark => "operator_park",
        /// Transition only: the operator sent `reset`.
        OperatorReset => "operator_reset",
        /// Transition only: the operator confirmed the e-stop reset (the arms will drop).
        OperatorConfirm => "operator_confirm",
        /// Transition only: both arms finished "Entering Holding".
        Enabled => "enabled",
        /// Transition only: the protective stop reached zero commanded velocity.
        Stopped => "stopped",
        /// Transition only: both arms reached the park pose and are disabled.
        Parked => "parked",
    }
}

impl Reason {
    /// Whether this is one of SPEC §9's event reasons (the report's `events[].reason`).
    pub const fn is_event_reason(self) -> bool {
        (self as u8) <= (Reason::Signal as u8)
    }

    /// The protective stops caused by a transient (SPEC §5): they stay in Running and resume when clear for
    /// `resume_after_s`. Every other protective stop is latched and ends in Holding.
    pub const fn is_transient_stop(self) -> bool {
        matches!(self, Reason::FeedbackStale | Reason::MeasuredDistance | Reason::DeadlineMisses | Reason::Starvation)
    }
}

named_enum! {
    /// What was done about an event (SPEC §9's `action`).
    pub enum Action {
        /// Logged and reported; nothing moves differently.
        Warn => "warn",
        /// A chunk was not used.
        RejectChunk => "reject_chunk",
        /// Decelerate to zero and hold (transient: resume in Running; latched: end in Holding).
        ProtectiveStop => "protective_stop",
        /// Faulted: keep holding, latched, needs an operator reset.
        Fault => "fault",
        /// Firmware e-stop (0x150 `01`), or the arm is in its own e-stop.
        Estop => "estop",
        /// Enabling was refused; nothing was sent.
        RefuseEnable => "refuse_enable",
    }
}

named_enum! {
    /// The pair's state (SPEC §5 "States"); one supervisor for both followers.
    pub enum State {
        /// Not enabled; nothing is sent.
        Disabled => "Disabled",
        /// "Entering Holding": the daemon runs the enable (or, after an e-stop, the reset) sequence.
        Enabling => "Enabling",
        /// Enabled and holding a still target; `start` runs the policy.
        Holding => "Holding",
        /// Following the executor's reference (possibly inside a transient protective stop).
        Running => "Running",
        /// A latched protective stop decelerating; ends in Holding (or Parking on shutdown).
        Stopping => "Stopping",
        /// Moving to the park pose on shutdown; disables there and exits 0.
        Parking => "Parking",
        /// Latched: keeps streaming the hold target reached by the protective stop; needs an operator reset.
        Faulted => "Faulted",
        /// The firmware e-stop was sent or the arm reports its e-stop; reset + confirm re-enables (the arm drops).
        EmergencyStopped => "EmergencyStopped",
    }
}

/// Every state change the diagram allows, written once. The supervisor checks its own transitions against it
/// (debug builds) and the property test checks every step of random runs against it.
pub const ALLOWED_TRANSITIONS: &[(State, State)] = {
    use State::*;
    &[
        // Start-up.
        (Disabled, Enabling),         // start
        (Disabled, EmergencyStopped), // operator estop, or an arm reports its e-stop button
        (Enabling, Holding),          // both arms enabled and settled
        (Enabling, Disabled),         // start-up gating refused (nothing was sent)
        (Enabling, Faulted),          // enabling failed after frames were sent, bus-off, TX drops
        (Enabling, EmergencyStopped), // operator estop
        // Normal operation.
        (Holding, Running),          // start
        (Holding, Parking),          // shutdown with park_enabled
        (Holding, Faulted),          // a fault
        (Holding, EmergencyStopped), // estop
        (Running, Stopping),         // latched protective stop, operator stop, shutdown, long starvation
        (Running, Faulted),          // a fault (the daemon decelerates, then holds)
        (Running, EmergencyStopped), // estop
        (Stopping, Holding),         // the stop reached zero commanded velocity
        (Stopping, Parking),         // ... with a shutdown pending and park_enabled
        (Stopping, Faulted),
        (Stopping, EmergencyStopped),
        // Shutdown.
        (Parking, Disabled),         // every joint within park_tolerance_rad: disable, exit 0
        (Parking, Stopping),         // parking failed (latched stop, operator stop, second signal): exit 3
        (Parking, Faulted),          // exit 3
        (Parking, EmergencyStopped), // exit 3
        // Recovery.
        (Faulted, Holding),           // reset, all clear, every joint still enabled
        (Faulted, Disabled),          // reset, all clear, an arm is not enabled (re-run Entering Holding)
        (Faulted, EmergencyStopped),  // estop
        (EmergencyStopped, Enabling), // reset + confirm: the daemon's supervised reset (the arm drops)
    ]
};

impl State {
    /// Whether the diagram allows `self → to` ([`ALLOWED_TRANSITIONS`]).
    pub fn can_become(self, to: State) -> bool {
        ALLOWED_TRANSITIONS.iter().any(|&(a, b)| a == self && b == to)
    }
}

/// The CAN bus of one follower as the daemon's bus backend sees it (safety depends on no crate of ours, so the
/// daemon maps its `BusState` onto this).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum BusHealth {
    /// Normal.
    #[default]
    ErrorActive,
    /// Error counters high; frames still go out (warn).
    ErrorPassive,
    /// The controller stopped sending (fault; stop latencies are null).
    BusOff,
    /// The interface or connection is down: treated as bus-off.
    Down,
}

impl BusHealth {
    /// Whether frames can still reach the arm.
    pub const fn can_send(self) -> bool {
        matches!(self, BusHealth::ErrorActive | BusHealth::ErrorPassive)
    }
}

/// What an event measured, for the log line and the report. Joints are 1-based (J1..J6) as operators count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Detail {
    /// Nothing more to say.
    None,
    /// A feedback age against its limit (`age_ns` is `None` when nothing ever arrived).
    Age {
        /// How old the feedback is.
        age_ns: Option<u64>,
        /// The threshold it crossed.
        limit_ns: u64,
    },
    /// A per-joint value against its limit, in the reason's unit (rad for tracking and drift, A for current).
    Joint {
        /// J1..J6.
        joint: u8,
        /// The measured value.
        value: f64,
        /// The threshold it crossed.
        limit: f64,
    },
    /// All six joints bit-identical for `elapsed_ns` while the command moved.
    Frozen {
        /// How long.
        elapsed_ns: u64,
    },
    /// 0x2A1 byte 1.
    ArmStatus {
        /// The code.
        code: u8,
    },
    /// 0x2A1 byte 0, when it is not CAN command control.
    ControlMode {
        /// The mode byte.
        mode: u8,
    },
    /// A per-joint status bit: 0x2A1 bytes 6/7 (`bit` 0 = angle over limit, 1 = comm error) or 0x261–0x266
    /// byte 5 (`bit` = the bit number).
    JointBit {
        /// J1..J6.
        joint: u8,
        /// The bit.
        bit: u8,
        /// Whether the bit is set (the driver-enabled bit acts when clear).
        set: bool,
    },
    /// A 0x2A8 byte 6 bit.
    GripperBit {
        /// The bit.
        bit: u8,
        /// Whether it is set (enabled and homed act when clear).
        set: bool,
    },
    /// A count against its limit (TX drops in one second, deadline misses in a row).
    Count {
        /// The count.
        count: u32,
        /// The limit it exceeded or reached.
        limit: u32,
    },
    /// The bus state.
    Bus {
        /// What the backend reported.
        state: BusHealth,
    },
}

/// One thing the supervisor noticed in a tick: SPEC §9's `{detected_t_s, arm, reason, action}` plus what it
/// measured. Emitted once when a condition starts (or starts to matter in the current state), not every tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Event {
    /// Detection time, ns.
    pub t_ns: u64,
    /// Which arm.
    pub arm: ArmTag,
    /// Why.
    pub reason: Reason,
    /// What was done.
    pub action: Action,
    /// What was measured.
    pub detail: Detail,
}

impl Event {
    const PLACEHOLDER: Event =
        Event { t_ns: 0, arm: ArmTag::None, reason: Reason::Stopped, action: Action::Warn, detail: Detail::None };

    /// Whether the report's `stop_latency_s` / `stop_decel_latency_s` can be measured for this event: not when
    /// nothing can be sent (bus-off, SPEC §5). The "already still" case is the report writer's to decide.
    pub fn stop_latency_applies(&self) -> bool {
        !matches!(self.reason, Reason::BusOff)
    }
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {} ({})", self.arm, self.reason, self.action)?;
        match self.detail {
            Detail::None => Ok(()),
            Detail::Age { age_ns: Some(age), limit_ns } => {
                write!(f, ": joint feedback {:.1} ms old (limit {:.1} ms)", age as f64 * 1e-6, limit_ns as f64 * 1e-6)
            }
            Detail::Age { age_ns: None, .. } => write!(f, ": no joint feedback received"),
            Detail::Joint { joint, value, limit } => write!(f, ": J{joint} {value:.4} beyond {limit:.4}"),
            Detail::Frozen { elapsed_ns } => {
                write!(f, ": all joints bit-identical for {:.0} ms while commanded to move", elapsed_ns as f64 * 1e-6)
            }
            Detail::ArmStatus { code } => {
                write!(f, ": 0x2A1 status 0x{code:02X} ({})", super::tables::arm_status_rule(code).name)
            }
            Detail::ControlMode { mode } => write!(f, ": 0x2A1 control mode 0x{mode:02X}, not CAN command (0x01)"),
            Detail::JointBit { joint, bit, set } => {
                write!(f, ": J{joint} bit {bit} {}", if set { "set" } else { "clear" })
            }
            Detail::GripperBit { bit, set } => {
                let name = super::tables::GRIPPER_STATUS_RULES[usize::from(bit & 7)].name;
                write!(f, ": gripper {name} {}", if set { "set" } else { "clear" })
            }
            Detail::Count { count, limit } => write!(f, ": {count} (limit {limit})"),
            Detail::Bus { state } => write!(f, ": bus {state:?}"),
        }
    }
}

/// How many events one tick can carry. More are counted in [`Events::dropped`]; the first ones (the causes) are
/// kept.
pub const EVENT_CAPACITY: usize = 48;

/// The events of one tick, in a fixed-capacity buffer.
#[derive(Clone, Copy, Debug)]
pub struct Events {
    buf: [Event; EVENT_CAPACITY],
    len: usize,
    dropped: u32,
}

impl Events {
    pub(crate) const fn new() -> Self {
        Self { buf: [Event::PLACEHOLDER; EVENT_CAPACITY], len: 0, dropped: 0 }
    }

    pub(crate) fn clear(&mut self) {
        self.len = 0;
        self.dropped = 0;
    }

    pub(crate) fn push(&mut self, event: Event) {
        if self.len < EVENT_CAPACITY {
            self.buf[self.len] = event;
            self.len += 1;
        } else {
            self.dropped = self.dropped.saturating_add(1);
        }
    }

    /// This tick's events, in the order they were detected (left arm's before right's, then pair-wide ones).
    pub fn as_slice(&self) -> &[Event] {
        &self.buf[..self.len]
    }

    /// How many did not fit.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }
}

/// A change of the pair's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// When, ns.
    pub t_ns: u64,
    /// The state before.
    pub from: State,
    /// The state after.
    pub to: State,
    /// The arm that caused it ([`ArmTag::None`] for pair-wide causes and operator commands).
    pub arm: ArmTag,
    /// Why.
    pub reason: Reason,
    /// The safety action it carries out; `None` for operator commands and progress (start, enabled, stopped).
    pub action: Option<Action>,
}

impl fmt::Display for Transition {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} → {} ({}, {}", self.from, self.to, self.arm, self.reason)?;
        match self.action {
            Some(action) => write!(f, ", {action})"),
            None => f.write_str(")"),
        }
    }
}

/// A command from the operator API or a signal (SPEC §9 `[[operator]]`; `speed:<x>` is the executor's).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum OperatorCommand {
    /// Enable (from Disabled) or run the policy (from Holding).
    Start,
    /// Protective stop to Holding.
    Stop,
    /// Firmware e-stop of both arms.
    Estop,
    /// Leave Faulted, or ask to leave EmergencyStopped (then `Confirm`).
    Reset,
    /// Confirm the e-stop reset: the arms lose power and drop before re-enabling.
    Confirm,
    /// Shut down from the operator API: park, disable, exit.
    Park,
    /// SIGINT or SIGTERM: the same shutdown.
    Signal,
}

/// How the daemon's "Entering Holding" for one arm stands (read only in Enabling).
///
/// Contract: on the tick whose output first says [`Motion::Enable`], the daemon (re)starts both arms' sequences
/// and reports `Pending` from the next tick on; it calls [`super::StartupGate::check`] for both arms before
/// stepping either sequence, so `Refused` means nothing was sent to either arm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum EnableReport {
    /// Still going (or not started this tick).
    #[default]
    Pending,
    /// Enabled and settled on the measured pose.
    Done,
    /// Refused by start-up gating before anything was sent to either arm (the daemon gates both arms before
    /// stepping either sequence); the reason is the refusal's, e.g. `zero_variant_mismatch`.
    Refused(Reason),
    /// Failed after frames were sent (`enable_timeout`, ...): the arm may be partly powered.
    Failed(Reason),
}

/// One follower's part of a tick's input: plain values the daemon copies from its feedback state and codec.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ArmInput {
    /// Age of the assembled joint feedback (the oldest of 0x2A5–0x2A7), ns; `None` if none ever arrived.
    pub joint_feedback_age_ns: Option<u64>,
    /// Age of the oldest of 0x251–0x256 (motor position and current), ns; `None` if none ever arrived.
    pub motor_feedback_age_ns: Option<u64>,
    /// Measured joint angles (0x2A5–0x2A7), firmware coordinates, rad.
    pub q_meas_rad: [f64; JOINT_COUNT],
    /// The joint command sent this tick (unquantized), rad.
    pub q_cmd_rad: [f64; JOINT_COUNT],
    /// Its velocity, rad/s.
    pub qd_cmd_rad_s: [f64; JOINT_COUNT],
    /// Motor positions (0x251–0x256 bytes 4–7), rad.
    pub motor_position_rad: [f64; JOINT_COUNT],
    /// Motor currents (0x251–0x256 bytes 2–3, signed), A.
    pub current_a: [f64; JOINT_COUNT],
    /// 0x2A1 byte 0 (control mode).
    pub control_mode: u8,
    /// 0x2A1 byte 1 (arm status code).
    pub arm_status: u8,
    /// 0x2A1 byte 6: bit i = J(i+1) angle over limit.
    pub angle_limit_bits: u8,
    /// 0x2A1 byte 7: bit i = J(i+1) communication error.
    pub comm_error_bits: u8,
    /// 0x261–0x266 byte 5 per joint.
    pub driver_status: [u8; JOINT_COUNT],
    /// 0x2A8 byte 6.
    pub gripper_status: u8,
    /// The bus.
    pub bus: BusHealth,
    /// The bus backend's cumulative `tx_dropped` counter (the supervisor differences it).
    pub tx_dropped_total: u64,
    /// A distance at the measured configuration involving this arm is below d_safe/2 (SPEC §5).
    pub measured_distance_violation: bool,
    /// Command sanity rejected this arm's command this tick.
    pub sanity_rejected: bool,
}

/// One tick's input.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SupervisorInput {
    /// Now, ns. Must not decrease; a decrease counts as no time passing.
    pub t_ns: u64,
    /// Left, right.
    pub arms: [ArmInput; 2],
    /// This tick overran its deadline.
    pub deadline_missed: bool,
    /// The executor had no reference this tick (only meaningful in Running).
    pub starved: bool,
    /// The projection QP failed this tick.
    pub solver_failed: bool,
    /// The third-person camera has failed.
    pub camera_lost: bool,
    /// A non-real-time thread panicked (caught by `catch_unwind`).
    pub thread_panicked: bool,
    /// At most one operator command or signal per tick.
    pub operator: Option<OperatorCommand>,
    /// Per arm, how "Entering Holding" stands (read only in Enabling).
    pub enable: [EnableReport; 2],
}

/// What the daemon must do with the arms this tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Motion {
    /// Send no targets (Disabled, EmergencyStopped).
    Nothing,
    /// Step "Entering Holding"; after an e-stop, the supervised reset first (0x150 `02`: the arms drop, then
    /// at least two enable frames).
    Enable {
        /// Whether the reset frame comes first.
        reset_first: bool,
    },
    /// Stream the hold target.
    Hold,
    /// Follow the executor's reference.
    Track,
    /// Protective stop: decelerate to zero (stop_accel/stop_jerk, through the projection), freeze the gripper,
    /// then keep holding where it stopped.
    Stop,
    /// Move to the park pose through the full safety layer.
    Park,
    /// Disable both arms (0x471 … 0x01): they are at the park pose. Repeated until the daemon exits.
    Disable,
}

/// An active protective stop and its first cause.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ProtectiveStop {
    /// The arm that caused it.
    pub arm: ArmTag,
    /// Its reason.
    pub reason: Reason,
    /// Latched (ends in Holding, needs `start`) or transient (resumes by itself).
    pub latched: bool,
    /// When it began, ns.
    pub since_ns: u64,
}

/// How the process must end, once decided (sticky).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exit {
    /// 0: parked and disabled (or never enabled). 3: the arms are still powered.
    pub code: u8,
}

impl Exit {
    /// Whether the arms are left enabled (exit 3).
    pub const fn arms_still_powered(self) -> bool {
        self.code != 0
    }
}

impl fmt::Display for Exit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.arms_still_powered() {
            write!(
                f,
                "exit {}: arms are still powered (holding their last target); support them before disabling",
                self.code
            )
        } else {
            write!(f, "exit {}: arms parked and disabled", self.code)
        }
    }
}

/// Why an operator command was not carried out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RefusalWhy {
    /// The command means nothing in this state (e.g. `start` while Faulted: `reset` first).
    NotInThisState(State),
    /// A stop or fault condition is still active.
    ConditionActive {
        /// Its arm.
        arm: ArmTag,
        /// Its reason.
        reason: Reason,
    },
    /// `confirm` without a preceding `reset`.
    NoResetPending,
    /// The protective stop is still decelerating.
    StillStopping,
    /// A shutdown is in progress.
    ShuttingDown,
}

/// An operator command that was refused, with what to do instead.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CommandRefusal {
    /// The command.
    pub command: OperatorCommand,
    /// Why.
    pub why: RefusalWhy,
}

impl fmt::Display for CommandRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let cmd = match self.command {
            OperatorCommand::Start => "start",
            OperatorCommand::Stop => "stop",
            OperatorCommand::Estop => "estop",
            OperatorCommand::Reset => "reset",
            OperatorCommand::Confirm => "confirm",
            OperatorCommand::Park => "park",
            OperatorCommand::Signal => "signal",
        };
        match self.why {
            RefusalWhy::NotInThisState(State::Faulted) => {
                write!(f, "{cmd} refused: the pair is Faulted; find the fault in the log, then `reset`")
            }
            RefusalWhy::NotInThisState(State::EmergencyStopped) => write!(
                f,
                "{cmd} refused: the pair is EmergencyStopped; support the arms, then `reset` and `confirm` \
                 (the arms lose power and drop)"
            ),
            RefusalWhy::NotInThisState(state) => write!(f, "{cmd} refused: it does nothing in state {state}"),
            RefusalWhy::ConditionActive { arm, reason } => {
                write!(f, "{cmd} refused: {reason} on {arm} is still active; clear it first")
            }
            RefusalWhy::NoResetPending => write!(f, "confirm refused: send `reset` first, then `confirm`"),
            RefusalWhy::StillStopping => {
                write!(f, "{cmd} refused: the protective stop is still decelerating; retry when the arms are still")
            }
            RefusalWhy::ShuttingDown => write!(f, "{cmd} refused: shutting down"),
        }
    }
}

/// What one tick decided. Returned by reference from [`super::Supervisor::step`] and overwritten next tick.
#[derive(Clone, Copy, Debug)]
pub struct SupervisorOutput {
    /// The tick's time, ns.
    pub t_ns: u64,
    /// The state after this tick.
    pub state: State,
    /// The state change of this tick, if any (at most one per tick).
    pub transition: Option<Transition>,
    /// The protective stop the daemon must run (Running/Parking transient, Stopping, Faulted), if any.
    pub protective_stop: Option<ProtectiveStop>,
    /// What to send.
    pub motion: Motion,
    /// Keep the gripper command where it is (during a protective stop, SPEC §5 "Protective stop").
    pub freeze_gripper: bool,
    /// Send the firmware e-stop (0x150 `01`) to this arm this tick (repeated until the arm reports it).
    pub send_firmware_estop: [bool; 2],
    /// Send the gripper clear-error (0x159 code 0x03) this tick: only on an operator reset.
    pub gripper_clear_error: bool,
    /// Write the flight recorder (every fault, e-stop and thread panic).
    pub write_flight_recorder: bool,
    /// A `reset` in EmergencyStopped is waiting for `confirm`: tell the operator the arms will drop.
    pub awaiting_reset_confirmation: bool,
    /// The operator command of this tick that was refused, with why.
    pub command_refused: Option<CommandRefusal>,
    /// How the process must end, once a shutdown has decided it (sticky).
    pub exit: Option<Exit>,
    /// This tick's events.
    pub events: Events,
}

impl SupervisorOutput {
    pub(crate) const fn new(state: State) -> Self {
        Self {
            t_ns: 0,
            state,
            transition: None,
            protective_stop: None,
            motion: Motion::Nothing,
            freeze_gripper: false,
            send_firmware_estop: [false; 2],
            gripper_clear_error: false,
            write_flight_recorder: false,
            awaiting_reset_confirmation: false,
            command_refused: None,
            exit: None,
            events: Events::new(),
        }
    }
}
