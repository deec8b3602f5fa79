//! Telemetry: counters and histograms from hand-made tick records, the Prometheus text parsed back, the metrics
//! endpoint over loopback, the flight recorder's file and rate limit, and the telemetry thread (clean shutdown, a
//! caught panic).

use std::collections::{BTreeMap, BTreeSet};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

use hvla_daemon::control::{JOINTS, SharedFlags, TickFlags, TickRecord};
use hvla_daemon::telemetry::{
    CONTENT_TYPE, FLIGHT_RECORDER_FORMAT, FLIGHT_RECORDER_VERSION, FlightRecorder, MetricsError, MetricsOptions,
    MetricsServer, SharedSnapshot, Telemetry, TelemetrySettings, metrics_addr, read_flight_recording, spawn_telemetry,
};
use hvla_safety::projection::{RowReason, Side};
use hvla_safety::supervisor::{Action, ArmTag, Motion, Reason, State, Transition};
use serde_json::Value;

const DT_NS: u64 = 5_000_000;
const T0_NS: u64 = 1_000_000_000;

// ---------------------------------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------------------------------

/// A scratch directory under the system's temp dir, removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("hvla-telemetry-{tag}-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        Scratch(dir)
    }

    fn files(&self) -> Vec<PathBuf> {
        let mut v: Vec<PathBuf> = match std::fs::read_dir(&self.0) {
            Ok(rd) => rd.map(|e| e.expect("dir entry").path()).collect(),
            Err(_) => Vec::new(),
        };
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Tick `i` of a plain Running run: distinct, recognizable joint values, 5 ms apart.
fn tick(i: u64) -> TickRecord {
    let x = i as f64 * 1e-3;
    TickRecord {
        t_ns: T0_NS + i * DT_NS,
        state: State::Running,
        motion: Motion::Track,
        reference_rad: [x + 0.3; JOINTS],
        q_ref_rad: [x + 0.2; JOINTS],
        q_cmd_rad: [x + 0.1; JOINTS],
        qd_cmd_rad_s: [0.2; JOINTS],
        q_meas_rad: [x; JOINTS],
        gripper_stroke_cmd_m: [0.05, 0.0],
        sigma: 1.0,
        flags: TickFlags::default(),
        switched_to: None,
        chunk_rejection: None,
        first_active_row: None,
        transition: None,
        write_flight_recorder: false,
        compute_ns: 200_000,
        ..TickRecord::EMPTY
    }
}

fn transition(i: u64, from: State, to: State, arm: ArmTag, reason: Reason, action: Option<Action>) -> Transition {
    Transition { t_ns: T0_NS + i * DT_NS, from, to, arm, reason, action }
}

/// A fault at tick `i`: Running → Faulted for a tracking error of the left arm, the recorder asked for.
fn fault(i: u64) -> TickRecord {
    TickRecord {
        state: State::Faulted,
        motion: Motion::Stop,
        transition: Some(transition(
            i,
            State::Running,
            State::Faulted,
            ArmTag::Left,
            Reason::TrackingError,
            Some(Action::Fault),
        )),
        write_flight_recorder: true,
        ..tick(i)
    }
}

fn settings(dir: &Path) -> TelemetrySettings {
    TelemetrySettings::new(200, dir)
}

/// The run every counter test feeds: 1000 ticks with known events.
struct Scenario {
    records: Vec<TickRecord>,
}

const N_TICKS: u64 = 1000;
const FAULT_TICK: u64 = 900;
const PROJECTED: std::ops::Range<u64> = 100..137; // 37 projected ticks
const FAST_COMPUTE_NS: u64 = 30_000; // even ticks: ≤ 50 µs bucket
const SLOW_COMPUTE_NS: u64 = 700_000; // odd ticks: ≤ 1 ms bucket
/// One record is "dropped" before this tick: a 10 ms gap.
const GAP_TICK: u64 = 500;

fn scenario() -> Scenario {
    let mut records = Vec::new();
    for i in 0..N_TICKS {
        if i == GAP_TICK {
            continue; // a record the ring dropped: the period histogram sees 10 ms once
        }
        let mut r = if i >= FAULT_TICK {
            TickRecord { state: State::Faulted, motion: Motion::Hold, ..tick(i) }
        } else {
            tick(i)
        };
        r.compute_ns = if i % 2 == 0 { FAST_COMPUTE_NS } else { SLOW_COMPUTE_NS };
        if i == 0 {
            r.transition =
                Some(transition(0, State::Holding, State::Running, ArmTag::None, Reason::OperatorStart, None));
        }
        if PROJECTED.contains(&i) {
            r.flags.projected = true;
            r.first_active_row = Some(RowReason::JointLimit { joint: 1, side: Side::Upper });
        }
        if (100..104).contains(&i) {
            r.flags.accel_relaxed = true;
        }
        if (100..102).contains(&i) {
            r.flags.jerk_relaxed = true;
        }
        if i == 120 {
            r.flags.collision_rows_overflow = true;
        }
        if i == 200 {
            r.flags.sanity_rejected = [true, false];
        }
        if i == 201 || i == 202 {
            r.flags.sanity_rejected = [false, true];
        }
        if (300..305).contains(&i) {
            r.flags.starved = true;
        }
        if [10, 50, 90, 130, 170, 210, 250].contains(&i) {
            r.flags.chunk_accepted = true;
            r.switched_to = Some(i);
        }
        match i {
            60 | 61 => {
                r.flags.chunk_rejected = true;
                r.chunk_rejection = Some("stale_chunk");
            }
            70 => {
                r.flags.chunk_rejected = true;
                r.chunk_rejection = Some("chunk_invalid");
            }
            _ => {}
        }
        if i == 140 {
            r.flags.projection_failed = true;
        }
        if i == FAULT_TICK {
            let f = fault(i);
            r.state = f.state;
            r.transition = f.transition;
            r.write_flight_recorder = true;
        }
        records.push(r);
    }
    Scenario { records }
}

/// The Prometheus text parsed back: sample values by `name{sorted labels}`, and each family's type.
#[derive(Debug, Default)]
struct Exposition {
    samples: BTreeMap<String, f64>,
    types: BTreeMap<String, String>,
    helps: BTreeSet<String>,
}

impl Exposition {
    fn get(&self, key: &str) -> f64 {
        *self.samples.get(key).unwrap_or_else(|| panic!("no sample {key}"))
    }
}

/// A strict-enough parser of format 0.0.4: every line is a HELP, a TYPE or a sample of a declared family.
fn parse_exposition(text: &str) -> Exposition {
    let mut e = Exposition::default();
    assert!(text.ends_with('\n'), "the exposition ends with a newline");
    for line in text.lines() {
        assert!(!line.is_empty(), "no blank lines");
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let (name, help) = rest.split_once(' ').expect("HELP name text");
            assert!(!help.is_empty());
            assert!(e.helps.insert(name.to_owned()), "one HELP per family: {name}");
            continue;
        }
        if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').expect("TYPE name kind");
            assert!(["counter", "gauge", "histogram"].contains(&kind), "{line}");
            assert!(e.helps.contains(name), "HELP before TYPE: {name}");
            if kind == "counter" {
                assert!(name.ends_with("_total"), "counters end in _total: {name}");
            }
            if kind == "histogram" {
                assert!(name.ends_with("_seconds"), "durations in seconds: {name}");
            }
            assert!(e.types.insert(name.to_owned(), kind.to_owned()).is_none(), "one TYPE per family: {name}");
            continue;
        }
        assert!(!line.starts_with('#'), "unexpected comment {line}");
        let (series, value) = line.rsplit_once(' ').expect("sample: series value");
        let value: f64 = match value {
            "+Inf" => f64::INFINITY,
            v => v.parse().unwrap_or_else(|_| panic!("bad value in {line}")),
        };
        let (name, labels) = match series.split_once('{') {
            Some((n, l)) => (n, l.strip_suffix('}').expect("labels end with }")),
            None => (series, ""),
        };
        assert!(name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'), "metric name {name}");
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| name.strip_suffix(s).filter(|f| e.types.get(*f).is_some_and(|t| t == "histogram")))
            .unwrap_or(name);
        assert!(e.types.contains_key(family), "sample before its TYPE: {line}");
        let mut pairs: Vec<String> = Vec::new();
        if !labels.is_empty() {
            for kv in split_labels(labels) {
                let (k, v) = kv.split_once('=').expect("label k=v");
                assert!(v.starts_with('"') && v.ends_with('"'), "quoted label value in {line}");
                pairs.push(format!("{k}={v}"));
            }
        }
        pairs.sort();
        let key = if pairs.is_empty() { name.to_owned() } else { format!("{name}{{{}}}", pairs.join(",")) };
        assert!(e.samples.insert(key, value).is_none(), "duplicate series {line}");
    }
    // Histograms: buckets cumulative, +Inf equals _count.
    for (family, kind) in &e.types {
        if kind != "histogram" {
            continue;
        }
        let mut buckets: Vec<(f64, f64)> = e
            .samples
            .iter()
            .filter_map(|(k, v)| {
                let le = k.strip_prefix(&format!("{family}_bucket{{le=\""))?.strip_suffix("\"}")?;
                Some((if le == "+Inf" { f64::INFINITY } else { le.parse().expect("le") }, *v))
            })
            .collect();
        buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert!(!buckets.is_empty(), "{family} has a +Inf bucket");
        assert!(buckets.windows(2).all(|w| w[0].1 <= w[1].1), "{family} buckets are cumulative");
        let inf = buckets.last().expect("+Inf");
        assert!(inf.0.is_infinite());
        assert_eq!(inf.1, e.get(&format!("{family}_count")), "{family}: +Inf == _count");
        assert!(e.samples.contains_key(&format!("{family}_sum")));
    }
    e
}

/// Splits `a="x",b="y"` at commas outside quotes (values may contain escaped quotes and commas).
fn split_labels(s: &str) -> Vec<&str> {
    let (mut out, mut start, mut in_q, mut esc) = (Vec::new(), 0, false, false);
    for (i, c) in s.char_indices() {
        match c {
            _ if esc => esc = false,
            '\\' if in_q => esc = true,
            '"' => in_q = !in_q,
            ',' if !in_q => {
                out.push(&s[start..i]);
                start = i + 1;
            }
            _ => {}
        }
    }
    out.push(&s[start..]);
    out
}

fn ingest_all(t: &mut Telemetry, records: &[TickRecord]) {
    for r in records {
        t.ingest(r);
    }
}

// ---------------------------------------------------------------------------------------------------------------
// Counters and histograms
// ---------------------------------------------------------------------------------------------------------------

#[test]
fn counters_and_histograms_in_the_snapshot() {
    let dir = Scratch::new("counters");
    let mut t = Telemetry::new(settings(&dir.0));
    let s = scenario();
    ingest_all(&mut t, &s.records);
    t.observe_policy_latency_ns(80_000_000);
    t.observe_policy_latency_ns(120_000_000);
    t.observe_policy_latency_ns(120_000_000);
    t.observe_qp_solve_ns(400_000);
    t.observe_ruckig_ns(20_000);
    t.set_records_dropped(1);
    t.set_records_dropped(0); // never goes back
    let snap = t.snapshot();

    let ingested = N_TICKS - 1;
    assert_eq!(snap.ticks, ingested);
    assert_eq!(snap.ticks_in(State::Running), FAULT_TICK - 1); // the gap tick is in Running
    assert_eq!(snap.ticks_in(State::Faulted), N_TICKS - FAULT_TICK);
    assert_eq!(snap.ticks_in(State::Holding), 0);
    assert_eq!(snap.state_ticks.iter().map(|s| s.ticks).sum::<u64>(), ingested);
    assert_eq!(snap.state, Some(State::Faulted));
    assert_eq!(snap.projected_ticks, PROJECTED.end - PROJECTED.start);
    assert_eq!(snap.projection_failures, 1);
    assert_eq!(snap.accel_relaxed_ticks, 4);
    assert_eq!(snap.jerk_relaxed_ticks, 2);
    assert_eq!(snap.collision_rows_overflow_ticks, 1);
    assert_eq!(snap.sanity_rejects, [1, 2]);
    assert_eq!(snap.starved_ticks, 5);
    assert_eq!(snap.chunks_accepted, 7);
    assert_eq!(snap.chunks_rejected_for("stale_chunk"), 2);
    assert_eq!(snap.chunks_rejected_for("chunk_invalid"), 1);
    assert_eq!(snap.chunks_rejected_total(), 3);
    assert_eq!(snap.transitions_of(State::Holding, State::Running, Reason::OperatorStart), 1);
    assert_eq!(snap.transitions_of(State::Running, State::Faulted, Reason::TrackingError), 1);
    assert_eq!(snap.transitions.len(), 2);
    assert_eq!(snap.records_dropped, 1);
    assert_eq!(snap.flight_recorder_writes, 1);
    assert_eq!(snap.flight_recordings.len(), 1);

    // Tick compute: every record, half in each bucket.
    let c = &snap.tick_compute;
    assert_eq!(c.count, ingested);
    let fast = (0..N_TICKS).filter(|i| *i != GAP_TICK && i % 2 == 0).count() as u64;
    assert_eq!(c.bucket(50_000), Some(fast));
    assert_eq!(c.bucket(25_000), Some(0));
    assert_eq!(c.bucket(1_000_000), Some(ingested));
    assert_eq!(c.bucket(500_000), Some(fast));
    assert_eq!(c.sum_ns, fast * FAST_COMPUTE_NS + (ingested - fast) * SLOW_COMPUTE_NS);
    let near = |got: Option<u64>, want: u64| {
        let got = got.expect("quantile") as f64;
        assert!((got - want as f64).abs() <= want as f64 * 2e-3, "{got} vs {want}");
    };
    near(c.p99_ns, SLOW_COMPUTE_NS);
    near(c.min_ns, FAST_COMPUTE_NS);
    near(c.max_ns, SLOW_COMPUTE_NS);

    // Loop period: one fewer than the records; every one 5 ms but the gap (10 ms).
    let p = &snap.loop_period;
    assert_eq!(p.count, ingested - 1);
    assert_eq!(p.bucket(5_100_000), Some(ingested - 2)); // 1.02 × 5 ms
    assert_eq!(p.bucket(4_900_000), Some(0));
    assert_eq!(p.bucket(10_000_000), Some(ingested - 1)); // 2 × 5 ms holds the gap
    assert_eq!(p.bucket(7_500_000), Some(ingested - 2));
    assert_eq!(p.sum_ns, (N_TICKS - 1) * DT_NS);

    // Extra samples.
    assert_eq!(snap.policy_latency.count, 3);
    assert_eq!(snap.policy_latency.bucket(100_000_000), Some(1));
    assert_eq!(snap.policy_latency.bucket(150_000_000), Some(3));
    assert_eq!(snap.qp_solve.count, 1);
    assert_eq!(snap.ruckig_update.count, 1);

    // The snapshot serializes (it is what a status API would send).
    let json = serde_json::to_value(&snap).expect("serialize");
    assert_eq!(json["ticks"], ingested);
    assert_eq!(json["state"], "Faulted");
}

#[test]
fn prometheus_text_matches_the_snapshot() {
    let dir = Scratch::new("prom");
    let mut t = Telemetry::new(settings(&dir.0));
    ingest_all(&mut t, &scenario().records);
    t.observe_policy_latency_ns(80_000_000);
    t.observe_policy_latency_ns(120_000_000);
    t.set_records_dropped(1);
    let text = t.prometheus_text();
    let e = parse_exposition(&text);
    let ingested = (N_TICKS - 1) as f64;

    assert_eq!(e.types["hvla_ticks_total"], "counter");
    assert_eq!(e.get("hvla_ticks_total"), ingested);
    assert_eq!(e.get("hvla_state_ticks_total{state=\"Running\"}"), (FAULT_TICK - 1) as f64);
    assert_eq!(e.get("hvla_state_ticks_total{state=\"Faulted\"}"), (N_TICKS - FAULT_TICK) as f64);
    assert_eq!(e.get("hvla_state_ticks_total{state=\"Disabled\"}"), 0.0);
    assert_eq!(e.types["hvla_state"], "gauge");
    assert_eq!(e.get("hvla_state{state=\"Faulted\"}"), 1.0);
    assert_eq!(e.get("hvla_state{state=\"Running\"}"), 0.0);
    assert_eq!(e.get("hvla_projected_ticks_total"), (PROJECTED.end - PROJECTED.start) as f64);
    assert_eq!(e.get("hvla_projection_failures_total"), 1.0);
    assert_eq!(e.get("hvla_accel_relaxed_ticks_total"), 4.0);
    assert_eq!(e.get("hvla_jerk_relaxed_ticks_total"), 2.0);
    assert_eq!(e.get("hvla_collision_rows_overflow_ticks_total"), 1.0);
    assert_eq!(e.get("hvla_sanity_rejects_total{arm=\"left\"}"), 1.0);
    assert_eq!(e.get("hvla_sanity_rejects_total{arm=\"right\"}"), 2.0);
    assert_eq!(e.get("hvla_starved_ticks_total"), 5.0);
    assert_eq!(e.get("hvla_chunks_accepted_total"), 7.0);
    assert_eq!(e.get("hvla_chunks_rejected_total{reason=\"stale_chunk\"}"), 2.0);
    assert_eq!(e.get("hvla_chunks_rejected_total{reason=\"chunk_invalid\"}"), 1.0);
    assert_eq!(e.get("hvla_transitions_total{from=\"Holding\",reason=\"operator_start\",to=\"Running\"}"), 1.0);
    assert_eq!(e.get("hvla_transitions_total{from=\"Running\",reason=\"tracking_error\",to=\"Faulted\"}"), 1.0);
    assert_eq!(e.get("hvla_flight_recorder_writes_total"), 1.0);
    assert_eq!(e.get("hvla_flight_recorder_write_errors_total"), 0.0);
    assert_eq!(e.get("hvla_telemetry_records_dropped_total"), 1.0);

    // Histograms in seconds.
    assert_eq!(e.types["hvla_tick_compute_seconds"], "histogram");
    assert_eq!(e.get("hvla_tick_compute_seconds_count"), ingested);
    let fast = (0..N_TICKS).filter(|i| *i != GAP_TICK && i % 2 == 0).count() as f64;
    assert_eq!(e.get("hvla_tick_compute_seconds_bucket{le=\"0.00005\"}"), fast);
    assert_eq!(e.get("hvla_tick_compute_seconds_bucket{le=\"0.001\"}"), ingested);
    let sum = e.get("hvla_tick_compute_seconds_sum");
    let want = (fast * FAST_COMPUTE_NS as f64 + (ingested - fast) * SLOW_COMPUTE_NS as f64) * 1e-9;
    assert!((sum - want).abs() < 1e-9, "{sum} vs {want}");
    assert_eq!(e.get("hvla_loop_period_seconds_count"), ingested - 1.0);
    assert_eq!(e.get("hvla_loop_period_seconds_bucket{le=\"0.0051\"}"), ingested - 2.0);
    assert_eq!(e.get("hvla_loop_period_seconds_bucket{le=\"0.01\"}"), ingested - 1.0);
    assert_eq!(e.get("hvla_policy_latency_seconds_count"), 2.0);
    assert_eq!(e.get("hvla_policy_latency_seconds_bucket{le=\"0.1\"}"), 1.0);
    assert_eq!(e.get("hvla_qp_solve_seconds_count"), 0.0);
    assert_eq!(e.get("hvla_ruckig_update_seconds_bucket{le=\"+Inf\"}"), 0.0);

    // The snapshot renders the same text.
    assert_eq!(t.snapshot().prometheus_text(), text);
}

#[test]
fn label_values_are_escaped() {
    let dir = Scratch::new("escape");
    let mut t = Telemetry::new(settings(&dir.0));
    let odd: &'static str = "a\"b\\c\nd,e";
    t.ingest(&TickRecord {
        flags: TickFlags { chunk_rejected: true, ..TickFlags::default() },
        chunk_rejection: Some(odd),
        ..tick(0)
    });
    let e = parse_exposition(&t.prometheus_text());
    assert_eq!(e.get("hvla_chunks_rejected_total{reason=\"a\\\"b\\\\c\\nd,e\"}"), 1.0);
}

// ---------------------------------------------------------------------------------------------------------------
// The flight recorder
// ---------------------------------------------------------------------------------------------------------------

const TICK_KEYS: &[&str] = &[
    "t_s",
    "state",
    "motion",
    "reference_rad",
    "q_ref_rad",
    "q_cmd_rad",
    "qd_cmd_rad_s",
    "q_meas_rad",
    "gripper_stroke_cmd_m",
    "sigma",
    "projected",
    "projection_failed",
    "sanity_rejected",
    "accel_relaxed",
    "jerk_relaxed",
    "collision_rows_overflow",
    "starved",
    "first_active_row",
    "switched_to_chunk",
    "chunk_accepted",
    "chunk_rejection",
    "transition",
    "write_flight_recorder",
    "compute_us",
];

const HEADER_KEYS: &[&str] = &[
    "format",
    "version",
    "reason",
    "t_fault_s",
    "ticks",
    "capacity_ticks",
    "t_first_s",
    "t_last_s",
    "records_dropped",
    "written_unix_s",
];

fn keys(v: &Value) -> BTreeSet<String> {
    v.as_object().expect("a JSON object").keys().cloned().collect()
}

fn set(keys: &[&str]) -> BTreeSet<String> {
    keys.iter().map(|k| (*k).to_owned()).collect()
}

fn lines(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path).expect("read recording");
    assert!(text.ends_with('\n'));
    text.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("invalid JSON line {l}: {e}"))).collect()
}

#[test]
fn flight_recorder_keeps_exactly_the_last_two_seconds() {
    let dir = Scratch::new("window");
    let capacity = FlightRecorder::capacity_for(2.0, 200);
    assert_eq!(capacity, 400);
    let mut fr = FlightRecorder::new(capacity);
    for i in 0..1000 {
        fr.push(&tick(i));
    }
    let mut last = fault(1000);
    last.first_active_row = Some(RowReason::JointLimit { joint: 7, side: Side::Lower });
    last.flags.projected = true;
    last.flags.sanity_rejected = [false, true];
    last.chunk_rejection = Some("stale_chunk");
    last.q_meas_rad[3] = f64::NAN;
    fr.push(&last);
    assert_eq!(fr.len(), capacity);

    let path = fr.write(&dir.0, "tracking_error").expect("write");
    assert_eq!(path.parent(), Some(dir.0.as_path()));
    let name = path.file_name().and_then(|n| n.to_str()).expect("name");
    assert!(name.starts_with("flight-") && name.ends_with("-tracking_error.jsonl"), "{name}");
    // Only the renamed file is left: no temporary.
    assert_eq!(dir.files(), vec![path.clone()]);

    let v = lines(&path);
    assert_eq!(v.len(), 1 + capacity);
    let h = &v[0];
    assert_eq!(keys(h), set(HEADER_KEYS));
    assert_eq!(h["format"], FLIGHT_RECORDER_FORMAT);
    assert_eq!(h["version"], FLIGHT_RECORDER_VERSION);
    assert_eq!(h["reason"], "tracking_error");
    assert_eq!(h["ticks"], capacity);
    assert_eq!(h["capacity_ticks"], capacity);
    let t_of = |i: u64| (T0_NS + i * DT_NS) as f64 * 1e-9;
    assert_eq!(h["t_fault_s"].as_f64(), Some(t_of(1000)));
    assert_eq!(h["t_last_s"].as_f64(), Some(t_of(1000)));
    assert_eq!(h["t_first_s"].as_f64(), Some(t_of(601)));
    // The window: ticks 601 … 1000, in order, exactly 2 s minus one period.
    for (k, line) in v[1..].iter().enumerate() {
        assert_eq!(keys(line), set(TICK_KEYS), "line {}", k + 2);
        let i = 601 + k as u64;
        assert_eq!(line["t_s"].as_f64(), Some(t_of(i)));
        let arrays = ["reference_rad", "q_ref_rad", "q_cmd_rad", "qd_cmd_rad_s", "q_meas_rad"];
        for a in arrays {
            assert_eq!(line[a].as_array().map(Vec::len), Some(JOINTS), "{a}");
        }
        assert_eq!(line["gripper_stroke_cmd_m"].as_array().map(Vec::len), Some(2));
        if i < 1000 {
            assert_eq!(line["state"], "Running");
            assert_eq!(line["motion"], "track");
            assert_eq!(line["q_cmd_rad"][0].as_f64(), Some(i as f64 * 1e-3 + 0.1));
            assert_eq!(line["transition"], Value::Null);
            assert_eq!(line["compute_us"].as_f64(), Some(200.0));
        }
    }
    let f = &v[capacity];
    assert_eq!(f["state"], "Faulted");
    assert_eq!(f["motion"], "stop");
    assert_eq!(f["projected"], true);
    assert_eq!(f["sanity_rejected"], serde_json::json!([false, true]));
    assert_eq!(f["first_active_row"], "joint limit (lower) of right J2");
    assert_eq!(f["chunk_rejection"], "stale_chunk");
    assert_eq!(f["q_meas_rad"][3], Value::Null, "NaN is written as null");
    assert_eq!(f["write_flight_recorder"], true);
    let tr = &f["transition"];
    assert_eq!(keys(tr), set(&["t_s", "from", "to", "arm", "reason", "action"]));
    assert_eq!(tr["from"], "Running");
    assert_eq!(tr["to"], "Faulted");
    assert_eq!(tr["arm"], "left");
    assert_eq!(tr["reason"], "tracking_error");
    assert_eq!(tr["action"], "fault");

    // The typed reader agrees.
    let (header, ticks) = read_flight_recording(&path).expect("read back");
    assert_eq!(header.ticks, capacity);
    assert_eq!(ticks.len(), capacity);
    assert_eq!(ticks[capacity - 1].q_meas_rad[3], None);

    // A second write at the same fault time gets a new name, never overwrites.
    let again = fr.write(&dir.0, "tracking_error").expect("write again");
    assert_ne!(again, path);
    assert_eq!(dir.files().len(), 2);
}

#[test]
fn flight_recorder_early_in_a_run_and_empty() {
    let dir = Scratch::new("early");
    let mut fr = FlightRecorder::new(400);
    let empty = fr.write(&dir.0, "signal").expect("write empty");
    let v = lines(&empty);
    assert_eq!(v.len(), 1);
    assert_eq!(v[0]["ticks"], 0);
    assert_eq!(v[0]["t_first_s"], Value::Null);
    for i in 0..10 {
        fr.push(&tick(i));
    }
    let p = fr.write(&dir.0, "odd reason/../x").expect("write");
    let name = p.file_name().and_then(|n| n.to_str()).expect("name");
    assert!(name.ends_with("-odd_reason____x.jsonl"), "the reason is made a safe file word: {name}");
    assert_eq!(p.parent(), Some(dir.0.as_path()));
    assert_eq!(lines(&p).len(), 11);
}

#[test]
fn flight_recorder_directory_errors_name_the_path() {
    let dir = Scratch::new("baddir");
    std::fs::create_dir_all(&dir.0).expect("mkdir");
    let file = dir.0.join("not-a-dir");
    std::fs::write(&file, b"x").expect("write file");
    let target = file.join("recordings");
    let mut fr = FlightRecorder::new(4);
    fr.push(&tick(0));
    let err = fr.write(&target, "tracking_error").expect_err("cannot create a dir under a file");
    let msg = err.to_string();
    assert!(msg.contains("cannot create the flight recorder directory"), "{msg}");
    assert!(msg.contains(&target.display().to_string()), "{msg}");

    // Through telemetry: counted, the error kept, nothing panics.
    let mut t = Telemetry::new(settings(&target));
    t.ingest(&fault(0));
    let snap = t.snapshot();
    assert_eq!(snap.flight_recorder_writes, 0);
    assert_eq!(snap.flight_recorder_write_errors, 1);
    assert!(snap.flight_recorder_last_error.as_deref().is_some_and(|e| e.contains("recordings")));
    let e = parse_exposition(&t.prometheus_text());
    assert_eq!(e.get("hvla_flight_recorder_write_errors_total"), 1.0);
}

#[test]
fn telemetry_writes_on_a_fault_and_rate_limits() {
    let dir = Scratch::new("rate");
    let mut t = Telemetry::new(settings(&dir.0));
    let s = scenario();
    ingest_all(&mut t, &s.records);
    // One write, at the fault, with the fault's own tick last in the window.
    let files = dir.files();
    assert_eq!(files.len(), 1);
    let v = lines(&files[0]);
    assert_eq!(v[0]["reason"], "tracking_error");
    let t_fault = (T0_NS + FAULT_TICK * DT_NS) as f64 * 1e-9;
    assert_eq!(v[0]["t_fault_s"].as_f64(), Some(t_fault));
    assert_eq!(v.len(), 1 + 400);
    assert_eq!(v.last().expect("last")["t_s"].as_f64(), Some(t_fault));
    assert_eq!(v.last().expect("last")["transition"]["reason"], "tracking_error");
    // Exactly the last 400 records: ticks 501 ..= 900 (the dropped tick 500 is just before the window).
    assert_eq!(v[1]["t_s"].as_f64(), Some((T0_NS + (FAULT_TICK - 399) * DT_NS) as f64 * 1e-9));

    // A latched fault asking every tick for 5 s: one write per second of tick time, no more.
    let mut t = Telemetry::new(settings(&dir.0));
    let start = 2000;
    for i in start..start + 1000 {
        t.ingest(&fault(i));
    }
    let snap = t.snapshot();
    // Writes at 0, 1, 2, 3, 4 s after the first request (tick i = start + 200·k).
    assert_eq!(snap.flight_recorder_writes, 5);
    // Every request after the first waited for its interval (and was folded into the next write).
    assert_eq!(snap.flight_recorder_deferred, 1000 - 1);
    assert!(snap.flight_recorder_pending, "the last second's requests wait for the interval");
    let times: Vec<f64> =
        snap.flight_recordings.iter().map(|p| lines(p)[0]["t_last_s"].as_f64().expect("t_last_s")).collect();
    let want: Vec<f64> = (0..5).map(|k| (T0_NS + (start + 200 * k) * DT_NS) as f64 * 1e-9).collect();
    assert_eq!(times, want);
    // At shutdown the deferred one is written.
    t.flush();
    assert_eq!(t.snapshot().flight_recorder_writes, 6);
    assert!(!t.snapshot().flight_recorder_pending);
}

#[test]
fn a_second_fault_within_the_interval_is_deferred_not_lost() {
    let dir = Scratch::new("defer");
    let mut t = Telemetry::new(settings(&dir.0));
    for i in 0..100 {
        t.ingest(&tick(i));
    }
    t.ingest(&fault(100)); // written at once
    for i in 101..150 {
        t.ingest(&tick(i));
    }
    let mut estop = tick(150);
    estop.state = State::EmergencyStopped;
    estop.transition = Some(transition(
        150,
        State::Faulted,
        State::EmergencyStopped,
        ArmTag::Right,
        Reason::EstopButton,
        Some(Action::Estop),
    ));
    estop.write_flight_recorder = true;
    t.ingest(&estop); // 0.25 s later: deferred
    assert_eq!(t.snapshot().flight_recorder_writes, 1);
    assert!(t.snapshot().flight_recorder_pending);
    for i in 151..300 {
        t.ingest(&tick(i));
    }
    assert_eq!(t.snapshot().flight_recorder_writes, 1, "not before the interval has passed");
    t.ingest(&tick(300));
    // Tick 300 is 1 s after the first write: the deferred write happens, its window still holds the e-stop.
    let snap = t.snapshot();
    assert_eq!(snap.flight_recorder_writes, 2);
    assert_eq!(snap.flight_recorder_deferred, 1);
    let second = &snap.flight_recordings[1];
    let v = lines(second);
    assert_eq!(v[0]["reason"], "estop_button");
    assert_eq!(v[0]["t_fault_s"].as_f64(), Some((T0_NS + 150 * DT_NS) as f64 * 1e-9));
    assert!(v[1..].iter().any(|l| l["transition"]["reason"] == "estop_button"));
}

#[test]
fn writes_are_capped_per_run() {
    let dir = Scratch::new("cap");
    let mut s = settings(&dir.0);
    s.flight_recorder_max_writes = 3;
    s.flight_recorder_min_interval_ns = 0;
    let mut t = Telemetry::new(s);
    for i in 0..10 {
        t.ingest(&fault(i));
    }
    t.request_flight_recording("operator");
    let snap = t.snapshot();
    assert_eq!(snap.flight_recorder_writes, 3);
    assert_eq!(snap.flight_recorder_suppressed, 8);
    assert_eq!(dir.files().len(), 3);
    let e = parse_exposition(&t.prometheus_text());
    assert_eq!(e.get("hvla_flight_recorder_suppressed_total"), 8.0);
}

// ---------------------------------------------------------------------------------------------------------------
// The metrics endpoint
// ---------------------------------------------------------------------------------------------------------------

/// Sends raw bytes, reads the whole answer (the server closes), returns (status code, headers, body).
fn raw_request(addr: SocketAddr, request: &[u8]) -> (u16, BTreeMap<String, String>, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    s.write_all(request).expect("send");
    let mut answer = Vec::new();
    s.read_to_end(&mut answer).expect("read answer");
    let text = String::from_utf8(answer).expect("utf-8 answer");
    let (head, body) = text.split_once("\r\n\r\n").expect("head and body");
    let mut head_lines = head.split("\r\n");
    let status_line = head_lines.next().expect("status line");
    let mut parts = status_line.splitn(3, ' ');
    assert_eq!(parts.next(), Some("HTTP/1.1"));
    let code: u16 = parts.next().and_then(|c| c.parse().ok()).expect("status code");
    let headers = head_lines
        .map(|l| {
            let (k, v) = l.split_once(": ").expect("header");
            (k.to_ascii_lowercase(), v.to_owned())
        })
        .collect::<BTreeMap<_, _>>();
    if !request.starts_with(b"HEAD") {
        assert_eq!(headers.get("content-length").and_then(|l| l.parse().ok()), Some(body.len()), "Content-Length");
    }
    (code, headers, body.to_owned())
}

#[test]
fn metrics_endpoint_over_loopback() {
    let dir = Scratch::new("http");
    let mut t = Telemetry::new(settings(&dir.0));
    ingest_all(&mut t, &scenario().records);
    let shared = SharedSnapshot::new();
    shared.publish(t.snapshot());
    let (server, addr) = MetricsServer::bind(metrics_addr(0), shared.clone()).expect("bind");
    assert!(addr.ip().is_loopback());
    assert_ne!(addr.port(), 0, "port 0 gives the real port");
    assert_eq!(server.local_addr(), addr);

    let (code, headers, body) = raw_request(addr, b"GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n");
    assert_eq!(code, 200);
    assert_eq!(headers.get("content-type").map(String::as_str), Some(CONTENT_TYPE));
    assert!(CONTENT_TYPE.starts_with("text/plain; version=0.0.4"));
    let e = parse_exposition(&body);
    assert_eq!(e.get("hvla_ticks_total"), (N_TICKS - 1) as f64);
    assert_eq!(e.get("hvla_chunks_rejected_total{reason=\"stale_chunk\"}"), 2.0);

    // A new snapshot is what the next scrape sees.
    t.ingest(&tick(N_TICKS));
    shared.publish(t.snapshot());
    let (code, _, body) = raw_request(addr, b"GET /metrics?x=1 HTTP/1.0\r\n\r\n");
    assert_eq!(code, 200);
    assert_eq!(parse_exposition(&body).get("hvla_ticks_total"), N_TICKS as f64);

    let (code, headers, body) = raw_request(addr, b"HEAD /metrics HTTP/1.1\r\n\r\n");
    assert_eq!(code, 200);
    assert!(body.is_empty(), "HEAD has no body");
    assert!(headers["content-length"].parse::<usize>().expect("length") > 1000);

    let (code, _, _) = raw_request(addr, b"GET / HTTP/1.1\r\n\r\n");
    assert_eq!(code, 404);
    let (code, _, _) = raw_request(addr, b"GET /metrics/extra HTTP/1.1\r\n\r\n");
    assert_eq!(code, 404);
    let (code, headers, _) = raw_request(addr, b"POST /metrics HTTP/1.1\r\nContent-Length: 0\r\n\r\n");
    assert_eq!(code, 405);
    assert_eq!(headers.get("allow").map(String::as_str), Some("GET, HEAD"));
    for bad in [
        &b"garbage\r\n\r\n"[..],
        b"GET /metrics\r\n\r\n",
        b"GET /metrics HTTP/2.0\r\n\r\n",
        b"GET metrics HTTP/1.1\r\n\r\n",
        b"GET  /metrics HTTP/1.1\r\n\r\n",
        b"\xff\xfe /metrics HTTP/1.1\r\n\r\n",
    ] {
        let (code, _, _) = raw_request(addr, bad);
        assert_eq!(code, 400, "{:?}", String::from_utf8_lossy(bad));
    }
    // Too long a request: refused without reading it all into memory.
    let mut long = b"GET /metrics HTTP/1.1\r\nX-Filler: ".to_vec();
    long.extend(std::iter::repeat_n(b'a', 20_000));
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    let _ = s.write_all(&long); // the server may close before all of it is read
    let _ = s.shutdown(std::net::Shutdown::Write);
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer);
    let answer = String::from_utf8_lossy(&answer);
    assert!(answer.starts_with("HTTP/1.1 400"), "{answer}");

    // The server counts after closing the connection (the last one after draining it): wait for the count.
    wait_for("the server's counts", || server.stats().bad_requests == 7);
    let stats = server.stats();
    assert_eq!(stats.ok, 3);
    assert_eq!(stats.not_found, 2);
    assert_eq!(stats.method_not_allowed, 1);
    assert_eq!(stats.bad_requests, 7);
    server.shutdown();
    assert!(TcpStream::connect(addr).is_err(), "the listener is closed after shutdown");
}

#[test]
fn metrics_endpoint_times_out_a_silent_client() {
    let options = MetricsOptions { read_timeout: Duration::from_millis(200), ..MetricsOptions::default() };
    let (server, addr) = MetricsServer::bind_with(metrics_addr(0), SharedSnapshot::new(), options).expect("bind");
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    s.write_all(b"GET /metr").expect("half a request");
    let mut answer = String::new();
    s.read_to_string(&mut answer).expect("answer");
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    // The server still answers the next client.
    let (code, _, body) = raw_request(addr, b"GET /metrics HTTP/1.1\r\n\r\n");
    assert_eq!(code, 200);
    assert_eq!(parse_exposition(&body).get("hvla_ticks_total"), 0.0);
    wait_for("the server's counts", || server.stats().ok == 1);
    assert_eq!(server.stats().timeouts, 1);
}

#[test]
fn a_panic_answering_one_request_drops_that_connection_and_the_endpoint_goes_on() {
    hvla_daemon::panic_guard::install_hook();
    let mut watch = hvla_daemon::panic_guard::PanicWatch::new();
    let options = MetricsOptions { panic_on_path: Some("/boom"), ..MetricsOptions::default() };
    let (server, addr) = MetricsServer::bind_with(metrics_addr(0), SharedSnapshot::new(), options).expect("bind");
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
    s.write_all(b"GET /boom HTTP/1.1\r\n\r\n").expect("request");
    let mut answer = Vec::new();
    let _ = s.read_to_end(&mut answer); // closed (EOF or reset), no answer
    assert!(answer.is_empty(), "{}", String::from_utf8_lossy(&answer));
    wait_for("the panic count", || server.stats().panics == 1);
    assert!(watch.new_panics() >= 1, "the process-wide hook saw it (→ thread_panicked in hvla run)");
    let (code, _, body) = raw_request(addr, b"GET /metrics HTTP/1.1\r\n\r\n");
    assert_eq!(code, 200);
    assert_eq!(parse_exposition(&body).get("hvla_ticks_total"), 0.0);
    wait_for("the server's counts", || server.stats().ok == 1);
}

#[test]
fn metrics_endpoint_refuses_a_non_loopback_address() {
    let any: SocketAddr = "0.0.0.0:0".parse().expect("addr");
    match MetricsServer::bind(any, SharedSnapshot::new()) {
        Err(MetricsError::NotLoopback(a)) => {
            assert_eq!(a, any);
            let msg = MetricsError::NotLoopback(a).to_string();
            assert!(msg.contains("0.0.0.0:0") && msg.contains("loopback"), "{msg}");
        }
        other => panic!("expected NotLoopback, got {other:?}"),
    }
    // A port in use is a clear error naming the address.
    let (_first, addr) = MetricsServer::bind(metrics_addr(0), SharedSnapshot::new()).expect("bind");
    match MetricsServer::bind(addr, SharedSnapshot::new()) {
        Err(e @ MetricsError::Bind { .. }) => assert!(e.to_string().contains(&addr.to_string()), "{e}"),
        other => panic!("expected Bind, got {other:?}"),
    }
}

// ---------------------------------------------------------------------------------------------------------------
// The telemetry thread
// ---------------------------------------------------------------------------------------------------------------

/// Waits (bounded, generously) for `cond`; never asserts on how long it took.
fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn the_thread_ingests_from_a_real_ring_and_shuts_down_cleanly() {
    let dir = Scratch::new("thread");
    let (mut tx, rx) = rtrb::RingBuffer::<TickRecord>::new(64);
    let mut s = settings(&dir.0);
    s.publish_interval = Duration::from_millis(10);
    let handle = spawn_telemetry(rx, s).expect("spawn");
    let sender = handle.sender();
    let records = scenario().records;
    // A producer that waits when the ring is full (the control thread drops instead; here every record must
    // arrive so the counts are exact).
    for r in &records {
        let mut r = *r;
        loop {
            match tx.push(r) {
                Ok(()) => break,
                Err(rtrb::PushError::Full(back)) => {
                    r = back;
                    std::thread::yield_now();
                }
            }
        }
    }
    assert!(sender.policy_latency_ns(90_000_000));
    assert!(sender.qp_solve_ns(300_000));
    assert!(sender.ruckig_ns(15_000));
    handle.set_records_dropped(4);
    // Published snapshots catch up while the thread runs.
    wait_for("a published snapshot with every record", || handle.snapshot().ticks == records.len() as u64);
    assert!(!handle.panicked());
    // Transitions come out one by one, in order, for the run script's log.
    let transitions = handle.take_transitions();
    let seen: Vec<(State, State, Reason)> = transitions.iter().map(|t| (t.from, t.to, t.reason)).collect();
    assert_eq!(
        seen,
        vec![
            (State::Holding, State::Running, Reason::OperatorStart),
            (State::Running, State::Faulted, Reason::TrackingError)
        ]
    );
    assert_eq!(transitions[1].arm, ArmTag::Left);
    assert!(handle.take_transitions().is_empty(), "taken once");
    assert_eq!(handle.transitions_dropped(), 0);

    let end = handle.shutdown();
    assert!(end.panic.is_none());
    let snap = end.snapshot;
    assert_eq!(snap.ticks, records.len() as u64);
    assert_eq!(snap.chunks_rejected_total(), 3);
    assert_eq!(snap.projected_ticks, PROJECTED.end - PROJECTED.start);
    assert_eq!(snap.transitions_of(State::Running, State::Faulted, Reason::TrackingError), 1);
    assert_eq!(snap.policy_latency.count, 1);
    assert_eq!(snap.qp_solve.count, 1);
    assert_eq!(snap.ruckig_update.count, 1);
    assert_eq!(snap.records_dropped, 4);
    assert_eq!(snap.flight_recorder_writes, 1);
    assert_eq!(dir.files().len(), 1);
    // The thread is gone: the sender's events are dropped, counted by the sender, and nothing blocks.
    assert!(!sender.policy_latency_ns(1));
}

#[test]
fn the_thread_ends_by_itself_when_the_producer_is_gone() {
    let dir = Scratch::new("abandoned");
    let (mut tx, rx) = rtrb::RingBuffer::<TickRecord>::new(16);
    let handle = spawn_telemetry(rx, settings(&dir.0)).expect("spawn");
    for i in 0..10 {
        tx.push(tick(i)).expect("room");
    }
    drop(tx);
    wait_for("the thread to end", || handle.is_finished());
    let end = handle.shutdown();
    assert_eq!(end.snapshot.ticks, 10, "everything pushed before the producer went away is ingested");
}

#[test]
fn extra_samples_beyond_the_queue_are_dropped_and_counted() {
    let dir = Scratch::new("samples");
    let (tx, rx) = rtrb::RingBuffer::<TickRecord>::new(16);
    let mut s = settings(&dir.0);
    s.sample_queue = 4;
    // A long poll so the queue fills before the thread looks.
    s.poll_interval = Duration::from_millis(200);
    let handle = spawn_telemetry(rx, s).expect("spawn");
    let sender = handle.sender();
    let sent = (0..50).filter(|_| sender.policy_latency_ns(50_000_000)).count() as u64;
    let end = handle.shutdown();
    drop(tx);
    assert!(sent >= 4, "at least the queue's capacity is accepted");
    assert_eq!(end.snapshot.policy_latency.count, sent);
    assert_eq!(end.snapshot.samples_dropped, 50 - sent);
}

#[test]
fn a_panic_in_ingestion_raises_the_flag() {
    let dir = Scratch::new("panic");
    let flags = Arc::new(SharedFlags::default());
    let (mut tx, rx) = rtrb::RingBuffer::<TickRecord>::new(64);
    let mut s = settings(&dir.0);
    s.test_panic_at_record = Some(5);
    s.raise_on_panic = Some(flags.clone());
    let handle = spawn_telemetry(rx, s).expect("spawn");
    for i in 0..10 {
        tx.push(tick(i)).expect("room");
    }
    wait_for("the panic flag", || handle.panicked());
    assert!(flags.thread_panicked.load(Ordering::Acquire), "SharedFlags::thread_panicked is raised too");
    assert!(handle.panic_message().is_some_and(|m| m.contains("test hook")));
    wait_for("the thread to end", || handle.is_finished());
    // The control thread is never blocked: pushes go on until the ring is full, then fail (counted by it).
    let mut pushed = 0;
    while tx.push(tick(100 + pushed)).is_ok() {
        pushed += 1;
        assert!(pushed <= 64, "the ring has 64 slots");
    }
    let end = handle.shutdown();
    assert!(end.panic.as_deref().is_some_and(|m| m.contains("test hook")));
    // Best effort: the window up to the panic is written with reason thread_panic.
    let files = dir.files();
    assert_eq!(files.len(), 1, "{files:?}");
    let v = lines(&files[0]);
    assert_eq!(v[0]["reason"], "thread_panic");
    assert_eq!(v[0]["ticks"], 4);
    assert_eq!(end.snapshot.flight_recorder_writes, 1);
}
