//! Logs: `tracing` events from the daemon's non-real-time threads to stderr, as terminal lines or as JSON lines.
//!
//! The 200 Hz control thread never logs (ARCHITECTURE.md's invariants): what it has to say travels in its
//! [`crate::control::TickRecord`]s, and the main thread turns those into events (a state transition, a refused
//! command). Everything else — start-up, warnings, the status line, the runner's failures — is an event here, with
//! the human sentence as its message and the facts as fields:
//!
//! - `HVLA_LOG_FORMAT=text` (default): `hvla run: message`, `hvla run: warning: message` — the terminal an operator
//!   watches. Fields are not repeated (the message says the same in words).
//! - `HVLA_LOG_FORMAT=json`: one JSON object per line with `timestamp`, `level`, `target`, `message` and every field
//!   (`from`, `to`, `arm`, `reason`, `t_s`, …), for journald, a log shipper, or a test that reads them.
//! - `HVLA_LOG` picks what is shown, `tracing_subscriber`'s target syntax: `info` (default), `warn`,
//!   `hvla_daemon=debug,info`. A value it cannot parse is reported and the default used: a typo must not
//!   silence the warnings.
//!
//! Writing to stderr is synchronous on the thread that logs; that is the main, telemetry, runner or camera
//! thread, which may wait on a slow terminal, never the control thread.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt;

/// The environment variable that picks the filter.
pub const FILTER_VAR: &str = "HVLA_LOG";
/// The environment variable that picks `text` or `json`.
pub const FORMAT_VAR: &str = "HVLA_LOG_FORMAT";

/// Whether the installed subscriber writes JSON (then reports go through it too, so stderr stays one format).
static JSON: AtomicBool = AtomicBool::new(false);

/// How log lines look.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogFormat {
    /// `hvla <command>: [warning: ]message`.
    Text,
    /// One JSON object per event.
    Json,
}

impl LogFormat {
    /// `text` or `json` (case-insensitive); anything else is `None`.
    pub fn parse(value: &str) -> Option<LogFormat> {
        match value.trim().to_ascii_lowercase().as_str() {
            "text" | "" => Some(LogFormat::Text),
            "json" => Some(LogFormat::Json),
            _ => None,
        }
    }
}

/// Installs the process's subscriber for `hvla <command>` from `HVLA_LOG` and `HVLA_LOG_FORMAT`. Once per process:
/// a second call (tests run several commands in one process) keeps the first subscriber.
pub fn init(command: &'static str) {
    let mut problems = Vec::new();
    let format = match std::env::var(FORMAT_VAR) {
        Ok(v) => LogFormat::parse(&v).unwrap_or_else(|| {
            problems.push(format!("{FORMAT_VAR}={v:?} is not allowed: expected text or json; using text"));
            LogFormat::Text
        }),
        Err(_) => LogFormat::Text,
    };
    let filter = match std::env::var(FILTER_VAR) {
        Ok(v) => v.parse::<Targets>().unwrap_or_else(|e| {
            problems.push(format!(
                "{FILTER_VAR}={v:?} is not allowed: expected a level or target=level list (e.g. `info` or \
                 `hvla_daemon=debug,info`): {e}; using info"
            ));
            default_filter()
        }),
        Err(_) => default_filter(),
    };
    let installed = match format {
        LogFormat::Text => tracing_subscriber::registry()
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(false)
                    .event_format(TextFormat { command }),
            )
            .with(filter)
            .try_init(),
        LogFormat::Json => tracing_subscriber::registry()
            .with(
                tracing_subscriber::fmt::layer()
                    .with_writer(std::io::stderr)
                    .with_ansi(false)
                    .json()
                    .flatten_event(true)
                    .with_current_span(false)
                    .with_span_list(false),
            )
            .with(filter)
            .try_init(),
    };
    if installed.is_ok() {
        JSON.store(format == LogFormat::Json, Ordering::Release);
        for p in problems {
            tracing::warn!("{p}");
        }
    }
}

/// One line of a multi-line report (the pre-flight list, the closing summary): as it is on a terminal, or as an
/// info event with target `hvla::report` when the logs are JSON, so a log shipper never sees a line it cannot parse.
pub fn report(line: &str) {
    if JSON.load(Ordering::Acquire) {
        tracing::info!(target: "hvla::report", "{line}");
    } else {
        eprintln!("{line}");
    }
}

fn default_filter() -> Targets {
    Targets::new().with_default(Level::INFO)
}

/// The terminal format: the command, a level word for anything but info, the message.
struct TextFormat {
    command: &'static str,
}

impl<S, N> FormatEvent<S, N> for TextFormat
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(&self, _ctx: &FmtContext<'_, S, N>, mut writer: Writer<'_>, event: &Event<'_>) -> fmt::Result {
        write!(writer, "hvla {}: ", self.command)?;
        match *event.metadata().level() {
            Level::ERROR => writer.write_str("error: ")?,
            Level::WARN => writer.write_str("warning: ")?,
            Level::INFO => {}
            Level::DEBUG | Level::TRACE => writer.write_str("debug: ")?,
        }
        let mut message = MessageOnly { writer: &mut writer, result: Ok(()) };
        event.record(&mut message);
        message.result?;
        writeln!(writer)
    }
}

/// Writes the `message` field and nothing else.
struct MessageOnly<'w, 'a> {
    writer: &'w mut Writer<'a>,
    result: fmt::Result,
}

impl tracing::field::Visit for MessageOnly<'_, '_> {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn fmt::Debug) {
        if field.name() == "message" && self.result.is_ok() {
            // `format_args!` messages arrive as `fmt::Arguments`, whose Debug is its Display.
            self.result = write!(self.writer, "{value:?}");
        }
    }

    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        if field.name() == "message" && self.result.is_ok() {
            self.result = self.writer.write_str(value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn formats_parse_and_refuse_the_rest() {
        assert_eq!(LogFormat::parse("json"), Some(LogFormat::Json));
        assert_eq!(LogFormat::parse(" TEXT "), Some(LogFormat::Text));
        assert_eq!(LogFormat::parse(""), Some(LogFormat::Text));
        assert_eq!(LogFormat::parse("yaml"), None);
    }

    #[test]
    fn the_text_format_is_command_level_message() {
        use std::sync::{Arc, Mutex};
        #[derive(Clone, Default)]
        struct Buf(Arc<Mutex<Vec<u8>>>);
        impl std::io::Write for Buf {
            fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
                self.0.lock().unwrap().extend_from_slice(b);
                Ok(b.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let buf = Buf::default();
        let sink = buf.clone();
        let subscriber = tracing_subscriber::registry().with(
            tracing_subscriber::fmt::layer()
                .with_writer(move || sink.clone())
                .with_ansi(false)
                .event_format(TextFormat { command: "run" }),
        );
        tracing::subscriber::with_default(subscriber, || {
            tracing::info!(from = "Disabled", to = "Enabling", "Disabled → Enabling (none, operator_start)");
            tracing::warn!(port = 9464, "metrics endpoint off");
            tracing::error!("could not start");
        });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        assert_eq!(
            text,
            "hvla run: Disabled → Enabling (none, operator_start)\nhvla run: warning: metrics endpoint off\n\
             hvla run: error: could not start\n"
        );
    }
}
