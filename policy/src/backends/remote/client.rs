//! The openpi websocket transport, blocking and bounded in time: connect (TCP, handshake, the server's metadata frame), one binary request → one binary reply, text frames as the server's error, reconnection with backoff.
//!
//! Time bounds. Every socket read and write goes through [`DeadlineStream`], which sets the
//! socket's timeout to what is left before a deadline, so no call blocks past it however the bytes
//! trickle in: a connect takes at most `connect_timeout`, a request at most `request_timeout`, an
//! [`RemoteClient::request`] that must reconnect first at most their sum. The protocol has no
//! request ids, so after a timeout the connection is dropped (a late reply on it would answer the
//! wrong request) and the next request connects afresh.
//!
//! Reconnection. A connection lost mid-request (server restart, crash, a reply over the size
//! limit, a server error) is retried at once by the next request. A failed connect starts a
//! backoff: further requests are refused at once with `remote_reconnecting` until the backoff has
//! passed (doubling from `backoff_initial` up to `backoff_max`), so a dead server costs the
//! runner nothing per trigger; a successful connect resets it.

use core::fmt;
use std::io::{self, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use rmpv::Value;
use tungstenite::error::{CapacityError, Error as WsError};
use tungstenite::handshake::HandshakeError;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::{Message, WebSocket};

use super::schema::read_msgpack;
use super::{RemoteConfig, RemoteError};

/// A TCP stream whose reads and writes fail with `TimedOut` once a deadline has passed, and never
/// block past it.
#[derive(Debug)]
pub struct DeadlineStream {
    tcp: TcpStream,
    deadline: Option<Instant>,
}

impl DeadlineStream {
    fn new(tcp: TcpStream, deadline: Instant) -> Self {
        DeadlineStream { tcp, deadline: Some(deadline) }
    }

    fn set_deadline(&mut self, deadline: Instant) {
        self.deadline = Some(deadline);
    }

    /// The time left, as the socket timeout (at least 1 µs: a zero timeout means "none" to the OS).
    fn remaining(&self) -> io::Result<Option<Duration>> {
        match self.deadline {
            None => Ok(None),
            Some(d) => match d.checked_duration_since(Instant::now()) {
                Some(left) if !left.is_zero() => Ok(Some(left.max(Duration::from_micros(1)))),
                _ => Err(io::Error::new(io::ErrorKind::TimedOut, "deadline passed")),
            },
        }
    }
}

/// A blocked socket read past its timeout reports `WouldBlock` on Unix; turn it into `TimedOut`
/// so tungstenite's handshake fails instead of asking to be resumed.
fn timed_out(e: io::Error) -> io::Error {
    if e.kind() == io::ErrorKind::WouldBlock { io::Error::new(io::ErrorKind::TimedOut, e) } else { e }
}

impl Read for DeadlineStream {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let left = self.remaining()?;
        self.tcp.set_read_timeout(left)?;
        self.tcp.read(buf).map_err(timed_out)
    }
}

impl Write for DeadlineStream {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let left = self.remaining()?;
        self.tcp.set_write_timeout(left)?;
        self.tcp.write(buf).map_err(timed_out)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.tcp.flush()
    }
}

/// A parsed `ws://host:port/path` and the addresses it resolved to (once, at construction).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct WsUrl {
    /// The URL as given (what the handshake requests and messages show).
    pub url: String,
    pub host: String,
    pub port: u16,
    pub addrs: Vec<SocketAddr>,
}

impl WsUrl {
    /// Parses and resolves; refuses `wss://` (no TLS is built in), anything but `ws://`, and a host
    /// that is not loopback unless `allow_non_loopback`.
    pub fn parse(url: &str, allow_non_loopback: bool) -> Result<WsUrl, String> {
        let rest = if let Some(rest) = url.strip_prefix("ws://") {
            rest
        } else if url.starts_with("wss://") {
            return Err(format!(
                "`{url}`: wss:// (TLS) is not built in; use ws:// on loopback, through an SSH tunnel to the policy host"
            ));
        } else {
            return Err(format!("`{url}` is not a ws://host:port URL"));
        };
        let authority = rest.split(['/', '?']).next().unwrap_or("");
        let (host, port) = if let Some(v6) = authority.strip_prefix('[') {
            let (h, p) = v6.split_once(']').ok_or_else(|| format!("`{url}`: unclosed [ in the IPv6 host"))?;
            (h.to_string(), p.strip_prefix(':'))
        } else {
            match authority.rsplit_once(':') {
                Some((h, p)) => (h.to_string(), Some(p)),
                None => (authority.to_string(), None),
            }
        };
        if host.is_empty() {
            return Err(format!("`{url}` has no host"));
        }
        let port = match port {
            None => 80,
            Some(p) => p.parse::<u16>().map_err(|_| format!("`{url}`: port `{p}` is not a number 0–65535"))?,
        };
        let addrs: Vec<SocketAddr> = match host.parse::<IpAddr>() {
            Ok(ip) => vec![SocketAddr::new(ip, port)],
            Err(_) => (host.as_str(), port)
                .to_socket_addrs()
                .map_err(|e| format!("`{url}`: cannot resolve `{host}`: {e}"))?
                .collect(),
        };
        if addrs.is_empty() {
            return Err(format!("`{url}`: `{host}` resolves to no address"));
        }
        if !allow_non_loopback && !addrs.iter().all(|a| a.ip().is_loopback()) {
            return Err(format!(
                "`{url}`: `{host}` is not a loopback address; observations carry camera images, so a policy \
                 server elsewhere must be allowed explicitly (policy.remote.allow_non_loopback = true)"
            ));
        }
        Ok(WsUrl { url: url.to_string(), host, port, addrs })
    }
}

/// What happened on the client since it was made (for telemetry and tests).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ClientCounters {
    /// Successful connects (handshake and metadata).
    pub connects: u64,
    /// Failed connect attempts.
    pub connect_failures: u64,
    /// Requests refused at once during a backoff.
    pub refused_in_backoff: u64,
    /// Requests answered with a binary reply.
    pub replies: u64,
    /// Connections dropped (timeout, loss, server error, oversized reply).
    pub drops: u64,
}

struct Backoff {
    /// Delay after the next failure.
    next_delay: Duration,
    /// No connect before this.
    not_before: Option<Instant>,
    /// Why the last connect failed.
    last_failure: Option<String>,
}

/// The openpi websocket client (one connection at a time, reconnecting on demand).
pub struct RemoteClient {
    config: RemoteConfig,
    url: WsUrl,
    ws_config: WebSocketConfig,
    conn: Option<WebSocket<DeadlineStream>>,
    metadata: Option<Value>,
    backoff: Backoff,
    counters: ClientCounters,
}

impl fmt::Debug for RemoteClient {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("RemoteClient")
            .field("url", &self.url.url)
            .field("connected", &self.conn.is_some())
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl RemoteClient {
    /// Checks the config and resolves the URL; does not connect (the first request does, or
    /// [`RemoteClient::connect`]).
    pub fn new(config: RemoteConfig) -> Result<Self, RemoteError> {
        config.check().map_err(|detail| RemoteError::Config { detail })?;
        let url =
            WsUrl::parse(&config.url, config.allow_non_loopback).map_err(|detail| RemoteError::Config { detail })?;
        let limit = config.max_message_bytes;
        let ws_config = WebSocketConfig::default()
            .max_message_size(Some(limit))
            .max_frame_size(Some(limit))
            // One request in flight: the message is written whole, then flushed.
            .write_buffer_size(0);
        let backoff = Backoff { next_delay: config.backoff_initial, not_before: None, last_failure: None };
        Ok(RemoteClient {
            config,
            url,
            ws_config,
            conn: None,
            metadata: None,
            backoff,
            counters: ClientCounters::default(),
        })
    }

    pub fn url(&self) -> &str {
        &self.url.url
    }

    pub fn config(&self) -> &RemoteConfig {
        &self.config
    }

    pub fn is_connected(&self) -> bool {
        self.conn.is_some()
    }

    /// The metadata the server sent on the current (or last) connection.
    pub fn server_metadata(&self) -> Option<&Value> {
        self.metadata.as_ref()
    }

    pub fn counters(&self) -> ClientCounters {
        self.counters
    }

    /// Connects now (ignoring any backoff): TCP, handshake, metadata, within `connect_timeout`.
    pub fn connect(&mut self) -> Result<(), RemoteError> {
        self.conn = None;
        match self.open() {
            Ok((ws, metadata)) => {
                self.conn = Some(ws);
                self.metadata = Some(metadata);
                self.counters.connects += 1;
                self.backoff =
                    Backoff { next_delay: self.config.backoff_initial, not_before: None, last_failure: None };
                Ok(())
            }
            Err(e) => {
                self.counters.connect_failures += 1;
                let delay = self.backoff.next_delay;
                self.backoff.not_before = Some(Instant::now() + delay);
                self.backoff.next_delay = (delay * 2).min(self.config.backoff_max);
                self.backoff.last_failure = Some(e.to_string());
                Err(e)
            }
        }
    }

    fn open(&self) -> Result<(WebSocket<DeadlineStream>, Value), RemoteError> {
        let url = &self.url.url;
        let timeout_ms = self.config.connect_timeout.as_millis() as u64;
        let deadline = Instant::now() + self.config.connect_timeout;
        let mut last = None;
        let mut tcp = None;
        for addr in &self.url.addrs {
            let Some(left) = deadline.checked_duration_since(Instant::now()).filter(|d| !d.is_zero()) else { break };
            match TcpStream::connect_timeout(addr, left) {
                Ok(s) => {
                    tcp = Some(s);
                    break;
                }
                Err(e) => last = Some(e),
            }
        }
        let tcp = match (tcp, last) {
            (Some(s), _) => s,
            (None, Some(e)) if e.kind() == io::ErrorKind::TimedOut => {
                return Err(RemoteError::Timeout { url: url.clone(), phase: "connect", timeout_ms });
            }
            (None, e) => {
                let detail = e.map_or_else(|| "no time left to connect".to_string(), |e| e.to_string());
                return Err(RemoteError::Unreachable { url: url.clone(), detail });
            }
        };
        // Small replies must not wait for Nagle; the request is one large write anyway.
        let _ = tcp.set_nodelay(true);
        let stream = DeadlineStream::new(tcp, deadline);
        let (mut ws, _response) =
            match tungstenite::client::client_with_config(url.as_str(), stream, Some(self.ws_config)) {
                Ok(ok) => ok,
                Err(HandshakeError::Failure(e)) => return Err(self.connect_error(e, timeout_ms)),
                Err(HandshakeError::Interrupted(_)) => {
                    return Err(RemoteError::Timeout { url: url.clone(), phase: "connect", timeout_ms });
                }
            };
        let metadata = loop {
            match ws.read() {
                Ok(Message::Binary(bytes)) => {
                    let value = read_msgpack(&bytes).map_err(|e| RemoteError::Malformed {
                        url: url.clone(),
                        detail: format!("server metadata: {e}"),
                    })?;
                    if !matches!(value, Value::Map(_)) {
                        return Err(RemoteError::Malformed {
                            url: url.clone(),
                            detail: format!("server metadata is {value}, not a map"),
                        });
                    }
                    break value;
                }
                Ok(Message::Text(text)) => {
                    return Err(RemoteError::ServerError { url: url.clone(), message: text.to_string() });
                }
                Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => continue,
                Ok(Message::Close(frame)) => {
                    return Err(RemoteError::Unreachable {
                        url: url.clone(),
                        detail: format!("the server closed the connection before its metadata ({})", close_text(frame)),
                    });
                }
                Err(e) => return Err(self.connect_error(e, timeout_ms)),
            }
        };
        Ok((ws, metadata))
    }

    fn connect_error(&self, e: WsError, timeout_ms: u64) -> RemoteError {
        let url = self.url.url.clone();
        match e {
            WsError::Io(io) if io.kind() == io::ErrorKind::TimedOut => {
                RemoteError::Timeout { url, phase: "connect", timeout_ms }
            }
            WsError::Capacity(CapacityError::MessageTooLong { size, max_size }) => {
                RemoteError::TooLarge { url, size_bytes: size, limit_bytes: max_size }
            }
            WsError::Http(response) => RemoteError::Unreachable {
                url,
                detail: format!(
                    "HTTP {} instead of a websocket upgrade: is this an openpi policy server?",
                    response.status()
                ),
            },
            other => RemoteError::Unreachable { url, detail: other.to_string() },
        }
    }

    /// Sends one request and returns the reply's bytes, connecting first if needed (refused at
    /// once during a backoff). Any failure after the request went out drops the connection.
    pub fn request(&mut self, payload: Vec<u8>) -> Result<Vec<u8>, RemoteError> {
        if self.conn.is_none() {
            if let Some(not_before) = self.backoff.not_before {
                let now = Instant::now();
                if now < not_before {
                    self.counters.refused_in_backoff += 1;
                    return Err(RemoteError::Reconnecting {
                        url: self.url.url.clone(),
                        retry_in_ms: (not_before - now).as_millis() as u64,
                        last_failure: self.backoff.last_failure.clone().unwrap_or_default(),
                    });
                }
            }
            self.connect()?;
        }
        let result = self.exchange(payload);
        match &result {
            Ok(_) => self.counters.replies += 1,
            Err(_) => {
                // Whatever went wrong, this connection is out of step or gone.
                self.conn = None;
                self.counters.drops += 1;
            }
        }
        result
    }

    fn exchange(&mut self, payload: Vec<u8>) -> Result<Vec<u8>, RemoteError> {
        let url = self.url.url.clone();
        let timeout_ms = self.config.request_timeout.as_millis() as u64;
        let Some(ws) = self.conn.as_mut() else {
            return Err(RemoteError::Disconnected { url, detail: "not connected".into() });
        };
        ws.get_mut().set_deadline(Instant::now() + self.config.request_timeout);
        let classify = |e: WsError, phase: &'static str| match e {
            WsError::Io(io) if io.kind() == io::ErrorKind::TimedOut => {
                RemoteError::Timeout { url: url.clone(), phase, timeout_ms }
            }
            WsError::Capacity(CapacityError::MessageTooLong { size, max_size }) => {
                RemoteError::TooLarge { url: url.clone(), size_bytes: size, limit_bytes: max_size }
            }
            other => RemoteError::Disconnected { url: url.clone(), detail: other.to_string() },
        };
        ws.send(Message::Binary(payload.into())).map_err(|e| classify(e, "send"))?;
        loop {
            match ws.read() {
                Ok(Message::Binary(bytes)) => return Ok(bytes.to_vec()),
                Ok(Message::Text(text)) => {
                    return Err(RemoteError::ServerError { url: url.clone(), message: text.to_string() });
                }
                Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_)) => continue,
                Ok(Message::Close(frame)) => {
                    return Err(RemoteError::Disconnected {
                        url: url.clone(),
                        detail: format!("the server closed the connection ({})", close_text(frame)),
                    });
                }
                Err(e) => return Err(classify(e, "reply")),
            }
        }
    }
}

fn close_text(frame: Option<tungstenite::protocol::CloseFrame>) -> String {
    match frame {
        Some(f) if f.reason.is_empty() => format!("code {}", u16::from(f.code)),
        Some(f) => format!("code {}: {}", u16::from(f.code), f.reason),
        None => "no close code".to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls() {
        let u = WsUrl::parse("ws://127.0.0.1:8000", false).unwrap();
        assert_eq!((u.host.as_str(), u.port), ("127.0.0.1", 8000));
        assert_eq!(WsUrl::parse("ws://[::1]:9/x", false).unwrap().port, 9);
        assert_eq!(WsUrl::parse("ws://localhost:8000/", false).unwrap().port, 8000);
        assert!(WsUrl::parse("wss://127.0.0.1:8000", false).unwrap_err().contains("TLS"));
        assert!(WsUrl::parse("http://127.0.0.1:8000", false).unwrap_err().contains("not a ws://"));
        assert!(WsUrl::parse("ws://127.0.0.1:99999", false).unwrap_err().contains("port"));
        assert!(WsUrl::parse("ws://:80", false).unwrap_err().contains("no host"));
        let far = WsUrl::parse("ws://10.1.2.3:8000", false).unwrap_err();
        assert!(far.contains("not a loopback") && far.contains("allow_non_loopback"), "{far}");
        // Allowed when asked for; nothing is contacted by parsing an IP.
        assert_eq!(WsUrl::parse("ws://10.1.2.3:8000", true).unwrap().addrs.len(), 1);
    }
}
