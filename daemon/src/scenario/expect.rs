//! A library scenario's `[expect]` against its report: each unmet expectation as one sentence.

use super::file::Expectation;
use super::report::Report;
use crate::config::Config;

/// SPEC section 9: collision asserts allow the second-order creep of the linearized rows.
pub const COLLISION_TEST_TOL_M: f64 = 0.001;

/// What the expectation is checked against, from the scenario's config.
#[derive(Debug, Clone, Copy)]
pub struct Thresholds {
    pub d_safe_arm_arm_m: f64,
    pub d_safe_table_m: f64,
    pub d_safe_workspace_m: f64,
    pub jerk_limit_rad_s3: f64,
    pub dt_s: f64,
    pub accel_max_rad_s2: f64,
    pub stop_jerk_rad_s3: f64,
}

impl Thresholds {
    pub fn of(config: &Config) -> Thresholds {
        let r = &config.ruckig;
        let stop_jerk = r.stop_jerk();
        let c = &config.collision;
        Thresholds {
            d_safe_arm_arm_m: c.arm_arm.d_safe_m,
            d_safe_table_m: c.link_table.d_safe_m.min(c.finger_table.d_safe_m),
            d_safe_workspace_m: c.workspace.d_safe_m,
            jerk_limit_rad_s3: r.jerk_rad_s3.max(stop_jerk),
            dt_s: 1.0 / f64::from(config.control.tick_hz),
            accel_max_rad_s2: r.stop_accel().max(r.accel_rad_s2),
            stop_jerk_rad_s3: stop_jerk,
        }
    }
}

/// Every way `report` falls short of `expect`; empty when it meets it.
pub fn check(expect: &Expectation, report: &Report, th: &Thresholds) -> Vec<String> {
    let mut out = Vec::new();
    if report.final_state != expect.final_state {
        out.push(format!("final_state is {}, expected {}", report.final_state, expect.final_state));
    }
    for want in &expect.events {
        let found = report.events.iter().any(|e| {
            e.reason == want.reason
                && want.action.as_deref().is_none_or(|a| a == e.action)
                && want.arm.as_deref().is_none_or(|a| Some(a) == e.arm)
        });
        if !found {
            out.push(format!(
                "no event {} (action {}, arm {}) in {:?}",
                want.reason,
                want.action.as_deref().unwrap_or("any"),
                want.arm.as_deref().unwrap_or("any"),
                report.events.iter().map(|e| format!("{}:{}", e.reason, e.action)).collect::<Vec<_>>()
            ));
        }
    }
    for reason in &expect.absent {
        if report.events.iter().any(|e| e.reason == reason) {
            out.push(format!("event {reason} appeared, expected none"));
        }
    }
    if expect.safe {
        let checks = [
            ("joint_limit_violations", report.joint_limit_violations as f64, 0.0),
            ("collisions", report.collisions as f64, 0.0),
            ("nonfinite_commands", report.nonfinite_commands as f64, 0.0),
        ];
        for (k, v, max) in checks {
            if v > max {
                out.push(format!("{k} = {v}, expected 0"));
            }
        }
        let mut distances = vec![
            ("min_arm_arm_distance_m", report.min_arm_arm_distance_m, th.d_safe_arm_arm_m),
            ("min_arm_table_distance_m", report.min_arm_table_distance_m, th.d_safe_table_m),
            ("min_workspace_margin_m", report.min_workspace_margin_m, th.d_safe_workspace_m),
        ];
        if expect.measured_distances {
            distances.extend([
                ("min_measured_arm_arm_distance_m", report.min_measured_arm_arm_distance_m, th.d_safe_arm_arm_m),
                ("min_measured_arm_table_distance_m", report.min_measured_arm_table_distance_m, th.d_safe_table_m),
                ("min_measured_workspace_margin_m", report.min_measured_workspace_margin_m, th.d_safe_workspace_m),
            ]);
        }
        for (k, d, d_safe) in distances {
            if d < d_safe - COLLISION_TEST_TOL_M {
                out.push(format!("{k} = {d:.4} m, below d_safe {d_safe:.3} m − {COLLISION_TEST_TOL_M} m"));
            }
        }
    }
    if expect.jerk_within_limit {
        // 1 % for the sampled estimate (second difference of the commanded velocity at the tick rate).
        let limit = th.jerk_limit_rad_s3 * 1.01;
        for (k, v) in [
            ("max_joint_jerk_rad_s3", report.max_joint_jerk_rad_s3),
            ("max_seam_jerk_rad_s3", report.max_seam_jerk_rad_s3),
        ] {
            if v > limit {
                out.push(format!("{k} = {v:.1}, above the limit {:.1}", th.jerk_limit_rad_s3));
            }
        }
    }
    if expect.stop_latencies {
        // The stopping joint may still be accelerating at detection (a0 ≤ a_max). Under the stop's jerk j its
        // speed is v0 + a0·t − ½·j·t²: it peaks at a0/j (SPEC's "a_detect/stop_jerk") and is back *below* v0 only
        // at 2·a0/j, which is what stop_decel_latency_s measures; plus one tick of sampling.
        let decel_bound = 2.0 * th.accel_max_rad_s2 / th.stop_jerk_rad_s3 + th.dt_s + 1e-9;
        for e in &report.events {
            if let Some(l) = e.stop_latency_s
                && l > th.dt_s + 1e-9
            {
                out.push(format!("{} stop_latency_s = {l:.4}, above one tick ({:.4})", e.reason, th.dt_s));
            }
            if let Some(l) = e.stop_decel_latency_s
                && l > decel_bound
            {
                out.push(format!(
                    "{} stop_decel_latency_s = {l:.4}, above 2·a_max/j_stop + one tick ({decel_bound:.4})",
                    e.reason
                ));
            }
        }
    }
    let mins = [
        ("chunks_received", report.chunks_received, expect.chunks_received_min),
        ("chunks_rejected", report.chunks_rejected, expect.chunks_rejected_min),
        ("starved_ticks", report.starved_ticks, expect.starved_ticks_min),
        ("projected_ticks", report.projected_ticks, expect.projected_ticks_min),
    ];
    for (k, v, min) in mins {
        if let Some(min) = min
            && v < min
        {
            out.push(format!("{k} = {v}, expected ≥ {min}"));
        }
    }
    let teleop_keys = !expect.teleop_engaged.is_empty()
        || expect.teleop_first_engaged_after_s.is_some()
        || expect.teleop_align_speed_max_rad_s.is_some()
        || expect.teleop_final_states.is_some();
    match (&report.teleop, teleop_keys) {
        (None, true) => out.push("teleop expectations on a run without teleop (policy.kind = \"teleop\")".into()),
        (Some(t), _) => {
            for arm in &expect.teleop_engaged {
                if !t.engaged_arms.contains(&arm.as_str()) {
                    out.push(format!("the {arm} arm never engaged (engaged: {:?})", t.engaged_arms));
                }
            }
            if let Some(after) = expect.teleop_first_engaged_after_s {
                for (arm, first) in ["left", "right"].iter().zip(t.first_engaged_t_s) {
                    if let Some(f) = first.filter(|f| *f < after) {
                        out.push(format!("the {arm} arm engaged at {f} s, expected not before {after} s"));
                    }
                }
            }
            if let Some(max) = expect.teleop_align_speed_max_rad_s
                && t.max_align_speed_rad_s > max * 1.01
            {
                out.push(format!("max_align_speed_rad_s = {:.4}, expected ≤ {max}", t.max_align_speed_rad_s));
            }
            if let Some(want) = &expect.teleop_final_states
                && (want[0] != t.final_arm_states[0] || want[1] != t.final_arm_states[1])
            {
                out.push(format!("teleop ended {:?}, expected {want:?}", t.final_arm_states));
            }
        }
        (None, false) => {}
    }
    if let Some(max) = expect.chunks_rejected_max
        && report.chunks_rejected > max
    {
        out.push(format!("chunks_rejected = {}, expected ≤ {max}", report.chunks_rejected));
    }
    out
}
