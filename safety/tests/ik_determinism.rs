//! The same chunk gives bit-identical output (every f64 compared by its bits), on one preparer between other chunks, on a fresh one, and with clarabel on every iteration.
#![allow(non_snake_case)] // frame names: base_T_ee

mod common;
mod ik_support;

use common::{Rng, model};
use hvla_safety::ik::{ChunkIkInput, ChunkIkOutput, IkConfig, IkPreparer, IkRejection};
use hvla_safety::kinematics::ZeroVariant;
use ik_support::smooth_chunk;

/// Every number of a result as raw bits, in a fixed order, plus the integer fields.
fn bits(result: &Result<ChunkIkOutput, IkRejection>) -> Vec<u64> {
    let mut v = Vec::new();
    match result {
        Ok(out) => {
            v.push(u64::from(out.clarabel_solves));
            for arm in &out.arms {
                v.extend(arm.q_rad.iter().flatten().map(|x| x.to_bits()));
                v.extend(arm.residual_m.iter().chain(&arm.residual_rad).map(|x| x.to_bits()));
                let s = &arm.stats;
                v.extend(
                    [s.min_sigma_m_per_rad, s.max_residual_m, s.max_residual_rad, s.max_joint_step_rad]
                        .map(f64::to_bits),
                );
                v.extend(
                    [s.damped_iterations, s.solver_failures, s.bound_iterations, u32::from(s.near_singular)]
                        .map(u64::from),
                );
            }
        }
        Err(e) => match *e {
            IkRejection::Unreachable { arm, step, residual_m, residual_rad, .. } => {
                v.extend([1, arm.index() as u64, step as u64, residual_m.to_bits(), residual_rad.to_bits()])
            }
            IkRejection::BranchJump { arm, step, joint, jump_rad, .. } => {
                v.extend([2, arm.index() as u64, step as u64, joint as u64, jump_rad.to_bits()])
            }
            IkRejection::InvalidInput(_) => v.push(3),
        },
    }
    v
}

/// A mix: ordinary chunks, fast ones (many damped), ones pushed past J6's margin (bounds active, the
/// active-set path) and ones pushed far past it (rejected), so every code path takes part.
fn inputs() -> Vec<ChunkIkInput> {
    let m = model(ZeroVariant::Shifted2Deg);
    let models = [m.clone(), m];
    let mut rng = Rng::new(0x6465_7465_726d);
    (0..24)
        .map(|k| {
            let speed = if k % 2 == 0 { 0.5 } else { 1.2 };
            let mut arms =
                [smooth_chunk(&mut rng, &models[0], speed, 0.05), smooth_chunk(&mut rng, &models[1], speed, 0.05)];
            // Every fourth: J6 pinned 4 mrad past its margin (accepted, bounds active); every sixth: 0.1 rad past
            // it (rejected as unreachable, after the earlier waypoints have been solved).
            let past = match k % 12 {
                1 | 5 | 9 => Some(0.004),
                3 | 7 => Some(0.1),
                _ => None,
            };
            if let Some(past) = past {
                let hi = models[1].limits().upper_rad[5] - 0.05;
                arms[1].seed_rad[5] = hi;
                for (j, (q, pose)) in arms[1].q_rad.iter_mut().zip(arms[1].base_T_ee.iter_mut()).enumerate() {
                    q[5] = hi + past * (j as f64 / 8.0).min(1.0);
                    *pose = models[1].base_T_ee(q);
                }
            }
            ik_support::input(&models, &arms)
        })
        .collect()
}

fn preparer(config: IkConfig) -> IkPreparer {
    let m = model(ZeroVariant::Shifted2Deg);
    IkPreparer::new(config, [m.clone(), m]).expect("valid config")
}

fn check_bit_identical(config: IkConfig, inputs: &[ChunkIkInput]) -> (usize, usize) {
    let mut a = preparer(config.clone());
    let first: Vec<_> = inputs.iter().map(|i| bits(&a.prepare(i))).collect();
    // Again on the same preparer, in reverse order (so each chunk follows a different one than before).
    for (k, input) in inputs.iter().enumerate().rev() {
        assert_eq!(bits(&a.prepare(input)), first[k], "chunk {k} differs on the second pass");
    }
    // And on a fresh preparer.
    let mut b = preparer(config);
    for (k, input) in inputs.iter().enumerate() {
        assert_eq!(bits(&b.prepare(input)), first[k], "chunk {k} differs on a fresh preparer");
    }
    let c = a.counters();
    (c.prepared as usize / 2, (c.ik_unreachable + c.ik_branch_jump) as usize / 2)
}

#[test]
fn the_same_input_gives_bit_identical_output() {
    let inputs = inputs();
    let (prepared, rejected) = check_bit_identical(IkConfig::default(), &inputs);
    println!("default: {prepared} prepared, {rejected} rejected, each bit-identical three times");
    assert!(prepared > 0 && rejected > 0, "both outcomes must be covered: {prepared} / {rejected}");
}

#[test]
fn clarabel_on_every_iteration_is_bit_identical_too() {
    // clarabel restarts from its default point each solve, so its answers depend only on the data given.
    let inputs: Vec<_> = inputs().into_iter().take(6).collect();
    let (prepared, rejected) = check_bit_identical(IkConfig { always_clarabel: true, ..IkConfig::default() }, &inputs);
    println!("always_clarabel: {prepared} prepared, {rejected} rejected, each bit-identical three times");
}
