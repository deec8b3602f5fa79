//! The follower's feedback aggregator: the latest value of every message with its receive time.
//!
//! Fed frame by frame from the bus (no allocation). The joint state is assembled only from all three
//! of 0x2A5–0x2A7, and its age is the age of the oldest of them.

use std::time::Duration;

use crate::bus::TimedFrame;
use crate::protocol::{
    ArmStatus, CollisionLevelsFeedback, DecodeError, EndVelocityAccelFeedback, FirmwareProfile,
    FirmwareStringAssembler, FirmwareVersion, GripperFeedback, GripperParamsFeedback, Joints12, Joints34, Joints56,
    Message, MotorHighSpeedFeedback, MotorLimitsFeedback, MotorLowSpeedFeedback, MotorMaxAccelFeedback, MotorSelect,
    PosePitchYaw, PoseXy, PoseZRoll, SetAck,
};
use crate::time::MonoTime;

/// A value with the time its frame arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    pub value: T,
    pub t: MonoTime,
}

/// The six joint angles, assembled from 0x2A5–0x2A7 (firmware coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    pub q_rad: [f64; 6],
    /// Receive time of the oldest of the three frames: the state is as old as this.
    pub t_oldest: MonoTime,
    /// Receive time of the newest of the three frames.
    pub t_newest: MonoTime,
}

/// The flange pose the arm reports (0x2A2–0x2A4), in its base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndPose {
    pub xyz_m: [f64; 3],
    /// R = Rz(yaw)·Ry(pitch)·Rx(roll).
    pub roll_pitch_yaw_rad: [f64; 3],
    pub t_oldest: MonoTime,
}

/// One joint's firmware limits (0x473) and max acceleration (0x47C), firmware coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirmwareJointLimits {
    pub min_rad: f64,
    pub max_rad: f64,
    pub max_speed_rad_s: f64,
    /// `None` until 0x47C for this joint arrived.
    pub max_accel_rad_s2: Option<f64>,
}

/// What arrived that the aggregator did not expect on a follower's bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FeedbackCounters {
    pub frames: u64,
    /// IDs the codec does not know.
    pub unknown_ids: u64,
    /// Known IDs with a wrong length.
    pub malformed: u64,
    /// Host commands seen on this bus: another sender (a leader in firmware-teleop wiring, a second host).
    pub foreign_commands: u64,
}

/// Latest feedback of one follower arm.
#[derive(Debug, Clone, Default)]
pub struct FollowerFeedback {
    pub arm_status: Option<Stamped<ArmStatus>>,
    pub pose_xy: Option<Stamped<PoseXy>>,
    pub pose_z_roll: Option<Stamped<PoseZRoll>>,
    pub pose_pitch_yaw: Option<Stamped<PosePitchYaw>>,
    pub joints_12: Option<Stamped<Joints12>>,
    pub joints_34: Option<Stamped<Joints34>>,
    pub joints_56: Option<Stamped<Joints56>>,
    pub gripper: Option<Stamped<GripperFeedback>>,
    pub high_speed: [Option<Stamped<MotorHighSpeedFeedback>>; 6],
    pub low_speed: [Option<Stamped<MotorLowSpeedFeedback>>; 6],
    pub motor_limits: [Option<Stamped<MotorLimitsFeedback>>; 6],
    pub motor_max_accel: [Option<Stamped<MotorMaxAccelFeedback>>; 6],
    pub gripper_params: Option<Stamped<GripperParamsFeedback>>,
    pub end_velocity_accel: Option<Stamped<EndVelocityAccelFeedback>>,
    pub collision_levels: Option<Stamped<CollisionLevelsFeedback>>,
    pub last_ack: Option<Stamped<SetAck>>,
    pub firmware_stream: FirmwareStringAssembler,
    pub counters: FeedbackCounters,
}

fn motor_slot(motor: MotorSelect) -> Option<usize> {
    match motor {
        MotorSelect::J1 => Some(0),
        MotorSelect::J2 => Some(1),
        MotorSelect::J3 => Some(2),
        MotorSelect::J4 => Some(3),
        MotorSelect::J5 => Some(4),
        MotorSelect::J6 => Some(5),
        MotorSelect::All | MotorSelect::Unknown(_) => None,
    }
}

impl FollowerFeedback {
    /// Takes one received frame. A frame that does not decode is counted and reported, never fatal.
    pub fn ingest(&mut self, rx: &TimedFrame, profile: &FirmwareProfile) -> Result<(), DecodeError> {
        self.counters.frames += 1;
        let message = match Message::decode_frame(&rx.frame, profile) {
            Ok(m) => m,
            Err(e) => {
                self.counters.malformed += 1;
                return Err(e);
            }
        };
        let t = rx.rx_time;
        match message {
            Message::ArmStatus(v) => self.arm_status = Some(Stamped { value: v, t }),
            Message::EndPoseXy(v) => self.pose_xy = Some(Stamped { value: v, t }),
            Message::EndPoseZRoll(v) => self.pose_z_roll = Some(Stamped { value: v, t }),
            Message::EndPosePitchYaw(v) => self.pose_pitch_yaw = Some(Stamped { value: v, t }),
            Message::JointFeedback12(v) => self.joints_12 = Some(Stamped { value: v, t }),
            Message::JointFeedback34(v) => self.joints_34 = Some(Stamped { value: v, t }),
            Message::JointFeedback56(v) => self.joints_56 = Some(Stamped { value: v, t }),
            Message::GripperFeedback(v) => self.gripper = Some(Stamped { value: v, t }),
            Message::MotorHighSpeedFeedback(j, v) => self.high_speed[j.zero_based()] = Some(Stamped { value: v, t }),
            Message::MotorLowSpeedFeedback(j, v) => self.low_speed[j.zero_based()] = Some(Stamped { value: v, t }),
            Message::MotorLimitsFeedback(v) => match motor_slot(v.motor) {
                Some(i) => self.motor_limits[i] = Some(Stamped { value: v, t }),
                None => self.counters.malformed += 1,
            },
            Message::MotorMaxAccelFeedback(v) => match motor_slot(v.motor) {
                Some(i) => self.motor_max_accel[i] = Some(Stamped { value: v, t }),
                None => self.counters.malformed += 1,
            },
            Message::GripperParamsFeedback(v) => self.gripper_params = Some(Stamped { value: v, t }),
            Message::EndVelocityAccelFeedback(v) => self.end_velocity_accel = Some(Stamped { value: v, t }),
            Message::CollisionLevelsFeedback(v) => self.collision_levels = Some(Stamped { value: v, t }),
            Message::SetAck(v) => self.last_ack = Some(Stamped { value: v, t }),
            Message::FirmwareFragment(f) => self.firmware_stream.push(&f.text),
            Message::Unknown(_) => self.counters.unknown_ids += 1,
            // Our own queries never come back to us; another host's do.
            _ => self.counters.foreign_commands += 1,
        }
        Ok(())
    }

    /// The joint angles, once all three frames have arrived at least once.
    pub fn joint_state(&self) -> Option<JointState> {
        let (a, b, c) = (self.joints_12?, self.joints_34?, self.joints_56?);
        Some(JointState {
            q_rad: [a.value.j1_rad, a.value.j2_rad, b.value.j3_rad, b.value.j4_rad, c.value.j5_rad, c.value.j6_rad],
            t_oldest: a.t.min(b.t).min(c.t),
            t_newest: a.t.max(b.t).max(c.t),
        })
    }

    /// The joint angles if every one of the three frames is younger than `max_age` at `now`.
    pub fn joints_fresh(&self, now: MonoTime, max_age: Duration) -> Option<JointState> {
        self.joint_state().filter(|s| now.saturating_since(s.t_oldest) <= max_age)
    }

    /// The reported flange pose, once all three frames have arrived.
    pub fn end_pose(&self) -> Option<EndPose> {
        let (a, b, c) = (self.pose_xy?, self.pose_z_roll?, self.pose_pitch_yaw?);
        Some(EndPose {
            xyz_m: [a.value.x_m, a.value.y_m, b.value.z_m],
            roll_pitch_yaw_rad: [b.value.roll_rad, c.value.pitch_rad, c.value.yaw_rad],
            t_oldest: a.t.min(b.t).min(c.t),
        })
    }

    /// Whether all six joint drivers report "enabled" (0x261–0x266 bit 6) in frames newer than `since`.
    pub fn all_joints_enabled_since(&self, since: MonoTime) -> bool {
        self.low_speed.iter().all(|s| s.is_some_and(|s| s.t >= since && s.value.status.driver_enabled()))
    }

    /// Joints (1–6) not yet reporting "enabled" in frames newer than `since`, as a bit set (bit 0 = J1).
    pub fn joints_not_enabled_since(&self, since: MonoTime) -> u8 {
        let mut bits = 0u8;
        for (i, s) in self.low_speed.iter().enumerate() {
            if !s.is_some_and(|s| s.t >= since && s.value.status.driver_enabled()) {
                bits |= 1 << i;
            }
        }
        bits
    }

    /// The firmware joint limits, once 0x473 arrived for all six joints (0x47C is optional).
    pub fn firmware_limits(&self) -> Option<[FirmwareJointLimits; 6]> {
        let mut out =
            [FirmwareJointLimits { min_rad: 0.0, max_rad: 0.0, max_speed_rad_s: 0.0, max_accel_rad_s2: None }; 6];
        for (i, slot) in out.iter_mut().enumerate() {
            let l = self.motor_limits[i]?.value;
            *slot = FirmwareJointLimits {
                min_rad: l.min_angle_rad,
                max_rad: l.max_angle_rad,
                max_speed_rad_s: l.max_speed_rad_s,
                max_accel_rad_s2: self.motor_max_accel[i].map(|a| a.value.max_accel_rad_s2),
            };
        }
        Some(out)
    }

    /// The software version from the 0x4AF reply, once it is complete.
    pub fn firmware_version(&self) -> Option<FirmwareVersion> {
        self.firmware_stream.software_version()
    }

    /// The measured gripper stroke.
    pub fn gripper_stroke_m(&self) -> Option<f64> {
        self.gripper.map(|g| g.value.stroke_m)
    }
}
