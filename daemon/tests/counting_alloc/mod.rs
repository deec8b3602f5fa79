//! The counting allocator the daemon's allocation tests share: allocations counted per thread, clarabel's own (inside
//! the projection's solver calls, flagged by `hvla_safety::projection::inside_solver`) counted apart from ours.
#![allow(dead_code)] // each test binary uses part of it

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hvla_safety::projection::inside_solver;

thread_local! {
    // Per thread, so the test harness's own threads do not count against the one under test.
    static OURS: Cell<usize> = const { Cell::new(0) };
    static SOLVER: Cell<usize> = const { Cell::new(0) };
}

/// Install with `#[global_allocator] static GLOBAL: CountingAllocator = CountingAllocator;` in the test binary.
pub struct CountingAllocator;

fn count() {
    let cell = if inside_solver() { &SOLVER } else { &OURS };
    let _ = cell.try_with(|n| n.set(n.get() + 1));
}

// SAFETY: every method forwards to the system allocator unchanged; counting touches only const-initialized
// thread-local Cells (and clarabel's flag, also one), which neither allocate nor re-enter the allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's: a non-zero-size layout.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout (via `alloc` above).
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: `ptr`/`layout` describe a live System allocation; the caller guarantees `new_size`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

/// (ours, clarabel's) allocations so far on this thread.
pub fn counts() -> (usize, usize) {
    (OURS.with(Cell::get), SOLVER.with(Cell::get))
}

/// Heap allocations (and reallocations) of ours — outside clarabel — made on this thread while `f` runs.
pub fn allocations_in(f: impl FnOnce()) -> usize {
    let before = counts().0;
    f();
    counts().0 - before
}
