//! Constructed chunks the IK must refuse, each with its named reason (`ik_unreachable`, `ik_branch_jump`, `chunk_invalid`), step and numbers; and the boundary: a target just past the IK's margin is followed within tolerance and its residual reported.
#![allow(non_snake_case)] // frame names: base_T_ee

mod common;

use std::f64::consts::FRAC_PI_2;

use common::model;
use hvla_safety::ik::{CHUNK_STEPS, ChunkIkInput, IkConfig, IkInputError, IkPreparer, IkRejection};
use hvla_safety::kinematics::{ArmModel, ArmSide, JOINT_COUNT, ZeroVariant};
use nalgebra::{Isometry3, Matrix6, Translation3, Vector6};

const ACTION_HZ: f64 = 30.0;
/// A well-conditioned pose for the arm that is not under test: it holds still.
const HOLD_RAD: [f64; JOINT_COUNT] = [0.0, 1.0, -1.0, 0.0, 0.6, 0.0];

fn setup() -> (ArmModel, IkPreparer) {
    let m = model(ZeroVariant::Shifted2Deg);
    let p = IkPreparer::new(IkConfig::default(), [m.clone(), m.clone()]).expect("defaults are valid");
    (m, p)
}

/// `arm` follows `targets` from `seed`; the other arm holds `HOLD_RAD`.
fn input(m: &ArmModel, arm: ArmSide, seed: [f64; JOINT_COUNT], targets: [Isometry3<f64>; CHUNK_STEPS]) -> ChunkIkInput {
    let hold = [m.base_T_ee(&HOLD_RAD); CHUNK_STEPS];
    let mut base_T_ee = [hold, hold];
    let mut q_seed_rad = [HOLD_RAD, HOLD_RAD];
    base_T_ee[arm.index()] = targets;
    q_seed_rad[arm.index()] = seed;
    ChunkIkInput { base_T_ee, q_seed_rad, hard_limits: [*m.limits(); 2], action_hz: ACTION_HZ }
}

fn fk_path(m: &ArmModel, path: &[[f64; JOINT_COUNT]; CHUNK_STEPS]) -> [Isometry3<f64>; CHUNK_STEPS] {
    path.map(|q| m.base_T_ee(&q))
}

/// The largest Cartesian step of a chunk (step 1 from the seed's pose): the constructed chunks stay within the
/// policy's own validation limits (max_step_m = 0.03, max_step_rot_rad = 0.1), so only IK can catch them.
fn assert_valid_steps(m: &ArmModel, seed: &[f64; JOINT_COUNT], targets: &[Isometry3<f64>; CHUNK_STEPS]) {
    let mut previous = m.base_T_ee(seed);
    for (j, t) in targets.iter().enumerate() {
        let step_m = (t.translation.vector - previous.translation.vector).norm();
        let step_rad = t.rotation.angle_to(&previous.rotation);
        assert!(step_m <= 0.03 && step_rad <= 0.1, "step {} moves {step_m} m / {step_rad} rad", j + 1);
        previous = *t;
    }
}

fn weighted_sigma_min(m: &ArmModel, q: &[f64; JOINT_COUNT]) -> f64 {
    let w = Vector6::new(1.0, 1.0, 1.0, 0.1, 0.1, 0.1);
    (Matrix6::from_diagonal(&w) * m.frames(q, &Isometry3::identity()).tcp_jacobian()).singular_values().min()
}

#[test]
fn a_target_past_j6s_range_is_unreachable_not_clamped() {
    // The tool rolls 0.04 rad per step from q6 = 2.0; the IK's box ends at q_max − m = 2.0444 rad. Step 1
    // (q6 = 2.04) is inside; beyond, the other joints can hide the missing roll only briefly.
    let (m, mut p) = setup();
    let seed = [0.2, 1.2, -1.0, 0.3, 0.6, 2.0];
    let path = std::array::from_fn(|j| {
        let mut q = seed;
        q[5] += 0.04 * (j + 1) as f64;
        q
    });
    let targets = fk_path(&m, &path);
    assert_valid_steps(&m, &seed, &targets);
    let err = p.prepare(&input(&m, ArmSide::Left, seed, targets)).expect_err("J6 cannot roll past its limit");
    let IkRejection::Unreachable { arm, step, residual_m, residual_rad, limit_m, limit_rad } = err else {
        panic!("expected ik_unreachable, got {err:?}");
    };
    println!("J6 past its range: {err}");
    assert_eq!((err.reason(), arm), ("ik_unreachable", ArmSide::Left));
    assert!((2..=5).contains(&step), "step {step}");
    assert!(residual_rad > limit_rad && residual_m <= limit_m, "{err:?}");
    assert!(err.to_string().contains(&format!("left arm step {step}")));
}

#[test]
fn a_target_across_j6s_range_the_long_way_round_is_unreachable() {
    // From q6 = −2.0 to the pose of q6 = +2.0: 4 rad the long way inside the range, 2.28 rad the short way
    // through the stop. The IK must neither take the long way in one step nor stop at the limit and accept.
    let (m, mut p) = setup();
    let seed = [0.2, 1.2, -1.0, 0.3, 0.6, -2.0];
    let mut across = seed;
    across[5] = 2.0;
    let targets = [m.base_T_ee(&across); CHUNK_STEPS];
    let err = p.prepare(&input(&m, ArmSide::Right, seed, targets)).expect_err("no in-range path");
    println!("J6 across its range: {err}");
    assert!(matches!(err, IkRejection::Unreachable { arm: ArmSide::Right, step: 1, .. }), "{err:?}");
    assert_eq!(err.reason(), "ik_unreachable");
    assert_eq!((err.arm(), err.step()), (Some(ArmSide::Right), Some(1)));
}

#[test]
fn a_path_through_the_wrist_singularity_is_rejected_where_the_damped_ik_falls_behind() {
    // The tool tilts toward the J4 axis (q5: 0.3 → 0 over steps 1–8) and, past it, on in the perpendicular
    // plane (q4 = π/2, q6 = −π/2, q5 growing again). The Cartesian path is smooth (≤ 9 mm, 0.0375 rad per
    // step), but any exact joint path jumps q4 by π/2 at the singular pose; the damped IK cannot follow the
    // turn and its rotation residual passes 0.02 rad a step later.
    let (m, mut p) = setup();
    let seed = [0.0, 1.2, -1.0, 0.0, 0.3, 0.0];
    let path = std::array::from_fn(|j| {
        let s = (j + 1) as f64;
        let mut q = seed;
        if j < 8 {
            q[4] = 0.3 - 0.0375 * s;
        } else {
            q[3] = FRAC_PI_2;
            q[5] = -FRAC_PI_2;
            q[4] = 0.0375 * (s - 8.0);
        }
        q
    });
    // Not exactly 0: the URDF puts joint6's axis 88 µm beside joint4's, so at q5 = 0 they are parallel, not
    // collinear, and σ_min is about that lever.
    let sigma_at_singularity = weighted_sigma_min(&m, &path[7]);
    assert!(sigma_at_singularity < 2e-4, "step 8 is the singular pose: σ_min = {sigma_at_singularity}");
    let targets = fk_path(&m, &path);
    assert_valid_steps(&m, &seed, &targets);
    let err = p.prepare(&input(&m, ArmSide::Left, seed, targets)).expect_err("cannot follow through the singularity");
    println!("through the wrist singularity: {err}");
    let IkRejection::Unreachable { step, residual_rad, limit_rad, .. } = err else {
        panic!("expected ik_unreachable, got {err:?}");
    };
    assert!((9..=11).contains(&step) && residual_rad > limit_rad, "{err:?}");
    assert_eq!(p.counters().near_singular_chunks, 1, "the damping near the singularity is counted");
}

#[test]
fn a_fast_wrist_swing_near_the_singularity_is_a_branch_jump() {
    // q5 = 0.8 (σ_min ≈ 0.024 m/rad, just above σ_0, so undamped): q4 +0.1, q6 −0.1 rad per step moves the
    // TCP only 17 mm / 0.08 rad, a valid chunk, but the joints would have to move at 3 rad/s. The IK converges to
    // exactly that, and the jump check refuses it at step 1.
    let (m, mut p) = setup();
    let seed = [0.0, 1.2, -1.0, 0.0, 0.8, 0.0];
    assert!(weighted_sigma_min(&m, &seed) > 0.02, "undamped here");
    let path = std::array::from_fn(|j| {
        let s = (j + 1) as f64;
        let mut q = seed;
        q[3] += 0.1 * s;
        q[5] -= 0.1 * s;
        q
    });
    let targets = fk_path(&m, &path);
    assert_valid_steps(&m, &seed, &targets);
    let err = p.prepare(&input(&m, ArmSide::Left, seed, targets)).expect_err("3 rad/s is a branch jump");
    println!("fast wrist swing: {err}");
    let IkRejection::BranchJump { arm, step, joint, jump_rad, limit_rad } = err else {
        panic!("expected ik_branch_jump, got {err:?}");
    };
    assert_eq!((err.reason(), arm, step), ("ik_branch_jump", ArmSide::Left, 1));
    assert!(joint == 3 || joint == 5, "J4 or J6 jumps, got joint index {joint}");
    assert!((jump_rad - 0.1).abs() < 1e-6, "the IK found the exact solution: {jump_rad}");
    assert!((limit_rad - 1.5 * 1.5 / ACTION_HZ).abs() < 1e-15);
    assert_eq!(p.counters().ik_branch_jump, 1);
}

#[test]
fn a_target_out_of_reach_is_unreachable() {
    // The wrist centre's distance from the shoulder depends on q3 alone; at the q3 that maximizes it (inside the
    // IK's box) the arm is as long as it gets. A target 2.5 cm further out along shoulder → wrist, same
    // orientation, needs the wrist centre there too: out of reach, one valid-sized step away.
    let (m, mut p) = setup();
    let l = m.limits();
    let mut seed = [0.3, 1.0, -1.0, 0.0, 0.5, 0.0];
    let reach = |q: &[f64; JOINT_COUNT]| {
        let f = m.frames(q, &Isometry3::identity());
        f.joint_origin_world[4] - f.joint_origin_world[1]
    };
    let (mut best_q3, mut best) = (seed[2], 0.0);
    for k in 0..=2000 {
        let mut q = seed;
        q[2] = l.lower_rad[2] + 0.05 + (l.upper_rad[2] - l.lower_rad[2] - 0.1) * k as f64 / 2000.0;
        if reach(&q).norm() > best {
            (best_q3, best) = (q[2], reach(&q).norm());
        }
    }
    seed[2] = best_q3;
    let outward = reach(&seed).normalize();
    let start = m.base_T_ee(&seed);
    let targets = [Translation3::from(outward * 0.025) * start; CHUNK_STEPS];
    assert_valid_steps(&m, &seed, &targets);
    let err = p.prepare(&input(&m, ArmSide::Left, seed, targets)).expect_err("past the reach");
    println!("out of reach (arm length {best:.3} m, q3 = {best_q3:.3}): {err}");
    let IkRejection::Unreachable { step, residual_m, limit_m, .. } = err else {
        panic!("expected ik_unreachable, got {err:?}");
    };
    assert!(step == 1 && residual_m > limit_m, "{err:?}");

    // A single target 0.6 m further out: unreachable at once, with the miss in the numbers.
    let far = [Translation3::from(outward * 0.6) * start; CHUNK_STEPS];
    let err = p.prepare(&input(&m, ArmSide::Left, seed, far)).expect_err("far out of reach");
    assert!(matches!(err, IkRejection::Unreachable { step: 1, residual_m, .. } if residual_m > 0.1), "{err:?}");
    assert_eq!(p.counters().ik_unreachable, 2);
}

#[test]
fn a_target_just_past_the_margin_is_followed_within_tolerance_and_the_joints_stay_inside() {
    // 3 mrad past q_max − m on J5 and J6: the IK stops at the margin (a bound active in every iteration) and the
    // ~4 mrad miss is within the 0.02 rad residual limit, so the chunk is accepted with its residual reported.
    let (m, mut p) = setup();
    let hi = m.limits().upper_rad;
    let mut q = [0.1, 1.1, -1.1, 0.2, hi[4] - 0.05, hi[5] - 0.05];
    let seed = q;
    q[4] += 0.003;
    q[5] += 0.003;
    let out = p.prepare(&input(&m, ArmSide::Left, seed, [m.base_T_ee(&q); CHUNK_STEPS])).expect("within tolerance");
    let left = out.arm(ArmSide::Left);
    for (j, w) in left.q_rad.iter().enumerate() {
        for i in 0..JOINT_COUNT {
            assert!(w[i] <= hi[i] - 0.05, "step {} joint {i}: {} is past the margin", j + 1, w[i]);
        }
        assert!(left.residual_rad[j] > 1e-3 && left.residual_rad[j] <= 0.02, "residual {}", left.residual_rad[j]);
    }
    assert!(left.stats.bound_iterations > 0);
}

#[test]
fn invalid_inputs_are_named_as_chunk_invalid() {
    let (m, mut p) = setup();
    let good = input(&m, ArmSide::Left, HOLD_RAD, [m.base_T_ee(&HOLD_RAD); CHUNK_STEPS]);
    p.prepare(&good).expect("holding still is fine");

    let mut bad = good;
    bad.base_T_ee[1][6].translation.vector.y = f64::NAN;
    let err = p.prepare(&bad).expect_err("NaN target");
    assert_eq!(err, IkRejection::InvalidInput(IkInputError::NonFiniteTarget { arm: ArmSide::Right, step: 7 }));
    assert_eq!(err.reason(), "chunk_invalid");
    assert!(err.to_string().contains("right arm step 7"), "{err}");

    let mut bad = good;
    bad.q_seed_rad[0][2] = f64::INFINITY;
    let err = p.prepare(&bad).expect_err("infinite seed");
    assert_eq!(err, IkRejection::InvalidInput(IkInputError::NonFiniteSeed { arm: ArmSide::Left, joint: 2 }));

    let mut bad = good;
    bad.action_hz = 0.0;
    assert!(matches!(p.prepare(&bad), Err(IkRejection::InvalidInput(IkInputError::BadActionHz { .. }))));

    let mut bad = good;
    bad.hard_limits[1].upper_rad[4] = bad.hard_limits[1].lower_rad[4] + 0.05; // narrower than 2 margins
    let err = p.prepare(&bad).expect_err("no room inside the margin");
    assert!(matches!(err, IkRejection::InvalidInput(IkInputError::BadLimits { arm: ArmSide::Right, joint: 4, .. })));
    assert!(err.to_string().contains("joint5"), "{err}");

    let c = p.counters();
    assert_eq!((c.chunks, c.prepared, c.invalid_input), (5, 1, 4));
}
