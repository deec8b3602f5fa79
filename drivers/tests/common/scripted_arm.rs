//! A small scripted PiPER follower on an in-process bus, for driver tests (hil_mock is the full simulator).

#![allow(dead_code)]

use std::time::Duration;

use hvla_drivers::bus::{Bus, MemEndpoint};
use hvla_drivers::protocol::*;
use hvla_drivers::time::MonoTime;

/// Everything the arm received, with the time it was received.
#[derive(Debug, Clone)]
pub struct Received {
    pub t: MonoTime,
    pub frame: Frame,
    pub message: Message,
}

pub struct ScriptedArm {
    pub bus: MemEndpoint,
    pub q_rad: [f64; 6],
    pub stroke_m: f64,
    /// The target the firmware holds (a stale one from an earlier run, until a new one arrives).
    pub target_rad: [f64; 6],
    pub enabled: bool,
    /// Enable after this many 0x471 enable frames; `None`: never (a dead driver).
    pub enable_after: Option<u32>,
    pub enable_frames_seen: u32,
    pub move_j: bool,
    pub speed_pct: u8,
    pub firmware: &'static [u8],
    /// (min, max) in 0.1° as 0x473 reports them.
    pub limits_decideg: [(i16, i16); 6],
    pub gripper_max_stroke_mm: u8,
    pub arm_status: u8,
    pub control_mode: u8,
    /// The flange pose the arm reports (its own FK), metres and radians.
    pub end_pose: ([f64; 3], [f64; 3]),
    pub received: Vec<Received>,
    tick: u64,
    /// Frames queued to answer queries, sent over the next ticks.
    replies: Vec<Frame>,
}

pub const PIPER_LIMITS_DECIDEG: [(i16, i16); 6] =
    [(-1500, 1500), (0, 1800), (-1700, 0), (-1000, 1000), (-700, 700), (-1200, 1200)];

impl ScriptedArm {
    pub fn new(bus: MemEndpoint, q_rad: [f64; 6]) -> ScriptedArm {
        ScriptedArm {
            bus,
            q_rad,
            stroke_m: 0.02,
            target_rad: q_rad,
            enabled: false,
            enable_after: Some(2),
            enable_frames_seen: 0,
            move_j: false,
            speed_pct: 0,
            firmware: b"S-V1.8-6",
            limits_decideg: PIPER_LIMITS_DECIDEG,
            gripper_max_stroke_mm: 70,
            arm_status: 0,
            control_mode: 0,
            end_pose: ([0.056, 0.0, 0.213], [0.0, 1.48, 0.0]),
            received: Vec::new(),
            tick: 0,
            replies: Vec::new(),
        }
    }

    fn send(&mut self, message: Message) {
        let f = message.encode_verbatim(&FirmwareProfile::SDK_DEFAULT).expect("scripted feedback encodes");
        let _ = self.bus.send(&f);
    }

    /// Handles what arrived, moves, and emits this 5 ms tick's feedback.
    pub fn step(&mut self, now: MonoTime, dt: Duration) {
        let p = FirmwareProfile::SDK_DEFAULT;
        while let Some(rx) = self.bus.try_recv() {
            let Ok(message) = Message::decode_frame(&rx.frame, &p) else { continue };
            self.received.push(Received { t: now, frame: rx.frame, message });
            match message {
                Message::MotorEnable(MotorEnable {
                    motor: MotorSelect::All, command: EnableCommand::Enable, ..
                }) => {
                    self.enable_frames_seen += 1;
                    if self.enable_after.is_some_and(|n| self.enable_frames_seen >= n) {
                        self.enabled = true;
                    }
                }
                Message::MotorEnable(MotorEnable { command: EnableCommand::Disable, .. }) => self.enabled = false,
                Message::JointTarget12(j) => (self.target_rad[0], self.target_rad[1]) = (j.j1_rad, j.j2_rad),
                Message::JointTarget34(j) => (self.target_rad[2], self.target_rad[3]) = (j.j3_rad, j.j4_rad),
                Message::JointTarget56(j) => (self.target_rad[4], self.target_rad[5]) = (j.j5_rad, j.j6_rad),
                Message::ModeControl(m) => {
                    self.move_j = m.control_mode == ControlMode::CanCommand && m.move_mode == MoveMode::MoveJ;
                    self.speed_pct = m.speed_pct;
                    self.control_mode = m.control_mode.raw();
                }
                Message::MotionControl(m) if m.emergency_stop == EmergencyStopCommand::ResumeResetDropsArm => {
                    // The reset cuts power: disabled, and the modes are gone.
                    self.enabled = false;
                    self.move_j = false;
                    self.enable_frames_seen = 0;
                }
                Message::FirmwareQuery => {
                    let mut stream = [b' '; 88];
                    stream[..8].copy_from_slice(b"H-V1.2-1");
                    stream[60..60 + self.firmware.len()].copy_from_slice(self.firmware);
                    for chunk in stream.chunks(8) {
                        self.replies.push(Frame::from_payload(0x4AF, chunk.try_into().unwrap()));
                    }
                }
                Message::LimitQuery(q) => {
                    let i = (q.motor.raw() as usize).clamp(1, 6) - 1;
                    let (min, max) = self.limits_decideg[i];
                    let reply = match q.query {
                        LimitQueryKind::AngleAndMaxSpeed => {
                            let [a, b] = max.to_be_bytes();
                            let [c, d] = min.to_be_bytes();
                            Frame::from_payload(0x473, [q.motor.raw(), a, b, c, d, 0x0B, 0xB8, 0])
                        }
                        _ => Frame::from_payload(0x47C, [q.motor.raw(), 0x01, 0xF4, 0, 0, 0, 0, 0]),
                    };
                    self.replies.push(reply);
                }
                Message::ParamQuerySet(q) if q.query == ParamQueryKind::GripperParams => {
                    self.replies.push(Frame::from_payload(0x47E, [100, self.gripper_max_stroke_mm, 1, 0, 0, 0, 0, 0]));
                }
                _ => {}
            }
        }
        // Replies go out a few per tick, like a real controller.
        for _ in 0..4 {
            if self.replies.is_empty() {
                break;
            }
            let f = self.replies.remove(0);
            let _ = self.bus.send(&f);
        }
        // MOVE J tracking: the firmware moves to its target (stale or not) once enabled in MOVE J.
        if self.enabled && self.move_j {
            let max_step = 3.0 * self.speed_pct as f64 / 100.0 * dt.as_secs_f64();
            for i in 0..6 {
                let e = self.target_rad[i] - self.q_rad[i];
                self.q_rad[i] += e.clamp(-max_step, max_step);
            }
        }
        self.emit_feedback();
        self.tick += 1;
    }

    fn emit_feedback(&mut self) {
        let q = self.q_rad;
        let status = ArmStatus {
            control_mode: ControlMode::from_raw(self.control_mode),
            arm_status: ArmStatusCode::from_raw(self.arm_status),
            ..Default::default()
        };
        self.send(Message::ArmStatus(status));
        let (xyz, rpy) = self.end_pose;
        self.send(Message::EndPoseXy(PoseXy { x_m: xyz[0], y_m: xyz[1] }));
        self.send(Message::EndPoseZRoll(PoseZRoll { z_m: xyz[2], roll_rad: rpy[0] }));
        self.send(Message::EndPosePitchYaw(PosePitchYaw { pitch_rad: rpy[1], yaw_rad: rpy[2] }));
        self.send(Message::JointFeedback12(Joints12 { j1_rad: q[0], j2_rad: q[1] }));
        self.send(Message::JointFeedback34(Joints34 { j3_rad: q[2], j4_rad: q[3] }));
        self.send(Message::JointFeedback56(Joints56 { j5_rad: q[4], j6_rad: q[5] }));
        let gripper_status = GripperStatus(if self.enabled { 0x40 } else { 0 });
        self.send(Message::GripperFeedback(GripperFeedback {
            stroke_m: self.stroke_m,
            torque_n_m: 0.0,
            status: gripper_status,
            gripper_mode: 0,
        }));
        for j in JointIndex::ALL {
            self.send(Message::MotorHighSpeedFeedback(
                j,
                MotorHighSpeedFeedback { speed_rad_s: 0.0, current_a: 0.1, position_rad: q[j.zero_based()] },
            ));
        }
        if self.tick.is_multiple_of(5) {
            for j in JointIndex::ALL {
                self.send(Message::MotorLowSpeedFeedback(
                    j,
                    MotorLowSpeedFeedback {
                        supply_voltage_v: 24.0,
                        driver_temperature_c: 30.0,
                        motor_temperature_c: 30.0,
                        status: DriverStatus(if self.enabled { 0x40 } else { 0 }),
                        bus_current_a: 0.0,
                    },
                ));
            }
        }
    }
}
