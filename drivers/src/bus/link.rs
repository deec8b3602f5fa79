//! A threaded bus (socketcand, SocketCAN) as one value: its [`RingBus`], its threads, and why it failed.
//!
//! [`BusState`] says *that* a bus is down; [`LinkStatus`] says *why* ("socketcand at
//! 127.0.0.1:29536 closed the connection", "can_left: network is down"). It is written by the
//! backend's threads only when something goes wrong and read by tools and the supervisor's
//! messages, never by the control thread's tick, so a mutex is fine there. [`ThreadedBus`] joins
//! the backend's threads when dropped, so closing a bus leaves nothing running.

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use super::{Bus, BusCountersSnapshot, BusState, RingBus, SendError, TimedFrame};
use crate::protocol::Frame;

/// The last error a bus backend saw, shared between its threads and whoever reports on it.
#[derive(Debug, Default)]
pub struct LinkStatus {
    last_error: Mutex<Option<String>>,
    /// Bumped on every [`LinkStatus::set_error`], so a reader can tell a new error from the old one.
    errors_seen: std::sync::atomic::AtomicU64,
}

impl LinkStatus {
    pub fn new() -> LinkStatus {
        LinkStatus::default()
    }

    /// Records why the link failed (replaces an earlier reason).
    pub fn set_error(&self, reason: impl Into<String>) {
        *self.last_error.lock().unwrap_or_else(|p| p.into_inner()) = Some(reason.into());
        self.errors_seen.fetch_add(1, Ordering::Release);
    }

    /// The last reason recorded, if any.
    pub fn last_error(&self) -> Option<String> {
        self.last_error.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// How many errors were recorded so far.
    pub fn errors_seen(&self) -> u64 {
        self.errors_seen.load(Ordering::Acquire)
    }
}

/// The control thread's handle of a backend that runs its own RX and TX threads.
pub struct ThreadedBus {
    ring: RingBus,
    link: Arc<LinkStatus>,
    threads: Vec<JoinHandle<()>>,
    /// Wakes threads blocked in I/O (shuts a TCP stream down), so that dropping the bus does not
    /// wait out a read timeout.
    wake: Option<Box<dyn FnOnce() + Send>>,
}

impl std::fmt::Debug for ThreadedBus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ThreadedBus")
            .field("name", &self.ring.name())
            .field("state", &self.ring.state())
            .field("last_error", &self.link.last_error())
            .field("threads", &self.threads.len())
            .finish_non_exhaustive()
    }
}

impl ThreadedBus {
    /// Wraps a ring whose backend threads are already running; `threads[0]` is the RX thread.
    pub fn new(
        ring: RingBus,
        link: Arc<LinkStatus>,
        threads: Vec<JoinHandle<()>>,
        wake: Option<Box<dyn FnOnce() + Send>>,
    ) -> ThreadedBus {
        ThreadedBus { ring, link, threads, wake }
    }

    /// Why the bus last failed, shared with its threads.
    pub fn link(&self) -> &Arc<LinkStatus> {
        &self.link
    }

    /// The last error the backend saw (the reason a bus is [`BusState::Down`]).
    pub fn last_error(&self) -> Option<String> {
        self.link.last_error()
    }

    /// The RX thread's pthread handle, so the daemon can raise it to SCHED_FIFO one below the control thread
    /// (SPEC section 2) without this crate knowing about scheduling. Valid while the bus lives (it joins the
    /// thread on drop).
    #[cfg(unix)]
    pub fn rx_pthread(&self) -> Option<std::os::unix::thread::RawPthread> {
        use std::os::unix::thread::JoinHandleExt;
        self.threads.first().map(|t| t.as_pthread_t())
    }
}

impl Drop for ThreadedBus {
    fn drop(&mut self) {
        self.ring.shared().stop.store(true, Ordering::Release);
        if let Some(wake) = self.wake.take() {
            wake();
        }
        for t in &self.threads {
            t.thread().unpark();
        }
        for t in self.threads.drain(..) {
            // A panicked backend thread has nothing left to clean up; dropping must not panic too.
            let _ = t.join();
        }
    }
}

impl Bus for ThreadedBus {
    fn name(&self) -> &str {
        self.ring.name()
    }
    #[inline]
    fn send(&mut self, frame: &Frame) -> Result<(), SendError> {
        self.ring.send(frame)
    }
    #[inline]
    fn try_recv(&mut self) -> Option<TimedFrame> {
        self.ring.try_recv()
    }
    fn recv_timeout(&mut self, timeout: Duration) -> Option<TimedFrame> {
        self.ring.recv_timeout(timeout)
    }
    fn state(&self) -> BusState {
        self.ring.state()
    }
    fn counters(&self) -> BusCountersSnapshot {
        self.ring.counters()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dropping_the_bus_stops_and_joins_its_threads() {
        let (ring, feeder, drain) = RingBus::new("t", 4, 4);
        let rx = std::thread::spawn(move || {
            while !feeder.stopped() {
                std::thread::park_timeout(Duration::from_secs(5));
            }
        });
        let tx = std::thread::spawn(move || {
            let mut drain = drain;
            drain.register_current_thread();
            while !drain.stopped() {
                let _ = drain.next(Duration::from_secs(5));
            }
        });
        let woken = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let w = woken.clone();
        let bus = ThreadedBus::new(
            ring,
            Arc::new(LinkStatus::new()),
            vec![rx, tx],
            Some(Box::new(move || w.store(true, Ordering::Release))),
        );
        assert_eq!(bus.state(), BusState::Down);
        drop(bus); // returns only once both threads have ended
        assert!(woken.load(Ordering::Acquire));
    }

    #[test]
    fn keeps_the_latest_reason() {
        let s = LinkStatus::new();
        assert_eq!((s.last_error(), s.errors_seen()), (None, 0));
        s.set_error("first");
        s.set_error("second");
        assert_eq!((s.last_error().as_deref(), s.errors_seen()), (Some("second"), 2));
    }
}
