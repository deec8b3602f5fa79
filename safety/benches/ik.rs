//! Latency histogram of IK preparation of one 16-step two-arm chunk (SPEC section 10: p99 ≤ 20 ms), with heap allocations per chunk.
//!
//! A plain bench binary (harness = false): `cargo bench -p hvla-safety --bench ik`. `HVLA_BENCH_CHUNKS` sets
//! the number of timed chunks (default 2000), `HVLA_BENCH_SPEED` the random chunks' joint speed (rad/s,
//! default 0.5), `HVLA_BENCH_ALWAYS_CLARABEL=1` solves every iteration with clarabel. Every chunk is a random smooth reachable chunk for both arms, different each time; only
//! `IkPreparer::prepare` is timed. Rejected chunks (which stop early) are timed but reported apart.
#![allow(non_snake_case)] // frame names: base_T_ee

#[path = "../tests/common/mod.rs"]
mod common;
#[path = "../tests/ik_support/mod.rs"]
mod ik_support;

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use common::{Rng, model};
use hvla_safety::ik::{CHUNK_STEPS, ChunkIkInput, IkConfig, IkPreparer};
use hvla_safety::kinematics::ZeroVariant;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

struct CountingAllocator;

// SAFETY: every method forwards to the system allocator unchanged; counting is one relaxed atomic add.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's: a non-zero-size layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (via `alloc` above).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: `ptr`/`layout` describe a live System allocation; the caller guarantees `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn env_or<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn percentile_us(sorted_ns: &[u64], p: f64) -> f64 {
    let i = ((p / 100.0) * (sorted_ns.len() - 1) as f64).round() as usize;
    sorted_ns[i] as f64 / 1e3
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument is not supported, ignore everything.
    let chunks: usize = env_or("HVLA_BENCH_CHUNKS", 2000);
    let speed: f64 = env_or("HVLA_BENCH_SPEED", 0.5);
    let m = model(ZeroVariant::Shifted2Deg);
    let models = [m.clone(), m];
    // HVLA_BENCH_ALWAYS_CLARABEL=1: clarabel on every iteration, for the comparison in BENCHMARKS.md.
    let always_clarabel = env_or("HVLA_BENCH_ALWAYS_CLARABEL", 0u8) == 1;
    let config = IkConfig { always_clarabel, ..IkConfig::default() };
    let iterations = config.iterations;
    let mut preparer = IkPreparer::new(config, models.clone()).expect("default IK config is valid");
    let mut rng = Rng::new(0x1b_be9c);
    let mut next_input = || {
        let arms = [
            ik_support::smooth_chunk(&mut rng, &models[0], speed, 0.05),
            ik_support::smooth_chunk(&mut rng, &models[1], speed, 0.05),
        ];
        ik_support::input(&models, &arms)
    };
    bench("random_smooth", chunks, speed, iterations, &mut preparer, &mut next_input);
    // The worst case for an accepted chunk: the targets sit 3 mrad past the IK's box on J5 and J6 (inside the
    // 0.02 rad residual limit), so a bound is active in every iteration and clarabel solves every step.
    let mut rng = Rng::new(0x1b_be9d);
    let mut next_pinned = || {
        let mut arms = [
            ik_support::smooth_chunk(&mut rng, &models[0], speed, 0.05),
            ik_support::smooth_chunk(&mut rng, &models[1], speed, 0.05),
        ];
        for (arm, model) in arms.iter_mut().zip(&models) {
            let hi = model.limits().upper_rad;
            let pin = |q: &mut [f64; 6]| {
                q[4] = hi[4] - 0.05 + 0.003;
                q[5] = hi[5] - 0.05 + 0.003;
            };
            pin(&mut arm.seed_rad);
            arm.seed_rad[4] = hi[4] - 0.05;
            arm.seed_rad[5] = hi[5] - 0.05;
            for (q, pose) in arm.q_rad.iter_mut().zip(arm.base_T_ee.iter_mut()) {
                pin(q);
                *pose = model.base_T_ee(q);
            }
        }
        ik_support::input(&models, &arms)
    };
    bench("bound_active_every_iteration", chunks / 4, speed, iterations, &mut preparer, &mut next_pinned);
    println!("counters after both: {:?}", preparer.counters());
}

fn bench(
    name: &str,
    chunks: usize,
    speed: f64,
    iterations: u32,
    preparer: &mut IkPreparer,
    next_input: &mut dyn FnMut() -> ChunkIkInput,
) {
    for _ in 0..50 {
        let input = next_input();
        let _ = std::hint::black_box(preparer.prepare(&input));
    }
    let mut ok_ns = Vec::with_capacity(chunks);
    let mut rejected_ns = Vec::new();
    let mut allocs = Vec::with_capacity(chunks);
    let mut clarabel_solves = 0u64;
    let mut bound_iterations = 0u64;
    for _ in 0..chunks {
        let input = next_input();
        let a0 = ALLOCATIONS.load(Ordering::Relaxed);
        let t0 = Instant::now();
        let result = std::hint::black_box(preparer.prepare(std::hint::black_box(&input)));
        let dt = t0.elapsed().as_nanos() as u64;
        allocs.push(ALLOCATIONS.load(Ordering::Relaxed) - a0);
        match result {
            Ok(out) => {
                clarabel_solves += u64::from(out.clarabel_solves);
                bound_iterations += u64::from(out.arms[0].stats.bound_iterations + out.arms[1].stats.bound_iterations);
                ok_ns.push(dt);
            }
            Err(_) => rejected_ns.push(dt),
        }
    }
    ok_ns.sort_unstable();
    allocs.sort_unstable();
    let n_ok = ok_ns.len();
    println!(
        "ik_prepare/two_arms_16_steps/{name}: {chunks} chunks (joint speed <= {speed} rad/s, {iterations} iterations per \
         waypoint{}), {n_ok} prepared, {} rejected",
        if preparer.config().always_clarabel { ", clarabel every iteration" } else { "" },
        rejected_ns.len()
    );
    if n_ok > 0 {
        let mean_us = ok_ns.iter().sum::<u64>() as f64 / n_ok as f64 / 1e3;
        println!(
            "  prepared chunks: p50 {:.0} us  p90 {:.0} us  p99 {:.0} us  max {:.0} us  mean {:.0} us",
            percentile_us(&ok_ns, 50.0),
            percentile_us(&ok_ns, 90.0),
            percentile_us(&ok_ns, 99.0),
            ok_ns[n_ok - 1] as f64 / 1e3,
            mean_us
        );
        let per_chunk_iterations = 2.0 * CHUNK_STEPS as f64 * f64::from(iterations);
        println!(
            "  per iteration (FK + Jacobian + eigen + step): {:.2} us; per chunk of {per_chunk_iterations} \
             iterations: {:.1} with a bound active, {:.1} clarabel solves",
            mean_us / per_chunk_iterations,
            bound_iterations as f64 / n_ok as f64,
            clarabel_solves as f64 / n_ok as f64
        );
    }
    if !rejected_ns.is_empty() {
        rejected_ns.sort_unstable();
        println!(
            "  rejected chunks (stop at the first bad waypoint): p50 {:.0} us  max {:.0} us",
            percentile_us(&rejected_ns, 50.0),
            rejected_ns[rejected_ns.len() - 1] as f64 / 1e3
        );
    }
    println!(
        "  heap allocations per chunk (all clarabel's): p50 {}  max {}",
        allocs[allocs.len() / 2],
        allocs[allocs.len() - 1]
    );
}
