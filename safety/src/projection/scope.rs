//! The thread-local "inside clarabel" flag, so a counting allocator can attribute clarabel's own allocations
//! (SPEC §5 allocation rule: 0 from hvla code per tick, clarabel's measured separately, ≤ 1 per solve).
//!
//! The projector raises the flag around every call into clarabel (the in-place data updates and the solve) and
//! nowhere else; a counting global allocator reads it with [`inside_solver`]. The flag is a const-initialized
//! `Cell`, so reading it from inside an allocator neither allocates nor re-enters one.

use std::cell::Cell;

thread_local! {
    static INSIDE_SOLVER: Cell<bool> = const { Cell::new(false) };
}

/// Whether this thread is inside a call into clarabel made by a [`super::Projector`]. Safe to call from a
/// `GlobalAlloc` (returns `false` while the thread is being torn down).
pub fn inside_solver() -> bool {
    INSIDE_SOLVER.try_with(Cell::get).unwrap_or(false)
}

/// Raises the flag for its lifetime (also lowered on unwinding).
pub(super) struct SolverScope(());

impl SolverScope {
    pub(super) fn enter() -> Self {
        let _ = INSIDE_SOLVER.try_with(|f| f.set(true));
        Self(())
    }
}

impl Drop for SolverScope {
    fn drop(&mut self) {
        let _ = INSIDE_SOLVER.try_with(|f| f.set(false));
    }
}
