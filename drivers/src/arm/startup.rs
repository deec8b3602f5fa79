//! Start-up of a follower that cannot move it: the queries, "Entering Holding", and the supervised reset.
//!
//! Each sequence is stepped once per control tick with the time and the latest feedback, and writes
//! the frames of that tick into a [`TxBatch`]: no threads, no allocation, deterministic in simulated
//! time. Before the arm is enabled it is sent the measured pose as its target, before and after every
//! enable frame, so that no target left from an earlier run can execute (the arm has no command
//! watchdog and holds its last target forever).

use core::fmt;
use std::time::Duration;

use super::commands::{
    CommandError, TxBatch, emergency_stop, enable_all, firmware_query, gripper_command, gripper_params_query,
    limit_query, mode_move_j, push_joint_targets, reset_drops_arm,
};

use super::feedback::{FirmwareJointLimits, FollowerFeedback};
use crate::protocol::{
    ArmStatusCode, ControlMode, FirmwareProfile, FirmwareVersion, GripperCode, LimitQueryKind, Message,
};
use crate::time::MonoTime;

// ---------------------------------------------------------------------------------------------
// Queries.

/// What the start-up queries learned.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryResults {
    pub firmware: FirmwareVersion,
    pub limits: [FirmwareJointLimits; 6],
    /// 0x47E byte 1; 0 means the gripper was never configured.
    pub gripper_max_stroke_m: f64,
}

/// What did not answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QueryTimeout {
    pub firmware: bool,
    /// Bit i set: joint i+1 sent no 0x473.
    pub limits_missing: u8,
    pub gripper_params: bool,
}

impl fmt::Display for QueryTimeout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut parts = Vec::new();
        if self.firmware {
            parts.push("firmware version (0x4AF)".to_string());
        }
        if self.limits_missing != 0 {
            let joints: Vec<String> =
                (0..6).filter(|i| self.limits_missing & (1 << i) != 0).map(|i| format!("J{}", i + 1)).collect();
            parts.push(format!("joint limits (0x473) of {}", joints.join(", ")));
        }
        if self.gripper_params {
            parts.push("gripper parameters (0x47E)".to_string());
        }
        write!(
            f,
            "the arm did not answer: {}. Check that it is powered, in follower mode (0x470 0xFC) and on this bus",
            parts.join("; ")
        )
    }
}

impl std::error::Error for QueryTimeout {}

/// Timing of the start-up queries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QueryConfig {
    /// Re-send unanswered queries this often (the SDK needs ~25 ms for the firmware reply).
    pub retry: Duration,
    pub timeout: Duration,
}

impl Default for QueryConfig {
    fn default() -> Self {
        QueryConfig { retry: Duration::from_millis(100), timeout: Duration::from_secs(2) }
    }
}

/// Asks for firmware, limits, accelerations and gripper parameters until all have answered.
#[derive(Debug, Clone)]
pub struct StartupQueries {
    config: QueryConfig,
    started: Option<MonoTime>,
    last_sent: Option<MonoTime>,
}

/// The outcome of one step.
#[derive(Debug, Clone, PartialEq)]
pub enum Step<T, E> {
    /// Not done; send this tick's frames and step again next tick.
    Pending,
    Done(T),
    Failed(E),
}

impl StartupQueries {
    pub fn new(config: QueryConfig) -> StartupQueries {
        StartupQueries { config, started: None, last_sent: None }
    }

    fn missing(fb: &FollowerFeedback) -> QueryTimeout {
        let mut limits_missing = 0u8;
        for (i, l) in fb.motor_limits.iter().enumerate() {
            if l.is_none() {
                limits_missing |= 1 << i;
            }
        }
        QueryTimeout {
            firmware: fb.firmware_version().is_none(),
            limits_missing,
            gripper_params: fb.gripper_params.is_none(),
        }
    }

    /// One tick. `feedback` must be fed with everything received so far. Call
    /// `feedback.firmware_stream.reset()` before the first step if feedback was fed before.
    pub fn step(
        &mut self,
        now: MonoTime,
        fb: &FollowerFeedback,
        batch: &mut TxBatch,
    ) -> Result<Step<QueryResults, QueryTimeout>, CommandError> {
        let started = *self.started.get_or_insert(now);
        let missing = Self::missing(fb);
        if !missing.firmware
            && missing.limits_missing == 0
            && !missing.gripper_params
            && let (Some(firmware), Some(limits), Some(params)) =
                (fb.firmware_version(), fb.firmware_limits(), fb.gripper_params)
        {
            return Ok(Step::Done(QueryResults { firmware, limits, gripper_max_stroke_m: params.value.max_stroke_m }));
        }
        if now.saturating_since(started) >= self.config.timeout {
            return Ok(Step::Failed(missing));
        }
        let due = self.last_sent.is_none_or(|t| now.saturating_since(t) >= self.config.retry);
        if due {
            self.last_sent = Some(now);
            if missing.firmware {
                batch.push(firmware_query())?;
            }
            for i in 0..6 {
                if missing.limits_missing & (1 << i) != 0 {
                    batch.push(limit_query(i, LimitQueryKind::AngleAndMaxSpeed))?;
                }
                if fb.motor_max_accel[i].is_none() {
                    batch.push(limit_query(i, LimitQueryKind::MaxAccel))?;
                }
            }
            if missing.gripper_params {
                batch.push(gripper_params_query())?;
            }
        }
        Ok(Step::Pending)
    }
}

// ---------------------------------------------------------------------------------------------
// Limits.

/// Why the firmware limits cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LimitsError {
    /// min ≥ max (a user saw all limits corrupted to min = max = −0.1°).
    Inverted { joint: usize, min_rad: f64, max_rad: f64 },
    /// The firmware and the asset (URDF) disagree by more than the tolerance.
    Disagree { joint: usize, bound: &'static str, firmware_rad: f64, asset_rad: f64 },
}

impl fmt::Display for LimitsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LimitsError::Inverted { joint, min_rad, max_rad } => write!(
                f,
                "J{joint} firmware limits are corrupt (min {min_rad:.4} rad ≥ max {max_rad:.4} rad); restore factory \
                 limits (0x477 byte 1 = 0x02) and check them with `hvla commission`"
            ),
            LimitsError::Disagree { joint, bound, firmware_rad, asset_rad } => write!(
                f,
                "J{joint} firmware {bound} limit {firmware_rad:.4} rad is more than 1° from the URDF's {asset_rad:.4} \
                 rad; restore factory limits or correct the asset"
            ),
        }
    }
}

impl std::error::Error for LimitsError {}

/// Hard limits = asset limits ∩ firmware limits, compared as they are (both firmware coordinates).
/// Refuses inverted limits and a disagreement beyond `tolerance_rad` (1° by SPEC).
pub fn hard_limits(
    firmware: &[FirmwareJointLimits; 6],
    asset_min_max_rad: &[(f64, f64); 6],
    tolerance_rad: f64,
) -> Result<[(f64, f64); 6], LimitsError> {
    let mut out = [(0.0, 0.0); 6];
    for i in 0..6 {
        let fw = firmware[i];
        let (amin, amax) = asset_min_max_rad[i];
        // NaN compares as neither, and counts as inverted too.
        if fw.min_rad.partial_cmp(&fw.max_rad) != Some(core::cmp::Ordering::Less) {
            return Err(LimitsError::Inverted { joint: i + 1, min_rad: fw.min_rad, max_rad: fw.max_rad });
        }
        if (fw.min_rad - amin).abs() > tolerance_rad {
            return Err(LimitsError::Disagree {
                joint: i + 1,
                bound: "lower",
                firmware_rad: fw.min_rad,
                asset_rad: amin,
            });
        }
        if (fw.max_rad - amax).abs() > tolerance_rad {
            return Err(LimitsError::Disagree {
                joint: i + 1,
                bound: "upper",
                firmware_rad: fw.max_rad,
                asset_rad: amax,
            });
        }
        out[i] = (fw.min_rad.max(amin), fw.max_rad.min(amax));
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Entering Holding.

/// Settings of "Entering Holding" (SPEC section 5), named as in the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnableConfig {
    /// Joint feedback must be younger than this to start (20 ms).
    pub fresh_feedback: Duration,
    /// Re-send the enable frame this often until all six drivers report enabled (10 ms, as the SDK demos).
    pub enable_retry: Duration,
    /// Give up enabling after this long.
    pub enable_timeout: Duration,
    /// Enable frames to send at least (2 after a reset: the maintainer says "at least twice").
    pub min_enable_frames: u8,
    /// 0x151 speed during the ramp [startup_speed_pct].
    pub startup_speed_pct: u8,
    /// [startup_ramp_s].
    pub startup_ramp: Duration,
    /// Leave Enabling when |q_cmd − q_meas|∞ is below this (2e-3 rad).
    pub settle_tolerance_rad: f64,
    /// The measured pose is moved into the hard limits by at most this (0.01 rad).
    pub max_clamp_rad: f64,
    /// Gripper effort while holding the measured stroke.
    pub gripper_effort_n_m: f64,
}

impl Default for EnableConfig {
    fn default() -> Self {
        EnableConfig {
            fresh_feedback: Duration::from_millis(20),
            enable_retry: Duration::from_millis(10),
            enable_timeout: Duration::from_secs(2),
            min_enable_frames: 1,
            startup_speed_pct: 10,
            startup_ramp: Duration::from_secs(1),
            settle_tolerance_rad: 2e-3,
            max_clamp_rad: 0.01,
            gripper_effort_n_m: 1.0,
        }
    }
}

/// Checks the supervisor makes before enabling (limits sane, zero variant confirmed, gripper
/// configured); the driver asks them at the start and refuses with their reason.
pub trait EnableGate {
    fn check(&self, feedback: &FollowerFeedback) -> Result<(), EnableError>;
}

/// A gate with no checks, for tools and tests that check elsewhere.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoGate;

impl EnableGate for NoGate {
    fn check(&self, _: &FollowerFeedback) -> Result<(), EnableError> {
        Ok(())
    }
}

/// Why the arm was not enabled. Each names the SPEC section 9 reason it maps to.
#[derive(Debug, Clone, PartialEq)]
pub enum EnableError {
    /// No joint feedback younger than `fresh_feedback` (reason `feedback_stale`).
    FeedbackStale,
    /// 0x2A1 reports a status other than normal (reason `firmware_status`).
    ArmStatus(ArmStatusCode),
    /// The arm is in teach (drag) mode (reason `firmware_status`).
    TeachMode,
    /// Limits refused (reason `limits_invalid`).
    Limits(LimitsError),
    /// The FK of the measured joints and the arm's end pose disagree (reason `zero_variant_mismatch`).
    ZeroVariantMismatch { detail: String },
    /// The gripper reports max stroke 0 (reason `gripper_fault`).
    GripperNotConfigured,
    /// Drivers did not report enabled, or the arm did not settle, in time (reason `enable_timeout`).
    Timeout { not_enabled_joints: u8, settle_error_rad: Option<f64> },
    /// A start-up check of the supervisor refused (`feedback_disagree`, `driver_fault`, ...): its SPEC
    /// section 9 reason and the message for the operator, passed through as they are.
    Refused { reason: &'static str, message: String },
    /// A command could not be built (a bug).
    Command(CommandError),
}

impl EnableError {
    /// The SPEC section 9 reason.
    pub fn reason(&self) -> &'static str {
        match self {
            EnableError::FeedbackStale => "feedback_stale",
            EnableError::ArmStatus(_) | EnableError::TeachMode => "firmware_status",
            EnableError::Limits(_) => "limits_invalid",
            EnableError::ZeroVariantMismatch { .. } => "zero_variant_mismatch",
            EnableError::GripperNotConfigured => "gripper_fault",
            EnableError::Timeout { .. } => "enable_timeout",
            EnableError::Refused { reason, .. } => reason,
            EnableError::Command(_) => "sanity_reject",
        }
    }
}

impl fmt::Display for EnableError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EnableError::FeedbackStale => {
                write!(f, "no fresh joint feedback (0x2A5–0x2A7): is the arm powered and on this bus?")
            }
            EnableError::ArmStatus(code) => write!(f, "the arm reports status {code:?}; clear it before enabling"),
            EnableError::TeachMode => {
                write!(f, "the arm is in teach (drag) mode; leave it (it needs a reset) before enabling")
            }
            EnableError::Limits(e) => e.fmt(f),
            EnableError::ZeroVariantMismatch { detail } => write!(f, "zero variant mismatch: {detail}"),
            EnableError::GripperNotConfigured => {
                write!(f, "configure the gripper (0x47D): it reports a max stroke of 0")
            }
            EnableError::Timeout { not_enabled_joints, settle_error_rad } => {
                if *not_enabled_joints != 0 {
                    let joints: Vec<String> =
                        (0..6).filter(|i| not_enabled_joints & (1 << i) != 0).map(|i| format!("J{}", i + 1)).collect();
                    write!(
                        f,
                        "joints {} did not report enabled in time; check the arm's power and e-stop",
                        joints.join(", ")
                    )
                } else {
                    write!(
                        f,
                        "the arm did not settle on the measured pose (error {:.4} rad); check for a blocked joint",
                        settle_error_rad.unwrap_or(f64::NAN)
                    )
                }
            }
            EnableError::Refused { message, .. } => f.write_str(message),
            EnableError::Command(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for EnableError {}

impl From<CommandError> for EnableError {
    fn from(e: CommandError) -> Self {
        EnableError::Command(e)
    }
}

impl From<super::commands::BatchFull> for EnableError {
    fn from(e: super::commands::BatchFull) -> Self {
        EnableError::Command(e.into())
    }
}

fn push_message(batch: &mut TxBatch, message: Message, profile: &FirmwareProfile) -> Result<(), CommandError> {
    batch.push(message.encode(profile)?)?;
    Ok(())
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum EnablePhase {
    Start,
    Enabling { since: MonoTime, last_enable: Option<MonoTime>, sent: u8 },
    GripperClearError { ramp_start: MonoTime },
    Ramp { ramp_start: MonoTime },
    Settle { since: MonoTime },
}

/// What "Entering Holding" ends with: the target the arm is holding.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Holding {
    pub hold_q_rad: [f64; 6],
    pub gripper_stroke_m: f64,
}

/// "Entering Holding" for one follower.
#[derive(Debug, Clone)]
pub struct EnableSequence {
    config: EnableConfig,
    hard_limits: [(f64, f64); 6],
    phase: EnablePhase,
    hold: Option<Holding>,
}

impl EnableSequence {
    /// `hard_limits` from [`hard_limits`] (firmware coordinates).
    pub fn new(config: EnableConfig, hard_limits: [(f64, f64); 6]) -> EnableSequence {
        EnableSequence { config, hard_limits, phase: EnablePhase::Start, hold: None }
    }

    /// The target being sent (the measured pose, clamped into the limits), once chosen.
    pub fn hold(&self) -> Option<Holding> {
        self.hold
    }

    fn clamp_into_limits(&self, q: &[f64; 6]) -> [f64; 6] {
        let mut out = *q;
        for i in 0..6 {
            let (lo, hi) = self.hard_limits[i];
            let inside = q[i].clamp(lo, hi);
            out[i] = q[i] + (inside - q[i]).clamp(-self.config.max_clamp_rad, self.config.max_clamp_rad);
        }
        out
    }

    fn push_hold(
        &self,
        hold: &Holding,
        code: GripperCode,
        batch: &mut TxBatch,
        profile: &FirmwareProfile,
    ) -> Result<(), CommandError> {
        push_joint_targets(batch, &hold.hold_q_rad, profile)?;
        push_message(batch, gripper_command(hold.gripper_stroke_m, self.config.gripper_effort_n_m, code), profile)
    }

    /// A tick of holding at low speed: the targets, MOVE J at startup speed, the gripper enabled.
    fn push_holding_tick(
        &self,
        hold: &Holding,
        batch: &mut TxBatch,
        profile: &FirmwareProfile,
    ) -> Result<(), CommandError> {
        push_joint_targets(batch, &hold.hold_q_rad, profile)?;
        push_message(batch, mode_move_j(self.config.startup_speed_pct), profile)?;
        push_message(
            batch,
            gripper_command(hold.gripper_stroke_m, self.config.gripper_effort_n_m, GripperCode::Enable),
            profile,
        )
    }

    /// One tick.
    pub fn step(
        &mut self,
        now: MonoTime,
        fb: &FollowerFeedback,
        gate: &dyn EnableGate,
        profile: &FirmwareProfile,
        batch: &mut TxBatch,
    ) -> Step<Holding, EnableError> {
        match self.step_inner(now, fb, gate, profile, batch) {
            Ok(step) => step,
            Err(e) => Step::Failed(e),
        }
    }

    fn step_inner(
        &mut self,
        now: MonoTime,
        fb: &FollowerFeedback,
        gate: &dyn EnableGate,
        profile: &FirmwareProfile,
        batch: &mut TxBatch,
    ) -> Result<Step<Holding, EnableError>, EnableError> {
        let c = self.config;
        match self.phase {
            EnablePhase::Start => {
                let joints = fb.joints_fresh(now, c.fresh_feedback).ok_or(EnableError::FeedbackStale)?;
                let status = fb.arm_status.ok_or(EnableError::FeedbackStale)?.value;
                if status.control_mode == ControlMode::Teach {
                    return Err(EnableError::TeachMode);
                }
                if status.arm_status != ArmStatusCode::Normal {
                    return Err(EnableError::ArmStatus(status.arm_status));
                }
                gate.check(fb)?;
                let stroke = fb.gripper_stroke_m().ok_or(EnableError::FeedbackStale)?;
                let hold =
                    Holding { hold_q_rad: self.clamp_into_limits(&joints.q_rad), gripper_stroke_m: stroke.max(0.0) };
                self.hold = Some(hold);
                self.phase = EnablePhase::Enabling { since: now, last_enable: None, sent: 0 };
                self.step_inner(now, fb, gate, profile, batch)
            }
            EnablePhase::Enabling { since, last_enable, sent } => {
                let hold = self.hold.ok_or(EnableError::FeedbackStale)?;
                if sent >= c.min_enable_frames && fb.all_joints_enabled_since(since) {
                    // Gripper: clear error (0x02) first, then enable (0x01), as the SDK demos do.
                    self.push_hold(&hold, GripperCode::DisableClearError, batch, profile)?;
                    self.phase = EnablePhase::GripperClearError { ramp_start: now };
                    return Ok(Step::Pending);
                }
                if now.saturating_since(since) >= c.enable_timeout {
                    return Err(EnableError::Timeout {
                        not_enabled_joints: fb.joints_not_enabled_since(since),
                        settle_error_rad: None,
                    });
                }
                if last_enable.is_none_or(|t| now.saturating_since(t) >= c.enable_retry) {
                    // The measured pose before and after the enable frame: nothing stale can run.
                    self.push_hold(&hold, GripperCode::Disable, batch, profile)?;
                    batch.push(enable_all())?;
                    self.push_hold(&hold, GripperCode::Disable, batch, profile)?;
                    self.phase = EnablePhase::Enabling { since, last_enable: Some(now), sent: sent.saturating_add(1) };
                } else {
                    self.push_hold(&hold, GripperCode::Disable, batch, profile)?;
                }
                Ok(Step::Pending)
            }
            EnablePhase::GripperClearError { ramp_start } => {
                let hold = self.hold.ok_or(EnableError::FeedbackStale)?;
                self.push_hold(&hold, GripperCode::Enable, batch, profile)?;
                push_message(batch, mode_move_j(c.startup_speed_pct), profile)?;
                self.phase = EnablePhase::Ramp { ramp_start };
                Ok(Step::Pending)
            }
            EnablePhase::Ramp { ramp_start } => {
                let hold = self.hold.ok_or(EnableError::FeedbackStale)?;
                self.push_holding_tick(&hold, batch, profile)?;
                if now.saturating_since(ramp_start) >= c.startup_ramp {
                    self.phase = EnablePhase::Settle { since: now };
                }
                Ok(Step::Pending)
            }
            EnablePhase::Settle { since } => {
                let hold = self.hold.ok_or(EnableError::FeedbackStale)?;
                self.push_holding_tick(&hold, batch, profile)?;
                let error = fb
                    .joints_fresh(now, c.fresh_feedback)
                    .map(|j| (0..6).map(|i| (j.q_rad[i] - hold.hold_q_rad[i]).abs()).fold(0.0, f64::max));
                if error.is_some_and(|e| e < c.settle_tolerance_rad) {
                    return Ok(Step::Done(hold));
                }
                if now.saturating_since(since) >= c.enable_timeout {
                    return Err(EnableError::Timeout { not_enabled_joints: 0, settle_error_rad: error });
                }
                Ok(Step::Pending)
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// E-stop and reset.

/// Puts the firmware e-stop frame into the batch (0x150 `01`).
pub fn push_emergency_stop(batch: &mut TxBatch) -> Result<(), CommandError> {
    batch.push(emergency_stop())?;
    Ok(())
}

/// The operator's confirmation that the arm may drop (it is supported or parked). Only an operator
/// command creates one; nothing in hvla makes it up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResetConfirmation {
    _private: (),
}

impl ResetConfirmation {
    /// The operator confirmed that the arm is supported and may lose power.
    pub fn operator_confirmed_arm_may_drop() -> ResetConfirmation {
        ResetConfirmation { _private: () }
    }
}

/// The supervised reset: 0x150 `02` (the arm loses power and drops), then "Entering Holding" with at
/// least two enable frames, as the maintainer prescribes.
#[derive(Debug, Clone)]
pub struct ResetSequence {
    reset_sent: bool,
    settle_until: Option<MonoTime>,
    enable: EnableSequence,
}

impl ResetSequence {
    /// `settle` is how long to wait after the reset frame before enabling (the arm must report again).
    pub fn new(
        _confirmation: ResetConfirmation,
        mut config: EnableConfig,
        hard_limits: [(f64, f64); 6],
        settle: Duration,
        now: MonoTime,
    ) -> ResetSequence {
        config.min_enable_frames = config.min_enable_frames.max(2);
        ResetSequence {
            reset_sent: false,
            settle_until: Some(now + settle),
            enable: EnableSequence::new(config, hard_limits),
        }
    }

    pub fn step(
        &mut self,
        now: MonoTime,
        fb: &FollowerFeedback,
        gate: &dyn EnableGate,
        profile: &FirmwareProfile,
        batch: &mut TxBatch,
    ) -> Step<Holding, EnableError> {
        if !self.reset_sent {
            self.reset_sent = true;
            if let Err(e) = batch.push(reset_drops_arm()) {
                return Step::Failed(EnableError::Command(e.into()));
            }
            return Step::Pending;
        }
        if self.settle_until.is_some_and(|t| now < t) {
            return Step::Pending;
        }
        self.settle_until = None;
        self.enable.step(now, fb, gate, profile, batch)
    }
}

/// Whether a frame is one of the host commands that carry a motion target (for tests and audits).
pub fn is_motion_target(message: &Message) -> bool {
    matches!(
        message,
        Message::JointTarget12(_)
            | Message::JointTarget34(_)
            | Message::JointTarget56(_)
            | Message::CartesianTargetXy(_)
            | Message::CartesianTargetZRoll(_)
            | Message::CartesianTargetPitchYaw(_)
            | Message::MitJointCommand(..)
    )
}
