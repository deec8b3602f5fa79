//! The chunk executor in simulated time (SPEC §5 "Executor", "Chunk clock"): re-timing from standstill, stale
//! chunks, blends, the Hermite reference, the trigger rule, starvation, σ, the speed override and the ensemble.
//!
//! Every test drives `Executor` with synthetic `PreparedChunk`s along plain smooth trajectories and passes the
//! time in; the "arm" follows the reference exactly (the sent command is the reference's position), which is
//! what the stillness and rest tests read.

use hvla_daemon::executor::{
    ChunkAccepted, ChunkRejection, ChunkSpline, EndTangent, ExecutionMode, Executor, ExecutorConfig, ExecutorInput,
    ExecutorOutput, TWO_ARM_JOINTS,
};
use hvla_policy::handoff::PreparedChunk;

const MS: u64 = 1_000_000;
const TICK_NS: u64 = 5 * MS;
const TICK_S: f64 = 0.005;
/// The simulated clock starts here (any instant works; not 0, so no subtraction can hide at the origin).
const T0: u64 = 10_000 * MS;

type Joints = [f64; TWO_ARM_JOINTS];

fn split(q: &Joints) -> [[f64; 6]; 2] {
    let mut out = [[0.0; 6]; 2];
    out[0].copy_from_slice(&q[..6]);
    out[1].copy_from_slice(&q[6..]);
    out
}

/// A smooth two-arm path: each joint a slow sine (≤ 0.75 rad/s), different phase per joint.
fn path(t_s: f64) -> Joints {
    let mut q = [0.0; TWO_ARM_JOINTS];
    for (j, qj) in q.iter_mut().enumerate() {
        *qj = 0.1 * j as f64 - 0.5 + 0.3 * (2.0 * std::f64::consts::PI * 0.4 * t_s + 0.2 * j as f64).sin();
    }
    q
}

fn path_rate(t_s: f64) -> Joints {
    let mut qd = [0.0; TWO_ARM_JOINTS];
    let w = 2.0 * std::f64::consts::PI * 0.4;
    for (j, v) in qd.iter_mut().enumerate() {
        *v = 0.3 * w * (w * t_s + 0.2 * j as f64).cos();
    }
    qd
}

fn secs(t_ns: u64) -> f64 {
    (t_ns - T0) as f64 * 1e-9
}

/// A chunk with step 0 = (q0, qd0) and waypoint(step) for steps 1…16, grippers open.
fn make_chunk(
    seq: u64,
    t_obs_ns: u64,
    hz: f64,
    q0: Joints,
    qd0: Joints,
    waypoint: impl Fn(usize) -> Joints,
) -> PreparedChunk {
    let mut c = PreparedChunk::EMPTY;
    c.seq = seq;
    c.obs_id = 100 + seq;
    c.t_obs_ns = t_obs_ns;
    c.action_hz = hz;
    c.joints_at_obs.q_rad = split(&q0);
    c.joints_at_obs.qd_rad_s = split(&qd0);
    for step in 1..=16 {
        let w = split(&waypoint(step));
        c.q_rad[0][step - 1] = w[0];
        c.q_rad[1][step - 1] = w[1];
    }
    c.gripper = [[1.0; 16]; 2];
    c
}

/// A chunk along `path` observed at t_obs.
fn path_chunk(seq: u64, t_obs_ns: u64, hz: f64) -> PreparedChunk {
    let t = secs(t_obs_ns);
    make_chunk(seq, t_obs_ns, hz, path(t), path_rate(t), |j| path(t + j as f64 / hz))
}

/// A chunk that starts at rest at `q_start` and follows the shape of `path` from there.
fn from_rest_chunk(seq: u64, t_obs_ns: u64, hz: f64, q_start: Joints) -> PreparedChunk {
    let t = secs(t_obs_ns);
    let p0 = path(t);
    make_chunk(seq, t_obs_ns, hz, q_start, [0.0; TWO_ARM_JOINTS], |j| {
        let p = path(t + j as f64 / hz);
        let mut q = q_start;
        for k in 0..TWO_ARM_JOINTS {
            q[k] += p[k] - p0[k];
        }
        q
    })
}

fn max_abs_diff(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The control thread in miniature: step, "send" the reference position (or hold), record it.
struct Rig {
    ex: Executor,
    /// The next tick's time (offers are made at it, before that tick's step).
    t_ns: u64,
    q_sent: Joints,
    input: ExecutorInput,
}

impl Rig {
    fn new(config: &ExecutorConfig, q_hold: Joints) -> Rig {
        let ex = Executor::new(config, TICK_S).expect("a valid executor config");
        Rig { ex, t_ns: T0, q_sent: q_hold, input: ExecutorInput::default() }
    }

    fn tick(&mut self) -> ExecutorOutput {
        self.input.t_ns = self.t_ns;
        let out = *self.ex.step(&self.input);
        if let Some(r) = out.reference {
            self.q_sent = r.q_rad;
        }
        self.ex.record_sent(self.t_ns, &self.q_sent);
        self.t_ns += TICK_NS;
        out
    }

    fn ticks(&mut self, n: usize) -> ExecutorOutput {
        let mut out = None;
        for _ in 0..n {
            out = Some(self.tick());
        }
        out.expect("at least one tick")
    }

    /// Holding (not running) for `n` ticks, then the first running tick (which requests an inference).
    fn hold_then_run(&mut self, n: usize) -> ExecutorOutput {
        self.input.running = false;
        self.ticks(n);
        self.input.running = true;
        self.tick()
    }

    fn offer(&mut self, chunk: &PreparedChunk) -> Result<ChunkAccepted, ChunkRejection> {
        let now = self.t_ns;
        self.ex.offer(chunk, now)
    }

    /// Runs until the tick at or after `t_ns` has been stepped.
    fn run_until(&mut self, t_ns: u64) -> ExecutorOutput {
        let mut out = self.tick();
        while self.t_ns <= t_ns {
            out = self.tick();
        }
        out
    }
}

fn q_hold() -> Joints {
    path(0.0)
}

/// A rig in Running whose first request (at the first running tick) was answered from standstill by
/// `make(t_obs)`, t_obs 10 ms after the request, handed off 95 ms later; the runner idle again.
fn running_with(config: &ExecutorConfig, make: impl Fn(u64) -> PreparedChunk) -> (Rig, PreparedChunk) {
    let mut rig = Rig::new(config, q_hold());
    let first = rig.hold_then_run(20);
    assert!(first.request_inference, "the first running tick asks for an inference");
    let t_request = rig.t_ns - TICK_NS;
    rig.input.inference_in_flight = true;
    rig.ticks(20);
    let mut c = make(t_request + 10 * MS);
    c.t_trigger_ns = t_request;
    assert_eq!(rig.offer(&c), Ok(ChunkAccepted::Immediate));
    rig.input.inference_in_flight = false;
    (rig, c)
}

/// `running_with` a chunk along the path's shape from the held position.
fn running_with_first_chunk(config: &ExecutorConfig, hz: f64) -> (Rig, PreparedChunk) {
    running_with(config, |t_obs| from_rest_chunk(1, t_obs, hz, q_hold()))
}

#[test]
fn the_first_chunk_after_a_hold_is_retimed_from_standstill() {
    let config = ExecutorConfig::default();
    let mut rig = Rig::new(&config, q_hold());
    let first = rig.hold_then_run(100);
    assert!(first.request_inference);
    assert_eq!(first.reference, None, "nothing to follow before the first chunk");
    assert!(!first.starved, "waiting for the requested inference is not starvation");
    let t_request = rig.t_ns - TICK_NS;
    rig.input.inference_in_flight = true;
    rig.ticks(30);
    rig.input.inference_in_flight = false;

    // Observed 10 ms after the request, handed off 140 ms later; the measured state differs from the held
    // command by 1e-4 rad (sensor noise), far inside the stillness threshold.
    let hz = 40.0;
    let t_obs = t_request + 10 * MS;
    let mut q_measured = q_hold();
    q_measured[3] += 1e-4;
    let c = make_chunk(7, t_obs, hz, q_measured, [0.0; TWO_ARM_JOINTS], |j| {
        let mut q = q_measured;
        q[0] += 0.01 * j as f64;
        q[7] -= 0.004 * j as f64;
        q
    });
    let now = rig.t_ns;
    assert!(now - t_obs >= 140 * MS);
    assert_eq!(rig.offer(&c), Ok(ChunkAccepted::Immediate));
    let active = rig.ex.active().expect("the chunk is active");
    assert_eq!(active.seq, 7);
    assert_eq!(active.step0_tau_ns, now, "step 0 is due now, not at t_obs");
    assert_eq!(active.end_tau_ns, now + 400 * MS, "step 16 due 16/40 s after now");

    // At the switch the reference is exactly the held command: no skip.
    let at_switch = rig.ex.reference_on_clock(now).expect("a reference");
    assert_eq!(at_switch.q_rad, q_hold());
    assert_eq!(at_switch.qd_rad_s, [0.0; TWO_ARM_JOINTS]);

    let out = rig.tick();
    assert_eq!(out.switched_to, Some(7));
    let r = out.reference.expect("following the chunk");
    assert!(max_abs_diff(&r.q_rad, &q_hold()) < 2e-3, "the first command starts at the held position");

    // After the blend (4 steps = 0.1 s) the reference is the chunk's waypoint j at now + j/40 s, i.e. re-timed:
    // a chunk timed from t_obs would be 6 steps (150 ms) further along.
    for j in 4..=16 {
        let tau = now + j as u64 * 25 * MS;
        let r = rig.ex.reference_on_clock(tau).expect("a reference");
        let mut expected = q_measured;
        expected[0] += 0.01 * j as f64;
        expected[7] -= 0.004 * j as f64;
        assert!(max_abs_diff(&r.q_rad, &expected) < 1e-12, "waypoint {j} due at now + {j}/40 s");
        if j + 6 <= 16 {
            assert!((r.q_rad[0] - (q_measured[0] + 0.01 * (j + 6) as f64)).abs() > 0.05);
        }
    }
}

#[test]
fn a_chunk_after_moving_then_stopping_is_rejected_and_a_new_observation_requested() {
    let config = ExecutorConfig::default();
    let (mut rig, a) = running_with_first_chunk(&config, 30.0);
    let end = rig.ex.active().expect("chunk 1").end_tau_ns;
    // Follow chunk 1 to its end, then hold its last waypoint for 0.3 s.
    rig.input.latency_p95_ns = Some(100 * MS);
    rig.input.inference_in_flight = true;
    rig.run_until(end + 300 * MS);
    let b = path_chunk(2, end - 100 * MS, 30.0);
    assert!(b.t_obs_ns > a.t_obs_ns);
    let rejected = rig.offer(&b).expect_err("the arm moved after t_obs and has stopped since");
    assert_eq!(rejected.reason(), "stale_chunk");
    let ChunkRejection::MovedThenStopped { moved_rad, rest_range_rad, .. } = rejected else {
        panic!("expected MovedThenStopped, got {rejected:?}");
    };
    assert!(moved_rad > 2e-3, "moved {moved_rad} rad during [t_obs, now]");
    assert_eq!(rest_range_rad, 0.0, "held exactly for the last 50 ms");
    let text = rejected.to_string();
    assert!(text.contains("moved") && text.contains("stopped") && text.contains("at rest"), "{text}");
    let out = rig.tick();
    assert!(out.request_inference, "a new observation is requested at rest, even with the runner busy");
}

#[test]
fn future_older_equal_and_too_old_chunks_are_rejected() {
    let config = ExecutorConfig::default();
    let (mut rig, a) = running_with_first_chunk(&config, 30.0);
    let start = rig.t_ns;
    let from_future = path_chunk(2, rig.t_ns + 1, 30.0);
    let e = rig.offer(&from_future).expect_err("from the future");
    assert_eq!(e.reason(), "stale_chunk");
    assert!(matches!(e, ChunkRejection::FromFuture { t_obs_ns, now_ns, .. } if t_obs_ns == now_ns + 1), "{e:?}");
    assert!(e.to_string().contains("future"));

    let equal = path_chunk(3, a.t_obs_ns, 30.0);
    let e = rig.offer(&equal).expect_err("as old as the active chunk");
    assert_eq!((e.reason(), e.seq()), ("stale_chunk", 3));
    assert!(matches!(e, ChunkRejection::NotNewer { newest_t_obs_ns, .. } if newest_t_obs_ns == a.t_obs_ns));
    let older = path_chunk(4, a.t_obs_ns - MS, 30.0);
    assert!(matches!(rig.offer(&older), Err(ChunkRejection::NotNewer { .. })));

    // 0.52 s into the chunk (still moving): an observation exactly 15/30 s old is stale, one ns younger is not.
    rig.run_until(start + 515 * MS);
    let now = rig.t_ns;
    let too_old = path_chunk(5, now - 500 * MS, 30.0);
    let e = rig.offer(&too_old).expect_err("15 steps old");
    assert_eq!(e.reason(), "stale_chunk");
    let ChunkRejection::TooOld { age_s, limit_s, stale_after_steps, .. } = e else { panic!("expected TooOld: {e:?}") };
    assert_eq!((age_s, limit_s, stale_after_steps), (0.5, 0.5, 15));
    assert!(e.to_string().contains("too old"));
    let just_fresh = path_chunk(6, now - 500 * MS + 1, 30.0);
    assert_eq!(rig.offer(&just_fresh), Ok(ChunkAccepted::Blend { t_switch_ns: now + TICK_NS }));

    let mut invalid = path_chunk(8, now, 30.0);
    invalid.action_hz = 0.0;
    assert_eq!(rig.offer(&invalid).map_err(|e| e.reason()), Err("chunk_invalid"));
    rig.ex.clear();
    let after_clear = path_chunk(9, now, 30.0);
    assert_eq!(rig.offer(&after_clear).map_err(|e| e.reason()), Err("not_running"));
}

/// Samples the reference on the chunk clock around a switch: position continuous, velocity continuous and
/// equal to the position's derivative.
fn assert_continuous(ex: &Executor, from_ns: u64, to_ns: u64) {
    let step = 100_000; // 0.1 ms
    let mut prev = ex.reference_on_clock(from_ns).expect("a reference");
    let mut tau = from_ns + step;
    while tau <= to_ns {
        let r = ex.reference_on_clock(tau).expect("a reference");
        let dt = step as f64 * 1e-9;
        for j in 0..TWO_ARM_JOINTS {
            let mean_v = 0.5 * (r.qd_rad_s[j] + prev.qd_rad_s[j]);
            let dq = r.q_rad[j] - prev.q_rad[j];
            assert!((dq - mean_v * dt).abs() < 1e-7, "joint {j} at τ = {tau}: Δq {dq} vs ∫v {}", mean_v * dt);
            // A velocity step would be of the order of the velocities (0.1–1 rad/s); the blend's own
            // acceleration (w''/blend_s²·Δr ≤ 600·0.1 rad/s²) moves it < 6e-3 per sample.
            assert!((r.qd_rad_s[j] - prev.qd_rad_s[j]).abs() < 2e-2, "joint {j} velocity jumps at τ = {tau}");
        }
        prev = r;
        tau += step;
    }
}

#[test]
fn a_late_chunk_after_the_old_one_ended_blends_continuously() {
    let config = ExecutorConfig::default();
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    let end = rig.ex.active().expect("chunk 1").end_tau_ns;
    rig.run_until(end + 2 * TICK_NS);
    let last = rig.ex.reference_on_clock(end + MS).expect("chunk 1 held").q_rad;
    assert_eq!(rig.q_sent, last, "beyond its last step a reference holds its last waypoint");

    // Observed 50 ms before the end, moving on the path's shape with a different slope on joint 2.
    let t_obs = end - 50 * MS;
    let q_obs = rig.ex.reference_on_clock(t_obs).expect("chunk 1").q_rad;
    let b = make_chunk(2, t_obs, 30.0, q_obs, [0.0; TWO_ARM_JOINTS], |j| {
        let mut q = q_obs;
        q[2] += 0.02 * j as f64;
        q[5] -= 0.01 * j as f64;
        q
    });
    let now = rig.t_ns;
    let accepted = rig.offer(&b).expect("late, but the arm is still moving toward the last waypoint");
    let t_switch = now + TICK_NS;
    assert_eq!(accepted, ChunkAccepted::Blend { t_switch_ns: t_switch });
    let out = rig.tick();
    assert_eq!(out.switched_to, None, "the switch is at the next tick");
    assert_eq!(rig.tick().switched_to, Some(2));

    assert_continuous(&rig.ex, t_switch - 10 * MS, t_switch + 150 * MS);
    // w(s) = 3s² − 2s³ between the held last waypoint and chunk 2's own reference (timed from its t_obs).
    let spline_b = ChunkSpline::new(&b, t_obs as f64, EndTangent::OneSided);
    for (s, w) in [(0.0, 0.0), (0.25, 0.15625), (0.5, 0.5), (0.75, 0.84375), (1.0, 1.0)] {
        let tau = t_switch + (s * 100.0) as u64 * MS;
        let r = rig.ex.reference_on_clock(tau).expect("a reference");
        let (mut qb, mut qdb) = ([0.0; TWO_ARM_JOINTS], [0.0; TWO_ARM_JOINTS]);
        spline_b.eval(tau as f64, &mut qb, &mut qdb);
        for j in 0..TWO_ARM_JOINTS {
            let expected = (1.0 - w) * last[j] + w * qb[j];
            assert!((r.q_rad[j] - expected).abs() < 1e-9, "s = {s}, joint {j}: {} vs {expected}", r.q_rad[j]);
        }
    }
}

#[test]
fn overlapping_chunks_blend_continuously() {
    let config = ExecutorConfig::default();
    let (mut rig, a) = running_with_first_chunk(&config, 30.0);
    let start = rig.t_ns;
    rig.run_until(start + 200 * MS);
    let t_obs = start + 120 * MS;
    let t = secs(t_obs);
    let q_obs = rig.ex.reference_on_clock(t_obs).expect("chunk 1").q_rad;
    let b = make_chunk(2, t_obs, 30.0, q_obs, path_rate(t), |j| {
        let mut q = path(t + j as f64 / 30.0);
        for k in 0..TWO_ARM_JOINTS {
            q[k] += q_obs[k] - path(t)[k] + 0.002 * j as f64;
        }
        q
    });
    let now = rig.t_ns;
    assert_eq!(rig.offer(&b), Ok(ChunkAccepted::Blend { t_switch_ns: now + TICK_NS }));
    let t_switch = now + TICK_NS;
    assert_continuous(&rig.ex, t_switch - 20 * MS, t_switch + 150 * MS);
    let spline_a = ChunkSpline::new(&a, start as f64, EndTangent::OneSided);
    let spline_b = ChunkSpline::new(&b, t_obs as f64, EndTangent::OneSided);
    for (s, w) in [(0.25, 0.15625), (0.5, 0.5), (0.75, 0.84375)] {
        let tau = t_switch + (s * 100.0) as u64 * MS;
        let r = rig.ex.reference_on_clock(tau).expect("a reference");
        let (mut qa, mut qda, mut qb, mut qdb) = ([0.0; 12], [0.0; 12], [0.0; 12], [0.0; 12]);
        spline_a.eval(tau as f64, &mut qa, &mut qda);
        spline_b.eval(tau as f64, &mut qb, &mut qdb);
        for j in 0..TWO_ARM_JOINTS {
            let q = (1.0 - w) * qa[j] + w * qb[j];
            // d/dτ of the blend: (1−w)·ṙ_a + w·ṙ_b + w'(s)/blend_s·(r_b − r_a).
            let dw = 6.0 * s * (1.0 - s) / 0.1;
            let qd = (1.0 - w) * qda[j] + w * qdb[j] + dw * (qb[j] - qa[j]);
            assert!((r.q_rad[j] - q).abs() < 1e-9, "s = {s}, joint {j}");
            assert!((r.qd_rad_s[j] - qd).abs() < 1e-7, "s = {s}, joint {j}: {} vs {qd}", r.qd_rad_s[j]);
        }
    }
    // After the blend the old chunk no longer contributes.
    let tau = t_switch + 150 * MS;
    rig.run_until(tau);
    let r = rig.ex.reference_on_clock(tau).expect("a reference");
    let (mut qb, mut qdb) = ([0.0; 12], [0.0; 12]);
    spline_b.eval(tau as f64, &mut qb, &mut qdb);
    assert!(max_abs_diff(&r.q_rad, &qb) < 1e-9);
}

/// Monotone waypoints with plateaus and a steep step, on joint 0; the other joints ramp or stay.
fn monotone_chunk(hz: f64) -> PreparedChunk {
    let profile = [0.0, 0.01, 1.0, 1.01, 1.01, 1.01, 1.2, 1.25, 1.26, 1.5, 1.5, 1.5, 1.9, 1.91, 1.92, 2.4, 2.41];
    make_chunk(1, T0, hz, [0.0; TWO_ARM_JOINTS], [0.0; TWO_ARM_JOINTS], |step| {
        let mut q = [0.0; TWO_ARM_JOINTS];
        q[0] = profile[step];
        q[1] = -profile[step];
        q[2] = 0.05 * step as f64;
        q
    })
}

#[test]
fn the_hermite_reference_passes_every_waypoint_and_never_overshoots() {
    let hz = 30.0;
    let c = monotone_chunk(hz);
    let s = ChunkSpline::new(&c, 0.0, EndTangent::OneSided);
    let (mut q, mut qd) = ([0.0; 12], [0.0; 12]);
    for step in 0..=16 {
        s.eval(s.due_ns(step), &mut q, &mut qd);
        assert!(max_abs_diff(&q, s.waypoint(step)) < 1e-12, "waypoint {step} at its due time");
    }
    let mut worst_excess: f64 = 0.0;
    for k in 0..16 {
        let (p0, p1) = (s.waypoint(k), s.waypoint(k + 1));
        for i in 0..=200 {
            let tau = s.due_ns(k) + (s.due_ns(k + 1) - s.due_ns(k)) * i as f64 / 200.0;
            s.eval(tau, &mut q, &mut qd);
            for j in 0..3 {
                let (lo, hi) = (p0[j].min(p1[j]), p0[j].max(p1[j]));
                worst_excess = worst_excess.max(lo - q[j]).max(q[j] - hi);
            }
        }
    }
    assert!(worst_excess <= 1e-12, "left a waypoint interval by {worst_excess} rad");

    // The data is a real test: the plain mean-of-secants tangent at knot 1 (Catmull-Rom) dips below 0 in
    // segment 0 (value at u = 0.5 with m0 = 0: 0.5·p1 − 0.125·h·m1).
    let h = 1.0 / hz;
    let m1 = 0.5 * ((0.01 - 0.0) / h + (1.0 - 0.01) / h);
    let catmull_mid = 0.5 * 0.01 - 0.125 * h * m1;
    assert!(catmull_mid < -0.05, "an unlimited tangent would overshoot to {catmull_mid}");
    s.eval(s.due_ns(0) + 0.5 * (s.due_ns(1) - s.due_ns(0)), &mut q, &mut qd);
    assert!((0.0..=0.01).contains(&q[0]), "Fritsch–Carlson keeps it in [0, 0.01]: {}", q[0]);

    // Through the executor: after the blend the reference is the same spline (re-timed to start now).
    let config = ExecutorConfig::default();
    let mut rig = Rig::new(&config, [0.0; TWO_ARM_JOINTS]);
    rig.hold_then_run(10);
    let mut c = monotone_chunk(hz);
    c.t_obs_ns = rig.t_ns - 5 * MS;
    assert_eq!(rig.offer(&c), Ok(ChunkAccepted::Immediate));
    let start = rig.ex.active().expect("active").step0_tau_ns;
    for step in 3..=16 {
        let tau = start + (step as f64 * 1e9 / hz).round() as u64;
        let r = rig.ex.reference_on_clock(tau).expect("a reference");
        assert!(max_abs_diff(&r.q_rad, s.waypoint(step)) < 1e-6, "executor reference at waypoint {step}");
    }
}

#[test]
fn end_tangents_are_one_sided_in_async_and_zero_in_sync() {
    let hz = 30.0;
    let c = monotone_chunk(hz);
    let mut qd0 = [0.0; TWO_ARM_JOINTS];
    qd0[2] = 1.5; // step 0's tangent is the measured velocity, whatever the secant says
    let mut c_moving = c;
    c_moving.joints_at_obs.qd_rad_s = split(&qd0);
    let (mut q, mut qd) = ([0.0; 12], [0.0; 12]);
    for (end, expected_end_qd) in
        [(EndTangent::OneSided, [(2.41 - 2.4) * hz, -(2.41 - 2.4) * hz, 0.05 * hz]), (EndTangent::Zero, [0.0; 3])]
    {
        let s = ChunkSpline::new(&c_moving, 0.0, end);
        s.eval(s.end_ns(), &mut q, &mut qd);
        for j in 0..3 {
            assert!(
                (qd[j] - expected_end_qd[j]).abs() < 1e-9,
                "{end:?} joint {j}: {} vs {}",
                qd[j],
                expected_end_qd[j]
            );
            assert!((s.tangent(16)[j] - expected_end_qd[j]).abs() < 1e-9);
        }
        s.eval(0.0, &mut q, &mut qd);
        assert_eq!(qd[2], 1.5, "step 0 tangent = measured joint velocity");
        s.eval(s.end_ns() + 1e6, &mut q, &mut qd);
        assert_eq!((q[0], qd[0]), (2.41, 0.0), "beyond the last step: hold its waypoint at rest");
    }

    // The executor picks the tangent by mode.
    for (mode, expected) in [(ExecutionMode::Async, 0.05 * hz), (ExecutionMode::Sync, 0.0)] {
        let config = ExecutorConfig { mode, ..ExecutorConfig::default() };
        let mut rig = Rig::new(&config, [0.0; TWO_ARM_JOINTS]);
        rig.hold_then_run(10);
        let mut c = monotone_chunk(hz);
        c.t_obs_ns = rig.t_ns - 5 * MS;
        rig.offer(&c).expect("accepted");
        let end = rig.ex.active().expect("active").end_tau_ns;
        let r = rig.ex.reference_on_clock(end).expect("a reference");
        assert!((r.qd_rad_s[2] - expected).abs() < 1e-6, "{mode:?}: {} vs {expected}", r.qd_rad_s[2]);
    }
}

#[test]
fn the_async_trigger_fires_when_the_rule_says_and_once_per_need() {
    let config = ExecutorConfig::default();
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    let p95 = 150 * MS;
    rig.input.latency_p95_ns = Some(p95);
    let end = rig.ex.active().expect("active").end_tau_ns as f64;
    // (due time of the last step) − now < p95 + trigger_margin_s + blend_s, on the tick grid.
    let budget_ns = p95 as f64 + (0.05 + 0.1) * 1e9;
    let mut expected = rig.t_ns;
    while end - expected as f64 >= budget_ns {
        expected += TICK_NS;
    }
    let mut fired_at = None;
    while rig.t_ns <= expected + 20 * TICK_NS {
        let t = rig.t_ns;
        if rig.tick().request_inference {
            assert!(fired_at.is_none(), "requested twice: at {fired_at:?} and {t}");
            fired_at = Some(t);
            rig.input.inference_in_flight = true;
        }
    }
    assert_eq!(fired_at, Some(expected), "end at τ = {end}, budget {budget_ns} ns");
    assert!((end - expected as f64) < budget_ns && (end - (expected - TICK_NS) as f64) >= budget_ns);

    // The runner ends without a chunk (busy clears): after the 2-tick hand-off grace the need is asked again.
    rig.input.inference_in_flight = false;
    assert!(!rig.tick().request_inference, "one tick of grace for the hand-off poll");
    assert!(rig.tick().request_inference, "retry once the inference is over without a chunk");

    // Unknown latency: a new chunk is asked for at once.
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    rig.input.latency_p95_ns = None;
    assert!(rig.tick().request_inference);
}

#[test]
fn the_sync_trigger_fires_when_the_chunk_has_ended() {
    let config = ExecutorConfig { mode: ExecutionMode::Sync, ..ExecutorConfig::default() };
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    rig.input.latency_p95_ns = Some(10 * MS); // irrelevant in sync mode
    let end = rig.ex.active().expect("active").end_tau_ns;
    let expected = end.div_ceil(TICK_NS) * TICK_NS; // the first tick with τ ≥ end (τ = t here)
    let mut fired = Vec::new();
    while rig.t_ns <= end + 50 * MS {
        let t = rig.t_ns;
        if rig.tick().request_inference {
            fired.push(t);
            rig.input.inference_in_flight = true;
        }
    }
    assert_eq!(fired, vec![expected]);
    let r = rig.tick().reference.expect("holding the end");
    assert_eq!(r.qd_rad_s, [0.0; TWO_ARM_JOINTS], "sync decelerates to rest at its end");
}

#[test]
fn starvation_is_what_the_module_doc_defines() {
    // Async: starved from the first tick past the last due time, an inference in flight or not.
    let config = ExecutorConfig::default();
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    rig.input.latency_p95_ns = Some(100 * MS);
    let end = rig.ex.active().expect("active").end_tau_ns;
    let mut first_starved = None;
    while rig.t_ns <= end + 3 * TICK_NS {
        rig.input.inference_in_flight = true;
        let t = rig.t_ns;
        if rig.tick().starved && first_starved.is_none() {
            first_starved = Some(t);
        }
    }
    assert_eq!(first_starved, Some(end.div_ceil(TICK_NS) * TICK_NS + if end % TICK_NS == 0 { TICK_NS } else { 0 }));
    let t_obs = end - 40 * MS;
    let q_obs = rig.ex.reference_on_clock(t_obs).expect("held").q_rad;
    let late = from_rest_chunk(2, t_obs, 30.0, q_obs);
    assert!(matches!(rig.offer(&late), Ok(ChunkAccepted::Blend { .. })));
    assert!(!rig.tick().starved, "a newer chunk was accepted");

    // Sync: the chunk ended and the next inference is in flight: not starved. The runner finishes without a
    // chunk: starved, and it stays so while the retry is in flight (the need has failed once).
    let config = ExecutorConfig { mode: ExecutionMode::Sync, ..ExecutorConfig::default() };
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    let end = rig.ex.active().expect("active").end_tau_ns;
    loop {
        let t = rig.t_ns;
        let out = rig.tick();
        assert!(!out.starved, "at {t}");
        if out.request_inference {
            assert!(t >= end, "sync asks at the end");
            break;
        }
    }
    rig.input.inference_in_flight = true;
    for _ in 0..20 {
        assert!(!rig.tick().starved, "ended, the next inference in flight");
    }
    rig.input.inference_in_flight = false;
    assert!(!rig.tick().starved, "hand-off grace");
    let retry = rig.tick();
    assert!(retry.starved && retry.request_inference);
    rig.input.inference_in_flight = true;
    assert!(rig.ticks(10).starved, "still starved while the retry is served");
    let t_obs = rig.t_ns - 20 * MS;
    let c = from_rest_chunk(2, t_obs, 30.0, rig.q_sent);
    assert_eq!(rig.offer(&c), Ok(ChunkAccepted::Immediate));
    assert!(!rig.tick().starved);

    // Before the first chunk: waiting for the inference is not starvation; the runner never picking the request
    // up (0.1 s) or finishing without a chunk is.
    let config = ExecutorConfig::default();
    let mut rig = Rig::new(&config, q_hold());
    assert!(!rig.ticks(10).starved, "not in a run");
    let first = rig.hold_then_run(1);
    assert!(first.request_inference && !first.starved);
    let t_request = rig.t_ns - TICK_NS;
    let mut starved_at = None;
    while rig.t_ns < t_request + 200 * MS {
        let t = rig.t_ns;
        if rig.tick().starved && starved_at.is_none() {
            starved_at = Some(t);
        }
    }
    assert_eq!(starved_at, Some(t_request + 100 * MS), "a request nobody picked up");
    let mut rig = Rig::new(&config, q_hold());
    rig.hold_then_run(1);
    rig.input.inference_in_flight = true;
    assert!(!rig.ticks(100).starved, "0.5 s of inference in flight");
    rig.input.inference_in_flight = false;
    assert!(!rig.tick().starved);
    assert!(rig.tick().starved, "the inference ended without a chunk");
}

#[test]
fn sigma_pauses_freezes_the_reference_resumes_and_times_out() {
    let config = ExecutorConfig::default();
    // Every joint strictly monotone (a straight joint-space line), so "never past the frozen value" can be
    // read off the positions.
    let (mut rig, _) = running_with(&config, |t_obs| {
        make_chunk(1, t_obs, 30.0, q_hold(), [0.0; TWO_ARM_JOINTS], |step| {
            let mut q = q_hold();
            for (k, qk) in q.iter_mut().enumerate() {
                *qk += 0.005 * step as f64 * (1.0 + 0.1 * k as f64) * if k % 2 == 0 { 1.0 } else { -1.0 };
            }
            q
        })
    });
    rig.input.latency_p95_ns = Some(100 * MS);
    rig.input.inference_in_flight = true; // keep the trigger quiet
    rig.ticks(10);
    // Two projected ticks: the ramp starts at the second.
    rig.input.projected = true;
    assert_eq!(rig.tick().sigma, 1.0);
    let t_ramp = rig.t_ns;
    assert_eq!(rig.tick().sigma, 1.0);
    let mut last_tau = 0;
    let mut max_reference: Joints = [f64::NEG_INFINITY; TWO_ARM_JOINTS];
    let mut min_reference: Joints = [f64::INFINITY; TWO_ARM_JOINTS];
    for k in 1..=20 {
        let out = rig.tick();
        let expected = (1.0 - k as f64 * 0.05).max(0.0);
        assert!((out.sigma - expected).abs() < 1e-12, "tick {k} of the ramp: σ = {} vs {expected}", out.sigma);
        let r = out.reference.expect("following");
        for j in 0..TWO_ARM_JOINTS {
            max_reference[j] = max_reference[j].max(r.q_rad[j]);
            min_reference[j] = min_reference[j].min(r.q_rad[j]);
        }
        last_tau = out.tau_ns;
    }
    assert_eq!(rig.t_ns - TICK_NS, t_ramp + 100 * MS, "σ = 0 exactly 0.1 s after the ramp began");
    let frozen = rig.tick();
    assert_eq!(frozen.sigma, 0.0);
    assert_eq!(frozen.tau_ns, last_tau, "τ stopped");
    let frozen_q = frozen.reference.expect("a frozen reference").q_rad;
    assert_eq!(frozen.reference.expect("frozen").qd_rad_s, [0.0; TWO_ARM_JOINTS], "target velocity 0");
    // The reference during the ramp never went past where it froze: the frozen value is the extreme reached.
    for j in 0..TWO_ARM_JOINTS {
        let inside = (min_reference[j] - 1e-12..=max_reference[j] + 1e-12).contains(&frozen_q[j]);
        let at_extreme =
            (frozen_q[j] - max_reference[j]).abs() < 1e-12 || (frozen_q[j] - min_reference[j]).abs() < 1e-12;
        assert!(
            inside && at_extreme,
            "joint {j}: frozen {} vs [{}, {}]",
            frozen_q[j],
            min_reference[j],
            max_reference[j]
        );
    }
    for _ in 0..10 {
        let out = rig.tick();
        assert_eq!((out.tau_ns, out.reference.expect("frozen").q_rad), (last_tau, frozen_q));
    }

    // Ten unprojected ticks: the ramp back up starts at the tenth and reaches 1 after 0.1 s.
    rig.input.projected = false;
    for _ in 0..9 {
        assert_eq!(rig.tick().sigma, 0.0);
    }
    assert_eq!(rig.tick().sigma, 0.0, "the tenth unprojected tick starts the ramp");
    for k in 1..=20 {
        let out = rig.tick();
        assert!((out.sigma - (k as f64 * 0.05).min(1.0)).abs() < 1e-12, "resume tick {k}: {}", out.sigma);
    }
    assert!(rig.tick().tau_ns > last_tau);

    // At σ = 0 for max_pause_s (0.5 s) the chunk is dropped: pause_timeout, hold, ask for a new observation.
    rig.input.projected = true;
    rig.ticks(2);
    let mut t_zero = None;
    let mut timeout_at = None;
    while rig.t_ns < T0 + 60_000 * MS && timeout_at.is_none() {
        let t = rig.t_ns;
        let out = rig.tick();
        if out.sigma == 0.0 && t_zero.is_none() {
            t_zero = Some(t);
        }
        if out.pause_timeout {
            timeout_at = Some(t);
            assert_eq!(out.reference, None, "the arm holds");
            assert!(out.request_inference, "a new observation at rest");
            assert_eq!(out.sigma, 1.0);
        }
    }
    let t_zero = t_zero.expect("σ reached 0");
    assert_eq!(timeout_at, Some(t_zero + 500 * MS));
    assert_eq!(rig.ex.active(), None);
}

#[test]
fn speed_scale_half_halves_the_chunk_clock_rate() {
    let config = ExecutorConfig { speed_scale: 0.5, ..ExecutorConfig::default() };
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    rig.input.latency_p95_ns = Some(100 * MS);
    rig.input.inference_in_flight = true;
    rig.ticks(40);
    let a = rig.tick();
    let b = rig.tick();
    assert_eq!(b.tau_ns - a.tau_ns, TICK_NS / 2, "τ̇ = 0.5");
    let r = b.reference.expect("following");
    // Target = r(τ + τ̇·T_la) and τ̇·ṙ there: look 10 ms ahead on the chunk clock, half the chunk's velocity.
    let on_clock = rig.ex.reference_on_clock(b.tau_ns + 10 * MS).expect("a reference");
    assert!(max_abs_diff(&r.q_rad, &on_clock.q_rad) < 1e-12);
    for j in 0..TWO_ARM_JOINTS {
        assert!((r.qd_rad_s[j] - 0.5 * on_clock.qd_rad_s[j]).abs() < 1e-12);
    }
    assert!(on_clock.qd_rad_s.iter().any(|v| v.abs() > 0.1), "the test has motion to halve");

    assert!(rig.ex.set_speed_scale(0.05).is_err_and(|e| e.key == "executor.speed_scale"));
    rig.ex.set_speed_scale(1.0).expect("in range");
    rig.ticks(11); // 0.5 → 1.0 at 1/pause_ramp_s: 50 ms
    let c = rig.tick();
    let d = rig.tick();
    assert_eq!(d.tau_ns - c.tau_ns, TICK_NS, "full speed after the ramp");
    assert_eq!(rig.ex.speed_scale(), 1.0);
}

#[test]
fn ensemble_mode_combines_overlapping_chunks_with_adaptive_weights() {
    let config = ExecutorConfig { mode: ExecutionMode::Ensemble, ..ExecutorConfig::default() };
    let hz = 40.0;
    let mut rig = Rig::new(&config, [0.0; TWO_ARM_JOINTS]);
    rig.hold_then_run(10);
    let t_request = rig.t_ns - TICK_NS;
    rig.input.inference_in_flight = true;
    rig.ticks(4);
    // Chunk A moves joint 0 by 0.01 rad per step, gripper open.
    let mut a = make_chunk(1, rig.t_ns - 10 * MS, hz, [0.0; 12], [0.0; 12], |j| {
        let mut q = [0.0; 12];
        q[0] = 0.01 * j as f64;
        q
    });
    a.t_trigger_ns = t_request;
    assert_eq!(rig.offer(&a), Ok(ChunkAccepted::Immediate));
    let a_start = rig.t_ns;
    rig.input.inference_in_flight = false;
    let out = rig.tick();
    assert!(!out.request_inference, "A's first step is not due yet");
    rig.input.inference_in_flight = true;
    rig.run_until(a_start + 40 * MS);
    // Chunk B, observed 2 steps into A (rows align: A's row r is B's row r − 2), moves joints 0 and 1, gripper
    // closed from its row 4 on.
    let b_obs = a_start + 50 * MS;
    rig.run_until(b_obs + 20 * MS);
    let qa2 = [0.02, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut b = make_chunk(2, b_obs, hz, qa2, [0.0; 12], |j| {
        let mut q = qa2;
        q[0] += 0.01 * j as f64;
        q[1] += 0.01 * j as f64;
        q
    });
    b.gripper[0] = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!(matches!(rig.offer(&b), Ok(ChunkAccepted::Blend { .. })), "the arm is moving");
    rig.input.inference_in_flight = false;
    // Every action step: B's first step is due at b_obs + 25 ms, already past: ask now.
    assert!(rig.tick().request_inference);
    rig.input.inference_in_flight = true;

    // At A's row 6 (B's row 4): weights exp(α·cos) with cos(Δ_A, Δ_B) = 1/√2, the newest (B) exp(α).
    let tau = a_start + 6 * 25 * MS;
    let r = rig.ex.reference_on_clock(tau).expect("a reference");
    let w_a = (0.1 * std::f64::consts::FRAC_1_SQRT_2).exp();
    let w_b = 0.1f64.exp();
    let q0 = (w_a * 0.06 + w_b * (0.02 + 0.04)) / (w_a + w_b);
    let q1 = (w_a * 0.0 + w_b * 0.04) / (w_a + w_b);
    assert!((r.q_rad[0] - q0).abs() < 1e-12, "{} vs {q0}", r.q_rad[0]);
    assert!((r.q_rad[1] - q1).abs() < 1e-12, "{} vs {q1}", r.q_rad[1]);
    // Gripper: A open (1), B closed (0): w_a/(w_a + w_b) = 0.4926 < 0.5 → closed after re-thresholding; the
    // right gripper is open in both.
    assert!(w_a / (w_a + w_b) < 0.5 && w_a / (w_a + w_b) > 0.49);
    assert_eq!(r.gripper, [0.0, 1.0]);
    // One row earlier B's gripper is still open: open.
    let r3 = rig.ex.reference_on_clock(a_start + 5 * 25 * MS).expect("a reference");
    assert_eq!(r3.gripper, [1.0, 1.0]);

    // A third chunk evicts A (K = 2): then only B and C take part.
    let c_obs = b_obs + 25 * MS;
    rig.run_until(c_obs + 10 * MS);
    let qb1 = [0.03, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let c = make_chunk(3, c_obs, hz, qb1, [0.0; 12], |j| {
        let mut q = qb1;
        q[1] += 0.01 * j as f64;
        q
    });
    assert!(matches!(rig.offer(&c), Ok(ChunkAccepted::Blend { .. })));
    let r = rig.ex.reference_on_clock(tau).expect("a reference");
    // At τ: B's row 4, C's row 3; Δ_B = (0.01, 0.01), Δ_C = (0, 0.01): cos = 1/√2 again.
    let q0 = (w_a * 0.06 + w_b * 0.03) / (w_a + w_b);
    let q1 = (w_a * 0.04 + w_b * (0.01 + 0.03)) / (w_a + w_b);
    assert!((r.q_rad[0] - q0).abs() < 1e-12 && (r.q_rad[1] - q1).abs() < 1e-12, "{:?}", &r.q_rad[..2]);
}

#[test]
fn a_transient_stop_holds_the_clock_and_resumes_from_a_fresh_observation() {
    let config = ExecutorConfig::default();
    let (mut rig, _) = running_with_first_chunk(&config, 30.0);
    rig.input.latency_p95_ns = Some(100 * MS);
    rig.input.inference_in_flight = true;
    rig.ticks(20);
    rig.input.running = false;
    let stopped = rig.tick();
    assert_eq!(stopped.reference, None);
    let tau = stopped.tau_ns;
    let later = rig.ticks(100);
    assert_eq!(later.tau_ns, tau, "τ held during the stop");
    assert!(!later.starved, "the chunk has not ended on the chunk clock");
    rig.input.running = true;
    let resumed = rig.tick();
    assert!(resumed.request_inference, "a fresh observation at once");
    assert_eq!((resumed.reference, resumed.starved), (None, false));
    assert_eq!(rig.ex.active(), None, "the plan from before the stop is dropped");
    assert!(rig.ex.in_run());
}

#[test]
fn bad_configs_name_their_key() {
    let e = Executor::new(&ExecutorConfig { ensemble_k: 0, ..ExecutorConfig::default() }, TICK_S).expect_err("K = 0");
    assert_eq!(e.key, "executor.ensemble_k");
    let e = Executor::new(&ExecutorConfig { rest_threshold_rad: 3e-3, ..ExecutorConfig::default() }, TICK_S)
        .expect_err("rest ≥ still");
    assert_eq!(e.key, "executor.rest_threshold_rad");
    let e = Executor::new(&ExecutorConfig::default(), 0.0).expect_err("tick 0");
    assert!(e.to_string().contains("tick"), "{e}");
}
