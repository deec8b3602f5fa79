//! Opening a bus from its URL (`socketcan:can_left`, `socketcand://127.0.0.1:29536/can_left`, `mem:left`).
//!
//! [`open`] picks the backend; [`open_with_link`] also hands back the backend's [`LinkStatus`]
//! (why a threaded bus went down), for tools and messages. Every [`BusOpenError`] says what to do.

use core::fmt;
use std::sync::Arc;
use std::time::Duration;

use super::link::{LinkStatus, ThreadedBus};
use super::socketcand::{self, SocketcandOptions};
use super::{Bus, BusUrl, MemNetwork};
use crate::time::Clock;

/// Why a bus could not be opened.
#[derive(Debug)]
pub enum BusOpenError {
    /// This build or call cannot open that kind of bus.
    Unsupported { url: String, reason: String },
    /// A `mem:` bus with no free endpoint (no in-process hil_mock offered one).
    MemUnavailable { name: String },
    /// No TCP connection to the socketcand server.
    Connect { addr: String, reason: String },
    /// The socketcand server did not do something in time.
    Timeout { addr: String, waiting_for: String, timeout: Duration },
    /// The socketcand server refused the channel (`< error … >` to `< open CHANNEL >`).
    ChannelRefused { addr: String, channel: String, reply: String },
    /// The socketcand server broke the handshake (closed, or answered something else).
    Handshake { addr: String, reason: String },
    /// SocketCAN: no network interface of that name.
    NoInterface { interface: String },
    /// SocketCAN: the interface exists but is down.
    InterfaceDown { interface: String },
    /// SocketCAN: the interface is not a CAN interface (its ARPHRD type).
    NotCan { interface: String, link_type: u32 },
    /// SocketCAN: the kernel has no CAN sockets.
    NoKernelSupport { interface: String, reason: String },
    /// Another I/O failure while setting the bus up.
    Io { url: String, what: String, source: std::io::Error },
}

const SOCKETCAND_HINT: &str = "is `hvla mock --listen` or socketcand running?";

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

impl fmt::Display for BusOpenError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        use BusOpenError::*;
        match self {
            Unsupported { url, reason } => write!(f, "cannot open bus `{url}`: {reason}"),
            MemUnavailable { name } => write!(
                f,
                "no free in-process bus `mem:{name}`: mem: buses exist only inside one process, \
                 offered by an in-process hil_mock; use socketcand://127.0.0.1:29536/CHANNEL for `hvla mock --listen`"
            ),
            Connect { addr, reason } => {
                write!(f, "cannot connect to socketcand at {addr}: {reason}; {SOCKETCAND_HINT}")
            }
            Timeout { addr, waiting_for, timeout } => {
                write!(f, "socketcand at {addr} did not {waiting_for} within {} s; {SOCKETCAND_HINT}", secs(*timeout))
            }
            ChannelRefused { addr, channel, reply } => write!(
                f,
                "socketcand at {addr} refused channel `{channel}` (`< error {reply} >`); check the channel name \
                 (hvla mock serves can_left, can_right, can_left_ld, can_right_ld; socketcand serves the \
                 interfaces given to its -i option)"
            ),
            Handshake { addr, reason } => write!(f, "socketcand handshake with {addr} failed: {reason}"),
            NoInterface { interface } => write!(
                f,
                "no network interface `{interface}`: plug in the CAN adapter and look for it with `ip link show`; \
                 rename it with `sudo ip link set can0 name {interface}` (or a udev rule), then bring it up with \
                 `sudo ip link set {interface} up type can bitrate 1000000`"
            ),
            InterfaceDown { interface } => write!(
                f,
                "CAN interface `{interface}` is down: bring it up with \
                 `sudo ip link set {interface} up type can bitrate 1000000` (for a vcan: `sudo ip link set {interface} up`)"
            ),
            NotCan { interface, link_type } => write!(
                f,
                "`{interface}` is not a CAN interface (link type {link_type}, CAN is 280); \
                 `ip -details link show` lists the CAN ones"
            ),
            NoKernelSupport { interface, reason } => write!(
                f,
                "cannot open a CAN socket for `{interface}` ({reason}): load SocketCAN with `sudo modprobe can_raw`"
            ),
            Io { url, what, source } => write!(f, "bus `{url}`: could not {what}: {source}"),
        }
    }
}

impl std::error::Error for BusOpenError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            BusOpenError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// An opened bus and, for threaded backends, why it last failed.
pub struct OpenedBus {
    pub bus: Box<dyn Bus>,
    /// `None` for the in-process bus (it cannot fail on its own).
    pub link: Option<Arc<LinkStatus>>,
    /// The backend's RX thread (see [`ThreadedBus::rx_pthread`]); `None` for the in-process bus.
    #[cfg(unix)]
    pub rx_thread: Option<std::os::unix::thread::RawPthread>,
}

impl fmt::Debug for OpenedBus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("OpenedBus")
            .field("name", &self.bus.name())
            .field("state", &self.bus.state())
            .field("link", &self.link)
            .finish()
    }
}

/// Opens the bus `url` names: a socketcand connection (handshake done, threads running), a
/// SocketCAN interface, or a free endpoint of `mem` (which only in-process runs have).
pub fn open(url: &BusUrl, clock: Arc<dyn Clock>, mem: Option<&MemNetwork>) -> Result<Box<dyn Bus>, BusOpenError> {
    open_with_link(url, clock, mem).map(|o| o.bus)
}

/// [`open`], also returning the backend's [`LinkStatus`].
pub fn open_with_link(
    url: &BusUrl,
    clock: Arc<dyn Clock>,
    mem: Option<&MemNetwork>,
) -> Result<OpenedBus, BusOpenError> {
    match url {
        BusUrl::Socketcand { host, port, channel } => {
            let bus = socketcand::connect(host, *port, channel, clock, &SocketcandOptions::default())?;
            Ok(threaded(bus))
        }
        BusUrl::SocketCan { interface } => open_socketcan(url, interface, clock),
        BusUrl::Mem { name } => {
            let endpoint =
                mem.and_then(|m| m.take(name)).ok_or_else(|| BusOpenError::MemUnavailable { name: name.clone() })?;
            Ok(OpenedBus {
                bus: Box::new(endpoint),
                link: None,
                #[cfg(unix)]
                rx_thread: None,
            })
        }
    }
}

#[cfg(target_os = "linux")]
fn open_socketcan(_url: &BusUrl, interface: &str, clock: Arc<dyn Clock>) -> Result<OpenedBus, BusOpenError> {
    let bus = super::socketcan::open(interface, clock, &super::socketcan::SocketCanOptions::default())?;
    Ok(threaded(bus))
}

fn threaded(bus: ThreadedBus) -> OpenedBus {
    OpenedBus {
        link: Some(bus.link().clone()),
        #[cfg(unix)]
        rx_thread: bus.rx_pthread(),
        bus: Box::new(bus),
    }
}

#[cfg(not(target_os = "linux"))]
fn open_socketcan(url: &BusUrl, _interface: &str, _clock: Arc<dyn Clock>) -> Result<OpenedBus, BusOpenError> {
    Err(BusOpenError::Unsupported {
        url: url.to_string(),
        reason: "SocketCAN exists only on Linux; use socketcand://HOST:PORT/CHANNEL".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::MemBus;
    use crate::time::MonoTime;
    use crate::time::SimClock;

    #[test]
    fn mem_urls_take_offered_endpoints_and_say_when_there_is_none() {
        let clock = SimClock::new(MonoTime::ZERO);
        let net = MemNetwork::new();
        for ep in MemBus::endpoints("left", clock.clone(), 2, 4) {
            net.offer("left", ep);
        }
        let url: BusUrl = "mem:left".parse().unwrap();
        let mut a = open(&url, clock.clone(), Some(&net)).unwrap();
        let mut b = open(&url, clock.clone(), Some(&net)).unwrap();
        a.send(&crate::protocol::Frame::from_payload(0x2A1, [1; 8])).unwrap();
        assert_eq!(b.try_recv().unwrap().frame.id(), 0x2A1);
        let e = open(&url, clock.clone(), Some(&net)).err().unwrap().to_string();
        assert!(e.contains("mem:left") && e.contains("in-process"), "{e}");
        let e = open(&url, clock, None).err().unwrap().to_string();
        assert!(e.contains("mem:left"), "{e}");
    }
}
