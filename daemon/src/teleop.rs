//! Teleop as pure logic (SPEC section 6): per arm, when a leader may drive its follower — engage, `align`, a stale or jumping leader — and what the follower is asked to do this tick; the joint and gripper mapping and the leader-velocity filter. Stepped by the control thread: no allocation, time passed in.
//!
//! The leader's stream becomes the follower's reference exactly as a chunk's would: (q_leader, filtered
//! q̇_leader) handed to the same Ruckig, projection and command sanity (`control::ControlLoop::tick`). This module
//! decides only *whether* and *toward what*; it never sends anything.

use hvla_drivers::leader::LeaderState;

use crate::config::{TeleopArmMapping, TeleopConfig};

/// Where one arm's teleop stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeleopArmState {
    /// The pair is not running (teleop starts with `start`, like the policy).
    Idle,
    /// Armed: engages by itself once the leader is fresh and within `engage_tol_rad` of the follower; until then
    /// the follower holds.
    Waiting,
    /// `align`: the follower moves to the leader at ≤ `align_speed_rad_s`, then engages.
    Aligning,
    /// The leader drives the follower.
    Engaged,
    /// Stopped and let go of; `engage` or `align` arms it again (never by itself: a leader that came back must
    /// not start moving a follower nobody re-armed).
    Disengaged(DisengageReason),
}

impl TeleopArmState {
    /// The name in status lines, logs and the operator API.
    pub fn as_str(self) -> &'static str {
        match self {
            TeleopArmState::Idle => "idle",
            TeleopArmState::Waiting => "waiting",
            TeleopArmState::Aligning => "aligning",
            TeleopArmState::Engaged => "engaged",
            TeleopArmState::Disengaged(_) => "disengaged",
        }
    }
}

/// Why a follower was let go of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisengageReason {
    /// No leader state for longer than `leader_stale_s`.
    LeaderStale,
    /// One leader frame moved a joint more than `leader_jump_rad`.
    LeaderJump,
    /// `disengage` from the operator.
    Operator,
}

impl DisengageReason {
    pub fn as_str(self) -> &'static str {
        match self {
            DisengageReason::LeaderStale => "leader_stale",
            DisengageReason::LeaderJump => "leader_jump",
            DisengageReason::Operator => "operator",
        }
    }
}

/// What changed this tick, for the log and the scenario report.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeleopEvent {
    Engaged,
    AlignStarted,
    Disengaged(DisengageReason),
}

/// An operator's teleop command for one arm or both.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeleopCommand {
    /// Move the follower to its leader at ≤ `align_speed_rad_s`, then engage.
    Align,
    /// Arm again after a disengage (engages once within `engage_tol_rad`).
    Engage,
    /// Let go of the follower (it stops and holds).
    Disengage,
}

impl TeleopCommand {
    pub fn as_str(self) -> &'static str {
        match self {
            TeleopCommand::Align => "align",
            TeleopCommand::Engage => "engage",
            TeleopCommand::Disengage => "disengage",
        }
    }
}

/// Why a teleop command was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TeleopRefusal {
    /// The pair is not running: `start` first.
    NotRunning,
    /// `align` or `engage` while the leader is stale.
    LeaderStale,
}

impl TeleopRefusal {
    pub fn as_str(self) -> &'static str {
        match self {
            TeleopRefusal::NotRunning => "the pair is not running teleop; send start first",
            TeleopRefusal::LeaderStale => "the leader is silent (no state within leader_stale_s); check its bus",
        }
    }
}

/// What the follower is asked for this tick (firmware coordinates of the follower).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FollowerMotion {
    /// Hold where the command is.
    Hold,
    /// Decelerate to rest (the stop of a disengage), then stay.
    Stop,
    /// Follow the leader: Ruckig's target (q, q̇) at the lookahead.
    Track { q_rad: [f64; 6], qd_rad_s: [f64; 6] },
    /// Move to the leader at ≤ `speed_rad_s`, arriving at rest.
    Align { q_rad: [f64; 6], speed_rad_s: f64 },
}

/// The gripper command while engaged: follower effort = min(leader effort, gripper max effort).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperFollow {
    pub stroke_m: f64,
    pub effort_n_m: f64,
}

/// One arm's output for this tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeleopArmOutput {
    pub state: TeleopArmState,
    pub motion: FollowerMotion,
    /// `Some` only while engaged (otherwise the gripper keeps its last command).
    pub gripper: Option<GripperFollow>,
    pub event: Option<TeleopEvent>,
}

/// What the leader's bus gave this tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LeaderTick {
    /// The newest assembled state, however old.
    pub latest: Option<LeaderState>,
    /// States assembled this tick.
    pub new_states: u32,
    /// The largest per-frame jump among them (|Δq|∞ between consecutive states), rad.
    pub max_jump_rad: f64,
}

/// One arm's teleop.
#[derive(Clone, Copy, Debug)]
pub struct TeleopArm {
    config: TeleopConfig,
    mapping: TeleopArmMapping,
    /// The follower's gripper effort cap (`gripper.max_effort_n_m`), N·m.
    gripper_max_effort_n_m: f64,
    /// The follower's open stroke (its 0x47E max, or `gripper.open_m`), m.
    gripper_open_m: f64,
    state: TeleopArmState,
    pending: Option<TeleopCommand>,
    /// The filter's last leader sample (mapped) and its time.
    last_q_rad: Option<([f64; 6], u64)>,
    qd_filtered_rad_s: [f64; 6],
}

impl TeleopArm {
    pub fn new(
        config: &TeleopConfig,
        mapping: TeleopArmMapping,
        gripper_max_effort_n_m: f64,
        gripper_open_m: f64,
    ) -> TeleopArm {
        TeleopArm {
            config: *config,
            mapping,
            gripper_max_effort_n_m,
            gripper_open_m,
            state: TeleopArmState::Idle,
            pending: None,
            last_q_rad: None,
            qd_filtered_rad_s: [0.0; 6],
        }
    }

    pub fn state(&self) -> TeleopArmState {
        self.state
    }

    /// Takes a command for the next [`TeleopArm::step`]; refused at once when it cannot apply.
    pub fn command(&mut self, command: TeleopCommand, leader: &LeaderTick, now_ns: u64) -> Result<(), TeleopRefusal> {
        if self.state == TeleopArmState::Idle {
            return Err(TeleopRefusal::NotRunning);
        }
        if command != TeleopCommand::Disengage && !self.fresh(leader, now_ns) {
            return Err(TeleopRefusal::LeaderStale);
        }
        self.pending = Some(command);
        Ok(())
    }

    /// The leader's angles in the follower's coordinates.
    pub fn map_q(&self, leader_q_rad: &[f64; 6]) -> [f64; 6] {
        std::array::from_fn(|j| self.mapping.sign[j] * leader_q_rad[j] + self.mapping.offset_rad[j])
    }

    fn fresh(&self, leader: &LeaderTick, now_ns: u64) -> bool {
        leader.latest.is_some_and(|s| now_ns.saturating_sub(s.t.as_nanos()) as f64 * 1e-9 <= self.config.leader_stale_s)
    }

    /// Updates the velocity filter with the newest leader state (first-order low-pass of the finite difference at
    /// `velocity_filter_hz`: the leader is a hand, its raw differences carry the 0.001° quantization).
    fn filter(&mut self, q: &[f64; 6], t_ns: u64) {
        match self.last_q_rad {
            Some((_, t_prev)) if t_prev == t_ns => {}
            Some((q_prev, t_prev)) if t_ns > t_prev => {
                let dt_s = (t_ns - t_prev) as f64 * 1e-9;
                let alpha = 1.0 - (-2.0 * core::f64::consts::PI * self.config.velocity_filter_hz * dt_s).exp();
                for j in 0..6 {
                    let raw = (q[j] - q_prev[j]) / dt_s;
                    self.qd_filtered_rad_s[j] += alpha * (raw - self.qd_filtered_rad_s[j]);
                }
                self.last_q_rad = Some((*q, t_ns));
            }
            _ => {
                self.qd_filtered_rad_s = [0.0; 6];
                self.last_q_rad = Some((*q, t_ns));
            }
        }
    }

    /// One tick. `running`: the supervisor lets the pair move (Running, Track); `q_follower_rad`: the follower's
    /// measured joints.
    pub fn step(
        &mut self,
        running: bool,
        now_ns: u64,
        leader: &LeaderTick,
        q_follower_rad: &[f64; 6],
    ) -> TeleopArmOutput {
        let mut event = None;
        if !running {
            self.state = TeleopArmState::Idle;
            self.pending = None;
            return TeleopArmOutput { state: self.state, motion: FollowerMotion::Hold, gripper: None, event };
        }
        if self.state == TeleopArmState::Idle {
            self.state = TeleopArmState::Waiting;
        }
        let fresh = self.fresh(leader, now_ns);
        let jumped = leader.new_states > 0 && leader.max_jump_rad > self.config.leader_jump_rad;
        let q_leader = leader.latest.map(|s| self.map_q(&s.q_rad));
        if let (Some(q), Some(s)) = (q_leader, leader.latest) {
            if jumped {
                // A jump is not motion: the filter starts again from the new value.
                self.last_q_rad = None;
            }
            self.filter(&q, s.t.as_nanos());
        }
        if let Some(cmd) = self.pending.take() {
            match cmd {
                TeleopCommand::Disengage => {
                    if self.state != TeleopArmState::Disengaged(DisengageReason::Operator) {
                        event = Some(TeleopEvent::Disengaged(DisengageReason::Operator));
                    }
                    self.state = TeleopArmState::Disengaged(DisengageReason::Operator);
                }
                TeleopCommand::Engage if self.state != TeleopArmState::Engaged => {
                    self.state = TeleopArmState::Waiting;
                }
                TeleopCommand::Align if self.state != TeleopArmState::Engaged => {
                    self.state = TeleopArmState::Aligning;
                    event = Some(TeleopEvent::AlignStarted);
                }
                _ => {}
            }
        }
        let close = q_leader.is_some_and(|q| {
            (0..6).map(|j| (q[j] - q_follower_rad[j]).abs()).fold(0.0, f64::max) < self.config.engage_tol_rad
        });
        match self.state {
            TeleopArmState::Engaged | TeleopArmState::Aligning if !fresh || jumped => {
                let reason = if jumped { DisengageReason::LeaderJump } else { DisengageReason::LeaderStale };
                self.state = TeleopArmState::Disengaged(reason);
                event = Some(TeleopEvent::Disengaged(reason));
            }
            TeleopArmState::Waiting | TeleopArmState::Aligning if fresh && !jumped && close => {
                self.state = TeleopArmState::Engaged;
                event = Some(TeleopEvent::Engaged);
            }
            _ => {}
        }
        let (motion, gripper) = match (self.state, q_leader, leader.latest) {
            (TeleopArmState::Engaged, Some(q), Some(s)) => {
                let gripper = s.gripper_stroke_m.map(|stroke| GripperFollow {
                    stroke_m: (stroke * self.mapping.gripper_stroke_scale).clamp(0.0, self.gripper_open_m),
                    effort_n_m: s
                        .gripper_effort_n_m
                        .unwrap_or(self.gripper_max_effort_n_m)
                        .min(self.gripper_max_effort_n_m),
                });
                (FollowerMotion::Track { q_rad: q, qd_rad_s: self.qd_filtered_rad_s }, gripper)
            }
            (TeleopArmState::Aligning, Some(q), _) => {
                (FollowerMotion::Align { q_rad: q, speed_rad_s: self.config.align_speed_rad_s }, None)
            }
            (TeleopArmState::Disengaged(_), _, _) => (FollowerMotion::Stop, None),
            _ => (FollowerMotion::Hold, None),
        };
        TeleopArmOutput { state: self.state, motion, gripper, event }
    }
}

#[cfg(test)]
mod tests {
    use hvla_drivers::time::MonoTime;

    use super::*;

    const MS: u64 = 1_000_000;

    fn arm() -> TeleopArm {
        TeleopArm::new(&TeleopConfig::default(), TeleopArmMapping::default(), 1.5, 0.07)
    }

    fn leader(q: [f64; 6], t_ns: u64, jump_rad: f64) -> LeaderTick {
        LeaderTick {
            latest: Some(LeaderState {
                q_rad: q,
                t: MonoTime::from_nanos(t_ns),
                gripper_stroke_m: Some(0.05),
                gripper_effort_n_m: Some(3.0),
                jump_rad,
                interval_s: Some(0.005),
            }),
            new_states: 1,
            max_jump_rad: jump_rad,
        }
    }

    #[test]
    fn engages_only_within_the_tolerance_and_tracks_with_the_gripper_mapped() {
        let mut a = arm();
        let follower = [0.0; 6];
        let far = [0.0, 0.5, 0.0, 0.0, 0.0, 0.0];
        let out = a.step(true, 10 * MS, &leader(far, 10 * MS, 0.0), &follower);
        assert_eq!(out.state, TeleopArmState::Waiting);
        assert_eq!(out.motion, FollowerMotion::Hold);
        let near = [0.0, 0.09, 0.0, 0.0, 0.0, 0.0];
        let out = a.step(true, 15 * MS, &leader(near, 15 * MS, 0.0), &follower);
        assert_eq!(out.state, TeleopArmState::Engaged);
        assert_eq!(out.event, Some(TeleopEvent::Engaged));
        let FollowerMotion::Track { q_rad, .. } = out.motion else { panic!("{:?}", out.motion) };
        assert_eq!(q_rad, near);
        let g = out.gripper.expect("engaged: the gripper follows");
        assert_eq!(g.stroke_m, 0.05);
        assert_eq!(g.effort_n_m, 1.5, "effort = min(leader 3.0, max 1.5)");
    }

    #[test]
    fn a_stale_or_jumping_leader_stops_and_disengages_and_only_the_operator_re_arms() {
        let mut a = arm();
        let q = [0.0; 6];
        a.step(true, 10 * MS, &leader(q, 10 * MS, 0.0), &q);
        assert_eq!(a.state(), TeleopArmState::Engaged);
        // 60 ms without a new state (leader_stale_s = 0.05).
        let stale = LeaderTick { new_states: 0, max_jump_rad: 0.0, ..leader(q, 10 * MS, 0.0) };
        let out = a.step(true, 70 * MS, &stale, &q);
        assert_eq!(out.state, TeleopArmState::Disengaged(DisengageReason::LeaderStale));
        assert_eq!(out.motion, FollowerMotion::Stop);
        // The leader is back and close: still disengaged until `engage`.
        let out = a.step(true, 80 * MS, &leader(q, 80 * MS, 0.0), &q);
        assert_eq!(out.state, TeleopArmState::Disengaged(DisengageReason::LeaderStale));
        a.command(TeleopCommand::Engage, &leader(q, 85 * MS, 0.0), 85 * MS).unwrap();
        let out = a.step(true, 85 * MS, &leader(q, 85 * MS, 0.0), &q);
        assert_eq!(out.state, TeleopArmState::Engaged);
        // A 0.25 rad frame-to-frame jump.
        let j = [0.25, 0.0, 0.0, 0.0, 0.0, 0.0];
        let out = a.step(true, 90 * MS, &leader(j, 90 * MS, 0.25), &q);
        assert_eq!(out.state, TeleopArmState::Disengaged(DisengageReason::LeaderJump));
        assert_eq!(out.event, Some(TeleopEvent::Disengaged(DisengageReason::LeaderJump)));
        assert_eq!(out.gripper, None, "the gripper keeps its last command while disengaged");
    }

    #[test]
    fn align_moves_at_the_align_speed_and_engages_when_close() {
        let mut a = arm();
        let follower = [0.0; 6];
        let far = [0.6, 0.0, 0.0, 0.0, 0.0, 0.0];
        a.step(true, 10 * MS, &leader(far, 10 * MS, 0.0), &follower);
        a.command(TeleopCommand::Align, &leader(far, 15 * MS, 0.0), 15 * MS).unwrap();
        let out = a.step(true, 15 * MS, &leader(far, 15 * MS, 0.0), &follower);
        assert_eq!(out.state, TeleopArmState::Aligning);
        assert_eq!(out.motion, FollowerMotion::Align { q_rad: far, speed_rad_s: 0.3 });
        let out = a.step(true, 20 * MS, &leader(far, 20 * MS, 0.0), &[0.55, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(out.state, TeleopArmState::Engaged);
    }

    #[test]
    fn commands_are_refused_when_not_running_or_the_leader_is_silent() {
        let mut a = arm();
        let q = [0.0; 6];
        assert_eq!(a.command(TeleopCommand::Align, &leader(q, 0, 0.0), 0), Err(TeleopRefusal::NotRunning));
        a.step(true, 10 * MS, &LeaderTick::default(), &q);
        assert_eq!(a.command(TeleopCommand::Align, &LeaderTick::default(), 10 * MS), Err(TeleopRefusal::LeaderStale));
        assert_eq!(a.command(TeleopCommand::Disengage, &LeaderTick::default(), 10 * MS), Ok(()));
        // Leaving Running forgets everything.
        let out = a.step(false, 20 * MS, &LeaderTick::default(), &q);
        assert_eq!(out.state, TeleopArmState::Idle);
    }

    #[test]
    fn the_mapping_and_the_velocity_filter() {
        let mapping = TeleopArmMapping {
            sign: [-1.0, 1.0, 1.0, 1.0, 1.0, -1.0],
            offset_rad: [0.1, 0.0, 0.0, 0.0, 0.0, 0.0],
            gripper_stroke_scale: 0.5,
        };
        let mut a = TeleopArm::new(&TeleopConfig::default(), mapping, 1.5, 0.07);
        assert_eq!(a.map_q(&[0.2, 0.3, 0.0, 0.0, 0.0, 0.4]), [-0.1, 0.3, 0.0, 0.0, 0.0, -0.4]);
        // A leader moving J2 at 0.5 rad/s for 1 s: the filtered velocity converges to it.
        let mut follower = [0.0; 6];
        let mut last = None;
        for k in 0..200u64 {
            let t = k * 5 * MS;
            let q = [-0.1, 0.5 * t as f64 * 1e-9, 0.0, 0.0, 0.0, 0.0];
            let out = a.step(true, t, &leader(q, t, 0.0025), &follower);
            follower = a.map_q(&q);
            last = Some(out);
        }
        let out = last.unwrap();
        let FollowerMotion::Track { qd_rad_s, .. } = out.motion else { panic!("{:?}", out.motion) };
        assert!((qd_rad_s[1] - 0.5).abs() < 1e-6, "{qd_rad_s:?}");
        assert_eq!(out.gripper.unwrap().stroke_m, 0.025);
    }
}
