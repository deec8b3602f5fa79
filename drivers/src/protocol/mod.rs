//! The PiPER CAN protocol: typed, allocation-free encode and decode of every message hvla and the arms exchange.
//!
//! Layouts follow `piper-can-protocol.md` section 2 (big-endian, 8-byte frames, 11-bit IDs). Decoding
//! never panics: any ID and any length give a [`Message`] (an unknown ID is [`Message::Unknown`]) or a
//! [`DecodeError`]. Encoding refuses values a field cannot represent or the protocol forbids, naming
//! the field. Joint limits are not the codec's business: the safety layer owns them.

pub mod fields;
pub mod firmware;
pub mod messages;
pub mod mit;

use core::fmt;

pub use fields::{Check, FieldError, FieldSink, FieldSource, ProtocolEnum, SourceValue, StatusBits, ValueError};
pub use firmware::{FirmwareProfile, FirmwareStringAssembler, FirmwareVersion, FirmwareVersionError};
pub use messages::*;
pub use mit::MitJointCommand;

/// Largest standard (11-bit) CAN ID.
pub const MAX_STANDARD_ID: u32 = 0x7FF;

/// The 0x4AF payload that asks for the firmware version; any other 0x4AF payload is a reply fragment.
pub const FIRMWARE_QUERY_PAYLOAD: [u8; 8] = [0x01, 0, 0, 0, 0, 0, 0, 0];

/// A classic CAN data frame with an 11-bit ID and up to 8 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

/// Why bytes are not a frame this protocol can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// The ID needs more than 11 bits; PiPER uses standard IDs only.
    NotStandardId { id: u32 },
    /// More than 8 data bytes (classic CAN).
    TooLong { len: usize },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameError::NotStandardId { id } => {
                write!(f, "CAN ID 0x{id:X} is not an 11-bit standard ID (PiPER uses 0x000–0x7FF)")
            }
            FrameError::TooLong { len } => write!(f, "{len} data bytes; a classic CAN frame carries at most 8"),
        }
    }
}

impl std::error::Error for FrameError {}

impl Frame {
    /// A frame from an ID and its data bytes.
    pub fn new(id: u32, data: &[u8]) -> Result<Frame, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::NotStandardId { id });
        }
        if data.len() > 8 {
            return Err(FrameError::TooLong { len: data.len() });
        }
        let mut buf = [0u8; 8];
        buf[..data.len()].copy_from_slice(data);
        Ok(Frame { id: id as u16, len: data.len() as u8, data: buf })
    }

    /// An 8-byte frame; `id` must be a standard ID (it is masked to 11 bits).
    #[inline]
    pub const fn from_payload(id: u16, data: [u8; 8]) -> Frame {
        Frame { id: id & 0x7FF, len: 8, data }
    }

    #[inline]
    pub const fn id(&self) -> u16 {
        self.id
    }

    #[inline]
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    #[inline]
    pub const fn len(&self) -> usize {
        self.len as usize
    }

    #[inline]
    pub const fn is_empty(&self) -> bool {
        self.len == 0
    }
}

/// The MIT frame layout (protocol section 2.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum MitLayout {
    /// Up to S-V1.8-7 (and what piper_sdk speaks): 8-bit torque over ±8 N·m, CRC nibble.
    #[default]
    Torque8Crc,
    /// From S-V1.8-8: 12-bit torque over ±16 N·m, no CRC. Derived from the bit table only: the daemon
    /// refuses MIT on this firmware until commissioning has checked it on an arm.
    Torque12NoCrc,
}

/// A joint number 1–6, for the messages that exist once per joint (0x251–0x256, 0x261–0x266, 0x15A–0x15F).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct JointIndex(u8);

impl JointIndex {
    pub const ALL: [JointIndex; 6] =
        [JointIndex(1), JointIndex(2), JointIndex(3), JointIndex(4), JointIndex(5), JointIndex(6)];

    /// `Some` for 1–6.
    pub const fn new(joint: u8) -> Option<JointIndex> {
        if joint >= 1 && joint <= 6 { Some(JointIndex(joint)) } else { None }
    }

    /// 1–6.
    #[inline]
    pub const fn get(self) -> u8 {
        self.0
    }

    /// 0–5, for arrays.
    #[inline]
    pub const fn zero_based(self) -> usize {
        (self.0 - 1) as usize
    }
}

/// Why a frame could not be decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    Frame(FrameError),
    /// A known ID with a length other than the protocol's 8 bytes.
    WrongLength {
        id: u16,
        message: &'static str,
        len: usize,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::Frame(e) => e.fmt(f),
            DecodeError::WrongLength { id, message, len } => {
                write!(f, "0x{id:03X} ({message}) must carry 8 data bytes, this frame has {len}")
            }
        }
    }
}

impl std::error::Error for DecodeError {}

impl From<FrameError> for DecodeError {
    fn from(e: FrameError) -> Self {
        DecodeError::Frame(e)
    }
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EncodeError {
    /// A field's value cannot be sent.
    Field { message: &'static str, field: &'static str, error: ValueError },
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            EncodeError::Field { message, field, error } => write!(f, "{message}.{field}: {error}"),
        }
    }
}

impl std::error::Error for EncodeError {}

macro_rules! message_table {
    (
        single { $($(#[$sdoc:meta])* $svar:ident($sty:ty) = $sid:literal, $sname:literal;)* }
        per_joint { $($(#[$jdoc:meta])* $jvar:ident($jty:ty) = $jid:literal ..= $jlast:literal, $jname:literal;)* }
    ) => {
        /// Every PiPER message hvla knows, decoded.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub enum Message {
            $($(#[$sdoc])* $svar($sty),)*
            $($(#[$jdoc])* $jvar(JointIndex, $jty),)*
            /// 0x4AF `01 00 00 00 00 00 00 00`: ask for the firmware version.
            FirmwareQuery,
            /// 0x4AF, any other payload: one fragment of the version reply.
            FirmwareFragment(FirmwareFragment),
            /// An ID this codec does not know, kept as it came.
            Unknown(Frame),
        }

        /// Every message name with its ID (per-joint messages: the ID of joint 1), for help text and tests.
        pub const MESSAGE_NAMES: &[(&str, u16, bool)] = &[
            $(($sname, $sid, false),)*
            $(($jname, $jid, true),)*
            ("firmware_query", 0x4AF, false),
            ("firmware_fragment", 0x4AF, false),
        ];

        impl Message {
            /// Decodes one frame. Never panics.
            #[inline]
            pub fn decode(id: u32, data: &[u8], profile: &FirmwareProfile) -> Result<Message, DecodeError> {
                let frame = Frame::new(id, data)?;
                Self::decode_frame(&frame, profile)
            }

            /// Decodes one frame. Never panics.
            #[inline]
            pub fn decode_frame(frame: &Frame, profile: &FirmwareProfile) -> Result<Message, DecodeError> {
                let id = frame.id();
                let name = match Self::name_for_id(id) {
                    Some(name) => name,
                    None => return Ok(Message::Unknown(*frame)),
                };
                if frame.len() != 8 {
                    return Err(DecodeError::WrongLength { id, message: name, len: frame.len() });
                }
                let data = &frame.data;
                Ok(match id {
                    $($sid => Message::$svar(<$sty as Payload>::decode(data, profile)),)*
                    $(id @ $jid..=$jlast => Message::$jvar(
                        JointIndex((id - $jid + 1) as u8),
                        <$jty as Payload>::decode(data, profile),
                    ),)*
                    0x4AF if *data == FIRMWARE_QUERY_PAYLOAD => Message::FirmwareQuery,
                    0x4AF => Message::FirmwareFragment(FirmwareFragment::decode(data, profile)),
                    _ => Message::Unknown(*frame),
                })
            }

            /// The message name of a known ID (`None` for unknown IDs).
            pub fn name_for_id(id: u16) -> Option<&'static str> {
                match id {
                    $($sid => Some($sname),)*
                    $($jid..=$jlast => Some($jname),)*
                    0x4AF => Some("firmware"),
                    _ => None,
                }
            }

            /// The ID of a message name; `joint` is required for per-joint messages.
            pub fn id_for_name(name: &str, joint: Option<JointIndex>) -> Option<u16> {
                match name {
                    $($sname => Some($sid),)*
                    $($jname => joint.map(|j| $jid + j.get() as u16 - 1),)*
                    "firmware_query" | "firmware_fragment" => Some(0x4AF),
                    _ => None,
                }
            }

            /// The snake_case name.
            pub fn name(&self) -> &'static str {
                match self {
                    $(Message::$svar(_) => $sname,)*
                    $(Message::$jvar(..) => $jname,)*
                    Message::FirmwareQuery => "firmware_query",
                    Message::FirmwareFragment(_) => "firmware_fragment",
                    Message::Unknown(_) => "unknown",
                }
            }

            /// The CAN ID this message goes out on.
            pub fn id(&self) -> u16 {
                match self {
                    $(Message::$svar(_) => $sid,)*
                    $(Message::$jvar(joint, _) => $jid + joint.get() as u16 - 1,)*
                    Message::FirmwareQuery | Message::FirmwareFragment(_) => 0x4AF,
                    Message::Unknown(frame) => frame.id(),
                }
            }

            /// The joint of a per-joint message.
            pub fn joint(&self) -> Option<JointIndex> {
                match self {
                    $(Message::$jvar(joint, _) => Some(*joint),)*
                    _ => None,
                }
            }

            /// Encodes the message into a frame, refusing values the protocol forbids.
            #[inline]
            pub fn encode(&self, profile: &FirmwareProfile) -> Result<Frame, EncodeError> {
                self.encode_checked(profile, Check::Protocol)
            }

            /// Encodes any value the wire can carry, also ones the protocol forbids: re-encoding a
            /// decoded or captured frame reproduces it exactly. Not for commands hvla sends.
            #[inline]
            pub fn encode_verbatim(&self, profile: &FirmwareProfile) -> Result<Frame, EncodeError> {
                self.encode_checked(profile, Check::WireOnly)
            }

            /// Encodes the message into a frame under `check`.
            #[inline]
            pub fn encode_checked(&self, profile: &FirmwareProfile, check: Check) -> Result<Frame, EncodeError> {
                let data = match self {
                    $(Message::$svar(p) => p.encode_checked(profile, check)?,)*
                    $(Message::$jvar(_, p) => p.encode_checked(profile, check)?,)*
                    Message::FirmwareQuery => FIRMWARE_QUERY_PAYLOAD,
                    Message::FirmwareFragment(p) => p.encode_checked(profile, check)?,
                    Message::Unknown(frame) => return Ok(*frame),
                };
                Ok(Frame::from_payload(self.id(), data))
            }

            /// Reports the payload's fields (not the ID, name or joint) in wire order.
            pub fn describe(&self, profile: &FirmwareProfile, sink: &mut dyn FieldSink) {
                match self {
                    $(Message::$svar(p) => p.describe(profile, sink),)*
                    $(Message::$jvar(_, p) => p.describe(profile, sink),)*
                    Message::FirmwareQuery => {}
                    Message::FirmwareFragment(p) => p.describe(profile, sink),
                    Message::Unknown(_) => {}
                }
            }

            /// Builds the message for a known `id` from named fields. 0x4AF is a query unless `text_hex` is given.
            pub fn build(id: u16, source: &mut dyn FieldSource, profile: &FirmwareProfile) -> Result<Message, FieldError> {
                Ok(match id {
                    $($sid => Message::$svar(<$sty as Payload>::build(source, profile)?),)*
                    $(id @ $jid..=$jlast => Message::$jvar(
                        JointIndex((id - $jid + 1) as u8),
                        <$jty as Payload>::build(source, profile)?,
                    ),)*
                    0x4AF if source.get("text_hex").is_none() => Message::FirmwareQuery,
                    0x4AF => Message::FirmwareFragment(FirmwareFragment::build(source, profile)?),
                    _ => return Err(FieldError::Invalid {
                        key: "id".into(),
                        reason: format!("0x{id:03X} is not a known PiPER message; give `data_hex` to send raw bytes"),
                    }),
                })
            }

            /// Draws a message of `id` with every field in its allowed range (property tests).
            #[doc(hidden)]
            pub fn sample(id: u16, next_bits: &mut dyn FnMut() -> u64, profile: &FirmwareProfile) -> Option<Message> {
                Some(match id {
                    $($sid => Message::$svar(<$sty as Payload>::sample(next_bits, profile)),)*
                    $(id @ $jid..=$jlast => Message::$jvar(
                        JointIndex((id - $jid + 1) as u8),
                        <$jty as Payload>::sample(next_bits, profile),
                    ),)*
                    _ => return None,
                })
            }

            /// Equal within each field's quantization step.
            pub fn approx_eq(&self, other: &Message, profile: &FirmwareProfile) -> bool {
                match (self, other) {
                    $((Message::$svar(a), Message::$svar(b)) => a.approx_eq(b, profile),)*
                    $((Message::$jvar(ja, a), Message::$jvar(jb, b)) => ja == jb && a.approx_eq(b, profile),)*
                    (a, b) => a == b,
                }
            }
        }

        /// Every ID this codec decodes as a known message.
        pub const KNOWN_IDS: &[u16] = &[
            $($sid,)*
            $($jid, $jid + 1, $jid + 2, $jid + 3, $jid + 4, $jid + 5,)*
            0x4AF,
        ];
    };
}

message_table! {
    single {
        /// 0x2A1.
        ArmStatus(ArmStatus) = 0x2A1, "arm_status";
        /// 0x2A2: flange X, Y.
        EndPoseXy(PoseXy) = 0x2A2, "end_pose_xy";
        /// 0x2A3: flange Z, roll.
        EndPoseZRoll(PoseZRoll) = 0x2A3, "end_pose_z_roll";
        /// 0x2A4: flange pitch, yaw.
        EndPosePitchYaw(PosePitchYaw) = 0x2A4, "end_pose_pitch_yaw";
        /// 0x2A5: joint angles J1, J2.
        JointFeedback12(Joints12) = 0x2A5, "joint_feedback_12";
        /// 0x2A6: joint angles J3, J4.
        JointFeedback34(Joints34) = 0x2A6, "joint_feedback_34";
        /// 0x2A7: joint angles J5, J6.
        JointFeedback56(Joints56) = 0x2A7, "joint_feedback_56";
        /// 0x2A8.
        GripperFeedback(GripperFeedback) = 0x2A8, "gripper_feedback";
        /// 0x473.
        MotorLimitsFeedback(MotorLimitsFeedback) = 0x473, "motor_limits_feedback";
        /// 0x476.
        SetAck(SetAck) = 0x476, "set_ack";
        /// 0x478.
        EndVelocityAccelFeedback(EndVelocityAccelFeedback) = 0x478, "end_velocity_accel_feedback";
        /// 0x47B.
        CollisionLevelsFeedback(CollisionLevelsFeedback) = 0x47B, "collision_levels_feedback";
        /// 0x47C.
        MotorMaxAccelFeedback(MotorMaxAccelFeedback) = 0x47C, "motor_max_accel_feedback";
        /// 0x47E.
        GripperParamsFeedback(GripperParamsFeedback) = 0x47E, "gripper_params_feedback";
        /// 0x121.
        LedControl(LedControl) = 0x121, "led_control";
        /// 0x150.
        MotionControl(MotionControl) = 0x150, "motion_control";
        /// 0x151 (also emitted by a leader).
        ModeControl(ModeControl) = 0x151, "mode_control";
        /// 0x152: Cartesian target X, Y.
        CartesianTargetXy(PoseXy) = 0x152, "cartesian_target_xy";
        /// 0x153: Cartesian target Z, roll.
        CartesianTargetZRoll(PoseZRoll) = 0x153, "cartesian_target_z_roll";
        /// 0x154: Cartesian target pitch, yaw.
        CartesianTargetPitchYaw(PosePitchYaw) = 0x154, "cartesian_target_pitch_yaw";
        /// 0x155: joint target J1, J2 (also emitted by a leader).
        JointTarget12(Joints12) = 0x155, "joint_target_12";
        /// 0x156: joint target J3, J4.
        JointTarget34(Joints34) = 0x156, "joint_target_34";
        /// 0x157: joint target J5, J6.
        JointTarget56(Joints56) = 0x157, "joint_target_56";
        /// 0x158.
        MoveCPoint(MoveCPoint) = 0x158, "move_c_point";
        /// 0x159 (also emitted by a leader).
        GripperCommand(GripperCommand) = 0x159, "gripper_command";
        /// 0x191.
        LeaderHomeRequest(LeaderHomeRequest) = 0x191, "leader_home_request";
        /// 0x470.
        LeaderFollowerConfig(LeaderFollowerConfig) = 0x470, "leader_follower_config";
        /// 0x471.
        MotorEnable(MotorEnable) = 0x471, "motor_enable";
        /// 0x472.
        LimitQuery(LimitQuery) = 0x472, "limit_query";
        /// 0x474.
        SetMotorLimits(SetMotorLimits) = 0x474, "set_motor_limits";
        /// 0x475.
        JointConfig(JointConfig) = 0x475, "joint_config";
        /// 0x477.
        ParamQuerySet(ParamQuerySet) = 0x477, "param_query_set";
        /// 0x479.
        SetEndVelocityAccel(SetEndVelocityAccel) = 0x479, "set_end_velocity_accel";
        /// 0x47A.
        SetCollisionLevels(SetCollisionLevels) = 0x47A, "set_collision_levels";
        /// 0x47D.
        SetGripperParams(SetGripperParams) = 0x47D, "set_gripper_params";
    }
    per_joint {
        /// 0x251–0x256.
        MotorHighSpeedFeedback(MotorHighSpeedFeedback) = 0x251..=0x256, "motor_high_speed_feedback";
        /// 0x261–0x266.
        MotorLowSpeedFeedback(MotorLowSpeedFeedback) = 0x261..=0x266, "motor_low_speed_feedback";
        /// 0x15A–0x15F.
        MitJointCommand(MitJointCommand) = 0x15A..=0x15F, "mit_joint_command";
    }
}

/// Parses exactly `out.len()` bytes of hex (upper or lower case, no separators).
pub fn parse_hex_exact(text: &str, out: &mut [u8]) -> Result<(), String> {
    let t = text.trim();
    if t.len() != 2 * out.len() {
        return Err(format!("expected {} hex digits, got {} (`{t}`)", 2 * out.len(), t.len()));
    }
    parse_hex_into(t, out)
}

/// Parses hex into `out`, which must be exactly half as long as `text`.
fn parse_hex_into(text: &str, out: &mut [u8]) -> Result<(), String> {
    let digit = |c: u8| -> Result<u8, String> {
        (c as char).to_digit(16).map(|d| d as u8).ok_or_else(|| format!("`{}` is not a hex digit", c as char))
    };
    for (i, pair) in text.as_bytes().chunks(2).enumerate() {
        out[i] = (digit(pair[0])? << 4) | digit(pair[1])?;
    }
    Ok(())
}

/// Parses up to 8 bytes of hex (an even number of digits).
pub fn parse_hex_data(text: &str) -> Result<([u8; 8], usize), String> {
    let t = text.trim();
    if !t.len().is_multiple_of(2) {
        return Err(format!("odd number of hex digits in `{t}`"));
    }
    if t.len() > 16 {
        return Err(format!("{} data bytes; a classic CAN frame carries at most 8", t.len() / 2));
    }
    let mut out = [0u8; 8];
    parse_hex_into(t, &mut out[..t.len() / 2])?;
    Ok((out, t.len() / 2))
}

/// Writes `data` as upper-case hex into `out` and returns it as a string slice.
pub fn hex_upper<'a>(data: &[u8], out: &'a mut [u8; 16]) -> &'a str {
    const DIGITS: &[u8; 16] = b"0123456789ABCDEF";
    let n = data.len().min(8);
    for (i, b) in data[..n].iter().enumerate() {
        out[2 * i] = DIGITS[(b >> 4) as usize];
        out[2 * i + 1] = DIGITS[(b & 0xF) as usize];
    }
    // Only ASCII hex digits were written.
    core::str::from_utf8(&out[..2 * n]).unwrap_or("")
}

#[cfg(test)]
mod tests;
