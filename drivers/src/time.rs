//! `MonoTime`, the one clock inside hvla: CLOCK_MONOTONIC nanoseconds of the daemon host, or a simulated clock.
//!
//! Every timestamp in hvla is a `MonoTime`. Other clocks are converted at the boundary: SocketCAN
//! kernel stamps (realtime clock) through [`RealtimeOffset`], socketcand stamps (another host's clock)
//! are never used for freshness.

use core::fmt;
use core::ops::{Add, Sub};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// A point on the monotonic clock, in nanoseconds.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct MonoTime {
    ns: u64,
}

impl MonoTime {
    pub const ZERO: MonoTime = MonoTime { ns: 0 };

    #[inline]
    pub const fn from_nanos(ns: u64) -> MonoTime {
        MonoTime { ns }
    }

    #[inline]
    pub const fn as_nanos(self) -> u64 {
        self.ns
    }

    /// Seconds since the clock's zero, for reports.
    #[inline]
    pub fn as_secs_f64(self) -> f64 {
        self.ns as f64 * 1e-9
    }

    /// A time `s` seconds after the clock's zero (negative or NaN gives zero).
    pub fn from_secs_f64(s: f64) -> MonoTime {
        MonoTime { ns: if s.is_finite() && s > 0.0 { (s * 1e9).round() as u64 } else { 0 } }
    }

    /// Time since `earlier`, zero if `earlier` is later.
    #[inline]
    pub fn saturating_since(self, earlier: MonoTime) -> Duration {
        Duration::from_nanos(self.ns.saturating_sub(earlier.ns))
    }

    /// Seconds since `earlier`, negative if `earlier` is later.
    #[inline]
    pub fn secs_since(self, earlier: MonoTime) -> f64 {
        (self.ns as i128 - earlier.ns as i128) as f64 * 1e-9
    }
}

impl Add<Duration> for MonoTime {
    type Output = MonoTime;
    #[inline]
    fn add(self, d: Duration) -> MonoTime {
        MonoTime { ns: self.ns.saturating_add(d.as_nanos().min(u64::MAX as u128) as u64) }
    }
}

impl Sub<Duration> for MonoTime {
    type Output = MonoTime;
    #[inline]
    fn sub(self, d: Duration) -> MonoTime {
        MonoTime { ns: self.ns.saturating_sub(d.as_nanos().min(u64::MAX as u128) as u64) }
    }
}

impl fmt::Debug for MonoTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "MonoTime({:.9} s)", self.as_secs_f64())
    }
}

/// Something that tells the time. Implementations must not allocate or block.
pub trait Clock: Send + Sync + fmt::Debug {
    fn now(&self) -> MonoTime;
}

/// CLOCK_MONOTONIC of this host.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    #[inline]
    fn now(&self) -> MonoTime {
        let ts = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
        MonoTime::from_nanos(ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
    }
}

/// A clock that moves only when told to: deterministic simulated runs, faster than real time.
#[derive(Debug, Default)]
pub struct SimClock {
    ns: AtomicU64,
}

impl SimClock {
    pub fn new(start: MonoTime) -> Arc<SimClock> {
        Arc::new(SimClock { ns: AtomicU64::new(start.as_nanos()) })
    }

    /// Moves the clock forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.ns.fetch_add(d.as_nanos() as u64, Ordering::AcqRel);
    }

    /// Sets the clock; it never goes backwards (an earlier `t` is ignored).
    pub fn set(&self, t: MonoTime) {
        self.ns.fetch_max(t.as_nanos(), Ordering::AcqRel);
    }
}

impl Clock for SimClock {
    #[inline]
    fn now(&self) -> MonoTime {
        MonoTime::from_nanos(self.ns.load(Ordering::Acquire))
    }
}

/// The offset between the realtime clock (kernel RX stamps) and CLOCK_MONOTONIC, sampled by the
/// caller (each tick) so that a realtime step (NTP) moves stamps only until the next sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RealtimeOffset {
    /// realtime − monotonic, in nanoseconds.
    offset_ns: i128,
}

impl RealtimeOffset {
    /// Samples both clocks now.
    pub fn sample() -> RealtimeOffset {
        let mono = MonotonicClock.now().as_nanos() as i128;
        let real = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i128);
        RealtimeOffset { offset_ns: real - mono }
    }

    /// An offset from known values (tests).
    pub const fn from_nanos(offset_ns: i128) -> RealtimeOffset {
        RealtimeOffset { offset_ns }
    }

    /// A realtime stamp on the monotonic clock (zero if it would be before the clock's zero).
    pub fn to_mono(self, stamp: SystemTime) -> MonoTime {
        let real = match stamp.duration_since(UNIX_EPOCH) {
            Ok(d) => d.as_nanos() as i128,
            Err(_) => return MonoTime::ZERO,
        };
        MonoTime::from_nanos((real - self.offset_ns).clamp(0, u64::MAX as i128) as u64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_moves_only_forward_when_told() {
        let c = SimClock::new(MonoTime::from_nanos(5));
        assert_eq!(c.now(), MonoTime::from_nanos(5));
        c.advance(Duration::from_millis(5));
        assert_eq!(c.now().as_nanos(), 5_000_005);
        c.set(MonoTime::from_nanos(1));
        assert_eq!(c.now().as_nanos(), 5_000_005, "never backwards");
    }

    #[test]
    fn realtime_stamps_convert_through_the_offset() {
        let off = RealtimeOffset::from_nanos(1_000_000_000_000);
        let stamp = UNIX_EPOCH + Duration::from_nanos(1_000_000_000_123);
        assert_eq!(off.to_mono(stamp), MonoTime::from_nanos(123));
        assert_eq!(off.to_mono(UNIX_EPOCH), MonoTime::ZERO);
        // A live sample maps "now" to roughly the monotonic now.
        let live = RealtimeOffset::sample();
        let mono_now = MonotonicClock.now();
        let mapped = live.to_mono(SystemTime::now());
        assert!(mapped.secs_since(mono_now).abs() < 1.0);
    }

    #[test]
    fn monotime_arithmetic_saturates() {
        let t = MonoTime::from_secs_f64(1.5);
        assert_eq!(t.as_nanos(), 1_500_000_000);
        assert_eq!((t - Duration::from_secs(10)), MonoTime::ZERO);
        assert_eq!(MonoTime::ZERO.saturating_since(t), Duration::ZERO);
        assert!((MonoTime::ZERO.secs_since(t) + 1.5).abs() < 1e-12);
        assert_eq!(MonoTime::from_secs_f64(f64::NAN), MonoTime::ZERO);
    }
}
