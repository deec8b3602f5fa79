//! The remote backend against a policy server built on the real openpi-client package (`tools/openpi_test_server.py`, started here on 127.0.0.1): a normal run, `joint_abs` through the runner, a server restart, malformed, oversized and slow replies, the server's text-frame error; and openpi-client's own `WebsocketClientPolicy` against the same server as the control.
//!
//! The server needs the venv `tools/.venv-openpi` (`tools/openpi_venv.sh`, pins in
//! `tools/requirements-openpi.txt`; `HVLA_OPENPI_PYTHON` points at another interpreter). Without
//! it these tests print `skipped: …` and pass, unless `HVLA_REQUIRE_OPENPI=1` (as `.ci/run` sets),
//! where a missing venv fails them. The tests that need no server (unreachable, a silent server,
//! observation errors) always run. Timing asserts are upper bounds with generous slack.

mod common;

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock, mpsc};
use std::time::{Duration, Instant};

use hvla_policy::backends::remote::schema::read_msgpack;
use hvla_policy::backends::remote::{ObservationEncoder, RemoteBackend, RemoteClient, RemoteConfig, RemoteError};
use hvla_policy::chunk::{ActionSpace, BackendError, PolicyBackend};
use hvla_policy::frames::{ObservationError, ObservationSource};
use hvla_policy::observation::{CameraFrame, CameraId, Observation};
use hvla_policy::prepare::{ChunkTargets, ValidationLimits};
use hvla_policy::runner::{InstantClock, RunnerConfig, spawn_runner};
use rmpv::Value;

const WAIT: Duration = Duration::from_secs(20);

/// The venv's python, or `None` (after saying the test is skipped) where there is none and CI does
/// not require it.
fn openpi_python(test: &str) -> Option<PathBuf> {
    static FOUND: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let found = FOUND.get_or_init(|| {
        let python = match std::env::var_os("HVLA_OPENPI_PYTHON") {
            Some(p) => PathBuf::from(p),
            None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tools/.venv-openpi/bin/python"),
        };
        if !python.exists() {
            return Err(format!("{} does not exist", python.display()));
        }
        let probe = Command::new(&python)
            .args(["-c", "import openpi_client.msgpack_numpy, openpi_client.websocket_client_policy, websockets"])
            .output();
        match probe {
            Ok(out) if out.status.success() => Ok(python),
            Ok(out) => Err(format!(
                "{} cannot import openpi_client: {}",
                python.display(),
                String::from_utf8_lossy(&out.stderr)
            )),
            Err(e) => Err(format!("{} does not run: {e}", python.display())),
        }
    });
    match found {
        Ok(p) => Some(p.clone()),
        Err(why) => {
            if std::env::var("HVLA_REQUIRE_OPENPI").as_deref() == Ok("1") {
                panic!("HVLA_REQUIRE_OPENPI=1 but the openpi venv is unusable: {why}; run tools/openpi_venv.sh");
            }
            // Straight to stderr, past the test harness's capture, so the skip shows in a passing run.
            let _ = writeln!(
                std::io::stderr(),
                "skipped: {test}: no openpi-client venv ({why}); run tools/openpi_venv.sh to run it"
            );
            None
        }
    }
}

fn repo_path(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// One `tools/openpi_test_server.py`, killed (by its own pid) when dropped; it also exits when
/// its stdin closes, so a test that dies cannot leave it running.
struct TestServer {
    child: Child,
    _stdin: ChildStdin,
    port: u16,
}

impl TestServer {
    fn start(python: &PathBuf, port: u16, args: &[&str]) -> TestServer {
        let mut child = Command::new(python)
            .arg(repo_path("tools/openpi_test_server.py"))
            .args(["--host", "127.0.0.1", "--port", &port.to_string(), "--exit-on-stdin-eof", "--max-runtime-s", "90"])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the test server");
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut lines = BufReader::new(stdout);
            let mut first = String::new();
            let _ = lines.read_line(&mut first);
            let _ = tx.send(first);
            // Keep draining so the server never blocks on a full pipe.
            let _ = lines.read_to_end(&mut Vec::new());
        });
        let line = rx.recv_timeout(WAIT).expect("the server prints LISTENING <port>");
        let port = line
            .strip_prefix("LISTENING ")
            .and_then(|p| p.trim().parse().ok())
            .unwrap_or_else(|| panic!("unexpected first line from the server: {line:?}"));
        TestServer { child, _stdin: stdin, port }
    }

    fn url(&self) -> String {
        format!("ws://127.0.0.1:{}", self.port)
    }

    /// Waits for the process to end by itself (exit-after), returning its status code.
    fn wait_exit(&mut self) -> Option<i32> {
        let until = Instant::now() + WAIT;
        while Instant::now() < until {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        panic!("the server did not exit");
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn config(url: &str) -> RemoteConfig {
    RemoteConfig {
        url: url.to_string(),
        connect_timeout: Duration::from_millis(1500),
        request_timeout: Duration::from_secs(5),
        ..RemoteConfig::default()
    }
}

fn filled(camera: CameraId, t_ns: u64, value: u8) -> CameraFrame {
    CameraFrame::new(camera, t_ns, 640, 480, Arc::from(vec![value; 640 * 480 * 3])).expect("640×480×3 bytes")
}

/// A full-size observation: cam_high all 7, the left wrist all 9, the right wrist missing.
fn observation(obs_id: u64, prompt: &str) -> Observation {
    let mut obs = common::observation(obs_id, 1_000 * obs_id, common::state_cam());
    obs.cam_high = filled(CameraId::High, obs.t_obs_ns, 7);
    obs.wrist = [Some(filled(CameraId::LeftWrist, obs.t_obs_ns, 9)), None];
    obs.wrist_mask = [true, false];
    obs.prompt = Arc::from(prompt);
    obs
}

fn remote_err(r: Result<hvla_policy::chunk::RawChunk, RemoteError>) -> RemoteError {
    match r {
        Ok(c) => panic!("expected an error, got a chunk for obs {}", c.obs_id),
        Err(e) => e,
    }
}

fn map_get<'a>(v: &'a Value, key: &str) -> &'a Value {
    match v {
        Value::Map(m) => m.iter().find(|(k, _)| k.as_str() == Some(key)).map(|(_, v)| v).unwrap_or(&Value::Nil),
        _ => &Value::Nil,
    }
}

#[test]
fn normal_run_round_trips_the_schema() {
    let Some(python) = openpi_python("normal_run_round_trips_the_schema") else { return };
    let server = TestServer::start(&python, 0, &[]);
    let mut backend = RemoteBackend::new(config(&server.url())).expect("config");
    assert!(!backend.client().is_connected(), "connects lazily");
    for id in 1..=5 {
        let chunk = backend.query(&observation(id, "pick up the bottles")).expect("a reply");
        assert_eq!((chunk.obs_id, chunk.action_space, chunk.action_hz), (id, ActionSpace::CamDelta, 30.0));
        assert_eq!((chunk.actions.len(), chunk.actions[0].len()), (16, 14));
        assert!(chunk.actions.iter().all(|r| r[6] == 1.0 && r[13] == 1.0 && r[0] == 0.0));
        // key_action echoes state_cam: f64 → f32 on the wire → f64.
        let expected: Vec<f64> = common::state_cam().iter().map(|&v| f64::from(v as f32)).collect();
        assert_eq!(chunk.key_action.as_deref(), Some(expected.as_slice()));
    }
    let meta = backend.client().server_metadata().expect("metadata on connect");
    assert_eq!(map_get(meta, "server").as_str(), Some("hvla openpi test server"));
    assert_eq!(map_get(meta, "openpi_client").as_str(), Some("0.1.2"));
    let counters = backend.client().counters();
    assert_eq!((counters.connects, counters.replies, counters.drops), (1, 5, 0));

    // What the server decoded, field by field (its `echo`), through the transport alone.
    let mut client = RemoteClient::new(config(&server.url())).expect("config");
    let bytes = ObservationEncoder::new(640, 480).encode(&observation(42, "echo this")).expect("encodes");
    assert!(bytes.len() > 3 * 640 * 480 * 3, "three full images go out (the missing one as zeros)");
    let reply = read_msgpack(&client.request(bytes).expect("a reply")).expect("msgpack");
    let echo = map_get(&reply, "echo");
    assert_eq!(map_get(echo, "obs_id").as_u64(), Some(42));
    assert_eq!(map_get(echo, "prompt").as_str(), Some("echo this"));
    let means = map_get(echo, "image_mean");
    let mean = |cam: &str| map_get(means, cam).as_f64();
    assert_eq!((mean("cam_high"), mean("cam_left_wrist"), mean("cam_right_wrist")), (Some(7.0), Some(9.0), Some(0.0)));
    let mask: Vec<u64> =
        map_get(echo, "wrist_mask").as_array().expect("list").iter().filter_map(Value::as_u64).collect();
    assert_eq!(mask, vec![1, 0]);
    let joints: Vec<f64> = map_get(echo, "joints").as_array().expect("list").iter().filter_map(Value::as_f64).collect();
    let expected: Vec<f64> = common::joints().to_remote_14().iter().map(|&v| f64::from(v)).collect();
    assert_eq!(joints, expected);
}

/// Observations at 640×480 for the runner (the common source's frames are tiny).
struct FullSizeSource(u64);

impl ObservationSource for FullSizeSource {
    fn observe(&mut self, now_ns: u64) -> Result<Observation, ObservationError> {
        self.0 += 1;
        let mut obs = observation(self.0, "hvla-test:joint_abs");
        obs.t_obs_ns = now_ns.saturating_sub(1_000_000);
        Ok(obs)
    }
}

#[test]
fn joint_abs_reply_reaches_the_preparer_as_joints() {
    let Some(python) = openpi_python("joint_abs_reply_reaches_the_preparer_as_joints") else { return };
    let server = TestServer::start(&python, 0, &[]);
    let backend = RemoteBackend::new(config(&server.url())).expect("config");
    let preparer = common::SeedPreparer::default();
    let last = preparer.last_targets.clone();
    let mut runner = RunnerConfig::new(ValidationLimits::new(30.0), common::extrinsics().cam_T_base_both());
    runner.backend_timeout = WAIT;
    let mut parts = spawn_runner(
        runner,
        Box::new(backend),
        Box::new(preparer),
        Box::new(FullSizeSource(0)),
        Arc::new(InstantClock::new()),
    )
    .expect("threads start");
    parts.trigger.request(0);
    let event = parts.handle.events().recv_timeout(WAIT).expect("the runner answers");
    let handoff = event.outcome.expect("a joint_abs chunk is handed off");
    assert_eq!(parts.consumer.poll().expect("handed off").obs_id, handoff.obs_id);
    let targets = last.lock().expect("test mutex").expect("the preparer saw targets");
    let ChunkTargets::Joints(joints) = targets else { panic!("joint_abs must reach the preparer as joints, no IK") };
    let q = common::joints().q_rad;
    for arm in 0..2 {
        for step in 0..16 {
            for j in 0..6 {
                assert_eq!(joints.q_rad[arm][step][j], f64::from(q[arm][j] as f32));
            }
            assert_eq!(joints.gripper[arm][step], 1.0);
        }
    }
    let stats = parts.handle.shutdown();
    assert_eq!(stats.chunks_handed_off, 1);
}

#[test]
fn server_restart_reconnects_with_backoff() {
    let Some(python) = openpi_python("server_restart_reconnects_with_backoff") else { return };
    let mut server = TestServer::start(&python, 0, &["--exit-after", "3"]);
    let port = server.port;
    let cfg = RemoteConfig {
        connect_timeout: Duration::from_millis(500),
        request_timeout: Duration::from_secs(2),
        // Long enough that the call right after a failed connect surely falls inside it, even on a loaded machine.
        backoff_initial: Duration::from_millis(500),
        backoff_max: Duration::from_millis(1000),
        ..config(&server.url())
    };
    let bound = cfg.worst_case_call() + Duration::from_millis(500);
    let mut backend = RemoteBackend::new(cfg).expect("config");
    let next_id = AtomicU64::new(0);
    let reasons = Mutex::new(Vec::new());
    let call = |backend: &mut RemoteBackend| {
        let id = next_id.fetch_add(1, Ordering::Relaxed) + 1;
        let started = Instant::now();
        let result = backend.query(&observation(id, "go"));
        let took = started.elapsed();
        assert!(took <= bound, "one call took {took:?}, over the bound {bound:?}");
        let reason = match &result {
            Ok(c) => {
                assert_eq!(c.obs_id, id);
                "ok"
            }
            Err(e) => e.reason(),
        };
        reasons.lock().expect("test mutex").push(reason);
        result
    };
    for _ in 0..3 {
        call(&mut backend).expect("served before the restart");
    }
    // The 4th request kills the server mid-request: a dropped connection, named.
    let e = remote_err(call(&mut backend));
    assert_eq!(e.reason(), "remote_disconnected", "{e}");
    assert_eq!(server.wait_exit(), Some(3));
    // Down: the next call tries at once and is refused by the OS; then the backoff answers at once.
    assert_eq!(remote_err(call(&mut backend)).reason(), "remote_unreachable");
    let started = Instant::now();
    let e = remote_err(call(&mut backend));
    assert_eq!(e.reason(), "remote_reconnecting", "{e}");
    assert!(started.elapsed() < Duration::from_millis(50), "refused during the backoff without blocking");
    assert!(e.to_string().contains("next attempt in"), "{e}");
    drop(server);

    // The restart, on the same port; the backend comes back by itself.
    let _server = TestServer::start(&python, port, &[]);
    let until = Instant::now() + WAIT;
    let mut back = false;
    while Instant::now() < until {
        if call(&mut backend).is_ok() {
            back = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(back, "reconnected after the restart: {:?}", reasons.lock().expect("test mutex"));
    call(&mut backend).expect("and stays connected");
    let counters = backend.client().counters();
    assert_eq!(counters.connects, 2, "{counters:?}");
    assert!(counters.refused_in_backoff >= 1 && counters.connect_failures >= 1, "{counters:?}");
}

#[test]
fn malformed_replies_are_named_and_the_connection_survives() {
    let Some(python) = openpi_python("malformed_replies_are_named_and_the_connection_survives") else { return };
    let server = TestServer::start(&python, 0, &[]);
    let mut backend = RemoteBackend::new(config(&server.url())).expect("config");
    let cases = [
        ("missing_key", "no `actions`"),
        ("wrong_dtype", "`actions` is <f8[16, 14], the schema says <f4[16, 14]"),
        ("wrong_shape", "`actions` is <f4[15, 14]"),
        ("nan", "`actions`[3][5] is NaN"),
        ("bad_action_space", "\"joint_delta\""),
        ("not_a_map", "not a map"),
        ("not_msgpack", "not msgpack"),
        ("bad_ndarray", "data holds 10 bytes"),
        ("big_endian", "\">f4\""),
    ];
    for (i, (kind, needle)) in cases.iter().enumerate() {
        let e = remote_err(backend.query(&observation(i as u64 + 1, &format!("hvla-test:malformed:{kind}"))));
        assert_eq!(e.reason(), "remote_reply_malformed", "{kind}: {e}");
        let text = e.to_string();
        assert!(text.contains(needle) && text.contains("SPEC section 4"), "{kind}: {text}");
        // Through the trait too: a named BackendError, the same reason.
        let e = backend.infer(&observation(100 + i as u64, &format!("hvla-test:malformed:{kind}"))).unwrap_err();
        assert!(matches!(&e, BackendError::Remote(RemoteError::Malformed { .. })), "{e:?}");
        assert_eq!(e.reason(), "remote_reply_malformed");
    }
    // A complete (if wrong) reply keeps the protocol in step: still the first connection.
    backend.query(&observation(99, "fine again")).expect("a good reply after the bad ones");
    assert_eq!(backend.client().counters().connects, 1);
}

#[test]
fn oversized_reply_is_refused_by_the_size_limit() {
    let Some(python) = openpi_python("oversized_reply_is_refused_by_the_size_limit") else { return };
    let server = TestServer::start(&python, 0, &["--oversize-bytes", "2097152"]);
    let cfg = RemoteConfig { max_message_bytes: 1 << 20, ..config(&server.url()) };
    let mut backend = RemoteBackend::new(cfg).expect("config");
    backend.query(&observation(1, "normal first")).expect("a normal reply fits");
    let e = remote_err(backend.query(&observation(2, "hvla-test:oversized")));
    assert_eq!(e.reason(), "remote_reply_too_large", "{e}");
    let RemoteError::TooLarge { size_bytes, limit_bytes, .. } = &e else { panic!("{e:?}") };
    assert!(*size_bytes > 2 << 20 && *limit_bytes == 1 << 20, "{e}");
    assert!(e.to_string().contains("max_message_bytes"), "{e}");
    let chunk = backend.query(&observation(3, "normal after")).expect("reconnects and goes on");
    assert_eq!(chunk.obs_id, 3);
    assert_eq!(backend.client().counters().connects, 2);
}

#[test]
fn slow_reply_times_out_and_its_late_reply_is_never_used() {
    let Some(python) = openpi_python("slow_reply_times_out_and_its_late_reply_is_never_used") else { return };
    let server = TestServer::start(&python, 0, &["--slow-s", "1.5"]);
    let cfg = RemoteConfig { request_timeout: Duration::from_millis(400), ..config(&server.url()) };
    let mut backend = RemoteBackend::new(cfg).expect("config");
    backend.query(&observation(1, "warm up")).expect("a normal reply");
    let started = Instant::now();
    let e = remote_err(backend.query(&observation(2, "hvla-test:slow")));
    let took = started.elapsed();
    assert_eq!(e.reason(), "remote_timeout", "{e}");
    assert!(matches!(e, RemoteError::Timeout { phase: "reply", timeout_ms: 400, .. }), "{e:?}");
    assert!(took >= Duration::from_millis(350) && took < Duration::from_millis(1400), "timed out after {took:?}");
    // Right away, and again after the slow reply would have come: each answer is for its own request.
    assert_eq!(backend.query(&observation(3, "next")).expect("reconnected").obs_id, 3);
    std::thread::sleep(Duration::from_millis(1500));
    let mut client = RemoteClient::new(config(&server.url())).expect("config");
    let bytes = ObservationEncoder::new(640, 480).encode(&observation(4, "after the late one")).expect("encodes");
    let reply = read_msgpack(&client.request(bytes).expect("reply")).expect("msgpack");
    assert_eq!(map_get(map_get(&reply, "echo"), "obs_id").as_u64(), Some(4));
    assert_eq!(backend.query(&observation(5, "still fine")).expect("a reply").obs_id, 5);
}

#[test]
fn text_frame_is_the_server_error() {
    let Some(python) = openpi_python("text_frame_is_the_server_error") else { return };
    let server = TestServer::start(&python, 0, &[]);
    let mut backend = RemoteBackend::new(config(&server.url())).expect("config");
    let e = remote_err(backend.query(&observation(1, "hvla-test:text-error")));
    assert_eq!(e.reason(), "remote_server_error", "{e}");
    let text = e.to_string();
    assert!(text.contains("Traceback") && text.contains("text-error mode, raised on purpose"), "{text}");
    // The server closed that connection (1011, as openpi's does); the next query reconnects.
    assert_eq!(backend.query(&observation(2, "ok")).expect("reconnected").obs_id, 2);
    // An observation the server's schema check refuses comes back the same way (a wrong image
    // size on both sides: the server checks 240 × 320, we send what we are configured for).
    let small = TestServer::start(&python, 0, &["--image-hw", "240", "320"]);
    let mut backend = RemoteBackend::new(config(&small.url())).expect("config");
    let e = remote_err(backend.query(&observation(3, "too big")));
    assert!(e.to_string().contains("observation schema: images.cam_high is |u1[480, 640, 3]"), "{e}");
}

#[test]
fn openpi_client_control_against_the_test_server() {
    let Some(python) = openpi_python("openpi_client_control_against_the_test_server") else { return };
    let server = TestServer::start(&python, 0, &[]);
    let out = Command::new(&python)
        .arg(repo_path("tools/openpi_control_client.py"))
        .args(["--port", &server.port.to_string()])
        .output()
        .expect("run the control client");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && stdout.trim_end().ends_with("openpi_control_client: PASS"),
        "openpi-client's WebsocketClientPolicy against the test server: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

// ---- No server needed ----------------------------------------------------------------------

#[test]
fn an_absent_server_is_named_at_once_then_backed_off() {
    let port = TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    // The listener is dropped: nothing listens on `port`.
    let mut backend = RemoteBackend::new(config(&format!("ws://127.0.0.1:{port}"))).expect("config");
    let e = backend.connect().unwrap_err();
    assert_eq!(e.reason(), "remote_unreachable", "{e}");
    assert!(e.to_string().contains("is it running?"), "{e}");
    let started = Instant::now();
    let e = remote_err(backend.query(&observation(1, "x")));
    assert_eq!(e.reason(), "remote_reconnecting", "{e}");
    assert!(started.elapsed() < Duration::from_millis(50));
}

#[test]
fn a_silent_server_times_out_within_the_connect_timeout() {
    // Accepts TCP, never answers the handshake.
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = listener.local_addr().expect("addr").port();
    let holder = std::thread::spawn(move || {
        listener.accept().map(|(s, _)| {
            std::thread::sleep(Duration::from_secs(2));
            drop(s);
        })
    });
    let cfg = RemoteConfig { connect_timeout: Duration::from_millis(300), ..config(&format!("ws://127.0.0.1:{port}")) };
    let mut backend = RemoteBackend::new(cfg).expect("config");
    let started = Instant::now();
    let e = backend.connect().unwrap_err();
    let took = started.elapsed();
    assert!(matches!(e, RemoteError::Timeout { phase: "connect", timeout_ms: 300, .. }), "{e:?}");
    assert!(took >= Duration::from_millis(250) && took < Duration::from_millis(1000), "{took:?}");
    let _ = holder.join();
}

#[test]
fn observations_outside_the_schema_are_refused_before_sending() {
    let mut backend = RemoteBackend::new(config("ws://127.0.0.1:9")).expect("config");
    // The common observation's frames are 4 × 3 px.
    let e = remote_err(backend.query(&common::observation(1, 0, common::state_cam())));
    assert_eq!(e.reason(), "remote_observation_invalid");
    assert!(e.to_string().contains("cam_high frame is 4×3 px, the remote schema sends 640×480"), "{e}");
    let mut obs = observation(2, "x");
    obs.state_cam[4] = f64::NAN;
    assert!(remote_err(backend.query(&obs)).to_string().contains("state_cam[4] is not finite"));
    assert_eq!(backend.client().counters().connects + backend.client().counters().connect_failures, 0);
    // And a non-loopback host is refused unless allowed.
    let e = RemoteBackend::new(config("ws://192.0.2.1:8000")).unwrap_err();
    assert_eq!(e.reason(), "remote_config");
}
