//! The `remote` backend: a policy server speaking openpi's websocket protocol (msgpack with openpi's NumPy extension), with SPEC section 4's schema.
//!
//! The protocol, as openpi-client's `WebsocketClientPolicy` and openpi's `WebsocketPolicyServer`
//! speak it: on connect the server sends one binary frame, its metadata (a msgpack map); then each
//! binary request (one packed observation) gets one binary reply (one packed dict). A server that
//! fails sends the traceback as a **text** frame and closes the connection; that text comes back
//! here as [`RemoteError::ServerError`]. There are no request ids, so one request is in flight at
//! a time (the runner's worker calls [`PolicyBackend::infer`] sequentially).
//!
//! - [`msgpack_numpy`]: the array encoding, both ways;
//! - [`schema`]: the observation and reply maps, every violation named;
//! - [`client`]: the transport: timeouts, the size limit, reconnection with backoff.
//!
//! What reaches the executor: a `cam_delta` reply is a chunk of deltas like any other; a
//! `joint_abs` reply (π0-style baselines) is a chunk of absolute joint targets `[q_left(6),
//! g_left, q_right(6), g_right]`, which [`crate::prepare::chunk_targets`] hands to the preparer as
//! [`crate::prepare::ChunkTargets::Joints`]: no IK, only the preparer's checks (hard limits, the
//! branch-jump bound), then the same executor and safety layer. The reply's `action_hz` must be
//! the contract's (the runner refuses another).
//!
//! Time: one [`PolicyBackend::infer`] blocks at most `connect_timeout + request_timeout` (when it
//! has to reconnect first), so the runner's `backend_timeout` should be longer than that
//! ([`RemoteConfig::worst_case_call`]); then every failure is named here rather than as a bare
//! `backend_timeout`.

pub mod client;
pub mod msgpack_numpy;
pub mod schema;

use core::fmt;
use std::time::Duration;

pub use client::{ClientCounters, RemoteClient, WsUrl};
pub use schema::{IMAGE_HEIGHT_PX, IMAGE_WIDTH_PX, ObservationEncoder, RemoteReply, decode_reply};

use crate::chunk::{BackendError, PolicyBackend, RawChunk};
use crate::observation::Observation;

/// The remote backend's settings (the daemon's `[policy.remote]`).
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteConfig {
    /// `ws://host:port[/path]`; openpi's servers listen on port 8000.
    pub url: String,
    /// A host that is not loopback is refused unless this is set (observations carry images).
    pub allow_non_loopback: bool,
    /// TCP connect + websocket handshake + the metadata frame.
    pub connect_timeout: Duration,
    /// Sending one observation and receiving its reply.
    pub request_timeout: Duration,
    /// Largest incoming message (and frame); a larger reply is `remote_reply_too_large`. A reply
    /// is about 1 KiB; the default leaves room for metadata and server extras.
    pub max_message_bytes: usize,
    /// The first wait after a failed connect; doubles per failure up to `backoff_max`.
    pub backoff_initial: Duration,
    pub backoff_max: Duration,
    /// The image size sent (the schema's 640 × 480); frames of another size are refused.
    pub image_width_px: u32,
    pub image_height_px: u32,
}

impl Default for RemoteConfig {
    fn default() -> Self {
        RemoteConfig {
            url: "ws://127.0.0.1:8000".to_string(),
            allow_non_loopback: false,
            connect_timeout: Duration::from_secs(1),
            request_timeout: Duration::from_secs(3),
            max_message_bytes: 1 << 20,
            backoff_initial: Duration::from_millis(200),
            backoff_max: Duration::from_secs(5),
            image_width_px: IMAGE_WIDTH_PX,
            image_height_px: IMAGE_HEIGHT_PX,
        }
    }
}

impl RemoteConfig {
    /// The longest one `infer` can block: a reconnect, then the request.
    pub fn worst_case_call(&self) -> Duration {
        self.connect_timeout + self.request_timeout
    }

    /// The settings that cannot work, named.
    pub fn check(&self) -> Result<(), String> {
        if self.connect_timeout.is_zero() || self.request_timeout.is_zero() {
            return Err("remote connect and request timeouts must be positive".into());
        }
        if self.max_message_bytes < 1024 {
            return Err(format!(
                "remote max_message_bytes = {} is below 1 KiB, smaller than one reply",
                self.max_message_bytes
            ));
        }
        if self.backoff_initial.is_zero() || self.backoff_max < self.backoff_initial {
            return Err("remote backoff: initial must be positive and at most the maximum".into());
        }
        if self.image_width_px == 0 || self.image_height_px == 0 {
            return Err("remote image size must be positive".into());
        }
        Ok(())
    }
}

/// Why the remote backend gave no chunk. [`RemoteError::reason`] is the name counted and reported.
#[derive(Clone, Debug, PartialEq)]
pub enum RemoteError {
    /// The config cannot work (bad URL, a non-loopback host not allowed, …).
    Config { detail: String },
    /// The server could not be reached (refused, reset, not a websocket endpoint, closed early).
    Unreachable { url: String, detail: String },
    /// A connect failed recently; no new attempt until the backoff has passed.
    Reconnecting { url: String, retry_in_ms: u64, last_failure: String },
    /// `phase` ("connect", "send" or "reply") did not finish in time; the connection was dropped.
    Timeout { url: String, phase: &'static str, timeout_ms: u64 },
    /// The connection was lost during a request (server restart or crash).
    Disconnected { url: String, detail: String },
    /// The server sent a text frame: its error message (openpi sends the traceback).
    ServerError { url: String, message: String },
    /// A message over the size limit; the connection was dropped.
    TooLarge { url: String, size_bytes: usize, limit_bytes: usize },
    /// The reply (or the metadata) does not follow the schema.
    Malformed { url: String, detail: String },
    /// The observation cannot be encoded (wrong image size, non-finite state).
    Observation { detail: String },
}

impl RemoteError {
    /// The reason named in events, counters and reports.
    pub const fn reason(&self) -> &'static str {
        match self {
            RemoteError::Config { .. } => "remote_config",
            RemoteError::Unreachable { .. } => "remote_unreachable",
            RemoteError::Reconnecting { .. } => "remote_reconnecting",
            RemoteError::Timeout { .. } => "remote_timeout",
            RemoteError::Disconnected { .. } => "remote_disconnected",
            RemoteError::ServerError { .. } => "remote_server_error",
            RemoteError::TooLarge { .. } => "remote_reply_too_large",
            RemoteError::Malformed { .. } => "remote_reply_malformed",
            RemoteError::Observation { .. } => "remote_observation_invalid",
        }
    }
}

impl fmt::Display for RemoteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RemoteError::Config { detail } => write!(f, "remote backend config: {detail}"),
            RemoteError::Unreachable { url, detail } => {
                write!(f, "policy server {url} unreachable: {detail}; is it running?")
            }
            RemoteError::Reconnecting { url, retry_in_ms, last_failure } => write!(
                f,
                "policy server {url} is down (last attempt: {last_failure}); next attempt in {:.2} s",
                *retry_in_ms as f64 / 1e3
            ),
            RemoteError::Timeout { url, phase, timeout_ms } => write!(
                f,
                "policy server {url}: no {phase} within {:.3} s; connection dropped (a late reply would answer the \
                 wrong observation), the next query reconnects",
                *timeout_ms as f64 / 1e3
            ),
            RemoteError::Disconnected { url, detail } => {
                write!(f, "policy server {url} dropped the connection: {detail}; the next query reconnects")
            }
            RemoteError::ServerError { url, message } => {
                write!(f, "policy server {url} reported an error: {}", message.trim_end())
            }
            RemoteError::TooLarge { url, size_bytes, limit_bytes } => write!(
                f,
                "policy server {url} sent a {size_bytes}-byte message, over the {limit_bytes}-byte limit \
                 (policy.remote.max_message_bytes); connection dropped"
            ),
            RemoteError::Malformed { url, detail } => {
                write!(f, "policy server {url} sent a reply outside the schema (SPEC section 4): {detail}")
            }
            RemoteError::Observation { detail } => write!(f, "cannot send the observation: {detail}"),
        }
    }
}

impl std::error::Error for RemoteError {}

impl From<RemoteError> for BackendError {
    fn from(e: RemoteError) -> Self {
        BackendError::Remote(e)
    }
}

/// The remote backend: encode, request, decode.
#[derive(Debug)]
pub struct RemoteBackend {
    client: RemoteClient,
    encoder: ObservationEncoder,
}

impl RemoteBackend {
    /// Checks the config and resolves the URL; connects on the first query (or [`Self::connect`]).
    pub fn new(config: RemoteConfig) -> Result<Self, RemoteError> {
        let encoder = ObservationEncoder::new(config.image_width_px, config.image_height_px);
        Ok(RemoteBackend { client: RemoteClient::new(config)?, encoder })
    }

    /// Connects now, to fail early when the server is not there.
    pub fn connect(&mut self) -> Result<(), RemoteError> {
        self.client.connect()
    }

    /// The transport (metadata, counters).
    pub fn client(&self) -> &RemoteClient {
        &self.client
    }

    /// One query, with the remote error kept whole.
    pub fn query(&mut self, observation: &Observation) -> Result<RawChunk, RemoteError> {
        let payload =
            self.encoder.encode(observation).map_err(|e| RemoteError::Observation { detail: e.to_string() })?;
        let reply = self.client.request(payload)?;
        let decoded = decode_reply(&reply)
            .map_err(|e| RemoteError::Malformed { url: self.client.url().to_string(), detail: e.detail })?;
        Ok(decoded.into_raw_chunk(observation.obs_id))
    }
}

impl PolicyBackend for RemoteBackend {
    fn name(&self) -> &str {
        "remote"
    }

    fn infer(&mut self, observation: &Observation) -> Result<RawChunk, BackendError> {
        self.query(observation).map_err(BackendError::Remote)
    }
}
