//! Criterion benchmark of one Ruckig update of a 6-DoF arm: hvla's `ArmTrajectory::track` (rsruckig) and the
//! official Ruckig 0.19.4 (C++ via its cxx crate) side by side in one run, on the same control-loop inputs.
//! Figures go in BENCHMARKS.md (section "Ruckig per tick").

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use hvla_daemon::trajectory::{ARM_JOINTS, ArmTrajectory, JointMotion, RuckigConfig};

const DT_S: f64 = 0.005;
const LOOKAHEAD_S: f64 = 0.02;

/// One tick's input: Ruckig's state and the lookahead target (r, ṙ).
#[derive(Clone, Copy)]
struct Tick {
    state: JointMotion,
    target_q_rad: [f64; ARM_JOINTS],
    target_qd_rad_s: [f64; ARM_JOINTS],
}

/// 512 consecutive ticks of the control loop following a smooth multi-joint reference (the state is what
/// Ruckig itself produced, as between projected ticks), so the inputs look like the real ones.
fn ticks(min_duration_s: f64) -> Vec<Tick> {
    let mut arm = ArmTrajectory::new(&RuckigConfig::default(), DT_S).expect("the SPEC defaults are valid");
    let reference = |t_s: f64| {
        let mut r = [0.0; ARM_JOINTS];
        let mut rd = [0.0; ARM_JOINTS];
        for j in 0..ARM_JOINTS {
            let w = 1.5 + 0.4 * j as f64;
            let amp = 0.5 - 0.04 * j as f64;
            r[j] = 0.1 * j as f64 + amp * (w * t_s).sin();
            rd[j] = amp * w * (w * t_s).cos();
        }
        (r, rd)
    };
    let (r0, _) = reference(0.0);
    arm.reset(&JointMotion { q_rad: r0, ..JointMotion::default() });
    (0..512)
        .map(|k| {
            let (r, rd) = reference(k as f64 * DT_S + LOOKAHEAD_S);
            let tick = Tick { state: *arm.state(), target_q_rad: r, target_qd_rad_s: rd };
            arm.track(&r, &rd, min_duration_s, 1.5).expect("the reference is trackable");
            tick
        })
        .collect()
}

/// Per-call latency percentiles over `passes` passes through `ticks` (the tick budget cares about the tail,
/// which criterion's mean hides). Printed, not asserted.
fn percentiles(name: &str, ticks: &[Tick], passes: usize, mut call: impl FnMut(&Tick)) {
    let mut ns: Vec<u64> = Vec::with_capacity(ticks.len() * passes);
    for _ in 0..passes {
        for t in ticks {
            let start = Instant::now();
            call(t);
            ns.push(start.elapsed().as_nanos() as u64);
        }
    }
    ns.sort_unstable();
    let at = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 / 1000.0;
    println!(
        "{name}: {} calls, p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        ns.len(),
        at(0.5),
        at(0.99),
        at(0.999),
        at(1.0)
    );
}

fn bench(c: &mut Criterion) {
    let config = RuckigConfig::default();
    {
        let plain = ticks(0.0);
        let lookahead = ticks(LOOKAHEAD_S);
        let mut arm = ArmTrajectory::new(&config, DT_S).expect("valid");
        percentiles("percentiles/hvla_track_rsruckig_min_duration_T_la", &lookahead, 40, |t| {
            arm.reset(&t.state);
            let _ = black_box(arm.track(&t.target_q_rad, &t.target_qd_rad_s, LOOKAHEAD_S, 1.5));
        });
        percentiles("percentiles/hvla_track_rsruckig", &plain, 40, |t| {
            arm.reset(&t.state);
            let _ = black_box(arm.track(&t.target_q_rad, &t.target_qd_rad_s, 0.0, 1.5));
        });
        percentiles("percentiles/hvla_stop_rsruckig", &lookahead, 40, |t| {
            arm.reset(&t.state);
            let _ = black_box(arm.stop());
        });
    }
    let mut group = c.benchmark_group("ruckig_track_6dof");

    // Without a minimum duration: the one setting both libraries can run from Rust.
    let plain = ticks(0.0);
    let mut arm = ArmTrajectory::new(&config, DT_S).expect("valid");
    let mut i = 0;
    group.bench_function("hvla_track_rsruckig", |b| {
        b.iter(|| {
            i = (i + 1) % plain.len();
            let t = &plain[i];
            arm.reset(&t.state);
            black_box(arm.track(black_box(&t.target_q_rad), &t.target_qd_rad_s, 0.0, 1.5))
        })
    });

    let mut otg = ruckig::Ruckig::new_direct(ARM_JOINTS, DT_S);
    let mut input = ruckig::InputParameter::new(ARM_JOINTS);
    input.synchronization = ruckig::Synchronization::Time;
    input.max_velocity = vec![config.velocity_rad_s; ARM_JOINTS];
    input.max_acceleration = vec![config.accel_rad_s2; ARM_JOINTS];
    input.max_jerk = vec![config.jerk_rad_s3; ARM_JOINTS];
    let mut trajectory = ruckig::Trajectory::new_direct(ARM_JOINTS);
    let mut i = 0;
    group.bench_function("official_ruckig_cxx", |b| {
        b.iter(|| {
            i = (i + 1) % plain.len();
            let t = &plain[i];
            input.current_position.copy_from_slice(&t.state.q_rad);
            input.current_velocity.copy_from_slice(&t.state.qd_rad_s);
            input.current_acceleration.copy_from_slice(&t.state.qdd_rad_s2);
            input.target_position.copy_from_slice(black_box(&t.target_q_rad));
            input.target_velocity.copy_from_slice(&t.target_qd_rad_s);
            let result = otg.calculate(&mut input, &mut trajectory);
            black_box((result, trajectory.at_time(DT_S)))
        })
    });

    // What the control loop runs: minimum duration T_la (not settable through the official Rust crate).
    let lookahead = ticks(LOOKAHEAD_S);
    let mut i = 0;
    group.bench_function("hvla_track_rsruckig_min_duration_T_la", |b| {
        b.iter(|| {
            i = (i + 1) % lookahead.len();
            let t = &lookahead[i];
            arm.reset(&t.state);
            black_box(arm.track(black_box(&t.target_q_rad), &t.target_qd_rad_s, LOOKAHEAD_S, 1.5))
        })
    });

    // The protective stop's tick (velocity interface, synchronization None) from the same states.
    let mut i = 0;
    group.bench_function("hvla_stop_rsruckig", |b| {
        b.iter(|| {
            i = (i + 1) % lookahead.len();
            arm.reset(&lookahead[i].state);
            black_box(arm.stop())
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
