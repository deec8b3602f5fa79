//! How commissioning reaches an arm: its bus (and its leader's), a clock, and a way to let time pass — the
//! wall clock on real buses, or the in-process hil_mock world stepped on a simulated clock.

use std::sync::Arc;
use std::time::Duration;

use hvla_drivers::bus::{self, Bus, BusOpenError, BusUrl};
use hvla_drivers::time::{Clock, MonoTime, MonotonicClock, SimClock};
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::{World, WorldConfig};

/// One follower's bus (and optionally a leader's) with time.
pub trait ArmLink {
    /// The follower's bus.
    fn follower(&mut self) -> &mut dyn Bus;
    /// The leader's bus, when one was given.
    fn leader(&mut self) -> Option<&mut dyn Bus>;
    /// Now, on the clock the buses stamp frames with.
    fn now(&self) -> MonoTime;
    /// Lets `dt` pass (sleeps, or steps the simulated world).
    fn wait(&mut self, dt: Duration);
}

/// Real buses on CLOCK_MONOTONIC.
pub struct WallLink {
    clock: Arc<dyn Clock>,
    follower: Box<dyn Bus>,
    leader: Option<Box<dyn Bus>>,
}

impl WallLink {
    /// Opens `follower` (and `leader`) on the monotonic clock.
    pub fn open(follower: &BusUrl, leader: Option<&BusUrl>) -> Result<WallLink, BusOpenError> {
        let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
        let f = bus::open(follower, clock.clone(), None)?;
        let l = leader.map(|url| bus::open(url, clock.clone(), None)).transpose()?;
        Ok(WallLink { clock, follower: f, leader: l })
    }
}

impl std::fmt::Debug for WallLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WallLink").field("follower", &self.follower.name()).finish_non_exhaustive()
    }
}

impl ArmLink for WallLink {
    fn follower(&mut self) -> &mut dyn Bus {
        self.follower.as_mut()
    }
    fn leader(&mut self) -> Option<&mut dyn Bus> {
        match &mut self.leader {
            Some(bus) => Some(bus.as_mut()),
            None => None,
        }
    }
    fn now(&self) -> MonoTime {
        self.clock.now()
    }
    fn wait(&mut self, dt: Duration) {
        std::thread::sleep(dt);
    }
}

/// The in-process hil_mock world on a simulated clock: every run the same, and as fast as the CPU allows.
pub struct SimLink {
    clock: Arc<SimClock>,
    world: World,
    follower: Box<dyn Bus>,
    leader: Option<Box<dyn Bus>>,
}

/// The world's step while time passes: 1 ms, as `hvla mock` steps it.
const SIM_STEP: Duration = Duration::from_millis(1);

impl SimLink {
    /// Builds the world and opens `follower` (`mem:left`) and `leader` (`mem:left_leader`) in it.
    pub fn new(config: WorldConfig, follower: &BusUrl, leader: Option<&BusUrl>) -> Result<SimLink, BusOpenError> {
        let clock = SimClock::new(MonoTime::from_nanos(1_000_000_000));
        let dyn_clock: Arc<dyn Clock> = clock.clone();
        let world = World::new(config, dyn_clock.clone(), FaultSchedule::default());
        let f = bus::open(follower, dyn_clock.clone(), Some(world.network()))?;
        let l = leader.map(|url| bus::open(url, dyn_clock.clone(), Some(world.network()))).transpose()?;
        Ok(SimLink { clock, world, follower: f, leader: l })
    }

    /// The simulated world (to compare the mock's state with what commissioning concluded).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The simulated world, to set a test up.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }
}

impl std::fmt::Debug for SimLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimLink").field("world", &self.world).finish_non_exhaustive()
    }
}

impl ArmLink for SimLink {
    fn follower(&mut self) -> &mut dyn Bus {
        self.follower.as_mut()
    }
    fn leader(&mut self) -> Option<&mut dyn Bus> {
        match &mut self.leader {
            Some(bus) => Some(bus.as_mut()),
            None => None,
        }
    }
    fn now(&self) -> MonoTime {
        self.clock.now()
    }
    fn wait(&mut self, dt: Duration) {
        let mut left = dt;
        while !left.is_zero() {
            let step = left.min(SIM_STEP);
            self.clock.advance(step);
            self.world.step();
            left -= step;
        }
    }
}
