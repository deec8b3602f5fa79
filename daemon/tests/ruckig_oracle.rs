//! rsruckig (what the control thread runs) against the official Ruckig 0.19.4 (C++ via cxx) as the oracle.
//!
//! Seeded random 6-DoF inputs in the ranges our arms see (|q| ≤ 2.5 rad, |q̇| ≤ v, |q̈| ≤ a, target velocity
//! within the limits, target acceleration 0; limits around the SPEC's 1.5 rad/s, 4 rad/s², 50 rad/s³, per
//! joint random), no minimum duration (the official Rust crate cannot set one: `ruckig_min_duration.rs`
//! covers it). Position interface with synchronization Time (what `track` runs); velocity interface with
//! synchronization None (what `stop` runs). Parts:
//! - 10 000 inputs straight into rsruckig, per-joint limits, 10 % of them on the velocity interface
//!   (`HVLA_RUCKIG_ORACLE_CASES=N` for a longer run by hand: 1 000 000 took 30 s, 0 disagreements);
//! - 1 000 through hvla's `ArmTrajectory::plan` / `sample` / `track` (one limit for every joint, as configured);
//! - 2 000 protective stops through `ArmTrajectory::plan_stop` / `stop` (velocity interface to 0 at the stop
//!   limits, from states up to 1.2× the limits, as the projection's restart state may be);
//! - one pinned input showing rsruckig 3.0.1's defect in the *Time-synchronized* velocity interface (why the
//!   stop does not use Time; see `rsruckig_velocity_time_sync_defect`).
//!
//! Each case compares durations (≤ 1 ms) and positions and velocities (≤ 1e-9 rad, rad/s) at several times
//! (0, dt, T/4, T/2, 3T/4, T, T + 0.05 s, with T the oracle's duration); accelerations are compared at the
//! same tolerance because the control loop keeps them as state. A disagreement prints the full input and both
//! outputs. Intermediate positions are never set: the official crate's waypoint path calls a web service.

use hvla_daemon::trajectory::{ARM_JOINTS, ArmTrajectory, JointMotion, RuckigConfig};
use rsruckig::prelude::{
    ControlInterface as RsInterface, InputParameter as RsInput, Ruckig as RsRuckig, RuckigResult,
    Synchronization as RsSync, ThrowErrorHandler, Trajectory as RsTrajectory,
};

const DT_S: f64 = 0.005;
const TOL: f64 = 1e-9;
const DURATION_TOL_S: f64 = 1e-3;
const N: usize = ARM_JOINTS;

/// SplitMix64: a fixed, dependency-free generator (the test needs reproducible variety, not statistics).
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }

    fn chance(&mut self, p: f64) -> bool {
        self.unit() < p
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Interface {
    Position,
    Velocity,
}

/// One Ruckig input: current state, target (acceleration 0), limits per joint.
#[derive(Clone, Debug)]
struct Case {
    interface: Interface,
    /// Time for the position interface (what `track` uses), None for the velocity interface (what `stop`
    /// uses; rsruckig's Time-synchronized velocity interface is wrong, see `rsruckig_velocity_time_sync_defect`).
    sync_time: bool,
    q0: [f64; N],
    v0: [f64; N],
    a0: [f64; N],
    qf: [f64; N],
    vf: [f64; N],
    v_max: [f64; N],
    a_max: [f64; N],
    j_max: [f64; N],
}

/// What one library produced: duration and (q, q̇, q̈) at each sample time.
#[derive(Clone, Debug)]
struct Outcome {
    duration_s: f64,
    samples: Vec<(f64, JointMotion)>,
}

fn sample_times(duration_s: f64) -> [f64; 7] {
    [0.0, DT_S, 0.25 * duration_s, 0.5 * duration_s, 0.75 * duration_s, duration_s, duration_s + 0.05]
}

/// Limits per joint around the SPEC's; one case in ten exactly the SPEC's.
fn random_limits(rng: &mut Rng) -> ([f64; N], [f64; N], [f64; N]) {
    if rng.chance(0.1) {
        return ([1.5; N], [4.0; N], [50.0; N]);
    }
    let mut v = [0.0; N];
    let mut a = [0.0; N];
    let mut j = [0.0; N];
    for i in 0..N {
        v[i] = rng.uniform(0.5, 3.0);
        a[i] = rng.uniform(1.0, 5.0);
        j[i] = rng.uniform(10.0, 100.0);
    }
    (v, a, j)
}

/// A position- or velocity-interface case: half anywhere in range, a third the control loop's shape (the
/// target one lookahead ahead), the rest with some joints at rest on their target.
fn random_case(rng: &mut Rng, interface: Interface) -> Case {
    let (v_max, a_max, j_max) = random_limits(rng);
    let mut c = Case {
        interface,
        sync_time: interface == Interface::Position,
        q0: [0.0; N],
        v0: [0.0; N],
        a0: [0.0; N],
        qf: [0.0; N],
        vf: [0.0; N],
        v_max,
        a_max,
        j_max,
    };
    let kind = rng.unit();
    for i in 0..N {
        c.q0[i] = rng.uniform(-2.5, 2.5);
        c.v0[i] = rng.uniform(-1.0, 1.0) * v_max[i];
        c.a0[i] = rng.uniform(-1.0, 1.0) * a_max[i];
        if kind < 0.5 {
            c.qf[i] = rng.uniform(-2.5, 2.5);
            c.vf[i] = rng.uniform(-1.0, 1.0) * v_max[i];
        } else if kind < 0.8 {
            c.vf[i] = (c.v0[i] + rng.uniform(-0.3, 0.3)).clamp(-v_max[i], v_max[i]);
            c.qf[i] = c.q0[i] + 0.5 * (c.v0[i] + c.vf[i]) * 0.02 + rng.uniform(-0.005, 0.005);
        } else if rng.chance(0.5) {
            c.v0[i] = 0.0;
            c.a0[i] = 0.0;
            c.qf[i] = c.q0[i];
        } else {
            c.qf[i] = rng.uniform(-2.5, 2.5);
            c.vf[i] = rng.uniform(-1.0, 1.0) * v_max[i];
        }
    }
    c
}

fn official(case: &Case, otg: &mut ruckig::Ruckig) -> Result<Outcome, String> {
    let mut input = ruckig::InputParameter::new(N);
    input.control_interface = match case.interface {
        Interface::Position => ruckig::ControlInterface::Position,
        Interface::Velocity => ruckig::ControlInterface::Velocity,
    };
    input.synchronization = if case.sync_time { ruckig::Synchronization::Time } else { ruckig::Synchronization::None };
    input.current_position = case.q0.to_vec();
    input.current_velocity = case.v0.to_vec();
    input.current_acceleration = case.a0.to_vec();
    input.target_position = case.qf.to_vec();
    input.target_velocity = case.vf.to_vec();
    input.target_acceleration = vec![0.0; N];
    input.max_velocity = case.v_max.to_vec();
    input.max_acceleration = case.a_max.to_vec();
    input.max_jerk = case.j_max.to_vec();
    let mut trajectory = ruckig::Trajectory::new_direct(N);
    let result = otg.calculate(&mut input, &mut trajectory);
    if result != ruckig::Result::Working {
        return Err(format!("official ruckig: {result:?}"));
    }
    let duration_s = trajectory.get_duration();
    let samples = sample_times(duration_s)
        .iter()
        .map(|&t| {
            let (q, qd, qdd) = trajectory.at_time(t);
            (t, motion(&q, &qd, &qdd))
        })
        .collect();
    Ok(Outcome { duration_s, samples })
}

fn motion(q: &[f64], qd: &[f64], qdd: &[f64]) -> JointMotion {
    let mut m = JointMotion::default();
    m.q_rad.copy_from_slice(q);
    m.qd_rad_s.copy_from_slice(qd);
    m.qdd_rad_s2.copy_from_slice(qdd);
    m
}

/// rsruckig directly, with per-joint limits (ThrowErrorHandler here: the test wants rsruckig's messages).
struct RawRs {
    otg: RsRuckig<N, ThrowErrorHandler>,
    input: RsInput<N>,
    trajectory: RsTrajectory<N>,
}

impl RawRs {
    fn new() -> Self {
        let mut input = RsInput::new(None);
        input.synchronization = RsSync::Time;
        RawRs { otg: RsRuckig::new(None, DT_S), input, trajectory: RsTrajectory::new(None) }
    }

    fn run(&mut self, case: &Case, times: &[f64]) -> Result<Outcome, String> {
        let inp = &mut self.input;
        inp.control_interface = match case.interface {
            Interface::Position => RsInterface::Position,
            Interface::Velocity => RsInterface::Velocity,
        };
        inp.synchronization = if case.sync_time { RsSync::Time } else { RsSync::None };
        for i in 0..N {
            inp.current_position[i] = case.q0[i];
            inp.current_velocity[i] = case.v0[i];
            inp.current_acceleration[i] = case.a0[i];
            inp.target_position[i] = case.qf[i];
            inp.target_velocity[i] = case.vf[i];
            inp.target_acceleration[i] = 0.0;
            inp.max_velocity[i] = case.v_max[i];
            inp.max_acceleration[i] = case.a_max[i];
            inp.max_jerk[i] = case.j_max[i];
        }
        match self.otg.calculate(&self.input, &mut self.trajectory) {
            Ok(RuckigResult::Working) => {}
            other => return Err(format!("rsruckig: {other:?}")),
        }
        let samples = times
            .iter()
            .map(|&t| {
                let mut q = rsruckig::util::DataArrayOrVec::Stack([0.0; N]);
                let mut qd = rsruckig::util::DataArrayOrVec::Stack([0.0; N]);
                let mut qdd = rsruckig::util::DataArrayOrVec::Stack([0.0; N]);
                self.trajectory.at_time(
                    t,
                    &mut Some(&mut q),
                    &mut Some(&mut qd),
                    &mut Some(&mut qdd),
                    &mut None,
                    &mut None,
                );
                (t, motion(&q, &qd, &qdd))
            })
            .collect();
        Ok(Outcome { duration_s: self.trajectory.get_duration(), samples })
    }
}

/// Largest differences seen, for the summary line.
#[derive(Default, Debug)]
struct Worst {
    duration_s: f64,
    q_rad: f64,
    qd_rad_s: f64,
    qdd_rad_s2: f64,
}

/// Compares one case; on a disagreement returns a report with the input and both outputs.
fn compare(label: &str, case: &Case, ours: &Outcome, oracle: &Outcome, worst: &mut Worst) -> Result<(), String> {
    let dt = (ours.duration_s - oracle.duration_s).abs();
    worst.duration_s = worst.duration_s.max(dt);
    let mut problems = Vec::new();
    if dt > DURATION_TOL_S {
        problems.push(format!("duration {} vs oracle {} (Δ {dt:e} s)", ours.duration_s, oracle.duration_s));
    }
    for ((t, a), (_, b)) in ours.samples.iter().zip(&oracle.samples) {
        for j in 0..N {
            let dq = (a.q_rad[j] - b.q_rad[j]).abs();
            let dqd = (a.qd_rad_s[j] - b.qd_rad_s[j]).abs();
            let dqdd = (a.qdd_rad_s2[j] - b.qdd_rad_s2[j]).abs();
            worst.q_rad = worst.q_rad.max(dq);
            worst.qd_rad_s = worst.qd_rad_s.max(dqd);
            worst.qdd_rad_s2 = worst.qdd_rad_s2.max(dqdd);
            if !(dq <= TOL && dqd <= TOL && dqdd <= TOL) {
                problems.push(format!(
                    "t = {t} s joint {j}: (q, qd, qdd) = ({}, {}, {}) vs oracle ({}, {}, {})",
                    a.q_rad[j], a.qd_rad_s[j], a.qdd_rad_s2[j], b.q_rad[j], b.qd_rad_s[j], b.qdd_rad_s2[j]
                ));
            }
        }
    }
    if problems.is_empty() {
        return Ok(());
    }
    Err(format!("{label}: {case:?}\n  ours:   {ours:?}\n  oracle: {oracle:?}\n  {}", problems.join("\n  ")))
}

fn finish(part: &str, cases: usize, worst: &Worst, failures: &[String]) {
    println!(
        "{part}: {cases} cases, worst |Δ| duration {:e} s, q {:e} rad, qd {:e} rad/s, qdd {:e} rad/s²; {} disagree",
        worst.duration_s,
        worst.q_rad,
        worst.qd_rad_s,
        worst.qdd_rad_s2,
        failures.len()
    );
    assert!(
        failures.is_empty(),
        "{} of {cases} {part} cases disagree with the official Ruckig; the first:\n{}",
        failures.len(),
        failures.iter().take(3).cloned().collect::<Vec<_>>().join("\n\n")
    );
}

#[test]
fn rsruckig_matches_the_official_ruckig_on_10000_random_inputs() {
    let mut rng = Rng(0x5EED_2024_0917);
    let mut official_otg = ruckig::Ruckig::new_direct(N, DT_S);
    let mut raw = RawRs::new();
    let mut worst = Worst::default();
    let mut failures = Vec::new();
    let mut velocity_cases = 0;
    // `HVLA_RUCKIG_ORACLE_CASES=1000000` for a long run by hand (about 1 s per 20 000 cases).
    let cases: usize = std::env::var("HVLA_RUCKIG_ORACLE_CASES").ok().and_then(|n| n.parse().ok()).unwrap_or(10_000);
    for index in 0..cases {
        let interface = if rng.chance(0.1) { Interface::Velocity } else { Interface::Position };
        velocity_cases += usize::from(interface == Interface::Velocity);
        let case = random_case(&mut rng, interface);
        let oracle = official(&case, &mut official_otg).unwrap_or_else(|e| panic!("case {index}: {e}: {case:?}"));
        let times: Vec<f64> = oracle.samples.iter().map(|(t, _)| *t).collect();
        match raw.run(&case, &times) {
            Ok(ours) => {
                if let Err(report) = compare(&format!("case {index}"), &case, &ours, &oracle, &mut worst) {
                    failures.push(report);
                }
            }
            Err(e) => failures.push(format!("case {index}: {e}; the oracle found {oracle:?} for {case:?}")),
        }
    }
    assert!(velocity_cases * 20 > cases, "{velocity_cases} velocity-interface cases");
    finish("raw rsruckig", cases, &worst, &failures);
}

#[test]
fn arm_trajectory_plans_and_tracks_what_the_official_ruckig_plans() {
    let mut rng = Rng(0xA4A4_0001);
    let mut official_otg = ruckig::Ruckig::new_direct(N, DT_S);
    let mut worst = Worst::default();
    let mut failures = Vec::new();
    const CASES: usize = 1_000;
    for index in 0..CASES {
        // One limit for every joint, as `[ruckig]` configures it.
        let mut case = random_case(&mut rng, Interface::Position);
        let (v, a, j) = (rng.uniform(0.5, 3.0), rng.uniform(1.0, 5.0), rng.uniform(10.0, 100.0));
        case.v_max = [v; N];
        case.a_max = [a; N];
        case.j_max = [j; N];
        for i in 0..N {
            case.v0[i] = case.v0[i].clamp(-v, v);
            case.vf[i] = case.vf[i].clamp(-v, v);
            case.a0[i] = case.a0[i].clamp(-a, a);
        }
        let config = RuckigConfig { velocity_rad_s: v, accel_rad_s2: a, jerk_rad_s3: j, ..RuckigConfig::default() };
        let mut arm = ArmTrajectory::new(&config, DT_S).expect("a valid config");
        let start = JointMotion { q_rad: case.q0, qd_rad_s: case.v0, qdd_rad_s2: case.a0 };
        arm.reset(&start);
        let oracle = official(&case, &mut official_otg).unwrap_or_else(|e| panic!("case {index}: {e}: {case:?}"));
        let planned = match arm.plan(&case.qf, &case.vf, 0.0, v) {
            Ok(d) => d,
            Err(e) => {
                failures.push(format!("case {index}: ArmTrajectory::plan: {e}; oracle {oracle:?} for {case:?}"));
                continue;
            }
        };
        let samples =
            oracle.samples.iter().map(|(t, _)| (*t, arm.sample(*t).expect("a successful plan samples"))).collect();
        let ours = Outcome { duration_s: planned, samples };
        if let Err(report) = compare(&format!("case {index}"), &case, &ours, &oracle, &mut worst) {
            failures.push(report);
        }
        // `track` is the plan's state at dt, kept as the new state.
        match arm.track(&case.qf, &case.vf, 0.0, v) {
            Ok(s) => {
                let (_, at_dt) = oracle.samples[1];
                let agree = (0..N).all(|i| {
                    (s.q_rad[i] - at_dt.q_rad[i]).abs() <= TOL
                        && (s.qd_rad_s[i] - at_dt.qd_rad_s[i]).abs() <= TOL
                        && (s.qdd_rad_s2[i] - at_dt.qdd_rad_s2[i]).abs() <= TOL
                });
                if !agree || arm.state() != &s {
                    failures.push(format!("case {index}: track gave {s:?}, oracle at dt {at_dt:?}"));
                }
            }
            Err(e) => failures.push(format!("case {index}: track: {e}")),
        }
    }
    finish("ArmTrajectory track", CASES, &worst, &failures);
}

#[test]
fn protective_stop_matches_the_official_velocity_interface() {
    let mut rng = Rng(0x5709_0002);
    let mut official_otg = ruckig::Ruckig::new_direct(N, DT_S);
    let mut worst = Worst::default();
    let mut failures = Vec::new();
    const CASES: usize = 2_000;
    for index in 0..CASES {
        let v = rng.uniform(0.5, 2.5);
        let a = rng.uniform(1.0, 4.0);
        let j = rng.uniform(10.0, 100.0);
        // Half the configs use the SPEC defaults (a_max, 2·j_max), half their own stop limits.
        let (stop_accel, stop_jerk) =
            if rng.chance(0.5) { (None, None) } else { (Some(rng.uniform(1.0, 5.0)), Some(rng.uniform(20.0, 200.0))) };
        let config = RuckigConfig {
            velocity_rad_s: v,
            accel_rad_s2: a,
            jerk_rad_s3: j,
            stop_accel_rad_s2: stop_accel,
            stop_jerk_rad_s3: stop_jerk,
            ..RuckigConfig::default()
        };
        let mut arm = ArmTrajectory::new(&config, DT_S).expect("a valid config");
        let (sa, sj) = arm.stop_limits();
        // The projection's restart state may carry up to 1.2× the velocity and acceleration limits.
        let mut start = JointMotion::default();
        for i in 0..N {
            start.q_rad[i] = rng.uniform(-2.5, 2.5);
            start.qd_rad_s[i] = if rng.chance(0.15) { 0.0 } else { rng.uniform(-1.2, 1.2) * v };
            start.qdd_rad_s2[i] = if rng.chance(0.15) { 0.0 } else { rng.uniform(-1.2, 1.2) * a };
        }
        let case = Case {
            interface: Interface::Velocity,
            sync_time: false,
            q0: start.q_rad,
            v0: start.qd_rad_s,
            a0: start.qdd_rad_s2,
            qf: start.q_rad,
            vf: [0.0; N],
            v_max: [v; N],
            a_max: [sa; N],
            j_max: [sj; N],
        };
        arm.reset(&start);
        let oracle = official(&case, &mut official_otg).unwrap_or_else(|e| panic!("case {index}: {e}: {case:?}"));
        let planned = match arm.plan_stop() {
            Ok(d) => d,
            Err(e) => {
                failures.push(format!("case {index}: plan_stop: {e}; oracle {oracle:?} for {case:?}"));
                continue;
            }
        };
        let samples =
            oracle.samples.iter().map(|(t, _)| (*t, arm.sample(*t).expect("a successful plan samples"))).collect();
        let ours = Outcome { duration_s: planned, samples };
        if let Err(report) = compare(&format!("stop {index}"), &case, &ours, &oracle, &mut worst) {
            failures.push(report);
        }
        // At the stop's end every joint is at rest.
        let end = arm.sample(planned).expect("planned");
        if end.qd_rad_s.iter().any(|v| v.abs() > TOL) {
            failures.push(format!("stop {index}: not at rest at its end: {end:?}"));
        }
        match arm.stop() {
            Ok(s) if s == oracle_at_dt(&oracle, &s) => {}
            Ok(s) => failures.push(format!("stop {index}: stop() gave {s:?}, oracle at dt {:?}", oracle.samples[1])),
            Err(e) => failures.push(format!("stop {index}: stop(): {e}")),
        }
    }
    finish("protective stop", CASES, &worst, &failures);
}

/// `ours` if it is within the tolerance of the oracle's state at dt, else the oracle's (so `==` tells).
fn oracle_at_dt(oracle: &Outcome, ours: &JointMotion) -> JointMotion {
    let (_, at_dt) = oracle.samples[1];
    let close = (0..N).all(|i| {
        (ours.q_rad[i] - at_dt.q_rad[i]).abs() <= TOL
            && (ours.qd_rad_s[i] - at_dt.qd_rad_s[i]).abs() <= TOL
            && (ours.qdd_rad_s2[i] - at_dt.qdd_rad_s2[i]).abs() <= TOL
    });
    if close { *ours } else { at_dt }
}

/// Pins a defect of rsruckig 3.0.1 that the random cases found (146 of ~1000 Time-synchronized
/// velocity-interface inputs): `VelocityThirdOrderStep2::time_none` ("UD Solution 1/2") omits upstream's
/// `std::abs(jf) < std::abs(jMax) + 1e-12` and accepts a profile whose jerk is far beyond the limit. Here
/// joint 1 (v0 −1.9407 rad/s, a0 −1.688 rad/s², target −1.9418 rad/s, j_max 33.9 rad/s³) jumps to its
/// target velocity with zero acceleration within the first tick; the official Ruckig keeps a0's continuity
/// (q̈ −1.518 rad/s² at dt) and comes back slowly. Same duration in both (1.8502 s, set by another joint).
/// This is why `ArmTrajectory::stop` uses synchronization None. If this test fails, rsruckig has changed:
/// rerun the oracle with Time for the velocity cases before changing the stop.
#[test]
fn rsruckig_velocity_time_sync_defect() {
    let case = Case {
        interface: Interface::Velocity,
        sync_time: true,
        q0: [
            1.2990227051044672,
            1.6813643459716516,
            -0.5197297253068673,
            2.1375792006039473,
            1.1641229754175035,
            1.5773468950416518,
        ],
        v0: [
            0.8876036447140453,
            -1.9407141501916392,
            0.16654379428101476,
            0.9033630727342836,
            0.8234237981109044,
            -2.0118070425796994,
        ],
        a0: [
            1.306599761016594,
            -1.6880249972804147,
            4.244798097708137,
            0.2608867714854672,
            -2.900914507430076,
            -0.8527741131159546,
        ],
        qf: [0.0; N],
        vf: [
            -1.51296131952646,
            -1.9418434549164216,
            -1.1468598564784767,
            -0.6479578688952268,
            0.2761733667690412,
            2.0391204295484435,
        ],
        v_max: [
            1.5951862606571383,
            2.478434106507786,
            1.3102154397151506,
            0.982486111626804,
            0.9988511360495094,
            2.824622494109794,
        ],
        a_max: [
            1.3457118415256315,
            2.504479598992637,
            4.245143003516741,
            2.056185892245457,
            3.0538742908009273,
            4.23285253865852,
        ],
        j_max: [
            49.53872066589496,
            33.939294684851916,
            40.670965889511336,
            29.491314891490195,
            58.715011820216574,
            54.950348713602914,
        ],
    };
    let mut official_otg = ruckig::Ruckig::new_direct(N, DT_S);
    let oracle = official(&case, &mut official_otg).expect("the official Ruckig solves it");
    let mut raw = RawRs::new();
    let times: Vec<f64> = oracle.samples.iter().map(|(t, _)| *t).collect();
    let ours = raw.run(&case, &times).expect("rsruckig reports success");
    assert_eq!(ours.duration_s, oracle.duration_s, "the synchronized duration agrees");
    let jerk = raw.trajectory.profiles[0][1].j.iter().fold(0.0_f64, |m, j| m.max(j.abs()));
    let (_, ours_dt) = ours.samples[1];
    let (_, oracle_dt) = oracle.samples[1];
    println!(
        "joint 1 at dt: rsruckig (q, qd, qdd) = ({}, {}, {}), official ({}, {}, {}); rsruckig's profile jerk {jerk} \
         rad/s³ vs limit {}",
        ours_dt.q_rad[1],
        ours_dt.qd_rad_s[1],
        ours_dt.qdd_rad_s2[1],
        oracle_dt.q_rad[1],
        oracle_dt.qd_rad_s[1],
        oracle_dt.qdd_rad_s2[1],
        case.j_max[1]
    );
    assert!(
        jerk > 10.0 * case.j_max[1] && ours_dt.qdd_rad_s2[1] == 0.0 && (oracle_dt.qdd_rad_s2[1] + 1.518).abs() < 1e-3,
        "rsruckig's Time-synchronized velocity interface changed (jerk {jerk}, q̈ at dt {} vs official {}): rerun \
         the oracle with Time for the velocity cases before changing ArmTrajectory::stop",
        ours_dt.qdd_rad_s2[1],
        oracle_dt.qdd_rad_s2[1]
    );
}
