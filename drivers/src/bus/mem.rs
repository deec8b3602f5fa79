//! The in-process bus: several endpoints in one process, each sees every frame except its own.
//!
//! Delivery is synchronous: `send` stamps the frame with the bus clock and pushes it into one SPSC
//! ring per other endpoint (so no endpoint ever takes a lock), and `try_recv` returns the earliest
//! frame that is due. With a [`SimClock`](crate::time::SimClock) a run is deterministic. A
//! [`FrameHook`] on an endpoint sees each frame it sends and may drop, delay, alter or refuse it:
//! the fault injection of hil_mock plugs in there.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use super::{Bus, BusCounters, BusCountersSnapshot, BusState, SendError, SharedBusState, TimedFrame};
use crate::protocol::Frame;
use crate::time::{Clock, MonoTime};

/// What happens to a frame an endpoint sends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// On the bus now.
    Now,
    /// On the bus at a later time (delay, jitter); frames from one sender keep their order.
    At(MonoTime),
    /// Lost on the wire (the sender believes it was sent).
    Drop,
    /// Refused by the sender's full TX queue (counted as a TX drop).
    QueueFull,
}

/// Sees every frame an endpoint sends. Runs on the sending thread; must not block.
pub trait FrameHook: Send {
    /// May rewrite `frame` (corruption, wrong length) and decides its delivery.
    fn outgoing(&mut self, frame: &mut Frame, now: MonoTime) -> Delivery;
}

#[derive(Debug, Clone, Copy)]
struct InFlight {
    frame: Frame,
    visible_at: MonoTime,
}

#[derive(Debug)]
struct MemShared {
    name: String,
    state: SharedBusState,
}

/// One in-process bus; [`MemBus::endpoints`] hands out all its endpoints at once.
#[derive(Debug)]
pub struct MemBus;

/// One endpoint of an in-process bus.
pub struct MemEndpoint {
    index: usize,
    label: String,
    shared: Arc<MemShared>,
    clock: Arc<dyn Clock>,
    /// One ring to each other endpoint.
    outgoing: Vec<rtrb::Producer<InFlight>>,
    /// One ring from each other endpoint.
    incoming: Vec<rtrb::Consumer<InFlight>>,
    counters: BusCounters,
    hook: Option<Box<dyn FrameHook>>,
    /// The last delivery time per sender side, so a later frame never overtakes an earlier one.
    last_visible_at: MonoTime,
}

impl std::fmt::Debug for MemEndpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemEndpoint")
            .field("bus", &self.shared.name)
            .field("index", &self.index)
            .field("label", &self.label)
            .field("hook", &self.hook.is_some())
            .finish_non_exhaustive()
    }
}

impl MemBus {
    /// A bus named `name` with `endpoints` endpoints, each ring holding `capacity` frames.
    pub fn endpoints(name: &str, clock: Arc<dyn Clock>, endpoints: usize, capacity: usize) -> Vec<MemEndpoint> {
        let shared = Arc::new(MemShared { name: name.to_string(), state: SharedBusState::new(BusState::ErrorActive) });
        let mut producers: Vec<Vec<Option<rtrb::Producer<InFlight>>>> =
            (0..endpoints).map(|_| (0..endpoints).map(|_| None).collect()).collect();
        let mut consumers: Vec<Vec<rtrb::Consumer<InFlight>>> = (0..endpoints).map(|_| Vec::new()).collect();
        for (from, row) in producers.iter_mut().enumerate() {
            for (to, slot) in row.iter_mut().enumerate() {
                if from != to {
                    let (p, c) = rtrb::RingBuffer::new(capacity.max(1));
                    *slot = Some(p);
                    consumers[to].push(c);
                }
            }
        }
        producers
            .into_iter()
            .zip(consumers)
            .enumerate()
            .map(|(index, (outs, ins))| MemEndpoint {
                index,
                label: format!("mem:{name}#{index}"),
                shared: shared.clone(),
                clock: clock.clone(),
                outgoing: outs.into_iter().flatten().collect(),
                incoming: ins,
                counters: BusCounters::default(),
                hook: None,
                last_visible_at: MonoTime::ZERO,
            })
            .collect()
    }
}

impl MemEndpoint {
    /// Installs (or removes) the hook for frames this endpoint sends.
    pub fn set_hook(&mut self, hook: Option<Box<dyn FrameHook>>) {
        self.hook = hook;
    }

    /// Sets the state of the whole bus (fault injection: error-passive, bus-off, down).
    pub fn set_bus_state(&self, state: BusState) {
        self.shared.state.set(state);
    }

    /// Which endpoint of its bus this is.
    pub fn index(&self) -> usize {
        self.index
    }

    /// Frames waiting for this endpoint (due or not).
    pub fn pending(&self) -> usize {
        self.incoming.iter().map(|c| c.slots()).sum()
    }
}

impl Bus for MemEndpoint {
    fn name(&self) -> &str {
        &self.label
    }

    fn send(&mut self, frame: &Frame) -> Result<(), SendError> {
        if !self.shared.state.sending() {
            BusCounters::bump(&self.counters.tx_dropped);
            return Err(SendError::NotSending(self.shared.state.get()));
        }
        let now = self.clock.now();
        let mut frame = *frame;
        let delivery = match self.hook.as_mut() {
            Some(h) => h.outgoing(&mut frame, now),
            None => Delivery::Now,
        };
        let visible_at = match delivery {
            Delivery::Now => now,
            Delivery::At(t) => t.max(now),
            Delivery::Drop => {
                // The sender cannot tell: it counts as sent.
                BusCounters::bump(&self.counters.tx_frames);
                return Ok(());
            }
            Delivery::QueueFull => {
                BusCounters::bump(&self.counters.tx_dropped);
                return Err(SendError::QueueFull);
            }
        };
        // CAN keeps one sender's frames in order: a delayed frame holds back the later ones.
        let visible_at = visible_at.max(self.last_visible_at);
        self.last_visible_at = visible_at;
        BusCounters::bump(&self.counters.tx_frames);
        for ring in &mut self.outgoing {
            // A receiver that does not drain loses frames; that is its RX overflow, not our TX.
            let _ = ring.push(InFlight { frame, visible_at });
        }
        Ok(())
    }

    fn try_recv(&mut self) -> Option<TimedFrame> {
        let now = self.clock.now();
        let mut best: Option<(usize, MonoTime)> = None;
        for (i, ring) in self.incoming.iter().enumerate() {
            if let Ok(head) = ring.peek()
                && head.visible_at <= now
                && best.is_none_or(|(_, t)| head.visible_at < t)
            {
                best = Some((i, head.visible_at));
            }
        }
        let (i, _) = best?;
        let f = self.incoming[i].pop().ok()?;
        BusCounters::bump(&self.counters.rx_frames);
        Some(TimedFrame { frame: f.frame, rx_time: f.visible_at })
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Option<TimedFrame> {
        super::poll_until(timeout, || self.try_recv())
    }

    fn state(&self) -> BusState {
        self.shared.state.get()
    }

    fn counters(&self) -> BusCountersSnapshot {
        self.counters.snapshot()
    }
}

/// Named in-process buses, so that `mem:left` in a config finds the endpoint hil_mock left for it.
/// Set up before the control loop starts (it takes a lock); never touched by the control thread.
#[derive(Debug, Default)]
pub struct MemNetwork {
    free: Mutex<HashMap<String, Vec<MemEndpoint>>>,
}

impl MemNetwork {
    pub fn new() -> Arc<MemNetwork> {
        Arc::new(MemNetwork::default())
    }

    /// Leaves an endpoint of bus `name` for a later [`MemNetwork::take`].
    pub fn offer(&self, name: &str, endpoint: MemEndpoint) {
        self.free.lock().unwrap_or_else(|p| p.into_inner()).entry(name.to_string()).or_default().push(endpoint);
    }

    /// Takes a free endpoint of bus `name`.
    pub fn take(&self, name: &str) -> Option<MemEndpoint> {
        self.free.lock().unwrap_or_else(|p| p.into_inner()).get_mut(name)?.pop()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::SimClock;

    fn frame(id: u16, b: u8) -> Frame {
        Frame::from_payload(id, [b; 8])
    }

    #[test]
    fn every_endpoint_sees_every_frame_but_its_own() {
        let clock = SimClock::new(MonoTime::from_nanos(1000));
        let mut eps = MemBus::endpoints("left", clock.clone(), 3, 16);
        eps[0].send(&frame(0x2A1, 1)).unwrap();
        eps[1].send(&frame(0x151, 2)).unwrap();
        assert_eq!(eps[0].try_recv().unwrap().frame.id(), 0x151);
        assert_eq!(eps[0].try_recv(), None, "not its own");
        let got: Vec<u16> = std::iter::from_fn(|| eps[2].try_recv()).map(|f| f.frame.id()).collect();
        assert_eq!(got, vec![0x2A1, 0x151]);
        assert_eq!(eps[1].try_recv().unwrap().rx_time, MonoTime::from_nanos(1000));
    }

    struct DelayThenDrop(u32);
    impl FrameHook for DelayThenDrop {
        fn outgoing(&mut self, frame: &mut Frame, now: MonoTime) -> Delivery {
            self.0 += 1;
            match self.0 {
                1 => Delivery::At(now + Duration::from_millis(10)),
                2 => Delivery::Now,
                3 => Delivery::Drop,
                4 => {
                    *frame = Frame::new(frame.id() as u32, &[0xEE]).unwrap();
                    Delivery::Now
                }
                _ => Delivery::QueueFull,
            }
        }
    }

    #[test]
    fn hooks_delay_drop_corrupt_and_refuse_in_order() {
        let clock = SimClock::new(MonoTime::ZERO);
        let mut eps = MemBus::endpoints("right", clock.clone(), 2, 16);
        eps[0].set_hook(Some(Box::new(DelayThenDrop(0))));
        eps[0].send(&frame(0x2A5, 1)).unwrap();
        eps[0].send(&frame(0x2A6, 2)).unwrap(); // not delayed, but may not overtake the first
        eps[0].send(&frame(0x2A7, 3)).unwrap(); // dropped on the wire
        eps[0].send(&frame(0x2A8, 4)).unwrap(); // corrupted to one byte
        assert_eq!(eps[0].send(&frame(0x2A1, 5)), Err(SendError::QueueFull));
        assert_eq!(eps[1].try_recv(), None, "nothing is due before 10 ms");
        clock.advance(Duration::from_millis(10));
        let got: Vec<TimedFrame> = std::iter::from_fn(|| eps[1].try_recv()).collect();
        assert_eq!(got.iter().map(|f| f.frame.id()).collect::<Vec<_>>(), vec![0x2A5, 0x2A6, 0x2A8]);
        assert!(got.iter().all(|f| f.rx_time == MonoTime::from_nanos(10_000_000)));
        assert_eq!(got[2].frame.data(), &[0xEE]);
        let c = eps[0].counters();
        assert_eq!((c.tx_frames, c.tx_dropped), (4, 1));
    }

    #[test]
    fn bus_off_refuses_to_send_and_counts() {
        let clock = SimClock::new(MonoTime::ZERO);
        let mut eps = MemBus::endpoints("left", clock, 2, 4);
        eps[1].set_bus_state(BusState::BusOff);
        assert_eq!(eps[0].state(), BusState::BusOff);
        assert_eq!(eps[0].send(&frame(0x150, 1)), Err(SendError::NotSending(BusState::BusOff)));
        assert_eq!(eps[0].counters().tx_dropped, 1);
        eps[1].set_bus_state(BusState::ErrorPassive);
        assert!(eps[0].send(&frame(0x150, 1)).is_ok(), "error-passive still sends");
    }

    #[test]
    fn a_receiver_that_does_not_drain_loses_frames_not_the_sender() {
        let clock = SimClock::new(MonoTime::ZERO);
        let mut eps = MemBus::endpoints("left", clock, 2, 2);
        for i in 0..5 {
            eps[0].send(&frame(0x2A1, i)).unwrap();
        }
        assert_eq!(eps[1].pending(), 2);
        assert_eq!(eps[0].counters().tx_frames, 5);
    }

    #[test]
    fn the_network_hands_out_named_endpoints() {
        let net = MemNetwork::new();
        let clock = SimClock::new(MonoTime::ZERO);
        for ep in MemBus::endpoints("left", clock, 2, 4) {
            net.offer("left", ep);
        }
        assert!(net.take("left").is_some());
        assert!(net.take("left").is_some());
        assert!(net.take("left").is_none());
        assert!(net.take("right").is_none());
    }
}
