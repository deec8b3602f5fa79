//! `hvla can dump BUS`: a live bus, decoded, for people debugging it.
//!
//! stdout: one JSON line per received frame, the object `hvla can decode` prints with `t_s` first
//! (the receive time on hvla's clock: CLOCK_MONOTONIC seconds of this host, stamped by the bus
//! backend, never the sender's clock). A frame that does not decode gives
//! `{"t_s", "id", "error", "data_hex"}`. stderr: per-ID rates and the bus counters every
//! `--report-every-s` (1 s), and every bus state change with its reason. Ends after `--count`
//! frames, after `--duration-s`, on Ctrl-C or SIGTERM (exit 0), or when a socketcand connection
//! is lost (exit 1, it does not come back by itself). stdout is flushed whenever no frame is
//! waiting, so a pipe into `jq` sees frames at once.

use std::collections::BTreeMap;
use std::io::Write;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use hvla_drivers::bus::{BusCountersSnapshot, BusState, BusUrl, TimedFrame, open_with_link};
use hvla_drivers::protocol::{FirmwareProfile, Message, hex_upper};
use hvla_drivers::time::{Clock, MonotonicClock};
use serde_json::{Map, Value};

use crate::can_tool;
use crate::cli::ProtocolArgs;

/// Longest wait for a frame before looking at the stop conditions again.
const MAX_WAIT: Duration = Duration::from_millis(100);

#[derive(Debug, Args)]
pub struct DumpArgs {
    #[command(flatten)]
    pub protocol: ProtocolArgs,
    /// The bus: `socketcan:can_left` or `socketcand://127.0.0.1:29536/can_left`.
    #[arg(value_name = "BUS")]
    pub bus: BusUrl,
    /// Stop after this many frames.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_name = "S", value_parser = positive_seconds)]
    pub duration_s: Option<f64>,
    /// Seconds between the rate and counter lines on stderr.
    #[arg(long, value_name = "S", default_value_t = 1.0, value_parser = positive_seconds)]
    pub report_every_s: f64,
}

fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 => Ok(s),
        _ => Err(format!("`{text}` is not a positive number of seconds")),
    }
}

/// One stdout line for a received frame.
pub fn frame_line(frame: &TimedFrame, profile: &FirmwareProfile) -> String {
    let mut object = Map::new();
    // Microseconds are what a CAN frame time means here (a frame lasts ~100 µs at 1 Mbit/s).
    let t_s = (frame.rx_time.as_secs_f64() * 1e6).round() / 1e6;
    object.insert("t_s".into(), serde_json::Number::from_f64(t_s).map_or(Value::Null, Value::Number));
    match Message::decode_frame(&frame.frame, profile) {
        Ok(message) => object.extend(can_tool::to_json(&message, profile)),
        Err(e) => {
            let mut buf = [0u8; 16];
            object.insert("id".into(), Value::String(format!("0x{:03X}", frame.frame.id())));
            object.insert("error".into(), Value::String(e.to_string()));
            object.insert("data_hex".into(), Value::String(hex_upper(frame.frame.data(), &mut buf).into()));
        }
    }
    Value::Object(object).to_string()
}

/// Frames per ID since the last report.
#[derive(Debug, Default)]
struct Rates {
    per_id: BTreeMap<u16, u64>,
}

impl Rates {
    fn line(&mut self, elapsed_s: f64) -> String {
        let mut line = String::from("rates_hz");
        if self.per_id.is_empty() {
            line.push_str(" (no frames)");
        }
        for (id, n) in &self.per_id {
            line.push_str(&format!(" 0x{id:03X}={:.1}", *n as f64 / elapsed_s));
        }
        self.per_id.clear();
        line
    }
}

fn counters_line(c: &BusCountersSnapshot) -> String {
    format!(
        "counters rx_frames={} rx_ring_dropped={} rx_malformed={} error_frames={} tx_frames={} tx_dropped={}",
        c.rx_frames, c.rx_ring_dropped, c.rx_malformed, c.error_frames, c.tx_frames, c.tx_dropped
    )
}

/// Why the dump ended.
enum End {
    Done,
    BusLost,
    Stdout(std::io::Error),
}

/// Runs `hvla can dump`.
pub fn run(args: &DumpArgs) -> ExitCode {
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // `ctrlc` (Detegr/rust-ctrlc): small, maintained, the usual choice; with its `termination`
        // feature SIGTERM ends the dump as cleanly as Ctrl-C. The handler only sets a flag.
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::Release)) {
            eprintln!("hvla can dump: Ctrl-C will not end the dump cleanly ({e})");
        }
    }
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
    let opened = match open_with_link(&args.bus, clock, None) {
        Ok(opened) => opened,
        Err(e) => {
            eprintln!("hvla can dump: {e}");
            return ExitCode::from(1);
        }
    };
    let mut bus = opened.bus;
    let link = opened.link;
    let profile = args.protocol.profile();
    let url = args.bus.to_string();
    // A socketcand connection that is down stays down; a SocketCAN interface may come back up.
    let down_is_final = matches!(args.bus, BusUrl::Socketcand { .. });

    let started = Instant::now();
    let deadline = args.duration_s.map(|s| started + Duration::from_secs_f64(s));
    let report_every = Duration::from_secs_f64(args.report_every_s);
    let mut next_report = started + report_every;
    let mut last_report = started;
    let mut rates = Rates::default();
    let mut state = bus.state();
    eprintln!("bus {url} state {}", state.name());

    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut printed = 0u64;
    let end = loop {
        if stop.load(Ordering::Acquire) || args.count.is_some_and(|n| printed >= n) {
            break End::Done;
        }
        let now = Instant::now();
        if deadline.is_some_and(|d| now >= d) {
            break End::Done;
        }
        if now >= next_report {
            let elapsed_s = now.duration_since(last_report).as_secs_f64();
            eprintln!("{}", rates.line(elapsed_s));
            eprintln!("{}", counters_line(&bus.counters()));
            last_report = now;
            next_report = now + report_every;
        }
        let frame = match bus.try_recv() {
            Some(f) => Some(f),
            None => {
                if let Err(e) = out.flush() {
                    break End::Stdout(e);
                }
                let mut wait = MAX_WAIT.min(next_report.saturating_duration_since(now));
                if let Some(d) = deadline {
                    wait = wait.min(d.saturating_duration_since(now));
                }
                bus.recv_timeout(wait)
            }
        };
        if let Some(f) = frame {
            *rates.per_id.entry(f.frame.id()).or_default() += 1;
            printed += 1;
            if let Err(e) = writeln!(out, "{}", frame_line(&f, &profile)) {
                break End::Stdout(e);
            }
            continue;
        }
        let now_state = bus.state();
        if now_state != state {
            let reason = match (&link, now_state) {
                (Some(link), s) if s != BusState::ErrorActive => {
                    link.last_error().map(|r| format!(" ({r})")).unwrap_or_default()
                }
                _ => String::new(),
            };
            eprintln!("bus_state {} -> {}{reason}", state.name(), now_state.name());
            state = now_state;
        }
        if state == BusState::Down && down_is_final {
            break End::BusLost;
        }
    };
    let flushed = out.flush();
    eprintln!("{}", counters_line(&bus.counters()));
    match (end, flushed) {
        (End::Stdout(e), _) | (_, Err(e)) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        (End::Stdout(e), _) | (_, Err(e)) => {
            eprintln!("hvla can dump: writing to stdout failed: {e}");
            ExitCode::from(2)
        }
        (End::BusLost, Ok(())) => {
            eprintln!("hvla can dump: {url} is down after {printed} frames");
            ExitCode::from(1)
        }
        (End::Done, Ok(())) => ExitCode::SUCCESS,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use hvla_drivers::protocol::Frame;
    use hvla_drivers::time::MonoTime;

    #[test]
    fn a_frame_line_is_the_decode_object_with_t_s_first() {
        let profile = FirmwareProfile::SDK_DEFAULT;
        let frame = Frame::from_payload(0x2A5, [0x00, 0x01, 0x5F, 0x90, 0xFF, 0xFF, 0xFF, 0xFF]);
        let line = frame_line(&TimedFrame { frame, rx_time: MonoTime::from_nanos(12_345_678_901) }, &profile);
        let decoded = can_tool::decode_line("2A5#00015F90FFFFFFFF", &profile).unwrap();
        assert_eq!(line, format!("{{\"t_s\":12.345679,{}", &decoded[1..]));
    }

    #[test]
    fn an_undecodable_frame_says_why() {
        let frame = Frame::new(0x2A5, &[1, 2]).unwrap();
        let line = frame_line(&TimedFrame { frame, rx_time: MonoTime::ZERO }, &FirmwareProfile::SDK_DEFAULT);
        let v: Value = serde_json::from_str(&line).unwrap();
        assert_eq!(v["id"], "0x2A5");
        assert_eq!(v["data_hex"], "0102");
        assert!(v["error"].as_str().unwrap().contains("8 data bytes"), "{line}");
    }

    #[test]
    fn rates_are_per_id_and_sorted() {
        let mut r = Rates::default();
        r.per_id.insert(0x2A5, 100);
        r.per_id.insert(0x2A1, 200);
        assert_eq!(r.line(1.0), "rates_hz 0x2A1=200.0 0x2A5=100.0");
        assert_eq!(r.line(1.0), "rates_hz (no frames)");
        assert_eq!(r.line(0.5).len(), "rates_hz (no frames)".len());
    }
}
