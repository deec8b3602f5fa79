//! The projection QP (SPEC §5) in closed loop with the real arm model and collision scene: hard limits are never
//! left, pairs keep d_safe, separating references are not blocked, unconstrained references take the bypass
//! unchanged, the approach bound is continuous, failures are named, and the rows that bind are reported.
#![allow(non_snake_case)] // frame names: world_T_base
// Tests change one field of a default config, which reads best as an assignment.
#![allow(clippy::field_reassign_with_default)]

mod common;
mod projection_sim;

use std::collections::HashMap;

use common::Rng;
use hvla_safety::collision::{
    BodyId, BodyRef, Candidate, CollisionConfig, CollisionScene, LinkRef, PairClass, PairId, PairTarget,
};
use hvla_safety::kinematics::{ArmSide, LinkId};
use hvla_safety::projection::{
    FailureAction, InfluenceError, ProjectionConfig, ProjectionConfigError, ProjectionFailure, ProjectionInput,
    ProjectionOutput, Projector, QpStatus, RowReason, Side, check_influence, check_measured_distances,
    derive_class_params, influence_distance_m,
};
use nalgebra::Vector3;
use projection_sim::{DOWN_SEED, DT_S, N, RefGen, Sim, join, mirrored, pitched_down, resolved_rate};
use proptest::prelude::*;

const J2: [usize; 2] = [1, 7];
const J3: [usize; 2] = [2, 8];
/// The start pose of the closed-loop runs: both arms forward, 0.6 m apart, well clear of everything.
const FORWARD: [f64; 6] = [0.0, 1.2, -1.0, 0.0, 0.0, 0.0];

fn forward_both() -> [f64; N] {
    join(&FORWARD, &mirrored(&FORWARD))
}

fn sim(config: &ProjectionConfig, q0: [f64; N]) -> Sim {
    Sim::new(config, CollisionConfig::default(), q0)
}

/// How far each joint is outside its hard limits (0 inside), rad.
fn outside(q: &[f64; N], lo: &[f64; N], hi: &[f64; N]) -> [f64; N] {
    std::array::from_fn(|i| (lo[i] - q[i]).max(q[i] - hi[i]).max(0.0))
}

/// Per tick: what every projected or bypassed tick must satisfy whatever the reference (SPEC §5 step 4 included).
fn assert_tick_invariants(sim: &Sim, q_prev: &[f64; N], q_ref: &[f64; N], result: &Result<(), ProjectionFailure>) {
    let out = &sim.out;
    let before = outside(q_prev, &sim.q_min, &sim.q_max);
    let after = outside(&out.q_cmd_rad, &sim.q_min, &sim.q_max);
    for i in 0..N {
        assert!(out.q_cmd_rad[i].is_finite());
        if before[i] == 0.0 {
            assert_eq!(after[i], 0.0, "joint {i} left its hard limits: {} -> {}", q_prev[i], out.q_cmd_rad[i]);
        } else {
            assert!(after[i] <= before[i], "joint {i} moved further out: {} -> {}", before[i], after[i]);
        }
        let step = (out.q_cmd_rad[i] - q_prev[i]).abs();
        assert!(step <= 1.01 * sim.projector.v_hw_rad_s() * DT_S, "joint {i} stepped {step} rad in one tick");
    }
    match result {
        Ok(()) if out.projected => {
            // The status is read from the solver on every projected tick, never assumed.
            assert!(out.solver.status.usable() && out.solver.solves >= 1 && out.solver.iterations >= 1);
            assert!(out.ruckig_restart.is_some());
        }
        Ok(()) => {
            assert_eq!(out.solver.status, QpStatus::NotSolved);
            assert_eq!(out.solver.solves, 0);
            assert_eq!(out.q_cmd_rad, *q_ref, "the bypass sends q_r unchanged");
        }
        Err(_) => assert_eq!(out.q_cmd_rad, *q_prev, "a failed tick repeats the last sent target"),
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Config, size, derived quantities
// ---------------------------------------------------------------------------------------------------------------

#[test]
fn config_defaults_are_spec_section_5_and_parse_strictly() {
    let c = ProjectionConfig::default();
    assert_eq!((c.joint_margin_rad, c.limit_recovery_speed_rad_s), (0.05, 0.05));
    assert_eq!((c.ruckig_velocity_rad_s, c.ruckig_accel_rad_s2, c.ruckig_jerk_rad_s3), (1.5, 4.0, 50.0));
    assert_eq!((c.slack_weight, c.max_collision_rows, c.bypass_tolerance), (1e4, 16, 1e-9));
    assert!((c.v_hw_rad_s() - 1.8).abs() < 1e-15, "v_hw = 1.2 × 1.5, under the hardware 3");
    assert_eq!(c.stop_jerk_rad_s3(), 100.0, "stop_jerk = 2·j_max");
    assert!((c.accel_row_bound_rad_s(DT_S) - 1.2 * 4.0 * DT_S).abs() < 1e-15);
    assert!((c.jerk_row_bound_rad_s(DT_S, false) - 1.2 * 50.0 * DT_S * DT_S).abs() < 1e-15);
    assert!((c.jerk_row_bound_rad_s(DT_S, true) - 1.2 * 100.0 * DT_S * DT_S).abs() < 1e-15);
    let capped = ProjectionConfig { ruckig_velocity_rad_s: 2.9, ..ProjectionConfig::default() };
    assert_eq!(capped.v_hw_rad_s(), 3.0, "capped at the hardware maximum");

    #[derive(serde::Deserialize)]
    struct Root {
        projection: ProjectionConfig,
    }
    let text = "[projection]\njoint_margin_rad = 0.04\n[projection.solver]\nmax_iter = 30\n";
    let parsed = toml::from_str::<Root>(text).unwrap().projection;
    assert_eq!((parsed.joint_margin_rad, parsed.solver.max_iter), (0.04, 30));
    assert_eq!(parsed.solver.tol_feas, c.solver.tol_feas);
    let unknown = toml::from_str::<Root>("[projection]\njoint_margin = 0.04\n").err().unwrap().to_string();
    assert!(unknown.contains("joint_margin"), "{unknown}");

    let m = projection_sim::model();
    let collision = CollisionConfig::default();
    let scene = CollisionScene::new(&collision, &m).unwrap();
    let bad = ProjectionConfig { ruckig_accel_rad_s2: -1.0, ..ProjectionConfig::default() };
    let e = Projector::new(&bad, &collision, &scene).unwrap_err();
    assert!(matches!(e, ProjectionConfigError::BadValue { key: "ruckig_accel_rad_s2", .. }), "{e:?}");
    assert!(e.to_string().contains("projection.ruckig_accel_rad_s2"), "{e}");
    let bad = ProjectionConfig { max_collision_rows: 0, ..ProjectionConfig::default() };
    assert!(Projector::new(&bad, &collision, &scene).is_err());
    // A scene built from another [collision] than the one given is refused.
    let other = CollisionConfig { t_react_s: 0.05, ..CollisionConfig::default() };
    let e = Projector::new(&ProjectionConfig::default(), &other, &scene).unwrap_err();
    assert_eq!(e, ProjectionConfigError::SceneMismatch { class: PairClass::ArmArm });
    assert!(e.to_string().contains("one config"), "{e}");
}

#[test]
fn the_projector_can_move_to_the_control_thread() {
    fn send<T: Send>() {}
    send::<Projector>();
    send::<ProjectionOutput>();
}

#[test]
fn the_problem_has_the_spec_size() {
    let s = sim(&ProjectionConfig::default(), forward_both());
    // 14 variables; 24 limit + 24 velocity + 12 TCP + 16 collision + 24 accel + 24 jerk + 2 slack rows.
    assert_eq!(s.projector.variable_count(), 14);
    assert_eq!(s.projector.row_count(), 126);
    assert_eq!(s.projector.nonzero_count(), 12 * (4 + 6 + 16 + 4) + 2 * 25);
    assert!((s.projector.tcp_axis_cap_m_s() - 0.5 / 3f64.sqrt()).abs() < 1e-15);
}

#[test]
fn influence_distances_are_derived_checked_and_never_step() {
    let m = projection_sim::model();
    let collision = CollisionConfig::default();
    let scene = CollisionScene::new(&collision, &m).unwrap();
    let report = check_influence(&scene, &collision, DT_S).unwrap();
    for (class, d_infl) in [
        (PairClass::ArmArm, 0.55),
        (PairClass::LinkTable, 0.155),
        (PairClass::FingerTable, 0.14),
        (PairClass::Workspace, 0.135),
        (PairClass::Obstacle, 0.155),
    ] {
        let r = &report[class.index()];
        assert_eq!(r.class, class);
        assert!((r.params.d_infl_m - d_infl).abs() < 1e-12, "{class:?}: {}", r.params.d_infl_m);
        assert!((r.bound_at_entry_m_s - r.params.v_pair_m_s).abs() < 1e-12, "{class:?} steps at entry");
        assert_eq!(*scene.class_params(class), derive_class_params(&collision)[class.index()]);
    }
    assert_eq!(influence_distance_m(0.03, 1.0, 1.0, 0.02), 0.03 + 0.5 + 0.02);

    // A scene from another config is named; a bound that would step at entry is refused with what to change.
    let other = CollisionConfig { tcp_speed_cap_m_s: 0.4, ..CollisionConfig::default() };
    let e = check_influence(&scene, &other, DT_S).unwrap_err();
    assert!(matches!(e, InfluenceError::SceneMismatch { class: PairClass::ArmArm, .. }), "{e:?}");
    let mut stiff = CollisionConfig { t_react_s: 0.0, ..CollisionConfig::default() };
    stiff.link_table.a_sep_m_s2 = 100.0;
    let stiff_scene = CollisionScene::new(&stiff, &m).unwrap();
    let e = check_influence(&stiff_scene, &stiff, 0.05).unwrap_err();
    assert!(matches!(e, InfluenceError::BoundStepsAtEntry { class: PairClass::LinkTable, .. }), "{e:?}");
    assert!(e.to_string().contains("t_react_s"), "{e}");
    assert!(check_influence(&scene, &collision, 0.0).is_err());
}

#[test]
fn joint_limit_rows_always_admit_holding() {
    let s = sim(&ProjectionConfig::default(), forward_both());
    let p = &s.projector;
    let (lo, hi) = (0.0, 3.0); // J2-like: the rest pose sits on the lower limit
    // Far inside: v_hw both ways.
    let v_hw = p.v_hw_rad_s();
    assert_eq!(p.joint_limit_bounds(1.5, lo, hi), (-v_hw, v_hw, None));
    // Braking: √(2·a_max·(q_max − m − q)).
    let (_, up, _) = p.joint_limit_bounds(hi - 0.05 - 0.01, lo, hi);
    assert!((up - (2.0 * 4.0 * 0.01f64).sqrt()).abs() < 1e-12);
    // In the margin band and on the limit (the rest pose's J2): outward 0, inward free.
    for q in [hi - 0.02, hi] {
        let (down, up, rec) = p.joint_limit_bounds(q, lo, hi);
        assert_eq!((up, rec), (0.0, None));
        assert!(down < -0.5);
    }
    assert_eq!(p.joint_limit_bounds(lo, lo, hi).0, 0.0);
    // Past a hard limit: no further out, back at the recovery speed.
    let past = 0.3f64.to_radians();
    assert_eq!(p.joint_limit_bounds(lo - past, lo, hi), (0.0, 0.05, Some(Side::Upper)));
    assert_eq!(p.joint_limit_bounds(hi + past, lo, hi), (-0.05, 0.0, Some(Side::Lower)));
}

// ---------------------------------------------------------------------------------------------------------------
// Hard limits, from random configurations with random references
// ---------------------------------------------------------------------------------------------------------------

/// Start: 0 random inside, 1 J2/J3 on their rest-side limits, 2 J2/J3 0.3° past them.
fn start_configuration(s: &Sim, fractions: &[f64; N], mode: u8) -> [f64; N] {
    let mut q: [f64; N] = std::array::from_fn(|i| s.q_min[i] + fractions[i] * (s.q_max[i] - s.q_min[i]));
    let past = match mode {
        1 => Some(0.0),
        2 => Some(0.3f64.to_radians()),
        _ => None,
    };
    if let Some(past) = past {
        for arm in 0..2 {
            q[J2[arm]] = s.q_min[J2[arm]] - past; // J2's rest-side limit is its lower one (0)
            q[J3[arm]] = s.q_max[J3[arm]] + past; // J3's is its upper one (0)
        }
    }
    q
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 40, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_references_never_take_a_joint_out_of_its_hard_limits(
        fractions in prop::array::uniform12(0.0..1.0f64),
        goal_fractions in prop::array::uniform12(-0.3..1.3f64),
        mode in 0u8..3,
        reference in 0u8..3,
        seed in any::<u64>(),
    ) {
        let config = ProjectionConfig::default();
        let mut s = sim(&config, [0.0; N]);
        let q0 = start_configuration(&s, &fractions, mode);
        s.q = q0;
        // Goals beyond the limits (fractions outside [0, 1]) and, for reference 1, the rest-side limits exactly.
        let mut goal: [f64; N] = std::array::from_fn(|i| s.q_min[i] + goal_fractions[i] * (s.q_max[i] - s.q_min[i]));
        if reference == 1 {
            for arm in 0..2 {
                goal[J2[arm]] = s.q_min[J2[arm]] - 0.2;
                goal[J3[arm]] = s.q_max[J3[arm]] + 0.2;
            }
        }
        let mut rng = Rng::new(seed);
        let mut rg = RefGen::new(q0);
        let mut projected = 0;
        for _ in 0..120 {
            let q_prev = s.q;
            let q_ref = match reference {
                // Random jumps of up to ±0.05 rad per tick (10 rad/s): nothing smooth about it.
                2 => std::array::from_fn(|i| q_prev[i] + rng.range(-0.05, 0.05)),
                _ => rg.next(&goal),
            };
            let r = s.step(&q_ref);
            assert_tick_invariants(&s, &q_prev, &q_ref, &r);
            rg.sync(&s.out);
            if let Err(e) = r {
                // Random starts can be deep in a collision; a refused tick holds (the caller's protective stop).
                prop_assert_eq!(e.action(false), FailureAction::ProtectiveStop);
                rg.q = s.q;
                rg.qd = [0.0; N];
            }
            projected += usize::from(s.out.projected);
        }
        prop_assert!(projected > 0, "references that run into limits are projected");
    }
}

#[test]
fn the_rest_pose_on_the_j2_j3_limits_holds_and_refuses_outward_motion() {
    let mut s = sim(&ProjectionConfig::default(), [0.0; N]);
    // Holding at rest is feasible and needs no projection.
    s.step(&[0.0; N]).unwrap();
    assert!(!s.out.projected);
    // Pushing J2 below and J3 above their limits: they stay exactly on them, and the rows say why.
    for _ in 0..20 {
        let mut q_ref = s.q;
        for arm in 0..2 {
            q_ref[J2[arm]] -= 0.005;
            q_ref[J3[arm]] += 0.005;
            q_ref[arm * 6] += 0.001; // J1 moves freely meanwhile
        }
        let q_prev = s.q;
        let r = s.step(&q_ref);
        assert_tick_invariants(&s, &q_prev, &q_ref, &r);
        r.unwrap();
        assert!(s.out.projected);
        for arm in 0..2 {
            // On the limit, or inside it by the solver's last digits: never past it.
            assert!(s.q[J2[arm]] >= 0.0 && s.q[J2[arm]] < 1e-12, "{}", s.q[J2[arm]]);
            assert!(s.q[J3[arm]] <= 0.0 && s.q[J3[arm]] > -1e-12, "{}", s.q[J3[arm]]);
        }
        let reasons = s.out.active.as_slice();
        assert!(reasons.contains(&RowReason::JointLimit { joint: 1, side: Side::Lower }), "{reasons:?}");
        assert!(reasons.contains(&RowReason::JointLimit { joint: 8, side: Side::Upper }), "{reasons:?}");
    }
    assert!(s.q[0] > 0.0, "J1 was not held back");
}

#[test]
fn a_joint_past_its_hard_limit_moves_back_at_the_recovery_speed() {
    // Both arms' J2 0.3° below its lower limit (the rest pose measured slightly past it), pulled up at 1 rad/s.
    let mut q0 = [0.0; N];
    let past = 0.3f64.to_radians();
    for arm in 0..2 {
        q0[J2[arm]] = -past;
    }
    let mut s = sim(&ProjectionConfig::default(), q0);
    // Already moving back at that speed, so the acceleration and jerk rows do not shape the first ticks.
    for arm in 0..2 {
        s.qd1[J2[arm]] = 0.05;
        s.qd2[J2[arm]] = 0.05;
    }
    let mut inside_at = None;
    for t in 0..40 {
        let q_prev = s.q;
        let mut q_ref = s.q;
        for arm in 0..2 {
            q_ref[J2[arm]] += 1.0 * DT_S;
        }
        let r = s.step(&q_ref);
        assert_tick_invariants(&s, &q_prev, &q_ref, &r);
        r.unwrap();
        if q_prev[J2[0]] < 0.0 {
            // Still past the limit this tick: back in at exactly the recovery speed, and the row says so.
            assert!((s.out.qd_cmd_rad_s[J2[0]] - 0.05).abs() < 1e-9, "tick {t}: {}", s.out.qd_cmd_rad_s[J2[0]]);
            let reasons = s.out.active.as_slice();
            assert!(reasons.contains(&RowReason::LimitRecovery { joint: 1, side: Side::Upper }), "{reasons:?}");
        } else if inside_at.is_none() {
            inside_at = Some(t);
        }
    }
    // 0.3° at 0.05 rad/s is 21 ticks; then the joint is free to speed up (by the acceleration rows).
    assert_eq!(inside_at, Some(21));
    assert!(s.out.qd_cmd_rad_s[J2[0]] > 0.05);
}

// ---------------------------------------------------------------------------------------------------------------
// Collisions: arms at each other, grippers at the table
// ---------------------------------------------------------------------------------------------------------------

/// Runs `ticks` ticks of `reference` and returns the smallest d − d_safe per class over every commanded
/// configuration (the start must be clear). Panics on any failure.
fn run_min_clearance(s: &mut Sim, ticks: usize, mut reference: impl FnMut(&Sim, usize) -> [f64; N]) -> [f64; 5] {
    let mut min = [f64::INFINITY; 5];
    let (c0, worst) = s.worst_clearance().expect("candidates at the start");
    assert!(c0 >= 0.0, "the start is clear: {worst:?}");
    for t in 0..ticks {
        let q_prev = s.q;
        let q_ref = reference(s, t);
        let r = s.step(&q_ref);
        assert_tick_invariants(s, &q_prev, &q_ref, &r);
        r.unwrap_or_else(|e| panic!("tick {t}: {e}"));
        let q = s.q;
        for c in s.query(&q) {
            let m = &mut min[c.class.index()];
            *m = m.min(c.distance_m - c.params.d_safe_m);
        }
    }
    min
}

fn assert_clearance(name: &str, min: &[f64; 5]) {
    println!(
        "{name}: min d − d_safe per class (mm): {}",
        PairClass::ALL
            .iter()
            .filter(|c| min[c.index()].is_finite())
            .map(|c| format!("{} {:.3}", c.config_name(), 1e3 * min[c.index()]))
            .collect::<Vec<_>>()
            .join(", ")
    );
    for class in PairClass::ALL {
        assert!(min[class.index()] >= -1e-3, "{name}: {class:?} closed to {} m below d_safe", -min[class.index()]);
    }
}

#[test]
fn arms_driven_at_each_other_keep_d_safe() {
    let config = ProjectionConfig::default();
    // The left arm's goal for the third run: its TCP inside the still right arm's forearm.
    let m = projection_sim::model();
    let cell = projection_sim::cell();
    let right_forearm = pitched_down(Vector3::new(0.12, -0.3, 0.42), 0.0);
    let (into_right, _) = projection_sim::ik_towards(&m, &cell.world_T_base[0], FORWARD, &right_forearm);
    let scenarios: [(&str, [f64; 6], bool); 3] = [
        ("both arms reach across", [-1.2, 1.2, -1.0, 0.0, 0.3, 0.0], true),
        ("both arms reach across, wrists turned", [-1.0, 1.6, -1.2, 0.5, 0.8, 0.3], true),
        ("left arm reaches into the still right arm", into_right, false),
    ];
    let mut total_ticks = 0;
    for (name, left_goal, both) in scenarios {
        let q0 = forward_both();
        let mut s = sim(&config, q0);
        let right_goal = if both { mirrored(&left_goal) } else { mirrored(&FORWARD) };
        let goal = join(&left_goal, &right_goal);
        let mut rg = RefGen::new(q0);
        let min = run_min_clearance(&mut s, 1000, |s, _| {
            rg.sync(&s.out);
            rg.next(&goal)
        });
        total_ticks += 1000;
        assert_clearance(name, &min);
        assert!(min[PairClass::ArmArm.index()] < 0.01, "{name}: the arms did come into contact range");
        let c = s.projector.counters();
        assert_eq!(c.failures, 0);
        println!("  counters: {c:?}");
    }
    assert!(total_ticks >= 3000);
}

/// Both grippers pitched `pitch_rad` down over the table at `x_m` forward and `z_m` up, driven down into it at
/// 0.3 m/s (the goal keeps sinking below the table) and held there.
fn table_run(pitch_rad: f64, x_m: f64, z_m: f64, ticks: usize) -> ([f64; 5], Sim) {
    let config = ProjectionConfig::default();
    let m = projection_sim::model();
    let cell = projection_sim::cell();
    let left =
        projection_sim::ik(&m, &cell.world_T_base[0], DOWN_SEED, &pitched_down(Vector3::new(x_m, 0.3, z_m), pitch_rad));
    let q0 = join(&left, &mirrored(&left));
    let mut s = sim(&config, q0);
    let frames0 = s.frames(&q0);
    let hold = [frames0[0].world_T_tcp, frames0[1].world_T_tcp];
    let mut goal = [hold[0].translation.vector, hold[1].translation.vector];
    let min = run_min_clearance(&mut s, ticks, |s, _| {
        for g in &mut goal {
            g.z = (g.z - 0.3 * DT_S).max(-0.1);
        }
        let frames = s.frames(&s.q);
        let v = [Vector3::new(0.0, 0.0, -0.3); 2];
        let qd = resolved_rate(&frames, &v, &hold, &goal);
        std::array::from_fn(|i| s.q[i] + qd[i] * DT_S)
    });
    (min, s)
}

#[test]
fn grippers_driven_into_the_table_keep_d_safe() {
    for (name, pitch, x, z) in
        [("grippers pitched 60° down", 60f64, 0.35, 0.2), ("grippers pitched 80° down", 80.0, 0.25, 0.15)]
    {
        let (min, s) = table_run(pitch.to_radians(), x, z, 900);
        assert_clearance(name, &min);
        assert!(min[PairClass::FingerTable.index()] < 1e-3, "{name}: the fingers reached the table's d_safe");
        let c = s.projector.counters();
        assert_eq!(c.failures, 0);
        println!("  counters: {c:?}");
    }
}

#[test]
fn a_reference_moving_away_from_a_near_contact_is_never_blocked() {
    // The fingers held at the table's d_safe, then the reference lifts them at 0.2 m/s.
    let (_, mut s) = table_run(60f64.to_radians(), 0.35, 0.2, 500);
    let finger_clearance = |s: &mut Sim| {
        let q = s.q;
        s.query(&q)
            .iter()
            .filter(|c| c.class == PairClass::FingerTable)
            .map(|c| c.distance_m - c.params.d_safe_m)
            .fold(f64::INFINITY, f64::min)
    };
    let start = finger_clearance(&mut s);
    assert!(start.abs() < 1e-3, "in near-contact: {start}");
    let frames = s.frames(&s.q);
    let hold = [frames[0].world_T_tcp, frames[1].world_T_tcp];
    let mut goal = [hold[0].translation.vector, hold[1].translation.vector];
    let mut last = start;
    for t in 0..100 {
        for g in &mut goal {
            g.z += 0.2 * DT_S;
        }
        let frames = s.frames(&s.q);
        let qd = resolved_rate(&frames, &[Vector3::new(0.0, 0.0, 0.2); 2], &hold, &goal);
        let q_ref: [f64; N] = std::array::from_fn(|i| s.q[i] + qd[i] * DT_S);
        s.step(&q_ref).unwrap();
        // Unchanged: the bypass took it, nothing was projected, the command is the reference itself.
        assert!(!s.out.projected, "tick {t}: a separating reference was projected: {:?}", s.out.active.as_slice());
        assert_eq!(s.q, q_ref);
        let now = finger_clearance(&mut s);
        assert!(now > last, "tick {t}: the fingers did not rise ({last} -> {now})");
        last = now;
    }
    assert!(last > start + 0.015);

    // The arms pressed together, then a reference that separates every pair in near-contact at 0.1 m/s
    // (least squares over their distance-rate rows): it takes the bypass, unchanged, tick after tick.
    let config = ProjectionConfig::default();
    let q0 = forward_both();
    let mut s = sim(&config, q0);
    let across = [-1.2, 1.2, -1.0, 0.0, 0.3, 0.0];
    let goal = join(&across, &mirrored(&across));
    let mut rg = RefGen::new(q0);
    for _ in 0..1000 {
        let q_ref = rg.next(&goal);
        s.step(&q_ref).unwrap();
        rg.sync(&s.out);
        if s.worst_clearance().unwrap().0 < 5e-4 {
            break;
        }
    }
    let q = s.q;
    let near: Vec<u16> =
        s.query(&q).iter().filter(|c| c.distance_m - c.params.d_safe_m < 2e-3).map(|c| c.pair_index).collect();
    assert!(!near.is_empty(), "the arms are in near-contact");
    let start: Vec<f64> = near.iter().map(|&p| pair_distance(&mut s, p)).collect();
    for t in 0..40 {
        let q = s.q;
        let frames = s.frames(&q);
        let rows: Vec<Candidate> = s.query(&q).iter().filter(|c| near.contains(&c.pair_index)).copied().collect();
        let r = nalgebra::DMatrix::from_fn(rows.len(), N, |k, j| rows[k].distance_rate_row(&frames)[(0, j)]);
        let rrt = &r * r.transpose() + nalgebra::DMatrix::identity(rows.len(), rows.len()) * 1e-6;
        let want = nalgebra::DVector::from_element(rows.len(), 0.1);
        let qd = r.transpose() * rrt.lu().solve(&want).expect("damped");
        let q_ref: [f64; N] = std::array::from_fn(|i| q[i] + qd[i] * DT_S);
        s.step(&q_ref).unwrap();
        assert!(!s.out.projected, "tick {t}: a separating reference was projected: {:?}", s.out.active.as_slice());
        assert_eq!(s.q, q_ref);
    }
    for (&p, d0) in near.iter().zip(&start) {
        let d = pair_distance(&mut s, p);
        assert!(d > d0 + 0.01, "pair {p} separated: {d0} -> {d}");
    }
}

/// The current distance of pair `pair_index` (it must still be a candidate).
fn pair_distance(s: &mut Sim, pair_index: u16) -> f64 {
    let q = s.q;
    s.query(&q).iter().find(|c| c.pair_index == pair_index).expect("still a candidate").distance_m
}

// ---------------------------------------------------------------------------------------------------------------
// The bypass and the approach bound
// ---------------------------------------------------------------------------------------------------------------

#[test]
fn an_unconstrained_reference_passes_unchanged_through_the_bypass() {
    let config = ProjectionConfig::default();
    let mut s = sim(&config, forward_both());
    let mut rng = Rng::new(7);
    let base = forward_both();
    let mut checked = 0;
    for _ in 0..200 {
        let q: [f64; N] = std::array::from_fn(|i| base[i] + rng.range(-0.3, 0.3));
        s.q = q;
        s.qd1 = std::array::from_fn(|_| rng.range(-1.0, 1.0));
        s.qd2 = std::array::from_fn(|_| rng.range(-1.0, 1.0)); // the soft rows do not gate the bypass
        if s.worst_clearance().unwrap().0 < 0.05 {
            continue;
        }
        let q_ref: [f64; N] = std::array::from_fn(|i| q[i] + rng.range(-0.05, 0.05) * DT_S);
        s.step(&q_ref).unwrap();
        assert!(!s.out.projected);
        assert_eq!(s.out.q_cmd_rad, q_ref, "bit for bit");
        assert_eq!(s.out.solver.status, QpStatus::NotSolved);
        assert!(s.out.ruckig_restart.is_none() && s.out.active.as_slice().is_empty());
        checked += 1;
    }
    assert!(checked > 150, "{checked}");
    assert_eq!(s.projector.counters().projected_ticks, 0);
}

#[test]
fn a_reach_down_to_grasp_slows_without_the_bound_stepping() {
    // The left gripper, pitched 60° down, reaches an object 1 cm above the table at 0.3 m/s: the TCP (the grasp
    // point between the fingers) ends at z = 0.01 and the fingers just outside their d_safe.
    let config = ProjectionConfig::default();
    let m = projection_sim::model();
    let cell = projection_sim::cell();
    let start = Vector3::new(0.35, 0.3, 0.25);
    let left = projection_sim::ik(&m, &cell.world_T_base[0], DOWN_SEED, &pitched_down(start, 60f64.to_radians()));
    let q0 = join(&left, &mirrored(&FORWARD));
    let mut s = sim(&config, q0);
    let hold = [s.frames(&q0)[0].world_T_tcp, s.frames(&q0)[1].world_T_tcp];
    let (z_end, v_max, a_ref) = (0.01, 0.3, 2.0);
    // A trapezoidal reference along −z: accelerate at a_ref to v_max, cruise, brake to z_end.
    let (mut z_ref, mut v_ref) = (start.z, 0.0f64);
    let dt = DT_S;
    let mut bounds: HashMap<u16, f64> = HashMap::new();
    let mut worst_step = 0.0f64;
    let mut min_finger = f64::INFINITY;
    let mut entered = 0;
    println!("  t [s]   TCP z [m]  TCP speed [m/s]  finger d [m]  finger bound [m/s]  projected");
    for t in 0..500 {
        let remaining = z_ref - z_end;
        let v_brake = (2.0 * a_ref * remaining.max(0.0)).sqrt();
        v_ref = (v_ref + a_ref * dt).min(v_max).min(v_brake);
        z_ref = (z_ref - v_ref * dt).max(z_end);
        let frames = s.frames(&s.q);
        let goal = [Vector3::new(start.x, start.y, z_ref), hold[1].translation.vector];
        let qd = resolved_rate(&frames, &[Vector3::new(0.0, 0.0, -v_ref), Vector3::zeros()], &hold, &goal);
        let q_ref: [f64; N] = std::array::from_fn(|i| s.q[i] + qd[i] * dt);
        s.step(&q_ref).unwrap();

        // The bound of every table pair of the left arm, tick to tick; a pair entering the zone starts from
        // v_pair (the bound is v_pair at d_infl), so entry is a step too if it is one.
        let q = s.q;
        let mut finger = (f64::INFINITY, f64::INFINITY);
        let cands: Vec<Candidate> = s.query(&q).to_vec();
        for c in cands.iter().filter(|c| c.pair.a.arm == ArmSide::Left && c.pair.b == PairTarget::Table) {
            let b = c.params.approach_bound_m_s(c.distance_m, dt);
            let prev = *bounds.entry(c.pair_index).or_insert_with(|| {
                entered += 1;
                c.params.v_pair_m_s
            });
            // Braking at the bound lowers it by a_sep·dt per tick plus the square root's curvature
            // (a_sep²·dt²/(2·bound), 4e-5 m/s at 0.3 m/s): allow 10 % of a_sep·dt for that, nothing like a step.
            let step = (b - prev).abs();
            let allowed = 1.1 * c.params.a_sep_m_s2 * dt;
            assert!(step <= allowed, "tick {t}: {:?} bound stepped {prev} -> {b}", c.pair);
            worst_step = worst_step.max(step);
            bounds.insert(c.pair_index, b);
            if c.class == PairClass::FingerTable && c.distance_m < finger.0 {
                finger = (c.distance_m, b);
            }
        }
        min_finger = min_finger.min(finger.0);
        let f = s.frames(&q)[0];
        let speed = (f.point_jacobian(LinkId::Link6, &f.world_T_tcp.translation.vector.into())
            * nalgebra::SVector::<f64, 6>::from_column_slice(&s.out.qd_cmd_rad_s[..6]))
        .norm();
        if t % 10 == 0 {
            println!(
                "  {:5.3}   {:8.4}   {:8.4}         {:9.5}     {:9.5}          {}",
                t as f64 * dt,
                f.world_T_tcp.translation.z,
                speed,
                finger.0,
                finger.1,
                s.out.projected
            );
        }
    }
    let z = s.frames(&s.q)[0].world_T_tcp.translation.z;
    println!("  final TCP z {z:.5} m; worst bound step {worst_step:.5} m/s per tick (a_sep·dt = 0.005)");
    assert!(entered >= 2, "the finger pairs entered their zone during the reach");
    assert!((z - z_end).abs() < 1e-3, "the reach completed: TCP at z = {z}");
    let d_safe = CollisionConfig::default().finger_table.d_safe_m;
    assert!(min_finger >= d_safe - 1e-4, "the fingers kept d_safe: {min_finger}");
    assert_eq!(s.projector.counters().failures, 0);
}

// ---------------------------------------------------------------------------------------------------------------
// Failures, status, ranking, reasons
// ---------------------------------------------------------------------------------------------------------------

fn input<'a>(s: &Sim, frames: &'a [hvla_safety::kinematics::ArmFrames; 2], q_ref: [f64; N]) -> ProjectionInput<'a> {
    ProjectionInput {
        dt_s: DT_S,
        q_sent_prev_rad: s.q,
        qd_sent_prev_rad_s: s.qd1,
        qd_sent_prev2_rad_s: s.qd2,
        q_ref_rad: q_ref,
        q_min_rad: s.q_min,
        q_max_rad: s.q_max,
        frames,
        candidates: &[],
        protective_stop: false,
    }
}

#[test]
fn the_solver_status_is_checked_and_failures_are_named() {
    // An iteration cap of 1 cannot solve: the tick must fail, not use the iterate.
    let mut config = ProjectionConfig::default();
    config.solver.max_iter = 1;
    let mut s = sim(&config, forward_both());
    let mut q_ref = s.q;
    q_ref[0] += 0.05; // 10 rad/s on left J1: projected
    let q_prev = s.q;
    let e = s.step(&q_ref).unwrap_err();
    assert!(matches!(e, ProjectionFailure::Solver { status: QpStatus::MaxIterations, .. }), "{e:?}");
    assert!(e.to_string().contains("max_iter"), "{e}");
    assert_eq!(e.action(false), FailureAction::ProtectiveStop);
    assert_eq!(e.action(true), FailureAction::RepeatLastSentTarget);
    assert_eq!(s.out.q_cmd_rad, q_prev, "the fallback repeats the last sent target");
    assert_eq!(s.out.qd_cmd_rad_s, [0.0; N]);
    assert!(s.out.ruckig_restart.is_none());
    assert_eq!(s.projector.counters().failures, 1);

    // Unusable inputs are named before anything is solved.
    let s = sim(&ProjectionConfig::default(), forward_both());
    let mut p = Projector::new(&ProjectionConfig::default(), &s.collision, &s.scene).unwrap();
    let frames = s.frames(&s.q);
    let mut out = ProjectionOutput::default();
    let mut bad = s.q;
    bad[3] = f64::NAN;
    let e = p.project(&input(&s, &frames, bad), &mut out).unwrap_err();
    assert!(matches!(e, ProjectionFailure::InvalidInput { field: "q_ref_rad", index: 3, .. }), "{e:?}");
    let e = p.project(&ProjectionInput { dt_s: 0.0, ..input(&s, &frames, s.q) }, &mut out).unwrap_err();
    assert!(matches!(e, ProjectionFailure::InvalidInput { field: "dt_s", .. }), "{e:?}");
    let many = vec![Candidate::default(); s.scene.pair_count() + 1];
    let e = p.project(&ProjectionInput { candidates: &many, ..input(&s, &frames, s.q) }, &mut out).unwrap_err();
    assert!(matches!(e, ProjectionFailure::TooManyCandidates { .. }), "{e:?}");
    assert_eq!(p.counters().failures, 3);
}

/// A synthetic obstacle-class candidate on the left TCP with normal `n` at surface distance `d`.
fn tcp_candidate(
    s: &Sim,
    frames: &[hvla_safety::kinematics::ArmFrames; 2],
    k: u16,
    n: Vector3<f64>,
    d: f64,
) -> Candidate {
    let p = frames[0].world_T_tcp.translation.vector;
    Candidate {
        pair_index: k,
        pair: PairId { a: BodyRef { arm: ArmSide::Left, body: BodyId::Gripper }, b: PairTarget::Obstacle { index: k } },
        class: PairClass::Obstacle,
        params: *s.scene.class_params(PairClass::Obstacle),
        p_a_world: p.into(),
        p_b_world: (p - n * d).into(),
        link_a: LinkRef { arm: ArmSide::Left, link: LinkId::Link6 },
        link_b: None,
        normal_world: n,
        distance_m: d,
    }
}

#[test]
fn more_candidates_than_rows_are_ranked_swapped_in_or_refused() {
    // Two rows for up to six pairs: ranking by margin fills them; a left-out pair the solution violates is
    // swapped in and the tick re-solved once; if that still leaves one violated, the tick fails by name.
    let mut config = ProjectionConfig::default();
    config.max_collision_rows = 2;
    let mut s = sim(&config, forward_both());
    let frames = s.frames(&s.q);
    let mut rng = Rng::new(11);
    let (mut ok_after_swap, mut refused, mut ok_first) = (0, 0, 0);
    for _ in 0..150 {
        let count = 3 + rng.below(4);
        let d_safe = s.scene.class_params(PairClass::Obstacle).d_safe_m;
        let cands: Vec<Candidate> = (0..count)
            .map(|k| tcp_candidate(&s, &frames, k as u16, rng.unit_vector(), d_safe + rng.range(0.0, 0.01)))
            .collect();
        let q_ref: [f64; N] = std::array::from_fn(|i| s.q[i] + if i < 6 { rng.range(-1.0, 1.0) * DT_S } else { 0.0 });
        s.qd1 = std::array::from_fn(|i| (q_ref[i] - s.q[i]) / DT_S); // steady: the soft rows stay out of the way
        s.qd2 = s.qd1;
        let mut out = ProjectionOutput::default();
        let r = s.projector.project(&ProjectionInput { candidates: &cands, ..input(&s, &frames, q_ref) }, &mut out);
        if !out.projected {
            continue;
        }
        assert!(out.collision_rows_overflow && out.collision_rows_used == 2);
        match r {
            Ok(()) => {
                for c in &cands {
                    let rate = c.distance_rate_row(&frames);
                    let qd = nalgebra::SVector::<f64, 12>::from_column_slice(&out.qd_cmd_rad_s);
                    let approach = -(rate * qd)[0];
                    let bound = c.params.approach_bound_m_s(c.distance_m, DT_S);
                    assert!(approach <= bound + 1e-6, "{:?} approached at {approach} > {bound}", c.pair);
                }
                if out.solver.solves == 2 {
                    assert!(out.swapped_in >= 1);
                    ok_after_swap += 1;
                } else {
                    ok_first += 1;
                }
            }
            Err(ProjectionFailure::UncoveredCollision { approach_m_s, bound_m_s, .. }) => {
                assert_eq!(out.solver.solves, 2, "refused only after the one re-solve");
                assert!(approach_m_s > bound_m_s);
                refused += 1;
            }
            Err(e) => panic!("unexpected failure {e}"),
        }
    }
    println!("ok first solve {ok_first}, ok after a swap {ok_after_swap}, refused {refused}");
    assert!(ok_first > 0 && ok_after_swap > 0 && refused > 0);
    let c = s.projector.counters();
    assert_eq!(c.swap_resolves as usize, ok_after_swap + refused);
    assert_eq!(c.collision_rows_overflow_ticks, c.projected_ticks);
}

#[test]
fn the_rows_that_bind_are_named() {
    let config = ProjectionConfig::default();
    let mut s = sim(&config, forward_both());
    let frames = s.frames(&s.q);
    let mut out = ProjectionOutput::default();
    let q0 = s.q;
    let at = |qd: [f64; N]| std::array::from_fn::<f64, N, _>(|i| q0[i] + qd[i] * DT_S);

    // Velocity: the left J6 (on the TCP axis, so the TCP cap does not see it) already at v_hw, asked for 3 rad/s.
    let mut v = [0.0; N];
    v[5] = 1.8;
    let mut ask = v;
    ask[5] = 3.0;
    let inp = ProjectionInput { qd_sent_prev_rad_s: v, qd_sent_prev2_rad_s: v, ..input(&s, &frames, at(ask)) };
    s.projector.project(&inp, &mut out).unwrap();
    assert_eq!(out.active.as_slice(), &[RowReason::Velocity { joint: 5, side: Side::Upper }]);
    assert!((out.qd_cmd_rad_s[5] - 1.8).abs() < 1e-9);
    assert!(out.active.as_slice()[0].to_string().contains("left J6"));

    // The TCP cap: the left shoulder (J2) swung at 1.5 rad/s moves the TCP far faster than 0.5/√3 per axis.
    let mut ask = [0.0; N];
    ask[1] = 1.5;
    let inp = ProjectionInput { qd_sent_prev_rad_s: ask, qd_sent_prev2_rad_s: ask, ..input(&s, &frames, at(ask)) };
    s.projector.project(&inp, &mut out).unwrap();
    assert!(
        out.active.as_slice().iter().any(|r| matches!(r, RowReason::TcpSpeed { arm: ArmSide::Left, .. })),
        "{:?}",
        out.active.as_slice()
    );
    let j = frames[0].tcp_jacobian();
    let qd6 = nalgebra::SVector::<f64, 6>::from_column_slice(&out.qd_cmd_rad_s[..6]);
    let v_tcp = (j * qd6).fixed_rows::<3>(0).into_owned();
    assert!(v_tcp.amax() <= 0.5 / 3f64.sqrt() + 1e-6, "{v_tcp:?}");

    // A joint limit the joint brakes into: J6 1 mm before its margin band at 0.5 rad/s. Braking there needs more
    // than 1.2·a_max, so the acceleration (and jerk) slack is used and the tick is counted as relaxed.
    let mut s2 = sim(&config, forward_both());
    s2.q[5] = s2.q_max[5] - 0.05 - 0.001;
    let frames2 = s2.frames(&s2.q);
    let mut v = [0.0; N];
    v[5] = 0.5;
    let inp = ProjectionInput {
        qd_sent_prev_rad_s: v,
        qd_sent_prev2_rad_s: v,
        ..input(&s2, &frames2, std::array::from_fn(|i| s2.q[i] + v[i] * DT_S))
    };
    s2.projector.project(&inp, &mut out).unwrap();
    assert!(out.active.as_slice().contains(&RowReason::JointLimit { joint: 5, side: Side::Upper }));
    assert!((out.qd_cmd_rad_s[5] - (2.0 * 4.0 * 0.001f64).sqrt()).abs() < 1e-9);
    assert!(out.accel_relaxed && out.jerk_relaxed && out.slack_accel_rad_s > 0.3);
    assert_eq!((s2.projector.counters().accel_relaxed_ticks, s2.projector.counters().jerk_relaxed_ticks), (1, 1));

    // The jerk rows: a steady 1 rad/s asked to stop at once is held to 1.2·j·dt² per tick, and during a
    // protective stop to 1.2·stop_jerk·dt².
    // (The right J6, asked beyond v_hw, makes the tick a projected one: the soft rows do not gate the bypass.)
    for (stop, j) in [(false, 50.0), (true, 100.0)] {
        let mut v = [0.0; N];
        v[5] = 1.0;
        v[11] = 1.8;
        let mut ask = [0.0; N];
        ask[11] = 3.0;
        let inp = ProjectionInput {
            qd_sent_prev_rad_s: v,
            qd_sent_prev2_rad_s: v,
            protective_stop: stop,
            ..input(&s, &frames, at(ask))
        };
        s.projector.project(&inp, &mut out).unwrap();
        assert!((out.qd_cmd_rad_s[5] - (1.0 - 1.2 * j * DT_S * DT_S)).abs() < 1e-8, "{}", out.qd_cmd_rad_s[5]);
        assert_eq!(
            out.active.as_slice(),
            &[RowReason::Velocity { joint: 11, side: Side::Upper }, RowReason::Jerk { joint: 5, side: Side::Lower }]
        );
        assert!(!out.jerk_relaxed);
        let restart = out.ruckig_restart.unwrap();
        let a = (out.qd_cmd_rad_s[5] - 1.0) / DT_S;
        assert!(
            (restart.qdd_rad_s2[5] - a).abs() < 1e-9
                && (restart.qd_rad_s[5] - (out.qd_cmd_rad_s[5] + a * DT_S / 2.0)).abs() < 1e-12
        );
    }

    // A collision row: the arms pressed together name the arm–arm pair that holds them.
    let q0 = forward_both();
    let mut s3 = sim(&config, q0);
    let across = [-1.2, 1.2, -1.0, 0.0, 0.3, 0.0];
    let goal = join(&across, &mirrored(&across));
    let mut rg = RefGen::new(q0);
    let mut named = false;
    for _ in 0..300 {
        let q_ref = rg.next(&goal);
        s3.step(&q_ref).unwrap();
        rg.sync(&s3.out);
        named |=
            s3.out.active.as_slice().iter().any(|r| matches!(r, RowReason::Collision { class: PairClass::ArmArm, .. }));
    }
    assert!(named);
}

#[test]
fn the_measured_distance_check_trips_below_half_d_safe() {
    let mut s = sim(&ProjectionConfig::default(), [0.0; N]);
    let q = s.q;
    // The rest pose is clear.
    assert_eq!(check_measured_distances(s.query(&q)), Ok(()));
    let frames = s.frames(&q);
    let mut cands: Vec<Candidate> = (0..3).map(|k| tcp_candidate(&s, &frames, k, Vector3::z(), 0.05)).collect();
    assert_eq!(check_measured_distances(&cands), Ok(()));
    // d_safe (obstacle) = 0.02: 0.011 is inside d_safe but above half of it; 0.009 and 0.004 are below.
    cands[0].distance_m = 0.011;
    assert_eq!(check_measured_distances(&cands), Ok(()));
    cands[1].distance_m = 0.009;
    cands[2].distance_m = 0.004;
    let v = check_measured_distances(&cands).unwrap_err();
    assert_eq!((v.pair_index, v.distance_m, v.limit_m), (2, 0.004, 0.01), "the worst pair is named");
    assert!(v.to_string().contains("protective stop"), "{v}");
    cands[0].distance_m = f64::NAN;
    assert_eq!(check_measured_distances(&cands).unwrap_err().pair_index, 0, "NaN is not clear");
}
