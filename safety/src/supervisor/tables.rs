//! The firmware status tables: every 0x2A1 arm status code, 0x261–0x266 driver bit and 0x2A8 gripper bit with its
//! action and a one-line why (protocol §2.2, §2.7).
//!
//! Written out entry by entry on purpose: a reviewer checks each line against the protocol, and the tests walk the
//! tables code by code. `action: None` means "nothing to do". The reason of a 0x2A1 code is `firmware_status`
//! except 0x01 (`estop_button`); driver bits are `driver_fault`, gripper bits `gripper_fault`.

use super::types::{Action, Reason};

/// One 0x2A1 byte 1 (arm status) code.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CodeRule {
    /// The code.
    pub code: u8,
    /// The protocol's name for it.
    pub name: &'static str,
    /// What the supervisor does while the arm reports it (in an enabled state).
    pub action: Option<Action>,
    /// Why.
    pub why: &'static str,
}

impl CodeRule {
    /// The event reason this code is reported under.
    pub const fn reason(&self) -> Reason {
        if self.code == 0x01 { Reason::EstopButton } else { Reason::FirmwareStatus }
    }
}

const fn code(code: u8, name: &'static str, action: Option<Action>, why: &'static str) -> CodeRule {
    CodeRule { code, name, action, why }
}

/// 0x2A1 byte 1, codes 0x00–0x0F in order (protocol §2.2).
pub const ARM_STATUS_RULES: [CodeRule; 16] = [
    code(0x00, "normal", None, "nothing is wrong"),
    code(
        0x01,
        "e-stop",
        Some(Action::Estop),
        "the arm is in its e-stop (damping, sinking): EmergencyStopped, and the other arm is e-stopped too",
    ),
    code(
        0x02,
        "no IK solution",
        Some(Action::Warn),
        "a MOVE P/L status; hvla streams MOVE J, so it carries no risk but says the mode is not what we set",
    ),
    code(0x03, "singularity", Some(Action::Warn), "a Cartesian-mode status; our own IK handles singularities"),
    code(
        0x04,
        "target angle exceeds limit",
        Some(Action::ProtectiveStop),
        "the firmware refused our target, so the arm no longer follows the commands: stop and let the operator look",
    ),
    code(
        0x05,
        "joint communication error",
        Some(Action::Fault),
        "a joint driver is unreachable: the arm cannot be controlled reliably",
    ),
    code(
        0x06,
        "joint brake not released",
        Some(Action::Fault),
        "a joint cannot move as commanded; hardware needs attention",
    ),
    code(
        0x07,
        "collision",
        Some(Action::ProtectiveStop),
        "physical contact: stop moving and leave the next step to the operator; the hardware is not faulty",
    ),
    code(
        0x08,
        "over-speed during drag-teach",
        Some(Action::Fault),
        "the arm is in a teach mode hvla never commands: something else controls it",
    ),
    code(
        0x09,
        "joint state abnormal",
        Some(Action::Fault),
        "a joint reports an abnormal state; hardware needs attention",
    ),
    code(0x0A, "other error", Some(Action::Fault), "an unspecified firmware error: treated as the worst recoverable"),
    code(0x0B, "teach recording", Some(Action::Fault), "teach mode: the arm does not follow CAN commands"),
    code(0x0C, "teach executing", Some(Action::Fault), "teach replay moves the arm on its own: not under our control"),
    code(0x0D, "teach paused", Some(Action::Fault), "teach mode: the arm does not follow CAN commands"),
    code(
        0x0E,
        "main-board NTC over-temperature",
        Some(Action::ProtectiveStop),
        "stop while the arm can still be controlled, before the firmware cuts power; park it to cool",
    ),
    code(
        0x0F,
        "bleeder resistor NTC over-temperature",
        Some(Action::ProtectiveStop),
        "braking energy heats the bleeder: stop decelerating loads into it, before the firmware cuts power",
    ),
];

/// Codes above 0x0F: not in any source (SDK 0.4.2 added an UNKNOWN fallback after they crashed its reader).
pub const UNKNOWN_ARM_STATUS_RULE: CodeRule = code(
    0xFF,
    "unknown",
    Some(Action::Fault),
    "a code no source documents: the firmware is in a state we cannot interpret",
);

/// The rule for any 0x2A1 byte 1 value.
pub const fn arm_status_rule(code: u8) -> CodeRule {
    if (code as usize) < ARM_STATUS_RULES.len() {
        ARM_STATUS_RULES[code as usize]
    } else {
        CodeRule { code, ..UNKNOWN_ARM_STATUS_RULE }
    }
}

/// 0x2A1 byte 0 must be 0x01 (CAN command control) while hvla drives the arm (protocol §2.7); anything else
/// means another controller or a teach mode owns it.
pub const CONTROL_MODE_CAN_COMMAND: u8 = 0x01;
/// Action when an enabled arm's control mode is not CAN command.
pub const CONTROL_MODE_ACTION: Action = Action::Fault;

/// 0x2A1 byte 6 (per-joint angle over limit): warn. Our hard limits (asset ∩ firmware) and the projection keep
/// commands inside and bring a joint back at limit_recovery_speed; the rest pose sits on the J2/J3 limits, where
/// this bit may legitimately show (VERIFY), and stopping on it would forbid starting from rest.
pub const ANGLE_LIMIT_BIT_ACTION: Action = Action::Warn;
/// 0x2A1 byte 7 (per-joint communication error): fault, as code 0x05.
pub const COMM_ERROR_BIT_ACTION: Action = Action::Fault;

/// One status bit of a per-joint driver (0x261–0x266 byte 5) or of the gripper (0x2A8 byte 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BitRule {
    /// Bit number.
    pub bit: u8,
    /// The protocol's name.
    pub name: &'static str,
    /// The bit acts when set (a fault flag) or when clear (an "enabled"/"homed" flag).
    pub acts_when_set: bool,
    /// What the supervisor does (in an enabled state).
    pub action: Option<Action>,
    /// Whether it also refuses start-up (checked before enabling, when "enabled" bits are naturally clear).
    pub refuses_enable: bool,
    /// Why.
    pub why: &'static str,
}

impl BitRule {
    /// Whether this rule fires for a status byte.
    pub const fn fires(&self, status: u8) -> bool {
        let set = status & (1 << self.bit) != 0;
        set == self.acts_when_set && self.action.is_some()
    }
}

const fn bit(
    bit: u8,
    name: &'static str,
    acts_when_set: bool,
    action: Option<Action>,
    refuses_enable: bool,
    why: &'static str,
) -> BitRule {
    BitRule { bit, name, acts_when_set, action, refuses_enable, why }
}

/// 0x261–0x266 byte 5, bits 0–7 (names as of the 2024-07-25 firmware), reason `driver_fault`.
pub const DRIVER_STATUS_RULES: [BitRule; 8] = [
    bit(
        0,
        "supply under-voltage",
        true,
        Some(Action::Fault),
        true,
        "the joint may lose torque at any moment (supply dips also cause bus-off): hardware needs attention",
    ),
    bit(
        1,
        "motor over-temperature",
        true,
        Some(Action::ProtectiveStop),
        true,
        "stop adding heat while the joint still has torque; the operator parks it to cool",
    ),
    bit(
        2,
        "driver over-current",
        true,
        Some(Action::Fault),
        true,
        "the driver limits or cuts its current: the joint no longer follows reliably",
    ),
    bit(
        3,
        "driver over-temperature",
        true,
        Some(Action::ProtectiveStop),
        true,
        "stop adding heat while the joint still has torque; the operator parks it to cool",
    ),
    bit(
        4,
        "collision protection triggered",
        true,
        Some(Action::ProtectiveStop),
        true,
        "the joint felt contact (as 0x2A1 code 0x07): stop moving, the operator decides",
    ),
    bit(5, "driver error", true, Some(Action::Fault), true, "an unspecified driver error: the joint cannot be trusted"),
    bit(
        6,
        "driver enabled",
        false,
        Some(Action::Fault),
        false,
        "an enabled arm's joint went limp (motor disabled): it cannot hold; clear before enabling is normal",
    ),
    bit(
        7,
        "stall protection triggered",
        true,
        Some(Action::Fault),
        true,
        "a joint is blocked and the driver protects itself: it does not follow commands",
    ),
];

/// 0x2A8 byte 6, bits 0–7, reason `gripper_fault`. The gripper is excluded from tracking, so its faults stop the
/// arms only where the task or the finger geometry would be wrong.
pub const GRIPPER_STATUS_RULES: [BitRule; 8] = [
    bit(
        0,
        "supply under-voltage",
        true,
        Some(Action::ProtectiveStop),
        true,
        "the gripper may let go: stop the policy, whose actions assume a working gripper",
    ),
    bit(
        1,
        "motor over-temperature",
        true,
        Some(Action::ProtectiveStop),
        true,
        "the gripper will stop gripping soon: stop before the object slips",
    ),
    bit(
        2,
        "driver over-current",
        true,
        Some(Action::ProtectiveStop),
        true,
        "jammed or squeezing too hard: stop and let the operator look",
    ),
    bit(
        3,
        "driver over-temperature",
        true,
        Some(Action::ProtectiveStop),
        true,
        "the gripper will stop gripping soon: stop before the object slips",
    ),
    bit(
        4,
        "sensor fault",
        true,
        Some(Action::Fault),
        true,
        "the stroke reading is untrustworthy, and the finger capsules use it for the table distance",
    ),
    bit(5, "driver error", true, Some(Action::Fault), true, "an unspecified gripper driver error"),
    bit(
        6,
        "driver enabled",
        false,
        Some(Action::Warn),
        false,
        "the gripper will not follow commands; the arm itself is unaffected (clear before enabling is normal)",
    ),
    bit(
        7,
        "homed",
        false,
        Some(Action::Warn),
        false,
        "the stroke zero may be off: strokes read and commanded may be wrong; the arm itself is unaffected",
    ),
];
