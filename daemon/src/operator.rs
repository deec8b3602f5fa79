//! The operator API (SPEC §6): a Unix socket at `$XDG_RUNTIME_DIR/hvla.sock` (mode 0600) speaking JSON lines; its server, the request and reply types, and the status snapshot.
//!
//! # Protocol
//!
//! A client connects to the socket and writes one JSON object per line (UTF-8, `\n`-terminated, at most
//! [`MAX_LINE_BYTES`] bytes without the newline). Each request line gets exactly one reply line, in order; a
//! connection may carry any number of requests. Blank lines are ignored.
//!
//! | request                               | what it does                                                        |
//! |---------------------------------------|---------------------------------------------------------------------|
//! | `{"cmd":"status"}`                    | the daemon's [`StatusSnapshot`]                                     |
//! | `{"cmd":"start"}`                     | enable (from Disabled) or run the policy (from Holding)             |
//! | `{"cmd":"stop"}`                      | protective stop to Holding                                          |
//! | `{"cmd":"estop"}`                     | firmware e-stop of both arms                                        |
//! | `{"cmd":"reset"}`                     | leave Faulted, or ask to leave EmergencyStopped (then `confirm`)    |
//! | `{"cmd":"confirm"}`                   | confirm the e-stop reset: the arms lose power and drop, re-enable   |
//! | `{"cmd":"park"}`                      | shut down: park, disable, exit                                      |
//! | `{"cmd":"speed","scale":0.5}`         | the speed override (the chunk clock's rate), 0.1–1.0                |
//! | `{"cmd":"align","arm":"left"}`        | teleop: move the follower(s) to the leader at ≤ 0.3 rad/s, engage   |
//! | `{"cmd":"engage"}`                    | teleop: arm again after a disengage (engages within the tolerance)  |
//! | `{"cmd":"disengage"}`                 | teleop: let go of the follower(s): they stop and hold               |
//! | `{"cmd":"home_leaders"}`              | teleop: 0x191, the leaders drive themselves home, then back to drag |
//!
//! `{"cmd":"record","action":"start","task":"pick the cup"}` controls recording (`--record DIR`): actions `start`
//! (task optional: the current one), `save`, `discard`, `rerecord`, `next` (task required).
//!
//! The teleop commands take an optional `"arm"` (`"left"` or `"right"`; both when absent) and are refused by
//! `hvla run` (no leaders).
//!
//! Replies:
//!
//! - `{"ok":true,"status":{...}}` to `status` (the fields of [`StatusSnapshot`]);
//! - `{"ok":true,"detail":"..."}` when a command was accepted (handed to the control loop);
//! - `{"ok":false,"error":"..."}` when it was refused (the supervisor's reason and what to do, e.g. "start
//!   refused: the pair is Faulted; find the fault in the log, then `reset`") or the request was malformed.
//!
//! Malformed input never crashes the server and never reaches the daemon: bad JSON, a non-object, a missing or
//! unknown `cmd`, an unknown key, a missing, non-numeric or out-of-range `scale`, or non-UTF-8 bytes each get an
//! error reply and the connection stays open. A line longer than [`MAX_LINE_BYTES`] gets an error reply and the
//! connection is closed (the rest of that line cannot be told from the next request). A line is only acted on
//! once its newline arrives: a client that disconnects mid-line has sent nothing. A connection with no complete
//! request for [`ServerOptions::idle_timeout`] (30 s) gets an error reply and is closed; at most
//! [`ServerOptions::max_connections`] (32) are served at once, and one more is told so and closed.
//!
//! # Threads
//!
//! The server never talks to the control thread. Its accept thread (and one thread per connection) hands each
//! parsed request as a [`PendingRequest`] to the daemon's main thread through the channel [`OperatorServer::bind`]
//! returns; the main thread polls it (every ~10 ms), decides, pushes commands into the control loop's lock-free
//! inbox, and [`PendingRequest::answer`]s. The connection waits at most [`ServerOptions::answer_timeout`]
//! (500 ms) and then replies `{"ok":false,"error":"the daemon did not answer within 500 ms; …"}`.
//!
//! A request its client has given up on must not be acted on (the client was told it was not done), so the main
//! thread [`PendingRequest::claim`]s a request before acting on it; [`take_requests`] does that for a poll loop:
//!
//! ```no_run
//! # use hvla_daemon::operator::{OperatorServer, OperatorReply, OperatorRequest, StatusSnapshot, take_requests};
//! # let path = hvla_daemon::operator::default_socket_path()?;
//! let (server, requests) = OperatorServer::bind(&path)?;
//! loop {
//!     for pending in take_requests(&requests) {
//!         let reply = match &pending.request {
//!             OperatorRequest::Status => OperatorReply::Status(StatusSnapshot::default()),
//!             OperatorRequest::Command(cmd) => OperatorReply::Accepted { detail: format!("{cmd:?} sent") },
//!             OperatorRequest::Speed(s) => OperatorReply::Accepted { detail: format!("speed {s}") },
//!             other => OperatorReply::Refused { reason: format!("{other:?} is not handled here") },
//!         };
//!         pending.answer(reply);
//!     }
//!     std::thread::sleep(std::time::Duration::from_millis(10));
//! #   break;
//! }
//! # drop(server);
//! # Ok::<(), hvla_daemon::operator::OperatorError>(())
//! ```
//!
//! Dropping the [`OperatorServer`] closes every connection, joins its threads and removes the socket file.

mod server;

use std::ffi::OsStr;
use std::fmt;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::time::Duration;

use hvla_safety::supervisor::{Exit, OperatorCommand, ProtectiveStop};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value, json};

use crate::teleop::TeleopCommand;

pub use server::{OperatorServer, ServerStats};

/// The socket's file name inside `$XDG_RUNTIME_DIR`.
pub const SOCKET_FILE_NAME: &str = "hvla.sock";

/// The longest request line the server reads (bytes, without the newline); the longest valid request is ~40.
pub const MAX_LINE_BYTES: usize = 4096;

/// The speed override's range (SPEC §6 [speed_scale 0.1–1.0]; the executor checks the same).
pub const SPEED_SCALE_MIN: f64 = 0.1;
/// The speed override's upper end: full speed.
pub const SPEED_SCALE_MAX: f64 = 1.0;

/// The operator commands by their protocol name, in the order help texts list them.
const COMMANDS: [(&str, OperatorCommand); 6] = [
    ("start", OperatorCommand::Start),
    ("stop", OperatorCommand::Stop),
    ("estop", OperatorCommand::Estop),
    ("reset", OperatorCommand::Reset),
    ("confirm", OperatorCommand::Confirm),
    ("park", OperatorCommand::Park),
];

/// Every `cmd` the protocol knows, for error messages.
const COMMAND_LIST: &str =
    "status, start, stop, estop, reset, confirm, park, speed, align, engage, disengage, home_leaders, record";

/// The teleop commands by their protocol name.
const TELEOP_COMMANDS: [(&str, TeleopCommand); 3] =
    [("align", TeleopCommand::Align), ("engage", TeleopCommand::Engage), ("disengage", TeleopCommand::Disengage)];

/// What a client asked for.
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorRequest {
    /// `{"cmd":"status"}`.
    Status,
    /// `start`, `stop`, `estop`, `reset`, `confirm` or `park` (never `Signal`: signals are the daemon's own).
    Command(OperatorCommand),
    /// `{"cmd":"speed","scale":S}`, S already checked to lie in [`SPEED_SCALE_MIN`]..=[`SPEED_SCALE_MAX`].
    Speed(f64),
    /// `align`, `engage` or `disengage`, for one arm (0 left, 1 right) or both.
    Teleop(TeleopCommand, Option<usize>),
    /// `{"cmd":"home_leaders"}`.
    HomeLeaders,
    /// `{"cmd":"record","action":"start"|"save"|"discard"|"rerecord"|"next","task":"…"}`: episode control.
    Record(crate::recording::EpisodeCommand),
}

impl OperatorRequest {
    /// Parses one request line (without its newline). The error is the reply's text: what was wrong and what to
    /// send instead.
    pub fn parse_line(line: &str) -> Result<Self, String> {
        let value: Value = serde_json::from_str(line)
            .map_err(|e| format!("bad JSON ({e}); send one JSON object per line, e.g. {{\"cmd\":\"status\"}}"))?;
        let Value::Object(object) = value else {
            return Err(format!(
                "a request is a JSON object such as {{\"cmd\":\"status\"}}, not {}",
                json_kind(&value)
            ));
        };
        let cmd = match object.get("cmd") {
            Some(Value::String(cmd)) => cmd.as_str(),
            Some(other) => {
                return Err(format!("\"cmd\" must be a string (one of {COMMAND_LIST}), not {}", json_kind(other)));
            }
            None => {
                return Err(format!("the request has no \"cmd\"; send e.g. {{\"cmd\":\"status\"}} ({COMMAND_LIST})"));
            }
        };
        let teleop = TELEOP_COMMANDS.iter().find(|(name, _)| *name == cmd).map(|(_, c)| *c);
        let request = match cmd {
            "status" => OperatorRequest::Status,
            "speed" => OperatorRequest::Speed(parse_scale(&object)?),
            "home_leaders" => OperatorRequest::HomeLeaders,
            "record" => OperatorRequest::Record(parse_record(&object)?),
            _ if let Some(t) = teleop => OperatorRequest::Teleop(t, parse_arm(&object)?),
            _ => match COMMANDS.iter().find(|(name, _)| *name == cmd) {
                Some((_, command)) => OperatorRequest::Command(*command),
                None => return Err(format!("unknown command {cmd:?}; expected one of {COMMAND_LIST}")),
            },
        };
        let allowed: &[&str] = match cmd {
            "speed" => &["cmd", "scale"],
            "record" => &["cmd", "action", "task"],
            _ if teleop.is_some() => &["cmd", "arm"],
            _ => &["cmd"],
        };
        if let Some(key) = object.keys().find(|k| !allowed.contains(&k.as_str())) {
            let keys = allowed.iter().map(|k| format!("\"{k}\"")).collect::<Vec<_>>().join(" and ");
            return Err(format!("unknown key {key:?} in a {cmd} request; it takes only {keys}"));
        }
        Ok(request)
    }

    /// The request as a protocol line, without the newline (what `hvla ctl` sends). `Signal` is no protocol
    /// command: it is written as `{"cmd":"signal"}`, which the server refuses as unknown.
    pub fn to_line(&self) -> String {
        match *self {
            OperatorRequest::Status => json!({"cmd": "status"}).to_string(),
            OperatorRequest::Speed(scale) => json!({"cmd": "speed", "scale": scale}).to_string(),
            OperatorRequest::Command(command) => json!({"cmd": command_name(command)}).to_string(),
            OperatorRequest::HomeLeaders => json!({"cmd": "home_leaders"}).to_string(),
            OperatorRequest::Record(ref c) => {
                use crate::recording::EpisodeCommand as E;
                match c {
                    E::Start(Some(task)) | E::Next(task) => {
                        json!({"cmd": "record", "action": c.name(), "task": task}).to_string()
                    }
                    _ => json!({"cmd": "record", "action": c.name()}).to_string(),
                }
            }
            OperatorRequest::Teleop(command, arm) => match arm {
                Some(i) => json!({"cmd": command.as_str(), "arm": (if i == 0 { "left" } else { "right" })}).to_string(),
                None => json!({"cmd": command.as_str()}).to_string(),
            },
        }
    }
}

fn parse_record(object: &Map<String, Value>) -> Result<crate::recording::EpisodeCommand, String> {
    let hint = "e.g. {\"cmd\":\"record\",\"action\":\"start\",\"task\":\"pick up the cup\"}";
    let action = match object.get("action") {
        Some(Value::String(a)) => a.as_str(),
        _ => return Err(format!("record needs \"action\": start, save, discard, rerecord or next; {hint}")),
    };
    let task = match object.get("task") {
        None => None,
        Some(Value::String(t)) if !t.trim().is_empty() => Some(t.trim()),
        Some(other) => return Err(format!("\"task\" must be a non-empty string, not {other}; {hint}")),
    };
    let line = match task {
        Some(t) => format!("{action} {t}"),
        None => action.to_string(),
    };
    crate::recording::EpisodeCommand::parse(&line)
}

fn parse_arm(object: &Map<String, Value>) -> Result<Option<usize>, String> {
    match object.get("arm") {
        None => Ok(None),
        Some(Value::String(a)) if a == "left" => Ok(Some(0)),
        Some(Value::String(a)) if a == "right" => Ok(Some(1)),
        Some(other) => Err(format!("\"arm\" must be \"left\" or \"right\" (or absent for both), not {other}")),
    }
}

/// The protocol name of an operator command (`signal` for the one that is not part of the protocol).
pub fn command_name(command: OperatorCommand) -> &'static str {
    COMMANDS.iter().find(|(_, c)| *c == command).map_or("signal", |(name, _)| name)
}

fn parse_scale(object: &Map<String, Value>) -> Result<f64, String> {
    let hint = "e.g. {\"cmd\":\"speed\",\"scale\":0.5}";
    let scale = match object.get("scale") {
        None => return Err(format!("speed needs \"scale\", a number from 0.1 to 1.0; {hint}")),
        Some(Value::Number(n)) => n.as_f64(),
        Some(other) => {
            return Err(format!("\"scale\" must be a number from 0.1 to 1.0, not {}; {hint}", json_kind(other)));
        }
    };
    match scale {
        Some(s) if (SPEED_SCALE_MIN..=SPEED_SCALE_MAX).contains(&s) => Ok(s),
        Some(s) => Err(format!("speed scale {s} is out of range: it must lie from 0.1 to 1.0 (1.0 = full speed)")),
        None => Err(format!("\"scale\" must be a number from 0.1 to 1.0; {hint}")),
    }
}

fn json_kind(value: &Value) -> &'static str {
    match value {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// What the main thread answers.
// One reply per request moves through a one-slot channel, a few per second at most: its size costs nothing, and
// an unboxed snapshot keeps `OperatorReply::Status(snapshot)` plain for the main thread.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum OperatorReply {
    /// The answer to `status`.
    Status(StatusSnapshot),
    /// The command was handed to the control loop; `detail` says what happens next.
    Accepted {
        /// For the operator, e.g. "start: enabling both arms".
        detail: String,
    },
    /// The command was refused; `reason` says why and what to do.
    Refused {
        /// For the operator, e.g. "start refused: the pair is Faulted; find the fault in the log, then `reset`".
        reason: String,
    },
}

impl OperatorReply {
    /// The reply as a protocol line, without the newline.
    pub fn to_line(&self) -> String {
        let value = match self {
            OperatorReply::Status(status) => match serde_json::to_value(status) {
                Ok(status) => json!({"ok": true, "status": status}),
                // Plain data cannot fail to serialize (non-finite numbers become null); answer rather than panic.
                Err(e) => json!({"ok": false, "error": format!("the status could not be written as JSON: {e}")}),
            },
            OperatorReply::Accepted { detail } => json!({"ok": true, "detail": detail}),
            OperatorReply::Refused { reason } => json!({"ok": false, "error": reason}),
        };
        value.to_string()
    }
}

/// An error reply line the server makes itself (malformed request, timeout, busy).
pub(crate) fn error_line(error: &str) -> String {
    json!({"ok": false, "error": error}).to_string()
}

/// Where a [`PendingRequest`] stands between its connection thread and the main thread.
const WAITING: u8 = 0;
/// The main thread is acting on it: its client waits for the answer.
const CLAIMED: u8 = 1;
/// Its client was told the daemon did not answer: it must not be acted on.
const ABANDONED: u8 = 2;

/// A request with its reply slot. The main thread polls these (every ~10 ms), [`claim`](Self::claim)s each and
/// [`answer`](Self::answer)s it.
#[derive(Debug)]
pub struct PendingRequest {
    /// What the client asked for.
    pub request: OperatorRequest,
    /// A one-slot channel: `answer` never blocks the main thread.
    reply: SyncSender<OperatorReply>,
    /// [`WAITING`], [`CLAIMED`] or [`ABANDONED`], raced for by the main thread and the connection's timeout.
    stage: Arc<AtomicU8>,
}

impl PendingRequest {
    pub(crate) fn new(request: OperatorRequest, reply: SyncSender<OperatorReply>, stage: Arc<AtomicU8>) -> Self {
        PendingRequest { request, reply, stage }
    }

    /// Takes the request on before acting on it. False when its client has already been told "the daemon did
    /// not answer" (the main thread was late): then do not act on it, just drop it. Once claimed, the client
    /// waits for the answer (up to another answer timeout), so answer promptly.
    pub fn claim(&self) -> bool {
        match self.stage.compare_exchange(WAITING, CLAIMED, Ordering::AcqRel, Ordering::Acquire) {
            Ok(_) => true,
            Err(stage) => stage == CLAIMED,
        }
    }

    /// Sends the reply to the waiting client. Never blocks; a client that has gone is no error.
    pub fn answer(self, reply: OperatorReply) {
        let _ = self.reply.try_send(reply);
    }
}

/// The requests the main thread should act on now: everything waiting in `requests`, each claimed, those whose
/// client has given up dropped. Never blocks.
pub fn take_requests(requests: &Receiver<PendingRequest>) -> impl Iterator<Item = PendingRequest> + '_ {
    requests.try_iter().filter(PendingRequest::claim)
}

/// The daemon's state for `hvla ctl status`: plain data the main thread fills from the control loop's telemetry.
/// Serialized as the `status` object of the reply; optional values are `null` when unknown.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StatusSnapshot {
    /// The supervisor's state (`State::as_str`), e.g. `Holding`.
    pub state: String,
    /// Time since the daemon started, s.
    pub t_s: f64,
    /// Each follower.
    pub arms: ArmsStatus,
    /// The control loop.
    #[serde(rename = "loop")]
    pub control_loop: LoopStatus,
    /// The policy's chunks.
    pub chunk: ChunkStatus,
    /// The active protective stop, if any.
    pub protective_stop: Option<ProtectiveStopStatus>,
    /// An e-stop reset waits for `confirm`.
    pub awaiting_reset_confirmation: bool,
    /// The speed override in force, 0.1–1.0.
    pub speed_scale: f64,
    /// How the process will end, once the supervisor has decided.
    pub exit: Option<ExitStatus>,
    /// Teleop (`hvla teleop` only): each arm's state and its leader.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub teleop: Option<TeleopStatus>,
}

/// Both arms' teleop.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TeleopStatus {
    pub left: TeleopArmStatus,
    pub right: TeleopArmStatus,
    /// The leaders are driving themselves home (0x191).
    pub leaders_homing: bool,
}

/// One arm's teleop.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct TeleopArmStatus {
    /// `idle`, `waiting`, `aligning`, `engaged` or `disengaged`.
    pub state: String,
    /// Why it disengaged (`leader_stale`, `leader_jump`, `operator`).
    pub reason: Option<String>,
    /// Age of the leader's newest state, ms (`null`: none yet).
    pub leader_age_ms: Option<f64>,
    /// |q_leader − q_cmd|∞, rad (what `align` would close).
    pub offset_rad: Option<f64>,
}

/// Both followers.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ArmsStatus {
    /// The left follower.
    pub left: ArmStatus,
    /// The right follower.
    pub right: ArmStatus,
}

/// One follower.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ArmStatus {
    /// |q_cmd − q_meas| over the six joints, the largest, rad.
    pub tracking_error_rad: f64,
    /// Measured joint angles, rad.
    pub q_rad: [f64; 6],
    /// Age of the assembled joint feedback, ms (`null`: none received yet).
    pub feedback_age_ms: Option<f64>,
}

impl ArmStatus {
    /// From the tick's commanded and measured joints: the tracking error is their largest difference (a NaN in
    /// either makes it NaN, written as `null`, rather than hiding the joint).
    pub fn from_joints(q_cmd_rad: &[f64; 6], q_meas_rad: &[f64; 6], feedback_age_ms: Option<f64>) -> Self {
        let tracking_error_rad = q_cmd_rad
            .iter()
            .zip(q_meas_rad)
            .map(|(c, m)| (c - m).abs())
            .fold(0.0_f64, |worst, e| if e.is_nan() || worst.is_nan() { f64::NAN } else { f64::max(worst, e) });
        ArmStatus { tracking_error_rad, q_rad: *q_meas_rad, feedback_age_ms }
    }
}

/// The control loop's health.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LoopStatus {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks that ended past their deadline.
    pub deadline_misses: u64,
    /// 99th percentile of the tick's compute time, µs (`null`: no ticks yet).
    pub tick_p99_us: Option<f64>,
}

/// The policy's chunks as the control loop sees them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ChunkStatus {
    /// Time since the active chunk's observation, ms (`null`: no chunk yet).
    pub age_ms: Option<f64>,
    /// Chunks handed to the executor.
    pub received: u64,
    /// Chunks the executor rejected.
    pub rejected: u64,
}

/// An active protective stop.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ProtectiveStopStatus {
    /// Its SPEC §9 reason, e.g. `feedback_stale`.
    pub reason: String,
    /// The arm that caused it (`left`, `right`; `null` for pair-wide causes).
    pub arm: Option<String>,
    /// Latched (ends in Holding, needs `start`) or transient (resumes by itself).
    pub latched: bool,
}

impl From<&ProtectiveStop> for ProtectiveStopStatus {
    fn from(stop: &ProtectiveStop) -> Self {
        ProtectiveStopStatus {
            reason: stop.reason.as_str().to_owned(),
            arm: stop.arm.report_value().map(str::to_owned),
            latched: stop.latched,
        }
    }
}

/// How the process will end.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ExitStatus {
    /// 0: parked and disabled; 3: the arms are still powered.
    pub code: u8,
    /// What it means for the operator.
    pub detail: String,
}

impl From<Exit> for ExitStatus {
    fn from(exit: Exit) -> Self {
        ExitStatus { code: exit.code, detail: exit.to_string() }
    }
}

/// Tuning of the server; [`Default`] is what `hvla run` uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ServerOptions {
    /// How long a connection waits for the main thread's answer before it says the daemon did not answer.
    pub answer_timeout: Duration,
    /// A connection with no complete request for this long is closed.
    pub idle_timeout: Duration,
    /// Connections served at once; one more is told so and closed.
    pub max_connections: usize,
    /// The longest request line, bytes without the newline.
    pub max_line_bytes: usize,
    /// Test hook: a connection that reads exactly this line panics (exercises the `catch_unwind` path). `None` in
    /// the product.
    pub panic_on_line: Option<&'static str>,
}

impl Default for ServerOptions {
    fn default() -> Self {
        ServerOptions {
            answer_timeout: Duration::from_millis(500),
            idle_timeout: Duration::from_secs(30),
            max_connections: 32,
            max_line_bytes: MAX_LINE_BYTES,
            panic_on_line: None,
        }
    }
}

/// Why the operator API could not be set up.
#[derive(Debug)]
pub enum OperatorError {
    /// `$XDG_RUNTIME_DIR` is unset or empty.
    NoRuntimeDir,
    /// `$XDG_RUNTIME_DIR` is not an absolute path.
    RuntimeDirNotAbsolute(PathBuf),
    /// The socket's directory does not exist (or is no directory).
    NoDirectory(PathBuf),
    /// The path has no file name (e.g. ends in `..`).
    NoFileName(PathBuf),
    /// Unix socket paths are limited to 107 bytes.
    PathTooLong { path: PathBuf, bytes: usize },
    /// Something that is not a socket is at the path; it is left alone.
    NotASocket(PathBuf),
    /// A live listener answers on the path.
    AlreadyRunning(PathBuf),
    /// A system call failed.
    Io { what: String, path: PathBuf, source: io::Error },
}

impl fmt::Display for OperatorError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            OperatorError::NoRuntimeDir => write!(
                f,
                "XDG_RUNTIME_DIR is not set, so the operator socket has no default path; set it (the login session \
                 normally does: export XDG_RUNTIME_DIR=/run/user/$(id -u)) or pass --socket PATH"
            ),
            OperatorError::RuntimeDirNotAbsolute(dir) => write!(
                f,
                "XDG_RUNTIME_DIR={} is not an absolute path; set it to one (e.g. /run/user/$(id -u)) or pass \
                 --socket PATH",
                dir.display()
            ),
            OperatorError::NoDirectory(dir) => write!(
                f,
                "the operator socket's directory {} does not exist; create it or choose another --socket PATH",
                dir.display()
            ),
            OperatorError::NoFileName(path) => {
                write!(
                    f,
                    "the operator socket path {} names no file; give a path such as /run/user/1000/hvla.sock",
                    path.display()
                )
            }
            OperatorError::PathTooLong { path, bytes } => write!(
                f,
                "the operator socket path {} is {bytes} bytes, longer than a Unix socket allows ({}); choose a \
                 shorter --socket PATH",
                path.display(),
                server::SUN_PATH_MAX - 1
            ),
            OperatorError::NotASocket(path) => write!(
                f,
                "{} exists and is not a socket; it was left alone: remove it yourself or choose another --socket PATH",
                path.display()
            ),
            OperatorError::AlreadyRunning(path) => write!(
                f,
                "another hvla is running (it answers on {}); stop it first (`hvla ctl --socket {} park`) or choose \
                 another --socket PATH",
                path.display(),
                path.display()
            ),
            OperatorError::Io { what, path, source } => write!(f, "{what} {}: {source}", path.display()),
        }
    }
}

impl std::error::Error for OperatorError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            OperatorError::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

/// `$XDG_RUNTIME_DIR/hvla.sock`; a clear error when the variable is unset, empty or relative.
pub fn default_socket_path() -> Result<PathBuf, OperatorError> {
    socket_path_from(std::env::var_os("XDG_RUNTIME_DIR").as_deref())
}

/// The default socket path for a given `$XDG_RUNTIME_DIR` value (the testable half of [`default_socket_path`]).
pub fn socket_path_from(xdg_runtime_dir: Option<&OsStr>) -> Result<PathBuf, OperatorError> {
    let dir = match xdg_runtime_dir {
        Some(dir) if !dir.is_empty() => Path::new(dir),
        _ => return Err(OperatorError::NoRuntimeDir),
    };
    if !dir.is_absolute() {
        return Err(OperatorError::RuntimeDirNotAbsolute(dir.to_path_buf()));
    }
    Ok(dir.join(SOCKET_FILE_NAME))
}
