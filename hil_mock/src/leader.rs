//! The simulated leader arm: no feedback, only its own control frames (0x151, 0x155–0x157, 0x159) at `leader_emit_hz`.

use hvla_drivers::bus::Bus;
use hvla_drivers::protocol::*;
use hvla_drivers::time::MonoTime;

use crate::faults::ArmFaults;

/// Where the person holding the leader moves it.
#[derive(Debug, Clone, PartialEq)]
pub enum LeaderScript {
    /// Held still.
    Hold { q_rad: [f64; 6], stroke_m: f64 },
    /// Each joint swings around `center` with its amplitude; the handle opens and closes with the same period.
    Sine { center_rad: [f64; 6], amplitude_rad: [f64; 6], period_s: f64, stroke_max_m: f64 },
    /// A recorded trajectory (t_s ascending), linearly interpolated, held after the last sample.
    Recorded { samples: Vec<(f64, [f64; 6], f64)> },
}

impl LeaderScript {
    /// The leader's angles and handle stroke at `t_s`.
    pub fn at(&self, t_s: f64) -> ([f64; 6], f64) {
        match self {
            LeaderScript::Hold { q_rad, stroke_m } => (*q_rad, *stroke_m),
            LeaderScript::Sine { center_rad, amplitude_rad, period_s, stroke_max_m } => {
                let phase = 2.0 * core::f64::consts::PI * t_s / period_s.max(1e-3);
                let mut q = *center_rad;
                for i in 0..6 {
                    q[i] += amplitude_rad[i] * phase.sin();
                }
                (q, stroke_max_m * 0.5 * (1.0 - phase.cos()))
            }
            LeaderScript::Recorded { samples } => {
                let Some(first) = samples.first() else { return ([0.0; 6], 0.0) };
                if t_s <= first.0 {
                    return (first.1, first.2);
                }
                for w in samples.windows(2) {
                    let (a, b) = (&w[0], &w[1]);
                    if t_s <= b.0 {
                        let s = if b.0 > a.0 { (t_s - a.0) / (b.0 - a.0) } else { 1.0 };
                        let mut q = a.1;
                        for i in 0..6 {
                            q[i] += s * (b.1[i] - a.1[i]);
                        }
                        return (q, a.2 + s * (b.2 - a.2));
                    }
                }
                let last = samples.last().unwrap_or(first);
                (last.1, last.2)
            }
        }
    }
}

/// Settings of one simulated leader.
#[derive(Debug, Clone, PartialEq)]
pub struct LeaderConfig {
    pub script: LeaderScript,
    /// [leader_emit_hz]; 0 = a silent leader.
    pub emit_hz: f64,
    /// How fast the leader drives itself home after a 0x191 home request, rad/s.
    pub home_speed_rad_s: f64,
    /// After 0x191 "restore drag" the person takes the handle again: the script is blended in over this long
    /// (a hand does not teleport the leader back to where the script left off), s.
    pub drag_blend_s: f64,
}

impl Default for LeaderConfig {
    fn default() -> Self {
        LeaderConfig {
            script: LeaderScript::Hold { q_rad: [0.0; 6], stroke_m: 0.0 },
            emit_hz: 200.0,
            home_speed_rad_s: 0.5,
            drag_blend_s: 2.0,
        }
    }
}

/// What moves the leader: the person (the script), its own homing (0x191 mode 1 or 2), or the hand taking over
/// again after homing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LeaderMotion {
    Drag,
    /// Driving itself to q = 0 from `from_q_rad`, since `t0_s`.
    Homing {
        from_q_rad: [f64; 6],
        t0_s: f64,
    },
    /// Blending from `from_q_rad` back into the script, since `t0_s`.
    Returning {
        from_q_rad: [f64; 6],
        t0_s: f64,
    },
}

/// One simulated leader.
#[derive(Debug, Clone)]
pub struct LeaderFirmware {
    pub config: LeaderConfig,
    start: MonoTime,
    next_emit_ns: u64,
    pub frames_sent: u64,
    pub motion: LeaderMotion,
    /// The angles of the last emitted cycle (before injected jumps), rad.
    pub last_q_rad: [f64; 6],
    /// 0x191 requests taken.
    pub home_requests: u64,
}

impl LeaderFirmware {
    pub fn new(config: LeaderConfig, start: MonoTime) -> LeaderFirmware {
        let (q, _) = config.script.at(0.0);
        LeaderFirmware {
            config,
            start,
            next_emit_ns: start.as_nanos(),
            frames_sent: 0,
            motion: LeaderMotion::Drag,
            last_q_rad: q,
            home_requests: 0,
        }
    }

    /// A frame from the bus: the leader reacts to 0x191 (home, both home, restore drag) and ignores the rest.
    pub fn handle(&mut self, frame: &Frame, now: MonoTime) {
        if frame.id() != 0x191 {
            return;
        }
        let Ok(Message::LeaderHomeRequest(req)) = Message::decode_frame(frame, &FirmwareProfile::SDK_DEFAULT) else {
            return;
        };
        let t0_s = now.secs_since(self.start);
        let from_q_rad = self.last_q_rad;
        match req.mode() {
            Some(LeaderHomeMode::LeaderHome | LeaderHomeMode::BothHome) => {
                self.home_requests += 1;
                self.motion = LeaderMotion::Homing { from_q_rad, t0_s };
            }
            Some(LeaderHomeMode::RestoreDrag) => {
                self.home_requests += 1;
                if self.motion != LeaderMotion::Drag {
                    self.motion = LeaderMotion::Returning { from_q_rad, t0_s };
                }
            }
            None => {}
        }
    }

    /// The leader's angles and stroke at `t_s` under its current motion.
    fn position_at(&mut self, t_s: f64) -> ([f64; 6], f64) {
        let (script_q, stroke) = self.config.script.at(t_s);
        match self.motion {
            LeaderMotion::Drag => (script_q, stroke),
            LeaderMotion::Homing { from_q_rad, t0_s } => {
                let travel = self.config.home_speed_rad_s.max(0.0) * (t_s - t0_s).max(0.0);
                let q = from_q_rad.map(|q0| q0.signum() * (q0.abs() - travel).max(0.0));
                (q, 0.0)
            }
            LeaderMotion::Returning { from_q_rad, t0_s } => {
                let s = ((t_s - t0_s) / self.config.drag_blend_s.max(1e-3)).clamp(0.0, 1.0);
                if s >= 1.0 {
                    self.motion = LeaderMotion::Drag;
                }
                let w = s * s * (3.0 - 2.0 * s);
                let q = std::array::from_fn(|i| from_q_rad[i] + w * (script_q[i] - from_q_rad[i]));
                (q, w * stroke)
            }
        }
    }

    /// Emits every cycle due at `now`.
    pub fn emit(&mut self, now: MonoTime, faults: &ArmFaults, bus: &mut dyn Bus) {
        let hz = faults.leader_emit_hz.unwrap_or(self.config.emit_hz);
        if hz <= 0.0 {
            self.next_emit_ns = now.as_nanos();
            return;
        }
        let period_ns = (1e9 / hz).round().max(1.0) as u64;
        while self.next_emit_ns <= now.as_nanos() {
            let t_s = MonoTime::from_nanos(self.next_emit_ns).secs_since(self.start);
            self.next_emit_ns += period_ns;
            let (mut q, stroke) = self.position_at(t_s);
            self.last_q_rad = q;
            for (qi, j) in q.iter_mut().zip(faults.leader_jump_rad) {
                *qi += j;
            }
            self.send_cycle(&q, stroke, bus);
        }
    }

    fn send_cycle(&mut self, q: &[f64; 6], stroke_m: f64, bus: &mut dyn Bus) {
        // A leader puts its follower into CAN control + MOVE J + high-follow (0xAD).
        let mode = ModeControl {
            control_mode: ControlMode::CanCommand,
            move_mode: MoveMode::MoveJ,
            speed_pct: 100,
            follow_mode: FollowMode::Mit,
            ..Default::default()
        };
        let messages = [
            Message::ModeControl(mode),
            Message::JointTarget12(Joints12 { j1_rad: q[0], j2_rad: q[1] }),
            Message::JointTarget34(Joints34 { j3_rad: q[2], j4_rad: q[3] }),
            Message::JointTarget56(Joints56 { j5_rad: q[4], j6_rad: q[5] }),
            Message::GripperCommand(GripperCommand {
                stroke_m: stroke_m.max(0.0),
                effort_n_m: 1.0,
                code: GripperCode::Enable,
                set_zero: AeFlag::No,
            }),
        ];
        for m in messages {
            if let Ok(f) = m.encode_verbatim(&FirmwareProfile::SDK_DEFAULT) {
                self.frames_sent += 1;
                let _ = bus.send(&f);
            }
        }
    }
}
