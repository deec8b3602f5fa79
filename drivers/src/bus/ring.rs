//! The control thread's side of a threaded bus: SPSC rings to and from the backend's RX and TX threads.
//!
//! `rtrb` gives wait-free single-producer single-consumer rings that allocate only when created:
//! exactly what a real-time thread may touch. The backend owns a [`RingBusFeeder`] (its RX thread
//! pushes stamped frames) and a [`RingBusDrain`] (its TX thread pops frames to write).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};
use std::thread::Thread;
use std::time::Duration;

use super::{Bus, BusCounters, BusCountersSnapshot, BusState, SendError, SharedBusState, TimedFrame};
use crate::protocol::Frame;
use crate::time::MonoTime;

/// State shared by the control thread and a backend's threads.
#[derive(Debug)]
pub struct RingShared {
    pub state: SharedBusState,
    pub counters: BusCounters,
    /// Set when the [`RingBus`] is dropped: backend threads finish.
    pub stop: AtomicBool,
    tx_thread: OnceLock<Thread>,
}

/// The control thread's handle of a threaded bus.
#[derive(Debug)]
pub struct RingBus {
    name: String,
    rx: rtrb::Consumer<TimedFrame>,
    tx: rtrb::Producer<Frame>,
    shared: Arc<RingShared>,
}

/// The RX thread's side: pushes received frames.
#[derive(Debug)]
pub struct RingBusFeeder {
    rx: rtrb::Producer<TimedFrame>,
    shared: Arc<RingShared>,
}

/// The TX thread's side: pops frames to write.
#[derive(Debug)]
pub struct RingBusDrain {
    tx: rtrb::Consumer<Frame>,
    shared: Arc<RingShared>,
}

impl RingBus {
    /// A bus handle with rings of the given capacities (frames), and the two backend sides.
    pub fn new(
        name: impl Into<String>,
        rx_capacity: usize,
        tx_capacity: usize,
    ) -> (RingBus, RingBusFeeder, RingBusDrain) {
        let shared = Arc::new(RingShared {
            state: SharedBusState::new(BusState::Down),
            counters: BusCounters::default(),
            stop: AtomicBool::new(false),
            tx_thread: OnceLock::new(),
        });
        let (rx_producer, rx_consumer) = rtrb::RingBuffer::new(rx_capacity.max(1));
        let (tx_producer, tx_consumer) = rtrb::RingBuffer::new(tx_capacity.max(1));
        (
            RingBus { name: name.into(), rx: rx_consumer, tx: tx_producer, shared: shared.clone() },
            RingBusFeeder { rx: rx_producer, shared: shared.clone() },
            RingBusDrain { tx: tx_consumer, shared },
        )
    }

    pub fn shared(&self) -> &Arc<RingShared> {
        &self.shared
    }
}

impl Drop for RingBus {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        if let Some(t) = self.shared.tx_thread.get() {
            t.unpark();
        }
    }
}

impl Bus for RingBus {
    fn name(&self) -> &str {
        &self.name
    }

    #[inline]
    fn send(&mut self, frame: &Frame) -> Result<(), SendError> {
        if !self.shared.state.sending() {
            BusCounters::bump(&self.shared.counters.tx_dropped);
            return Err(SendError::NotSending(self.shared.state.get()));
        }
        if self.tx.push(*frame).is_err() {
            BusCounters::bump(&self.shared.counters.tx_dropped);
            return Err(SendError::QueueFull);
        }
        // Wake the TX thread (a futex wake: it never waits).
        if let Some(t) = self.shared.tx_thread.get() {
            t.unpark();
        }
        Ok(())
    }

    #[inline]
    fn try_recv(&mut self) -> Option<TimedFrame> {
        self.rx.pop().ok()
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Option<TimedFrame> {
        super::poll_until(timeout, || self.try_recv())
    }

    fn state(&self) -> BusState {
        self.shared.state.get()
    }

    fn counters(&self) -> BusCountersSnapshot {
        self.shared.counters.snapshot()
    }
}

impl RingBusFeeder {
    /// Pushes a received frame; a full ring drops it and counts `rx_ring_dropped`.
    #[inline]
    pub fn push(&mut self, frame: Frame, rx_time: MonoTime) {
        BusCounters::bump(&self.shared.counters.rx_frames);
        if self.rx.push(TimedFrame { frame, rx_time }).is_err() {
            BusCounters::bump(&self.shared.counters.rx_ring_dropped);
        }
    }

    pub fn shared(&self) -> &Arc<RingShared> {
        &self.shared
    }

    /// Whether the bus handle was dropped.
    pub fn stopped(&self) -> bool {
        self.shared.stop.load(Ordering::Acquire)
    }
}

impl RingBusDrain {
    /// Registers the calling thread as the one [`RingBus::send`] wakes. Call once from the TX thread.
    pub fn register_current_thread(&self) {
        let _ = self.shared.tx_thread.set(std::thread::current());
    }

    /// The next frame to write, waiting up to `timeout`. `None` on timeout or when stopped.
    pub fn next(&mut self, timeout: Duration) -> Option<Frame> {
        if let Ok(f) = self.tx.pop() {
            return Some(f);
        }
        if self.stopped() {
            return None;
        }
        std::thread::park_timeout(timeout);
        self.tx.pop().ok()
    }

    pub fn shared(&self) -> &Arc<RingShared> {
        &self.shared
    }

    pub fn stopped(&self) -> bool {
        self.shared.stop.load(Ordering::Acquire)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_flow_both_ways_and_overflow_is_counted() {
        let (mut bus, mut feeder, mut drain) = RingBus::new("test", 2, 2);
        // Down: nothing is sent.
        assert_eq!(bus.send(&Frame::from_payload(0x150, [0; 8])), Err(SendError::NotSending(BusState::Down)));
        feeder.shared().state.set(BusState::ErrorActive);
        assert!(bus.send(&Frame::from_payload(0x151, [1; 8])).is_ok());
        assert!(bus.send(&Frame::from_payload(0x152, [2; 8])).is_ok());
        assert_eq!(bus.send(&Frame::from_payload(0x153, [3; 8])), Err(SendError::QueueFull));
        assert_eq!(drain.next(Duration::ZERO).unwrap().id(), 0x151);
        assert_eq!(drain.next(Duration::ZERO).unwrap().id(), 0x152);
        assert_eq!(drain.next(Duration::from_millis(1)), None);
        assert_eq!(bus.counters().tx_dropped, 2);

        for i in 0..3u16 {
            feeder.push(Frame::from_payload(0x2A1 + i, [0; 8]), MonoTime::from_nanos(i as u64));
        }
        assert_eq!(bus.try_recv().unwrap().frame.id(), 0x2A1);
        assert_eq!(bus.try_recv().unwrap().rx_time, MonoTime::from_nanos(1));
        assert_eq!(bus.try_recv(), None);
        let c = bus.counters();
        assert_eq!((c.rx_frames, c.rx_ring_dropped), (3, 1));
        assert_eq!(bus.recv_timeout(Duration::from_millis(2)), None);
        drop(bus);
        assert!(feeder.stopped() && drain.stopped());
    }
}
