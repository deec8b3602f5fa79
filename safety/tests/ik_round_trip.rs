//! FK → IK round trips on random smooth reachable chunks (success rate printed and asserted ≥ 99 %), the invariants of every accepted chunk, and the closed-form/active-set step against clarabel on every iteration.
#![allow(non_snake_case)] // frame names: base_T_ee

mod common;
mod ik_support;

use common::{Rng, model};
use hvla_safety::ik::{ChunkIkInput, ChunkIkOutput, IkConfig, IkPreparer};
use hvla_safety::kinematics::{ArmModel, JOINT_COUNT, ZeroVariant};
use ik_support::smooth_chunk;

/// The success criterion of the issue: every waypoint within 1 mm / 0.01 rad of its target.
const OK_M: f64 = 1e-3;
const OK_RAD: f64 = 0.01;

/// Checks what every accepted chunk must satisfy and returns whether it also meets the round-trip accuracy.
fn check_accepted(models: &[ArmModel; 2], config: &IkConfig, input: &ChunkIkInput, out: &ChunkIkOutput) -> bool {
    let jump_limit = config.branch_jump_limit_rad(input.action_hz);
    let mut accurate = true;
    for a in 0..2 {
        let arm = &out.arms[a];
        let l = &input.hard_limits[a];
        let mut previous = input.q_seed_rad[a];
        for j in 0..arm.q_rad.len() {
            let q = &arm.q_rad[j];
            // The reported residuals are the real ones.
            let fk = models[a].base_T_ee(q);
            let target = &input.base_T_ee[a][j];
            let residual_m = (fk.translation.vector - target.translation.vector).norm();
            let residual_rad = fk.rotation.angle_to(&target.rotation);
            assert!((residual_m - arm.residual_m[j]).abs() < 1e-12, "{residual_m} vs {}", arm.residual_m[j]);
            assert!((residual_rad - arm.residual_rad[j]).abs() < 1e-7, "{residual_rad} vs {}", arm.residual_rad[j]);
            // Accepted means within the rejection limits, within the widened box and without a jump.
            assert!(arm.residual_m[j] <= config.residual_limit_m && arm.residual_rad[j] <= config.residual_limit_rad);
            for i in 0..JOINT_COUNT {
                let lo = (l.lower_rad[i] + config.joint_margin_rad).min(previous[i]);
                let hi = (l.upper_rad[i] - config.joint_margin_rad).max(previous[i]);
                assert!(q[i] >= lo && q[i] <= hi, "step {} joint {i}: {} outside [{lo}, {hi}]", j + 1, q[i]);
                assert!((q[i] - previous[i]).abs() <= jump_limit);
            }
            accurate &= arm.residual_m[j] <= OK_M && arm.residual_rad[j] <= OK_RAD;
            previous = *q;
        }
    }
    accurate
}

struct Tally {
    chunks: usize,
    accurate: usize,
    rejected: usize,
    worst_m: f64,
    worst_rad: f64,
    near_singular: usize,
}

fn round_trips(variant: ZeroVariant, seed: u64, chunks: usize, max_speed_rad_s: f64) -> Tally {
    let m = model(variant);
    let models = [m.clone(), m];
    let config = IkConfig::default();
    let mut p = IkPreparer::new(config.clone(), models.clone()).expect("defaults are valid");
    let mut rng = Rng::new(seed);
    let mut t = Tally { chunks, accurate: 0, rejected: 0, worst_m: 0.0, worst_rad: 0.0, near_singular: 0 };
    for _ in 0..chunks {
        let arms = [
            smooth_chunk(&mut rng, &models[0], max_speed_rad_s, 0.05),
            smooth_chunk(&mut rng, &models[1], max_speed_rad_s, 0.05),
        ];
        let input = ik_support::input(&models, &arms);
        match p.prepare(&input) {
            Ok(out) => {
                t.accurate += usize::from(check_accepted(&models, &config, &input, &out));
                t.near_singular += usize::from(out.near_singular());
                for arm in &out.arms {
                    t.worst_m = t.worst_m.max(arm.stats.max_residual_m);
                    t.worst_rad = t.worst_rad.max(arm.stats.max_residual_rad);
                }
            }
            Err(_) => t.rejected += 1,
        }
    }
    // The counter also counts rejected chunks that were damped before their rejection.
    let counted = p.counters().near_singular_chunks as usize;
    assert!(counted >= t.near_singular && counted <= t.near_singular + t.rejected, "{counted}");
    t
}

fn report(label: &str, t: &Tally) -> f64 {
    let rate = t.accurate as f64 / t.chunks as f64;
    println!(
        "{label}: {}/{} two-arm chunks within {OK_M} m / {OK_RAD} rad ({:.2} %), {} rejected; worst accepted \
         residual {:.2e} m / {:.2e} rad; {} of the accepted chunks damped near a singularity",
        t.accurate,
        t.chunks,
        100.0 * rate,
        t.rejected,
        t.worst_m,
        t.worst_rad,
        t.near_singular
    );
    rate
}

#[test]
fn fk_ik_round_trips_succeed_in_at_least_99_percent() {
    // Joint speeds up to 0.5 rad/s (a third of v_max), seeds uniform over the joint box: about 60 % of such
    // configurations have σ_min below σ_0 = 0.02 m/rad, so most chunks are damped somewhere.
    let mut total = (0, 0);
    for (variant, seed) in [(ZeroVariant::Shifted2Deg, 0x726f_756e_6431), (ZeroVariant::UrdfOriginal, 0x726f_756e_6432)]
    {
        let t = round_trips(variant, seed, 250, 0.5);
        report(&format!("round trips, {variant:?}, <= 0.5 rad/s"), &t);
        total = (total.0 + t.accurate, total.1 + t.chunks);
    }
    let rate = total.0 as f64 / total.1 as f64;
    println!("round trips, both variants: {:.2} % of {} chunks", 100.0 * rate, total.1);
    assert!(rate >= 0.99, "success rate {rate}");
}

#[test]
fn faster_chunks_are_still_mostly_followed_and_never_accepted_off_target() {
    // Up to 1.0 rad/s: chunks that sweep through near-singular regions this fast are where the SPEC's damping
    // leaves the IK behind; they must then be rejected (counted here), never accepted with a large residual
    // (`check_accepted` asserts the limits on every accepted one). The rate is a characterization, guarded
    // loosely against regressions.
    let t = round_trips(ZeroVariant::Shifted2Deg, 0x6661_7374, 200, 1.0);
    let rate = report("round trips, Shifted2Deg, <= 1.0 rad/s", &t);
    assert!(rate >= 0.9, "success rate {rate}");
}

#[test]
fn clarabel_on_every_iteration_gives_the_same_waypoints() {
    // The closed-form and KKT-certified steps are the QP's exact minimizers; clarabel's are within its
    // tolerances of them (~1e-5 rad along the Hessian's weakest directions). Where damping makes a direction
    // converge slowly that difference persists to the last iteration, so the waypoints agree to ~1e-4 rad in
    // the joints but to ~1e-5 rad / ~1e-7 m in what matters, the TCP residual; the decisions are the same.
    let m = model(ZeroVariant::Shifted2Deg);
    let models = [m.clone(), m];
    let mut fast = IkPreparer::new(IkConfig::default(), models.clone()).expect("valid");
    let mut slow =
        IkPreparer::new(IkConfig { always_clarabel: true, ..IkConfig::default() }, models.clone()).expect("valid");
    let mut rng = Rng::new(0x636c_6172);
    let mut clarabel_solves = 0;
    let (mut worst_q, mut worst_res, mut worst_res_rad) = (0.0f64, 0.0f64, 0.0f64);
    for k in 0..12 {
        let mut arms = [smooth_chunk(&mut rng, &models[0], 0.5, 0.05), smooth_chunk(&mut rng, &models[1], 0.5, 0.05)];
        if k % 3 == 0 {
            // Push J6 3 mrad past the margin so bounds bind.
            let hi = models[0].limits().upper_rad[5] - 0.05;
            arms[0].seed_rad[5] = hi;
            for (q, pose) in arms[0].q_rad.iter_mut().zip(arms[0].base_T_ee.iter_mut()) {
                q[5] = hi + 0.003;
                *pose = models[0].base_T_ee(q);
            }
        }
        let input = ik_support::input(&models, &arms);
        let (a, b) = (fast.prepare(&input), slow.prepare(&input));
        match (a, b) {
            (Ok(a), Ok(b)) => {
                clarabel_solves += b.clarabel_solves;
                for (x, y) in a.arms.iter().zip(&b.arms) {
                    for j in 0..x.q_rad.len() {
                        for i in 0..JOINT_COUNT {
                            worst_q = worst_q.max((x.q_rad[j][i] - y.q_rad[j][i]).abs());
                        }
                        worst_res = worst_res.max((x.residual_m[j] - y.residual_m[j]).abs());
                        worst_res_rad = worst_res_rad.max((x.residual_rad[j] - y.residual_rad[j]).abs());
                    }
                }
            }
            (Err(a), Err(b)) => assert_eq!((a.reason(), a.arm(), a.step()), (b.reason(), b.arm(), b.step())),
            (a, b) => panic!("chunk {k}: different decisions {a:?} vs {b:?}"),
        }
    }
    println!(
        "always_clarabel vs default: joints differ by <= {worst_q:.2e} rad, residuals by <= {worst_res:.2e} m / {worst_res_rad:.2e} rad"
    );
    assert!(worst_q < 1e-3 && worst_res < 1e-5 && worst_res_rad < 1e-4);
    assert_eq!(clarabel_solves, 12 * 2 * 16 * IkConfig::default().iterations);
}
