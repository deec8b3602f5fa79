//! `ArmTrajectory` on the control thread allocates nothing: `track`, `stop`, `reset` (and `plan`, `sample`, the
//! refused-input paths) over thousands of calls under a counting global allocator (its own test binary, so
//! no other test's allocations are counted; counts are per thread).

use hvla_daemon::trajectory::{ARM_JOINTS, ArmTrajectory, JointMotion, RuckigConfig, TrajectoryError};

mod counting_alloc;

use counting_alloc::{CountingAllocator, allocations_in};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const DT_S: f64 = 0.005;
const LOOKAHEAD_S: f64 = 0.02;

/// A smooth joint reference (no allocation: plain arithmetic and `sin`/`cos`).
fn reference(t_s: f64) -> ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) {
    let mut r = [0.0; ARM_JOINTS];
    let mut rd = [0.0; ARM_JOINTS];
    for j in 0..ARM_JOINTS {
        let w = 1.0 + 0.3 * j as f64;
        let amp = 0.6 - 0.05 * j as f64;
        r[j] = 0.2 * j as f64 - 0.5 + amp * (w * t_s).sin();
        rd[j] = amp * w * (w * t_s).cos();
    }
    (r, rd)
}

#[test]
fn track_stop_reset_allocate_nothing_over_thousands_of_calls() {
    // Start-up (may allocate): not counted.
    let mut arm = ArmTrajectory::new(&RuckigConfig::default(), DT_S).expect("the SPEC defaults are valid");
    let (r0, _) = reference(0.0);
    let enable = JointMotion { q_rad: r0, ..JointMotion::default() };

    let mut calls = 0_usize;
    let mut errors = 0_usize;
    let mut last = JointMotion::default();
    let count = allocations_in(|| {
        // Counted from the very first call after construction.
        arm.reset(&enable);
        for tick in 0..6000_usize {
            let t_s = tick as f64 * DT_S;
            let (r, rd) = reference(t_s + LOOKAHEAD_S);
            let result = match tick % 1000 {
                // A protective stop, then a restart from where it ended.
                600..=799 => arm.stop(),
                // Parking speed for a while.
                800..=899 => arm.track(&r, &rd, LOOKAHEAD_S, 0.3),
                _ => arm.track(&r, &rd, LOOKAHEAD_S, 1.5),
            };
            calls += 1;
            match result {
                Ok(s) => last = s,
                Err(_) => errors += 1,
            }
            // A projected tick every 7th: the restart state overwrites Ruckig's.
            if tick % 7 == 3 {
                let mut restart = *arm.state();
                for j in 0..ARM_JOINTS {
                    restart.q_rad[j] -= 1e-4;
                    restart.qd_rad_s[j] *= 0.98;
                    restart.qdd_rad_s2[j] = (restart.qdd_rad_s2[j] * 1.1).clamp(-4.8, 4.8);
                }
                arm.reset(&restart);
                calls += 1;
            }
            // Diagnostics the flight recorder may call.
            if tick % 97 == 0 {
                let d = arm.plan(&r, &rd, LOOKAHEAD_S, 1.5).expect("a plan");
                last = arm.sample(0.5 * d).expect("a plan to sample");
                let _ = arm.planned_duration_s();
                calls += 2;
            }
        }
        // The refused paths allocate nothing either.
        let good = arm.state().q_rad;
        let mut nan = good;
        nan[4] = f64::NAN;
        let refused = [
            arm.track(&nan, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5),
            arm.track(&good, &[0.0; ARM_JOINTS], -1.0, 1.5),
            arm.track(&good, &[0.0; ARM_JOINTS], LOOKAHEAD_S, 2.0),
            arm.track(&[2.0e4; ARM_JOINTS], &[0.0; ARM_JOINTS], LOOKAHEAD_S, 1.5),
        ];
        calls += refused.len();
        errors += refused.iter().filter(|r| r.is_err()).count();
        assert!(matches!(refused[3], Err(TrajectoryError::Ruckig { result_code: -101, .. })));
    });
    assert_eq!(errors, 4, "only the four deliberate refusals fail");
    assert!(calls > 6000, "{calls} calls");
    assert!(last.q_rad.iter().all(|q| q.is_finite()));
    assert_eq!(count, 0, "{count} heap allocations in {calls} ArmTrajectory calls");
}

#[test]
fn the_counter_sees_allocations() {
    // The test above would pass vacuously if the allocator were not installed.
    let n = allocations_in(|| {
        let v: Vec<u64> = std::hint::black_box(Vec::with_capacity(16));
        drop(v);
    });
    assert_eq!(n, 1);
}
