//! Property: whatever the chunk, the IK either accepts it with every waypoint inside the residual limits, the widened joint box and the jump bound, or rejects it with numbers that justify the named reason.
#![allow(non_snake_case)] // frame names: base_T_ee

mod common;
mod ik_support;

use common::{Rng, model};
use hvla_safety::ik::{CHUNK_STEPS, IkConfig, IkPreparer, IkRejection};
use hvla_safety::kinematics::{JOINT_COUNT, ZeroVariant};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn accepted_chunks_meet_every_limit_and_rejections_carry_their_evidence(
        rng_seed in any::<u64>(),
        speed in 0.05f64..2.0,
        // Cartesian noise on every target: from none (exactly reachable) to several times the limits.
        noise_m in prop_oneof![Just(0.0), 0.0f64..0.01],
        noise_rad in prop_oneof![Just(0.0), 0.0f64..0.06],
    ) {
        let m = model(ZeroVariant::Shifted2Deg);
        let models = [m.clone(), m];
        let config = IkConfig::default();
        let mut p = IkPreparer::new(config.clone(), models.clone()).expect("valid");
        let mut rng = Rng::new(rng_seed);
        let arms = [ik_support::smooth_chunk(&mut rng, &models[0], speed, 0.05), ik_support::smooth_chunk(&mut rng, &models[1], speed, 0.05)];
        let mut input = ik_support::input(&models, &arms);
        for pose in input.base_T_ee.iter_mut().flatten() {
            let noise = Isometry3::from_parts(
                Translation3::from(rng.unit_vector() * rng.range(0.0, noise_m)),
                UnitQuaternion::from_scaled_axis(rng.unit_vector() * rng.range(0.0, noise_rad)),
            );
            *pose = noise * *pose;
        }
        let jump_limit = config.branch_jump_limit_rad(input.action_hz);
        match p.prepare(&input) {
            Ok(out) => {
                for (a, arm) in out.arms.iter().enumerate() {
                    let l = &input.hard_limits[a];
                    let mut previous = input.q_seed_rad[a];
                    for j in 0..CHUNK_STEPS {
                        prop_assert!(arm.residual_m[j] <= config.residual_limit_m);
                        prop_assert!(arm.residual_rad[j] <= config.residual_limit_rad);
                        for i in 0..JOINT_COUNT {
                            let q = arm.q_rad[j][i];
                            prop_assert!(q.is_finite());
                            prop_assert!(q >= (l.lower_rad[i] + config.joint_margin_rad).min(previous[i]));
                            prop_assert!(q <= (l.upper_rad[i] - config.joint_margin_rad).max(previous[i]));
                            prop_assert!((q - previous[i]).abs() <= jump_limit);
                        }
                        previous = arm.q_rad[j];
                    }
                }
            }
            Err(IkRejection::Unreachable { step, residual_m, residual_rad, limit_m, limit_rad, .. }) => {
                prop_assert!((1..=CHUNK_STEPS).contains(&step));
                prop_assert!(residual_m > limit_m || residual_rad > limit_rad);
            }
            Err(IkRejection::BranchJump { step, joint, jump_rad, limit_rad, .. }) => {
                prop_assert!((1..=CHUNK_STEPS).contains(&step) && joint < JOINT_COUNT);
                prop_assert!(jump_rad > limit_rad && limit_rad == jump_limit);
            }
            Err(e @ IkRejection::InvalidInput(_)) => prop_assert!(false, "valid input refused: {e}"),
        }
    }
}
