//! The frames hvla sends a follower: the per-tick command set, queries, enable, e-stop and reset.
//!
//! Everything is built into a fixed [`TxBatch`] (no allocation) and encoded with the codec's strict
//! check, so a value the protocol forbids never reaches the bus.

use crate::bus::{Bus, SendError};
use crate::protocol::{
    AeFlag, ControlMode, EmergencyStopCommand, EnableCommand, EncodeError, FIRMWARE_QUERY_PAYLOAD, FirmwareProfile,
    FollowMode, Frame, GripperCode, GripperCommand, InstallationPosition, Joints12, Joints34, Joints56, LimitQuery,
    LimitQueryKind, Message, ModeControl, MotionControl, MotorEnable, MotorSelect, MoveMode, ParamQueryKind,
    ParamQuerySet,
};

/// A fixed-capacity list of frames to send this tick.
#[derive(Debug, Clone)]
pub struct TxBatch {
    frames: [Frame; TxBatch::CAPACITY],
    len: usize,
}

/// More frames than a batch holds: a programming error in the sequence that built it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BatchFull;

impl Default for TxBatch {
    fn default() -> Self {
        Self::new()
    }
}

impl TxBatch {
    /// Enough for the largest tick: targets, gripper, enable, targets again, mode (11 frames), with room.
    pub const CAPACITY: usize = 24;

    pub const fn new() -> TxBatch {
        TxBatch { frames: [Frame::from_payload(0, [0; 8]); TxBatch::CAPACITY], len: 0 }
    }

    pub fn clear(&mut self) {
        self.len = 0;
    }

    pub fn push(&mut self, frame: Frame) -> Result<(), BatchFull> {
        let slot = self.frames.get_mut(self.len).ok_or(BatchFull)?;
        *slot = frame;
        self.len += 1;
        Ok(())
    }

    pub fn frames(&self) -> &[Frame] {
        &self.frames[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Sends every frame in order; returns how many the bus refused (each counted there as a TX drop).
    pub fn send_all(&self, bus: &mut dyn Bus) -> Result<(), (usize, SendError)> {
        let mut refused = 0;
        let mut last = None;
        for f in self.frames() {
            if let Err(e) = bus.send(f) {
                refused += 1;
                last = Some(e);
            }
        }
        match last {
            None => Ok(()),
            Some(e) => Err((refused, e)),
        }
    }
}

/// What the arm should do this tick (firmware joint coordinates, SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowerCommand {
    pub q_rad: [f64; 6],
    pub gripper_stroke_m: f64,
    pub gripper_effort_n_m: f64,
    pub gripper_code: GripperCode,
    /// 0x151 speed percentage (MOVE J, position-velocity).
    pub speed_pct: u8,
}

/// Why a command could not be built.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CommandError {
    Encode(EncodeError),
    BatchFull,
}

impl core::fmt::Display for CommandError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            CommandError::Encode(e) => write!(f, "cannot encode the command: {e}"),
            CommandError::BatchFull => write!(f, "too many frames for one tick (a bug in the sequence)"),
        }
    }
}

impl std::error::Error for CommandError {}

impl From<EncodeError> for CommandError {
    fn from(e: EncodeError) -> Self {
        CommandError::Encode(e)
    }
}

impl From<BatchFull> for CommandError {
    fn from(_: BatchFull) -> Self {
        CommandError::BatchFull
    }
}

fn push(batch: &mut TxBatch, message: Message, profile: &FirmwareProfile) -> Result<(), CommandError> {
    batch.push(message.encode(profile)?)?;
    Ok(())
}

/// 0x151 `01 01 <speed> 00 …`: CAN command control, MOVE J, position-velocity.
pub fn mode_move_j(speed_pct: u8) -> Message {
    Message::ModeControl(ModeControl {
        control_mode: ControlMode::CanCommand,
        move_mode: MoveMode::MoveJ,
        speed_pct,
        follow_mode: FollowMode::PositionVelocity,
        offline_dwell: 0,
        installation: InstallationPosition::Unchanged,
        reserved: [0; 2],
    })
}

/// 0x155–0x157 for a joint target.
pub fn push_joint_targets(
    batch: &mut TxBatch,
    q_rad: &[f64; 6],
    profile: &FirmwareProfile,
) -> Result<(), CommandError> {
    push(batch, Message::JointTarget12(Joints12 { j1_rad: q_rad[0], j2_rad: q_rad[1] }), profile)?;
    push(batch, Message::JointTarget34(Joints34 { j3_rad: q_rad[2], j4_rad: q_rad[3] }), profile)?;
    push(batch, Message::JointTarget56(Joints56 { j5_rad: q_rad[4], j6_rad: q_rad[5] }), profile)
}

/// 0x159.
pub fn gripper_command(stroke_m: f64, effort_n_m: f64, code: GripperCode) -> Message {
    Message::GripperCommand(GripperCommand { stroke_m, effort_n_m, code, set_zero: AeFlag::No })
}

/// The per-tick set: 0x151 + 0x155–0x157 + 0x159, the order the SDK demos stream at 200 Hz.
pub fn push_tick_commands(
    batch: &mut TxBatch,
    cmd: &FollowerCommand,
    profile: &FirmwareProfile,
) -> Result<(), CommandError> {
    push(batch, mode_move_j(cmd.speed_pct), profile)?;
    push_joint_targets(batch, &cmd.q_rad, profile)?;
    push(batch, gripper_command(cmd.gripper_stroke_m, cmd.gripper_effort_n_m, cmd.gripper_code), profile)
}

/// 0x471 `07 02`: enable all joints.
pub fn enable_all() -> Frame {
    encode_fixed(Message::MotorEnable(MotorEnable {
        motor: MotorSelect::All,
        command: EnableCommand::Enable,
        reserved: [0; 6],
    }))
}

/// 0x471 `07 01`: disable all joints. De-powers the arm at once: raised links fall.
pub fn disable_all() -> Frame {
    encode_fixed(Message::MotorEnable(MotorEnable {
        motor: MotorSelect::All,
        command: EnableCommand::Disable,
        reserved: [0; 6],
    }))
}

/// 0x150 `01`: the firmware e-stop (joints damp, the arm sinks slowly).
pub fn emergency_stop() -> Frame {
    encode_fixed(Message::MotionControl(MotionControl {
        emergency_stop: EmergencyStopCommand::EmergencyStop,
        ..Default::default()
    }))
}

/// 0x150 `02`: "resume", which resets the arm by cutting motor power: it drops. Only through
/// [`super::ResetSequence`], which needs the operator's confirmation.
pub fn reset_drops_arm() -> Frame {
    encode_fixed(Message::MotionControl(MotionControl {
        emergency_stop: EmergencyStopCommand::ResumeResetDropsArm,
        ..Default::default()
    }))
}

/// 0x4AF query.
pub fn firmware_query() -> Frame {
    Frame::from_payload(0x4AF, FIRMWARE_QUERY_PAYLOAD)
}

/// 0x472 for one joint (0-based) and one kind.
pub fn limit_query(joint: usize, kind: LimitQueryKind) -> Frame {
    let motor = [MotorSelect::J1, MotorSelect::J2, MotorSelect::J3, MotorSelect::J4, MotorSelect::J5, MotorSelect::J6]
        [joint.min(5)];
    encode_fixed(Message::LimitQuery(LimitQuery { motor, query: kind, reserved: [0; 6] }))
}

/// 0x477 asking for the gripper parameters (reply 0x47E).
pub fn gripper_params_query() -> Frame {
    encode_fixed(Message::ParamQuerySet(ParamQuerySet { query: ParamQueryKind::GripperParams, ..Default::default() }))
}

/// Encodes a message whose fields are all constants of this module: it cannot fail.
fn encode_fixed(message: Message) -> Frame {
    message.encode(&FirmwareProfile::SDK_DEFAULT).unwrap_or_else(|_| Frame::from_payload(message.id(), [0; 8]))
}
