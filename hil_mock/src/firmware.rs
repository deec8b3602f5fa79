//! The simulated PiPER follower firmware: what one arm's main controller does with the frames it gets, and what it sends.
//!
//! Faithful to `piper-can-protocol.md`: periodic feedback at 200 Hz (0x2A1–0x2A8, 0x251–0x256) and
//! 40 Hz (0x261–0x266), query replies and 0x476 acks, enable bits, modes, MOVE J tracking with the
//! speed % and limits, no command watchdog (it holds its last target forever), e-stop damping sag,
//! the reset power-cut drop, targets beyond the firmware limits → status 0x04. The end pose comes
//! from the protocol's DH table ([`crate::dh`]). [`FirmwareVariant`] sets how one unit answers the protocol's
//! VERIFY items (units, zero, motor offsets, 0x477 polarity, rates), for `hvla commission` and its tests.

use std::collections::VecDeque;

use hvla_drivers::bus::Bus;
use hvla_drivers::protocol::*;
use hvla_drivers::time::MonoTime;

use crate::dh::{DhOffsets, reported_end_pose};
use crate::faults::ArmFaults;

/// Settings of one simulated follower.
#[derive(Debug, Clone, PartialEq)]
pub struct FollowerConfig {
    /// The software version it reports (0x4AF).
    pub firmware: FirmwareVersion,
    /// Initial joint angles, firmware coordinates (the rest pose, on the J2/J3 limits, by default).
    pub initial_q_rad: [f64; 6],
    /// Factory firmware limits (0x473), firmware coordinates: piper_sdk's table.
    pub limits_rad: [(f64, f64); 6],
    /// Factory max joint speed (0x473), rad/s.
    pub max_speed_rad_s: [f64; 6],
    /// Factory max joint acceleration (0x47C), rad/s².
    pub max_accel_rad_s2: [f64; 6],
    /// Time constant of MOVE J tracking (the position loop's lag).
    pub track_lag_s: f64,
    /// 0x47E max stroke; 0 = a gripper that was never configured.
    pub gripper_max_stroke_m: f64,
    pub gripper_speed_m_s: f64,
    pub initial_stroke_m: f64,
    /// How fast raised links sink during the firmware e-stop (damping, no brakes).
    pub estop_sag_rad_s: f64,
    /// How fast J2/J3 fall when power is cut (reset, disable).
    pub power_cut_drop_rad_s: f64,
    /// Holding current reported per joint while enabled, A.
    pub holding_current_a: f64,
    /// How this unit answers where the sources disagree (protocol section 2.8); the default is the one
    /// hil_mock always simulated.
    pub variant: FirmwareVariant,
}

/// The answers one firmware build gives to the protocol document's VERIFY items, so that `hvla commission`
/// can be tested against each hypothesis (and against a unit that fits none).
#[derive(Debug, Clone, PartialEq)]
pub struct FirmwareVariant {
    /// Unit of the max joint speed it sends in 0x473 and reads in 0x474, rad/s per raw count
    /// (piper_sdk: 0.001; the protocol transcription and pyAgxArm: 0.01).
    pub speed_rad_s_per_raw: f64,
    /// Unit of the max acceleration it sends in 0x47C, rad/s² per raw count (piper_sdk: 0.001; pyAgxArm: 0.01).
    /// 0x475 is read in 0.01 rad/s² (every source agrees).
    pub accel_rad_s2_per_raw: f64,
    /// The J2/J3 zero its end pose (0x2A2–0x2A4) uses; `None`: the one its firmware string implies.
    pub end_pose_zero: Option<DhOffsets>,
    /// Added to the joint angles before the end pose is computed: a zero that fits neither variant.
    pub end_pose_joint_bias_rad: [f64; 6],
    /// Joint angle (0x2A5–0x2A7) minus motor position (0x251–0x256), per joint.
    pub joint_minus_motor_rad: [f64; 6],
    /// The 0x477 byte-2 value that switches the 0x481–0x486 feedback on (the other of 0x01/0x02 switches it off).
    pub link_feedback_on_code: u8,
    /// Whether 0x481–0x486 (all zero, as pyAgxArm reports) are sent at power-on.
    pub link_feedback_initially_on: bool,
    /// Rate of 0x2A1–0x2A8 and 0x251–0x256, Hz.
    pub high_rate_hz: f64,
    /// Rate of 0x261–0x266 (and 0x481–0x486 when on), Hz.
    pub low_rate_hz: f64,
    /// Max speeds in flash at power-on, when a user changed them from the factory values; rad/s.
    pub flash_max_speed_rad_s: Option<[f64; 6]>,
    /// Max accelerations in flash at power-on, when changed from the factory values; rad/s².
    pub flash_max_accel_rad_s2: Option<[f64; 6]>,
}

impl Default for FirmwareVariant {
    fn default() -> Self {
        FirmwareVariant {
            speed_rad_s_per_raw: 1e-3,
            accel_rad_s2_per_raw: 1e-3,
            end_pose_zero: None,
            end_pose_joint_bias_rad: [0.0; 6],
            joint_minus_motor_rad: [0.0; 6],
            link_feedback_on_code: 0x01,
            link_feedback_initially_on: false,
            high_rate_hz: 200.0,
            low_rate_hz: 40.0,
            flash_max_speed_rad_s: None,
            flash_max_accel_rad_s2: None,
        }
    }
}

/// piper_sdk's joint limits (protocol section 6.1), firmware coordinates. J2's 3.14 is the SDK's number, not π.
#[allow(clippy::approx_constant)]
pub const PIPER_LIMITS_RAD: [(f64, f64); 6] =
    [(-2.6179, 2.6179), (0.0, 3.14), (-2.967, 0.0), (-1.745, 1.745), (-1.22, 1.22), (-2.09439, 2.09439)];

impl Default for FollowerConfig {
    fn default() -> Self {
        FollowerConfig {
            firmware: FirmwareVersion::S_V1_8_6,
            initial_q_rad: [0.0; 6],
            limits_rad: PIPER_LIMITS_RAD,
            max_speed_rad_s: [3.0; 6],
            max_accel_rad_s2: [5.0; 6],
            track_lag_s: 0.02,
            gripper_max_stroke_m: 0.07,
            gripper_speed_m_s: 0.1,
            initial_stroke_m: 0.0,
            estop_sag_rad_s: 0.05,
            power_cut_drop_rad_s: 1.5,
            holding_current_a: 0.3,
            variant: FirmwareVariant::default(),
        }
    }
}

fn period_ns(hz: f64) -> u64 {
    (1e9 / hz.max(1e-3)).round() as u64
}

/// One simulated follower arm.
#[derive(Debug, Clone)]
pub struct FollowerFirmware {
    pub config: FollowerConfig,
    offsets: DhOffsets,
    /// True joint angles (what the links do), firmware coordinates.
    pub q_rad: [f64; 6],
    pub qd_rad_s: [f64; 6],
    /// The target the controller holds: the last one received, forever (no watchdog).
    pub target_rad: [f64; 6],
    /// The streamed target's velocity as the controller estimates it (its feed-forward), rad/s.
    pub target_velocity_rad_s: [f64; 6],
    /// The target at its last change, and the time since that change, per joint (the estimate's inputs).
    last_target_rad: [f64; 6],
    since_target_change_s: [f64; 6],
    pub enabled: [bool; 6],
    pub control_mode: ControlMode,
    pub move_mode: MoveMode,
    pub follow_mode: FollowMode,
    pub speed_pct: u8,
    pub estop: bool,
    /// Power was cut (reset or disable): the links fall until they rest.
    pub dropping: bool,
    pub target_over_limit: bool,
    /// The limits it reports and enforces (flash; 0x474 and 0x477 set them).
    pub limits_rad: [(f64, f64); 6],
    pub max_speed_rad_s: [f64; 6],
    /// The max accelerations it reports and obeys (flash; 0x475 and 0x477 set them), rad/s².
    pub max_accel_rad_s2: [f64; 6],
    /// Whether it sends 0x481–0x486 (0x477 byte 2 switches it).
    pub link_feedback_on: bool,
    pub stroke_m: f64,
    pub target_stroke_m: f64,
    pub gripper_enabled: bool,
    pub gripper_max_stroke_m: f64,
    /// Contact with the other arm or the table this tick (set by the world).
    pub in_contact: bool,
    /// The corrupt-limits fault is active (set by the world before frames are handled).
    pub corrupt_limits: bool,
    next_high_ns: u64,
    next_low_ns: u64,
    replies: VecDeque<Frame>,
    /// Snapshot of the reported angles when feedback froze.
    frozen_q_rad: Option<[f64; 6]>,
    pub stats: FirmwareStats,
}

/// What the firmware saw, for tests and reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FirmwareStats {
    pub frames_received: u64,
    pub frames_sent: u64,
    pub targets_received: u64,
    pub targets_over_limit: u64,
    pub enable_frames: u64,
    pub estops: u64,
    pub resets: u64,
    pub undecodable: u64,
}

fn motor_index(m: MotorSelect) -> Option<usize> {
    match m {
        MotorSelect::J1 => Some(0),
        MotorSelect::J2 => Some(1),
        MotorSelect::J3 => Some(2),
        MotorSelect::J4 => Some(3),
        MotorSelect::J5 => Some(4),
        MotorSelect::J6 => Some(5),
        _ => None,
    }
}

fn all_or_one(m: MotorSelect) -> core::ops::Range<usize> {
    match motor_index(m) {
        Some(i) => i..i + 1,
        None if m == MotorSelect::All => 0..6,
        None => 0..0,
    }
}

/// A streamed target that has not changed for this long is standing still (2.5 periods of a 200 Hz stream).
const TARGET_STREAM_GAP_S: f64 = 0.0125;

impl FollowerFirmware {
    /// Powered, disabled, standby, at the configured initial pose.
    pub fn new(config: FollowerConfig, start: MonoTime) -> FollowerFirmware {
        let implied = if config.firmware.has_new_j2_j3_zero() { DhOffsets::New } else { DhOffsets::Old };
        let offsets = config.variant.end_pose_zero.unwrap_or(implied);
        FollowerFirmware {
            offsets,
            q_rad: config.initial_q_rad,
            qd_rad_s: [0.0; 6],
            target_rad: config.initial_q_rad,
            target_velocity_rad_s: [0.0; 6],
            last_target_rad: config.initial_q_rad,
            since_target_change_s: [0.0; 6],
            enabled: [false; 6],
            control_mode: ControlMode::Standby,
            move_mode: MoveMode::MoveP,
            follow_mode: FollowMode::PositionVelocity,
            speed_pct: 0,
            estop: false,
            dropping: false,
            target_over_limit: false,
            limits_rad: config.limits_rad,
            max_speed_rad_s: config.variant.flash_max_speed_rad_s.unwrap_or(config.max_speed_rad_s),
            max_accel_rad_s2: config.variant.flash_max_accel_rad_s2.unwrap_or(config.max_accel_rad_s2),
            link_feedback_on: config.variant.link_feedback_initially_on,
            stroke_m: config.initial_stroke_m,
            target_stroke_m: config.initial_stroke_m,
            gripper_enabled: false,
            gripper_max_stroke_m: config.gripper_max_stroke_m,
            in_contact: false,
            corrupt_limits: false,
            next_high_ns: start.as_nanos(),
            next_low_ns: start.as_nanos(),
            replies: VecDeque::new(),
            frozen_q_rad: None,
            stats: FirmwareStats::default(),
            config,
        }
    }

    /// A stale target from an earlier run: executed as soon as the arm is enabled in MOVE J.
    pub fn set_stale_target(&mut self, target_rad: [f64; 6]) {
        self.target_rad = target_rad;
        self.last_target_rad = target_rad;
        self.target_velocity_rad_s = [0.0; 6];
    }

    fn profile(&self) -> FirmwareProfile {
        FirmwareProfile {
            joint_max_speed_rad_s_per_raw: self.config.variant.speed_rad_s_per_raw,
            motor_max_accel_rad_s2_per_raw: self.config.variant.accel_rad_s2_per_raw,
            ..FirmwareProfile::for_version(self.config.firmware)
        }
    }

    fn ack(&mut self, id: u16) {
        let ack = SetAck { acked_id_low_byte: (id & 0xFF) as i64, ..Default::default() };
        self.queue(Message::SetAck(ack));
    }

    fn queue(&mut self, message: Message) {
        if let Ok(f) = message.encode_verbatim(&self.profile()) {
            self.replies.push_back(f);
        }
    }

    /// Handles one frame from the host.
    pub fn handle(&mut self, frame: &Frame) {
        self.stats.frames_received += 1;
        let profile = self.profile();
        let Ok(message) = Message::decode_frame(frame, &profile) else {
            self.stats.undecodable += 1;
            return;
        };
        match message {
            Message::MotionControl(m) => match m.emergency_stop {
                EmergencyStopCommand::EmergencyStop => {
                    self.estop = true;
                    self.stats.estops += 1;
                }
                EmergencyStopCommand::ResumeResetDropsArm => {
                    // "The robot will immediately lose power and fall down, clearing all errors and internal flags."
                    self.stats.resets += 1;
                    self.estop = false;
                    self.enabled = [false; 6];
                    self.gripper_enabled = false;
                    self.dropping = true;
                    self.control_mode = ControlMode::Standby;
                    self.move_mode = MoveMode::MoveP;
                    self.target_over_limit = false;
                }
                _ => {}
            },
            Message::ModeControl(m) => {
                if m.control_mode == ControlMode::CanCommand {
                    self.control_mode = m.control_mode;
                    if m.move_mode != MoveMode::Unchanged {
                        self.move_mode = m.move_mode;
                    }
                    self.speed_pct = m.speed_pct.min(100);
                    self.follow_mode = m.follow_mode;
                } else if m.control_mode == ControlMode::Standby {
                    self.control_mode = ControlMode::Standby;
                }
            }
            Message::JointTarget12(j) => self.set_target([(0, j.j1_rad), (1, j.j2_rad)]),
            Message::JointTarget34(j) => self.set_target([(2, j.j3_rad), (3, j.j4_rad)]),
            Message::JointTarget56(j) => self.set_target([(4, j.j5_rad), (5, j.j6_rad)]),
            Message::GripperCommand(g) => {
                let code = g.code.raw();
                self.gripper_enabled = code & 0x01 != 0;
                self.target_stroke_m = g.stroke_m.clamp(0.0, self.gripper_max_stroke_m.max(0.0));
            }
            Message::MotorEnable(e) => {
                for i in all_or_one(e.motor) {
                    match e.command {
                        EnableCommand::Enable => {
                            self.enabled[i] = true;
                            self.dropping = false;
                        }
                        EnableCommand::Disable => {
                            self.enabled[i] = false;
                            self.dropping = true;
                        }
                        _ => {}
                    }
                }
                if e.command == EnableCommand::Enable {
                    self.stats.enable_frames += 1;
                }
                self.ack(0x471);
            }
            Message::LimitQuery(q) => {
                if let Some(i) = motor_index(q.motor) {
                    match q.query {
                        LimitQueryKind::AngleAndMaxSpeed => {
                            let (min, max) = self.effective_limits_rad()[i];
                            self.queue(Message::MotorLimitsFeedback(MotorLimitsFeedback {
                                motor: q.motor,
                                max_angle_rad: max,
                                min_angle_rad: min,
                                max_speed_rad_s: self.max_speed_rad_s[i],
                                reserved: [0],
                            }));
                        }
                        LimitQueryKind::MaxAccel => self.queue(Message::MotorMaxAccelFeedback(MotorMaxAccelFeedback {
                            motor: q.motor,
                            max_accel_rad_s2: self.max_accel_rad_s2[i],
                            reserved: [0; 5],
                        })),
                        LimitQueryKind::Unknown(_) => {}
                    }
                }
            }
            Message::SetMotorLimits(l) => {
                for i in all_or_one(l.motor) {
                    if let Some(max) = l.max_angle_rad {
                        self.limits_rad[i].1 = max;
                    }
                    if let Some(min) = l.min_angle_rad {
                        self.limits_rad[i].0 = min;
                    }
                    if let Some(v) = l.max_speed_rad_s {
                        self.max_speed_rad_s[i] = v;
                    }
                }
                self.ack(0x474);
            }
            Message::JointConfig(c) => {
                if c.accel_valid == AeFlag::Yes
                    && let Some(a) = c.max_accel_rad_s2
                {
                    for i in all_or_one(c.motor) {
                        self.max_accel_rad_s2[i] = a;
                    }
                }
                self.ack(0x475)
            }
            Message::ParamQuerySet(p) => {
                match p.query {
                    ParamQueryKind::GripperParams => {
                        self.queue(Message::GripperParamsFeedback(GripperParamsFeedback {
                            teach_stroke_coefficient_pct: 100,
                            max_stroke_m: self.gripper_max_stroke_m,
                            teach_friction: 1,
                            reserved: [0; 5],
                        }))
                    }
                    ParamQueryKind::EndVelocityAccel => {
                        self.queue(Message::EndVelocityAccelFeedback(EndVelocityAccelFeedback {
                            max_linear_velocity_m_s: 1.0,
                            max_angular_velocity_rad_s: 1.0,
                            max_linear_accel_m_s2: 1.0,
                            max_angular_accel_rad_s2: 1.0,
                        }))
                    }
                    ParamQueryKind::CollisionLevels => {
                        self.queue(Message::CollisionLevelsFeedback(CollisionLevelsFeedback::default()))
                    }
                    _ => {}
                }
                let switch = p.link_feedback.raw();
                if switch == 0x01 || switch == 0x02 {
                    self.link_feedback_on = switch == self.config.variant.link_feedback_on_code;
                }
                if p.set_defaults == SetDefaults::AllJointLimits {
                    self.limits_rad = self.config.limits_rad;
                    self.max_speed_rad_s = self.config.max_speed_rad_s;
                    self.max_accel_rad_s2 = self.config.max_accel_rad_s2;
                    self.ack(0x477);
                } else if switch != 0x00 {
                    self.ack(0x477);
                }
            }
            Message::SetGripperParams(g) => {
                self.gripper_max_stroke_m = g.max_stroke_m;
                self.ack(0x47D);
            }
            Message::SetEndVelocityAccel(_) => self.ack(0x479),
            Message::SetCollisionLevels(_) => self.ack(0x47A),
            Message::FirmwareQuery => {
                let mut stream = [b' '; 88];
                stream[..8].copy_from_slice(b"H-V1.2-1");
                stream[32..38].copy_from_slice(b"ARM_MC");
                let version = self.config.firmware.to_string();
                let n = version.len().min(8);
                stream[60..60 + n].copy_from_slice(&version.as_bytes()[..n]);
                stream[68..74].copy_from_slice(b"250101");
                for chunk in stream.chunks(8) {
                    let mut text = [0u8; 8];
                    text.copy_from_slice(chunk);
                    self.replies.push_back(Frame::from_payload(0x4AF, text));
                }
            }
            _ => {}
        }
    }

    fn set_target(&mut self, values: [(usize, f64); 2]) {
        self.stats.targets_received += 1;
        let limits = self.effective_limits_rad();
        let over = values.iter().any(|&(i, v)| v < limits[i].0 - 1e-9 || v > limits[i].1 + 1e-9);
        if over {
            // The firmware refuses it and says so (status 0x04); the old target stays.
            self.target_over_limit = true;
            self.stats.targets_over_limit += 1;
            return;
        }
        self.target_over_limit = false;
        for (i, v) in values {
            self.target_rad[i] = v;
        }
    }

    fn tracking(&self) -> bool {
        self.enabled.iter().all(|e| *e)
            && !self.estop
            && self.control_mode == ControlMode::CanCommand
            && self.move_mode == MoveMode::MoveJ
    }

    /// The target's velocity from its changes: a host streaming targets (at 200 Hz, as the SDK demos and hvla
    /// do) moves it every few ms; a target that has not changed for [`TARGET_STREAM_GAP_S`] is standing still.
    fn estimate_target_velocity(&mut self, dt_s: f64) {
        for i in 0..6 {
            self.since_target_change_s[i] += dt_s;
            if self.target_rad[i] != self.last_target_rad[i] {
                let elapsed = self.since_target_change_s[i];
                let v = (self.target_rad[i] - self.last_target_rad[i]) / elapsed.max(1e-9);
                // A jump (faster than the motor can go) or a change after a pause is a new set-point, not a stream.
                self.target_velocity_rad_s[i] =
                    if elapsed <= TARGET_STREAM_GAP_S && v.abs() <= self.max_speed_rad_s[i] { v } else { 0.0 };
                self.last_target_rad[i] = self.target_rad[i];
                self.since_target_change_s[i] = 0.0;
            } else if self.since_target_change_s[i] > TARGET_STREAM_GAP_S {
                self.target_velocity_rad_s[i] = 0.0;
            }
        }
    }

    /// Advances the arm by `dt_s`.
    pub fn physics(&mut self, dt_s: f64, faults: &ArmFaults) {
        let tracking = self.tracking();
        self.estimate_target_velocity(dt_s);
        for i in 0..6 {
            let powered = self.enabled[i] && !faults.motor_disabled(i);
            if tracking && powered {
                let v_max = self.max_speed_rad_s[i] * self.speed_pct as f64 / 100.0;
                let a_max = self.max_accel_rad_s2[i];
                // Follow a streamed target with its velocity as feed-forward, and close the remaining gap as
                // fast as the position loop's lag and the acceleration limit (so it can still stop without
                // overshoot) allow, within the speed %.
                let err = self.target_rad[i] - self.q_rad[i];
                let v_stop = (2.0 * a_max * err.abs()).sqrt();
                let v_fb = err.signum() * (err.abs() / self.config.track_lag_s).min(v_stop);
                let v_des = (self.target_velocity_rad_s[i] + v_fb).clamp(-v_max, v_max);
                let dv = (v_des - self.qd_rad_s[i]).clamp(-a_max * dt_s, a_max * dt_s);
                self.qd_rad_s[i] += dv;
            } else if self.estop || (!powered && (self.dropping || faults.motor_disabled(i)) && (i == 1 || i == 2)) {
                // (An arm that was never powered rests where it was set down; one that lost power falls.)
                // Raised links sink toward the rest pose: damped under e-stop, falling without power.
                let speed =
                    if self.estop && powered { self.config.estop_sag_rad_s } else { self.config.power_cut_drop_rad_s };
                let to_rest = -self.q_rad[i];
                self.qd_rad_s[i] = if to_rest.abs() < 1e-6 { 0.0 } else { speed * to_rest.signum() };
                if (self.qd_rad_s[i] * dt_s).abs() > to_rest.abs() {
                    self.qd_rad_s[i] = to_rest / dt_s;
                }
            } else {
                self.qd_rad_s[i] = 0.0;
            }
            self.q_rad[i] += self.qd_rad_s[i] * dt_s;
        }
        if self.dropping && self.q_rad[1].abs() < 1e-6 && self.q_rad[2].abs() < 1e-6 {
            self.dropping = false;
        }
        if self.gripper_enabled && !self.estop {
            let step = self.config.gripper_speed_m_s * dt_s;
            self.stroke_m += (self.target_stroke_m - self.stroke_m).clamp(-step, step);
        }
    }

    fn arm_status_code(&self, faults: &ArmFaults) -> ArmStatusCode {
        if let Some(code) = faults.arm_status {
            return ArmStatusCode::from_raw(code);
        }
        if self.estop || faults.estop_button {
            ArmStatusCode::EmergencyStop
        } else if faults.comm_error_bits != 0 {
            ArmStatusCode::JointCommunicationError
        } else if self.in_contact {
            ArmStatusCode::Collision
        } else if self.target_over_limit {
            ArmStatusCode::TargetAngleOverLimit
        } else {
            ArmStatusCode::Normal
        }
    }

    /// Sends query replies and the periodic feedback that is due at `now`.
    pub fn emit(&mut self, now: MonoTime, faults: &ArmFaults, bus: &mut dyn Bus) {
        if faults.feedback_stop {
            // A controller that stopped talking: nothing at all, and pending replies are lost.
            self.replies.clear();
            self.next_high_ns = now.as_nanos() + period_ns(self.config.variant.high_rate_hz);
            self.next_low_ns = now.as_nanos() + period_ns(self.config.variant.low_rate_hz);
            return;
        }
        for _ in 0..4 {
            let Some(f) = self.replies.pop_front() else { break };
            self.send(bus, f);
        }
        if faults.feedback_frozen {
            self.frozen_q_rad.get_or_insert(self.q_rad);
        } else {
            self.frozen_q_rad = None;
        }
        while self.next_high_ns <= now.as_nanos() {
            self.next_high_ns += period_ns(self.config.variant.high_rate_hz);
            self.emit_high(faults, bus);
        }
        while self.next_low_ns <= now.as_nanos() {
            self.next_low_ns += period_ns(self.config.variant.low_rate_hz);
            self.emit_low(faults, bus);
        }
    }

    fn send(&mut self, bus: &mut dyn Bus, frame: Frame) {
        self.stats.frames_sent += 1;
        let _ = bus.send(&frame);
    }

    fn send_message(&mut self, bus: &mut dyn Bus, message: Message) {
        if let Ok(f) = message.encode_verbatim(&self.profile()) {
            self.send(bus, f);
        }
    }

    /// The angles the arm reports: its encoder angles (what it controls), or the frozen snapshot.
    pub fn reported_q_rad(&self) -> [f64; 6] {
        self.frozen_q_rad.unwrap_or(self.q_rad)
    }

    /// Where the links physically are: the encoder angles plus a silent drift the encoders do not
    /// see (S-V1.8-6, piper_sdk#119/#120: the feedback still equals the target, no fault).
    pub fn physical_q_rad(&self, faults: &ArmFaults) -> [f64; 6] {
        let mut q = self.q_rad;
        for (i, qi) in q.iter_mut().enumerate() {
            *qi += faults.silent_drift_rad[i];
        }
        q
    }

    fn emit_high(&mut self, faults: &ArmFaults, bus: &mut dyn Bus) {
        let q = self.reported_q_rad();
        let physical = self.physical_q_rad(faults);
        let status = ArmStatus {
            control_mode: self.control_mode,
            arm_status: self.arm_status_code(faults),
            move_mode: self.move_mode,
            teach_status: TeachStatus::Off,
            motion_status: if (0..6).all(|i| (self.target_rad[i] - self.q_rad[i]).abs() < 1e-3) {
                MotionStatus::TargetReached
            } else {
                MotionStatus::NotReached
            },
            trajectory_point_index: 0,
            angle_limit_exceeded: JointBits(0),
            communication_error: JointBits(faults.comm_error_bits),
        };
        self.send_message(bus, Message::ArmStatus(status));
        let biased: [f64; 6] = core::array::from_fn(|i| q[i] + self.config.variant.end_pose_joint_bias_rad[i]);
        let (xyz, rpy) = reported_end_pose(&biased, self.offsets);
        self.send_message(bus, Message::EndPoseXy(PoseXy { x_m: xyz[0], y_m: xyz[1] }));
        self.send_message(bus, Message::EndPoseZRoll(PoseZRoll { z_m: xyz[2], roll_rad: rpy[0] }));
        self.send_message(bus, Message::EndPosePitchYaw(PosePitchYaw { pitch_rad: rpy[1], yaw_rad: rpy[2] }));
        self.send_message(bus, Message::JointFeedback12(Joints12 { j1_rad: q[0], j2_rad: q[1] }));
        self.send_message(bus, Message::JointFeedback34(Joints34 { j3_rad: q[2], j4_rad: q[3] }));
        self.send_message(bus, Message::JointFeedback56(Joints56 { j5_rad: q[4], j6_rad: q[5] }));
        let mut gripper_status = 0x80u8; // homed
        if self.gripper_enabled {
            gripper_status |= 0x40;
        }
        gripper_status |= faults.gripper_status_bits;
        self.send_message(
            bus,
            Message::GripperFeedback(GripperFeedback {
                stroke_m: self.stroke_m,
                torque_n_m: 0.0,
                status: GripperStatus(gripper_status),
                gripper_mode: 0,
            }),
        );
        for j in JointIndex::ALL {
            let i = j.zero_based();
            // The motor position sees the physical angle when it "follows" a drift, else what the joint reports.
            let joint_q = if faults.motor_pos_follows_drift { physical[i] } else { q[i] };
            let motor_q = joint_q - self.config.variant.joint_minus_motor_rad[i];
            let current = if self.enabled[i] { self.config.holding_current_a } else { 0.0 } + faults.extra_current_a[i];
            self.send_message(
                bus,
                Message::MotorHighSpeedFeedback(
                    j,
                    MotorHighSpeedFeedback { speed_rad_s: self.qd_rad_s[i], current_a: current, position_rad: motor_q },
                ),
            );
        }
    }

    fn emit_low(&mut self, faults: &ArmFaults, bus: &mut dyn Bus) {
        for j in JointIndex::ALL {
            let i = j.zero_based();
            let mut status = 0u8;
            if self.enabled[i] && !faults.motor_disabled(i) {
                status |= 0x40;
            }
            if faults.temperature_bits & (1 << i) != 0 {
                status |= 0x02;
            }
            if self.in_contact {
                status |= 0x10;
            }
            self.send_message(
                bus,
                Message::MotorLowSpeedFeedback(
                    j,
                    MotorLowSpeedFeedback {
                        supply_voltage_v: 24.0,
                        driver_temperature_c: 35.0,
                        motor_temperature_c: if status & 0x02 != 0 { 90.0 } else { 40.0 },
                        status: DriverStatus(status),
                        bus_current_a: 0.0,
                    },
                ),
            );
        }
        if self.link_feedback_on {
            // Deprecated per-link V/acc feedback: still sent, all zero (pyAgxArm); hvla does not decode it.
            for id in 0x481..=0x486u16 {
                self.send(bus, Frame::from_payload(id, [0; 8]));
            }
        }
    }

    /// The limits it reports and enforces: with the corrupt-limits fault, min = max = −0.1° (as a user saw;
    /// every target is then "over limit", status 0x04).
    pub fn effective_limits_rad(&self) -> [(f64, f64); 6] {
        if self.corrupt_limits { [(-0.1f64.to_radians(), -0.1f64.to_radians()); 6] } else { self.limits_rad }
    }
}
