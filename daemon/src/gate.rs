//! The daemon's start-up gate: the driver's `EnableGate` over the supervisor's pure `StartupGate::check` (SPEC section 5, "Entering Holding"), filled from one follower's feedback.
//!
//! [`SupervisorEnableGate::check_at`] copies what the supervisor judges out of a [`FollowerFeedback`]
//! (feedback ages, joint angles, motor positions, the reported end pose, status bytes, firmware limits,
//! gripper max stroke) into an [`EnableCheckInput`] and runs the supervisor's check for the zero variant the
//! firmware version selects (or the one the config fixes). Every refusal keeps the supervisor's SPEC
//! section 9 reason ([`GateRefusal::reason`], for `EnableReport::Refused`), and becomes the driver's
//! [`EnableError`]: the specific variant where the driver has one for the same condition (so a condition looks
//! the same whoever caught it), else `EnableError::Refused` with the supervisor's operator message.
//!
//! **Time.** `EnableGate::check` has no time argument, so the gate holds the daemon's [`Clock`] and reads it
//! when it checks. Why a clock rather than a `set_now` the caller must remember: a stale "now" would make old
//! feedback look fresh, which is the one failure a freshness check must not have; the clock cannot go stale.
//! In simulation the clock is the `SimClock` the test steps, so results are as deterministic as the tick. The
//! daemon's own pre-check of both arms (SPEC: both gated before either sequence is stepped) uses
//! [`SupervisorEnableGate::check_at`] with the tick's time.
//!
//! Built once at start-up (both URDF variants loaded); a check allocates nothing unless it refuses (the
//! refusal's message).

use std::cell::Cell;
use std::fmt;
use std::sync::Arc;

use hvla_drivers::arm::{EnableError, EnableGate, FollowerFeedback, LimitsError};
use hvla_drivers::protocol::{ArmStatusCode, FirmwareVersion, ProtocolEnum, StatusBits};
use hvla_drivers::time::{Clock, MonoTime};
use hvla_safety::firmware::FirmwareVersion as SafetyFirmwareVersion;
use hvla_safety::kinematics::{ArmModel, ArmSide, JOINT_COUNT, ZeroVariant};
use hvla_safety::supervisor::{
    CommissioningProfile, EnableCheckInput, EnableCheckPassed, EnableRefusal, FeedbackKind, GateError, LimitProblem,
    Reason, StartupConfig, StartupGate,
};

/// Where the expected J2/J3 zero variant comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ZeroVariantChoice {
    /// The one the firmware version (0x4AF) selects: `UrdfOriginal` before S-V1.6-3, `Shifted2Deg` from it on.
    FromFirmware,
    /// The config fixes it (for an arm whose version string is known to mislead); FK still has to confirm it.
    Fixed(ZeroVariant),
}

/// Why the gate could not be built.
#[derive(Clone, Debug, PartialEq)]
pub enum EnableGateError {
    /// The two models must be one of each zero variant.
    SameVariant {
        /// The variant both have.
        variant: ZeroVariant,
    },
    /// The two models' joint limits differ: they were loaded from different URDFs.
    LimitsDiffer {
        /// The first joint that differs, 0-based.
        joint: usize,
    },
    /// The supervisor refused the settings or the profile.
    Startup(GateError),
}

impl fmt::Display for EnableGateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SameVariant { variant } => write!(
                f,
                "the start-up gate needs the arm model once per zero variant, got {variant:?} twice: load the URDF \
                 with ZeroVariant::UrdfOriginal and with ZeroVariant::Shifted2Deg"
            ),
            Self::LimitsDiffer { joint } => write!(
                f,
                "the two arm models disagree on J{} limits: load both zero variants from the same URDF",
                joint + 1
            ),
            Self::Startup(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for EnableGateError {}

/// Feedback the gate needs that has not arrived at all (the start-up queries have not finished, or the arm is
/// not reporting). Named rather than filled with a default that might pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MissingFeedback {
    /// No 0x2A1 arm status (`feedback_stale`).
    ArmStatus,
    /// No 0x261–0x266 driver status for these joints, bit 0 = J1 (`feedback_stale`).
    DriverStatus {
        /// Bit i set: J(i+1) missing.
        joints: u8,
    },
    /// No 0x2A8 gripper feedback (`feedback_stale`).
    GripperStatus,
    /// No 0x473 firmware limits for these joints, bit 0 = J1 (`limits_invalid`).
    FirmwareLimits {
        /// Bit i set: J(i+1) missing.
        joints: u8,
    },
    /// No 0x47E gripper parameters (`gripper_fault`).
    GripperParams,
    /// No complete 0x4AF firmware version, so the zero variant cannot be chosen (`zero_variant_mismatch`).
    FirmwareVersion,
}

fn joint_list(bits: u8) -> String {
    (0..JOINT_COUNT).filter(|i| bits & (1 << i) != 0).map(|i| format!("J{}", i + 1)).collect::<Vec<_>>().join(", ")
}

impl fmt::Display for MissingFeedback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::ArmStatus => write!(
                f,
                "not enabling: no arm status (0x2A1) received; is the arm powered, on this bus and in follower mode \
                 (0x470 0xFC)?"
            ),
            Self::DriverStatus { joints } => write!(
                f,
                "not enabling: no driver status (0x261–0x266) received for {}; wait for the 40 Hz feedback or \
                 check the arm's joint drivers",
                joint_list(joints)
            ),
            Self::GripperStatus => {
                write!(f, "not enabling: no gripper feedback (0x2A8) received; check that the gripper is connected")
            }
            Self::FirmwareLimits { joints } => write!(
                f,
                "not enabling: the firmware limits (0x473) of {} have not been read; run the start-up queries \
                 before enabling",
                joint_list(joints)
            ),
            Self::GripperParams => write!(
                f,
                "not enabling: the gripper parameters (0x47E) have not been read; run the start-up queries before \
                 enabling"
            ),
            Self::FirmwareVersion => write!(
                f,
                "not enabling: the firmware version (0x4AF) has not been read, so the J2/J3 zero variant cannot be \
                 chosen; run the start-up queries before enabling (or fix the zero variant in the config)"
            ),
        }
    }
}

/// Why the gate refused an arm.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GateRefusal {
    /// The supervisor's start-up check refused.
    Supervisor(EnableRefusal),
    /// Something the check needs never arrived.
    Missing(MissingFeedback),
}

impl GateRefusal {
    /// SPEC section 9's reason: what the daemon reports as `EnableReport::Refused(reason)`.
    pub const fn reason(&self) -> Reason {
        match self {
            Self::Supervisor(r) => r.reason(),
            Self::Missing(m) => match m {
                MissingFeedback::ArmStatus | MissingFeedback::DriverStatus { .. } | MissingFeedback::GripperStatus => {
                    Reason::FeedbackStale
                }
                MissingFeedback::FirmwareLimits { .. } => Reason::LimitsInvalid,
                MissingFeedback::GripperParams => Reason::GripperFault,
                MissingFeedback::FirmwareVersion => Reason::ZeroVariantMismatch,
            },
        }
    }
}

impl fmt::Display for GateRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Supervisor(r) => r.fmt(f),
            Self::Missing(m) => m.fmt(f),
        }
    }
}

impl std::error::Error for GateRefusal {}

/// What a passed check found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GatePass {
    /// The zero variant FK confirmed: build this arm's kinematics (IK, projection) with it.
    pub zero_variant: ZeroVariant,
    /// The firmware version the arm reported, if it had.
    pub firmware: Option<FirmwareVersion>,
    /// Hard limits (asset ∩ firmware) and how well FK matched the reported end pose.
    pub check: EnableCheckPassed,
}

/// The last check's result, for the daemon (`EnableReport`, the preparer's hard limits, the report).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GateOutcome {
    /// The arm may be enabled.
    Passed(GatePass),
    /// It may not; `refusal.reason()` is what `EnableReport::Refused` carries.
    Refused {
        refusal: GateRefusal,
        /// The firmware version the arm reported, if it had.
        firmware: Option<FirmwareVersion>,
    },
}

/// The driver's [`EnableGate`] for one follower, over the supervisor's [`StartupGate`].
///
/// Not `Sync` (the last outcome is a `Cell`): it belongs to the thread that steps the enable sequence.
pub struct SupervisorEnableGate {
    arm: ArmSide,
    clock: Arc<dyn Clock>,
    choice: ZeroVariantChoice,
    /// Indexed by the expected variant: `[UrdfOriginal, Shifted2Deg]`, each with the other as its foil.
    gates: [StartupGate; 2],
    asset_limits_rad: [(f64, f64); JOINT_COUNT],
    last: Cell<Option<GateOutcome>>,
}

impl fmt::Debug for SupervisorEnableGate {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SupervisorEnableGate")
            .field("arm", &self.arm)
            .field("choice", &self.choice)
            .field("has_profile", &self.gates[0].has_profile())
            .field("last", &self.last.get())
            .finish_non_exhaustive()
    }
}

const fn variant_index(v: ZeroVariant) -> usize {
    match v {
        ZeroVariant::UrdfOriginal => 0,
        ZeroVariant::Shifted2Deg => 1,
    }
}

fn age_ns(now: MonoTime, t: MonoTime) -> u64 {
    // A frame stamped after `now` (the RX thread stamped it after the caller read the clock) is fresh: age 0.
    u64::try_from(now.saturating_since(t).as_nanos()).unwrap_or(u64::MAX)
}

fn safety_version(v: FirmwareVersion) -> SafetyFirmwareVersion {
    SafetyFirmwareVersion::new(v.major, v.minor, v.build)
}

impl SupervisorEnableGate {
    /// `arm`: which follower this gate is for. `startup` and `profile`: the supervisor's `[startup]` settings and
    /// the commissioning profile (its checks are on only with one). `models`: this arm's model loaded once per
    /// zero variant, in either order; the asset (URDF) limits are theirs. `zero_variant`: from the firmware
    /// version, or fixed by the config. `clock`: the daemon's one clock (a `SimClock` in simulation).
    pub fn new(
        arm: ArmSide,
        startup: &StartupConfig,
        profile: Option<CommissioningProfile>,
        models: [ArmModel; 2],
        zero_variant: ZeroVariantChoice,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, EnableGateError> {
        let [a, b] = models;
        if a.zero_variant() == b.zero_variant() {
            return Err(EnableGateError::SameVariant { variant: a.zero_variant() });
        }
        let (la, lb) = (a.limits(), b.limits());
        if let Some(joint) =
            (0..JOINT_COUNT).find(|&j| la.lower_rad[j] != lb.lower_rad[j] || la.upper_rad[j] != lb.upper_rad[j])
        {
            return Err(EnableGateError::LimitsDiffer { joint });
        }
        let asset_limits_rad = std::array::from_fn(|j| (la.lower_rad[j], la.upper_rad[j]));
        let (original, shifted) = if a.zero_variant() == ZeroVariant::UrdfOriginal { (a, b) } else { (b, a) };
        let expect_original = StartupGate::new(startup.clone(), original.clone(), shifted.clone(), profile)
            .map_err(EnableGateError::Startup)?;
        let expect_shifted =
            StartupGate::new(startup.clone(), shifted, original, profile).map_err(EnableGateError::Startup)?;
        Ok(Self {
            arm,
            clock,
            choice: zero_variant,
            gates: [expect_original, expect_shifted],
            asset_limits_rad,
            last: Cell::new(None),
        })
    }

    /// Which follower this gate is for.
    pub fn arm(&self) -> ArmSide {
        self.arm
    }

    /// Where the expected zero variant comes from.
    pub fn zero_variant_choice(&self) -> ZeroVariantChoice {
        self.choice
    }

    /// The last check's result (from [`EnableGate::check`] or [`Self::check_at`]); `None` before the first.
    pub fn last_outcome(&self) -> Option<GateOutcome> {
        self.last.get()
    }

    /// The reason of the last check's refusal, for `EnableReport::Refused(reason)`; `None` if it passed or
    /// none ran.
    pub fn last_refusal_reason(&self) -> Option<Reason> {
        match self.last.get() {
            Some(GateOutcome::Refused { refusal, .. }) => Some(refusal.reason()),
            _ => None,
        }
    }

    /// The check at `now` (the tick's time). Records the outcome for [`Self::last_outcome`].
    pub fn check_at(&self, feedback: &FollowerFeedback, now: MonoTime) -> Result<GatePass, GateRefusal> {
        let firmware = feedback.firmware_version();
        let (outcome, result) = match self.evaluate(feedback, now, firmware) {
            Ok(pass) => (GateOutcome::Passed(pass), Ok(pass)),
            Err(refusal) => (GateOutcome::Refused { refusal, firmware }, Err(refusal)),
        };
        self.last.set(Some(outcome));
        result
    }

    /// The driver's error for a refusal: its specific variant where the driver's own start-up check reports the same
    /// condition that way, else `EnableError::Refused` with the SPEC reason and the supervisor's message.
    /// `feedback` gives the numbers the driver's variants carry (the firmware limits).
    pub fn enable_error(&self, refusal: &GateRefusal, feedback: &FollowerFeedback) -> EnableError {
        let passthrough = || EnableError::Refused { reason: refusal.reason().as_str(), message: refusal.to_string() };
        let GateRefusal::Supervisor(r) = refusal else {
            return passthrough();
        };
        match *r {
            EnableRefusal::FeedbackStale { what: FeedbackKind::JointAngles, .. } => EnableError::FeedbackStale,
            EnableRefusal::ControlMode { mode: 0x02 } => EnableError::TeachMode,
            EnableRefusal::EstopActive => EnableError::ArmStatus(ArmStatusCode::EmergencyStop),
            EnableRefusal::ArmStatus { code } => EnableError::ArmStatus(ArmStatusCode::from_raw(code)),
            EnableRefusal::LimitsInvalid {
                joint,
                problem: LimitProblem::FirmwareInverted | LimitProblem::FirmwareNotFinite,
            } => match feedback.motor_limits.get(usize::from(joint).wrapping_sub(1)).copied().flatten() {
                Some(l) => EnableError::Limits(LimitsError::Inverted {
                    joint: usize::from(joint),
                    min_rad: l.value.min_angle_rad,
                    max_rad: l.value.max_angle_rad,
                }),
                None => passthrough(),
            },
            EnableRefusal::LimitsInvalid {
                joint,
                problem: LimitProblem::Disagree { bound, firmware_rad, asset_rad },
            } => {
                EnableError::Limits(LimitsError::Disagree { joint: usize::from(joint), bound, firmware_rad, asset_rad })
            }
            EnableRefusal::ZeroVariantMismatch { .. } => {
                let text = r.to_string();
                let mut detail = text.strip_prefix("not enabling: ").unwrap_or(&text).to_string();
                let reported = feedback.firmware_version().map_or("nothing".to_string(), |v| v.to_string());
                match self.choice {
                    ZeroVariantChoice::FromFirmware => detail.push_str(&format!(" (0x4AF reports {reported})")),
                    ZeroVariantChoice::Fixed(v) => detail.push_str(&format!(
                        " (the config fixes the zero variant to {v:?}, 0x4AF reports {reported}: correct the config)"
                    )),
                }
                EnableError::ZeroVariantMismatch { detail }
            }
            EnableRefusal::GripperNotConfigured => EnableError::GripperNotConfigured,
            _ => passthrough(),
        }
    }

    fn expected_variant(&self, firmware: Option<FirmwareVersion>) -> Option<ZeroVariant> {
        match self.choice {
            ZeroVariantChoice::Fixed(v) => Some(v),
            ZeroVariantChoice::FromFirmware => firmware.map(|v| ZeroVariant::for_firmware(safety_version(v))),
        }
    }

    fn evaluate(
        &self,
        fb: &FollowerFeedback,
        now: MonoTime,
        firmware: Option<FirmwareVersion>,
    ) -> Result<GatePass, GateRefusal> {
        let (input, missing) = self.input(fb, now);
        let expected = self.expected_variant(firmware);
        let missing = missing.or(expected.is_none().then_some(MissingFeedback::FirmwareVersion));
        let gate = &self.gates[variant_index(expected.unwrap_or(ZeroVariant::Shifted2Deg))];
        if let Some(missing) = missing {
            // Stale joint angles or end pose are the supervisor's first finding and say more (is the arm there
            // at all?) than a missing query reply; the placeholders in `input` cannot make that check pass.
            return match gate.check(&input) {
                Err(stale @ EnableRefusal::FeedbackStale { .. }) => Err(GateRefusal::Supervisor(stale)),
                _ => Err(GateRefusal::Missing(missing)),
            };
        }
        let zero_variant = gate.model().zero_variant();
        gate.check(&input).map(|check| GatePass { zero_variant, firmware, check }).map_err(GateRefusal::Supervisor)
    }

    /// The supervisor's input from the feedback, and the first thing that has not arrived at all. Missing values
    /// are filled with placeholders that are only used to run the freshness check (see `evaluate`).
    fn input(&self, fb: &FollowerFeedback, now: MonoTime) -> (EnableCheckInput, Option<MissingFeedback>) {
        let mut missing = None;
        let mut note = |m: MissingFeedback| {
            missing.get_or_insert(m);
        };
        let mut input = EnableCheckInput { asset_limits_rad: self.asset_limits_rad, ..Default::default() };

        if let Some(joints) = fb.joint_state() {
            input.joint_feedback_age_ns = Some(age_ns(now, joints.t_oldest));
            input.q_meas_rad = joints.q_rad;
        }
        if let Some(pose) = fb.end_pose() {
            input.end_pose_age_ns = Some(age_ns(now, pose.t_oldest));
            input.end_pose_xyz_m = pose.xyz_m;
            input.end_pose_rpy_rad = pose.roll_pitch_yaw_rad;
        }
        // Motor positions: the oldest of the six; judged only with a commissioning profile, so absence is the
        // supervisor's call (age None), not ours.
        let mut oldest_motor: Option<MonoTime> = None;
        let mut all_motors = true;
        for (j, slot) in fb.high_speed.iter().enumerate() {
            match slot {
                Some(s) => {
                    input.motor_position_rad[j] = s.value.position_rad;
                    oldest_motor = Some(oldest_motor.map_or(s.t, |t| t.min(s.t)));
                }
                None => all_motors = false,
            }
        }
        input.motor_feedback_age_ns = if all_motors { oldest_motor.map(|t| age_ns(now, t)) } else { None };

        match fb.arm_status {
            Some(s) => {
                input.control_mode = s.value.control_mode.raw();
                input.arm_status = s.value.arm_status.raw();
            }
            None => note(MissingFeedback::ArmStatus),
        }
        let mut no_driver = 0u8;
        for (j, slot) in fb.low_speed.iter().enumerate() {
            match slot {
                Some(s) => input.driver_status[j] = s.value.status.raw(),
                None => no_driver |= 1 << j,
            }
        }
        if no_driver != 0 {
            note(MissingFeedback::DriverStatus { joints: no_driver });
        }
        match fb.gripper {
            Some(g) => input.gripper_status = g.value.status.raw(),
            None => note(MissingFeedback::GripperStatus),
        }

        let mut no_limits = 0u8;
        for (j, slot) in fb.motor_limits.iter().enumerate() {
            match slot {
                Some(l) => input.firmware_limits_rad[j] = (l.value.min_angle_rad, l.value.max_angle_rad),
                None => {
                    no_limits |= 1 << j;
                    input.firmware_limits_rad[j] = self.asset_limits_rad[j];
                }
            }
        }
        if no_limits != 0 {
            note(MissingFeedback::FirmwareLimits { joints: no_limits });
        }
        match fb.gripper_params {
            Some(p) => input.gripper_max_stroke_m = p.value.max_stroke_m,
            None => note(MissingFeedback::GripperParams),
        }
        (input, missing)
    }
}

/// The supervisor's [`Reason`] for any enable error (the gate's, or the driver's own: `enable_timeout`,
/// `feedback_stale`, …), for `EnableReport::Refused` / `Failed`. `None` only for a reason string the supervisor
/// does not know (a bug).
pub fn reason_of(error: &EnableError) -> Option<Reason> {
    let name = error.reason();
    Reason::ALL.iter().copied().find(|r| r.as_str() == name)
}

impl EnableGate for SupervisorEnableGate {
    /// The check at the clock's time now; see the module doc for why a clock.
    fn check(&self, feedback: &FollowerFeedback) -> Result<(), EnableError> {
        self.check_at(feedback, self.clock.now()).map(|_| ()).map_err(|r| self.enable_error(&r, feedback))
    }
}
