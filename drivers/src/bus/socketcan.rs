//! The SocketCAN backend: a Linux CAN interface (`socketcan:can_left`) through the `socketcan` crate.
//!
//! One raw CAN socket per bus, non-blocking, with every error class enabled and kernel RX stamps
//! (`SO_TIMESTAMPNS`). The RX thread waits in `poll`, drains the socket, converts each kernel stamp
//! (realtime clock) to [`MonoTime`] through a [`RealtimeOffset`] that it samples **each time it
//! wakes**, before draining, so a realtime step (NTP) can misplace at most one batch of frames;
//! a stamp that would lie in the future or more than [`MAX_KERNEL_STAMP_AGE`] in the past is
//! replaced by the drain time (see [`rx_time`]). Error frames drive the [`BusState`] through the
//! pure [`bus_state_for_error`]; ENETDOWN puts the bus down. The TX thread drains the TX ring with
//! non-blocking writes: a full kernel queue (ENOBUFS, EAGAIN) is a counted `tx_dropped`, never a wait.
//!
//! The socket is opened without netlink: whether the interface exists, is CAN and is up comes from
//! sysfs (`/sys/class/net/IFACE/{type,flags,carrier}`), and the bitrate is the interface's business
//! (`ip link set can_left up type can bitrate 1000000`).

use std::io;
use std::os::fd::AsFd;
use std::sync::Arc;
use std::time::{Duration, SystemTime};

use ::socketcan::{CanDataFrame, CanErrorFrame, CanFrame, CanSocket, EmbeddedFrame, Socket, SocketOptions, StandardId};
use rustix::event::{PollFd, PollFlags};
use rustix::io::Errno;

use super::link::{LinkStatus, ThreadedBus};
use super::open::BusOpenError;
use super::ring::RingShared;
use super::{BusCounters, BusState, RingBus, RingBusDrain, RingBusFeeder};
use crate::protocol::Frame;
use crate::time::{Clock, MonoTime, RealtimeOffset};

/// A kernel RX stamp older than this (converted) is not trusted: the realtime clock stepped
/// between offset samples, or the bus was given a clock that is not CLOCK_MONOTONIC.
pub const MAX_KERNEL_STAMP_AGE: Duration = Duration::from_secs(1);

/// Ring sizes and the idle wake-up of a SocketCAN bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SocketCanOptions {
    /// How often the RX and TX threads look at the stop flag when idle (the `poll` timeout).
    pub poll_interval: Duration,
    /// Frames the RX ring holds (one arm sends ~3040 frames/s; the control thread drains at 200 Hz).
    pub rx_ring_frames: usize,
    /// Frames the TX ring holds.
    pub tx_ring_frames: usize,
}

impl Default for SocketCanOptions {
    fn default() -> Self {
        SocketCanOptions { poll_interval: Duration::from_millis(50), rx_ring_frames: 4096, tx_ring_frames: 256 }
    }
}

// Error classes (the error frame's CAN ID) and controller-problem bits (data[1]), from the kernel's
// `include/uapi/linux/can/error.h`. Spelled out so the mapping is a pure function of plain numbers.
/// Error class: controller problems, details in `data[1]`.
pub const CAN_ERR_CRTL: u32 = 0x0004;
/// Error class: the controller went bus-off.
pub const CAN_ERR_BUSOFF: u32 = 0x0040;
/// Error class: the controller restarted (after bus-off).
pub const CAN_ERR_RESTARTED: u32 = 0x0100;
/// `data[1]`: RX or TX error counter reached the warning level (96); still error-active.
pub const CAN_ERR_CRTL_RX_WARNING: u8 = 0x04;
pub const CAN_ERR_CRTL_TX_WARNING: u8 = 0x08;
/// `data[1]`: RX or TX error counter reached the passive level (128).
pub const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
pub const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
/// `data[1]`: the controller is back to error-active.
pub const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;

/// The bus state an error frame reports, or `None` if it reports no state change (a bus error,
/// lost arbitration, an RX overflow ...: counted, but the controller state is unchanged).
///
/// `error_class` is the error frame's CAN ID without the error flag; `data` its 8 data bytes.
/// Bus-off wins over everything in the same frame, then "restarted" (back to error-active), then
/// the controller state in `data[1]`: passive beats warning; warning and "active" are error-active
/// (the warning level is a sub-state of error-active, reached from below or from passive).
pub fn bus_state_for_error(error_class: u32, data: &[u8]) -> Option<BusState> {
    if error_class & CAN_ERR_BUSOFF != 0 {
        return Some(BusState::BusOff);
    }
    if error_class & CAN_ERR_RESTARTED != 0 {
        return Some(BusState::ErrorActive);
    }
    if error_class & CAN_ERR_CRTL != 0 {
        let controller = data.get(1).copied().unwrap_or(0);
        if controller & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0 {
            return Some(BusState::ErrorPassive);
        }
        if controller & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING | CAN_ERR_CRTL_ACTIVE) != 0 {
            return Some(BusState::ErrorActive);
        }
    }
    None
}

/// [`bus_state_for_error`] of an error frame as the kernel delivers it.
pub fn bus_state_for_error_frame(frame: &CanErrorFrame) -> Option<BusState> {
    bus_state_for_error(frame.error_bits(), frame.data())
}

/// The receive time of a frame: its kernel stamp on the monotonic clock when there is one and it
/// is plausible (not after `now`, at most [`MAX_KERNEL_STAMP_AGE`] before it), else `now` (the drain time).
pub fn rx_time(kernel_stamp: Option<SystemTime>, offset: RealtimeOffset, now: MonoTime) -> MonoTime {
    match kernel_stamp.map(|s| offset.to_mono(s)) {
        Some(t) if t <= now && now.saturating_since(t) <= MAX_KERNEL_STAMP_AGE => t,
        _ => now,
    }
}

/// `ARPHRD_CAN` in `/sys/class/net/IFACE/type`.
const ARPHRD_CAN: u32 = 280;
/// `IFF_UP` in `/sys/class/net/IFACE/flags` (sysfs shows the administrative flags only).
const IFF_UP: u32 = 0x1;

/// What sysfs says about an interface, checked before the socket is opened: `type_text`,
/// `flags_text` and `carrier_text` are the contents of `/sys/class/net/IFACE/{type,flags,carrier}`
/// (empty when unreadable: then that check is skipped). Returns the state to start in:
/// error-active, or bus-off when the interface is up without carrier (a CAN controller that went
/// bus-off drops its carrier until it restarts).
pub fn check_interface(
    interface: &str,
    type_text: &str,
    flags_text: &str,
    carrier_text: &str,
) -> Result<BusState, BusOpenError> {
    if let Ok(link_type) = type_text.trim().parse::<u32>()
        && link_type != ARPHRD_CAN
    {
        return Err(BusOpenError::NotCan { interface: interface.to_string(), link_type });
    }
    if let Ok(flags) = u32::from_str_radix(flags_text.trim().trim_start_matches("0x"), 16)
        && flags & IFF_UP == 0
    {
        return Err(BusOpenError::InterfaceDown { interface: interface.to_string() });
    }
    Ok(if carrier_text.trim() == "0" { BusState::BusOff } else { BusState::ErrorActive })
}

/// Opens SocketCAN interface `interface` and starts the RX and TX threads.
pub fn open(interface: &str, clock: Arc<dyn Clock>, options: &SocketCanOptions) -> Result<ThreadedBus, BusOpenError> {
    let url = format!("socketcan:{interface}");
    let sys = std::path::Path::new("/sys/class/net");
    let mut initial = BusState::ErrorActive;
    if sys.is_dir() {
        let dir = sys.join(interface);
        if !dir.exists() {
            return Err(BusOpenError::NoInterface { interface: interface.to_string() });
        }
        let read = |name: &str| std::fs::read_to_string(dir.join(name)).unwrap_or_default();
        initial = check_interface(interface, &read("type"), &read("flags"), &read("carrier"))?;
    }
    let socket = CanSocket::open(interface).map_err(|e| open_error(interface, e))?;
    let io_err = |what: &str, source: io::Error| BusOpenError::Io { url: url.clone(), what: what.into(), source };
    socket.set_error_filter_accept_all().map_err(|e| io_err("enable error frames (CAN_RAW_ERR_FILTER)", e))?;
    socket.set_recv_timestamp(true).map_err(|e| io_err("enable kernel RX timestamps (SO_TIMESTAMPNS)", e))?;
    // Non-blocking for both threads: RX waits in poll (so it sees the stop flag), TX never waits.
    socket.set_nonblocking(true).map_err(|e| io_err("make the socket non-blocking", e))?;
    let socket = Arc::new(socket);

    let (ring, feeder, drain) = RingBus::new(url.clone(), options.rx_ring_frames, options.tx_ring_frames);
    let link = Arc::new(LinkStatus::new());
    if initial == BusState::BusOff {
        link.set_error(format!(
            "{interface} is up but has no carrier: the controller is bus-off; restart it with \
             `sudo ip link set {interface} type can restart-ms 100` or check the wiring and termination"
        ));
    }
    feeder.shared().state.set(initial);
    let poll = options.poll_interval;
    let rx = {
        let (socket, link, name) = (socket.clone(), link.clone(), interface.to_string());
        std::thread::Builder::new()
            .name(format!("can-rx {interface}"))
            .spawn(move || rx_loop(&socket, feeder, &*clock, &link, &name, poll))
            .map_err(|e| io_err("start the RX thread", e))?
    };
    let tx = {
        let (link, name) = (link.clone(), interface.to_string());
        std::thread::Builder::new()
            .name(format!("can-tx {interface}"))
            .spawn(move || tx_loop(&socket, drain, &link, &name, poll))
    };
    match tx {
        Ok(tx) => Ok(ThreadedBus::new(ring, link, vec![rx, tx], None)),
        Err(e) => {
            drop(ThreadedBus::new(ring, link, vec![rx], None));
            Err(io_err("start the TX thread", e))
        }
    }
}

fn open_error(interface: &str, e: io::Error) -> BusOpenError {
    match Errno::from_io_error(&e) {
        Some(Errno::NODEV | Errno::NXIO) => BusOpenError::NoInterface { interface: interface.to_string() },
        Some(Errno::AFNOSUPPORT | Errno::PROTONOSUPPORT) => {
            BusOpenError::NoKernelSupport { interface: interface.to_string(), reason: e.to_string() }
        }
        Some(Errno::NETDOWN) => BusOpenError::InterfaceDown { interface: interface.to_string() },
        _ => BusOpenError::Io { url: format!("socketcan:{interface}"), what: "open the CAN socket".into(), source: e },
    }
}

fn rx_loop(
    socket: &CanSocket,
    mut feeder: RingBusFeeder,
    clock: &dyn Clock,
    link: &LinkStatus,
    interface: &str,
    poll: Duration,
) {
    let poll_timeout = rustix::time::Timespec { tv_sec: poll.as_secs() as _, tv_nsec: poll.subsec_nanos() as _ };
    // One handle for the whole loop: the feeder's is borrowed while it pushes.
    let shared = feeder.shared().clone();
    while !feeder.stopped() {
        let offset = RealtimeOffset::sample();
        loop {
            match socket.read_frame_with_timestamps() {
                Ok((frame, stamps)) => {
                    let t = rx_time(stamps.socket, offset, clock.now());
                    handle_frame(frame, t, &mut feeder, &shared, link, interface);
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) if e.kind() == io::ErrorKind::InvalidData => {
                    // A datagram that is not a classic CAN frame (a CAN FD frame): consumed, not ours.
                    BusCounters::bump(&feeder.shared().counters.rx_malformed);
                }
                Err(e) => {
                    let reason = match Errno::from_io_error(&e) {
                        Some(Errno::NETDOWN) => format!("{interface}: the network is down (ENETDOWN)"),
                        Some(Errno::NODEV) => format!("{interface}: the interface disappeared (ENODEV)"),
                        _ => format!("{interface}: reading failed: {e}"),
                    };
                    link.set_error(reason);
                    feeder.shared().state.set(BusState::Down);
                    // The kernel reports such an error once; waiting a poll interval keeps an
                    // unexpected repeating error from spinning this thread.
                    std::thread::park_timeout(poll);
                    break;
                }
            }
        }
        let fd = socket.as_fd();
        let mut fds = [PollFd::new(&fd, PollFlags::IN)];
        // An error here (EINTR) just means "look again".
        let _ = rustix::event::poll(&mut fds, Some(&poll_timeout));
    }
}

fn handle_frame(
    frame: CanFrame,
    rx_time: MonoTime,
    feeder: &mut RingBusFeeder,
    shared: &RingShared,
    link: &LinkStatus,
    interface: &str,
) {
    match frame {
        CanFrame::Data(f) if !f.is_extended() => match Frame::new(::socketcan::Frame::raw_id(&f), f.data()) {
            Ok(frame) => {
                // A frame that arrives proves the interface is up and the controller on the bus.
                if matches!(shared.state.get(), BusState::Down | BusState::BusOff) {
                    shared.state.set(BusState::ErrorActive);
                }
                feeder.push(frame, rx_time);
            }
            Err(_) => BusCounters::bump(&shared.counters.rx_malformed),
        },
        // Extended IDs and remote frames are not PiPER's: counted and ignored.
        CanFrame::Data(_) | CanFrame::Remote(_) => BusCounters::bump(&shared.counters.rx_malformed),
        CanFrame::Error(e) => {
            BusCounters::bump(&shared.counters.error_frames);
            if let Some(state) = bus_state_for_error_frame(&e) {
                let before = shared.state.get();
                if state != before {
                    shared.state.set(state);
                    if state != BusState::ErrorActive {
                        link.set_error(format!("{interface}: controller {} ({})", state.name(), e.into_error()));
                    }
                }
            }
        }
    }
}

fn tx_loop(socket: &CanSocket, mut drain: RingBusDrain, link: &LinkStatus, interface: &str, poll: Duration) {
    drain.register_current_thread();
    while !drain.stopped() {
        let Some(frame) = drain.next(poll) else { continue };
        let counters = &drain.shared().counters;
        let out = StandardId::new(frame.id()).and_then(|id| CanDataFrame::new(id, frame.data()));
        let Some(out) = out else {
            // Frame guarantees an 11-bit ID and ≤ 8 bytes; this cannot happen, but is not a panic.
            BusCounters::bump(&counters.tx_dropped);
            continue;
        };
        match socket.write_frame(&out) {
            Ok(()) => BusCounters::bump(&counters.tx_frames),
            Err(e) => {
                BusCounters::bump(&counters.tx_dropped);
                match Errno::from_io_error(&e) {
                    // The kernel queue is full: the frame is dropped, never waited for.
                    Some(Errno::NOBUFS) | Some(Errno::AGAIN) => {}
                    Some(Errno::NETDOWN) => {
                        link.set_error(format!("{interface}: the network is down (ENETDOWN) while sending"));
                        drain.shared().state.set(BusState::Down);
                    }
                    _ => link.set_error(format!("{interface}: sending failed: {e}")),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ::socketcan::errors::{CAN_ERR_ACK, CAN_ERR_BUSERROR, CAN_ERR_CNT, CAN_ERR_LOSTARB, CAN_ERR_PROT};
    use std::time::UNIX_EPOCH;

    fn error_frame(class: u32, data: &[u8]) -> CanErrorFrame {
        CanErrorFrame::new_error(class, data).unwrap()
    }

    #[test]
    fn our_constants_are_the_kernels() {
        assert_eq!(CAN_ERR_CRTL, ::socketcan::errors::CAN_ERR_CRTL);
        assert_eq!(CAN_ERR_BUSOFF, ::socketcan::errors::CAN_ERR_BUSOFF);
        assert_eq!(CAN_ERR_RESTARTED, ::socketcan::errors::CAN_ERR_RESTARTED);
    }

    #[test]
    fn error_frames_map_to_bus_states() {
        let cases: &[(u32, &[u8], Option<BusState>, &str)] = &[
            // The kernel's can_change_state(): CRTL | CNT with the new state in data[1], counters in 6/7.
            (CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x20, 0, 0, 0, 0, 128, 0], Some(BusState::ErrorPassive), "tx passive"),
            (CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x10, 0, 0, 0, 0, 0, 128], Some(BusState::ErrorPassive), "rx passive"),
            (
                CAN_ERR_CRTL | CAN_ERR_CNT,
                &[0, 0x30, 0, 0, 0, 0, 130, 130],
                Some(BusState::ErrorPassive),
                "both passive",
            ),
            (CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x0C, 0, 0, 0, 0, 96, 96], Some(BusState::ErrorActive), "warning"),
            (CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x40, 0, 0, 0, 0, 0, 0], Some(BusState::ErrorActive), "back to active"),
            (
                CAN_ERR_CRTL | CAN_ERR_CNT,
                &[0, 0x28, 0, 0, 0, 0, 128, 96],
                Some(BusState::ErrorPassive),
                "passive beats warning",
            ),
            (CAN_ERR_BUSOFF, &[0; 8], Some(BusState::BusOff), "bus-off"),
            (CAN_ERR_BUSOFF | CAN_ERR_CRTL, &[0, 0x20, 0, 0, 0, 0, 0, 0], Some(BusState::BusOff), "bus-off wins"),
            (CAN_ERR_RESTARTED, &[0; 8], Some(BusState::ErrorActive), "restarted"),
            (CAN_ERR_CRTL, &[0, 0x01, 0, 0, 0, 0, 0, 0], None, "rx overflow: no state"),
            (CAN_ERR_PROT | CAN_ERR_BUSERROR, &[0, 0, 0x08, 0x0A, 0, 0, 0, 0], None, "bus error"),
            (CAN_ERR_ACK, &[0; 8], None, "no ack"),
            (CAN_ERR_LOSTARB, &[3, 0, 0, 0, 0, 0, 0, 0], None, "lost arbitration"),
        ];
        for &(class, data, want, what) in cases {
            assert_eq!(bus_state_for_error(class, data), want, "{what}");
            assert_eq!(bus_state_for_error_frame(&error_frame(class, data)), want, "{what} (as a kernel frame)");
        }
        assert_eq!(bus_state_for_error(CAN_ERR_CRTL, &[]), None, "a short frame does not panic");
    }

    #[test]
    fn kernel_stamps_convert_and_implausible_ones_fall_back_to_drain_time() {
        let offset = RealtimeOffset::from_nanos(1_000_000_000_000_000_000);
        let now = MonoTime::from_nanos(50_000_000_000);
        let stamp = |mono_ns: u64| UNIX_EPOCH + Duration::from_nanos(1_000_000_000_000_000_000 + mono_ns);
        assert_eq!(rx_time(Some(stamp(49_999_000_000)), offset, now), MonoTime::from_nanos(49_999_000_000));
        assert_eq!(rx_time(Some(stamp(50_000_000_001)), offset, now), now, "future: drain time");
        assert_eq!(rx_time(Some(stamp(48_000_000_000)), offset, now), now, "2 s old: drain time");
        assert_eq!(rx_time(None, offset, now), now, "no stamp: drain time");
    }

    #[test]
    fn sysfs_tells_missing_down_and_non_can_interfaces() {
        assert_eq!(check_interface("can_left", "280\n", "0xc1\n", "1\n").unwrap(), BusState::ErrorActive);
        assert_eq!(check_interface("can_left", "280\n", "0x1\n", "0\n").unwrap(), BusState::BusOff, "no carrier");
        let down = check_interface("can_left", "280\n", "0x80\n", "").unwrap_err().to_string();
        assert!(down.contains("ip link set can_left up type can bitrate 1000000"), "{down}");
        let eth = check_interface("eth0", "1\n", "0x1003\n", "1\n").unwrap_err().to_string();
        assert!(eth.contains("eth0") && eth.contains("not a CAN interface"), "{eth}");
        assert_eq!(check_interface("can_left", "", "", "").unwrap(), BusState::ErrorActive, "unreadable: try");
    }

    #[test]
    fn a_missing_interface_says_what_to_do() {
        let e = open("hvla_nonexist", Arc::new(crate::time::MonotonicClock), &SocketCanOptions::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("hvla_nonexist") && e.contains("ip link"), "{e}");
    }
}
