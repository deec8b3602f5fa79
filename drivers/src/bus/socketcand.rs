//! The socketcand client: a CAN bus reached over TCP (a socketcand server, or `hvla mock --listen`).
//!
//! The protocol is the subset python-can's client speaks (SPEC section 7): the server greets
//! `< hi >`; the client sends `< open CHANNEL >` (→ `< ok >` or `< error … >`) and `< rawmode >`
//! (→ `< ok >`); then frames arrive as `< frame ID SECS.USECS HEX >` and the client sends
//! `< send ID LEN B0 … >`. TCP delivers a byte stream, not lines: [`SocketcandParser`] takes bytes
//! in any fragmentation (a frame split over reads, several messages and the `< ok >` in one read,
//! garbage between messages) and yields one [`SocketcandEvent`] per `< … >`.
//!
//! Frames are stamped with the local [`Clock`] when their bytes are read: the socketcand stamp is
//! another host's clock and is never used for freshness ([`SocketcandEvent::Frame`] keeps it for
//! logging). A closed or broken connection puts the bus [`BusState::Down`] with the reason in its
//! [`LinkStatus`]; there is no reconnect here (a bus handle that went down stays down: whoever
//! opened it decides whether to open it again).

use std::io::{self, Read, Write};
use std::net::{Shutdown, TcpStream, ToSocketAddrs};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::link::{LinkStatus, ThreadedBus};
use super::open::BusOpenError;
use super::{BusCounters, BusState, RingBus, RingBusDrain, RingBusFeeder};
use crate::protocol::{Frame, MAX_STANDARD_ID};
use crate::time::{Clock, MonoTime};

/// Longest `< … >` message accepted; a frame line is under 50 bytes. Longer means the stream is
/// not socketcand (or lost a `>`): the bytes are dropped and counted as malformed.
pub const MAX_MESSAGE_BYTES: usize = 256;

/// Timeouts and ring sizes of a socketcand connection.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SocketcandOptions {
    /// How long to wait for the TCP connection.
    pub connect_timeout: Duration,
    /// How long to wait for each handshake reply (`< hi >`, then each `< ok >`).
    pub handshake_timeout: Duration,
    /// How often the RX and TX threads look at the stop flag when idle.
    pub poll_interval: Duration,
    /// Frames the RX ring holds (one arm sends ~3040 frames/s; the control thread drains at 200 Hz).
    pub rx_ring_frames: usize,
    /// Frames the TX ring holds.
    pub tx_ring_frames: usize,
}

impl Default for SocketcandOptions {
    fn default() -> Self {
        SocketcandOptions {
            connect_timeout: Duration::from_secs(2),
            handshake_timeout: Duration::from_secs(2),
            poll_interval: Duration::from_millis(50),
            rx_ring_frames: 4096,
            tx_ring_frames: 256,
        }
    }
}

/// One `< … >` message from a socketcand server, or a reason some bytes were not one.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SocketcandEvent {
    /// `< hi >`: the greeting.
    Hi,
    /// `< ok >`: the last command was accepted.
    Ok,
    /// `< error TEXT >`: a refused command, or a bus error the server reports.
    Error(String),
    /// `< frame ID SECS.USECS HEX >`.
    Frame {
        frame: Frame,
        /// The server's stamp in microseconds on *its* clock: for logs only, never for freshness.
        remote_stamp_us: u64,
    },
    /// Bytes that are not a message this client can use (counted as `rx_malformed`).
    Malformed(&'static str),
    /// A well-formed message this client does not use (`< echo >` ...): ignored.
    Other(String),
}

/// Turns a socketcand byte stream, in whatever pieces TCP delivers it, into [`SocketcandEvent`]s.
#[derive(Debug, Default, Clone)]
pub struct SocketcandParser {
    buf: Vec<u8>,
    /// Where the unparsed bytes of `buf` start.
    start: usize,
    /// Garbage since the last message was reported already: a run of it counts once, however
    /// TCP cut it up.
    in_garbage: bool,
}

impl SocketcandParser {
    pub fn new() -> SocketcandParser {
        SocketcandParser { buf: Vec::with_capacity(8192), start: 0, in_garbage: false }
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start == self.buf.len() {
            self.buf.clear();
        } else if self.start > 0 {
            self.buf.drain(..self.start);
        }
        self.start = 0;
        self.buf.extend_from_slice(bytes);
    }

    /// The next complete event, or `None` until more bytes arrive.
    pub fn next_event(&mut self) -> Option<SocketcandEvent> {
        let rest = &self.buf[self.start..];
        let end = rest.iter().position(|&b| b == b'<');
        let outside = &rest[..end.unwrap_or(rest.len())];
        let new_garbage = !self.in_garbage && outside.iter().any(|b| !b.is_ascii_whitespace());
        self.start += outside.len();
        if new_garbage {
            self.in_garbage = true;
            return Some(SocketcandEvent::Malformed("bytes outside `< … >`"));
        }
        end?;
        let rest = &self.buf[self.start..];
        let body = &rest[1..];
        match body.iter().position(|&b| b == b'<' || b == b'>') {
            None if rest.len() > MAX_MESSAGE_BYTES => {
                self.start = self.buf.len();
                // What follows of this message is part of the same garbage.
                self.in_garbage = true;
                Some(SocketcandEvent::Malformed("a message longer than any socketcand message"))
            }
            None => None, // the rest of the message is still on the wire
            Some(j) if body[j] == b'<' => {
                self.start += 1 + j;
                self.in_garbage = false;
                Some(SocketcandEvent::Malformed("a message cut off by the next `<`"))
            }
            Some(j) => {
                let event = parse_message(&body[..j]);
                self.start += j + 2;
                self.in_garbage = false;
                Some(event)
            }
        }
    }
}

fn parse_message(body: &[u8]) -> SocketcandEvent {
    let Ok(text) = core::str::from_utf8(body) else {
        return SocketcandEvent::Malformed("a message that is not ASCII text");
    };
    let text = text.trim();
    let (word, rest) = text.split_once(|c: char| c.is_ascii_whitespace()).unwrap_or((text, ""));
    let rest = rest.trim();
    match word {
        "" => SocketcandEvent::Malformed("an empty message"),
        w if w.eq_ignore_ascii_case("hi") && rest.is_empty() => SocketcandEvent::Hi,
        w if w.eq_ignore_ascii_case("ok") && rest.is_empty() => SocketcandEvent::Ok,
        w if w.eq_ignore_ascii_case("error") => SocketcandEvent::Error(rest.to_string()),
        w if w.eq_ignore_ascii_case("frame") => parse_frame(rest),
        _ => SocketcandEvent::Other(text.to_string()),
    }
}

fn hex_value(b: u8) -> Option<u8> {
    (b as char).to_digit(16).map(|d| d as u8)
}

fn parse_frame(fields: &str) -> SocketcandEvent {
    use SocketcandEvent::Malformed;
    let mut tokens = fields.split_ascii_whitespace();
    let (Some(id_text), Some(stamp_text)) = (tokens.next(), tokens.next()) else {
        return Malformed("a frame without ID or timestamp");
    };
    let data_text = tokens.next().unwrap_or("");
    if tokens.next().is_some() {
        return Malformed("a frame with more fields than ID, timestamp and data");
    }
    if !id_text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Malformed("a frame ID that is not hex");
    }
    let id = match id_text.len() {
        1..=3 => match u32::from_str_radix(id_text, 16) {
            Ok(id) if id <= MAX_STANDARD_ID => id,
            _ => return Malformed("a 3-digit frame ID above 0x7FF"),
        },
        8 => return Malformed("an extended (29-bit) frame ID; PiPER uses 11-bit IDs"),
        _ => return Malformed("a frame ID that is neither 3 nor 8 hex digits"),
    };
    let Some(remote_stamp_us) = parse_stamp_us(stamp_text) else {
        return Malformed("a frame timestamp that is not SECS.USECS");
    };
    let hex = data_text.as_bytes();
    if !hex.len().is_multiple_of(2) || hex.len() > 16 {
        return Malformed("frame data that is not 0–8 bytes of contiguous hex");
    }
    let mut data = [0u8; 8];
    for (i, pair) in hex.chunks(2).enumerate() {
        let (Some(hi), Some(lo)) = (hex_value(pair[0]), hex_value(pair[1])) else {
            return Malformed("frame data that is not hex");
        };
        data[i] = (hi << 4) | lo;
    }
    match Frame::new(id, &data[..hex.len() / 2]) {
        Ok(frame) => SocketcandEvent::Frame { frame, remote_stamp_us },
        Err(_) => Malformed("a frame that is not classic CAN"),
    }
}

/// `SECS.USECS` (socketcand prints `%d.%06d`) as microseconds; also a bare `SECS`.
fn parse_stamp_us(text: &str) -> Option<u64> {
    let (secs, frac) = text.split_once('.').unwrap_or((text, ""));
    if secs.is_empty() || !secs.bytes().all(|b| b.is_ascii_digit()) || frac.len() > 6 {
        return None;
    }
    if !frac.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let secs: u64 = secs.parse().ok()?;
    let mut micros: u64 = if frac.is_empty() { 0 } else { frac.parse().ok()? };
    for _ in frac.len()..6 {
        micros *= 10;
    }
    secs.checked_mul(1_000_000)?.checked_add(micros)
}

/// Appends `< send ID LEN B0 … >` for `frame` (ID as 3 upper-case hex digits, bytes as 2).
pub fn format_send(frame: &Frame, out: &mut Vec<u8>) {
    const DIGITS: &[u8; 16] = b"0123456789ABCDEF";
    let id = frame.id();
    out.extend_from_slice(b"< send ");
    out.extend_from_slice(&[
        DIGITS[(id >> 8) as usize & 0xF],
        DIGITS[(id >> 4) as usize & 0xF],
        DIGITS[id as usize & 0xF],
    ]);
    out.push(b' ');
    out.push(b'0' + frame.len() as u8); // 0–8: one digit
    for &b in frame.data() {
        out.extend_from_slice(&[b' ', DIGITS[(b >> 4) as usize], DIGITS[(b & 0xF) as usize]]);
    }
    out.extend_from_slice(b" >");
}

/// Handles an event that arrived after (or during) the handshake: frames go into the ring.
fn handle_stream_event(
    event: SocketcandEvent,
    rx_time: MonoTime,
    feeder: &mut RingBusFeeder,
    link: &LinkStatus,
    addr: &str,
) {
    let counters = &feeder.shared().counters;
    match event {
        SocketcandEvent::Frame { frame, .. } => feeder.push(frame, rx_time),
        SocketcandEvent::Malformed(_) => BusCounters::bump(&counters.rx_malformed),
        SocketcandEvent::Error(text) => {
            BusCounters::bump(&counters.error_frames);
            link.set_error(format!("socketcand at {addr} reported an error: {text}"));
        }
        SocketcandEvent::Hi | SocketcandEvent::Ok | SocketcandEvent::Other(_) => {}
    }
}

/// What the handshake waits for.
#[derive(Debug, Clone, Copy)]
enum Awaiting<'a> {
    Greeting,
    OpenReply(&'a str),
    RawmodeReply,
}

impl Awaiting<'_> {
    fn describe(&self) -> String {
        match self {
            Awaiting::Greeting => "greet".to_string(),
            Awaiting::OpenReply(channel) => format!("answer `< open {channel} >`"),
            Awaiting::RawmodeReply => "answer `< rawmode >`".to_string(),
        }
    }
}

struct Handshake<'a> {
    stream: &'a mut TcpStream,
    parser: &'a mut SocketcandParser,
    feeder: &'a mut RingBusFeeder,
    link: &'a LinkStatus,
    clock: &'a dyn Clock,
    addr: &'a str,
    timeout: Duration,
    /// When the last bytes were read: the receive time of frames that came with the handshake.
    last_read: MonoTime,
}

impl Handshake<'_> {
    fn wait_for(&mut self, what: Awaiting<'_>) -> Result<(), BusOpenError> {
        let deadline = Instant::now() + self.timeout;
        let mut buf = [0u8; 4096];
        loop {
            while let Some(event) = self.parser.next_event() {
                match (what, event) {
                    (Awaiting::Greeting, SocketcandEvent::Hi) => return Ok(()),
                    (Awaiting::OpenReply(_) | Awaiting::RawmodeReply, SocketcandEvent::Ok) => return Ok(()),
                    (Awaiting::OpenReply(channel), SocketcandEvent::Error(reply)) => {
                        return Err(BusOpenError::ChannelRefused {
                            addr: self.addr.to_string(),
                            channel: channel.to_string(),
                            reply,
                        });
                    }
                    (Awaiting::Greeting | Awaiting::RawmodeReply, SocketcandEvent::Error(reply)) => {
                        return Err(BusOpenError::Handshake {
                            addr: self.addr.to_string(),
                            reason: format!("it did not {} but sent `< error {reply} >`", what.describe()),
                        });
                    }
                    (_, other) => handle_stream_event(other, self.last_read, self.feeder, self.link, self.addr),
                }
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(BusOpenError::Timeout {
                    addr: self.addr.to_string(),
                    waiting_for: what.describe(),
                    timeout: self.timeout,
                });
            }
            let io_err = |e: io::Error, addr: &str| BusOpenError::Io {
                url: format!("socketcand://{addr}"),
                what: "set a read timeout on the connection".into(),
                source: e,
            };
            self.stream.set_read_timeout(Some(deadline - now)).map_err(|e| io_err(e, self.addr))?;
            match self.stream.read(&mut buf) {
                Ok(0) => {
                    return Err(BusOpenError::Handshake {
                        addr: self.addr.to_string(),
                        reason: format!("it closed the connection before it did {}", what.describe()),
                    });
                }
                Ok(n) => {
                    self.last_read = self.clock.now();
                    self.parser.push(&buf[..n]);
                }
                Err(e) if is_timeout(&e) || e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => {
                    return Err(BusOpenError::Handshake {
                        addr: self.addr.to_string(),
                        reason: format!("reading from it failed ({e}) before it did {}", what.describe()),
                    });
                }
            }
        }
    }

    fn send_command(&mut self, command: &str) -> Result<(), BusOpenError> {
        self.stream.write_all(command.as_bytes()).map_err(|e| BusOpenError::Handshake {
            addr: self.addr.to_string(),
            reason: format!("sending `{command}` failed: {e}"),
        })
    }
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut)
}

fn connect_tcp(host: &str, port: u16, timeout: Duration) -> Result<TcpStream, BusOpenError> {
    let addr = format!("{host}:{port}");
    let candidates = (host, port)
        .to_socket_addrs()
        .map_err(|e| BusOpenError::Connect { addr: addr.clone(), reason: format!("cannot resolve `{host}`: {e}") })?;
    let mut last: Option<io::Error> = None;
    for candidate in candidates {
        match TcpStream::connect_timeout(&candidate, timeout) {
            Ok(stream) => return Ok(stream),
            Err(e) => last = Some(e),
        }
    }
    Err(match last {
        Some(e) if is_timeout(&e) => {
            BusOpenError::Timeout { addr, waiting_for: "accept the connection".into(), timeout }
        }
        Some(e) => BusOpenError::Connect { addr, reason: e.to_string() },
        None => BusOpenError::Connect { addr, reason: format!("`{host}` resolves to no address") },
    })
}

/// Connects to channel `channel` of the socketcand server at `host:port`, completes the handshake,
/// and starts the RX and TX threads.
pub fn connect(
    host: &str,
    port: u16,
    channel: &str,
    clock: Arc<dyn Clock>,
    options: &SocketcandOptions,
) -> Result<ThreadedBus, BusOpenError> {
    let addr = if host.contains(':') { format!("[{host}]:{port}") } else { format!("{host}:{port}") };
    let url = format!("socketcand://{addr}/{channel}");
    let mut stream = connect_tcp(host, port, options.connect_timeout)?;
    let io_err = |what: &str, source: io::Error| BusOpenError::Io { url: url.clone(), what: what.into(), source };
    // Frames are small and latency matters more than packet count.
    stream.set_nodelay(true).map_err(|e| io_err("set TCP_NODELAY", e))?;

    let (ring, mut feeder, drain) = RingBus::new(url.clone(), options.rx_ring_frames, options.tx_ring_frames);
    let link = Arc::new(LinkStatus::new());
    let mut parser = SocketcandParser::new();
    let mut hs = Handshake {
        stream: &mut stream,
        parser: &mut parser,
        feeder: &mut feeder,
        link: &link,
        clock: clock.as_ref(),
        addr: &addr,
        timeout: options.handshake_timeout,
        last_read: clock.now(),
    };
    hs.wait_for(Awaiting::Greeting)?;
    hs.send_command(&format!("< open {channel} >"))?;
    hs.wait_for(Awaiting::OpenReply(channel))?;
    hs.send_command("< rawmode >")?;
    hs.wait_for(Awaiting::RawmodeReply)?;
    // Frames that came in the same read as the last `< ok >` are already here.
    let last_read = hs.last_read;
    while let Some(event) = parser.next_event() {
        handle_stream_event(event, last_read, &mut feeder, &link, &addr);
    }
    stream.set_read_timeout(Some(options.poll_interval)).map_err(|e| io_err("set a read timeout", e))?;
    let tx_stream = stream.try_clone().map_err(|e| io_err("clone the connection for the TX thread", e))?;
    let wake_stream = stream.try_clone().map_err(|e| io_err("clone the connection", e))?;
    feeder.shared().state.set(BusState::ErrorActive);

    let rx = {
        let (link, addr, clock) = (link.clone(), addr.clone(), clock.clone());
        std::thread::Builder::new()
            .name(format!("can-rx {channel}"))
            .spawn(move || rx_loop(stream, parser, feeder, &*clock, &link, &addr))
            .map_err(|e| io_err("start the RX thread", e))?
    };
    let tx = {
        let (link, addr, poll) = (link.clone(), addr.clone(), options.poll_interval);
        std::thread::Builder::new()
            .name(format!("can-tx {channel}"))
            .spawn(move || tx_loop(tx_stream, drain, &link, &addr, poll))
    };
    let tx = match tx {
        Ok(tx) => tx,
        Err(e) => {
            // The RX thread ends when its ring's handle is dropped with the ThreadedBus below.
            let _ = wake_stream.shutdown(Shutdown::Both);
            drop(ThreadedBus::new(ring, link, vec![rx], None));
            return Err(io_err("start the TX thread", e));
        }
    };
    let wake: Box<dyn FnOnce() + Send> = Box::new(move || {
        // Wakes the RX thread out of `read` and the TX thread out of a blocked `write`.
        let _ = wake_stream.shutdown(Shutdown::Both);
    });
    Ok(ThreadedBus::new(ring, link, vec![rx, tx], Some(wake)))
}

fn rx_loop(
    mut stream: TcpStream,
    mut parser: SocketcandParser,
    mut feeder: RingBusFeeder,
    clock: &dyn Clock,
    link: &LinkStatus,
    addr: &str,
) {
    let mut buf = [0u8; 8192];
    let down = |feeder: &RingBusFeeder, reason: String| {
        if !feeder.stopped() {
            link.set_error(reason);
            feeder.shared().state.set(BusState::Down);
        }
    };
    while !feeder.stopped() {
        match stream.read(&mut buf) {
            Ok(0) => {
                down(&feeder, format!("socketcand at {addr} closed the connection"));
                return;
            }
            Ok(n) => {
                // One receive time for everything in this read: that is when it reached this host.
                let rx_time = clock.now();
                parser.push(&buf[..n]);
                while let Some(event) = parser.next_event() {
                    handle_stream_event(event, rx_time, &mut feeder, link, addr);
                }
            }
            Err(e) if is_timeout(&e) || e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => {
                down(&feeder, format!("reading from socketcand at {addr} failed: {e}"));
                return;
            }
        }
    }
}

fn tx_loop(mut stream: TcpStream, mut drain: RingBusDrain, link: &LinkStatus, addr: &str, poll: Duration) {
    /// Frames written with one `write` when the ring holds several.
    const MAX_BATCH_FRAMES: u64 = 32;
    drain.register_current_thread();
    let mut out = Vec::with_capacity(64 * MAX_BATCH_FRAMES as usize);
    while !drain.stopped() {
        let Some(first) = drain.next(poll) else { continue };
        out.clear();
        format_send(&first, &mut out);
        let mut batch = 1u64;
        while batch < MAX_BATCH_FRAMES {
            let Some(frame) = drain.next(Duration::ZERO) else { break };
            format_send(&frame, &mut out);
            batch += 1;
        }
        let counters = &drain.shared().counters;
        // A slow server blocks this thread, never the caller: the ring fills and `send` counts drops.
        match stream.write_all(&out) {
            Ok(()) => {
                counters.tx_frames.fetch_add(batch, std::sync::atomic::Ordering::Relaxed);
            }
            Err(e) => {
                counters.tx_dropped.fetch_add(batch, std::sync::atomic::Ordering::Relaxed);
                if !drain.stopped() {
                    link.set_error(format!("writing to socketcand at {addr} failed: {e}"));
                    drain.shared().state.set(BusState::Down);
                    // Wakes the RX thread: the connection is no use any more.
                    let _ = stream.shutdown(Shutdown::Both);
                }
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn events(parser: &mut SocketcandParser) -> Vec<SocketcandEvent> {
        std::iter::from_fn(|| parser.next_event()).collect()
    }

    fn frame(id: u32, data: &[u8], remote_stamp_us: u64) -> SocketcandEvent {
        SocketcandEvent::Frame { frame: Frame::new(id, data).unwrap(), remote_stamp_us }
    }

    const TRANSCRIPT: &[u8] = b"< hi >< ok >< ok >< frame 2A1 1700000000.000123 0102030405060708 >  \r\n\
        < frame 2a5 12.5 00015F90 >junk< error bus error >< frame 151 3.000000  >< echo >";

    fn transcript_events() -> Vec<SocketcandEvent> {
        vec![
            SocketcandEvent::Hi,
            SocketcandEvent::Ok,
            SocketcandEvent::Ok,
            frame(0x2A1, &[1, 2, 3, 4, 5, 6, 7, 8], 1_700_000_000_000_123),
            frame(0x2A5, &[0x00, 0x01, 0x5F, 0x90], 12_500_000),
            SocketcandEvent::Malformed("bytes outside `< … >`"),
            SocketcandEvent::Error("bus error".into()),
            frame(0x151, &[], 3_000_000),
            SocketcandEvent::Other("echo".into()),
        ]
    }

    #[test]
    fn parses_a_coalesced_stream() {
        let mut p = SocketcandParser::new();
        p.push(TRANSCRIPT);
        assert_eq!(events(&mut p), transcript_events());
    }

    #[test]
    fn any_split_gives_the_same_events() {
        for split in 0..=TRANSCRIPT.len() {
            let mut p = SocketcandParser::new();
            p.push(&TRANSCRIPT[..split]);
            let mut got = events(&mut p);
            p.push(&TRANSCRIPT[split..]);
            got.extend(events(&mut p));
            assert_eq!(got, transcript_events(), "split at {split}");
        }
        let mut p = SocketcandParser::new();
        let mut got = Vec::new();
        for b in TRANSCRIPT {
            p.push(std::slice::from_ref(b));
            got.extend(events(&mut p));
        }
        assert_eq!(got, transcript_events(), "byte by byte");
    }

    #[test]
    fn malformed_frames_are_reported_and_the_stream_goes_on() {
        let cases: &[&[u8]] = &[
            b"< frame 12345678 1.000000 00 >",       // extended
            b"< frame 800 1.000000 00 >",            // above 0x7FF
            b"< frame 2A1 1.000000 ABC >",           // odd hex
            b"< frame 2A1 1.000000 0G >",            // not hex
            b"< frame 2A1 x 00 >",                   // bad stamp
            b"< frame 2A1 >",                        // no stamp
            b"< frame 2A1 1.0 00 11 >",              // spaced data
            b"< frame 2A1 1.0 000102030405060708 >", // 9 bytes
            b"< frame 2A1 1.0000001 00 >",           // 7 fraction digits
            b"< >",
        ];
        for case in cases {
            let mut p = SocketcandParser::new();
            p.push(case);
            p.push(b"< frame 2A2 1.000000 00 >");
            let got = events(&mut p);
            assert!(matches!(got[0], SocketcandEvent::Malformed(_)), "{}: {got:?}", String::from_utf8_lossy(case));
            assert_eq!(got[1], frame(0x2A2, &[0], 1_000_000));
            assert_eq!(got.len(), 2);
        }
    }

    #[test]
    fn a_lost_close_bracket_or_an_endless_message_resynchronises() {
        let mut p = SocketcandParser::new();
        p.push(b"< frame 2A1 1.0 00 < ok >");
        assert_eq!(
            events(&mut p),
            vec![SocketcandEvent::Malformed("a message cut off by the next `<`"), SocketcandEvent::Ok]
        );
        p.push(b"<");
        p.push(&[b'x'; MAX_MESSAGE_BYTES + 1]);
        assert!(matches!(p.next_event(), Some(SocketcandEvent::Malformed(_))));
        p.push(b"< hi >");
        assert_eq!(events(&mut p), vec![SocketcandEvent::Hi]);
        assert!(p.buf.len() < 64, "consumed bytes are dropped");
    }

    #[test]
    fn send_lines_are_exact() {
        let mut out = Vec::new();
        format_send(&Frame::from_payload(0x151, [0x01, 0x01, 0x64, 0, 0, 0, 0, 0xAB]), &mut out);
        format_send(&Frame::new(0x4AF, &[0x01]).unwrap(), &mut out);
        format_send(&Frame::new(0x00A, &[]).unwrap(), &mut out);
        assert_eq!(
            String::from_utf8(out).unwrap(),
            "< send 151 8 01 01 64 00 00 00 00 AB >< send 4AF 1 01 >< send 00A 0 >"
        );
    }

    #[test]
    fn stamps_parse_as_microseconds() {
        assert_eq!(parse_stamp_us("1.000001"), Some(1_000_001));
        assert_eq!(parse_stamp_us("1.5"), Some(1_500_000));
        assert_eq!(parse_stamp_us("7"), Some(7_000_000));
        for bad in ["", ".5", "1.-5", "a.b", "1.1234567", "99999999999999999999.0"] {
            assert_eq!(parse_stamp_us(bad), None, "{bad}");
        }
    }
}
