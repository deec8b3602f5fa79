//! Random smooth chunks for the IK tests and the IK benchmark: a seed, then 16 steps of bounded joint-space motion, FK to poses.
#![allow(dead_code)]

use hvla_safety::ik::{CHUNK_STEPS, ChunkIkInput};
use hvla_safety::kinematics::{ArmModel, JOINT_COUNT};
use nalgebra::Isometry3;

use crate::common::Rng;

/// The SPEC's default contract rate, Hz.
pub const ACTION_HZ: f64 = 30.0;

/// One arm's ground truth: where it starts and the joint path whose FK gives the targets.
#[derive(Clone, Copy, Debug)]
pub struct SmoothChunk {
    /// The joint state at t_obs (the IK's seed), rad.
    pub seed_rad: [f64; JOINT_COUNT],
    /// The joint path of steps 1…16, rad.
    pub q_rad: [[f64; JOINT_COUNT]; CHUNK_STEPS],
    /// FK of `q_rad`: the IK's targets.
    pub base_T_ee: [Isometry3<f64>; CHUNK_STEPS],
}

/// A seed uniform in [q_min + margin, q_max − margin], then per joint a velocity uniform in ±max_speed that
/// drifts by at most 4 rad/s² (SPEC's a_max) per step, clamped to ±max_speed, reflected off the same box. The
/// path therefore stays inside the IK's own limits and every step is ≤ max_speed/action_hz per joint.
pub fn smooth_chunk(rng: &mut Rng, model: &ArmModel, max_speed_rad_s: f64, margin_rad: f64) -> SmoothChunk {
    let l = model.limits();
    let lo: [f64; JOINT_COUNT] = std::array::from_fn(|i| l.lower_rad[i] + margin_rad);
    let hi: [f64; JOINT_COUNT] = std::array::from_fn(|i| l.upper_rad[i] - margin_rad);
    let seed_rad: [f64; JOINT_COUNT] = std::array::from_fn(|i| rng.range(lo[i], hi[i]));
    let mut v: [f64; JOINT_COUNT] = std::array::from_fn(|_| rng.range(-max_speed_rad_s, max_speed_rad_s));
    let mut q = seed_rad;
    let mut q_rad = [[0.0; JOINT_COUNT]; CHUNK_STEPS];
    for step in q_rad.iter_mut() {
        for i in 0..JOINT_COUNT {
            v[i] = (v[i] + rng.range(-4.0, 4.0) / ACTION_HZ).clamp(-max_speed_rad_s, max_speed_rad_s);
            q[i] += v[i] / ACTION_HZ;
            if q[i] > hi[i] {
                q[i] = 2.0 * hi[i] - q[i];
                v[i] = -v[i];
            }
            if q[i] < lo[i] {
                q[i] = 2.0 * lo[i] - q[i];
                v[i] = -v[i];
            }
        }
        *step = q;
    }
    let base_T_ee = q_rad.map(|q| model.base_T_ee(&q));
    SmoothChunk { seed_rad, q_rad, base_T_ee }
}

/// The two-arm input for `[left, right]`, with each model's URDF limits as the hard limits.
pub fn input(models: &[ArmModel; 2], arms: &[SmoothChunk; 2]) -> ChunkIkInput {
    ChunkIkInput {
        base_T_ee: [arms[0].base_T_ee, arms[1].base_T_ee],
        q_seed_rad: [arms[0].seed_rad, arms[1].seed_rad],
        hard_limits: [*models[0].limits(), *models[1].limits()],
        action_hz: ACTION_HZ,
    }
}
