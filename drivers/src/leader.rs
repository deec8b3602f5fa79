//! The leader reader: a leader arm's own control frames (0x151, 0x155–0x157, 0x159) turned into a stamped leader state.
//!
//! A leader (0x470 = 0xFA) sends no feedback; it emits the commands a follower would execute, with
//! its joint angles as targets. The reader assembles the six angles when the 0x157 of a cycle arrives
//! and the 0x155 and 0x156 of the same cycle are at most `assembly_window` older, and keeps what
//! teleop needs to judge the leader: its emission rate and the jump between consecutive states.

use std::time::Duration;

use crate::bus::TimedFrame;
use crate::protocol::{DecodeError, FirmwareProfile, GripperCommand, Joints12, Joints34, Message, ModeControl};
use crate::time::MonoTime;

/// One assembled leader state (firmware joint coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderState {
    pub q_rad: [f64; 6],
    /// Receive time of the 0x157 that completed it.
    pub t: MonoTime,
    /// The handle's stroke from the latest 0x159 (already scaled by the leader's 0x47D coefficient).
    pub gripper_stroke_m: Option<f64>,
    /// The handle's effort from the same 0x159 (what the leader asks its follower's gripper for), N·m.
    pub gripper_effort_n_m: Option<f64>,
    /// |q − q_previous|∞ against the previous assembled state (0 for the first).
    pub jump_rad: f64,
    /// Seconds since the previous assembled state (`None` for the first).
    pub interval_s: Option<f64>,
}

/// Settings of the reader.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeaderReaderConfig {
    /// 0x155 and 0x156 must be at most this older than the 0x157 that completes a state.
    pub assembly_window: Duration,
    /// Smoothing of the emission-rate estimate (weight of the newest interval).
    pub rate_smoothing: f64,
}

impl Default for LeaderReaderConfig {
    fn default() -> Self {
        LeaderReaderConfig { assembly_window: Duration::from_millis(4), rate_smoothing: 0.1 }
    }
}

/// Counters of what came in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LeaderCounters {
    pub frames: u64,
    pub states: u64,
    /// A 0x157 whose partners were missing or too old.
    pub incomplete_cycles: u64,
    pub malformed: u64,
    /// Frames that are not a leader's (follower feedback on this bus: the firmware-teleop wiring).
    pub foreign_frames: u64,
}

/// Reads one leader's bus.
#[derive(Debug, Clone)]
pub struct LeaderReader {
    config: LeaderReaderConfig,
    j12: Option<(Joints12, MonoTime)>,
    j34: Option<(Joints34, MonoTime)>,
    gripper: Option<(GripperCommand, MonoTime)>,
    mode: Option<(ModeControl, MonoTime)>,
    last: Option<LeaderState>,
    mean_interval_s: Option<f64>,
    counters: LeaderCounters,
}

impl LeaderReader {
    pub fn new(config: LeaderReaderConfig) -> LeaderReader {
        LeaderReader {
            config,
            j12: None,
            j34: None,
            gripper: None,
            mode: None,
            last: None,
            mean_interval_s: None,
            counters: LeaderCounters::default(),
        }
    }

    /// Takes one received frame; returns the new state when this frame completed one.
    pub fn ingest(&mut self, rx: &TimedFrame, profile: &FirmwareProfile) -> Result<Option<LeaderState>, DecodeError> {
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
            Message::JointTarget12(v) => self.j12 = Some((v, t)),
            Message::JointTarget34(v) => self.j34 = Some((v, t)),
            Message::JointTarget56(v) => return Ok(self.complete(v.j5_rad, v.j6_rad, t)),
            Message::GripperCommand(v) => self.gripper = Some((v, t)),
            Message::ModeControl(v) => self.mode = Some((v, t)),
            _ => self.counters.foreign_frames += 1,
        }
        Ok(None)
    }

    fn complete(&mut self, j5: f64, j6: f64, t: MonoTime) -> Option<LeaderState> {
        let window = self.config.assembly_window;
        let fresh = |tp: MonoTime| tp <= t && t.saturating_since(tp) <= window;
        let (Some((a, ta)), Some((b, tb))) = (self.j12, self.j34) else {
            self.counters.incomplete_cycles += 1;
            return None;
        };
        if !fresh(ta) || !fresh(tb) {
            self.counters.incomplete_cycles += 1;
            return None;
        }
        let q_rad = [a.j1_rad, a.j2_rad, b.j3_rad, b.j4_rad, j5, j6];
        let (jump_rad, interval_s) = match self.last {
            Some(prev) => {
                let jump = (0..6).map(|i| (q_rad[i] - prev.q_rad[i]).abs()).fold(0.0, f64::max);
                (jump, Some(t.secs_since(prev.t)))
            }
            None => (0.0, None),
        };
        if let Some(dt) = interval_s.filter(|dt| *dt > 0.0) {
            let k = self.config.rate_smoothing;
            self.mean_interval_s = Some(self.mean_interval_s.map_or(dt, |m| m + k * (dt - m)));
        }
        let state = LeaderState {
            q_rad,
            t,
            gripper_stroke_m: self.gripper.map(|(g, _)| g.stroke_m),
            gripper_effort_n_m: self.gripper.map(|(g, _)| g.effort_n_m),
            jump_rad,
            interval_s,
        };
        self.last = Some(state);
        self.counters.states += 1;
        Some(state)
    }

    /// The latest state, if it is younger than `max_age` at `now` ([leader_stale_s]).
    pub fn state(&self, now: MonoTime, max_age: Duration) -> Option<LeaderState> {
        self.last.filter(|s| now.saturating_since(s.t) <= max_age)
    }

    /// The latest state, however old.
    pub fn latest(&self) -> Option<LeaderState> {
        self.last
    }

    /// Smoothed emission rate of assembled states, in Hz.
    pub fn emission_rate_hz(&self) -> Option<f64> {
        self.mean_interval_s.filter(|m| *m > 0.0).map(|m| 1.0 / m)
    }

    /// The leader's latest 0x151 (its own mode frame: CAN control, MOVE J, high-follow).
    pub fn mode(&self) -> Option<(ModeControl, MonoTime)> {
        self.mode
    }

    pub fn counters(&self) -> LeaderCounters {
        self.counters
    }
}
