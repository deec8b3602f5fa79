//! `hvla ctl`: the operator API's client — sends one request to a running `hvla run` and prints its reply.
//!
//! Exit 0: the request was answered ok (status printed as pretty JSON on stdout, a command's detail on stdout).
//! Exit 1: it was refused or failed (the reason on stderr). Exit 2: no daemon could be reached (the message says
//! which path was tried). Usage errors are clap's (also exit 2, with the usage on stderr).

use std::io::{self, BufRead, BufReader, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Subcommand};
use hvla_safety::supervisor::OperatorCommand;
use serde_json::Value;

use crate::operator::{self, MAX_LINE_BYTES, OperatorRequest, ServerOptions};
use crate::teleop::TeleopCommand;

/// `hvla ctl`.
#[derive(Debug, Args)]
pub struct CtlArgs {
    /// The operator socket. Default: $XDG_RUNTIME_DIR/hvla.sock, where `hvla run` listens.
    #[arg(long, value_name = "PATH", global = true)]
    pub socket: Option<PathBuf>,
    #[command(subcommand)]
    pub action: CtlAction,
}

/// What to ask the daemon.
#[derive(Clone, Debug, PartialEq, Subcommand)]
pub enum CtlAction {
    /// Print the daemon's state as JSON: supervisor state, per-arm tracking error, joints and feedback age, loop
    /// timing, chunks, any protective stop, the speed override and the decided exit.
    Status,
    /// Enable the arms (from Disabled) or run the policy (from Holding).
    Start,
    /// Protective stop to Holding.
    Stop,
    /// Firmware e-stop of both arms (they lose power: support them).
    Estop,
    /// Leave Faulted, or ask to leave EmergencyStopped (then `confirm`).
    Reset,
    /// Confirm an e-stop reset: the arms lose power and drop before re-enabling.
    Confirm,
    /// Shut down: park, disable, and let `hvla run` exit.
    Park,
    /// Set the speed override (the policy's chunk clock rate), 0.1–1.0.
    Speed {
        /// 0.1 to 1.0 (1.0 = full speed). The daemon checks the range (a negative value is sent, and refused).
        #[arg(allow_negative_numbers = true)]
        scale: f64,
    },
    /// Teleop: move the follower to its leader at ≤ 0.3 rad/s, then engage.
    Align {
        /// `left` or `right`; both when absent.
        arm: Option<CtlArm>,
    },
    /// Teleop: arm a disengaged follower again (it engages once within the tolerance of its leader).
    Engage { arm: Option<CtlArm> },
    /// Teleop: let go of the follower: it stops and holds.
    Disengage { arm: Option<CtlArm> },
    /// Teleop: send the leaders home (0x191); they return to drag once there.
    HomeLeaders,
    /// Recording (`--record DIR`): start [TASK], save, discard, rerecord, next TASK.
    Record {
        /// start, save, discard, rerecord or next.
        action: String,
        /// The task text (start: optional, next: required).
        task: Vec<String>,
    },
}

/// An arm named on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CtlArm {
    Left,
    Right,
}

fn arm_index(arm: Option<CtlArm>) -> Option<usize> {
    arm.map(|a| if a == CtlArm::Left { 0 } else { 1 })
}

impl CtlAction {
    /// The protocol request this action sends.
    pub fn request(self) -> OperatorRequest {
        match self {
            CtlAction::Status => OperatorRequest::Status,
            CtlAction::Start => OperatorRequest::Command(OperatorCommand::Start),
            CtlAction::Stop => OperatorRequest::Command(OperatorCommand::Stop),
            CtlAction::Estop => OperatorRequest::Command(OperatorCommand::Estop),
            CtlAction::Reset => OperatorRequest::Command(OperatorCommand::Reset),
            CtlAction::Confirm => OperatorRequest::Command(OperatorCommand::Confirm),
            CtlAction::Park => OperatorRequest::Command(OperatorCommand::Park),
            CtlAction::Speed { scale } => OperatorRequest::Speed(scale),
            CtlAction::Align { arm } => OperatorRequest::Teleop(TeleopCommand::Align, arm_index(arm)),
            CtlAction::Engage { arm } => OperatorRequest::Teleop(TeleopCommand::Engage, arm_index(arm)),
            CtlAction::Disengage { arm } => OperatorRequest::Teleop(TeleopCommand::Disengage, arm_index(arm)),
            CtlAction::HomeLeaders => OperatorRequest::HomeLeaders,
            CtlAction::Record { action, task } => {
                let line = if task.is_empty() { action } else { format!("{action} {}", task.join(" ")) };
                // `run` refuses a line that does not parse before anything is sent.
                OperatorRequest::Record(
                    crate::recording::EpisodeCommand::parse(&line).unwrap_or(crate::recording::EpisodeCommand::Save),
                )
            }
        }
    }
}

/// A reply line as a client reads it. The status stays a JSON value, so fields a newer daemon adds are kept.
#[derive(Clone, Debug, PartialEq)]
pub enum WireReply {
    /// `{"ok":true,"status":{...}}`.
    Status(Value),
    /// `{"ok":true,"detail":"..."}`.
    Accepted(String),
    /// `{"ok":false,"error":"..."}`.
    Refused(String),
}

impl WireReply {
    /// Parses one reply line; the error names what was wrong with it.
    pub fn parse_line(line: &str) -> Result<WireReply, String> {
        let value: Value = serde_json::from_str(line).map_err(|e| format!("the reply is not JSON ({e}): {line}"))?;
        let text = |key: &str| value.get(key).and_then(Value::as_str).map(str::to_owned);
        match value.get("ok").and_then(Value::as_bool) {
            Some(true) => match (value.get("status"), text("detail")) {
                (Some(status), _) => Ok(WireReply::Status(status.clone())),
                (None, Some(detail)) => Ok(WireReply::Accepted(detail)),
                (None, None) => Err(format!("the reply has neither \"status\" nor \"detail\": {line}")),
            },
            Some(false) => {
                Ok(WireReply::Refused(text("error").unwrap_or_else(|| format!("refused without a reason: {line}"))))
            }
            None => Err(format!("the reply has no boolean \"ok\": {line}")),
        }
    }
}

/// Why a request got no reply.
#[derive(Debug)]
pub enum CtlError {
    /// No socket path: `$XDG_RUNTIME_DIR` unusable and no `--socket`.
    NoPath(operator::OperatorError),
    /// Nothing listens at the path (exit 2).
    Connect { path: PathBuf, source: io::Error },
    /// Connected, but the exchange failed (exit 1).
    Exchange { path: PathBuf, what: String },
}

impl std::fmt::Display for CtlError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CtlError::NoPath(e) => write!(f, "{e}"),
            CtlError::Connect { path, source } => write!(
                f,
                "cannot connect to the operator socket {}: {source}; is `hvla run` running? (it listens on \
                 $XDG_RUNTIME_DIR/hvla.sock; pass --socket PATH for another)",
                path.display()
            ),
            CtlError::Exchange { path, what } => write!(f, "{what} (socket {})", path.display()),
        }
    }
}

impl std::error::Error for CtlError {}

impl CtlError {
    /// The process exit code: 2 when no daemon could be reached, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            CtlError::NoPath(_) | CtlError::Connect { .. } => 2,
            CtlError::Exchange { .. } => 1,
        }
    }
}

/// How long the client waits for a reply: the server's own answer wait (doubled once the main thread has
/// claimed the request) plus a margin, so the server's timeout message arrives before ours.
fn reply_timeout() -> Duration {
    ServerOptions::default().answer_timeout * 2 + Duration::from_secs(2)
}

/// Sends one request to the server at `path` and reads its one reply line.
pub fn send_request(path: &Path, request: &OperatorRequest, timeout: Duration) -> Result<WireReply, CtlError> {
    let mut stream =
        UnixStream::connect(path).map_err(|source| CtlError::Connect { path: path.to_path_buf(), source })?;
    let exchange = |what: String| CtlError::Exchange { path: path.to_path_buf(), what };
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|()| stream.set_write_timeout(Some(timeout)))
        .map_err(|e| exchange(format!("cannot configure the connection: {e}")))?;
    let mut line = request.to_line();
    line.push('\n');
    stream.write_all(line.as_bytes()).map_err(|e| exchange(format!("cannot send the request: {e}")))?;
    // The status reply is a few hundred bytes; the cap only guards against a peer that is no hvla.
    let cap = (64 * MAX_LINE_BYTES) as u64;
    let mut reader = BufReader::new(io::Read::take(stream, cap));
    let mut reply = String::new();
    match reader.read_line(&mut reply) {
        Ok(0) => Err(exchange("the daemon closed the connection without answering; see its log".to_owned())),
        Ok(_) if !reply.ends_with('\n') => Err(exchange("the daemon's reply was cut off; see its log".to_owned())),
        Ok(_) => WireReply::parse_line(reply.trim_end()).map_err(exchange),
        Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => Err(exchange(format!(
            "no reply within {:.1} s; the daemon may be stuck: see its log",
            timeout.as_secs_f64()
        ))),
        Err(e) => Err(exchange(format!("cannot read the reply: {e}"))),
    }
}

/// Runs `hvla ctl`.
pub fn run(args: &CtlArgs) -> ExitCode {
    if let CtlAction::Record { action, task } = &args.action {
        let line = if task.is_empty() { action.clone() } else { format!("{action} {}", task.join(" ")) };
        if let Err(e) = crate::recording::EpisodeCommand::parse(&line) {
            eprintln!("hvla ctl: record {e}");
            return ExitCode::from(1);
        }
    }
    let path = match &args.socket {
        Some(path) => Ok(path.clone()),
        None => operator::default_socket_path().map_err(CtlError::NoPath),
    };
    let result = path.and_then(|path| send_request(&path, &args.action.clone().request(), reply_timeout()));
    match result {
        Ok(WireReply::Status(status)) => {
            let text = serde_json::to_string_pretty(&status).unwrap_or_else(|_| status.to_string());
            println!("{text}");
            ExitCode::SUCCESS
        }
        Ok(WireReply::Accepted(detail)) => {
            println!("{detail}");
            ExitCode::SUCCESS
        }
        Ok(WireReply::Refused(error)) => {
            eprintln!("hvla ctl: {error}");
            ExitCode::from(1)
        }
        Err(e) => {
            eprintln!("hvla ctl: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}
