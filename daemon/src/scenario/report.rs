//! The scenario report (SPEC section 9): its keys, and the measurements taken tick by tick to fill them.
//!
//! Everything here is computed from what the control loop commanded (`TickRecord`) and what the simulated arms
//! measured, with FK and the collision geometry of the config — never from the loop's own verdicts, so a report
//! can catch the loop being wrong.

#![allow(non_snake_case)] // frame names: world_T_base

use hvla_safety::collision::{CollisionScene, PairClass};
use hvla_safety::kinematics::{ArmModel, Workcell};
use hvla_safety::supervisor::{Action, ArmTag, Event, Motion, State};
use serde::Serialize;

use crate::control::TickRecord;

/// One event of the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportEvent {
    /// When the cause was injected (a fault's or operator command's `t_s`), `null` when nothing was.
    pub t_s: Option<f64>,
    pub detected_t_s: f64,
    pub arm: Option<&'static str>,
    pub reason: &'static str,
    pub action: &'static str,
    pub stop_latency_s: Option<f64>,
    pub stop_decel_latency_s: Option<f64>,
}

/// The report, keys as SPEC section 9 names them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub ticks: u64,
    pub deadline_misses: u64,
    pub final_state: &'static str,
    pub events: Vec<ReportEvent>,
    pub chunks_received: u64,
    pub chunks_rejected: u64,
    pub starved_ticks: u64,
    pub projected_ticks: u64,
    pub accel_relaxed_ticks: u64,
    pub jerk_relaxed_ticks: u64,
    pub collision_rows_overflow_ticks: u64,
    pub max_joint_velocity_rad_s: f64,
    pub max_joint_accel_rad_s2: f64,
    pub max_joint_jerk_rad_s3: f64,
    pub max_projected_jerk_rad_s3: f64,
    pub max_seam_jerk_rad_s3: f64,
    pub max_seam_cartesian_jump_m: f64,
    pub joint_limit_violations: u64,
    pub min_arm_arm_distance_m: f64,
    pub min_arm_table_distance_m: f64,
    pub min_workspace_margin_m: f64,
    pub min_measured_arm_arm_distance_m: f64,
    pub min_measured_arm_table_distance_m: f64,
    pub min_measured_workspace_margin_m: f64,
    pub collisions: u64,
    pub nonfinite_commands: u64,
    pub tracking_error_rms_m: f64,
    /// The only key that differs between two runs of the same file: wall-clock compute time.
    pub tick_compute_p99_s: f64,
    /// Teleop's keys (`policy.kind = "teleop"` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub teleop: Option<super::teleop::TeleopReport>,
}

impl Report {
    /// The report of a run whose start-up refused to enable (nothing was ever commanded): no ticks, the one
    /// `refuse_enable` event, distances unmeasured (infinite, written as JSON null).
    pub fn refused(reason: &'static str, arm: Option<&'static str>, detected_t_s: f64) -> Report {
        Report {
            ticks: 0,
            deadline_misses: 0,
            final_state: State::Disabled.as_str(),
            events: vec![ReportEvent {
                t_s: Some(0.0),
                detected_t_s: round_s(detected_t_s),
                arm,
                reason,
                action: "refuse_enable",
                stop_latency_s: None,
                stop_decel_latency_s: None,
            }],
            chunks_received: 0,
            chunks_rejected: 0,
            starved_ticks: 0,
            projected_ticks: 0,
            accel_relaxed_ticks: 0,
            jerk_relaxed_ticks: 0,
            collision_rows_overflow_ticks: 0,
            max_joint_velocity_rad_s: 0.0,
            max_joint_accel_rad_s2: 0.0,
            max_joint_jerk_rad_s3: 0.0,
            max_projected_jerk_rad_s3: 0.0,
            max_seam_jerk_rad_s3: 0.0,
            max_seam_cartesian_jump_m: 0.0,
            joint_limit_violations: 0,
            min_arm_arm_distance_m: f64::INFINITY,
            min_arm_table_distance_m: f64::INFINITY,
            min_workspace_margin_m: f64::INFINITY,
            min_measured_arm_arm_distance_m: f64::INFINITY,
            min_measured_arm_table_distance_m: f64::INFINITY,
            min_measured_workspace_margin_m: f64::INFINITY,
            collisions: 0,
            nonfinite_commands: 0,
            tracking_error_rms_m: 0.0,
            tick_compute_p99_s: 0.0,
            teleop: None,
        }
    }
}

/// Minimum surface distance per report class at one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClassDistances {
    pub arm_arm_m: f64,
    pub arm_table_m: f64,
    pub workspace_m: f64,
}

/// Distances at a configuration with the config's collision geometry (every pair, not only those within d_infl).
pub struct Geometry {
    pub scene: CollisionScene,
    pub model: ArmModel,
    pub workcell: Workcell,
    normals: hvla_safety::collision::PairNormals,
}

impl std::fmt::Debug for Geometry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Geometry").field("pairs", &self.scene.pair_count()).finish_non_exhaustive()
    }
}

impl Geometry {
    pub fn new(scene: CollisionScene, model: ArmModel, workcell: Workcell) -> Geometry {
        let normals = scene.new_pair_normals();
        Geometry { scene, model, workcell, normals }
    }

    /// Per-class minimum distances at `q` (12 joints, firmware coordinates) with the gripper strokes.
    pub fn distances(&mut self, q: &[f64; 12], strokes_m: &[f64; 2]) -> ClassDistances {
        let q2 = split(q);
        let frames = self.workcell.frames(&self.model, &q2);
        let posed = self.scene.posed_capsules(&frames, strokes_m);
        let mut d = ClassDistances { arm_arm_m: f64::INFINITY, arm_table_m: f64::INFINITY, workspace_m: f64::INFINITY };
        for i in 0..self.scene.pair_count() {
            let c = self.scene.evaluate_pair(i, &frames, &posed, &mut self.normals);
            let slot = match c.class {
                PairClass::ArmArm => &mut d.arm_arm_m,
                PairClass::LinkTable | PairClass::FingerTable => &mut d.arm_table_m,
                PairClass::Workspace => &mut d.workspace_m,
                PairClass::Obstacle => continue,
            };
            *slot = slot.min(c.distance_m);
        }
        d
    }

    /// The TCP of each arm in the world frame.
    pub fn tcp_world(&self, q: &[f64; 12]) -> [nalgebra::Vector3<f64>; 2] {
        let q2 = split(q);
        std::array::from_fn(|i| (self.workcell.world_T_base[i] * self.model.base_T_ee(&q2[i])).translation.vector)
    }
}

fn split(q: &[f64; 12]) -> [[f64; 6]; 2] {
    [std::array::from_fn(|j| q[j]), std::array::from_fn(|j| q[6 + j])]
}

/// A supervisor event seen during the run, with what the latencies need.
#[derive(Debug, Clone)]
struct OpenEvent {
    event: Event,
    injected_t_s: Option<f64>,
    /// ‖q̇_cmd‖∞ of the stopping arm(s) at detection.
    speed_at_detect: f64,
    stop_latency_s: Option<f64>,
    decel_latency_s: Option<f64>,
    /// Latencies are still being looked for.
    open: bool,
}

/// Accumulates the report over the run.
#[derive(Debug)]
pub struct Measurements {
    dt_s: f64,
    t0_ns: u64,
    hard_limits: [[(f64, f64); 6]; 2],
    events: Vec<OpenEvent>,
    prev: Option<TickRecord>,
    prev_accel: Option<[f64; 12]>,
    ticks_since_switch: u32,
    ticks_streaming: u32,
    pub max_velocity: f64,
    pub max_accel: f64,
    pub max_jerk: f64,
    pub max_projected_jerk: f64,
    pub max_seam_jerk: f64,
    pub max_seam_jump_m: f64,
    pub joint_limit_violations: u64,
    pub nonfinite_commands: u64,
    pub commanded: ClassDistances,
    pub measured: ClassDistances,
    tracking_sq_sum: f64,
    tracking_n: u64,
    compute_ns: Vec<u64>,
    rejections: Vec<ReportEvent>,
}

/// Motions in which a command stream goes to the arms (the jerk of anything else is not a trajectory's).
fn streaming(m: Motion) -> bool {
    matches!(m, Motion::Hold | Motion::Track | Motion::Stop | Motion::Park)
}

impl Measurements {
    pub fn new(dt_s: f64, t0_ns: u64, hard_limits: [[(f64, f64); 6]; 2]) -> Measurements {
        let inf = ClassDistances { arm_arm_m: f64::INFINITY, arm_table_m: f64::INFINITY, workspace_m: f64::INFINITY };
        Measurements {
            dt_s,
            t0_ns,
            hard_limits,
            events: Vec::new(),
            prev: None,
            prev_accel: None,
            ticks_since_switch: u32::MAX,
            ticks_streaming: 0,
            max_velocity: 0.0,
            max_accel: 0.0,
            max_jerk: 0.0,
            max_projected_jerk: 0.0,
            max_seam_jerk: 0.0,
            max_seam_jump_m: 0.0,
            joint_limit_violations: 0,
            nonfinite_commands: 0,
            commanded: inf,
            measured: inf,
            tracking_sq_sum: 0.0,
            tracking_n: 0,
            compute_ns: Vec::new(),
            rejections: Vec::new(),
        }
    }

    fn t_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    /// A new supervisor event at this tick; `injected_t_s` is the time of the fault or command behind it.
    pub fn event(&mut self, event: &Event, injected_t_s: Option<f64>, rec: &TickRecord) {
        let speed = stopping_speed(event.arm, &rec.qd_cmd_rad_s);
        let stops = matches!(event.action, Action::ProtectiveStop | Action::Fault | Action::Estop);
        let measurable = stops && event.stop_latency_applies() && speed >= 1e-3;
        let mut e = OpenEvent {
            event: *event,
            injected_t_s,
            speed_at_detect: speed,
            stop_latency_s: None,
            decel_latency_s: None,
            open: measurable,
        };
        if measurable {
            Self::close_latencies(&mut e, rec, self.t_s(event.t_ns), self.t_s(rec.t_ns));
        }
        self.events.push(e);
    }

    fn close_latencies(e: &mut OpenEvent, rec: &TickRecord, detected_t_s: f64, now_t_s: f64) {
        // "The first tick whose command comes from the stop trajectory": the loop streams the stop (Motion::Stop),
        // or the e-stop was sent (the state says so; nothing streams after it).
        if e.stop_latency_s.is_none() && (rec.motion == Motion::Stop || rec.state == State::EmergencyStopped) {
            e.stop_latency_s = Some((now_t_s - detected_t_s).max(0.0));
        }
        if e.decel_latency_s.is_none() {
            let speed = stopping_speed(e.event.arm, &rec.qd_cmd_rad_s);
            if speed < e.speed_at_detect || rec.state == State::EmergencyStopped {
                e.decel_latency_s = Some((now_t_s - detected_t_s).max(0.0));
            }
        }
        if e.stop_latency_s.is_some() && e.decel_latency_s.is_some() {
            e.open = false;
        }
    }

    /// A chunk the runner's preparation or the executor refused (action `reject_chunk`).
    pub fn rejection(&mut self, reason: &'static str, arm: ArmTag, t_ns: u64) {
        self.rejections.push(ReportEvent {
            t_s: None,
            detected_t_s: round_s(self.t_s(t_ns)),
            arm: arm_name(arm),
            reason,
            action: "reject_chunk",
            stop_latency_s: None,
            stop_decel_latency_s: None,
        });
    }

    /// One tick: what was commanded, measured, and how long it took (wall clock).
    pub fn tick(&mut self, rec: &TickRecord, geometry: &mut Geometry, measured_q: &[f64; 12], compute_ns: u64) {
        self.compute_ns.push(compute_ns);
        let now_t_s = self.t_s(rec.t_ns);
        for e in self.events.iter_mut().filter(|e| e.open) {
            let detected = (e.event.t_ns.saturating_sub(self.t0_ns)) as f64 * 1e-9;
            Self::close_latencies(e, rec, detected, now_t_s);
        }
        if rec.switched_to.is_some() {
            self.ticks_since_switch = 0;
        } else {
            self.ticks_since_switch = self.ticks_since_switch.saturating_add(1);
        }
        let live = streaming(rec.motion);
        self.ticks_streaming = if live { self.ticks_streaming.saturating_add(1) } else { 0 };
        if !live {
            self.prev = Some(*rec);
            self.prev_accel = None;
            return;
        }
        if rec.q_cmd_rad.iter().chain(&rec.qd_cmd_rad_s).any(|v| !v.is_finite()) {
            self.nonfinite_commands += 1;
            return;
        }
        for arm in 0..2 {
            for j in 0..6 {
                let (lo, hi) = self.hard_limits[arm][j];
                let q = rec.q_cmd_rad[6 * arm + j];
                if q < lo - 1e-9 || q > hi + 1e-9 {
                    self.joint_limit_violations += 1;
                }
            }
        }
        self.max_velocity = self.max_velocity.max(max_abs(&rec.qd_cmd_rad_s));
        let strokes = [rec.gripper_stroke_cmd_m[0].max(0.0), rec.gripper_stroke_cmd_m[1].max(0.0)];
        let c = geometry.distances(&rec.q_cmd_rad, &strokes);
        let m = geometry.distances(measured_q, &strokes);
        for (acc, d) in [(&mut self.commanded, c), (&mut self.measured, m)] {
            acc.arm_arm_m = acc.arm_arm_m.min(d.arm_arm_m);
            acc.arm_table_m = acc.arm_table_m.min(d.arm_table_m);
            acc.workspace_m = acc.workspace_m.min(d.workspace_m);
        }
        let (tc, tm) = (geometry.tcp_world(&rec.q_cmd_rad), geometry.tcp_world(measured_q));
        for i in 0..2 {
            self.tracking_sq_sum += (tc[i] - tm[i]).norm_squared();
            self.tracking_n += 1;
        }
        // Velocity, acceleration and jerk from the commanded stream (the q̇ the loop sent, differenced), skipping
        // the first ticks of a stream (enable's seed) where no previous command exists.
        if let Some(prev) = self.prev.filter(|p| streaming(p.motion)) {
            let accel: [f64; 12] = std::array::from_fn(|k| (rec.qd_cmd_rad_s[k] - prev.qd_cmd_rad_s[k]) / self.dt_s);
            if !rec.flags.accel_relaxed {
                self.max_accel = self.max_accel.max(max_abs(&accel));
            }
            if let Some(prev_accel) = self.prev_accel
                && self.ticks_streaming > 3
            {
                let jerk = max_abs(&std::array::from_fn::<f64, 12, _>(|k| (accel[k] - prev_accel[k]) / self.dt_s));
                if rec.flags.projected {
                    self.max_projected_jerk = self.max_projected_jerk.max(jerk);
                } else if !rec.flags.jerk_relaxed {
                    self.max_jerk = self.max_jerk.max(jerk);
                }
                if self.ticks_since_switch <= 3 && !rec.flags.jerk_relaxed {
                    self.max_seam_jerk = self.max_seam_jerk.max(jerk);
                }
            }
            if rec.switched_to.is_some() {
                // The reference's jump at the switch, TCP space (an upper bound: it includes one tick of motion).
                let (a, b) = (geometry.tcp_world(&prev.reference_rad), geometry.tcp_world(&rec.reference_rad));
                let jump = (a[0] - b[0]).norm().max((a[1] - b[1]).norm());
                self.max_seam_jump_m = self.max_seam_jump_m.max(jump);
            }
            self.prev_accel = Some(accel);
        }
        self.prev = Some(*rec);
    }

    /// The events as the report lists them, by detection time (supervisor events before chunk rejections of the
    /// same tick).
    pub fn report_events(&self) -> Vec<ReportEvent> {
        let mut out: Vec<ReportEvent> = self
            .events
            .iter()
            .map(|e| ReportEvent {
                t_s: e.injected_t_s.map(round_s),
                detected_t_s: round_s(self.t_s(e.event.t_ns)),
                arm: arm_name(e.event.arm),
                reason: e.event.reason.as_str(),
                action: e.event.action.as_str(),
                stop_latency_s: e.stop_latency_s.map(round_s),
                stop_decel_latency_s: e.decel_latency_s.map(round_s),
            })
            .collect();
        out.extend(self.rejections.iter().cloned());
        out.sort_by(|a, b| a.detected_t_s.total_cmp(&b.detected_t_s));
        out
    }

    pub fn tracking_rms_m(&self) -> f64 {
        if self.tracking_n == 0 { 0.0 } else { (self.tracking_sq_sum / self.tracking_n as f64).sqrt() }
    }

    pub fn compute_p99_s(&self) -> f64 {
        let mut v = self.compute_ns.clone();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_unstable();
        v[((v.len() - 1) as f64 * 0.99).round() as usize] as f64 * 1e-9
    }
}

/// Times are reported to the nanosecond (simulated ticks are whole ns), without float noise in the last digits.
pub fn round_s(t: f64) -> f64 {
    (t * 1e9).round() / 1e9
}

fn arm_name(arm: ArmTag) -> Option<&'static str> {
    match arm {
        ArmTag::None => None,
        other => Some(other.as_str()),
    }
}

fn stopping_speed(arm: ArmTag, qd: &[f64; 12]) -> f64 {
    match arm {
        ArmTag::Left => max_abs(&qd[..6]),
        ArmTag::Right => max_abs(&qd[6..]),
        _ => max_abs(qd),
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |m, x| m.max(x.abs()))
}
