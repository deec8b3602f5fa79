//! Start-up gating ("Entering Holding", SPEC §1 and §5): a pure check over plain inputs that says whether an arm
//! may be enabled, and if not, why, in SPEC §9's reason names with what the operator should do.
//!
//! The daemon implements the driver's `EnableGate` by filling an [`EnableCheckInput`] from its feedback state and
//! calling [`StartupGate::check`] for *both* arms before stepping either enable sequence, so a refusal means
//! nothing was sent to either arm.

use std::fmt;

use nalgebra::{UnitQuaternion, Vector3};

use super::config::{CommissioningProfile, ConfigError, StartupConfig, s_to_ns};
use super::tables::{DRIVER_STATUS_RULES, GRIPPER_STATUS_RULES, arm_status_rule};
use super::types::Reason;
use super::watch::exceeds;
use crate::kinematics::{ArmModel, JOINT_COUNT, ZeroVariant};

/// One arm's state as start-up gating needs it (all from the daemon's feedback state and start-up queries).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EnableCheckInput {
    /// Age of the assembled joint angles (0x2A5–0x2A7), ns; `None` if none arrived.
    pub joint_feedback_age_ns: Option<u64>,
    /// Age of the assembled end pose (0x2A2–0x2A4), ns.
    pub end_pose_age_ns: Option<u64>,
    /// Age of the oldest motor position (0x251–0x256), ns (checked only with a commissioning profile).
    pub motor_feedback_age_ns: Option<u64>,
    /// Measured joint angles, firmware coordinates, rad.
    pub q_meas_rad: [f64; JOINT_COUNT],
    /// Motor positions, rad.
    pub motor_position_rad: [f64; JOINT_COUNT],
    /// The arm's own flange position in its base frame (0x2A2–0x2A3), m.
    pub end_pose_xyz_m: [f64; 3],
    /// The arm's own flange orientation, R = Rz(rz)·Ry(ry)·Rx(rx) (0x2A3–0x2A4), rad.
    pub end_pose_rpy_rad: [f64; 3],
    /// 0x2A1 byte 0.
    pub control_mode: u8,
    /// 0x2A1 byte 1.
    pub arm_status: u8,
    /// 0x261–0x266 byte 5 per joint.
    pub driver_status: [u8; JOINT_COUNT],
    /// 0x2A8 byte 6.
    pub gripper_status: u8,
    /// Firmware limits (0x473) per joint, (min, max), firmware coordinates, rad.
    pub firmware_limits_rad: [(f64, f64); JOINT_COUNT],
    /// Asset (URDF) limits per joint, (min, max), firmware coordinates, rad (`ArmModel::limits()`).
    pub asset_limits_rad: [(f64, f64); JOINT_COUNT],
    /// 0x47E byte 1 as metres; 0 means the gripper was never configured.
    pub gripper_max_stroke_m: f64,
}

/// Which feedback was not fresh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeedbackKind {
    /// 0x2A5–0x2A7.
    JointAngles,
    /// 0x2A2–0x2A4.
    EndPose,
    /// 0x251–0x256.
    MotorPositions,
}

impl FeedbackKind {
    fn describe(self) -> &'static str {
        match self {
            FeedbackKind::JointAngles => "joint angles (0x2A5–0x2A7)",
            FeedbackKind::EndPose => "end pose (0x2A2–0x2A4)",
            FeedbackKind::MotorPositions => "motor positions (0x251–0x256)",
        }
    }
}

/// What is wrong with one joint's limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LimitProblem {
    /// A firmware bound is not a number.
    FirmwareNotFinite,
    /// Firmware min ≥ max (a user saw all limits corrupted to min = max = −0.1°).
    FirmwareInverted,
    /// An asset bound is not finite or min ≥ max.
    AssetInvalid,
    /// Firmware and asset differ by more than the tolerance.
    Disagree {
        /// "lower" or "upper".
        bound: &'static str,
        /// The firmware's, rad.
        firmware_rad: f64,
        /// The asset's, rad.
        asset_rad: f64,
    },
}

/// Why an arm may not be enabled. Each maps to SPEC §9's reason ([`EnableRefusal::reason`]); the message tells
/// the operator what to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EnableRefusal {
    /// Some feedback is missing or older than `fresh_feedback_s` (`feedback_stale`).
    FeedbackStale {
        /// Which.
        what: FeedbackKind,
        /// How old, ns (`None`: never arrived).
        age_ns: Option<u64>,
        /// The limit, ns.
        limit_ns: u64,
    },
    /// The arm reports its e-stop (`firmware_status`; the report's reason, the pair goes EmergencyStopped).
    EstopActive,
    /// A non-normal 0x2A1 status code (`firmware_status`).
    ArmStatus {
        /// The code.
        code: u8,
    },
    /// Not in standby or CAN command control, e.g. teach mode (`firmware_status`).
    ControlMode {
        /// 0x2A1 byte 0.
        mode: u8,
    },
    /// A joint driver reports a fault bit (`driver_fault`).
    DriverFault {
        /// J1..J6.
        joint: u8,
        /// The bit.
        bit: u8,
    },
    /// The gripper reports a fault bit (`gripper_fault`).
    GripperFault {
        /// The bit.
        bit: u8,
    },
    /// Limits are insane or apart (`limits_invalid`).
    LimitsInvalid {
        /// J1..J6.
        joint: u8,
        /// What is wrong.
        problem: LimitProblem,
    },
    /// Joint angle and motor position disagree after the profile offset (`feedback_disagree`).
    FeedbackDisagree {
        /// J1..J6.
        joint: u8,
        /// |angle − motor − offset|, rad.
        difference_rad: f64,
        /// The tolerance, rad.
        limit_rad: f64,
    },
    /// FK of the measured joints and the arm's end pose are apart (`zero_variant_mismatch`).
    ZeroVariantMismatch {
        /// The variant the firmware version selects.
        expected: ZeroVariant,
        /// FK(expected) vs end pose: position error, m.
        position_error_m: f64,
        /// ... rotation angle, rad.
        rotation_error_rad: f64,
        /// The other variant, when *it* matches the end pose.
        likely: Option<ZeroVariant>,
        /// FK(other) vs end pose: position error, m.
        other_position_error_m: f64,
        /// ... rotation angle, rad.
        other_rotation_error_rad: f64,
    },
    /// 0x47E reports a max stroke of 0 (`gripper_fault`).
    GripperNotConfigured,
}

impl EnableRefusal {
    /// SPEC §9's reason.
    pub const fn reason(&self) -> Reason {
        match self {
            Self::FeedbackStale { .. } => Reason::FeedbackStale,
            Self::EstopActive | Self::ArmStatus { .. } | Self::ControlMode { .. } => Reason::FirmwareStatus,
            Self::DriverFault { .. } => Reason::DriverFault,
            Self::GripperFault { .. } | Self::GripperNotConfigured => Reason::GripperFault,
            Self::LimitsInvalid { .. } => Reason::LimitsInvalid,
            Self::FeedbackDisagree { .. } => Reason::FeedbackDisagree,
            Self::ZeroVariantMismatch { .. } => Reason::ZeroVariantMismatch,
        }
    }
}

impl fmt::Display for EnableRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::FeedbackStale { what, age_ns: Some(age), limit_ns } => write!(
                f,
                "not enabling: {} are {:.1} ms old (must be younger than {:.1} ms); check the bus load and that \
                 the arm is powered and in follower mode",
                what.describe(),
                age as f64 * 1e-6,
                limit_ns as f64 * 1e-6
            ),
            Self::FeedbackStale { what, age_ns: None, .. } => write!(
                f,
                "not enabling: no {} received; is the arm powered, on this bus and in follower mode (0x470 0xFC)?",
                what.describe()
            ),
            Self::EstopActive => write!(
                f,
                "not enabling: the arm reports its e-stop (0x2A1 status 0x01); release the button, support the \
                 arm, then `reset` and `confirm` (the arm loses power and drops)"
            ),
            Self::ArmStatus { code } => write!(
                f,
                "not enabling: the arm reports status 0x{code:02X} ({}); clear it (power-cycle or reset the arm) \
                 and check the arm",
                arm_status_rule(code).name
            ),
            Self::ControlMode { mode: 0x02 } => write!(
                f,
                "not enabling: the arm is in teach (drag) mode (0x2A1 mode 0x02); leave it, which needs a reset, \
                 before enabling"
            ),
            Self::ControlMode { mode } => write!(
                f,
                "not enabling: the arm is in control mode 0x{mode:02X}, not standby or CAN command; another \
                 controller (leader mode, Ethernet, Wi-Fi, remote, offline trajectory) owns it: stop that first"
            ),
            Self::DriverFault { joint, bit } => write!(
                f,
                "not enabling: J{joint} driver reports {} (0x26{joint} byte 5 bit {bit}); clear the cause and \
                 the error (0x475) before enabling",
                DRIVER_STATUS_RULES[usize::from(bit & 7)].name
            ),
            Self::GripperFault { bit } => write!(
                f,
                "not enabling: the gripper reports {} (0x2A8 byte 6 bit {bit}); check the gripper",
                GRIPPER_STATUS_RULES[usize::from(bit & 7)].name
            ),
            Self::LimitsInvalid { joint, problem } => match problem {
                LimitProblem::FirmwareNotFinite | LimitProblem::FirmwareInverted => write!(
                    f,
                    "not enabling: J{joint} firmware limits (0x473) are corrupt; restore factory limits \
                     (0x477 byte 1 = 0x02) and check them with `hvla commission`"
                ),
                LimitProblem::AssetInvalid => write!(
                    f,
                    "not enabling: J{joint} limits of the URDF asset are not finite or min ≥ max; use \
                     assets/piper_description.urdf"
                ),
                LimitProblem::Disagree { bound, firmware_rad, asset_rad } => write!(
                    f,
                    "not enabling: J{joint} firmware {bound} limit {firmware_rad:.4} rad is more than the tolerance \
                     from the URDF's {asset_rad:.4} rad; restore factory limits (0x477 byte 1 = 0x02) or correct \
                     the asset"
                ),
            },
            Self::FeedbackDisagree { joint, difference_rad, limit_rad } => write!(
                f,
                "not enabling: J{joint} joint angle and motor position differ by {difference_rad:.4} rad after the \
                 commissioning offset (tolerance {limit_rad:.4}); the joint may have slipped: re-run `hvla \
                 commission` on a supported arm"
            ),
            Self::ZeroVariantMismatch {
                expected, position_error_m, rotation_error_rad, likely: Some(likely), ..
            } => write!(
                f,
                "not enabling: FK with the {expected} is {:.1} mm / {:.2}° from the arm's own end pose, but the \
                 {likely} matches: the firmware version read from 0x4AF does not match this arm's zero; check \
                 the firmware version (or set the zero variant explicitly in the config)",
                position_error_m * 1e3,
                rotation_error_rad.to_degrees()
            ),
            Self::ZeroVariantMismatch {
                expected,
                position_error_m,
                rotation_error_rad,
                likely: None,
                other_position_error_m,
                other_rotation_error_rad,
            } => write!(
                f,
                "not enabling: FK is {:.1} mm / {:.2}° from the arm's own end pose with the {expected} and \
                 {:.1} mm / {:.2}° with the {}; neither zero variant matches: check the joint zeros \
                 (calibration), the URDF asset and the TCP/end-pose units",
                position_error_m * 1e3,
                rotation_error_rad.to_degrees(),
                other_position_error_m * 1e3,
                other_rotation_error_rad.to_degrees(),
                expected.other()
            ),
            Self::GripperNotConfigured => write!(
                f,
                "not enabling: configure the gripper (0x47D): it reports a max stroke of 0 (0x47E byte 1), so it \
                 was never set up (70 mm small, 100 mm large gripper)"
            ),
        }
    }
}

impl std::error::Error for EnableRefusal {}

/// What a passed check found: the hard limits to use and how well FK matched.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnableCheckPassed {
    /// Asset ∩ firmware limits per joint, (min, max), rad.
    pub hard_limits_rad: [(f64, f64); JOINT_COUNT],
    /// FK vs end pose, position, m.
    pub position_error_m: f64,
    /// FK vs end pose, rotation angle, rad.
    pub rotation_error_rad: f64,
}

/// Why a gate could not be built.
#[derive(Clone, Debug, PartialEq)]
pub enum GateError {
    /// The two models are not one of each zero variant.
    VariantsNotDistinct {
        /// The expected model's variant.
        expected: ZeroVariant,
        /// The other model's.
        other: ZeroVariant,
    },
    /// A setting is out of range.
    Config(ConfigError),
}

impl fmt::Display for GateError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::VariantsNotDistinct { expected, other } => write!(
                f,
                "the start-up gate needs the arm model for the firmware's zero variant and one for the other \
                 variant (to name the likely one); got {expected:?} and {other:?}: load the URDF twice, once per \
                 ZeroVariant"
            ),
            Self::Config(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for GateError {}

/// Start-up gating for one arm model: built once at start-up (the models come from the URDF), then a pure
/// [`StartupGate::check`] that allocates nothing.
#[derive(Clone, Debug)]
pub struct StartupGate {
    config: StartupConfig,
    fresh_ns: u64,
    expected: ArmModel,
    other: ArmModel,
    profile: Option<CommissioningProfile>,
}

impl StartupGate {
    /// `expected` is built for the zero variant the firmware version selects, `other` for the other one.
    pub fn new(
        config: StartupConfig,
        expected: ArmModel,
        other: ArmModel,
        profile: Option<CommissioningProfile>,
    ) -> Result<Self, GateError> {
        if other.zero_variant() != expected.zero_variant().other() {
            return Err(GateError::VariantsNotDistinct {
                expected: expected.zero_variant(),
                other: other.zero_variant(),
            });
        }
        let whole = super::config::SupervisorConfig { startup: config.clone(), ..Default::default() };
        whole.validate().map_err(GateError::Config)?;
        if let Some(p) = &profile {
            p.validate().map_err(GateError::Config)?;
        }
        Ok(Self { fresh_ns: s_to_ns(config.fresh_feedback_s), config, expected, other, profile })
    }

    /// The model for the firmware's zero variant.
    pub fn model(&self) -> &ArmModel {
        &self.expected
    }

    /// Whether the commissioning-profile checks (joint angle vs motor position) are on.
    pub fn has_profile(&self) -> bool {
        self.profile.is_some()
    }

    /// Whether the arm may be enabled. Checks, in order, and returns the first refusal: fresh feedback, firmware
    /// status (mode, code, driver and gripper fault bits), limits (sane; asset ∩ firmware within the tolerance),
    /// joint angle vs motor position (with a profile), FK vs end pose (naming the likely zero variant), and a
    /// configured gripper.
    pub fn check(&self, input: &EnableCheckInput) -> Result<EnableCheckPassed, EnableRefusal> {
        let c = &self.config;
        let fresh = |what, age: Option<u64>| match age {
            Some(a) if a < self.fresh_ns => Ok(()),
            _ => Err(EnableRefusal::FeedbackStale { what, age_ns: age, limit_ns: self.fresh_ns }),
        };
        fresh(FeedbackKind::JointAngles, input.joint_feedback_age_ns)?;
        fresh(FeedbackKind::EndPose, input.end_pose_age_ns)?;
        if self.profile.is_some() {
            fresh(FeedbackKind::MotorPositions, input.motor_feedback_age_ns)?;
        }

        // Standby before the first enable, CAN command control after an earlier run; anything else belongs to
        // another controller or a teach mode.
        if !matches!(input.control_mode, 0x00 | 0x01) {
            return Err(EnableRefusal::ControlMode { mode: input.control_mode });
        }
        match input.arm_status {
            0x00 => {}
            0x01 => return Err(EnableRefusal::EstopActive),
            code => return Err(EnableRefusal::ArmStatus { code }),
        }
        for (j, &status) in input.driver_status.iter().enumerate() {
            if let Some(rule) = DRIVER_STATUS_RULES.iter().find(|r| r.refuses_enable && r.fires(status)) {
                return Err(EnableRefusal::DriverFault { joint: j as u8 + 1, bit: rule.bit });
            }
        }
        if let Some(rule) = GRIPPER_STATUS_RULES.iter().find(|r| r.refuses_enable && r.fires(input.gripper_status)) {
            return Err(EnableRefusal::GripperFault { bit: rule.bit });
        }

        let mut hard = [(0.0, 0.0); JOINT_COUNT];
        for j in 0..JOINT_COUNT {
            let joint = j as u8 + 1;
            let refuse = |problem| EnableRefusal::LimitsInvalid { joint, problem };
            let (fmin, fmax) = input.firmware_limits_rad[j];
            let (amin, amax) = input.asset_limits_rad[j];
            if !(fmin.is_finite() && fmax.is_finite()) {
                return Err(refuse(LimitProblem::FirmwareNotFinite));
            }
            if fmin >= fmax {
                return Err(refuse(LimitProblem::FirmwareInverted));
            }
            if !(amin.is_finite() && amax.is_finite() && amin < amax) {
                return Err(refuse(LimitProblem::AssetInvalid));
            }
            // Both are firmware coordinates (the asset's numbers equal the SDK's and are never shifted).
            if (fmin - amin).abs() > c.limits_tolerance_rad {
                return Err(refuse(LimitProblem::Disagree { bound: "lower", firmware_rad: fmin, asset_rad: amin }));
            }
            if (fmax - amax).abs() > c.limits_tolerance_rad {
                return Err(refuse(LimitProblem::Disagree { bound: "upper", firmware_rad: fmax, asset_rad: amax }));
            }
            hard[j] = (fmin.max(amin), fmax.min(amax));
        }

        if let Some(profile) = &self.profile {
            for j in 0..JOINT_COUNT {
                let d = (input.q_meas_rad[j] - input.motor_position_rad[j] - profile.joint_minus_motor_rad[j]).abs();
                if exceeds(d, c.feedback_agree_rad) {
                    return Err(EnableRefusal::FeedbackDisagree {
                        joint: j as u8 + 1,
                        difference_rad: d,
                        limit_rad: c.feedback_agree_rad,
                    });
                }
            }
        }

        let (p, r) = self.pose_error(&self.expected, input);
        if exceeds(p, c.zero_variant_position_m) || exceeds(r, c.zero_variant_rotation_rad) {
            let (op, or) = self.pose_error(&self.other, input);
            let other_matches = op <= c.zero_variant_position_m && or <= c.zero_variant_rotation_rad;
            return Err(EnableRefusal::ZeroVariantMismatch {
                expected: self.expected.zero_variant(),
                position_error_m: p,
                rotation_error_rad: r,
                likely: other_matches.then(|| self.other.zero_variant()),
                other_position_error_m: op,
                other_rotation_error_rad: or,
            });
        }

        // 0x47E byte 1 = 0 means never configured.
        let configured = input.gripper_max_stroke_m.is_finite() && input.gripper_max_stroke_m > 0.0;
        if !configured {
            return Err(EnableRefusal::GripperNotConfigured);
        }
        Ok(EnableCheckPassed { hard_limits_rad: hard, position_error_m: p, rotation_error_rad: r })
    }

    /// FK of the flange at the measured joints against the reported end pose: (position m, rotation angle rad).
    fn pose_error(&self, model: &ArmModel, input: &EnableCheckInput) -> (f64, f64) {
        let fk = model.base_T_flange(&input.q_meas_rad);
        let [x, y, z] = input.end_pose_xyz_m;
        let [rx, ry, rz] = input.end_pose_rpy_rad;
        // 0x2A3–0x2A4: R = Rz(RZ)·Ry(RY)·Rx(RX), nalgebra's from_euler_angles(roll, pitch, yaw).
        let reported_rotation = UnitQuaternion::from_euler_angles(rx, ry, rz);
        let position = (fk.translation.vector - Vector3::new(x, y, z)).norm();
        let rotation = fk.rotation.angle_to(&reported_rotation);
        (position, rotation)
    }
}
