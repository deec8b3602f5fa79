//! Tick compute of the full control loop, both arms (drain → supervisor → executor → Ruckig → projection → TX
//! encode), against the in-process hil_mock arms in simulated time; and the prepared-chunk hand-off → first command
//! using it. Only `ControlLoop::tick` is timed (the simulated world steps outside the timed window).
//!
//! `cargo bench -p hvla-daemon --bench tick` (`-- --ticks N` for more samples). Figures go in BENCHMARKS.md.

use std::time::Instant;

use hvla_daemon::config::Config;
use hvla_daemon::control::JOINTS;
use hvla_daemon::control::pacer::Pacer;
use hvla_daemon::control::sim::{SimRig, joint_chunk};
use hvla_drivers::time::MonoTime;
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::supervisor::{OperatorCommand, State};

struct Samples {
    name: &'static str,
    us: Vec<f64>,
}

impl Samples {
    fn report(&mut self) {
        if self.us.is_empty() {
            println!("{:<44} no samples", self.name);
            return;
        }
        self.us.sort_by(f64::total_cmp);
        let p = |q: f64| self.us[((q * self.us.len() as f64).ceil() as usize).clamp(1, self.us.len()) - 1];
        println!(
            "{:<44} n {:>6}  p50 {:>7.1} µs  p90 {:>7.1}  p99 {:>7.1}  p99.9 {:>7.1}  max {:>7.1}",
            self.name,
            self.us.len(),
            p(0.5),
            p(0.9),
            p(0.99),
            p(0.999),
            p(1.0)
        );
    }
}

fn main() {
    let mut ticks_wanted = 6000usize;
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--ticks")
        && let Some(n) = args.get(i + 1).and_then(|s| s.parse().ok())
    {
        ticks_wanted = n;
    }
    let config = Config::default_in_process();
    let mut world = WorldConfig::default();
    let reach = [0.0, 1.6, -0.6, 0.0, 0.0, 0.0];
    world.left.initial_q_rad = reach;
    world.right.initial_q_rad = reach;
    let mut rig = SimRig::new(&config, world, FaultSchedule::default()).expect("the simulated rig starts");
    rig.enable_and_run().expect("running");
    let period = rig.period_ns();
    let mut deadline = rig.now_ns();
    let mut all = Samples { name: "tick, all (Running, both arms)", us: Vec::new() };
    let mut bypass = Samples { name: "tick, projection bypassed", us: Vec::new() };
    let mut projected = Samples { name: "tick, projected (clarabel solve)", us: Vec::new() };
    let mut handoff_ticks = Vec::new();
    let mut n = 0u64;
    while all.us.len() < ticks_wanted {
        // A new chunk every 0.25 s.
        let t_obs = rig.now_ns() - 20_000_000;
        let base = *rig.ctl.q_sent_rad();
        // Groups of four chunks (1 s): slow, then fast enough that the TCP speed cap binds; the direction flips
        // every two groups so J1 stays inside its limits.
        let speed = if (n / 4) % 2 == 1 { 1.4 } else { 0.3 };
        let sign = if (n / 8).is_multiple_of(2) { 1.0 } else { -1.0 };
        let t0 = t_obs as f64 * 1e-9;
        let chunk = joint_chunk(t_obs, 30.0, 1.0, move |t| {
            let mut q: [f64; JOINTS] = base;
            let s = (t - t0).max(0.0);
            q[0] += sign * speed * s;
            q[6] -= sign * speed * s;
            q
        });
        let seq = rig.publish(&chunk);
        n += 1;
        let mut waiting = true;
        for k in 0..50 {
            deadline += period;
            let now = rig.pacer.wait_until(MonoTime::from_nanos(deadline));
            let t = Instant::now();
            let rec = *rig.ctl.tick(now, None, false);
            let us = t.elapsed().as_secs_f64() * 1e6;
            all.us.push(us);
            if rec.flags.projected {
                projected.us.push(us)
            } else {
                bypass.us.push(us)
            }
            if waiting && (rec.switched_to == Some(seq) || rec.flags.chunk_accepted) {
                waiting = false;
                handoff_ticks.push(k + 1);
            }
            if rec.state != State::Running {
                rig.ctl.tick(now, Some(OperatorCommand::Start), false);
            }
        }
    }
    println!("hvla control tick, both arms, in-process hil_mock in simulated time ({} ticks)", all.us.len());
    all.report();
    bypass.report();
    projected.report();
    let max_ticks = handoff_ticks.iter().copied().max().unwrap_or(0);
    println!(
        "hand-off → first tick using the chunk: {} chunks, at most {} tick(s) (the tick right after the hand-off)",
        handoff_ticks.len(),
        max_ticks
    );
    let c = rig.ctl.counters();
    println!(
        "counters: projected {} of {} ticks, chunks {} (rejected {}), sanity rejects {}",
        c.projected_ticks, c.ticks, c.chunks_received, c.chunks_rejected, c.sanity_rejects
    );
}
