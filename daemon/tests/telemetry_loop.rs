//! Telemetry fed by the real control loop in simulated time: a scripted scenario's known events (accepted and
//! rejected chunks, a non-real-time thread's panic → protective stop + flight recorder) come out as the counters of
//! the Prometheus endpoint, scraped over 127.0.0.1, and as a flight-recorder file.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::Ordering;

use hvla_daemon::config::Config;
use hvla_daemon::control::sim::{SimRig, joint_chunk};
use hvla_daemon::telemetry::{MetricsServer, SharedSnapshot, Telemetry, TelemetrySettings};
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::world::WorldConfig;
use hvla_safety::supervisor::State;

fn metric(text: &str, name_and_labels: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name_and_labels).and_then(|rest| rest.trim().parse().ok()))
}

#[test]
fn a_scenario_s_events_are_the_counters_of_the_metrics_endpoint_and_a_panic_writes_the_flight_recorder() {
    let dir = std::env::temp_dir().join(format!("hvla-telemetry-loop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut world = WorldConfig::default();
    world.left.initial_q_rad = [0.0, 0.8, -0.9, 0.0, 0.5, 0.0];
    world.right.initial_q_rad = [0.0, 0.8, -0.9, 0.0, 0.5, 0.0];
    let mut rig = SimRig::new(&Config::default_in_process(), world, FaultSchedule::default()).expect("rig");
    let mut telemetry = Telemetry::new(TelemetrySettings::new(200, dir.clone()));
    let mut records = Vec::new();
    rig.enable_and_run().expect("running");
    // One good chunk, then two stale ones (from the future; older than the active one).
    let hold = *rig.ctl.q_sent_rad();
    let t_a = rig.now_ns() - 20_000_000;
    rig.publish(&joint_chunk(t_a, 30.0, 1.0, |_| hold));
    records.push(rig.tick(None));
    rig.publish(&joint_chunk(rig.now_ns() + 50_000_000, 30.0, 1.0, |_| hold));
    records.push(rig.tick(None));
    rig.publish(&joint_chunk(t_a - 1_000_000, 30.0, 1.0, |_| hold));
    records.push(rig.tick(None));
    for _ in 0..20 {
        records.push(rig.tick(None));
    }
    // A non-real-time thread panics (the camera thread's catch_unwind raises this flag).
    rig.flags.thread_panicked.store(true, Ordering::Release);
    let mut stopped = false;
    let mut asked = false;
    for _ in 0..200 {
        let r = rig.tick(None);
        stopped |= r.protective_stop.is_some_and(|s| s.reason.as_str() == "thread_panic");
        asked |= r.write_flight_recorder;
        records.push(r);
    }
    assert!(stopped, "a thread panic must start a protective stop");
    assert!(asked, "and ask for the flight recorder");
    for r in &records {
        telemetry.ingest(r);
    }
    telemetry.flush();
    let snapshot = telemetry.snapshot();
    assert_eq!(snapshot.flight_recordings.len(), 1, "{:?}", snapshot.flight_recordings);
    let file = std::fs::read_to_string(&snapshot.flight_recordings[0]).expect("the recording is readable");
    // A header, then every tick up to the one that asked (fewer than the 2 s window here).
    let asked_at = records.iter().position(|r| r.write_flight_recorder).expect("asked") + 1;
    assert_eq!(file.lines().count(), 1 + asked_at, "the recording holds every tick up to the fault");

    let shared = SharedSnapshot::new();
    shared.publish(snapshot);
    let (server, addr) = MetricsServer::bind("127.0.0.1:0".parse().expect("addr"), shared).expect("bind");
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.write_all(b"GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n").expect("request");
    let mut reply = String::new();
    stream.read_to_string(&mut reply).expect("reply");
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    let body = reply.split("\r\n\r\n").nth(1).expect("a body");
    assert_eq!(metric(body, "hvla_chunks_accepted_total"), Some(1.0), "{body}");
    assert_eq!(metric(body, "hvla_chunks_rejected_total{reason=\"stale_chunk\"}"), Some(2.0), "{body}");
    assert_eq!(metric(body, "hvla_ticks_total"), Some(records.len() as f64));
    assert_eq!(metric(body, "hvla_flight_recorder_writes_total"), Some(1.0));
    let running = records.iter().filter(|r| r.state == State::Running).count() as f64;
    assert_eq!(metric(body, "hvla_state_ticks_total{state=\"Running\"}"), Some(running), "{body}");
    // Chunk age: one sample per tick that executed the chunk, each t − t_obs (≥ the 20 ms the chunk was old at
    // hand-off); the 10 ms bucket holds none of them, the 5 s bucket all.
    let executing: Vec<u64> = records.iter().filter_map(|r| r.chunk_t_obs_ns.map(|t_obs| r.t_ns - t_obs)).collect();
    assert!(!executing.is_empty() && executing.iter().all(|&age| age >= 20_000_000), "{executing:?}");
    let n = executing.len() as f64;
    assert_eq!(metric(body, "hvla_chunk_age_seconds_count"), Some(n), "{body}");
    assert_eq!(metric(body, "hvla_chunk_age_seconds_bucket{le=\"0.01\"}"), Some(0.0), "{body}");
    assert_eq!(metric(body, "hvla_chunk_age_seconds_bucket{le=\"5\"}"), Some(n), "{body}");
    let sum_s: f64 = executing.iter().map(|&ns| ns as f64 * 1e-9).sum();
    assert!((metric(body, "hvla_chunk_age_seconds_sum").expect("sum") - sum_s).abs() < 1e-6, "{body}");
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
