//! Feedback rates of the simulated arms over 5 wall-clock seconds (a bench binary, not a test: it measures real time).
//!
//! Run: `cargo bench -p hvla-hil-mock --bench wall_clock_rates`. The world steps on CLOCK_MONOTONIC
//! every millisecond (sleeping in between); the frames on the left follower's bus and the left
//! leader's bus are counted per ID.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use hvla_drivers::bus::Bus;
use hvla_drivers::time::MonotonicClock;
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::{World, WorldConfig};

fn main() {
    let seconds = std::env::var("HVLA_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(5.0);
    let clock = Arc::new(MonotonicClock);
    let mut world = World::new(WorldConfig::default(), clock, FaultSchedule::default());
    let mut left = world.network().take("left").expect("left bus");
    let mut leader = world.network().take("left_leader").expect("left_leader bus");
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let mut leader_frames = 0u64;
    let mut steps = 0u64;
    let mut worst_step = Duration::ZERO;
    let start = Instant::now();
    let end = start + Duration::from_secs_f64(seconds);
    while Instant::now() < end {
        let t0 = Instant::now();
        world.step();
        while let Some(rx) = left.try_recv() {
            *counts.entry(rx.frame.id()).or_default() += 1;
        }
        while leader.try_recv().is_some() {
            leader_frames += 1;
        }
        worst_step = worst_step.max(t0.elapsed());
        steps += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    let elapsed = start.elapsed().as_secs_f64();
    println!(
        "wall_clock_rates: {elapsed:.2} s, {steps} world steps, slowest step {:.1} µs",
        worst_step.as_secs_f64() * 1e6
    );
    let rate = |ids: &mut dyn Iterator<Item = u16>| -> (f64, f64) {
        let rates: Vec<f64> = ids.map(|id| *counts.get(&id).unwrap_or(&0) as f64 / elapsed).collect();
        (rates.iter().cloned().fold(f64::INFINITY, f64::min), rates.iter().cloned().fold(0.0, f64::max))
    };
    let (lo, hi) = rate(&mut (0x2A1..=0x2A8u16).chain(0x251..=0x256));
    println!("  0x2A1–0x2A8, 0x251–0x256: {lo:.1}–{hi:.1} Hz (target 200)");
    let (lo, hi) = rate(&mut (0x261..=0x266u16));
    println!("  0x261–0x266: {lo:.1}–{hi:.1} Hz (target 40)");
    let total: u64 = counts.values().sum();
    println!("  one arm in all: {:.0} frames/s (target 3040)", total as f64 / elapsed);
    println!("  leader: {:.1} cycles/s (5 frames each; target 200)", leader_frames as f64 / 5.0 / elapsed);
}
