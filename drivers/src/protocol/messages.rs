//! The PiPER payloads, one struct per message layout, declared as field tables (protocol document section 2).
//!
//! Every struct here is 8 bytes on the wire. Physical fields are `f64` in SI units with the unit in the
//! name; enumerations keep undefined values as `Unknown(u8)`; reserved bytes are kept as received so
//! that re-encoding a decoded frame reproduces it bit for bit. Frames that a leader arm emits
//! (0x151, 0x155–0x157, 0x159) use the host-command layouts below unchanged.

use super::fields::{
    Bits, Check, DeciDegree, DeciVolt, DegreeCelsius, Enum, FieldError, FieldKind, FieldSink, FieldSource,
    GripperEffort, I8, I16, I32, Int, JointConfigAccel, JointMaxSpeed, Micrometre, MilliAmpere, MilliDegree,
    MilliMetrePerSecond, MilliMetrePerSecond2, MilliNewtonMetre, MilliRadPerSecond, MilliRadPerSecond2, MilliRadian,
    Millimetre, MotorMaxAccel, OrUnchanged, Percent, Quantity, RawU8, RawU16, Reserved, Text8, U8, U16, ValueError,
    protocol_enum, status_bits,
};
use super::{EncodeError, FirmwareProfile};

/// One 8-byte payload layout.
pub trait Payload: Sized + Copy + PartialEq + core::fmt::Debug {
    /// The snake_case message name used by `hvla can` and in logs.
    const NAME: &'static str;
    /// Reads the payload. Never fails: every byte pattern is a value.
    fn decode(data: &[u8; 8], profile: &FirmwareProfile) -> Self;
    /// Writes the payload, or names the first field whose value cannot be sent under `check`.
    fn encode_checked(&self, profile: &FirmwareProfile, check: Check) -> Result<[u8; 8], EncodeError>;
    /// Writes the payload, refusing values the protocol forbids.
    #[inline]
    fn encode(&self, profile: &FirmwareProfile) -> Result<[u8; 8], EncodeError> {
        self.encode_checked(profile, Check::Protocol)
    }
    /// Reports every field, in wire order.
    fn describe(&self, profile: &FirmwareProfile, sink: &mut dyn FieldSink);
    /// Builds the payload from named fields; `_raw` forms win.
    fn build(source: &mut dyn FieldSource, profile: &FirmwareProfile) -> Result<Self, FieldError>;
    /// Equal within each field's quantization step.
    fn approx_eq(&self, other: &Self, profile: &FirmwareProfile) -> bool;
    /// A payload with every field drawn from its allowed range (property tests).
    fn sample(next_bits: &mut dyn FnMut() -> u64, profile: &FirmwareProfile) -> Self;
}

macro_rules! payload {
    ($(#[$doc:meta])* $name:ident = $label:literal { $($(#[$fdoc:meta])* $field:ident : $kind:ty),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Default)]
        pub struct $name {
            $($(#[$fdoc])* pub $field: <$kind as FieldKind>::Value,)*
        }

        const _: () = assert!(0 $(+ <$kind as FieldKind>::LEN)* == 8, "a payload must be exactly 8 bytes");

        impl Payload for $name {
            const NAME: &'static str = $label;

            #[inline]
            fn decode(data: &[u8; 8], profile: &FirmwareProfile) -> Self {
                let mut at = 0usize;
                $(
                    let $field = <$kind as FieldKind>::read(&data[at..at + <$kind as FieldKind>::LEN], profile);
                    at += <$kind as FieldKind>::LEN;
                )*
                let _ = at;
                Self { $($field,)* }
            }

            #[inline]
            fn encode_checked(&self, profile: &FirmwareProfile, check: Check) -> Result<[u8; 8], EncodeError> {
                let mut out = [0u8; 8];
                let mut at = 0usize;
                $(
                    <$kind as FieldKind>::write(self.$field, &mut out[at..at + <$kind as FieldKind>::LEN], profile, check)
                        .map_err(|error: ValueError| EncodeError::Field { message: $label, field: stringify!($field), error })?;
                    at += <$kind as FieldKind>::LEN;
                )*
                let _ = at;
                Ok(out)
            }

            fn describe(&self, profile: &FirmwareProfile, sink: &mut dyn FieldSink) {
                $( <$kind as FieldKind>::describe(stringify!($field), self.$field, profile, sink); )*
            }

            fn build(source: &mut dyn FieldSource, profile: &FirmwareProfile) -> Result<Self, FieldError> {
                Ok(Self { $($field: <$kind as FieldKind>::build(stringify!($field), source, profile)?,)* })
            }

            fn approx_eq(&self, other: &Self, profile: &FirmwareProfile) -> bool {
                true $(&& <$kind as FieldKind>::close(self.$field, other.$field, profile))*
            }

            fn sample(next_bits: &mut dyn FnMut() -> u64, profile: &FirmwareProfile) -> Self {
                Self { $($field: <$kind as FieldKind>::sample(next_bits(), profile),)* }
            }
        }
    };
}

type Angle32 = Quantity<I32, MilliDegree>;
type Length32 = Quantity<I32, Micrometre>;

// ---------------------------------------------------------------------------------------------
// Enumerations shared by several messages.

protocol_enum! {
    /// Control mode (0x2A1 byte 0, 0x151 byte 0).
    ControlMode {
        Standby = 0x00 => "standby",
        /// The only mode hvla commands the arm in.
        CanCommand = 0x01 => "can_command",
        Teach = 0x02 => "teach",
        Ethernet = 0x03 => "ethernet",
        Wifi = 0x04 => "wifi",
        RemoteController = 0x05 => "remote_controller",
        /// A leader arm's linkage-teach-input mode.
        LinkageTeachInput = 0x06 => "linkage_teach_input",
        OfflineTrajectory = 0x07 => "offline_trajectory",
    }
}

protocol_enum! {
    /// MOVE mode (0x151 byte 1, 0x2A1 byte 2).
    MoveMode {
        MoveP = 0x00 => "move_p",
        /// Joint-space position-velocity streaming: what hvla uses.
        MoveJ = 0x01 => "move_j",
        MoveL = 0x02 => "move_l",
        MoveC = 0x03 => "move_c",
        /// MIT mode up to S-V1.8-7.
        MoveM = 0x04 => "move_m",
        MoveCpv = 0x05 => "move_cpv",
        /// MIT mode from S-V1.8-8 on.
        MoveMit = 0x06 => "move_mit",
        /// Sent by pyAgxArm to change only the speed or installation; undocumented.
        Unchanged = 0xFF => "unchanged",
    }
}

protocol_enum! {
    /// Arm status (0x2A1 byte 1).
    ArmStatusCode {
        Normal = 0x00 => "normal",
        EmergencyStop = 0x01 => "emergency_stop",
        NoIkSolution = 0x02 => "no_ik_solution",
        Singularity = 0x03 => "singularity",
        TargetAngleOverLimit = 0x04 => "target_angle_over_limit",
        JointCommunicationError = 0x05 => "joint_communication_error",
        JointBrakeNotReleased = 0x06 => "joint_brake_not_released",
        Collision = 0x07 => "collision",
        OverspeedDuringDragTeach = 0x08 => "overspeed_during_drag_teach",
        JointStateAbnormal = 0x09 => "joint_state_abnormal",
        OtherError = 0x0A => "other_error",
        TeachRecording = 0x0B => "teach_recording",
        TeachExecuting = 0x0C => "teach_executing",
        TeachPaused = 0x0D => "teach_paused",
        MainBoardOverTemperature = 0x0E => "main_board_over_temperature",
        BleederResistorOverTemperature = 0x0F => "bleeder_resistor_over_temperature",
    }
}

protocol_enum! {
    /// Teach (drag) status (0x2A1 byte 3).
    TeachStatus {
        Off = 0x00 => "off",
        Recording = 0x01 => "recording",
        RecordingEnded = 0x02 => "recording_ended",
        Replaying = 0x03 => "replaying",
        Paused = 0x04 => "paused",
        Resumed = 0x05 => "resumed",
        Terminated = 0x06 => "terminated",
        MovingToStart = 0x07 => "moving_to_start",
    }
}

protocol_enum! {
    /// Motion status (0x2A1 byte 4).
    MotionStatus {
        TargetReached = 0x00 => "target_reached",
        NotReached = 0x01 => "not_reached",
    }
}

status_bits! {
    /// Per-joint bits J1..J6 in bits 0..5 (0x2A1 bytes 6 and 7); bits 6–7 reserved and kept.
    JointBits {
        0 => j1, 1 => j2, 2 => j3, 3 => j4, 4 => j5, 5 => j6,
    }
}

status_bits! {
    /// Gripper status (0x2A8 byte 6).
    GripperStatus {
        0 => supply_under_voltage,
        1 => motor_over_temperature,
        2 => driver_over_current,
        3 => driver_over_temperature,
        4 => sensor_fault,
        5 => driver_error,
        /// The gripper driver is enabled.
        6 => driver_enabled,
        /// The gripper has been zeroed.
        7 => homed,
    }
}

status_bits! {
    /// Joint driver status (0x261–0x266 byte 5), names as of the 2024-07-25 firmware.
    DriverStatus {
        0 => supply_under_voltage,
        1 => motor_over_temperature,
        2 => driver_over_current,
        3 => driver_over_temperature,
        4 => collision_protection_triggered,
        5 => driver_error,
        /// The joint driver is enabled; the SDK decides "arm enabled" from this bit of all six joints.
        6 => driver_enabled,
        7 => stall_protection_triggered,
    }
}

protocol_enum! {
    /// Which motor a configuration frame addresses (0x471–0x475, 0x47C).
    MotorSelect {
        J1 = 1 => "j1", J2 = 2 => "j2", J3 = 3 => "j3", J4 = 4 => "j4", J5 = 5 => "j5", J6 = 6 => "j6",
        /// All joints (the consensus of the sources; 0xFF is untested).
        All = 7 => "all",
    }
}

protocol_enum! {
    /// A byte that means "yes" when it is 0xAE.
    AeFlag {
        No = 0x00 => "no",
        Yes = 0xAE => "yes",
    }
}

// ---------------------------------------------------------------------------------------------
// Feedback, arm → host.

payload! {
    /// 0x2A1: arm status, ~200 Hz.
    ArmStatus = "arm_status" {
        control_mode: Enum<ControlMode>,
        arm_status: Enum<ArmStatusCode>,
        move_mode: Enum<MoveMode>,
        teach_status: Enum<TeachStatus>,
        motion_status: Enum<MotionStatus>,
        /// Offline-trajectory point index.
        trajectory_point_index: RawU8,
        /// Bits set for joints whose angle is over a limit.
        angle_limit_exceeded: Bits<JointBits>,
        /// Bits set for joints with a communication error.
        communication_error: Bits<JointBits>,
    }
}

payload! {
    /// 0x2A2: flange position X, Y in the base frame. 0x152 (Cartesian target) uses this layout too.
    PoseXy = "pose_xy" { x_m: Length32, y_m: Length32 }
}

payload! {
    /// 0x2A3: flange Z and roll (R = Rz·Ry·Rx). 0x153 uses this layout too.
    PoseZRoll = "pose_z_roll" { z_m: Length32, roll_rad: Angle32 }
}

payload! {
    /// 0x2A4: flange pitch and yaw. 0x154 uses this layout too.
    PosePitchYaw = "pose_pitch_yaw" { pitch_rad: Angle32, yaw_rad: Angle32 }
}

payload! {
    /// Joint angles J1, J2 (0.001° steps): 0x2A5 (feedback) and 0x155 (target, also emitted by a leader).
    Joints12 = "joints_12" { j1_rad: Angle32, j2_rad: Angle32 }
}

payload! {
    /// Joint angles J3, J4: 0x2A6 and 0x156.
    Joints34 = "joints_34" { j3_rad: Angle32, j4_rad: Angle32 }
}

payload! {
    /// Joint angles J5, J6: 0x2A7 and 0x157.
    Joints56 = "joints_56" { j5_rad: Angle32, j6_rad: Angle32 }
}

payload! {
    /// 0x2A8: gripper feedback.
    GripperFeedback = "gripper_feedback" {
        /// Jaw opening; 0 is fully closed.
        stroke_m: Length32,
        torque_n_m: Quantity<I16, MilliNewtonMetre>,
        status: Bits<GripperStatus>,
        /// Reserved per piper_sdk; pyAgxArm reads 0x01 as "angle mode" on newer firmware (unverified).
        gripper_mode: RawU8,
    }
}

payload! {
    /// 0x251–0x256: joint driver high-speed feedback, ~200 Hz.
    MotorHighSpeedFeedback = "motor_high_speed_feedback" {
        speed_rad_s: Quantity<I16, MilliRadPerSecond>,
        current_a: Quantity<I16, MilliAmpere>,
        /// Motor position, 0.001 rad (whether it shares the joint angle's zero is a commissioning item).
        position_rad: Quantity<I32, MilliRadian>,
    }
}

payload! {
    /// 0x261–0x266: joint driver low-speed feedback, ~40 Hz.
    MotorLowSpeedFeedback = "motor_low_speed_feedback" {
        supply_voltage_v: Quantity<U16, DeciVolt>,
        driver_temperature_c: Quantity<I16, DegreeCelsius>,
        motor_temperature_c: Quantity<I8, DegreeCelsius>,
        status: Bits<DriverStatus>,
        /// Always 0 on joints without bus-current sensing.
        bus_current_a: Quantity<U16, MilliAmpere>,
    }
}

payload! {
    /// 0x473: a motor's firmware angle limits and max speed (reply to 0x472 with `angle_and_max_speed`).
    MotorLimitsFeedback = "motor_limits_feedback" {
        motor: Enum<MotorSelect>,
        max_angle_rad: Quantity<I16, DeciDegree>,
        min_angle_rad: Quantity<I16, DeciDegree>,
        /// Unit per the firmware profile (protocol section 2.8).
        max_speed_rad_s: Quantity<U16, JointMaxSpeed>,
        reserved: Reserved<1>,
    }
}

protocol_enum! {
    /// Result of a trajectory package transfer (0x476 byte 3).
    PackageResult {
        None = 0x00 => "none",
        ReceivedCrcOk = 0xAE => "received_crc_ok",
        CrcFailed = 0xEE => "crc_failed",
    }
}

payload! {
    /// 0x476: acknowledgement of a set command.
    SetAck = "set_ack" {
        /// Low byte of the acknowledged command's ID (0x71 for 0x471 ...; 0x50 for a trajectory point).
        acked_id_low_byte: RawU8,
        /// 0x01 when a 0x475 set-zero succeeded.
        zero_set_result: RawU8,
        trajectory_point_index: RawU8,
        package_result: Enum<PackageResult>,
        package_name_index: RawU16,
        package_crc16: RawU16,
    }
}

payload! {
    /// 0x478: end-effector velocity and acceleration limits (reply to 0x477 `end_velocity_accel`).
    EndVelocityAccelFeedback = "end_velocity_accel_feedback" {
        max_linear_velocity_m_s: Quantity<U16, MilliMetrePerSecond>,
        max_angular_velocity_rad_s: Quantity<U16, MilliRadPerSecond>,
        max_linear_accel_m_s2: Quantity<U16, MilliMetrePerSecond2>,
        max_angular_accel_rad_s2: Quantity<U16, MilliRadPerSecond2>,
    }
}

payload! {
    /// 0x47B: collision protection level per joint (reply to 0x477 `collision_levels`), 0 = off.
    CollisionLevelsFeedback = "collision_levels_feedback" {
        j1_level: RawU8, j2_level: RawU8, j3_level: RawU8, j4_level: RawU8, j5_level: RawU8, j6_level: RawU8,
        reserved: Reserved<2>,
    }
}

payload! {
    /// 0x47C: a motor's max acceleration (reply to 0x472 with `max_accel`).
    MotorMaxAccelFeedback = "motor_max_accel_feedback" {
        motor: Enum<MotorSelect>,
        /// Unit per the firmware profile (protocol section 2.8).
        max_accel_rad_s2: Quantity<U16, MotorMaxAccel>,
        reserved: Reserved<5>,
    }
}

payload! {
    /// 0x47E: gripper / teach-pendant parameters (reply to 0x477 `gripper_params`).
    GripperParamsFeedback = "gripper_params_feedback" {
        /// On a leader: scales the stroke it sends (100–200 %).
        teach_stroke_coefficient_pct: Percent<0, 255>,
        /// 0 = never configured, 0.07 = small gripper, 0.1 = large gripper.
        max_stroke_m: Quantity<U8, Millimetre>,
        teach_friction: RawU8,
        reserved: Reserved<5>,
    }
}

payload! {
    /// 0x4AF reply: one fragment of the firmware's ASCII version stream.
    FirmwareFragment = "firmware_fragment" { text: Text8 }
}

// ---------------------------------------------------------------------------------------------
// Commands, host → arm.

protocol_enum! {
    /// 0x150 byte 0.
    EmergencyStopCommand {
        None = 0x00 => "none",
        /// Firmware e-stop: joints damp, the arm sinks slowly.
        EmergencyStop = 0x01 => "emergency_stop",
        /// "Resume": cuts motor power, the arm drops.
        ResumeResetDropsArm = 0x02 => "resume_reset_drops_arm",
    }
}

protocol_enum! {
    /// 0x150 byte 1.
    TrajectoryCommand {
        Off = 0x00 => "off",
        PausePlanning = 0x01 => "pause_planning",
        StartOrContinue = 0x02 => "start_or_continue",
        ClearCurrent = 0x03 => "clear_current",
        ClearAll = 0x04 => "clear_all",
        GetCurrent = 0x05 => "get_current",
        Terminate = 0x06 => "terminate",
        Transfer = 0x07 => "transfer",
        TransferEnd = 0x08 => "transfer_end",
    }
}

protocol_enum! {
    /// 0x150 byte 2.
    DragTeachCommand {
        Off = 0x00 => "off",
        StartRecording = 0x01 => "start_recording",
        StopRecording = 0x02 => "stop_recording",
        Replay = 0x03 => "replay",
        Pause = 0x04 => "pause",
        Resume = 0x05 => "resume",
        Terminate = 0x06 => "terminate",
        MoveToStart = 0x07 => "move_to_start",
    }
}

payload! {
    /// 0x150: e-stop, offline trajectory and drag-teach commands.
    MotionControl = "motion_control" {
        emergency_stop: Enum<EmergencyStopCommand>,
        trajectory: Enum<TrajectoryCommand>,
        drag_teach: Enum<DragTeachCommand>,
        trajectory_point_index: RawU8,
        package_name_index: RawU16,
        package_crc16: RawU16,
    }
}

protocol_enum! {
    /// 0x151 byte 3.
    FollowMode {
        /// Position-velocity control (the default, what hvla streams in).
        PositionVelocity = 0x00 => "position_velocity",
        /// MIT / "high-follow" (with MOVE J).
        Mit = 0xAD => "mit",
        Invalid = 0xFF => "invalid",
    }
}

protocol_enum! {
    /// 0x151 byte 5 (firmware ≥ V1.5-2).
    InstallationPosition {
        Unchanged = 0x00 => "unchanged",
        UprightHorizontal = 0x01 => "upright_horizontal",
        SideMountLeft = 0x02 => "side_mount_left",
        SideMountRight = 0x03 => "side_mount_right",
    }
}

payload! {
    /// 0x151: control mode, MOVE mode, speed. Also emitted by a leader arm.
    ModeControl = "mode_control" {
        control_mode: Enum<ControlMode>,
        move_mode: Enum<MoveMode>,
        /// Speed scaling in position-velocity modes, 0–100 %.
        speed_pct: Percent<0, 100>,
        follow_mode: Enum<FollowMode>,
        /// Offline trajectory dwell in seconds (0–254), 255 = end of trajectory.
        offline_dwell: RawU8,
        installation: Enum<InstallationPosition>,
        reserved: Reserved<2>,
    }
}

protocol_enum! {
    /// 0x158 byte 0.
    MoveCPointKind {
        Invalid = 0x00 => "invalid",
        Start = 0x01 => "start",
        Middle = 0x02 => "middle",
        End = 0x03 => "end",
    }
}

payload! {
    /// 0x158: which MOVE C point the last Cartesian target was.
    MoveCPoint = "move_c_point" { point: Enum<MoveCPointKind>, reserved: Reserved<7> }
}

protocol_enum! {
    /// 0x159 byte 6: bit0 enable, bit1 clear error; 0x04–0x06 are pyAgxArm's angle-mode codes (unverified).
    GripperCode {
        Disable = 0x00 => "disable",
        Enable = 0x01 => "enable",
        DisableClearError = 0x02 => "disable_clear_error",
        EnableClearError = 0x03 => "enable_clear_error",
        DisableAngleMode = 0x04 => "disable_angle_mode",
        EnableAngleMode = 0x05 => "enable_angle_mode",
        ResetAngleMode = 0x06 => "reset_angle_mode",
    }
}

payload! {
    /// 0x159: gripper command. Also emitted by a leader arm (its teach-pendant handle).
    GripperCommand = "gripper_command" {
        stroke_m: Length32,
        /// 0–5 N·m.
        effort_n_m: Quantity<U16, GripperEffort>,
        code: Enum<GripperCode>,
        /// `yes` sets the current position as the gripper zero (send with `disable`, jaws closed).
        set_zero: Enum<AeFlag>,
    }
}

protocol_enum! {
    /// 0x470 byte 0.
    LinkageSetting {
        Invalid = 0x00 => "invalid",
        /// Teach-input (leader) arm: stops its feedback, emits 0x151/0x155–0x157/0x159.
        Leader = 0xFA => "leader",
        /// Motion-output (follower) arm, the factory default.
        Follower = 0xFC => "follower",
    }
}

protocol_enum! {
    /// 0x470 bytes 1–3: an ID offset (0x2Ax → 0x2Bx / 0x2Cx, 0x15x → 0x16x / 0x17x).
    IdOffset {
        None = 0x00 => "none",
        Plus0x10 = 0x10 => "plus_0x10",
        Plus0x20 = 0x20 => "plus_0x20",
    }
}

payload! {
    /// 0x470: leader/follower configuration and ID offsets (stored in flash).
    LeaderFollowerConfig = "leader_follower_config" {
        linkage: Enum<LinkageSetting>,
        feedback_id_offset: Enum<IdOffset>,
        control_id_offset: Enum<IdOffset>,
        linkage_target_id_offset: Enum<IdOffset>,
        reserved: Reserved<4>,
    }
}

protocol_enum! {
    /// 0x471 byte 1.
    EnableCommand {
        /// De-powers immediately: raised links fall.
        Disable = 0x01 => "disable",
        Enable = 0x02 => "enable",
    }
}

payload! {
    /// 0x471: motor enable / disable.
    MotorEnable = "motor_enable" { motor: Enum<MotorSelect>, command: Enum<EnableCommand>, reserved: Reserved<6> }
}

protocol_enum! {
    /// 0x472 byte 1.
    LimitQueryKind {
        /// Reply 0x473.
        AngleAndMaxSpeed = 0x01 => "angle_and_max_speed",
        /// Reply 0x47C.
        MaxAccel = 0x02 => "max_accel",
    }
}

payload! {
    /// 0x472: query a motor's limits.
    LimitQuery = "limit_query" { motor: Enum<MotorSelect>, query: Enum<LimitQueryKind>, reserved: Reserved<6> }
}

payload! {
    /// 0x474: set a motor's firmware angle limits and max speed (written to flash); `None` = do not change.
    SetMotorLimits = "set_motor_limits" {
        motor: Enum<MotorSelect>,
        max_angle_rad: OrUnchanged<I16, DeciDegree>,
        min_angle_rad: OrUnchanged<I16, DeciDegree>,
        /// Unit per the firmware profile (protocol section 2.8).
        max_speed_rad_s: OrUnchanged<U16, JointMaxSpeed>,
        reserved: Reserved<1>,
    }
}

payload! {
    /// 0x475: joint configuration: set zero, max acceleration, clear error.
    JointConfig = "joint_config" {
        motor: Enum<MotorSelect>,
        set_zero: Enum<AeFlag>,
        accel_valid: Enum<AeFlag>,
        /// 0.01 rad/s² steps, 0–5 rad/s²; `None` = do not change.
        max_accel_rad_s2: OrUnchanged<U16, JointConfigAccel>,
        clear_error: Enum<AeFlag>,
        reserved: Reserved<2>,
    }
}

protocol_enum! {
    /// 0x477 byte 0.
    ParamQueryKind {
        None = 0x00 => "none",
        /// Reply 0x478.
        EndVelocityAccel = 0x01 => "end_velocity_accel",
        /// Reply 0x47B.
        CollisionLevels = 0x02 => "collision_levels",
        TrajectoryIndex = 0x03 => "trajectory_index",
        /// Reply 0x47E.
        GripperParams = 0x04 => "gripper_params",
        /// Reply 0x488 (pyAgxArm).
        AssistanceRating = 0x05 => "assistance_rating",
    }
}

protocol_enum! {
    /// 0x477 byte 1.
    SetDefaults {
        None = 0x00 => "none",
        EndVelocityAccel = 0x01 => "end_velocity_accel",
        /// All joint limits, max speeds and accelerations back to factory values.
        AllJointLimits = 0x02 => "all_joint_limits",
    }
}

protocol_enum! {
    /// 0x477 byte 2: periodic 0x481–0x486 feedback (0x01 = on per the majority of sources).
    LinkFeedbackSwitch {
        Unchanged = 0x00 => "unchanged",
        On = 0x01 => "on",
        Off = 0x02 => "off",
    }
}

protocol_enum! {
    /// 0x477 byte 4.
    Payload477Load {
        Empty = 0x00 => "empty",
        Half = 0x01 => "half",
        Full = 0x02 => "full",
        Invalid = 0x03 => "invalid",
    }
}

payload! {
    /// 0x477: parameter query and set.
    ParamQuerySet = "param_query_set" {
        query: Enum<ParamQueryKind>,
        set_defaults: Enum<SetDefaults>,
        link_feedback: Enum<LinkFeedbackSwitch>,
        load_valid: Enum<AeFlag>,
        load: Enum<Payload477Load>,
        reserved: Reserved<3>,
    }
}

payload! {
    /// 0x479: set end-effector velocity and acceleration limits; `None` = do not change.
    SetEndVelocityAccel = "set_end_velocity_accel" {
        max_linear_velocity_m_s: OrUnchanged<U16, MilliMetrePerSecond>,
        max_angular_velocity_rad_s: OrUnchanged<U16, MilliRadPerSecond>,
        max_linear_accel_m_s2: OrUnchanged<U16, MilliMetrePerSecond2>,
        max_angular_accel_rad_s2: OrUnchanged<U16, MilliRadPerSecond2>,
    }
}

payload! {
    /// 0x47A: set the collision protection level per joint, 0 (off) – 8.
    SetCollisionLevels = "set_collision_levels" {
        j1_level: Int<U8, 0, 8>, j2_level: Int<U8, 0, 8>, j3_level: Int<U8, 0, 8>,
        j4_level: Int<U8, 0, 8>, j5_level: Int<U8, 0, 8>, j6_level: Int<U8, 0, 8>,
        reserved: Reserved<2>,
    }
}

payload! {
    /// 0x47D: set gripper / teach-pendant parameters. A new gripper must be configured once or it stays at 0.
    SetGripperParams = "set_gripper_params" {
        /// 100–200 %.
        teach_stroke_coefficient_pct: Percent<100, 200>,
        /// 0.07 (small gripper) or 0.1 (large gripper); 0 = invalid.
        max_stroke_m: Quantity<U8, Millimetre>,
        /// 1–10 (firmware ≥ V1.5-8).
        teach_friction: Int<U8, 1, 10>,
        reserved: Reserved<5>,
    }
}

payload! {
    /// 0x121: LED control.
    LedControl = "led_control" {
        /// 0x01 = the command is valid.
        valid: RawU8,
        joint: RawU8,
        /// 0–254, 0xFF = all LEDs.
        led_index: RawU8,
        red: RawU8,
        green: RawU8,
        blue: RawU8,
        reserved: Reserved<1>,
        rolling_counter: RawU8,
    }
}

payload! {
    /// 0x191: leader "go home" request (firmware ≥ V1.7-4). Known payloads: see [`LeaderHomeRequest::mode`].
    LeaderHomeRequest = "leader_home_request" {
        request: RawU8,
        leader_home: RawU8,
        follower_home: RawU8,
        reserved: Reserved<5>,
    }
}

/// The three documented 0x191 requests.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeaderHomeMode {
    /// `01 00 00`: back to zero-force drag / master-slave mode.
    RestoreDrag,
    /// `01 01 01`: the leader goes home.
    LeaderHome,
    /// `01 00 01`: leader and follower go home together.
    BothHome,
}

impl LeaderHomeRequest {
    /// The request for `mode`, with the documented bytes.
    pub fn new(mode: LeaderHomeMode) -> Self {
        let (leader_home, follower_home) = match mode {
            LeaderHomeMode::RestoreDrag => (0, 0),
            LeaderHomeMode::LeaderHome => (1, 1),
            LeaderHomeMode::BothHome => (0, 1),
        };
        Self { request: 1, leader_home, follower_home, reserved: [0; 5] }
    }

    /// Which documented request this is, if any.
    pub fn mode(&self) -> Option<LeaderHomeMode> {
        match (self.request, self.leader_home, self.follower_home, self.reserved) {
            (1, 0, 0, [0, 0, 0, 0, 0]) => Some(LeaderHomeMode::RestoreDrag),
            (1, 1, 1, [0, 0, 0, 0, 0]) => Some(LeaderHomeMode::LeaderHome),
            (1, 0, 1, [0, 0, 0, 0, 0]) => Some(LeaderHomeMode::BothHome),
            _ => None,
        }
    }
}
