//! Teleop's part of a scenario report: engage and disengage events with their causes and stop latencies, the follower's speed while aligning and while waiting, the leader-home requests.

use hvla_hil_mock::faults::{ArmName, FaultKind};
use serde::Serialize;

use super::file::ScenarioFile;
use super::report::ReportEvent;
use crate::control::TickRecord;
use crate::teleop::{DisengageReason, TeleopArmState, TeleopEvent};

const ARMS: [&str; 2] = ["left", "right"];

/// The teleop keys of a report (present only for `policy.kind = "teleop"`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TeleopReport {
    /// Arms that engaged at least once.
    pub engaged_arms: Vec<&'static str>,
    /// When each arm first engaged, s (`null`: never).
    pub first_engaged_t_s: [Option<f64>; 2],
    pub engage_events: u64,
    pub disengage_events: u64,
    /// The largest commanded joint speed of an arm while it aligned (SPEC: ≤ 0.3 rad/s), rad/s.
    pub max_align_speed_rad_s: f64,
    /// The largest commanded joint speed of an arm while it waited to engage (it holds: ~0), rad/s.
    pub max_waiting_speed_rad_s: f64,
    /// The largest commanded joint speed of an arm once its disengage stop had brought it to rest, rad/s.
    pub max_disengaged_speed_after_stop_rad_s: f64,
    /// The largest |q_cmd − q_leader|∞ while engaged (Ruckig's lag, and what the projection took away), rad.
    pub max_engaged_offset_rad: f64,
    /// Ticks with at least one arm engaged.
    pub engaged_ticks: u64,
    pub leader_home_requests: u64,
    /// Each arm's teleop state at the end (left, right).
    pub final_arm_states: [&'static str; 2],
}

#[derive(Debug)]
struct OpenStop {
    event: usize,
    arm: usize,
    speed_at_detect: f64,
    detected_t_s: f64,
}

/// Collects the teleop keys tick by tick.
#[derive(Debug)]
pub struct TeleopMeasurements {
    t0_ns: u64,
    report: TeleopReport,
    events: Vec<ReportEvent>,
    open: Vec<OpenStop>,
    /// Per arm: the disengage stop has reached rest.
    at_rest: [bool; 2],
    prev_homing: bool,
}

fn arm_speed(rec: &TickRecord, i: usize) -> f64 {
    (0..6).map(|j| rec.qd_cmd_rad_s[6 * i + j].abs()).fold(0.0, f64::max)
}

fn round_s(t: f64) -> f64 {
    (t * 1e6).round() / 1e6
}

impl TeleopMeasurements {
    pub fn new(t0_ns: u64) -> TeleopMeasurements {
        TeleopMeasurements {
            t0_ns,
            report: TeleopReport {
                engaged_arms: Vec::new(),
                first_engaged_t_s: [None; 2],
                engage_events: 0,
                disengage_events: 0,
                max_align_speed_rad_s: 0.0,
                max_waiting_speed_rad_s: 0.0,
                max_disengaged_speed_after_stop_rad_s: 0.0,
                max_engaged_offset_rad: 0.0,
                engaged_ticks: 0,
                leader_home_requests: 0,
                final_arm_states: ["idle"; 2],
            },
            events: Vec::new(),
            open: Vec::new(),
            at_rest: [false; 2],
            prev_homing: false,
        }
    }

    /// One tick's record; `file` and `ops` date the causes (faults on the leader, operator commands).
    pub fn tick(&mut self, rec: &TickRecord, file: &ScenarioFile, ops: &[(f64, String)]) {
        let Some(t) = rec.teleop else { return };
        let now_t_s = rec.t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9;
        if t.homing && !self.prev_homing {
            self.report.leader_home_requests += 1;
        }
        self.prev_homing = t.homing;
        let mut any_engaged = false;
        self.report.final_arm_states = [t.arms[0].as_str(), t.arms[1].as_str()];
        for i in 0..2 {
            let speed = arm_speed(rec, i);
            match t.arms[i] {
                TeleopArmState::Aligning => {
                    self.report.max_align_speed_rad_s = self.report.max_align_speed_rad_s.max(speed);
                }
                TeleopArmState::Waiting => {
                    self.report.max_waiting_speed_rad_s = self.report.max_waiting_speed_rad_s.max(speed);
                }
                TeleopArmState::Engaged => {
                    any_engaged = true;
                    let offset = (0..6)
                        .map(|j| (rec.q_cmd_rad[6 * i + j] - t.leader_q_rad[6 * i + j]).abs())
                        .fold(0.0, f64::max);
                    self.report.max_engaged_offset_rad = self.report.max_engaged_offset_rad.max(offset);
                }
                TeleopArmState::Disengaged(_) => {
                    if speed < 1e-6 {
                        self.at_rest[i] = true;
                    }
                    if self.at_rest[i] {
                        self.report.max_disengaged_speed_after_stop_rad_s =
                            self.report.max_disengaged_speed_after_stop_rad_s.max(speed);
                    }
                }
                TeleopArmState::Idle => {}
            }
            if !matches!(t.arms[i], TeleopArmState::Disengaged(_)) {
                self.at_rest[i] = false;
            }
            let Some(event) = t.events[i] else { continue };
            let (reason, action) = match event {
                TeleopEvent::Engaged => ("teleop_engaged", "engage"),
                TeleopEvent::AlignStarted => ("align", "align"),
                TeleopEvent::Disengaged(r) => (r.as_str(), "disengage"),
            };
            let injected = match event {
                TeleopEvent::Disengaged(DisengageReason::LeaderStale) => {
                    fault_at(file, i, &[FaultKind::LeaderEmitHz, FaultKind::FeedbackStop], now_t_s)
                }
                TeleopEvent::Disengaged(DisengageReason::LeaderJump) => {
                    fault_at(file, i, &[FaultKind::LeaderJumpRad], now_t_s)
                }
                TeleopEvent::Disengaged(DisengageReason::Operator) => op_at(ops, i, "disengage", now_t_s),
                TeleopEvent::AlignStarted => op_at(ops, i, "align", now_t_s),
                TeleopEvent::Engaged => None,
            };
            // The disengage stop is this tick's command already (teleop is stepped before Ruckig).
            let stops = matches!(event, TeleopEvent::Disengaged(_));
            self.events.push(ReportEvent {
                t_s: injected.map(round_s),
                detected_t_s: round_s(now_t_s),
                arm: Some(ARMS[i]),
                reason,
                action,
                stop_latency_s: stops.then_some(0.0),
                stop_decel_latency_s: None,
            });
            if stops {
                self.report.disengage_events += 1;
                let speed_at_detect = arm_speed(rec, i);
                if speed_at_detect >= 1e-3 {
                    self.open.push(OpenStop {
                        event: self.events.len() - 1,
                        arm: i,
                        speed_at_detect,
                        detected_t_s: now_t_s,
                    });
                }
            }
            if event == TeleopEvent::Engaged {
                self.report.engage_events += 1;
                if self.report.first_engaged_t_s[i].is_none() {
                    self.report.first_engaged_t_s[i] = Some(round_s(now_t_s));
                }
                if !self.report.engaged_arms.contains(&ARMS[i]) {
                    self.report.engaged_arms.push(ARMS[i]);
                }
            }
        }
        self.report.engaged_ticks += u64::from(any_engaged);
        let events = &mut self.events;
        self.open.retain(|o| {
            let speed = arm_speed(rec, o.arm);
            if now_t_s > o.detected_t_s && speed < o.speed_at_detect {
                events[o.event].stop_decel_latency_s = Some(round_s(now_t_s - o.detected_t_s));
                false
            } else {
                true
            }
        });
    }

    /// The report's teleop keys and its events (to merge into the report's list).
    pub fn finish(mut self) -> (TeleopReport, Vec<ReportEvent>) {
        self.report.engaged_arms.sort_unstable();
        (self.report, self.events)
    }
}

fn leader_of(i: usize) -> ArmName {
    if i == 0 { ArmName::LeftLeader } else { ArmName::RightLeader }
}

/// The latest fault of `kinds` on arm `i`'s leader at or before `t_s`.
fn fault_at(file: &ScenarioFile, i: usize, kinds: &[FaultKind], t_s: f64) -> Option<f64> {
    file.faults
        .iter()
        .filter(|f| kinds.contains(&f.kind) && f.arm == Some(leader_of(i)) && f.t_s <= t_s + 1e-9)
        .map(|f| f.t_s)
        .reduce(f64::max)
}

/// The latest operator command `name` (for both arms, or `name:left` / `name:right`) at or before `t_s`.
fn op_at(ops: &[(f64, String)], i: usize, name: &str, t_s: f64) -> Option<f64> {
    let for_arm = format!("{name}:{}", ARMS[i]);
    ops.iter().filter(|(t, c)| (c == name || *c == for_arm) && *t <= t_s + 1e-9).map(|(t, _)| *t).reduce(f64::max)
}
