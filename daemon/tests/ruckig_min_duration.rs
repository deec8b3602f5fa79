//! rsruckig with a minimum duration (what every control tick uses: T_la) against the official Ruckig 0.19.4.
//!
//! The official Rust crate cannot set a minimum duration, so the reference comes from the same C++ release's
//! Python binding: `tools/ruckig_min_duration_fixtures.py` wrote `tests/fixtures/ruckig_min_duration.json`
//! (240 seeded 6-DoF cases: the control loop's lookahead shape, wide moves whose minimum duration binds or
//! does not, barely binds, and holds at rest). Each case goes through hvla's `ArmTrajectory` exactly as the
//! control loop drives it (one limit per joint, the velocity limit passed per call): durations within 1 ms,
//! positions and velocities within 1e-9 at dt, T/2 and T, the acceleration too at dt (the state `track`
//! keeps). The fixture's inputs are rounded to 6 decimals so the JSON parse gives exactly Ruckig's doubles.

use hvla_daemon::trajectory::{ARM_JOINTS, ArmTrajectory, JointMotion, RuckigConfig};
use serde::Deserialize;

const TOL: f64 = 1e-9;
const DURATION_TOL_S: f64 = 1e-3;

#[derive(Debug, Deserialize)]
struct Fixture {
    header: Header,
    cases: Vec<FixtureCase>,
    closed_loop: Vec<Trace>,
}

/// The control loop without projection, run by the official Ruckig: every tick from its own last state
/// toward a smoothstep reference one lookahead ahead, minimum duration T_la; every 20th tick recorded.
#[derive(Debug, Deserialize)]
struct Trace {
    name: String,
    limits: Limits,
    velocity_limit: f64,
    start: Current,
    goal: [f64; ARM_JOINTS],
    move_s: f64,
    ticks: usize,
    every: usize,
    records: Vec<TraceRecord>,
}

/// Tick `k`: the exact state it started from (repr strings: parsed back to the very same doubles), the state
/// after it, and whether the reference still moved then.
#[derive(Debug, Deserialize)]
struct TraceRecord {
    k: usize,
    reference_moving: bool,
    before: ExactState,
    after: Current,
}

#[derive(Debug, Deserialize)]
struct ExactState {
    q: [String; ARM_JOINTS],
    qd: [String; ARM_JOINTS],
    qdd: [String; ARM_JOINTS],
}

impl ExactState {
    fn motion(&self) -> JointMotion {
        let parse = |v: &[String; ARM_JOINTS]| -> [f64; ARM_JOINTS] {
            std::array::from_fn(|j| v[j].parse().unwrap_or_else(|e| panic!("{:?}: {e}", v[j])))
        };
        JointMotion { q_rad: parse(&self.q), qd_rad_s: parse(&self.qd), qdd_rad_s2: parse(&self.qdd) }
    }
}

#[derive(Debug, Deserialize)]
struct Header {
    ruckig: String,
    dt_s: f64,
    interface: String,
    synchronization: String,
}

#[derive(Debug, Deserialize)]
struct Limits {
    v: f64,
    a: f64,
    j: f64,
}

#[derive(Debug, Deserialize)]
struct Current {
    q: [f64; ARM_JOINTS],
    qd: [f64; ARM_JOINTS],
    qdd: [f64; ARM_JOINTS],
}

#[derive(Debug, Deserialize)]
struct Target {
    q: [f64; ARM_JOINTS],
    qd: [f64; ARM_JOINTS],
}

#[derive(Debug, Deserialize)]
struct Sample {
    t_s: f64,
    q: [f64; ARM_JOINTS],
    qd: [f64; ARM_JOINTS],
    qdd: Option<[f64; ARM_JOINTS]>,
}

#[derive(Debug, Deserialize)]
struct FixtureCase {
    name: String,
    kind: String,
    limits: Limits,
    current: Current,
    target: Target,
    min_duration_s: f64,
    natural_duration_s: f64,
    duration_s: f64,
    samples: Vec<Sample>,
}

impl FixtureCase {
    fn binds(&self) -> bool {
        self.duration_s > self.natural_duration_s + 1e-9
    }

    /// An `ArmTrajectory` configured with this case's limits, at its start state. The configured velocity is
    /// the hardware maximum; the case's own limit goes in per call, as the park speed does.
    fn arm(&self, dt_s: f64) -> ArmTrajectory {
        let config = RuckigConfig {
            velocity_rad_s: 3.0,
            accel_rad_s2: self.limits.a,
            jerk_rad_s3: self.limits.j,
            ..RuckigConfig::default()
        };
        let mut arm = ArmTrajectory::new(&config, dt_s).unwrap_or_else(|e| panic!("{}: {e}", self.name));
        arm.reset(&JointMotion { q_rad: self.current.q, qd_rad_s: self.current.qd, qdd_rad_s2: self.current.qdd });
        arm
    }
}

fn load() -> Fixture {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/ruckig_min_duration.json");
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{path}: {e}; regenerate it with tools/ruckig_min_duration_fixtures.py"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn worst_diff(a: &[f64; ARM_JOINTS], b: &[f64; ARM_JOINTS]) -> f64 {
    a.iter().zip(b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
}

#[test]
fn fixture_is_the_pinned_release_and_covers_binding_and_non_binding_cases() {
    let fixture = load();
    assert_eq!(fixture.header.ruckig, "0.19.4");
    assert_eq!(fixture.header.dt_s, 0.005);
    assert_eq!((fixture.header.interface.as_str(), fixture.header.synchronization.as_str()), ("position", "Time"));
    assert!(fixture.cases.len() >= 200, "{} cases", fixture.cases.len());
    let binding = fixture.cases.iter().filter(|c| c.binds()).count();
    let lookahead_binding = fixture
        .cases
        .iter()
        .filter(|c| c.kind.starts_with("lookahead") && c.min_duration_s == 0.02 && c.binds())
        .count();
    let lookahead_free = fixture
        .cases
        .iter()
        .filter(|c| c.kind.starts_with("lookahead") && c.min_duration_s == 0.02 && !c.binds())
        .count();
    println!(
        "{} cases: {binding} where the minimum duration binds; lookahead {lookahead_binding} binding, {lookahead_free} not",
        fixture.cases.len()
    );
    assert!(binding >= 80 && fixture.cases.len() - binding >= 80, "binding {binding}");
    assert!(lookahead_binding >= 10 && lookahead_free >= 10, "lookahead {lookahead_binding} / {lookahead_free}");
}

#[test]
fn arm_trajectory_matches_the_official_ruckig_with_a_minimum_duration() {
    let fixture = load();
    let dt_s = fixture.header.dt_s;
    let (mut worst_t, mut worst_q, mut worst_qd, mut worst_qdd) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
    let mut failures = Vec::new();
    for case in &fixture.cases {
        let mut arm = case.arm(dt_s);
        let duration = match arm.plan(&case.target.q, &case.target.qd, case.min_duration_s, case.limits.v) {
            Ok(d) => d,
            Err(e) => {
                failures.push(format!("{}: plan: {e}", case.name));
                continue;
            }
        };
        let dt = (duration - case.duration_s).abs();
        worst_t = worst_t.max(dt);
        if dt > DURATION_TOL_S {
            failures.push(format!("{}: duration {duration} vs official {}", case.name, case.duration_s));
        }
        for s in &case.samples {
            let ours = arm.sample(s.t_s).expect("a successful plan samples");
            let (dq, dqd) = (worst_diff(&ours.q_rad, &s.q), worst_diff(&ours.qd_rad_s, &s.qd));
            let dqdd = s.qdd.map_or(0.0, |qdd| worst_diff(&ours.qdd_rad_s2, &qdd));
            (worst_q, worst_qd, worst_qdd) = (worst_q.max(dq), worst_qd.max(dqd), worst_qdd.max(dqdd));
            if !(dq <= TOL && dqd <= TOL && dqdd <= TOL) {
                failures.push(format!(
                    "{} ({}) at t = {} s: ours {ours:?}\n    official q {:?} qd {:?} qdd {:?}\n    input {:?} {:?} {:?} min {}",
                    case.name, case.kind, s.t_s, s.q, s.qd, s.qdd, case.limits, case.current, case.target, case.min_duration_s
                ));
            }
        }
        // `track` keeps exactly the plan's state at dt.
        let at_dt = arm.sample(dt_s).expect("planned");
        match arm.track(&case.target.q, &case.target.qd, case.min_duration_s, case.limits.v) {
            Ok(s) if s == at_dt && arm.state() == &s => {}
            other => failures.push(format!("{}: track gave {other:?}, the plan at dt {at_dt:?}", case.name)),
        }
    }
    println!(
        "{} cases: worst |Δ| duration {worst_t:e} s, q {worst_q:e} rad, qd {worst_qd:e} rad/s, qdd (at dt) {worst_qdd:e} rad/s²; {} disagree",
        fixture.cases.len(),
        failures.len()
    );
    assert!(failures.is_empty(), "{} disagreements with the official Ruckig:\n{}", failures.len(), failures.join("\n"));
}

#[test]
fn without_the_minimum_each_case_has_the_official_natural_duration() {
    let fixture = load();
    let mut worst = 0.0_f64;
    for case in &fixture.cases {
        let mut arm = case.arm(fixture.header.dt_s);
        let natural = arm
            .plan(&case.target.q, &case.target.qd, 0.0, case.limits.v)
            .unwrap_or_else(|e| panic!("{}: {e}", case.name));
        // The fixture rounds outputs to 12 decimals.
        let d = (natural - case.natural_duration_s).abs();
        worst = worst.max(d);
        assert!(d <= 1e-11, "{}: natural duration {natural} vs official {}", case.name, case.natural_duration_s);
        assert!(case.duration_s >= natural - 1e-11, "{}: a minimum never shortens", case.name);
    }
    println!("natural durations: worst |Δ| {worst:e} s over {} cases", fixture.cases.len());
}

/// `tools/ruckig_min_duration_fixtures.py`'s `smoothstep_reference`, operation for operation (so the same
/// doubles): r = start + (goal − start)·(3s² − 2s³), s = clamp(t / move_s, 0, 1).
fn smoothstep_reference(
    t_s: f64,
    start: &[f64; ARM_JOINTS],
    goal: &[f64; ARM_JOINTS],
    move_s: f64,
) -> ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) {
    let s = (t_s / move_s).clamp(0.0, 1.0);
    let mut r = [0.0; ARM_JOINTS];
    let mut rd = [0.0; ARM_JOINTS];
    for j in 0..ARM_JOINTS {
        let (a, b) = (start[j], goal[j]);
        r[j] = a + (b - a) * (s * s * (3.0 - 2.0 * s));
        rd[j] = (b - a) * (6.0 * s * (1.0 - s)) / move_s;
    }
    (r, rd)
}

/// The tick's target: the reference one lookahead ahead, its velocity clamped to the limit (as the script).
fn trace_target(trace: &Trace, k: usize, dt_s: f64) -> ([f64; ARM_JOINTS], [f64; ARM_JOINTS]) {
    const LOOKAHEAD_S: f64 = 0.02;
    let (r, mut rd) = smoothstep_reference(k as f64 * dt_s + LOOKAHEAD_S, &trace.start.q, &trace.goal, trace.move_s);
    for v in &mut rd {
        *v = v.clamp(-trace.velocity_limit, trace.velocity_limit);
    }
    (r, rd)
}

fn trace_arm(trace: &Trace, dt_s: f64) -> ArmTrajectory {
    let config = RuckigConfig {
        velocity_rad_s: trace.limits.v,
        accel_rad_s2: trace.limits.a,
        jerk_rad_s3: trace.limits.j,
        ..RuckigConfig::default()
    };
    ArmTrajectory::new(&config, dt_s).expect("valid limits")
}

fn state_diff(s: &JointMotion, e: &Current) -> (f64, f64, f64) {
    (worst_diff(&s.q_rad, &e.q), worst_diff(&s.qd_rad_s, &e.qd), worst_diff(&s.qdd_rad_s2, &e.qdd))
}

/// Each recorded tick alone: from the official loop's exact state, one `track` gives the official next state.
/// This holds everywhere, also while holding a static target, where Ruckig's ~1e-6 rad hold jitter lives.
#[test]
fn each_recorded_control_tick_matches_the_official_ruckig() {
    let fixture = load();
    let dt_s = fixture.header.dt_s;
    assert_eq!(fixture.closed_loop.len(), 2, "the smoothstep and the park trace");
    for trace in &fixture.closed_loop {
        assert_eq!(trace.records.len(), trace.ticks / trace.every, "{}", trace.name);
        let mut arm = trace_arm(trace, dt_s);
        let mut worst = (0.0_f64, 0.0_f64, 0.0_f64);
        for rec in &trace.records {
            arm.reset(&rec.before.motion());
            let (r, rd) = trace_target(trace, rec.k, dt_s);
            let s = arm
                .track(&r, &rd, 0.02, trace.velocity_limit)
                .unwrap_or_else(|e| panic!("{} tick {}: {e}", trace.name, rec.k));
            let d = state_diff(&s, &rec.after);
            worst = (worst.0.max(d.0), worst.1.max(d.1), worst.2.max(d.2));
            assert!(
                d.0 <= TOL && d.1 <= TOL && d.2 <= TOL,
                "{} tick {} from {:?}: ours {s:?}, official {:?}",
                trace.name,
                rec.k,
                rec.before,
                rec.after
            );
        }
        println!(
            "{} one tick at a time: worst |Δ| q {:e} rad, qd {:e} rad/s, qdd {:e} rad/s²",
            trace.name, worst.0, worst.1, worst.2
        );
    }
}

/// The loop run on its own states, compared while the reference moves. After it holds, the two loops part
/// (measured: ~1e-6 rad within 0.2 s) though every single tick agrees (the test above): near a static
/// target the time-optimal loop amplifies 1e-16 rounding differences, then both jitter below 3e-6 rad.
#[test]
fn closed_loop_matches_the_official_ruckig_while_the_reference_moves() {
    let fixture = load();
    let dt_s = fixture.header.dt_s;
    for trace in &fixture.closed_loop {
        let mut arm = trace_arm(trace, dt_s);
        arm.reset(&JointMotion { q_rad: trace.start.q, qd_rad_s: trace.start.qd, qdd_rad_s2: trace.start.qdd });
        let mut records = trace.records.iter().filter(|r| r.reference_moving).peekable();
        let mut compared = 0;
        let mut worst = (0.0_f64, 0.0_f64, 0.0_f64);
        for k in 0..trace.ticks {
            let (r, rd) = trace_target(trace, k, dt_s);
            let s = arm
                .track(&r, &rd, 0.02, trace.velocity_limit)
                .unwrap_or_else(|e| panic!("{} tick {k}: {e}", trace.name));
            if let Some(rec) = records.next_if(|rec| rec.k == k) {
                let d = state_diff(&s, &rec.after);
                worst = (worst.0.max(d.0), worst.1.max(d.1), worst.2.max(d.2));
                assert!(
                    d.0 <= TOL && d.1 <= TOL && d.2 <= TOL,
                    "{} after tick {k}: ours {s:?}, official {:?}",
                    trace.name,
                    rec.after
                );
                compared += 1;
            }
            // The velocity limit holds throughout, once the park trace has braked from its 1.2 rad/s start
            // (0.4 s at 4 rad/s², 50 rad/s³; 80 ticks).
            assert!(
                k < 80 || s.qd_rad_s.iter().all(|v| v.abs() <= trace.velocity_limit + 1e-9),
                "{} tick {k}: {s:?}",
                trace.name
            );
        }
        assert!(compared >= 15, "{}: {compared} states compared", trace.name);
        println!(
            "{} closed loop, {compared} states while the reference moves: worst |Δ| q {:e} rad, qd {:e} rad/s, qdd {:e} rad/s²",
            trace.name, worst.0, worst.1, worst.2
        );
    }
}
