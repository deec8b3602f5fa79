//! The metrics endpoint: `GET /metrics` over plain HTTP/1.x on one small thread (SPEC §6: 127.0.0.1, port 9464).
//!
//! Deliberately tiny: one connection at a time, one request per connection (`Connection: close`), bounded reads
//! with timeouts, so a stuck or hostile client costs at most one timeout and never memory. The thread only reads
//! the [`SharedSnapshot`] the telemetry thread publishes; rendering happens here, outside the lock. Answers:
//! `GET`/`HEAD /metrics` (a query string is ignored) → 200 with [`CONTENT_TYPE`]; another path → 404; another
//! method → 405; a request that is not HTTP/1.x, too long or malformed → 400; one not complete within the read
//! timeout → 408. Without authentication it refuses a non-loopback address unless
//! [`MetricsOptions::allow_remote`] says so.

use std::io::{self, Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use super::prometheus::CONTENT_TYPE;
use super::thread::SharedSnapshot;

/// SPEC `metrics_port`.
pub const DEFAULT_METRICS_PORT: u16 = 9464;

/// Requests longer than this (request line and headers) are refused with 400.
const MAX_REQUEST_BYTES: usize = 8 * 1024;

/// How long the accept loop sleeps when no client is waiting (also the shutdown latency).
const ACCEPT_POLL: Duration = Duration::from_millis(20);

/// `127.0.0.1:port`.
pub fn metrics_addr(port: u16) -> SocketAddr {
    SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port)
}

/// How the endpoint behaves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MetricsOptions {
    /// Serve on a non-loopback address (metrics have no authentication; only on a trusted network).
    pub allow_remote: bool,
    /// A client must send its whole request within this long.
    pub read_timeout: Duration,
    /// Writing the answer may take this long.
    pub write_timeout: Duration,
    /// Test hook: a GET of exactly this path panics while answering (exercises the `catch_unwind` path). `None`
    /// in the product.
    pub panic_on_path: Option<&'static str>,
}

impl Default for MetricsOptions {
    fn default() -> Self {
        MetricsOptions {
            allow_remote: false,
            read_timeout: Duration::from_secs(2),
            write_timeout: Duration::from_secs(2),
            panic_on_path: None,
        }
    }
}

/// Why the endpoint did not start.
#[derive(Debug)]
pub enum MetricsError {
    /// A non-loopback address without `allow_remote`.
    NotLoopback(SocketAddr),
    /// The address could not be bound (in use, no permission, …).
    Bind { addr: SocketAddr, source: io::Error },
    /// The server thread could not be started.
    Spawn(io::Error),
}

impl std::fmt::Display for MetricsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MetricsError::NotLoopback(addr) => write!(
                f,
                "refusing to serve metrics on {addr}: not a loopback address and metrics have no authentication \
                 (use 127.0.0.1, or allow remote access explicitly on a trusted network)"
            ),
            MetricsError::Bind { addr, source } => write!(
                f,
                "cannot serve metrics on {addr}: {source} (is another hvla running? set telemetry.metrics_port)"
            ),
            MetricsError::Spawn(e) => write!(f, "cannot start the metrics thread: {e}"),
        }
    }
}

impl std::error::Error for MetricsError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            MetricsError::NotLoopback(_) => None,
            MetricsError::Bind { source, .. } => Some(source),
            MetricsError::Spawn(e) => Some(e),
        }
    }
}

/// Requests answered so far, by outcome.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MetricsServerStats {
    pub ok: u64,
    pub not_found: u64,
    pub method_not_allowed: u64,
    pub bad_requests: u64,
    pub timeouts: u64,
    /// Connections that failed on I/O (reset, write timeout).
    pub io_errors: u64,
    /// Requests whose handling panicked (caught: the connection is dropped, the endpoint goes on).
    pub panics: u64,
}

#[derive(Debug, Default)]
struct Counters {
    ok: AtomicU64,
    not_found: AtomicU64,
    method_not_allowed: AtomicU64,
    bad_requests: AtomicU64,
    timeouts: AtomicU64,
    io_errors: AtomicU64,
    panics: AtomicU64,
}

/// The running endpoint; dropping it stops the thread (within ~20 ms plus any request in progress).
#[derive(Debug)]
pub struct MetricsServer {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
}

impl MetricsServer {
    /// Serves `snapshot` on `addr` (loopback only; port 0 picks a free port) with default options; returns the
    /// server and the bound address.
    pub fn bind(addr: SocketAddr, snapshot: SharedSnapshot) -> Result<(MetricsServer, SocketAddr), MetricsError> {
        Self::bind_with(addr, snapshot, MetricsOptions::default())
    }

    /// [`bind`](Self::bind) with options.
    pub fn bind_with(
        addr: SocketAddr,
        snapshot: SharedSnapshot,
        options: MetricsOptions,
    ) -> Result<(MetricsServer, SocketAddr), MetricsError> {
        if !addr.ip().is_loopback() && !options.allow_remote {
            return Err(MetricsError::NotLoopback(addr));
        }
        let bind_err = |source| MetricsError::Bind { addr, source };
        let listener = TcpListener::bind(addr).map_err(bind_err)?;
        // Non-blocking accept so the thread notices shutdown without a wake-up connection.
        listener.set_nonblocking(true).map_err(bind_err)?;
        let bound = listener.local_addr().map_err(bind_err)?;
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(Counters::default());
        let thread = {
            let stop = stop.clone();
            let counters = counters.clone();
            std::thread::Builder::new()
                .name("hvla-metrics".into())
                .spawn(move || serve(listener, snapshot, options, &stop, &counters))
                .map_err(MetricsError::Spawn)?
        };
        Ok((MetricsServer { addr: bound, stop, counters, thread: Some(thread) }, bound))
    }

    /// The bound address.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Requests answered so far.
    pub fn stats(&self) -> MetricsServerStats {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        MetricsServerStats {
            ok: get(&c.ok),
            not_found: get(&c.not_found),
            method_not_allowed: get(&c.method_not_allowed),
            bad_requests: get(&c.bad_requests),
            timeouts: get(&c.timeouts),
            io_errors: get(&c.io_errors),
            panics: get(&c.panics),
        }
    }

    /// Stops the thread and waits for it.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            // The thread catches nothing that can panic on a client's input; a panic here would be a bug and the
            // endpoint is gone either way.
            let _ = t.join();
        }
    }
}

impl Drop for MetricsServer {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}

fn serve(listener: TcpListener, snapshot: SharedSnapshot, options: MetricsOptions, stop: &AtomicBool, c: &Counters) {
    while !stop.load(Ordering::Acquire) {
        match listener.accept() {
            Ok((stream, _peer)) => {
                // One request's panic drops its connection (the client sees it closed), not the endpoint.
                let Some(outcome) =
                    crate::panic_guard::guarded("metrics request", || handle(stream, &snapshot, &options))
                else {
                    c.panics.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                let counter = match outcome {
                    Outcome::Ok => &c.ok,
                    Outcome::NotFound => &c.not_found,
                    Outcome::MethodNotAllowed => &c.method_not_allowed,
                    Outcome::BadRequest => &c.bad_requests,
                    Outcome::Timeout => &c.timeouts,
                    Outcome::Io | Outcome::Closed => &c.io_errors,
                };
                if outcome != Outcome::Closed {
                    counter.fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => std::thread::sleep(ACCEPT_POLL),
            // A client that vanished before accept, or a transient resource shortage: keep serving.
            Err(_) => std::thread::sleep(ACCEPT_POLL),
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Outcome {
    Ok,
    NotFound,
    MethodNotAllowed,
    BadRequest,
    Timeout,
    Io,
    /// The client connected and closed without sending anything (a port probe): not counted.
    Closed,
}

/// What reading the request gave.
enum Request {
    /// The bytes up to the end of the headers.
    Complete(Vec<u8>),
    TooLong,
    Timeout,
    /// EOF after some bytes but before the end of the headers.
    Truncated,
    /// EOF before any byte.
    Empty,
}

fn read_request(stream: &mut TcpStream) -> io::Result<Request> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = match stream.read(&mut chunk) {
            Ok(n) => n,
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                return Ok(Request::Timeout);
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        };
        if n == 0 {
            return Ok(if buf.is_empty() { Request::Empty } else { Request::Truncated });
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(end) = header_end(&buf) {
            buf.truncate(end);
            return Ok(Request::Complete(buf));
        }
        if buf.len() > MAX_REQUEST_BYTES {
            return Ok(Request::TooLong);
        }
    }
}

/// The end of the header block (`\r\n\r\n`, or a bare `\n\n` as HTTP tolerates).
fn header_end(buf: &[u8]) -> Option<usize> {
    let crlf = buf.windows(4).position(|w| w == b"\r\n\r\n");
    let lf = buf.windows(2).position(|w| w == b"\n\n");
    match (crlf, lf) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

fn handle(mut stream: TcpStream, snapshot: &SharedSnapshot, options: &MetricsOptions) -> Outcome {
    // Accepted sockets are blocking on Linux, but say so rather than rely on it; then bound every wait.
    if stream.set_nonblocking(false).is_err()
        || stream.set_read_timeout(Some(options.read_timeout)).is_err()
        || stream.set_write_timeout(Some(options.write_timeout)).is_err()
    {
        return Outcome::Io;
    }
    let request = match read_request(&mut stream) {
        Ok(r) => r,
        Err(_) => return Outcome::Io,
    };
    let head = match request {
        Request::Complete(head) => head,
        Request::Empty => return Outcome::Closed,
        Request::Timeout => {
            return respond(&mut stream, Outcome::Timeout, "408 Request Timeout", "request incomplete\n", &[], true);
        }
        Request::TooLong => {
            let outcome = respond(&mut stream, Outcome::BadRequest, "400 Bad Request", "request too long\n", &[], true);
            // Closing with unread input makes the kernel send a reset, which can destroy the answer before the
            // client reads it: read (and discard) a bounded amount first.
            drain(&mut stream);
            return outcome;
        }
        Request::Truncated => {
            return respond(&mut stream, Outcome::BadRequest, "400 Bad Request", "request incomplete\n", &[], true);
        }
    };
    let Some((method, path)) = parse_request_line(&head) else {
        return respond(
            &mut stream,
            Outcome::BadRequest,
            "400 Bad Request",
            "expected an HTTP/1.x request line: METHOD /path HTTP/1.1\n",
            &[],
            true,
        );
    };
    let with_body = method != "HEAD";
    if method != "GET" && method != "HEAD" {
        return respond(
            &mut stream,
            Outcome::MethodNotAllowed,
            "405 Method Not Allowed",
            "only GET and HEAD\n",
            &[("Allow", "GET, HEAD")],
            true,
        );
    }
    if options.panic_on_path.is_some_and(|p| p == path) {
        panic!("test hook: MetricsOptions::panic_on_path");
    }
    if path.split('?').next() != Some("/metrics") {
        return respond(&mut stream, Outcome::NotFound, "404 Not Found", "not found; try /metrics\n", &[], with_body);
    }
    let text = snapshot.get().prometheus_text();
    respond(&mut stream, Outcome::Ok, "200 OK", &text, &[("Content-Type", CONTENT_TYPE)], with_body)
}

/// Discards what the client still sends, at most 64 KiB and 100 ms per read.
fn drain(stream: &mut TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let mut chunk = [0u8; 4096];
    let mut left = 64 * 1024usize;
    while left > 0 {
        match stream.read(&mut chunk) {
            Ok(0) | Err(_) => break,
            Ok(n) => left = left.saturating_sub(n),
        }
    }
}

/// `METHOD SP TARGET SP HTTP/1.x` from the first line; `None` when malformed.
fn parse_request_line(head: &[u8]) -> Option<(&str, &str)> {
    let line_end = head.iter().position(|&b| b == b'\n').unwrap_or(head.len());
    let line = std::str::from_utf8(&head[..line_end]).ok()?.trim_end_matches('\r');
    let mut parts = line.split(' ');
    let (method, target, version) = (parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some()
        || method.is_empty()
        || !method.bytes().all(|b| b.is_ascii_uppercase())
        || !target.starts_with('/')
        || !matches!(version, "HTTP/1.0" | "HTTP/1.1")
    {
        return None;
    }
    Some((method, target))
}

fn respond(
    stream: &mut TcpStream,
    outcome: Outcome,
    status: &str,
    body: &str,
    headers: &[(&str, &str)],
    with_body: bool,
) -> Outcome {
    let mut head = format!("HTTP/1.1 {status}\r\nContent-Length: {}\r\nConnection: close\r\n", body.len());
    if !headers.iter().any(|(k, _)| *k == "Content-Type") {
        head.push_str("Content-Type: text/plain; charset=utf-8\r\n");
    }
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    let written = stream
        .write_all(head.as_bytes())
        .and_then(|()| if with_body { stream.write_all(body.as_bytes()) } else { Ok(()) });
    let _ = stream.flush();
    // Half-close so the client sees the end of the answer even though it may still be sending.
    let _ = stream.shutdown(std::net::Shutdown::Write);
    if written.is_err() { Outcome::Io } else { outcome }
}
