//! A socketcand server for the simulated buses: what `hvla mock --listen` speaks to python-can, the official SDK and hvla's own client.
//!
//! The protocol is the subset of socketcand that python-can's client uses (SPEC section 7): the
//! server greets `< hi >`; `< open CHANNEL >` → `< ok >` (or `< error … >` for a channel it does
//! not serve); `< rawmode >` → `< ok >`; then every frame on the bus arrives as
//! `< frame ID SECS.USECS HEX >` (ID exactly 3 upper-case hex digits, data contiguous upper-case
//! hex) and the client sends `< send ID LEN B0 … >` (bytes 1–2 hex digits, any case, as python-can
//! writes them). Anything else is answered with `< error … >` on that connection only; nothing a
//! client sends can end the server.
//!
//! Why the frames wait after the rawmode `< ok >`: python-can reads each handshake reply with a
//! single `recv` and compares it to `< ok >` exactly, so a frame in the same TCP segment breaks its
//! handshake. Frames start [`ServerOptions::frame_hold`] after that `< ok >` was written, or at
//! once when the client sends its next command (it has then read the reply). SPEC section 7 asks
//! for at least 5 ms; the default is 50 ms, so that a client process descheduled for a few
//! milliseconds on a busy machine (CI) still reads its `< ok >` alone. A new connection's first
//! frames come that much later, which nothing notices.
//!
//! Threads and fan-out: several clients may open one channel (the SDK alone opens two per bus,
//! one it only reads and one it only writes) and each sees every frame on the bus except its own.
//! The fan-out is done here rather than with one simulated-bus endpoint per client, because the
//! number of clients is not known when the world is built and a client may come and go. One
//! **pump** thread owns the buses' host-side endpoints: it moves the world's frames into every
//! subscribed client's bounded queue and the clients' frames onto the bus. Each client has a
//! **reader** thread (parses its commands, answers them, hands its frames to the pump and to the
//! other clients of its channel) and a **writer** thread (formats and writes its queue). Nothing the
//! world or the pump does waits for a client: a client that does not read (the SDK's send-only
//! connection) fills its queue and then loses frames, counted in [`ServerStats`]. The world steps
//! on its own thread ([`MockServer`]).
//!
//! Stamps: `SECS.USECS` is the frame's receive time on the server's clock (CLOCK_MONOTONIC for a
//! wall-clock mock), as a real socketcand stamps with its host's clock; clients log it, hvla never
//! uses it for freshness.

use core::fmt;
use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hvla_drivers::bus::Bus;
use hvla_drivers::bus::socketcand::{SocketcandEvent, SocketcandParser};
use hvla_drivers::protocol::{Frame, MAX_STANDARD_ID};
use hvla_drivers::time::{Clock, MonoTime};

use crate::world::World;

/// The port socketcand listens on by default.
pub const DEFAULT_PORT: u16 = 29536;

/// The channels `hvla mock` serves: the SocketCAN interface name (SPEC section 1) and the world's bus.
pub const CHANNELS: [(&str, &str); 4] =
    [("can_left", "left"), ("can_right", "right"), ("can_left_ld", "left_leader"), ("can_right_ld", "right_leader")];

/// Longest error text sent back; a reply must stay a short socketcand message.
const MAX_ERROR_TEXT: usize = 120;

/// Timing and queue sizes of the server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServerOptions {
    /// How long frames wait after the rawmode `< ok >` unless the client sends a command first
    /// (SPEC section 7: at least 5 ms).
    pub frame_hold: Duration,
    /// Frames waiting for one client before newer ones are dropped (one arm sends ~3040 frames/s).
    pub client_queue_frames: usize,
    /// Frames from clients waiting for the pump, per bus.
    pub inbound_queue_frames: usize,
    /// How often the pump moves frames between the buses and the clients.
    pub pump_interval: Duration,
    /// How often idle threads look at the stop flag.
    pub poll_interval: Duration,
    /// Connections served at once; more are refused with `< error … >`.
    pub max_clients: usize,
}

impl Default for ServerOptions {
    fn default() -> Self {
        ServerOptions {
            frame_hold: Duration::from_millis(50),
            client_queue_frames: 8192,
            inbound_queue_frames: 4096,
            pump_interval: Duration::from_micros(500),
            poll_interval: Duration::from_millis(20),
            max_clients: 64,
        }
    }
}

/// Why the server could not start.
#[derive(Debug)]
pub enum ServerError {
    /// The listening socket could not be set up.
    Listen { addr: String, source: io::Error },
    /// A thread could not be started (the process is out of threads or memory).
    Thread { what: &'static str, source: io::Error },
    /// Two served buses have the same channel name.
    DuplicateChannel { channel: String },
    /// The world has no free host-side endpoint for a bus (something else took it).
    BusTaken { bus: String },
    /// One accepted connection could not be set up (the server goes on without it).
    Connection { peer: SocketAddr, source: io::Error },
}

impl fmt::Display for ServerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ServerError::Listen { addr, source } => write!(
                f,
                "cannot listen on {addr}: {source}; is another `hvla mock` or socketcand using the port? \
                 pick another with --listen 127.0.0.1:PORT (port 0 picks a free one)"
            ),
            ServerError::Thread { what, source } => write!(f, "cannot start the {what} thread: {source}"),
            ServerError::DuplicateChannel { channel } => write!(f, "channel `{channel}` is served twice"),
            ServerError::Connection { peer, source } => {
                write!(f, "setting up the connection from {peer} failed ({source}); it was closed")
            }
            ServerError::BusTaken { bus } => write!(
                f,
                "the world's host-side endpoint of bus `{bus}` was already taken from its MemNetwork; \
                 start the server before opening `mem:{bus}` elsewhere"
            ),
        }
    }
}

impl std::error::Error for ServerError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ServerError::Listen { source, .. }
            | ServerError::Thread { source, .. }
            | ServerError::Connection { source, .. } => Some(source),
            _ => None,
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The protocol: client commands in, frames out
// ---------------------------------------------------------------------------------------------------------------

/// A command from a client, parsed from the body of one `< … >` message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ClientCommand {
    /// `< open CHANNEL >`.
    Open(String),
    /// `< rawmode >`.
    Rawmode,
    /// `< send ID LEN B0 … >`.
    Send(Frame),
    /// `< echo >`: socketcand answers `< echo >` (a keep-alive some clients use).
    Echo,
}

/// Why a client's message is not a command this server accepts (the text of the `< error … >` reply).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CommandError(pub String);

impl fmt::Display for CommandError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

fn command_error(text: impl Into<String>) -> Result<ClientCommand, CommandError> {
    Err(CommandError(text.into()))
}

/// Parses the body of a client's message (what [`SocketcandParser`] yields as
/// [`SocketcandEvent::Other`]): `open CHANNEL`, `rawmode`, `send ID LEN B0 …`, `echo`.
pub fn parse_command(body: &str) -> Result<ClientCommand, CommandError> {
    let mut tokens = body.split_ascii_whitespace();
    let Some(word) = tokens.next() else { return command_error("empty message") };
    match word {
        "open" => match (tokens.next(), tokens.next()) {
            (Some(channel), None) => Ok(ClientCommand::Open(channel.to_string())),
            _ => command_error("open takes one channel name"),
        },
        "rawmode" if tokens.next().is_none() => Ok(ClientCommand::Rawmode),
        "echo" if tokens.next().is_none() => Ok(ClientCommand::Echo),
        "send" => parse_send(tokens),
        "rawmode" | "echo" => command_error(format!("{word} takes no arguments")),
        _ => command_error(format!("unknown command {}", truncate(word, 24))),
    }
}

fn parse_hex_u32(text: &str) -> Option<u32> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return None;
    }
    u32::from_str_radix(text, 16).ok()
}

fn parse_send<'a>(mut tokens: impl Iterator<Item = &'a str>) -> Result<ClientCommand, CommandError> {
    let (Some(id_text), Some(len_text)) = (tokens.next(), tokens.next()) else {
        return command_error("send needs ID LEN and the data bytes");
    };
    let id = match (id_text.len(), parse_hex_u32(id_text)) {
        (1..=3, Some(id)) if id <= MAX_STANDARD_ID => id,
        (1..=3, Some(_)) => return command_error("send ID above 7FF"),
        (8, Some(_)) => return command_error("extended 29-bit IDs are not served, PiPER uses 11-bit IDs"),
        _ => return command_error("send ID is not 1 to 3 hex digits"),
    };
    let len = match parse_hex_u32(len_text) {
        Some(len) if len_text.len() == 1 && len <= 8 => len as usize,
        _ => return command_error("send LEN is not 0 to 8"),
    };
    let mut data = [0u8; 8];
    let mut n = 0;
    for byte_text in tokens {
        if n == 8 {
            return command_error("send has more than 8 data bytes");
        }
        match parse_hex_u32(byte_text) {
            Some(b) if byte_text.len() <= 2 => data[n] = b as u8,
            _ => return command_error("send data byte is not 1 or 2 hex digits"),
        }
        n += 1;
    }
    if n != len {
        return command_error(format!("send LEN {len} but {n} data bytes"));
    }
    match Frame::new(id, &data[..len]) {
        Ok(frame) => Ok(ClientCommand::Send(frame)),
        Err(e) => command_error(format!("not a classic CAN frame: {e}")),
    }
}

fn truncate(text: &str, max: usize) -> &str {
    match text.char_indices().nth(max) {
        Some((i, _)) => &text[..i],
        None => text,
    }
}

/// Appends `< error TEXT >`. The text may not contain `<` or `>` (they would end the message
/// early in the client's parser), so those become `(` and `)`; it is cut to a short length.
pub fn format_error(text: &str, out: &mut Vec<u8>) {
    out.extend_from_slice(b"< error ");
    for c in truncate(text, MAX_ERROR_TEXT).chars() {
        let c = match c {
            '<' => '(',
            '>' => ')',
            c if c.is_ascii_graphic() || c == ' ' => c,
            _ => '?',
        };
        out.push(c as u8);
    }
    out.extend_from_slice(b" >");
}

/// Appends `< frame ID SECS.USECS HEX >` as socketcand prints it (`%03X %d.%06d`, data as
/// contiguous upper-case hex; no data gives two spaces before `>`, which python-can needs).
pub fn format_frame(frame: &Frame, stamp: MonoTime, out: &mut Vec<u8>) {
    const DIGITS: &[u8; 16] = b"0123456789ABCDEF";
    let id = frame.id();
    out.extend_from_slice(b"< frame ");
    out.extend_from_slice(&[
        DIGITS[(id >> 8) as usize & 0xF],
        DIGITS[(id >> 4) as usize & 0xF],
        DIGITS[id as usize & 0xF],
    ]);
    let micros = stamp.as_nanos() / 1_000;
    // Writing into a Vec cannot fail.
    let _ = write!(out, " {}.{:06} ", micros / 1_000_000, micros % 1_000_000);
    for &b in frame.data() {
        out.extend_from_slice(&[DIGITS[(b >> 4) as usize], DIGITS[(b & 0xF) as usize]]);
    }
    out.extend_from_slice(b" >");
}

// ---------------------------------------------------------------------------------------------------------------
// Counters
// ---------------------------------------------------------------------------------------------------------------

/// What the server did, for `hvla mock`'s exit line and for tests.
#[derive(Debug, Default)]
pub struct ServerStats {
    pub connections: AtomicU64,
    pub connections_refused: AtomicU64,
    /// Frames queued for clients (world frames and other clients' frames).
    pub frames_to_clients: AtomicU64,
    /// Frames a client did not read in time: its queue was full.
    pub frames_dropped_slow_client: AtomicU64,
    /// `< send … >` accepted.
    pub frames_from_clients: AtomicU64,
    /// Client frames the pump's queue or the bus refused.
    pub frames_refused: AtomicU64,
    /// Messages answered with `< error … >`.
    pub bad_messages: AtomicU64,
}

/// A copy of [`ServerStats`] at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ServerStatsSnapshot {
    pub connections: u64,
    pub connections_refused: u64,
    pub frames_to_clients: u64,
    pub frames_dropped_slow_client: u64,
    pub frames_from_clients: u64,
    pub frames_refused: u64,
    pub bad_messages: u64,
}

impl ServerStats {
    fn bump(c: &AtomicU64) {
        c.fetch_add(1, Ordering::Relaxed);
    }

    pub fn snapshot(&self) -> ServerStatsSnapshot {
        let l = |c: &AtomicU64| c.load(Ordering::Relaxed);
        ServerStatsSnapshot {
            connections: l(&self.connections),
            connections_refused: l(&self.connections_refused),
            frames_to_clients: l(&self.frames_to_clients),
            frames_dropped_slow_client: l(&self.frames_dropped_slow_client),
            frames_from_clients: l(&self.frames_from_clients),
            frames_refused: l(&self.frames_refused),
            bad_messages: l(&self.bad_messages),
        }
    }
}

impl fmt::Display for ServerStatsSnapshot {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "connections={} refused={} frames_to_clients={} dropped_slow_client={} frames_from_clients={} \
             frames_refused={} bad_messages={}",
            self.connections,
            self.connections_refused,
            self.frames_to_clients,
            self.frames_dropped_slow_client,
            self.frames_from_clients,
            self.frames_refused,
            self.bad_messages
        )
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The server
// ---------------------------------------------------------------------------------------------------------------

/// One bus the server serves under a channel name.
pub struct ServedBus {
    /// The channel clients open (`can_left`).
    pub channel: String,
    /// The bus's host-side endpoint (the world's `MemNetwork` endpoint for `left`).
    pub bus: Box<dyn Bus>,
}

impl fmt::Debug for ServedBus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ServedBus").field("channel", &self.channel).field("bus", &self.bus.name()).finish()
    }
}

/// What a writer thread writes.
enum Outgoing {
    Frame {
        frame: Frame,
        stamp: MonoTime,
    },
    Error(String),
    /// A fixed reply; `hold` marks the rawmode `< ok >` after which frames wait.
    Reply {
        text: &'static [u8],
        hold: bool,
    },
}

/// A client as the pump and the other clients of its channel see it.
struct Subscriber {
    id: u64,
    queue: SyncSender<Outgoing>,
}

/// One served channel.
struct Hub {
    channel: String,
    subscribers: Mutex<Vec<Subscriber>>,
    /// Client frames for the pump to put on the bus.
    inbound: SyncSender<Frame>,
}

impl Hub {
    fn subscribers(&self) -> MutexGuard<'_, Vec<Subscriber>> {
        // A panicking client thread cannot leave the list half-written (push/retain); keep serving.
        self.subscribers.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Queues `frame` for every subscriber except `except`, never waiting.
    fn fan_out(&self, frame: Frame, stamp: MonoTime, except: Option<u64>, stats: &ServerStats) {
        for s in self.subscribers().iter() {
            if Some(s.id) == except {
                continue;
            }
            match s.queue.try_send(Outgoing::Frame { frame, stamp }) {
                Ok(()) => ServerStats::bump(&stats.frames_to_clients),
                // A disconnected writer is being torn down; its reader unsubscribes it.
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    ServerStats::bump(&stats.frames_dropped_slow_client)
                }
            }
        }
    }
}

struct Shared {
    hubs: Vec<Arc<Hub>>,
    stop: AtomicBool,
    stats: ServerStats,
    clock: Arc<dyn Clock>,
    options: ServerOptions,
    next_client_id: AtomicU64,
    /// Open client connections (clones), shut down on stop to wake their threads.
    connections: Mutex<Vec<(u64, TcpStream)>>,
    /// Client threads, joined on stop.
    client_threads: Mutex<Vec<JoinHandle<()>>>,
}

impl Shared {
    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    fn hub(&self, channel: &str) -> Option<&Arc<Hub>> {
        self.hubs.iter().find(|h| h.channel == channel)
    }

    fn channel_list(&self) -> String {
        self.hubs.iter().map(|h| h.channel.as_str()).collect::<Vec<_>>().join(", ")
    }

    fn connections(&self) -> MutexGuard<'_, Vec<(u64, TcpStream)>> {
        self.connections.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn client_threads(&self) -> MutexGuard<'_, Vec<JoinHandle<()>>> {
        self.client_threads.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A running socketcand server. Dropping it (or [`SocketcandServer::shutdown`]) closes every
/// connection and joins every thread it started.
pub struct SocketcandServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl fmt::Debug for SocketcandServer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("SocketcandServer")
            .field("addr", &self.addr)
            .field("channels", &self.shared.channel_list())
            .finish_non_exhaustive()
    }
}

fn spawn(name: String, what: &'static str, f: impl FnOnce() + Send + 'static) -> Result<JoinHandle<()>, ServerError> {
    std::thread::Builder::new().name(name).spawn(f).map_err(|source| ServerError::Thread { what, source })
}

impl SocketcandServer {
    /// Serves `buses` on `listener` (already bound: the caller chose the address, port 0 included).
    /// `clock` stamps the frames clients send each other.
    pub fn start(
        listener: TcpListener,
        buses: Vec<ServedBus>,
        clock: Arc<dyn Clock>,
        options: ServerOptions,
    ) -> Result<SocketcandServer, ServerError> {
        let addr = listener.local_addr().map_err(|source| ServerError::Listen { addr: "?".into(), source })?;
        // A non-blocking accept loop can look at the stop flag; the accepted streams are blocking.
        listener.set_nonblocking(true).map_err(|source| ServerError::Listen { addr: addr.to_string(), source })?;
        let mut hubs = Vec::new();
        let mut pumped = Vec::new();
        for served in buses {
            if hubs.iter().any(|h: &Arc<Hub>| h.channel == served.channel) {
                return Err(ServerError::DuplicateChannel { channel: served.channel });
            }
            let (inbound, inbound_rx) = mpsc::sync_channel(options.inbound_queue_frames.max(1));
            let hub = Arc::new(Hub { channel: served.channel, subscribers: Mutex::new(Vec::new()), inbound });
            pumped.push(PumpedBus { bus: served.bus, inbound: inbound_rx, hub: hub.clone() });
            hubs.push(hub);
        }
        let shared = Arc::new(Shared {
            hubs,
            stop: AtomicBool::new(false),
            stats: ServerStats::default(),
            clock,
            options,
            next_client_id: AtomicU64::new(1),
            connections: Mutex::new(Vec::new()),
            client_threads: Mutex::new(Vec::new()),
        });
        let pump = {
            let shared = shared.clone();
            spawn("socketcand-pump".into(), "socketcand pump", move || pump_loop(pumped, &shared))?
        };
        let acceptor = {
            let shared = shared.clone();
            spawn("socketcand-accept".into(), "socketcand accept", move || accept_loop(listener, &shared))
        };
        let acceptor = match acceptor {
            Ok(a) => a,
            Err(e) => {
                shared.stop.store(true, Ordering::Release);
                let _ = pump.join();
                return Err(e);
            }
        };
        Ok(SocketcandServer { addr, shared, threads: vec![pump, acceptor] })
    }

    /// The address it listens on (the real port when it was bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The channels it serves, in order.
    pub fn channels(&self) -> Vec<String> {
        self.shared.hubs.iter().map(|h| h.channel.clone()).collect()
    }

    pub fn stats(&self) -> ServerStatsSnapshot {
        self.shared.stats.snapshot()
    }

    /// Clients connected now.
    pub fn client_count(&self) -> usize {
        self.shared.connections().len()
    }

    /// Closes every connection and joins every thread.
    pub fn shutdown(self) {
        drop(self);
    }
}

impl Drop for SocketcandServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Release);
        for t in self.threads.drain(..) {
            // A panicked server thread has nothing left to clean up; dropping must not panic too.
            let _ = t.join();
        }
        // The acceptor has ended: no new connections or client threads appear after this.
        for (_, stream) in self.shared.connections().iter() {
            let _ = stream.shutdown(Shutdown::Both);
        }
        let threads = std::mem::take(&mut *self.shared.client_threads());
        for t in threads {
            let _ = t.join();
        }
    }
}

struct PumpedBus {
    bus: Box<dyn Bus>,
    inbound: Receiver<Frame>,
    hub: Arc<Hub>,
}

fn pump_loop(mut buses: Vec<PumpedBus>, shared: &Shared) {
    while !shared.stopped() {
        for b in &mut buses {
            // World → clients: one lock of the subscriber list per bus and pass.
            if let Some(first) = b.bus.try_recv() {
                let subs = b.hub.subscribers();
                let mut next = Some(first);
                while let Some(rx) = next {
                    for s in subs.iter() {
                        match s.queue.try_send(Outgoing::Frame { frame: rx.frame, stamp: rx.rx_time }) {
                            Ok(()) => ServerStats::bump(&shared.stats.frames_to_clients),
                            Err(_) => ServerStats::bump(&shared.stats.frames_dropped_slow_client),
                        }
                    }
                    next = b.bus.try_recv();
                }
            }
            // Clients → world.
            while let Ok(frame) = b.inbound.try_recv() {
                if b.bus.send(&frame).is_err() {
                    // The bus is off or its queue full (a fault being injected): the client's frame
                    // is lost as it would be on the wire; the bus counts it too.
                    ServerStats::bump(&shared.stats.frames_refused);
                }
            }
        }
        std::thread::sleep(shared.options.pump_interval);
    }
}

fn accept_loop(listener: TcpListener, shared: &Arc<Shared>) {
    while !shared.stopped() {
        match listener.accept() {
            Ok((stream, peer)) => {
                // Reap finished client threads so a long run with many short connections stays small.
                {
                    let mut threads = shared.client_threads();
                    let (done, running): (Vec<_>, Vec<_>) = threads.drain(..).partition(|t| t.is_finished());
                    *threads = running;
                    for t in done {
                        let _ = t.join();
                    }
                }
                if let Err(e) = start_client(stream, peer, shared) {
                    eprintln!("hvla mock: {e}");
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::Interrupted => {
                std::thread::sleep(shared.options.poll_interval.min(Duration::from_millis(10)));
            }
            Err(e) => {
                // ECONNABORTED, EMFILE ...: this connection is lost, the server goes on.
                eprintln!("hvla mock: accepting a connection failed: {e}");
                std::thread::sleep(shared.options.poll_interval);
            }
        }
    }
}

fn start_client(mut stream: TcpStream, peer: SocketAddr, shared: &Arc<Shared>) -> Result<(), ServerError> {
    let io_err = |source| ServerError::Connection { peer, source };
    stream.set_nonblocking(false).map_err(io_err)?;
    if shared.connections().len() >= shared.options.max_clients {
        ServerStats::bump(&shared.stats.connections_refused);
        let mut out = Vec::new();
        format_error(&format!("too many clients, this server takes {}", shared.options.max_clients), &mut out);
        let _ = stream.write_all(&out);
        return Ok(());
    }
    // Frames are small and latency matters more than packet count.
    stream.set_nodelay(true).map_err(io_err)?;
    stream.set_read_timeout(Some(shared.options.poll_interval)).map_err(io_err)?;
    let write_stream = stream.try_clone().map_err(io_err)?;
    let registry_stream = stream.try_clone().map_err(io_err)?;
    let id = shared.next_client_id.fetch_add(1, Ordering::Relaxed);
    let (queue, queue_rx) = mpsc::sync_channel(shared.options.client_queue_frames.max(16));
    let command_seen = Arc::new(AtomicBool::new(false));
    shared.connections().push((id, registry_stream));
    ServerStats::bump(&shared.stats.connections);

    let writer = {
        let (shared, command_seen) = (shared.clone(), command_seen.clone());
        spawn(format!("socketcand-tx {peer}"), "client writer", move || {
            writer_loop(write_stream, queue_rx, &command_seen, &shared)
        })
    };
    let writer = match writer {
        Ok(w) => w,
        Err(e) => {
            shared.connections().retain(|(i, _)| *i != id);
            return Err(e);
        }
    };
    let reader = {
        let shared = shared.clone();
        spawn(format!("socketcand-rx {peer}"), "client reader", move || {
            let mut client = Client { id, queue, command_seen, hub: None, raw: false };
            client.run(stream, &shared);
            client.leave(&shared);
        })
    };
    let mut threads = shared.client_threads();
    threads.push(writer);
    match reader {
        Ok(r) => threads.push(r),
        Err(e) => {
            drop(threads);
            // The writer ends when its queue's last sender (dropped with the closure) is gone.
            shared.connections().retain(|(i, _)| *i != id);
            return Err(e);
        }
    }
    Ok(())
}

/// The reader thread's state of one connection.
struct Client {
    id: u64,
    queue: SyncSender<Outgoing>,
    command_seen: Arc<AtomicBool>,
    hub: Option<Arc<Hub>>,
    raw: bool,
}

impl Client {
    fn reply(&self, text: &'static [u8], hold: bool) {
        // Blocks only this client's reader when its own writer is behind (backpressure on a client
        // that floods commands without reading); never the world, the pump or another client.
        let _ = self.queue.send(Outgoing::Reply { text, hold });
    }

    fn error(&self, text: String, shared: &Shared) {
        ServerStats::bump(&shared.stats.bad_messages);
        let _ = self.queue.send(Outgoing::Error(text));
    }

    fn run(&mut self, mut stream: TcpStream, shared: &Arc<Shared>) {
        self.reply(b"< hi >", false);
        let mut parser = SocketcandParser::new();
        let mut buf = [0u8; 4096];
        while !shared.stopped() {
            match stream.read(&mut buf) {
                Ok(0) => return,
                Ok(n) => {
                    parser.push(&buf[..n]);
                    while let Some(event) = parser.next_event() {
                        self.handle(event, shared);
                    }
                }
                Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(_) => return,
            }
        }
    }

    fn handle(&mut self, event: SocketcandEvent, shared: &Arc<Shared>) {
        if self.raw {
            // The client has read the rawmode `< ok >` if it sends anything after it.
            self.command_seen.store(true, Ordering::Release);
        }
        let body = match event {
            SocketcandEvent::Other(body) => body,
            SocketcandEvent::Malformed(reason) => return self.error(format!("malformed input: {reason}"), shared),
            SocketcandEvent::Hi | SocketcandEvent::Ok | SocketcandEvent::Error(_) | SocketcandEvent::Frame { .. } => {
                return self.error("that is a server message, not a command".into(), shared);
            }
        };
        let command = match parse_command(&body) {
            Ok(c) => c,
            Err(e) => return self.error(e.0, shared),
        };
        match command {
            ClientCommand::Open(channel) => {
                if self.hub.is_some() {
                    return self.error("a channel is already open on this connection".into(), shared);
                }
                match shared.hub(&channel) {
                    Some(hub) => {
                        self.hub = Some(hub.clone());
                        self.reply(b"< ok >", false);
                    }
                    None => self.error(
                        format!("no channel {}, this server has {}", truncate(&channel, 24), shared.channel_list()),
                        shared,
                    ),
                }
            }
            ClientCommand::Rawmode => {
                let Some(hub) = self.hub.clone() else {
                    return self.error("open a channel before rawmode".into(), shared);
                };
                if self.raw {
                    return self.error("already in rawmode".into(), shared);
                }
                self.raw = true;
                // The `< ok >` is queued and the client subscribed under the hub's lock, which every
                // fan-out takes: a frame sent after the client has read its `< ok >` reaches it, and
                // no frame gets into the queue ahead of the `< ok >`. The writer then holds frames
                // back for a moment. (Only this thread queues replies, one per command, so the queue
                // has room; if a client that never reads filled it with error replies, the reply is
                // queued outside the lock instead.)
                let mut subscribers = hub.subscribers();
                match self.queue.try_send(Outgoing::Reply { text: b"< ok >", hold: true }) {
                    Ok(()) => subscribers.push(Subscriber { id: self.id, queue: self.queue.clone() }),
                    Err(_) => {
                        drop(subscribers);
                        self.reply(b"< ok >", true);
                        hub.subscribers().push(Subscriber { id: self.id, queue: self.queue.clone() });
                    }
                }
            }
            ClientCommand::Send(frame) => {
                let Some(hub) = self.hub.as_ref() else {
                    return self.error("open a channel before send".into(), shared);
                };
                ServerStats::bump(&shared.stats.frames_from_clients);
                if hub.inbound.try_send(frame).is_err() {
                    ServerStats::bump(&shared.stats.frames_refused);
                }
                hub.fan_out(frame, shared.clock.now(), Some(self.id), &shared.stats);
            }
            ClientCommand::Echo => self.reply(b"< echo >", false),
        }
    }

    fn leave(&self, shared: &Shared) {
        if let Some(hub) = &self.hub {
            hub.subscribers().retain(|s| s.id != self.id);
        }
        let mut connections = shared.connections();
        if let Some(pos) = connections.iter().position(|(i, _)| *i == self.id) {
            let (_, stream) = connections.swap_remove(pos);
            // Wakes the writer if it is blocked writing to a client that stopped reading.
            let _ = stream.shutdown(Shutdown::Both);
        }
    }
}

fn writer_loop(mut stream: TcpStream, queue: Receiver<Outgoing>, command_seen: &AtomicBool, shared: &Shared) {
    /// Bytes gathered into one write when the queue holds several messages.
    const MAX_BATCH_BYTES: usize = 16 * 1024;
    let mut out = Vec::with_capacity(MAX_BATCH_BYTES + 256);
    // Frames wait until this instant (after the rawmode `< ok >`), unless the client sends a command.
    // The other handshake replies cannot share a segment with anything: the client sends its next
    // command only after reading the reply, and frames flow only after rawmode.
    let mut hold_until: Option<Instant> = None;
    loop {
        let mut message = match queue.recv_timeout(shared.options.poll_interval) {
            Ok(m) => m,
            Err(RecvTimeoutError::Timeout) if shared.stopped() => return,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => return,
        };
        if let (Outgoing::Frame { .. }, Some(until)) = (&message, hold_until) {
            while Instant::now() < until && !command_seen.load(Ordering::Acquire) {
                if shared.stopped() {
                    return;
                }
                std::thread::sleep(Duration::from_micros(200).min(until.saturating_duration_since(Instant::now())));
            }
            hold_until = None;
        }
        out.clear();
        let mut hold_after = false;
        loop {
            match message {
                Outgoing::Frame { frame, stamp } => format_frame(&frame, stamp, &mut out),
                Outgoing::Error(text) => format_error(&text, &mut out),
                Outgoing::Reply { text, hold } => {
                    out.extend_from_slice(text);
                    // Nothing may follow the rawmode `< ok >` in this write.
                    hold_after = hold;
                }
            }
            if hold_after || out.len() >= MAX_BATCH_BYTES {
                break;
            }
            match queue.try_recv() {
                Ok(m) => message = m,
                Err(_) => break,
            }
        }
        if stream.write_all(&out).is_err() {
            // The client is gone; its reader sees the closed socket and unsubscribes.
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
        if hold_after {
            hold_until = Some(Instant::now() + shared.options.frame_hold);
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The world on its own thread, served
// ---------------------------------------------------------------------------------------------------------------

/// The world stepped on its own thread and served over socketcand: what `hvla mock` runs.
///
/// The world must run on a wall clock ([`MonotonicClock`](hvla_drivers::time::MonotonicClock)):
/// the thread calls [`World::step`] every `step_interval` and the clients are real programs.
pub struct MockServer {
    addr: SocketAddr,
    world: Arc<Mutex<World>>,
    stop: Arc<AtomicBool>,
    world_thread: Option<JoinHandle<()>>,
    server: Option<SocketcandServer>,
}

impl fmt::Debug for MockServer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MockServer").field("server", &self.server).finish_non_exhaustive()
    }
}

impl MockServer {
    /// Takes the world's host-side endpoints of every bus in [`CHANNELS`] it has, serves them on
    /// `listener`, and starts stepping the world every `step_interval` (1 ms for 1 kHz).
    pub fn start(
        world: World,
        clock: Arc<dyn Clock>,
        listener: TcpListener,
        step_interval: Duration,
        options: ServerOptions,
    ) -> Result<MockServer, ServerError> {
        let names = world.bus_names();
        let mut buses = Vec::new();
        for (channel, bus) in CHANNELS {
            if !names.contains(&bus) {
                continue; // firmware-teleop wiring has no leader buses
            }
            let endpoint = world.network().take(bus).ok_or_else(|| ServerError::BusTaken { bus: bus.to_string() })?;
            buses.push(ServedBus { channel: channel.to_string(), bus: Box::new(endpoint) });
        }
        let server = SocketcandServer::start(listener, buses, clock, options)?;
        let world = Arc::new(Mutex::new(world));
        let stop = Arc::new(AtomicBool::new(false));
        let world_thread = {
            let (world, stop) = (world.clone(), stop.clone());
            spawn("hil-mock-world".into(), "world", move || world_loop(&world, &stop, step_interval))?
        };
        Ok(MockServer {
            addr: server.local_addr(),
            world,
            stop,
            world_thread: Some(world_thread),
            server: Some(server),
        })
    }

    /// The address it listens on (the real port when it was bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// The world, for inspection (tests) and for what reads it (the synthetic cameras). Holding
    /// the lock holds the world's thread: keep it short.
    pub fn world(&self) -> &Arc<Mutex<World>> {
        &self.world
    }

    pub fn server(&self) -> Option<&SocketcandServer> {
        self.server.as_ref()
    }

    /// Whether the world still steps (its thread ends only on shutdown or when a step panicked).
    pub fn world_running(&self) -> bool {
        self.world_thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the world and the server and joins their threads.
    pub fn shutdown(self) {
        drop(self);
    }
}

impl Drop for MockServer {
    fn drop(&mut self) {
        self.server.take();
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.world_thread.take() {
            let _ = t.join();
        }
    }
}

fn world_loop(world: &Mutex<World>, stop: &AtomicBool, step_interval: Duration) {
    let mut next = Instant::now();
    while !stop.load(Ordering::Acquire) {
        world.lock().unwrap_or_else(|p| p.into_inner()).step();
        // An absolute schedule keeps the mean rate; after a stall it resumes instead of bursting
        // (the firmware schedules its frames on the clock, so rates hold either way).
        next += step_interval;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u32, data: &[u8]) -> Frame {
        Frame::new(id, data).unwrap()
    }

    #[test]
    fn send_commands_parse_as_python_can_and_our_client_write_them() {
        // python-can: ID %03X, LEN %X, bytes %x (1–2 digits, lower case).
        assert_eq!(
            parse_command("send 151 8 1 1 64 0 0 0 0 ab"),
            Ok(ClientCommand::Send(frame(0x151, &[1, 1, 0x64, 0, 0, 0, 0, 0xAB])))
        );
        // hvla's client: 2 upper-case digits.
        assert_eq!(parse_command("send 4AF 1 01"), Ok(ClientCommand::Send(frame(0x4AF, &[1]))));
        assert_eq!(parse_command("send 0a 2 Ff eE"), Ok(ClientCommand::Send(frame(0x00A, &[0xFF, 0xEE]))));
        assert_eq!(parse_command("send 123 0"), Ok(ClientCommand::Send(frame(0x123, &[]))));
        assert_eq!(parse_command("open can_left"), Ok(ClientCommand::Open("can_left".into())));
        assert_eq!(parse_command("rawmode"), Ok(ClientCommand::Rawmode));
        assert_eq!(parse_command("echo"), Ok(ClientCommand::Echo));
    }

    #[test]
    fn bad_commands_say_what_is_wrong() {
        let cases = [
            ("", "empty"),
            ("bogus 1", "unknown command bogus"),
            ("open", "one channel"),
            ("open a b", "one channel"),
            ("rawmode now", "no arguments"),
            ("send", "needs ID LEN"),
            ("send 800 1 00", "above 7FF"),
            ("send 1234 1 00", "1 to 3 hex digits"),
            ("send 12345678 1 00", "extended"),
            ("send xyz 1 00", "hex digits"),
            ("send 151 9 0 0 0 0 0 0 0 0 0", "LEN is not 0 to 8"),
            ("send 151 10 0", "LEN is not 0 to 8"),
            ("send 151 2 00", "LEN 2 but 1"),
            ("send 151 1 123", "1 or 2 hex digits"),
            ("send 151 1 g", "1 or 2 hex digits"),
            ("send 151 8 0 0 0 0 0 0 0 0 0", "more than 8"),
        ];
        for (body, needle) in cases {
            let e = parse_command(body).unwrap_err();
            assert!(e.0.contains(needle), "{body:?}: {e}");
        }
    }

    #[test]
    fn frames_are_formatted_exactly_as_socketcand_prints_them() {
        let mut out = Vec::new();
        format_frame(&frame(0x2A1, &[1, 2, 0xAB]), MonoTime::from_nanos(12_000_123_999), &mut out);
        format_frame(&frame(0x00A, &[]), MonoTime::from_nanos(5_000), &mut out);
        assert_eq!(String::from_utf8(out).unwrap(), "< frame 2A1 12.000123 0102AB >< frame 00A 0.000005  >");
    }

    #[test]
    fn error_texts_cannot_break_the_client_framing() {
        let mut out = Vec::new();
        format_error("bytes outside `< … >`\n", &mut out);
        let text = String::from_utf8(out).unwrap();
        assert_eq!(text, "< error bytes outside `( ? )`? >");
        let mut out = Vec::new();
        format_error(&"x".repeat(1000), &mut out);
        assert_eq!(out.len(), "< error ".len() + MAX_ERROR_TEXT + " >".len());
    }

    #[test]
    fn what_our_client_parser_reads_back_is_what_we_formatted() {
        // The server's output parsed by hvla's own client parser (the same code `hvla can dump` runs).
        let mut out = Vec::new();
        let f = frame(0x2A5, &[0x00, 0x01, 0x5F, 0x90, 0xFF, 0xFF, 0xFF, 0xFF]);
        format_frame(&f, MonoTime::from_nanos(1_700_000_000_000_001_000), &mut out);
        let mut p = SocketcandParser::new();
        p.push(&out);
        assert_eq!(p.next_event(), Some(SocketcandEvent::Frame { frame: f, remote_stamp_us: 1_700_000_000_000_001 }));
    }
}
