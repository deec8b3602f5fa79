//! A counting allocator proves the executor's per-tick calls (`record_sent`, `offer`, `step`, `clear`,
//! `set_speed_scale`, `reference_on_clock`) allocate nothing (SPEC §5 allocation rule), over 20 simulated seconds
//! per mode with switches, blends, rejections of every kind, pauses, a pause timeout, a transient stop and a clear.

use std::hint::black_box;

use hvla_daemon::executor::{
    ChunkAccepted, ChunkRejection, ExecutionMode, Executor, ExecutorConfig, ExecutorInput, TWO_ARM_JOINTS,
};
use hvla_policy::handoff::PreparedChunk;

mod counting_alloc;

use counting_alloc::{CountingAllocator, allocations_in};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

const MS: u64 = 1_000_000;
const TICK_NS: u64 = 5 * MS;
const T0: u64 = 1_000 * MS;
const HZ: f64 = 30.0;

type Joints = [f64; TWO_ARM_JOINTS];

fn at(t_s: f64) -> u64 {
    T0 + (t_s * 1e9) as u64
}

/// A chunk from `q_start` along slow sines (the shape of a smooth task motion).
fn chunk(seq: u64, t_obs_ns: u64, q_start: &Joints) -> PreparedChunk {
    let mut c = PreparedChunk::EMPTY;
    c.seq = seq;
    c.obs_id = seq;
    c.t_obs_ns = t_obs_ns;
    c.action_hz = HZ;
    let t = (t_obs_ns - T0) as f64 * 1e-9;
    let shape = |s: f64, j: usize| 0.3 * (2.0 * std::f64::consts::PI * 0.3 * s + 0.4 * j as f64).sin();
    for arm in 0..2 {
        for i in 0..6 {
            let j = arm * 6 + i;
            c.joints_at_obs.q_rad[arm][i] = q_start[j];
            for step in 1..=16 {
                c.q_rad[arm][step - 1][i] = q_start[j] + shape(t + step as f64 / HZ, j) - shape(t, j);
            }
        }
        for step in 0..16 {
            c.gripper[arm][step] = if (seq + step as u64) % 7 < 4 { 1.0 } else { 0.0 };
        }
    }
    c
}

#[derive(Default, Debug)]
struct Seen {
    immediate: u32,
    blend: u32,
    moved_then_stopped: u32,
    too_old: u32,
    not_newer: u32,
    future: u32,
    invalid: u32,
    not_running: u32,
    pause_timeouts: u32,
    switches: u32,
    requests: u32,
    starved_ticks: u32,
}

impl Seen {
    fn count(&mut self, r: &Result<ChunkAccepted, ChunkRejection>) {
        match r {
            Ok(ChunkAccepted::Immediate) => self.immediate += 1,
            Ok(ChunkAccepted::Blend { .. }) => self.blend += 1,
            Err(ChunkRejection::MovedThenStopped { .. }) => self.moved_then_stopped += 1,
            Err(ChunkRejection::TooOld { .. }) => self.too_old += 1,
            Err(ChunkRejection::NotNewer { .. }) => self.not_newer += 1,
            Err(ChunkRejection::FromFuture { .. }) => self.future += 1,
            Err(ChunkRejection::Invalid { .. }) => self.invalid += 1,
            Err(ChunkRejection::NotRunning { .. }) => self.not_running += 1,
            Err(_) => {}
        }
    }
}

/// 20 simulated seconds of one mode: a runner with 80 ms latency (one 700 ms query), projection episodes, a
/// transient stop mid-motion with a stale hand-off during it, injected bad chunks, a clear and a new run.
fn scenario(ex: &mut Executor, seen: &mut Seen) {
    let mut q_sent: Joints = [0.1; TWO_ARM_JOINTS];
    let mut input = ExecutorInput::default();
    let mut pending: Option<(u64, PreparedChunk)> = None;
    let mut seq = 0u64;
    let mut slow_query_done = false;
    let mut stop_from: Option<u64> = None;
    let mut last_accepted_t_obs = 0u64;
    let mut t = T0;
    while t < at(20.0) {
        input.t_ns = t;
        let stop_active = stop_from.is_some_and(|s| t >= s && t < s + 600 * MS);
        let cleared_pause = t >= at(13.0) && t < at(13.2);
        input.running = t >= at(0.2) && !stop_active && !cleared_pause;
        input.projected = (t >= at(3.0) && t < at(3.15)) || (t >= at(5.0) && t < at(5.8));
        input.latency_p95_ns = if t >= at(1.0) { Some(80 * MS) } else { None };
        input.inference_in_flight = pending.is_some();

        // The runner hands off; from 7 s, 150 ms after an accepted chunk (mid-motion) a transient stop begins,
        // and the runner's hand-offs are lost until the stale one below has been offered.
        if let Some((due, c)) = pending
            && t >= due
        {
            pending = None;
            if stop_from.is_none_or(|s| t >= s + 300 * MS) {
                let r = ex.offer(&c, t);
                if r.is_ok() {
                    last_accepted_t_obs = c.t_obs_ns;
                    if stop_from.is_none() && t >= at(7.0) {
                        stop_from = Some(t + 150 * MS);
                    }
                }
                seen.count(&r);
            }
        }
        // Injected hand-offs.
        if t == at(11.0) {
            let mut bad = chunk(1_000, t - 20 * MS, &q_sent);
            bad.action_hz = f64::NAN;
            seen.count(&ex.offer(&bad, t));
            seen.count(&ex.offer(&chunk(1_001, t + MS, &q_sent), t));
            seen.count(&ex.offer(&chunk(1_002, last_accepted_t_obs, &q_sent), t));
        }
        if let Some(s) = stop_from
            && t == s + 300 * MS
        {
            // Observed while moving, handed off after the stop brought the arm to rest.
            seen.count(&ex.offer(&chunk(2_000, s - 40 * MS, &q_sent), t));
        }
        if t == at(13.0) {
            ex.clear();
            seen.count(&ex.offer(&chunk(3_000, t - 20 * MS, &q_sent), t));
        }
        if t == at(15.0) {
            assert!(ex.set_speed_scale(0.5).is_ok());
        }
        if t == at(17.0) {
            assert!(ex.set_speed_scale(1.0).is_ok());
        }

        let out = *ex.step(&input);
        if out.request_inference {
            seen.requests += 1;
            seq += 1;
            let latency = if t >= at(9.0) && !slow_query_done {
                slow_query_done = true;
                700 * MS
            } else {
                80 * MS
            };
            let mut c = chunk(seq, t + 10 * MS, &q_sent);
            c.t_trigger_ns = t;
            pending = Some((t + latency, c));
        }
        seen.pause_timeouts += u32::from(out.pause_timeout);
        seen.switches += u32::from(out.switched_to.is_some());
        seen.starved_ticks += u32::from(out.starved);
        black_box(ex.reference_on_clock(out.tau_ns));

        if let Some(r) = out.reference {
            q_sent = r.q_rad;
        }
        ex.record_sent(t, &q_sent);
        t += TICK_NS;
    }
}

#[test]
fn executor_ticks_allocate_nothing_in_any_mode() {
    assert!(allocations_in(|| drop(black_box(vec![0u8; 16]))) >= 1, "the counting allocator is installed");
    for mode in [ExecutionMode::Async, ExecutionMode::Sync, ExecutionMode::Ensemble] {
        let config = ExecutorConfig { mode, ..ExecutorConfig::default() };
        let mut ex = Executor::new(&config, 0.005).expect("default config");
        let mut seen = Seen::default();
        let n = allocations_in(|| scenario(&mut ex, &mut seen));
        assert_eq!(n, 0, "{mode:?}: {n} allocations over 4000 ticks ({seen:?})");
        // The run went through every path it claims to.
        assert!(seen.immediate >= 2 && seen.switches >= 5 && seen.requests >= 10, "{mode:?}: {seen:?}");
        if mode != ExecutionMode::Sync {
            assert!(seen.blend >= 5, "{mode:?}: {seen:?}");
        }
        let rejections = [
            seen.moved_then_stopped,
            seen.too_old,
            seen.not_newer,
            seen.future,
            seen.invalid,
            seen.not_running,
            seen.pause_timeouts,
        ];
        assert!(rejections.iter().all(|&n| n >= 1), "{mode:?}: {seen:?}");
    }
}
