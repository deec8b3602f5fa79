//! The leaders on the control thread: their buses drained into `LeaderReader`s each tick, the per-arm teleop logic stepped, and the leader-home request (0x191) sent and finished. Allocation-free after start-up.

use hvla_drivers::bus::Bus;
use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
use hvla_drivers::protocol::{FirmwareProfile, LeaderHomeMode, LeaderHomeRequest, Message};
use hvla_drivers::time::MonoTime;

use crate::config::TeleopConfig;
use crate::teleop::{
    DisengageReason, LeaderTick, TeleopArm, TeleopArmOutput, TeleopArmState, TeleopCommand, TeleopEvent,
};

/// One leader's bus and what it said.
pub struct LeaderIo {
    pub bus: Box<dyn Bus>,
    pub reader: LeaderReader,
    pub profile: FirmwareProfile,
    /// This tick's view (refilled by [`LeaderIo::drain`]).
    pub tick: LeaderTick,
}

impl std::fmt::Debug for LeaderIo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LeaderIo").field("bus", &self.bus.name()).field("counters", &self.reader.counters()).finish()
    }
}

impl LeaderIo {
    pub fn new(bus: Box<dyn Bus>, profile: FirmwareProfile) -> LeaderIo {
        LeaderIo { bus, reader: LeaderReader::new(LeaderReaderConfig::default()), profile, tick: LeaderTick::default() }
    }

    /// Takes every waiting frame; the jump is judged over every state assembled this tick, not only the newest.
    pub fn drain(&mut self) {
        self.tick.new_states = 0;
        self.tick.max_jump_rad = 0.0;
        while let Some(rx) = self.bus.try_recv() {
            // A malformed frame is counted by the reader; the leader's freshness judges what is left.
            if let Ok(Some(state)) = self.reader.ingest(&rx, &self.profile) {
                self.tick.new_states += 1;
                self.tick.max_jump_rad = self.tick.max_jump_rad.max(state.jump_rad);
            }
        }
        self.tick.latest = self.reader.latest();
    }

    /// Sends one 0x191 request (non-blocking; a refused frame is the bus's counted TX drop).
    fn send_home(&mut self, mode: LeaderHomeMode) -> bool {
        match Message::LeaderHomeRequest(LeaderHomeRequest::new(mode)).encode(&self.profile) {
            Ok(frame) => self.bus.send(&frame).is_ok(),
            Err(_) => false,
        }
    }
}

/// Where the leader-home request stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LeaderHoming {
    Idle,
    /// 0x191 "leader goes home" sent at this time, ns; "restore drag" follows once both are home or on timeout.
    Homing {
        since_ns: u64,
    },
}

/// What the loop's teleop did this tick (plain data in the [`super::TickRecord`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeleopTick {
    pub arms: [TeleopArmState; 2],
    pub events: [Option<TeleopEvent>; 2],
    /// The leaders' newest angles in follower coordinates (the raw leader command), rad.
    pub leader_q_rad: [f64; 12],
    pub leader_gripper_stroke_m: [f64; 2],
    /// Age of each leader's newest state (`None`: none yet), ns.
    pub leader_age_ns: [Option<u64>; 2],
    pub homing: bool,
    /// A teleop command of this tick and its refusal, if refused.
    pub command: Option<(TeleopCommand, Option<usize>)>,
    pub command_refused: Option<&'static str>,
}

/// Everything teleop adds to the loop.
pub struct TeleopLink {
    pub config: TeleopConfig,
    pub leaders: [LeaderIo; 2],
    pub arms: [TeleopArm; 2],
    pub homing: LeaderHoming,
    /// The operator's next command: which, and for one arm (`Some(i)`) or both.
    pub pending: Option<(TeleopCommand, Option<usize>)>,
    /// "Home the leaders" asked for, applied next tick.
    pub home_requested: bool,
    pub counters: TeleopCounters,
}

impl std::fmt::Debug for TeleopLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TeleopLink").field("leaders", &self.leaders).field("homing", &self.homing).finish()
    }
}

/// Running totals of teleop.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TeleopCounters {
    pub engaged: u64,
    pub disengaged_stale: u64,
    pub disengaged_jump: u64,
    pub disengaged_operator: u64,
    pub home_requests: u64,
}

impl TeleopLink {
    /// Drains both leader buses.
    pub fn drain(&mut self) {
        for l in &mut self.leaders {
            l.drain();
        }
    }

    /// Steps both arms; `running`: the supervisor tracks (Running, Track). Applies the operator's command and the
    /// homing sequence first.
    pub fn step(&mut self, running: bool, now: MonoTime, q_meas: &[[f64; 6]; 2]) -> ([TeleopArmOutput; 2], TeleopTick) {
        let now_ns = now.as_nanos();
        let mut refused = None;
        let command = self.pending.take();
        if let Some((cmd, arm)) = command {
            for i in 0..2 {
                if arm.is_some_and(|a| a != i) {
                    continue;
                }
                if let Err(e) = self.arms[i].command(cmd, &self.leaders[i].tick, now_ns) {
                    refused = Some(e.as_str());
                }
            }
        }
        if std::mem::take(&mut self.home_requested) {
            let mut sent = true;
            for l in &mut self.leaders {
                sent &= l.send_home(LeaderHomeMode::LeaderHome);
            }
            if sent {
                self.homing = LeaderHoming::Homing { since_ns: now_ns };
                self.counters.home_requests += 1;
            } else {
                refused = Some("the leader-home request could not be sent (a leader bus refused the frame)");
            }
        }
        if let LeaderHoming::Homing { since_ns } = self.homing {
            let home = self
                .leaders
                .iter()
                .all(|l| l.tick.latest.is_some_and(|s| s.q_rad.iter().all(|q| q.abs() <= self.config.home_tol_rad)));
            let timed_out = now_ns.saturating_sub(since_ns) as f64 * 1e-9 >= self.config.home_timeout_s;
            if home || timed_out {
                // Back to zero-force drag: the person takes the handles again.
                for l in &mut self.leaders {
                    l.send_home(LeaderHomeMode::RestoreDrag);
                }
                self.homing = LeaderHoming::Idle;
            }
        }
        let mut tick = TeleopTick {
            arms: [TeleopArmState::Idle; 2],
            events: [None; 2],
            leader_q_rad: [0.0; 12],
            leader_gripper_stroke_m: [0.0; 2],
            leader_age_ns: [None; 2],
            homing: self.homing != LeaderHoming::Idle,
            command,
            command_refused: refused,
        };
        let outputs: [TeleopArmOutput; 2] = std::array::from_fn(|i| {
            let leader = self.leaders[i].tick;
            self.arms[i].step(running, now_ns, &leader, &q_meas[i])
        });
        for (i, out) in outputs.iter().enumerate() {
            if let Some(s) = self.leaders[i].tick.latest {
                let q = self.arms[i].map_q(&s.q_rad);
                tick.leader_q_rad[6 * i..6 * i + 6].copy_from_slice(&q);
                tick.leader_gripper_stroke_m[i] = s.gripper_stroke_m.unwrap_or(0.0);
                tick.leader_age_ns[i] = Some(now_ns.saturating_sub(s.t.as_nanos()));
            }
            tick.arms[i] = out.state;
            tick.events[i] = out.event;
            self.count(out.event);
        }
        (outputs, tick)
    }

    /// Counts an arm's event.
    pub fn count(&mut self, event: Option<TeleopEvent>) {
        match event {
            Some(TeleopEvent::Engaged) => self.counters.engaged += 1,
            Some(TeleopEvent::Disengaged(DisengageReason::LeaderStale)) => self.counters.disengaged_stale += 1,
            Some(TeleopEvent::Disengaged(DisengageReason::LeaderJump)) => self.counters.disengaged_jump += 1,
            Some(TeleopEvent::Disengaged(DisengageReason::Operator)) => self.counters.disengaged_operator += 1,
            Some(TeleopEvent::AlignStarted) | None => {}
        }
    }
}
