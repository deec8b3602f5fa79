//! Proves the control thread's side of the policy allocates nothing: polling the hand-off, reading the latest chunk, requesting inferences, reading p95 and pushing state samples, while a real runner (demo backend) hands off chunks on other threads.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;
use std::time::Duration;

use hvla_policy::backends::{BusKind, DemoBackend, DemoConfig};
use hvla_policy::frames::{StateSample, state_sample_channel};
use hvla_policy::prepare::ValidationLimits;
use hvla_policy::runner::{InstantClock, MonoClock, RunnerConfig, spawn_runner};
use nalgebra::Isometry3;

thread_local! {
    // Counted per thread: the runner and worker threads allocate freely; only this one is measured.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

struct CountingAllocator;

// SAFETY: every method forwards to the system allocator with the caller's arguments unchanged; the
// counter is a const-initialized thread-local Cell, which does not allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged; the caller upholds GlobalAlloc::alloc's contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this `layout` (nothing else allocates here).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged; the caller upholds GlobalAlloc::realloc's contract.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn control_thread_side_allocates_nothing() {
    let clock = Arc::new(InstantClock::new());
    let mut config = RunnerConfig::new(ValidationLimits::new(30.0), common::extrinsics().cam_T_base_both());
    config.backend_timeout = Duration::from_secs(20);
    let demo = DemoBackend::new(DemoConfig::default(), BusKind::Simulated, false).expect("simulated buses");
    let mut parts = spawn_runner(
        config,
        Box::new(demo),
        Box::new(common::SeedPreparer::default()),
        Box::new(common::TestSource::default()),
        clock.clone(),
    )
    .expect("threads start");
    let (mut state_tx, _state_rx) = state_sample_channel(8);
    let sample = StateSample {
        t_ns: 0,
        joints: common::joints(),
        base_T_ee: [Isometry3::identity(); 2],
        gripper_commanded: [1.0; 2],
    };

    // Warm-up outside the measured region: the first chunk, lazily initialized thread state.
    parts.trigger.request(clock.now_ns());
    while parts.consumer.poll().is_none() {
        std::thread::sleep(Duration::from_millis(1));
    }

    let before = allocations();
    let mut received = 0u32;
    let mut checksum = 0.0;
    let mut polls = 0u64;
    // A 200 Hz-like loop, compressed: request, poll until the next chunk, read it.
    while received < 20 && polls < 50_000_000 {
        if !parts.trigger.busy() {
            parts.trigger.request(clock.now_ns());
        }
        polls += 1;
        if let Some(chunk) = parts.consumer.poll() {
            received += 1;
            checksum += chunk.q_rad[0][15][0] + chunk.gripper[1][3];
        }
        if let Some(latest) = parts.consumer.latest() {
            checksum += latest.t_obs_ns as f64 * 0.0;
        }
        checksum += parts.trigger.latency_p95_ns().unwrap_or(0) as f64 * 0.0;
        let _ = state_tx.push(sample);
        std::thread::yield_now();
    }
    let after = allocations();
    assert_eq!(received, 20, "the runner kept handing off chunks");
    assert!(checksum.is_finite());
    assert_eq!(after - before, 0, "the control-thread side allocated {} times", after - before);
    let stats = parts.handle.shutdown();
    assert!(stats.chunks_handed_off >= 21);
}

#[test]
fn the_counter_counts() {
    // Guard against a test that cannot fail: a Vec allocation is seen.
    let before = allocations();
    let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(64));
    assert!(allocations() > before);
    drop(v);
}
