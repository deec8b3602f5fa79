//! The flight recorder: a ring of the last ticks, written as one JSON-lines file on a fault (format in the
//! [parent module](super)'s documentation).
//!
//! A recording must survive the crash that often follows the fault it documents: it is written to a temporary
//! name in the same directory, fsynced, renamed into place and the directory fsynced, so a reader sees either no
//! file or the whole file.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

use hvla_drivers::time::MonoTime;
use hvla_safety::supervisor::Motion;
use serde::{Deserialize, Serialize};

use crate::control::{JOINTS, TickRecord};

/// The `format` value of a recording's header line.
pub const FLIGHT_RECORDER_FORMAT: &str = "hvla-flight-recorder";

/// The `version` of the format this code writes; bumped when a key changes meaning or disappears (new keys may be
/// added without a bump).
pub const FLIGHT_RECORDER_VERSION: u32 = 1;

/// The first line of a recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightRecorderHeader {
    /// Always [`FLIGHT_RECORDER_FORMAT`].
    pub format: String,
    /// [`FLIGHT_RECORDER_VERSION`] when written by this code.
    pub version: u32,
    /// Why it was written: the fault's SPEC reason (`tracking_error`, `thread_panic`, …) or the caller's word.
    pub reason: String,
    /// When the fault happened on the daemon's clock (`MonoTime`), s.
    pub t_fault_s: f64,
    /// Tick lines that follow.
    pub ticks: usize,
    /// The recorder's capacity, ticks (flight_recorder_s × tick_hz).
    pub capacity_ticks: usize,
    /// The first and last tick's `t_s`; `null` when there are no ticks.
    pub t_first_s: Option<f64>,
    pub t_last_s: Option<f64>,
    /// Tick records the control thread could not hand to telemetry so far (its ring was full): a non-zero value
    /// means the window may have gaps.
    pub records_dropped: u64,
    /// Wall-clock time of the write, s since the Unix epoch (for people; `t_*_s` are on the daemon's clock).
    pub written_unix_s: f64,
}

/// A state change as a recording writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TransitionLine {
    /// When, s (daemon clock).
    pub t_s: f64,
    /// The states, SPEC spelling (`Running`, `Faulted`, …).
    pub from: String,
    pub to: String,
    /// `left`, `right`, `left_leader`, `right_leader` or `none`.
    pub arm: String,
    /// SPEC §9 reason.
    pub reason: String,
    /// SPEC §9 action, `null` for operator commands and progress.
    pub action: Option<String>,
}

/// One tick of a recording. Joint arrays are 12 long: the left arm's six joints, then the right's (firmware
/// coordinates); a non-finite number is written as `null`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlightRecorderTick {
    /// The tick's time on the daemon's clock, s.
    pub t_s: f64,
    /// The pair's state after the supervisor's step.
    pub state: String,
    /// What was sent: `nothing`, `enable`, `enable_after_reset`, `hold`, `track`, `stop`, `park`, `disable`.
    pub motion: String,
    /// The executor's reference (Ruckig's target), rad.
    pub reference_rad: [Option<f64>; JOINTS],
    /// Ruckig's output q_r, rad.
    pub q_ref_rad: [Option<f64>; JOINTS],
    /// The command sent (unquantized), rad, and its velocity, rad/s.
    pub q_cmd_rad: [Option<f64>; JOINTS],
    pub qd_cmd_rad_s: [Option<f64>; JOINTS],
    /// Measured joints (the last command when there is no feedback), rad.
    pub q_meas_rad: [Option<f64>; JOINTS],
    /// The commanded gripper strokes, left and right, m.
    pub gripper_stroke_cmd_m: [Option<f64>; 2],
    /// The chunk clock's rate σ ∈ [0, 1].
    pub sigma: Option<f64>,
    /// The projection changed the command this tick.
    pub projected: bool,
    /// The projection QP failed this tick.
    pub projection_failed: bool,
    /// Command sanity rejected the command, left and right.
    pub sanity_rejected: [bool; 2],
    /// The acceleration / jerk rows needed slack.
    pub accel_relaxed: bool,
    pub jerk_relaxed: bool,
    /// More collision candidates than dense rows.
    pub collision_rows_overflow: bool,
    /// The executor had no reference while running.
    pub starved: bool,
    /// The projection's first active row, in words (`joint limit (upper) of left J2`, …); `null` when not projected.
    pub first_active_row: Option<String>,
    /// The hand-off sequence number of the chunk switched to this tick.
    pub switched_to_chunk: Option<u64>,
    /// A chunk accepted this tick.
    pub chunk_accepted: bool,
    /// A chunk rejected this tick, by reason (`stale_chunk`, …).
    pub chunk_rejection: Option<String>,
    /// The supervisor's state change this tick.
    pub transition: Option<TransitionLine>,
    /// The supervisor asked for a recording this tick.
    pub write_flight_recorder: bool,
    /// Time the tick's computation took, µs.
    pub compute_us: f64,
}

fn secs(t_ns: u64) -> f64 {
    MonoTime::from_nanos(t_ns).as_secs_f64()
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

fn finite_all<const N: usize>(x: &[f64; N]) -> [Option<f64>; N] {
    x.map(finite)
}

/// The `motion` spelling of a recording.
pub fn motion_name(motion: Motion) -> &'static str {
    match motion {
        Motion::Nothing => "nothing",
        Motion::Enable { reset_first: false } => "enable",
        Motion::Enable { reset_first: true } => "enable_after_reset",
        Motion::Hold => "hold",
        Motion::Track => "track",
        Motion::Stop => "stop",
        Motion::Park => "park",
        Motion::Disable => "disable",
    }
}

impl From<&TickRecord> for FlightRecorderTick {
    fn from(r: &TickRecord) -> Self {
        FlightRecorderTick {
            t_s: secs(r.t_ns),
            state: r.state.as_str().to_owned(),
            motion: motion_name(r.motion).to_owned(),
            reference_rad: finite_all(&r.reference_rad),
            q_ref_rad: finite_all(&r.q_ref_rad),
            q_cmd_rad: finite_all(&r.q_cmd_rad),
            qd_cmd_rad_s: finite_all(&r.qd_cmd_rad_s),
            q_meas_rad: finite_all(&r.q_meas_rad),
            gripper_stroke_cmd_m: finite_all(&r.gripper_stroke_cmd_m),
            sigma: finite(r.sigma),
            projected: r.flags.projected,
            projection_failed: r.flags.projection_failed,
            sanity_rejected: r.flags.sanity_rejected,
            accel_relaxed: r.flags.accel_relaxed,
            jerk_relaxed: r.flags.jerk_relaxed,
            collision_rows_overflow: r.flags.collision_rows_overflow,
            starved: r.flags.starved,
            first_active_row: r.first_active_row.map(|row| row.to_string()),
            switched_to_chunk: r.switched_to,
            chunk_accepted: r.flags.chunk_accepted,
            chunk_rejection: r.chunk_rejection.map(str::to_owned),
            transition: r.transition.map(|t| TransitionLine {
                t_s: secs(t.t_ns),
                from: t.from.as_str().to_owned(),
                to: t.to.as_str().to_owned(),
                arm: t.arm.as_str().to_owned(),
                reason: t.reason.as_str().to_owned(),
                action: t.action.map(|a| a.as_str().to_owned()),
            }),
            write_flight_recorder: r.write_flight_recorder,
            compute_us: r.compute_ns as f64 * 1e-3,
        }
    }
}

/// The last `capacity` ticks (SPEC: 2 s), preallocated.
#[derive(Debug, Clone)]
pub struct FlightRecorder {
    ticks: VecDeque<TickRecord>,
    capacity: usize,
}

impl FlightRecorder {
    /// A recorder holding the last `capacity_ticks` ticks (at least one).
    pub fn new(capacity_ticks: usize) -> Self {
        let capacity = capacity_ticks.max(1);
        FlightRecorder { ticks: VecDeque::with_capacity(capacity), capacity }
    }

    /// The capacity for `seconds` of history at `tick_hz` (rounded up).
    pub fn capacity_for(seconds: f64, tick_hz: u32) -> usize {
        let n = (seconds * f64::from(tick_hz)).ceil();
        if n.is_finite() && n >= 1.0 { n as usize } else { 1 }
    }

    /// Adds a tick, forgetting the oldest when full.
    pub fn push(&mut self, rec: &TickRecord) {
        if self.ticks.len() == self.capacity {
            self.ticks.pop_front();
        }
        self.ticks.push_back(*rec);
    }

    /// Ticks held.
    pub fn len(&self) -> usize {
        self.ticks.len()
    }

    /// No ticks yet.
    pub fn is_empty(&self) -> bool {
        self.ticks.is_empty()
    }

    /// The capacity, ticks.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// The ticks held, oldest first.
    pub fn ticks(&self) -> impl Iterator<Item = &TickRecord> {
        self.ticks.iter()
    }

    /// The newest tick's time, ns.
    pub fn last_t_ns(&self) -> Option<u64> {
        self.ticks.back().map(|r| r.t_ns)
    }

    /// Writes a recording into `dir` (created if missing) with the fault at the newest tick; returns its path.
    pub fn write(&self, dir: &Path, reason: &str) -> io::Result<PathBuf> {
        self.write_fault(dir, reason, self.last_t_ns().unwrap_or(0), 0)
    }

    /// Writes a recording into `dir` (created if missing) for a fault at `t_fault_ns`, noting `records_dropped`
    /// (the telemetry ring's overflow so far) in the header; returns its path, `DIR/flight-<t_fault_ns>-<reason>
    /// .jsonl` (`-1`, `-2`, … appended if that exists). Every error names the path it concerns.
    pub fn write_fault(&self, dir: &Path, reason: &str, t_fault_ns: u64, records_dropped: u64) -> io::Result<PathBuf> {
        std::fs::create_dir_all(dir).map_err(|e| {
            io::Error::new(e.kind(), format!("cannot create the flight recorder directory {}: {e}", dir.display()))
        })?;
        let stem = format!("flight-{t_fault_ns:020}-{}", file_word(reason));
        let path = free_name(dir, &stem)?;
        let tmp = dir.join(format!(".{stem}.jsonl.tmp-{}", std::process::id()));
        let header = FlightRecorderHeader {
            format: FLIGHT_RECORDER_FORMAT.to_owned(),
            version: FLIGHT_RECORDER_VERSION,
            reason: reason.to_owned(),
            t_fault_s: secs(t_fault_ns),
            ticks: self.ticks.len(),
            capacity_ticks: self.capacity,
            t_first_s: self.ticks.front().map(|r| secs(r.t_ns)),
            t_last_s: self.ticks.back().map(|r| secs(r.t_ns)),
            records_dropped,
            written_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        };
        let result = self.write_file(&tmp, &header).and_then(|()| {
            std::fs::rename(&tmp, &path).map_err(|e| {
                io::Error::new(e.kind(), format!("cannot rename {} to {}: {e}", tmp.display(), path.display()))
            })
        });
        if let Err(e) = result {
            // Best effort: a half-written temporary file is useless; the error above is what matters.
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
        // The rename itself is durable only once the directory is synced.
        File::open(dir).and_then(|d| d.sync_all()).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("wrote {} but cannot sync its directory {}: {e}", path.display(), dir.display()),
            )
        })?;
        Ok(path)
    }

    fn write_file(&self, tmp: &Path, header: &FlightRecorderHeader) -> io::Result<()> {
        let named = |e: io::Error| io::Error::new(e.kind(), format!("cannot write {}: {e}", tmp.display()));
        let file = OpenOptions::new().write(true).create_new(true).open(tmp).map_err(named)?;
        let mut out = BufWriter::new(file);
        serde_json::to_writer(&mut out, header).map_err(io::Error::other).map_err(named)?;
        out.write_all(b"\n").map_err(named)?;
        for r in &self.ticks {
            serde_json::to_writer(&mut out, &FlightRecorderTick::from(r)).map_err(io::Error::other).map_err(named)?;
            out.write_all(b"\n").map_err(named)?;
        }
        let file = out.into_inner().map_err(|e| named(e.into_error()))?;
        file.sync_all().map_err(named)
    }
}

/// The reason as a file-name word: ASCII letters, digits and `_`, at most 48 characters.
fn file_word(reason: &str) -> String {
    let word: String =
        reason.chars().map(|c| if c.is_ascii_alphanumeric() { c.to_ascii_lowercase() } else { '_' }).take(48).collect();
    if word.is_empty() { "fault".to_owned() } else { word }
}

/// `DIR/STEM.jsonl`, or the first free `DIR/STEM-N.jsonl`.
fn free_name(dir: &Path, stem: &str) -> io::Result<PathBuf> {
    let first = dir.join(format!("{stem}.jsonl"));
    if !first.exists() {
        return Ok(first);
    }
    for n in 1..10_000u32 {
        let p = dir.join(format!("{stem}-{n}.jsonl"));
        if !p.exists() {
            return Ok(p);
        }
    }
    Err(io::Error::new(
        io::ErrorKind::AlreadyExists,
        format!("{}: 10 000 recordings named {stem}-N.jsonl already exist", dir.display()),
    ))
}

/// Reads a recording back: its header and tick lines. Errors name the file and the line.
pub fn read_flight_recording(path: &Path) -> io::Result<(FlightRecorderHeader, Vec<FlightRecorderTick>)> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| io::Error::new(e.kind(), format!("cannot read {}: {e}", path.display())))?;
    let bad = |line: usize, e: serde_json::Error| {
        io::Error::new(io::ErrorKind::InvalidData, format!("{} line {line}: {e}", path.display()))
    };
    let mut lines = text.lines();
    let header: FlightRecorderHeader = match lines.next() {
        Some(l) => serde_json::from_str(l).map_err(|e| bad(1, e))?,
        None => {
            return Err(io::Error::new(io::ErrorKind::InvalidData, format!("{} is empty", path.display())));
        }
    };
    if header.format != FLIGHT_RECORDER_FORMAT {
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: format {:?}, expected {FLIGHT_RECORDER_FORMAT:?}", path.display(), header.format),
        ));
    }
    let ticks = lines
        .enumerate()
        .map(|(i, l)| serde_json::from_str(l).map_err(|e| bad(i + 2, e)))
        .collect::<io::Result<Vec<FlightRecorderTick>>>()?;
    Ok((header, ticks))
}
