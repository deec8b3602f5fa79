//! The action space end to end: frames, Euler ranges, deltas ↔ targets (property tests), normalization round trips, and pose targets in the base frame.

#![allow(non_snake_case)] // frame names: cam_T_base, base_T_ee

mod common;

use std::f64::consts::{FRAC_PI_2, PI};

use hvla_policy::action::{
    DeltaWrap, arm_u_from_base, deltas_from_trajectory, euler_from_rotation_rad, integrate_delta_slice,
    integrate_deltas, pose_from_arm_u, replicate, rotation_from_euler_rad, wrap_angle_rad,
};
use hvla_policy::chunk::{ActionSpace, RawChunk};
use hvla_policy::contract::ModelContract;
use hvla_policy::normalize::NormStats;
use hvla_policy::prepare::{ChunkInvalid, ChunkTargets, ValidationLimits, chunk_targets, validate_chunk};
use hvla_policy::{Arm, CHUNK_STEPS, DualVector, GRIPPER_INDICES};
use proptest::prelude::*;

fn angle() -> impl Strategy<Value = f64> {
    // (−π, π]: the canonical range of roll and yaw.
    (-PI + 1e-12)..=PI
}

fn arm_u() -> impl Strategy<Value = [f64; 7]> {
    (prop::array::uniform3(-1.0f64..1.0), angle(), -FRAC_PI_2..=FRAC_PI_2, angle(), prop::bool::ANY)
        .prop_map(|(p, r, pi, y, g)| [p[0], p[1], p[2], r, pi, y, if g { 1.0 } else { 0.0 }])
}

fn dual_u() -> impl Strategy<Value = DualVector> {
    (arm_u(), arm_u()).prop_map(|(l, r)| hvla_policy::action::dual(&l, &r))
}

proptest! {
    /// Deltas of a trajectory integrated from its first state give back every state: positions
    /// and the gripper exactly (to rounding), angles modulo 2π, both with and without wrapping.
    #[test]
    fn delta_then_integrate_round_trips(traj in prop::collection::vec(dual_u(), 2..40), wrap in prop::bool::ANY) {
        let wrap = DeltaWrap::from_flag(wrap);
        let deltas = deltas_from_trajectory(&traj, wrap);
        prop_assert_eq!(deltas.len(), traj.len() - 1);
        let back = integrate_delta_slice(&traj[0], &deltas);
        for (k, (got, want)) in back.iter().zip(traj[1..].iter()).enumerate() {
            for arm in 0..2 {
                let b = arm * 7;
                for i in 0..3 {
                    prop_assert!((got[b + i] - want[b + i]).abs() < 1e-9, "frame {} pos {}", k + 1, i);
                }
                for i in 3..6 {
                    prop_assert!(wrap_angle_rad(got[b + i] - want[b + i]).abs() < 1e-9, "frame {} angle {}", k + 1, i);
                }
                prop_assert_eq!(got[b + 6], want[b + 6], "gripper is copied, never summed");
            }
            if wrap == DeltaWrap::Wrapped {
                for arm in 0..2 {
                    for i in 3..6 {
                        let d = deltas[k][arm * 7 + i];
                        prop_assert!(d > -PI && d <= PI, "wrapped delta {} out of (−π, π]", d);
                    }
                }
            }
        }
    }

    /// The fixed-size chunk integration agrees with the slice version and names the same rotations.
    #[test]
    fn chunk_integration_matches_rotations(traj in prop::collection::vec(dual_u(), CHUNK_STEPS + 1)) {
        let deltas = deltas_from_trajectory(&traj, DeltaWrap::Wrapped);
        let mut fixed = [[0.0; 14]; CHUNK_STEPS];
        fixed.copy_from_slice(&deltas);
        let targets = integrate_deltas(&traj[0], &fixed);
        for (j, t) in targets.iter().enumerate() {
            for arm in Arm::BOTH {
                let got = pose_from_arm_u(&hvla_policy::action::arm_part(t, arm));
                let want = pose_from_arm_u(&hvla_policy::action::arm_part(&traj[j + 1], arm));
                prop_assert!(got.rotation.angle_to(&want.rotation) < 1e-9);
                prop_assert!((got.translation.vector - want.translation.vector).norm() < 1e-9);
            }
        }
    }

    /// Euler angles away from gimbal lock round-trip exactly through the rotation matrix.
    #[test]
    fn euler_round_trip(r in angle(), p in -1.5f64..1.5, y in angle()) {
        let back = euler_from_rotation_rad(&rotation_from_euler_rad([r, p, y]));
        prop_assert!(wrap_angle_rad(back[0] - r).abs() < 1e-9);
        prop_assert!((back[1] - p).abs() < 1e-9);
        prop_assert!(wrap_angle_rad(back[2] - y).abs() < 1e-9);
        prop_assert!(back[0] > -PI && back[0] <= PI && back[2] > -PI && back[2] <= PI);
    }

    /// Normalize → un-normalize is the identity on masked values inside [q01, q99] and on binary
    /// grippers; normalized values stay in [−1, 1].
    #[test]
    fn normalization_round_trips(
        lo in prop::array::uniform14(-2.0f64..0.0),
        span in prop::array::uniform14(0.01f64..3.0),
        frac in prop::array::uniform14(0.0f64..=1.0),
        grippers in prop::array::uniform2(prop::bool::ANY),
    ) {
        let mut mask = [true; 14];
        let mut q99 = [0.0; 14];
        let mut x = [0.0; 14];
        for i in 0..14 {
            q99[i] = lo[i] + span[i];
            x[i] = lo[i] + frac[i] * span[i];
        }
        for (k, &g) in GRIPPER_INDICES.iter().enumerate() {
            mask[g] = false;
            x[g] = if grippers[k] { 1.0 } else { 0.0 };
        }
        let stats = NormStats { q01: lo, q99, mask, min: None, max: None };
        prop_assert!(stats.validate(&GRIPPER_INDICES).is_ok());
        let n = stats.normalize(&x);
        prop_assert!(n.iter().all(|v| (-1.0..=1.0).contains(v)));
        let back = stats.unnormalize(&n, &GRIPPER_INDICES, 0.5);
        for i in 0..14 {
            // The 1e-8 in CogACT's denominator shifts values by at most ~1e-8 of the span.
            prop_assert!((back[i] - x[i]).abs() <= 1e-7 * span[i].max(1.0), "dim {} {} vs {}", i, back[i], x[i]);
        }
        for g in GRIPPER_INDICES {
            prop_assert_eq!(back[g], x[g]);
        }
    }

    /// A base-frame pose through the camera frame (u) and back through `cam_T_base⁻¹`.
    #[test]
    fn base_to_camera_and_back(u in arm_u()) {
        let cam_T_base = common::extrinsics().cam_T_base(Arm::Right);
        let base_T_ee = cam_T_base.inverse() * pose_from_arm_u(&u);
        let again = arm_u_from_base(&cam_T_base, &base_T_ee, u[6]);
        let a = pose_from_arm_u(&again);
        let b = pose_from_arm_u(&u);
        prop_assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
        prop_assert!((a.translation.vector - b.translation.vector).norm() < 1e-9);
    }
}

/// The example contract's action statistics also round-trip a real-looking delta.
#[test]
fn contract_action_stats_round_trip() {
    let contract = ModelContract::from_json_str(include_str!("fixtures/model_contract.json")).expect("fixture parses");
    let stats = &contract.normalization.action;
    let x = replicate(&[0.01, -0.005, 0.0, 0.02, -0.01, 0.0, 1.0]);
    let back = stats.unnormalize(&stats.normalize(&x), &contract.gripper.indices, contract.gripper.threshold);
    for i in 0..14 {
        // CogACT's 1e-8 in the denominator: ~1e-8 relative to the span.
        assert!((back[i] - x[i]).abs() < 1e-7, "dim {i}");
    }
}

fn raw(obs_id: u64, rows: Vec<Vec<f64>>) -> RawChunk {
    RawChunk { obs_id, action_space: ActionSpace::CamDelta, action_hz: 30.0, actions: rows, key_action: None }
}

/// Known deltas → known base-frame targets: with the camera looking straight down, +x in the
/// camera is +x in the world and in both bases, +y in the camera is −y in the world.
#[test]
fn pose_targets_land_in_the_base_frame() {
    let e = common::extrinsics();
    let obs = common::observation(5, 1_000, common::state_cam());
    let mut rows = common::still_rows();
    for (j, row) in rows.iter_mut().enumerate() {
        row[0] = 0.01; // left arm, camera +x
        row[8] = 0.005; // right arm, camera +y
        row[6] = if j < 8 { 1.0 } else { 0.2 }; // re-thresholded to 0
    }
    let v = validate_chunk(&raw(5, rows), &obs, &ValidationLimits::new(30.0)).expect("valid chunk");
    assert!(!v.near_gimbal);
    let yaw = obs.state_cam[5];
    assert!((yaw - (-PI + 0.3)).abs() < 1e-12 && obs.state_cam[4].abs() < 1e-12, "{:?}", obs.state_cam);
    let ChunkTargets::BasePoses(t) = chunk_targets(&v.chunk, &e.cam_T_base_both()) else {
        panic!("cam_delta gives pose targets")
    };
    let (l0, r0) = common::base_poses();
    for j in 0..CHUNK_STEPS {
        let n = (j + 1) as f64;
        let dl = t.base_T_ee[0][j].translation.vector - l0.translation.vector;
        let dr = t.base_T_ee[1][j].translation.vector - r0.translation.vector;
        assert!((dl - nalgebra::Vector3::new(0.01 * n, 0.0, 0.0)).norm() < 1e-12, "left step {j}: {dl:?}");
        assert!((dr - nalgebra::Vector3::new(0.0, -0.005 * n, 0.0)).norm() < 1e-12, "right step {j}: {dr:?}");
        assert!(t.base_T_ee[0][j].rotation.angle_to(&l0.rotation) < 1e-12);
        assert_eq!(t.gripper[0][j], if j < 8 { 1.0 } else { 0.0 });
        assert_eq!(t.gripper[1][j], 1.0);
    }
    assert_eq!(v.chunk.step_due_ns(0), 1_000);
    assert_eq!(v.chunk.step_due_ns(16), 1_000 + 533_333_333);
}

/// Yaw across ±π with wrapped deltas is a small step, not a rejection; a real big step is rejected.
#[test]
fn step_limits_and_wrap_at_pi() {
    let mut state = common::state_cam();
    state[5] = PI - 0.01; // left yaw just below +π
    let obs = common::observation(1, 0, state);
    let limits = ValidationLimits::new(30.0);
    let mut rows = common::still_rows();
    rows[0][5] = 0.05; // crosses +π
    assert!(validate_chunk(&raw(1, rows.clone()), &obs, &limits).is_ok());

    rows[3][1] = 0.031;
    let err = validate_chunk(&raw(1, rows.clone()), &obs, &limits).unwrap_err();
    assert!(matches!(err, ChunkInvalid::PositionStep { arm: Arm::Left, step: 4, .. }), "{err}");

    let mut rows = common::still_rows();
    rows[2][10] = 0.11; // right arm pitch: a 0.11 rad geodesic step
    let err = validate_chunk(&raw(1, rows), &obs, &limits).unwrap_err();
    assert!(matches!(err, ChunkInvalid::RotationStep { arm: Arm::Right, step: 3, .. }), "{err}");
    assert!(err.to_string().contains("max_step_rot_rad"));
}

#[test]
fn near_gimbal_anchors_are_flagged() {
    let mut state = common::state_cam();
    state[4] = FRAC_PI_2 - 0.05;
    let obs = common::observation(1, 0, state);
    let v = validate_chunk(&raw(1, common::still_rows()), &obs, &ValidationLimits::new(30.0)).expect("valid");
    assert!(v.near_gimbal);
}
