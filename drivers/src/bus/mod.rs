//! CAN buses: one trait for the control thread, with in-process, socketcand and SocketCAN backends.
//!
//! The control thread only ever calls [`Bus::try_recv`] and [`Bus::send`]: both return at once,
//! allocate nothing and take no lock. Threaded backends (socketcand, SocketCAN) run one RX thread per
//! bus that stamps frames with [`MonoTime`] into an SPSC ring ([`RingBus`]); a full TX queue is a
//! counted drop, never a wait. The in-process bus ([`mem`]) delivers synchronously, so simulated runs
//! are deterministic.

pub mod link;
pub mod mem;
pub mod open;
pub mod ring;
#[cfg(target_os = "linux")]
pub mod socketcan;
pub mod socketcand;

use core::fmt;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::time::Duration;

pub use link::{LinkStatus, ThreadedBus};
pub use mem::{Delivery, FrameHook, MemBus, MemEndpoint, MemNetwork};
pub use open::{BusOpenError, OpenedBus, open, open_with_link};
pub use ring::{RingBus, RingBusDrain, RingBusFeeder};

use crate::protocol::Frame;
use crate::time::MonoTime;

/// A received frame with the time it reached this host, on hvla's one clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedFrame {
    pub frame: Frame,
    pub rx_time: MonoTime,
}

/// The controller state of a bus, as CAN error confinement defines it, plus "down".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum BusState {
    /// Normal operation.
    ErrorActive = 0,
    /// Error counters high: the controller still sends, errors are frequent (warn).
    ErrorPassive = 1,
    /// The controller stopped sending: nothing can reach the arm (fault).
    BusOff = 2,
    /// The interface or connection is not up.
    Down = 3,
}

impl BusState {
    fn from_u8(v: u8) -> BusState {
        match v {
            0 => BusState::ErrorActive,
            1 => BusState::ErrorPassive,
            2 => BusState::BusOff,
            _ => BusState::Down,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            BusState::ErrorActive => "error_active",
            BusState::ErrorPassive => "error_passive",
            BusState::BusOff => "bus_off",
            BusState::Down => "down",
        }
    }
}

/// Why a frame was not queued for sending. Every one is also counted in [`BusCounters::tx_dropped`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SendError {
    /// The TX queue is full; the frame was dropped.
    QueueFull,
    /// The bus is off or down; nothing can be sent.
    NotSending(BusState),
}

impl fmt::Display for SendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SendError::QueueFull => write!(f, "TX queue full: frame dropped"),
            SendError::NotSending(state) => write!(f, "bus is {}: frame dropped", state.name()),
        }
    }
}

impl std::error::Error for SendError {}

/// Counters shared between a bus's threads; read them with [`BusCounters::snapshot`].
#[derive(Debug, Default)]
pub struct BusCounters {
    pub rx_frames: AtomicU64,
    /// Frames lost because the RX ring was full (the control thread did not drain in time).
    pub rx_ring_dropped: AtomicU64,
    /// Received data the backend could not turn into a frame (a malformed socketcand line ...).
    pub rx_malformed: AtomicU64,
    pub tx_frames: AtomicU64,
    pub tx_dropped: AtomicU64,
    /// Error frames (SocketCAN) or error replies (socketcand) seen.
    pub error_frames: AtomicU64,
}

/// A copy of the counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusCountersSnapshot {
    pub rx_frames: u64,
    pub rx_ring_dropped: u64,
    pub rx_malformed: u64,
    pub tx_frames: u64,
    pub tx_dropped: u64,
    pub error_frames: u64,
}

impl BusCounters {
    #[inline]
    pub fn bump(counter: &AtomicU64) {
        counter.fetch_add(1, Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> BusCountersSnapshot {
        let l = |c: &AtomicU64| c.load(Ordering::Relaxed);
        BusCountersSnapshot {
            rx_frames: l(&self.rx_frames),
            rx_ring_dropped: l(&self.rx_ring_dropped),
            rx_malformed: l(&self.rx_malformed),
            tx_frames: l(&self.tx_frames),
            tx_dropped: l(&self.tx_dropped),
            error_frames: l(&self.error_frames),
        }
    }
}

/// A bus state that several threads read and one backend writes.
#[derive(Debug)]
pub struct SharedBusState(AtomicU8);

impl SharedBusState {
    pub fn new(state: BusState) -> SharedBusState {
        SharedBusState(AtomicU8::new(state as u8))
    }
    #[inline]
    pub fn get(&self) -> BusState {
        BusState::from_u8(self.0.load(Ordering::Acquire))
    }
    #[inline]
    pub fn set(&self, state: BusState) {
        self.0.store(state as u8, Ordering::Release);
    }
    /// Whether frames can be sent in this state.
    #[inline]
    pub fn sending(&self) -> bool {
        matches!(self.get(), BusState::ErrorActive | BusState::ErrorPassive)
    }
}

/// One CAN bus as the control thread sees it.
pub trait Bus: Send {
    /// The logical name (`left`, `right_leader`, ...) or URL, for messages.
    fn name(&self) -> &str;
    /// Queues a frame without blocking. A refusal is counted as a TX drop.
    fn send(&mut self, frame: &Frame) -> Result<(), SendError>;
    /// The next received frame, if one is waiting. Never blocks.
    fn try_recv(&mut self) -> Option<TimedFrame>;
    /// Waits up to `timeout` (wall clock) for a frame. For tools and start-up; not for the control thread.
    fn recv_timeout(&mut self, timeout: Duration) -> Option<TimedFrame>;
    fn state(&self) -> BusState;
    fn counters(&self) -> BusCountersSnapshot;
}

/// Polls `try_recv` until it yields or `timeout` (wall clock) passes, sleeping briefly in between.
/// For tools and start-up only: the control thread never waits.
pub(crate) fn poll_until(timeout: Duration, mut try_recv: impl FnMut() -> Option<TimedFrame>) -> Option<TimedFrame> {
    let deadline = std::time::Instant::now() + timeout;
    loop {
        if let Some(f) = try_recv() {
            return Some(f);
        }
        let now = std::time::Instant::now();
        if now >= deadline {
            return None;
        }
        std::thread::sleep((deadline - now).min(Duration::from_micros(200)));
    }
}

/// Where a bus is, as written in the config (SPEC section 1).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum BusUrl {
    /// `socketcan:can_left`: a Linux SocketCAN interface.
    SocketCan { interface: String },
    /// `socketcand://127.0.0.1:29536/can_left`: a channel of a socketcand server (or `hvla mock`).
    Socketcand { host: String, port: u16, channel: String },
    /// `mem:left`: an in-process bus (hil_mock in the same process).
    Mem { name: String },
}

/// Why a bus URL is not usable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BusUrlError {
    pub url: String,
    pub reason: String,
}

impl fmt::Display for BusUrlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "bus URL `{}`: {}; expected socketcan:IFACE, socketcand://HOST:PORT/CHANNEL or mem:NAME",
            self.url, self.reason
        )
    }
}

impl std::error::Error for BusUrlError {}

/// Linux limits interface names to 15 bytes (IFNAMSIZ − 1).
pub const MAX_INTERFACE_NAME_LEN: usize = 15;

fn check_interface_name(url: &str, name: &str) -> Result<(), BusUrlError> {
    let err = |reason: String| Err(BusUrlError { url: url.to_string(), reason });
    if name.is_empty() {
        return err("the interface name is empty".into());
    }
    if name.len() > MAX_INTERFACE_NAME_LEN {
        return err(format!("interface name `{name}` is longer than Linux's {MAX_INTERFACE_NAME_LEN} characters"));
    }
    if !name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-' || b == b'.') {
        return err(format!("interface name `{name}` has characters other than letters, digits, `_`, `-`, `.`"));
    }
    Ok(())
}

impl core::str::FromStr for BusUrl {
    type Err = BusUrlError;

    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let err = |reason: &str| Err(BusUrlError { url: url.to_string(), reason: reason.to_string() });
        if let Some(interface) = url.strip_prefix("socketcan:") {
            check_interface_name(url, interface)?;
            return Ok(BusUrl::SocketCan { interface: interface.to_string() });
        }
        if let Some(rest) = url.strip_prefix("socketcand://") {
            let Some((authority, channel)) = rest.split_once('/') else {
                return err("no channel after the address (add /can_left)");
            };
            check_interface_name(url, channel)?;
            let Some((host, port)) = authority.rsplit_once(':') else {
                return err("no port in the address (socketcand listens on 29536)");
            };
            let host = host.trim_start_matches('[').trim_end_matches(']');
            if host.is_empty() {
                return err("the host is empty");
            }
            let Ok(port) = port.parse::<u16>() else {
                return err("the port is not a number 1–65535");
            };
            if port == 0 {
                return err("port 0 is not a server port");
            }
            return Ok(BusUrl::Socketcand { host: host.to_string(), port, channel: channel.to_string() });
        }
        if let Some(name) = url.strip_prefix("mem:") {
            if name.is_empty() {
                return err("the in-process bus name is empty");
            }
            return Ok(BusUrl::Mem { name: name.to_string() });
        }
        err("unknown scheme")
    }
}

impl fmt::Display for BusUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BusUrl::SocketCan { interface } => write!(f, "socketcan:{interface}"),
            BusUrl::Socketcand { host, port, channel } if host.contains(':') => {
                write!(f, "socketcand://[{host}]:{port}/{channel}")
            }
            BusUrl::Socketcand { host, port, channel } => write!(f, "socketcand://{host}:{port}/{channel}"),
            BusUrl::Mem { name } => write!(f, "mem:{name}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bus_urls_parse_and_print() {
        for url in [
            "socketcan:can_left",
            "socketcand://127.0.0.1:29536/can_left",
            "mem:left",
            "socketcand://[::1]:29536/can_right_ld",
        ] {
            let parsed: BusUrl = url.parse().unwrap();
            assert_eq!(parsed.to_string(), url);
        }
        assert_eq!(
            "socketcand://localhost:29536/can_left".parse::<BusUrl>().unwrap(),
            BusUrl::Socketcand { host: "localhost".into(), port: 29536, channel: "can_left".into() }
        );
    }

    #[test]
    fn bad_bus_urls_say_what_is_wrong() {
        let cases = [
            ("can_left", "unknown scheme"),
            ("socketcan:", "empty"),
            ("socketcan:a_very_long_interface_name", "15 characters"),
            ("socketcan:can left", "characters"),
            ("socketcand://127.0.0.1/can_left", "no port"),
            ("socketcand://127.0.0.1:29536", "no channel"),
            ("socketcand://127.0.0.1:99999/can_left", "port"),
            ("socketcand://:29536/can_left", "host is empty"),
            ("mem:", "empty"),
        ];
        for (url, needle) in cases {
            let e = url.parse::<BusUrl>().unwrap_err();
            assert!(e.to_string().contains(needle), "{url}: {e}");
        }
    }

    #[test]
    fn shared_state_round_trips() {
        let s = SharedBusState::new(BusState::ErrorActive);
        assert!(s.sending());
        for st in [BusState::ErrorPassive, BusState::BusOff, BusState::Down, BusState::ErrorActive] {
            s.set(st);
            assert_eq!(s.get(), st);
        }
        s.set(BusState::BusOff);
        assert!(!s.sending());
    }
}
