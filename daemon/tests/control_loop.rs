//! The full control loop in simulated time against the in-process hil_mock arms: start-up, chunk switches and their seams, rejections, and the chunk clock's pause.

use hvla_daemon::config::Config;
use hvla_daemon::control::sim::{SimRig, joint_chunk};
use hvla_daemon::control::{JOINTS, TickRecord};
use hvla_hil_mock::faults::{ArmName, FaultSchedule};
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::supervisor::{Motion, State};

const ACTION_HZ: f64 = 30.0;

fn rig_at(q_left: [f64; 6], q_right: [f64; 6]) -> SimRig {
    let config = Config::default_in_process();
    let mut world = WorldConfig::default();
    world.left.initial_q_rad = q_left;
    world.right.initial_q_rad = q_right;
    SimRig::new(&config, world, FaultSchedule::default()).expect("the simulated rig starts")
}

/// A pose away from every limit, both arms (the right mirrored).
const READY_LEFT: [f64; 6] = [0.0, 0.8, -0.9, 0.0, 0.5, 0.0];
const READY_RIGHT: [f64; 6] = [0.0, 0.8, -0.9, 0.0, 0.5, 0.0];

/// Commanded jerk per tick from the unquantized commands (third backward difference / dt³), rad/s³.
struct JerkMeter {
    dt_s: f64,
    history: Vec<[f64; JOINTS]>,
    motions: Vec<Motion>,
    max_rad_s3: f64,
    max_tick: usize,
    excluded: usize,
}

impl JerkMeter {
    fn new(dt_s: f64) -> Self {
        JerkMeter { dt_s, history: Vec::new(), motions: Vec::new(), max_rad_s3: 0.0, max_tick: 0, excluded: 0 }
    }

    fn add(&mut self, rec: &TickRecord) {
        self.history.push(rec.q_cmd_rad);
        self.motions.push(rec.motion);
        let n = self.history.len();
        if n < 4 {
            return;
        }
        // A relaxed or projected tick is allowed to exceed (counted); the SPEC excludes them from the jerk metric.
        if rec.flags.jerk_relaxed || rec.flags.projected {
            self.excluded += 1;
            return;
        }
        // A protective stop (the starvation after a chunk's end) runs at stop_jerk = 2·j_max (SPEC §5): its ticks
        // are measured against that, everything else against j_max.
        let scale = if self.motions[n - 4..].contains(&Motion::Stop) { 0.5 } else { 1.0 };
        let h = &self.history;
        for k in 0..JOINTS {
            let j = scale * (h[n - 1][k] - 3.0 * h[n - 2][k] + 3.0 * h[n - 3][k] - h[n - 4][k]) / self.dt_s.powi(3);
            if j.abs() > self.max_rad_s3 {
                self.max_rad_s3 = j.abs();
                self.max_tick = n;
            }
        }
    }
}

#[test]
fn start_up_from_the_rest_pose_moves_no_joint_more_than_10_mrad_before_holding() {
    let mut rig = rig_at([0.0; 6], [0.0; 6]);
    let start = [
        rig.pacer.world().follower(ArmName::Left).expect("left").q_rad,
        rig.pacer.world().follower(ArmName::Right).expect("right").q_rad,
    ];
    rig.tick(Some(hvla_safety::supervisor::OperatorCommand::Start));
    let mut max_dev: f64 = 0.0;
    let mut ticks = 0;
    while rig.ctl.state() != State::Holding {
        rig.tick(None);
        ticks += 1;
        assert!(ticks < 2000, "not Holding after 10 s: {:?}", rig.ctl.state());
        for (i, arm) in [ArmName::Left, ArmName::Right].into_iter().enumerate() {
            let q = rig.pacer.world().follower(arm).expect("follower").q_rad;
            for j in 0..6 {
                max_dev = max_dev.max((q[j] - start[i][j]).abs());
            }
        }
    }
    assert!(max_dev <= 0.01, "a joint moved {max_dev} rad before Holding");
    // And holding keeps it there.
    for _ in 0..200 {
        rig.tick(None);
    }
    let q = rig.pacer.world().follower(ArmName::Left).expect("left").q_rad;
    let dev = (0..6).map(|j| (q[j] - start[0][j]).abs()).fold(0.0, f64::max);
    assert!(dev <= 0.01, "holding drifted {dev} rad");
    assert_eq!(rig.ctl.state(), State::Holding);
}

/// J1 of both arms sweeping `amplitude` rad from `q0` over `duration_s`, starting at `t_start_s` (smooth: a
/// cosine ramp), other joints fixed.
fn sweep(q0: [f64; JOINTS], t_start_s: f64, duration_s: f64, amplitude: f64) -> impl Fn(f64) -> [f64; JOINTS] {
    move |t| {
        let s = ((t - t_start_s) / duration_s).clamp(0.0, 1.0);
        let w = 0.5 - 0.5 * (std::f64::consts::PI * s).cos();
        let mut q = q0;
        q[0] += amplitude * w;
        q[6] -= amplitude * w;
        q
    }
}

fn running_rig() -> SimRig {
    let mut rig = rig_at(READY_LEFT, READY_RIGHT);
    rig.enable_and_run().expect("running");
    rig
}

#[test]
fn a_chunk_after_a_hold_is_retimed_without_a_skip_and_within_the_jerk_limit() {
    let mut rig = running_rig();
    assert!(rig.trigger.requests.load(std::sync::atomic::Ordering::Relaxed) >= 1, "entering Running asks");
    let hold = *rig.ctl.q_sent_rad();
    // The observation was taken 80 ms ago, the arm still; its chunk starts moving at once.
    let t_obs = rig.now_ns() - 80_000_000;
    let t_obs_s = t_obs as f64 * 1e-9;
    let chunk = joint_chunk(t_obs, ACTION_HZ, 1.0, sweep(hold, t_obs_s, 16.0 / ACTION_HZ, 0.15));
    rig.publish(&chunk);
    let mut meter = JerkMeter::new(0.005);
    let first = rig.tick(None);
    meter.add(&first);
    assert!(first.flags.chunk_accepted, "{:?}", first.chunk_rejection);
    // No skip: re-timed from now, so the first command is still at the hold (the reference starts at step 0).
    let jump = (0..JOINTS).map(|k| (first.q_cmd_rad[k] - hold[k]).abs()).fold(0.0, f64::max);
    assert!(jump < 1e-3, "the first command jumped {jump} rad from the hold");
    let mut moved: f64 = 0.0;
    for _ in 0..200 {
        let r = rig.tick(None);
        meter.add(&r);
        moved = moved.max((r.q_cmd_rad[0] - hold[0]).abs());
    }
    // The whole sweep was executed (re-timed, not cut by the 80 ms it was late).
    assert!(moved > 0.14, "J1 moved only {moved} rad of 0.15");
    assert!(meter.max_rad_s3 <= 50.0 * (1.0 + 1e-6), "jerk {} rad/s³ at tick {}", meter.max_rad_s3, meter.max_tick);
}

#[test]
fn a_chunk_after_a_move_then_stop_is_rejected_as_stale() {
    let mut rig = running_rig();
    let hold = *rig.ctl.q_sent_rad();
    let t_a = rig.now_ns();
    let a = joint_chunk(t_a, ACTION_HZ, 1.0, sweep(hold, t_a as f64 * 1e-9, 0.4, 0.1));
    rig.publish(&a);
    let r = rig.tick(None);
    assert!(r.flags.chunk_accepted);
    // B was observed while A moved the arm (t_a + 0.3 s) but arrives once the arm has stopped (t_a + 0.75 s).
    while rig.now_ns() < t_a + 750_000_000 {
        rig.tick(None);
    }
    let speed = rig.ctl.record().qd_cmd_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(speed < 1e-3, "the arm should have stopped: {speed} rad/s");
    let t_b = t_a + 300_000_000;
    let q_at_b = *rig.ctl.q_sent_rad();
    let b = joint_chunk(t_b, ACTION_HZ, 1.0, sweep(q_at_b, t_b as f64 * 1e-9, 0.4, 0.1));
    rig.publish(&b);
    let r = rig.tick(None);
    assert_eq!(r.chunk_rejection, Some("stale_chunk"), "{r:?}");
    assert!(rig.ctl.counters().chunks_rejected >= 1);
}

#[test]
fn a_late_chunk_after_the_old_one_ended_and_overlapping_chunks_blend_within_the_jerk_limit() {
    for late in [false, true] {
        let mut rig = running_rig();
        let hold = *rig.ctl.q_sent_rad();
        let t_a = rig.now_ns();
        let dur = 16.0 / ACTION_HZ;
        // A keeps moving to its end (no stop inside): its end tangent is non-zero (async).
        let path = |q0: [f64; JOINTS], t0: f64| {
            move |t: f64| {
                let mut q = q0;
                q[0] += 0.3 * (t - t0).max(0.0);
                q[6] -= 0.3 * (t - t0).max(0.0);
                q
            }
        };
        let a = joint_chunk(t_a, ACTION_HZ, 1.0, path(hold, t_a as f64 * 1e-9));
        rig.publish(&a);
        let mut meter = JerkMeter::new(0.005);
        meter.add(&rig.tick(None));
        // B: observed 0.3 s into A, arriving either while A runs (overlap) or 30 ms after A's last step.
        let t_b = t_a + 300_000_000;
        let arrive = if late { t_a + (dur * 1e9) as u64 + 30_000_000 } else { t_a + 400_000_000 };
        while rig.now_ns() < arrive {
            meter.add(&rig.tick(None));
        }
        let b = joint_chunk(t_b, ACTION_HZ, 1.0, path(hold, t_a as f64 * 1e-9));
        rig.publish(&b);
        let r = rig.tick(None);
        meter.add(&r);
        assert!(r.flags.chunk_accepted, "late={late}: {:?}", r.chunk_rejection);
        let mut switched = r.switched_to.is_some();
        for _ in 0..150 {
            let r = rig.tick(None);
            switched |= r.switched_to.is_some();
            meter.add(&r);
        }
        assert!(switched, "late={late}: no switch reported");
        assert!(
            meter.max_rad_s3 <= 50.0 * (1.0 + 1e-6),
            "late={late}: jerk {} rad/s³ at tick {} ({} ticks excluded)",
            meter.max_rad_s3,
            meter.max_tick,
            meter.excluded
        );
    }
}

#[test]
fn chunks_from_the_future_and_older_than_the_active_one_are_rejected() {
    let mut rig = running_rig();
    let hold = *rig.ctl.q_sent_rad();
    let now = rig.now_ns();
    let future = joint_chunk(now + 50_000_000, ACTION_HZ, 1.0, |_| hold);
    rig.publish(&future);
    assert_eq!(rig.tick(None).chunk_rejection, Some("stale_chunk"));
    let t_a = rig.now_ns() - 20_000_000;
    rig.publish(&joint_chunk(t_a, ACTION_HZ, 1.0, |_| hold));
    assert!(rig.tick(None).flags.chunk_accepted);
    rig.publish(&joint_chunk(t_a - 10_000_000, ACTION_HZ, 1.0, |_| hold));
    assert_eq!(rig.tick(None).chunk_rejection, Some("stale_chunk"), "older than the active one");
    rig.publish(&joint_chunk(t_a, ACTION_HZ, 1.0, |_| hold));
    assert_eq!(rig.tick(None).chunk_rejection, Some("stale_chunk"), "as old as the active one");
    // Too old: now ≥ t_obs + 15/action_hz.
    let too_old = rig.now_ns() - 510_000_000;
    rig.publish(&joint_chunk(too_old, ACTION_HZ, 1.0, |_| hold));
    assert_eq!(rig.tick(None).chunk_rejection, Some("stale_chunk"));
    assert_eq!(rig.ctl.counters().chunks_rejected, 4);
}

#[test]
fn a_projection_episode_pauses_and_resumes_the_chunk_clock_without_running_past_the_frozen_reference() {
    // A stretched-out pose, J1 swung fast: the TCP speed cap (0.5 m/s) binds, the chunk clock pauses.
    let reach = [0.0, 1.6, -0.6, 0.0, 0.0, 0.0];
    let mut rig = rig_at(reach, reach);
    rig.enable_and_run().expect("running");
    let hold = *rig.ctl.q_sent_rad();
    let t_a = rig.now_ns();
    let fast = move |t: f64| {
        let s = (t - t_a as f64 * 1e-9).max(0.0);
        let mut q = hold;
        q[0] += 1.4 * s;
        q[6] -= 1.4 * s;
        q
    };
    rig.publish(&joint_chunk(t_a, ACTION_HZ, 1.0, fast));
    let mut paused_at: Option<(usize, [f64; JOINTS])> = None;
    let mut min_sigma: f64 = 1.0;
    let mut resumed = false;
    let mut overshoot: f64 = 0.0;
    for k in 0..140 {
        let r = rig.tick(None);
        min_sigma = min_sigma.min(r.sigma);
        if r.sigma == 0.0 && paused_at.is_none() {
            paused_at = Some((k, r.reference_rad));
        }
        if let Some((_, frozen)) = paused_at {
            if r.sigma == 0.0 {
                // The left J1 moves +, the right J1 −: neither may pass its frozen reference.
                overshoot = overshoot.max(r.q_cmd_rad[0] - frozen[0]).max(frozen[6] - r.q_cmd_rad[6]);
            } else if r.sigma > 0.0 {
                resumed = true;
            }
        }
    }
    assert!(rig.ctl.counters().projected_ticks > 0, "the TCP cap never bound");
    assert!(min_sigma < 1.0, "σ never dropped");
    assert!(paused_at.is_some(), "σ never reached 0 (min {min_sigma})");
    assert!(resumed, "σ never ramped back up");
    assert!(overshoot <= 1e-6, "a joint ran {overshoot} rad past the frozen reference");
    assert!(matches!(rig.ctl.record().motion, Motion::Track | Motion::Stop));
}

#[test]
fn the_same_run_in_simulated_time_gives_bit_identical_commands() {
    let run = || {
        let mut rig = running_rig();
        let hold = *rig.ctl.q_sent_rad();
        let t_a = rig.now_ns() - 30_000_000;
        rig.publish(&joint_chunk(t_a, ACTION_HZ, 0.0, sweep(hold, t_a as f64 * 1e-9, 0.5, 0.2)));
        (0..300).map(|_| rig.tick(None).q_cmd_rad).collect::<Vec<_>>()
    };
    let (a, b) = (run(), run());
    assert_eq!(a.len(), b.len());
    let moved = (a[299][0] - a[0][0]).abs();
    assert!(moved > 0.1, "the chunk should have moved J1 ({moved} rad)");
    for (k, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!(x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()), "tick {k} differs: {x:?} vs {y:?}");
    }
}
