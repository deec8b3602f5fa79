//! What paces the control loop: absolute deadlines on CLOCK_MONOTONIC (live), or a simulated clock that steps the in-process world between ticks (deterministic runs).

use std::sync::Arc;
use std::time::Duration;

use hvla_drivers::time::{Clock, MonoTime, MonotonicClock, SimClock};
use hvla_hil_mock::world::World;

/// Waits for the next tick.
pub trait Pacer {
    /// The loop's clock.
    fn now(&self) -> MonoTime;
    /// Returns at (or, live, just after) `deadline`; the time returned is the tick's `now`. Allocation-free on the
    /// live pacer; the simulated one steps the world (which may allocate: it is not the product's code).
    fn wait_until(&mut self, deadline: MonoTime) -> MonoTime;
}

/// Live: `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`, so one late wake-up does not shift later deadlines.
#[derive(Clone, Copy, Debug, Default)]
pub struct WallPacer;

impl Pacer for WallPacer {
    fn now(&self) -> MonoTime {
        MonotonicClock.now()
    }

    fn wait_until(&mut self, deadline: MonoTime) -> MonoTime {
        super::rt::sleep_until(deadline);
        MonotonicClock.now()
    }
}

/// Simulated time: the clock jumps to each deadline and the in-process world is stepped there, on the caller's
/// thread, so a run is the same every time for the same seed.
pub struct SimPacer {
    clock: Arc<SimClock>,
    world: World,
}

impl std::fmt::Debug for SimPacer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPacer").field("now", &self.clock.now()).finish_non_exhaustive()
    }
}

impl SimPacer {
    /// Paces `world` on `clock` (the world must have been built on the same clock).
    pub fn new(clock: Arc<SimClock>, world: World) -> SimPacer {
        SimPacer { clock, world }
    }

    /// The simulated world (faults, the arms' true state).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The simulated world, mutably (tests move arms, inject faults).
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// The clock.
    pub fn clock(&self) -> &Arc<SimClock> {
        &self.clock
    }

    /// Advances by `d` (the world steps once at the end).
    pub fn advance(&mut self, d: Duration) {
        self.clock.advance(d);
        self.world.step();
    }
}

impl Pacer for SimPacer {
    fn now(&self) -> MonoTime {
        self.clock.now()
    }

    fn wait_until(&mut self, deadline: MonoTime) -> MonoTime {
        self.clock.set(deadline);
        self.world.step();
        self.clock.now()
    }
}
