//! The operator API (SPEC §6) end to end: a server on a Unix socket in a temp dir, a fake main thread answering
//! from a script, raw clients sending good and bad lines, and `hvla ctl` against it.

use std::fs;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Barrier, Mutex};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use hvla_daemon::operator::{
    ArmStatus, ArmsStatus, ChunkStatus, ExitStatus, LoopStatus, OperatorError, OperatorReply, OperatorRequest,
    OperatorServer, PendingRequest, ProtectiveStopStatus, ServerOptions, StatusSnapshot, socket_path_from,
    take_requests,
};
use hvla_daemon::recording::EpisodeCommand;
use hvla_daemon::teleop::TeleopCommand;
use hvla_safety::supervisor::OperatorCommand;
use serde_json::{Value, json};

/// A fresh directory per test, removed at the end.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static N: AtomicU32 = AtomicU32::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("hvla-op-{}-{n}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).expect("create the temp dir");
        TempDir(dir)
    }

    fn sock(&self) -> PathBuf {
        self.0.join("hvla.sock")
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// The snapshot the scripted main thread reports.
fn snapshot() -> StatusSnapshot {
    StatusSnapshot {
        state: "Running".to_owned(),
        t_s: 12.5,
        arms: ArmsStatus {
            left: ArmStatus {
                tracking_error_rad: 0.004,
                q_rad: [0.1, 0.2, -0.3, 0.0, 0.5, -0.6],
                feedback_age_ms: Some(1.5),
            },
            right: ArmStatus { tracking_error_rad: 0.002, q_rad: [0.0; 6], feedback_age_ms: None },
        },
        control_loop: LoopStatus { ticks: 2500, deadline_misses: 1, tick_p99_us: Some(180.0) },
        chunk: ChunkStatus { age_ms: Some(40.0), received: 31, rejected: 2 },
        protective_stop: Some(ProtectiveStopStatus {
            reason: "feedback_stale".to_owned(),
            arm: Some("left".to_owned()),
            latched: false,
        }),
        awaiting_reset_confirmation: false,
        speed_scale: 0.5,
        exit: Some(ExitStatus { code: 0, detail: "exit 0: arms parked and disabled".to_owned() }),
        teleop: None,
    }
}

/// The script: what the fake main thread answers to each request.
fn scripted(request: &OperatorRequest) -> OperatorReply {
    let accepted = |detail: &str| OperatorReply::Accepted { detail: detail.to_owned() };
    match request {
        OperatorRequest::Status => OperatorReply::Status(snapshot()),
        OperatorRequest::Command(OperatorCommand::Start) => accepted("start: running the policy"),
        OperatorRequest::Command(OperatorCommand::Stop) => OperatorReply::Refused {
            reason: "stop refused: the pair is Faulted; find the fault in the log, then `reset`".to_owned(),
        },
        OperatorRequest::Command(OperatorCommand::Estop) => accepted("estop: firmware e-stop sent to both arms"),
        OperatorRequest::Command(OperatorCommand::Reset) => accepted("reset: send `confirm` to re-enable"),
        OperatorRequest::Command(OperatorCommand::Confirm) => accepted("confirm: re-enabling"),
        OperatorRequest::Command(OperatorCommand::Park) => accepted("park: parking, then exit"),
        OperatorRequest::Command(OperatorCommand::Signal) => accepted("signal?"),
        OperatorRequest::Speed(s) => OperatorReply::Accepted { detail: format!("speed scale {s}") },
        OperatorRequest::Teleop(c, _) => accepted(c.as_str()),
        OperatorRequest::HomeLeaders => accepted("home_leaders"),
        OperatorRequest::Record(c) => accepted(c.name()),
    }
}

/// A server with a fake main thread that answers `scripted` after `delay`, recording every request it acted on.
struct Fixture {
    dir: TempDir,
    server: Option<OperatorServer>,
    main: Option<JoinHandle<()>>,
    seen: Arc<Mutex<Vec<OperatorRequest>>>,
}

impl Fixture {
    fn new(name: &str) -> Fixture {
        Fixture::with(name, ServerOptions::default(), |_| Duration::ZERO)
    }

    fn with(name: &str, options: ServerOptions, delay: fn(&OperatorRequest) -> Duration) -> Fixture {
        let dir = TempDir::new(name);
        let (server, rx) = OperatorServer::bind_with(&dir.sock(), options).expect("bind the operator socket");
        let seen = Arc::new(Mutex::new(Vec::new()));
        let main = spawn_main(rx, Arc::clone(&seen), delay);
        Fixture { dir, server: Some(server), main: Some(main), seen }
    }

    fn path(&self) -> PathBuf {
        self.dir.sock()
    }

    fn server(&self) -> &OperatorServer {
        self.server.as_ref().expect("server")
    }

    fn seen(&self) -> Vec<OperatorRequest> {
        self.seen.lock().expect("seen").clone()
    }

    /// Waits until every connection thread has finished (so nothing more can reach the main thread).
    fn wait_idle(&self) {
        let deadline = Instant::now() + Duration::from_secs(5);
        while self.server().open_connections() > 0 {
            assert!(Instant::now() < deadline, "connections still open: {}", self.server().open_connections());
            thread::sleep(Duration::from_millis(5));
        }
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        // The server first: its channel's senders go, so the fake main thread's loop ends.
        drop(self.server.take());
        if let Some(main) = self.main.take() {
            let _ = main.join();
        }
    }
}

/// The main thread as the daemon runs it: take (claim) each request, act, answer. A request whose delay outlasts
/// the client's wait is not claimable any more, and is not acted on.
fn spawn_main(
    rx: Receiver<PendingRequest>,
    seen: Arc<Mutex<Vec<OperatorRequest>>>,
    delay: fn(&OperatorRequest) -> Duration,
) -> JoinHandle<()> {
    thread::spawn(move || {
        while let Ok(pending) = rx.recv() {
            thread::sleep(delay(&pending.request));
            if !pending.claim() {
                continue;
            }
            seen.lock().expect("seen").push(pending.request.clone());
            let reply = scripted(&pending.request);
            pending.answer(reply);
        }
    })
}

/// A raw client: write bytes, read reply lines.
struct Client {
    writer: UnixStream,
    reader: BufReader<UnixStream>,
}

impl Client {
    fn connect(path: &Path) -> Client {
        let writer = UnixStream::connect(path).expect("connect to the operator socket");
        writer.set_read_timeout(Some(Duration::from_secs(5))).expect("timeout");
        let reader = BufReader::new(writer.try_clone().expect("clone"));
        Client { writer, reader }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.writer.write_all(bytes).expect("write");
    }

    fn line(&mut self) -> String {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).expect("read a reply line");
        assert!(n > 0, "the server closed the connection instead of replying");
        assert!(line.ends_with('\n'), "a reply is one whole line: {line:?}");
        line.pop();
        line
    }

    fn ask(&mut self, request: &str) -> String {
        self.send(format!("{request}\n").as_bytes());
        self.line()
    }

    fn ask_json(&mut self, request: &str) -> Value {
        let line = self.ask(request);
        serde_json::from_str(&line).unwrap_or_else(|e| panic!("reply {line:?} is not JSON: {e}"))
    }

    /// True when the server has closed the connection (EOF, or reset).
    fn closed(&mut self) -> bool {
        let mut rest = Vec::new();
        match self.reader.read_to_end(&mut rest) {
            Ok(_) => rest.is_empty(),
            Err(e) => matches!(e.kind(), std::io::ErrorKind::ConnectionReset),
        }
    }
}

fn error_of(reply: &Value) -> &str {
    assert_eq!(reply["ok"], json!(false), "expected an error reply, got {reply}");
    reply["error"].as_str().unwrap_or_else(|| panic!("no error text in {reply}"))
}

#[test]
fn every_request_gets_its_reply_and_the_main_thread_sees_exactly_the_requests() {
    let fx = Fixture::new("every");
    let mut c = Client::connect(&fx.path());

    let status = c.ask_json(r#"{"cmd":"status"}"#);
    assert_eq!(status["ok"], json!(true));
    let back: StatusSnapshot = serde_json::from_value(status["status"].clone()).expect("status object");
    assert_eq!(back, snapshot());
    // The wire names the brief promises.
    assert_eq!(status["status"]["loop"]["tick_p99_us"], json!(180.0));
    assert_eq!(status["status"]["arms"]["left"]["q_rad"][4], json!(0.5));
    assert_eq!(status["status"]["arms"]["right"]["feedback_age_ms"], Value::Null);
    assert_eq!(status["status"]["protective_stop"]["reason"], json!("feedback_stale"));
    assert_eq!(status["status"]["chunk"]["rejected"], json!(2));

    assert_eq!(c.ask(r#"{"cmd":"start"}"#), r#"{"ok":true,"detail":"start: running the policy"}"#);
    assert_eq!(
        c.ask(r#"{"cmd":"stop"}"#),
        r#"{"ok":false,"error":"stop refused: the pair is Faulted; find the fault in the log, then `reset`"}"#
    );
    assert_eq!(c.ask(r#"{"cmd":"estop"}"#), r#"{"ok":true,"detail":"estop: firmware e-stop sent to both arms"}"#);
    assert_eq!(c.ask(r#"{"cmd":"reset"}"#), r#"{"ok":true,"detail":"reset: send `confirm` to re-enable"}"#);
    assert_eq!(c.ask(r#"{"cmd":"confirm"}"#), r#"{"ok":true,"detail":"confirm: re-enabling"}"#);
    assert_eq!(c.ask(r#" { "scale" : 0.5 , "cmd" : "speed" } "#), r#"{"ok":true,"detail":"speed scale 0.5"}"#);
    assert_eq!(c.ask(r#"{"cmd":"speed","scale":1}"#), r#"{"ok":true,"detail":"speed scale 1"}"#);
    assert_eq!(c.ask(r#"{"cmd":"speed","scale":0.1}"#), r#"{"ok":true,"detail":"speed scale 0.1"}"#);
    // Windows line ends and blank lines are tolerated (a blank line gets no reply: the next reply is park's).
    c.send(b"\n  \r\n{\"cmd\":\"park\"}\r\n");
    assert_eq!(c.line(), r#"{"ok":true,"detail":"park: parking, then exit"}"#);
    drop(c);
    fx.wait_idle();

    use OperatorCommand::*;
    let cmd = OperatorRequest::Command;
    assert_eq!(
        fx.seen(),
        vec![
            OperatorRequest::Status,
            cmd(Start),
            cmd(Stop),
            cmd(Estop),
            cmd(Reset),
            cmd(Confirm),
            OperatorRequest::Speed(0.5),
            OperatorRequest::Speed(1.0),
            OperatorRequest::Speed(0.1),
            cmd(Park),
        ]
    );
    let stats = fx.server().stats();
    assert_eq!((stats.requests, stats.malformed, stats.timeouts, stats.connections), (10, 0, 0, 1));
}

#[test]
fn garbage_lines_get_error_replies_and_never_reach_the_main_thread() {
    let fx = Fixture::new("garbage");
    let mut c = Client::connect(&fx.path());
    let cases: &[(&str, &str)] = &[
        ("hello", "bad JSON"),
        (r#"{"cmd":"status""#, "bad JSON"),
        ("[1,2]", "a request is a JSON object such as {\"cmd\":\"status\"}, not an array"),
        ("42", "not a number"),
        ("{}", "the request has no \"cmd\""),
        (r#"{"cmd":5}"#, "\"cmd\" must be a string"),
        (r#"{"cmd":"dance"}"#, "unknown command \"dance\"; expected one of status, start, stop"),
        (r#"{"cmd":"signal"}"#, "unknown command \"signal\""),
        (r#"{"cmd":"START"}"#, "unknown command \"START\""),
        (r#"{"cmd":"speed"}"#, "speed needs \"scale\", a number from 0.1 to 1.0"),
        (r#"{"cmd":"speed","scale":"fast"}"#, "\"scale\" must be a number from 0.1 to 1.0, not a string"),
        (r#"{"cmd":"speed","scale":null}"#, "not null"),
        (r#"{"cmd":"speed","scale":1.5}"#, "speed scale 1.5 is out of range"),
        (r#"{"cmd":"speed","scale":0.05}"#, "speed scale 0.05 is out of range"),
        (r#"{"cmd":"speed","scale":-1}"#, "out of range"),
        (r#"{"cmd":"speed","scale":1e999}"#, "bad JSON"),
        (r#"{"cmd":"start","now":true}"#, "unknown key \"now\" in a start request; it takes only \"cmd\""),
        (r#"{"cmd":"speed","scale":0.5,"x":1}"#, "unknown key \"x\" in a speed request"),
        (r#"{"cmd":"status"} {"cmd":"start"}"#, "bad JSON"),
        // Nesting past serde_json's recursion limit is an error, not a stack overflow.
        (&"[".repeat(4000), "recursion limit exceeded"),
    ];
    for (line, expected) in cases {
        let reply = c.ask_json(line);
        let error = error_of(&reply);
        assert!(error.contains(expected), "{line:?}: {error:?} should contain {expected:?}");
    }
    // The same connection still works.
    assert_eq!(c.ask_json(r#"{"cmd":"start"}"#)["ok"], json!(true));
    drop(c);
    fx.wait_idle();
    assert_eq!(fx.seen(), vec![OperatorRequest::Command(OperatorCommand::Start)]);
    assert_eq!(fx.server().stats().malformed, cases.len() as u64);
}

#[test]
fn non_utf8_gets_an_error_and_the_connection_goes_on() {
    let fx = Fixture::new("utf8");
    let mut c = Client::connect(&fx.path());
    c.send(b"{\"cmd\":\"st\xffart\"}\n");
    let reply: Value = serde_json::from_str(&c.line()).expect("JSON");
    assert!(error_of(&reply).contains("not UTF-8 text (bad byte at offset 10)"), "{reply}");
    c.send(b"\xc3\x28\n");
    assert!(error_of(&serde_json::from_str(&c.line()).expect("JSON")).contains("not UTF-8"));
    assert_eq!(c.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    drop(c);
    fx.wait_idle();
    assert_eq!(fx.seen(), vec![OperatorRequest::Status]);
}

#[test]
fn an_over_long_line_is_answered_and_the_connection_closed_others_unaffected() {
    let fx = Fixture::new("long");
    // No newline at all: the cap stops the read, not the newline.
    let mut c = Client::connect(&fx.path());
    c.send(&vec![b'a'; 5000]);
    let reply: Value = serde_json::from_str(&c.line()).expect("JSON");
    assert!(error_of(&reply).contains("request line longer than 4096 bytes"), "{reply}");
    assert!(c.closed(), "the connection is closed after an over-long line");

    // Over-long with its newline in the same write: the same.
    let mut c = Client::connect(&fx.path());
    let mut long = br#"{"cmd":"start"}"#.to_vec();
    long.extend(vec![b' '; 4100]);
    long.push(b'\n');
    c.send(&long);
    assert!(error_of(&serde_json::from_str(&c.line()).expect("JSON")).contains("longer than 4096"));
    assert!(c.closed());

    // Exactly at the cap is fine.
    let mut c = Client::connect(&fx.path());
    let mut at_cap = br#"{"cmd":"status"}"#.to_vec();
    at_cap.resize(4096, b' ');
    at_cap.push(b'\n');
    c.send(&at_cap);
    assert_eq!(serde_json::from_str::<Value>(&c.line()).expect("JSON")["ok"], json!(true));
    drop(c);
    fx.wait_idle();
    assert_eq!(fx.seen(), vec![OperatorRequest::Status]);
}

#[test]
fn a_panic_answering_one_connection_ends_it_with_an_error_and_counts_it_others_go_on() {
    hvla_daemon::panic_guard::install_hook();
    let mut watch = hvla_daemon::panic_guard::PanicWatch::new();
    let options = ServerOptions { panic_on_line: Some(r#"{"cmd":"boom"}"#), ..ServerOptions::default() };
    let fx = Fixture::with("panic", options, |_| Duration::ZERO);
    let mut bystander = Client::connect(&fx.path());
    assert_eq!(bystander.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));

    let mut c = Client::connect(&fx.path());
    assert_eq!(c.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    let reply: Value = serde_json::from_str(&c.ask(r#"{"cmd":"boom"}"#)).expect("JSON");
    assert!(error_of(&reply).contains("the daemon failed answering this connection"), "{reply}");
    assert!(c.closed(), "the panicked connection is closed");
    assert_eq!(fx.server().stats().panics, 1);
    // The hook counted it, so `hvla run`'s main thread would raise thread_panicked (→ protective stop).
    assert!(watch.new_panics() >= 1);

    // The API goes on: the open connection and a new one are answered.
    assert_eq!(bystander.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    let mut after = Client::connect(&fx.path());
    assert_eq!(after.ask_json(r#"{"cmd":"start"}"#)["ok"], json!(true));
    drop((bystander, after));
    fx.wait_idle();
    assert_eq!(
        fx.seen(),
        vec![OperatorRequest::Status; 3]
            .into_iter()
            .chain([OperatorRequest::Command(OperatorCommand::Start)])
            .collect::<Vec<_>>()
    );
}

#[test]
fn a_client_that_disconnects_mid_line_has_sent_nothing() {
    let fx = Fixture::new("midline");
    {
        let mut c = UnixStream::connect(fx.path()).expect("connect");
        c.write_all(br#"{"cmd":"start"}"#).expect("write");
        c.write_all(br#"{"cmd":"sto"#).expect("write");
        // Dropped here: EOF with a partial line.
    }
    {
        // A half-close (write side only) with a partial line: also nothing, and no reply.
        let c = UnixStream::connect(fx.path()).expect("connect");
        (&c).write_all(br#"{"cmd":"estop"}"#).expect("write");
        c.shutdown(std::net::Shutdown::Write).expect("half-close");
        let mut rest = String::new();
        (&c).read_to_string(&mut rest).expect("read to EOF");
        assert_eq!(rest, "", "no reply to a line that never ended");
    }
    let mut c = Client::connect(&fx.path());
    assert_eq!(c.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    drop(c);
    fx.wait_idle();
    assert_eq!(fx.seen(), vec![OperatorRequest::Status], "the unfinished lines were not acted on");
}

#[test]
fn twenty_concurrent_clients_each_get_their_own_replies() {
    // The main thread takes a little time per request so requests from different clients interleave.
    let fx = Fixture::with("twenty", ServerOptions::default(), |_| Duration::from_millis(2));
    let path = fx.path();
    let barrier = Arc::new(Barrier::new(20));
    let clients: Vec<_> = (0..20)
        .map(|i| {
            let path = path.clone();
            let barrier = Arc::clone(&barrier);
            thread::spawn(move || {
                let mut c = Client::connect(&path);
                barrier.wait();
                let scale = f64::from(10 + i) / 100.0;
                let speed = c.ask(&format!(r#"{{"cmd":"speed","scale":{scale}}}"#));
                assert_eq!(speed, format!(r#"{{"ok":true,"detail":"speed scale {scale}"}}"#));
                assert_eq!(c.ask_json(r#"{"cmd":"status"}"#)["status"]["state"], json!("Running"));
                assert_eq!(c.ask(r#"{"cmd":"start"}"#), r#"{"ok":true,"detail":"start: running the policy"}"#);
                assert!(error_of(&c.ask_json("nonsense")).contains("bad JSON"));
            })
        })
        .collect();
    for client in clients {
        client.join().expect("a client's assertions failed");
    }
    fx.wait_idle();
    let seen = fx.seen();
    assert_eq!(seen.len(), 60);
    for i in 0..20 {
        let scale = f64::from(10 + i) / 100.0;
        assert_eq!(seen.iter().filter(|r| **r == OperatorRequest::Speed(scale)).count(), 1, "speed {scale}");
    }
    let stats = fx.server().stats();
    assert_eq!((stats.connections, stats.requests, stats.timeouts, stats.connections_refused), (20, 60, 0, 0));
}

#[test]
fn a_slow_main_thread_gets_the_timeout_reply_and_the_late_request_is_not_acted_on() {
    // Start takes the fake main thread 800 ms to get to; the client waits 500 ms.
    let fx = Fixture::with("slow", ServerOptions::default(), |r| match r {
        OperatorRequest::Command(OperatorCommand::Start) => Duration::from_millis(800),
        _ => Duration::ZERO,
    });
    let mut c = Client::connect(&fx.path());
    let t0 = Instant::now();
    let reply = c.ask(r#"{"cmd":"start"}"#);
    let waited = t0.elapsed();
    assert!(
        reply.starts_with(r#"{"ok":false,"error":"the daemon did not answer within 500 ms; "#),
        "timeout reply: {reply}"
    );
    assert!(reply.contains("nothing was done"), "{reply}");
    assert!(waited >= Duration::from_millis(480) && waited < Duration::from_secs(2), "waited {waited:?}");
    // Once the main thread catches up, the connection works again, and start was dropped unacted.
    thread::sleep(Duration::from_millis(400));
    assert_eq!(c.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    drop(c);
    fx.wait_idle();
    assert_eq!(fx.seen(), vec![OperatorRequest::Status]);
    assert_eq!(fx.server().stats().timeouts, 1);
}

#[test]
fn a_request_claimed_in_time_is_answered_even_when_the_answer_is_late() {
    let dir = TempDir::new("claimed");
    let (server, rx) = OperatorServer::bind(&dir.sock()).expect("bind");
    let main = thread::spawn(move || {
        while let Ok(pending) = rx.recv() {
            // Claimed at once (so the client is told to wait), the answer 700 ms later.
            assert!(pending.claim());
            thread::sleep(Duration::from_millis(700));
            pending.answer(OperatorReply::Accepted { detail: "late but done".to_owned() });
        }
    });
    let mut c = Client::connect(&dir.sock());
    assert_eq!(c.ask(r#"{"cmd":"park"}"#), r#"{"ok":true,"detail":"late but done"}"#);
    drop(c);
    drop(server);
    main.join().expect("main thread");
}

#[test]
fn a_main_thread_that_is_gone_or_drops_a_request_gives_an_error_reply() {
    let dir = TempDir::new("gone");
    let (server, rx) = OperatorServer::bind(&dir.sock()).expect("bind");
    // Drops each request unanswered.
    let main = thread::spawn(move || {
        if let Ok(pending) = rx.recv() {
            drop(pending);
        }
        // Then the main loop ends: the receiver goes.
    });
    let mut c = Client::connect(&dir.sock());
    let reply = c.ask_json(r#"{"cmd":"start"}"#);
    assert!(error_of(&reply).contains("dropped the request without answering"), "{reply}");
    main.join().expect("main thread");
    let reply = c.ask_json(r#"{"cmd":"status"}"#);
    assert!(error_of(&reply).contains("the daemon's main loop has ended"), "{reply}");
    // Malformed requests are still answered by the server alone.
    assert!(error_of(&c.ask_json("{")).contains("bad JSON"));
    drop(c);
    drop(server);
}

#[test]
fn take_requests_claims_waiting_requests_and_skips_abandoned_ones() {
    let dir = TempDir::new("take");
    let options = ServerOptions { answer_timeout: Duration::from_millis(100), ..ServerOptions::default() };
    let (server, rx) = OperatorServer::bind_with(&dir.sock(), options).expect("bind");
    let mut c = Client::connect(&dir.sock());
    // Nobody polls: the client gets the timeout (with the configured wait in it) ...
    let reply = c.ask_json(r#"{"cmd":"stop"}"#);
    assert!(error_of(&reply).starts_with("the daemon did not answer within 100 ms"), "{reply}");
    // ... and the request, still queued, is skipped by the next poll.
    assert_eq!(take_requests(&rx).count(), 0);
    // A fresh request sent from another thread is taken and answered.
    let path = dir.sock();
    let asker = thread::spawn(move || Client::connect(&path).ask(r#"{"cmd":"start"}"#));
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut answered = 0;
    while answered == 0 && Instant::now() < deadline {
        for pending in take_requests(&rx) {
            assert_eq!(pending.request, OperatorRequest::Command(OperatorCommand::Start));
            pending.answer(OperatorReply::Accepted { detail: "ok".to_owned() });
            answered += 1;
        }
        thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(asker.join().expect("asker"), r#"{"ok":true,"detail":"ok"}"#);
    drop(c);
    drop(server);
}

#[test]
fn the_socket_has_mode_0600_and_no_temporary_file_is_left() {
    let fx = Fixture::new("mode");
    let meta = fs::symlink_metadata(fx.path()).expect("socket file");
    assert!(meta.file_type().is_socket());
    assert_eq!(meta.permissions().mode() & 0o7777, 0o600);
    let entries: Vec<_> = fs::read_dir(&fx.dir.0).expect("dir").map(|e| e.expect("entry").file_name()).collect();
    assert_eq!(entries, vec![std::ffi::OsString::from("hvla.sock")], "only the socket is left in the directory");
    assert_eq!(fx.server().path(), fx.path());
}

#[test]
fn a_live_socket_is_refused_a_stale_one_replaced_and_other_files_left_alone() {
    let fx = Fixture::new("live");
    let err = OperatorServer::bind(&fx.path()).expect_err("a second server on a live socket");
    assert!(matches!(err, OperatorError::AlreadyRunning(_)), "{err:?}");
    let text = err.to_string();
    assert!(text.starts_with("another hvla is running (it answers on "), "{text}");
    assert!(text.contains(&fx.path().display().to_string()), "{text}");
    // The first one still serves.
    assert_eq!(Client::connect(&fx.path()).ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));

    // Stale: a socket file nobody listens on (std leaves the file when a listener is dropped).
    let dir = TempDir::new("stale");
    drop(UnixListener::bind(dir.sock()).expect("bind a listener"));
    assert!(fs::symlink_metadata(dir.sock()).expect("stale file").file_type().is_socket());
    assert!(UnixStream::connect(dir.sock()).is_err(), "nobody listens");
    let (server, rx) = OperatorServer::bind(&dir.sock()).expect("a stale socket is replaced");
    let seen = Arc::new(Mutex::new(Vec::new()));
    let main = spawn_main(rx, Arc::clone(&seen), |_| Duration::ZERO);
    assert_eq!(
        Client::connect(&dir.sock()).ask(r#"{"cmd":"start"}"#),
        r#"{"ok":true,"detail":"start: running the policy"}"#
    );
    assert_eq!(fs::symlink_metadata(dir.sock()).expect("socket").permissions().mode() & 0o777, 0o600);
    drop(server);
    main.join().expect("main");

    // Not a socket: refused, untouched.
    let dir = TempDir::new("file");
    fs::write(dir.sock(), "precious").expect("write");
    let err = OperatorServer::bind(&dir.sock()).expect_err("a regular file is not replaced");
    assert!(matches!(err, OperatorError::NotASocket(_)), "{err:?}");
    assert!(err.to_string().contains("exists and is not a socket; it was left alone"), "{err}");
    assert_eq!(fs::read_to_string(dir.sock()).expect("read"), "precious");
}

#[test]
fn bind_errors_say_what_to_do() {
    let dir = TempDir::new("errors");
    let err = OperatorServer::bind(&dir.0.join("no/such/dir/hvla.sock")).expect_err("missing directory");
    assert!(matches!(err, OperatorError::NoDirectory(_)), "{err:?}");
    assert!(err.to_string().contains("does not exist; create it or choose another --socket PATH"), "{err}");

    let long = dir.0.join(format!("{}.sock", "x".repeat(120)));
    let err = OperatorServer::bind(&long).expect_err("too long");
    assert!(matches!(err, OperatorError::PathTooLong { .. }), "{err:?}");
    assert!(err.to_string().contains("longer than a Unix socket allows (107)"), "{err}");
    assert!(fs::read_dir(&dir.0).expect("dir").next().is_none(), "nothing left behind");
}

#[test]
fn dropping_the_server_closes_connections_and_removes_the_file() {
    let dir = TempDir::new("drop");
    let (server, rx) = OperatorServer::bind(&dir.sock()).expect("bind");
    let seen = Arc::new(Mutex::new(Vec::new()));
    let main = spawn_main(rx, seen, |_| Duration::ZERO);
    let mut idle = Client::connect(&dir.sock());
    assert_eq!(idle.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    let t0 = Instant::now();
    drop(server);
    assert!(t0.elapsed() < Duration::from_secs(1), "drop took {:?}", t0.elapsed());
    assert!(idle.closed(), "an idle client is disconnected");
    assert!(fs::symlink_metadata(dir.sock()).is_err(), "the socket file is removed");
    main.join().expect("the main thread's loop ends when the server goes");

    // A file someone else put at the path meanwhile is not ours to remove.
    let (server, _rx) = OperatorServer::bind(&dir.sock()).expect("bind again");
    fs::remove_file(dir.sock()).expect("remove by hand");
    fs::write(dir.sock(), "someone else's").expect("write");
    drop(server);
    assert_eq!(fs::read_to_string(dir.sock()).expect("still there"), "someone else's");
}

#[test]
fn an_idle_connection_is_closed_and_the_number_of_connections_is_bounded() {
    let options =
        ServerOptions { idle_timeout: Duration::from_millis(300), max_connections: 2, ..ServerOptions::default() };
    let fx = Fixture::with("bounded", options, |_| Duration::ZERO);
    let mut a = Client::connect(&fx.path());
    let mut b = Client::connect(&fx.path());
    // A round trip each, so both are surely being served.
    assert_eq!(a.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    assert_eq!(b.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
    let mut third = Client::connect(&fx.path());
    let reply: Value = serde_json::from_str(&third.line()).expect("JSON");
    assert!(error_of(&reply).contains("too many operator connections (2 open)"), "{reply}");
    assert!(third.closed());
    assert_eq!(fx.server().stats().connections_refused, 1);

    // Idle for longer than the timeout: told so, and closed; the slots free up.
    let t0 = Instant::now();
    let reply: Value = serde_json::from_str(&a.line()).expect("JSON");
    assert!(error_of(&reply).contains("no request for 0.3 s; closing the connection"), "{reply}");
    assert!(t0.elapsed() < Duration::from_secs(2));
    assert!(a.closed());
    let _ = b.line();
    fx.wait_idle();
    let mut again = Client::connect(&fx.path());
    assert_eq!(again.ask_json(r#"{"cmd":"status"}"#)["ok"], json!(true));
}

#[test]
fn the_default_socket_path_comes_from_xdg_runtime_dir() {
    assert_eq!(
        socket_path_from(Some("/run/user/1000".as_ref())).expect("path"),
        PathBuf::from("/run/user/1000/hvla.sock")
    );
    for unusable in [None, Some(""), Some("relative/dir")] {
        let err = socket_path_from(unusable.map(AsRef::as_ref)).expect_err("no default path");
        let text = err.to_string();
        assert!(text.contains("XDG_RUNTIME_DIR") && text.contains("--socket PATH"), "{text}");
    }
}

#[test]
fn an_arm_status_takes_the_largest_tracking_error() {
    let q_cmd = [0.1, 0.2, 0.3, 0.0, 0.0, 0.0];
    let q_meas = [0.1, 0.25, 0.28, 0.0, -0.01, 0.0];
    let arm = ArmStatus::from_joints(&q_cmd, &q_meas, Some(2.0));
    assert!((arm.tracking_error_rad - 0.05).abs() < 1e-12, "{arm:?}");
    assert_eq!(arm.q_rad, q_meas);
    let mut bad = q_meas;
    bad[5] = f64::NAN;
    assert!(ArmStatus::from_joints(&q_cmd, &bad, None).tracking_error_rad.is_nan());
    // A NaN is written as null, never as invalid JSON.
    let line = OperatorReply::Status(StatusSnapshot {
        arms: ArmsStatus { left: ArmStatus::from_joints(&q_cmd, &bad, None), ..ArmsStatus::default() },
        ..StatusSnapshot::default()
    })
    .to_line();
    let value: Value = serde_json::from_str(&line).expect("valid JSON");
    assert_eq!(value["status"]["arms"]["left"]["tracking_error_rad"], Value::Null);
}

#[test]
fn requests_round_trip_through_their_lines() {
    let requests = [
        OperatorRequest::Status,
        OperatorRequest::Command(OperatorCommand::Start),
        OperatorRequest::Command(OperatorCommand::Stop),
        OperatorRequest::Command(OperatorCommand::Estop),
        OperatorRequest::Command(OperatorCommand::Reset),
        OperatorRequest::Command(OperatorCommand::Confirm),
        OperatorRequest::Command(OperatorCommand::Park),
        OperatorRequest::Speed(0.25),
        OperatorRequest::Teleop(TeleopCommand::Align, None),
        OperatorRequest::Teleop(TeleopCommand::Align, Some(0)),
        OperatorRequest::Teleop(TeleopCommand::Engage, Some(1)),
        OperatorRequest::Teleop(TeleopCommand::Disengage, None),
        OperatorRequest::HomeLeaders,
        OperatorRequest::Record(EpisodeCommand::Start(None)),
        OperatorRequest::Record(EpisodeCommand::Start(Some("pick up the cup".into()))),
        OperatorRequest::Record(EpisodeCommand::Save),
        OperatorRequest::Record(EpisodeCommand::Discard),
        OperatorRequest::Record(EpisodeCommand::Rerecord),
        OperatorRequest::Record(EpisodeCommand::Next("stack the blocks".into())),
    ];
    for request in requests {
        let line = request.to_line();
        assert!(!line.contains('\n'));
        assert_eq!(OperatorRequest::parse_line(&line), Ok(request), "{line}");
    }
    assert_eq!(OperatorRequest::Speed(0.5).to_line(), r#"{"cmd":"speed","scale":0.5}"#);
    assert_eq!(OperatorRequest::Teleop(TeleopCommand::Align, Some(1)).to_line(), r#"{"cmd":"align","arm":"right"}"#);
    // A bad arm or an extra key is named.
    let e = OperatorRequest::parse_line(r#"{"cmd":"align","arm":"middle"}"#).unwrap_err();
    assert!(e.contains("\"left\" or \"right\""), "{e}");
    let e = OperatorRequest::parse_line(r#"{"cmd":"home_leaders","arm":"left"}"#).unwrap_err();
    assert!(e.contains("unknown key \"arm\""), "{e}");
    // Signal is the daemon's own, not a protocol command.
    let signal = OperatorRequest::Command(OperatorCommand::Signal).to_line();
    assert!(OperatorRequest::parse_line(&signal).is_err());
}

fn ctl(args: &[&str], socket: Option<&Path>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_hvla"));
    cmd.arg("ctl");
    if let Some(socket) = socket {
        cmd.arg("--socket").arg(socket);
    }
    cmd.args(args).output().expect("run hvla ctl")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

#[test]
fn hvla_ctl_prints_replies_and_exits_by_outcome() {
    let fx = Fixture::new("ctl");
    let path = fx.path();

    let out = ctl(&["status"], Some(&path));
    assert_eq!(out.status.code(), Some(0), "stderr: {}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.lines().count() > 10, "status is pretty-printed: {stdout}");
    let status: StatusSnapshot = serde_json::from_str(&stdout).expect("status JSON");
    assert_eq!(status, snapshot());

    let out = ctl(&["start"], Some(&path));
    assert_eq!(out.status.code(), Some(0), "stderr: {}", text(&out.stderr));
    assert_eq!(text(&out.stdout), "start: running the policy\n");

    let out = ctl(&["speed", "0.5"], Some(&path));
    assert_eq!(out.status.code(), Some(0), "stderr: {}", text(&out.stderr));
    assert_eq!(text(&out.stdout), "speed scale 0.5\n");

    // Refused by the main thread: the reason on stderr, exit 1.
    let out = ctl(&["stop"], Some(&path));
    assert_eq!(out.status.code(), Some(1));
    assert!(out.stdout.is_empty());
    assert_eq!(
        text(&out.stderr),
        "hvla ctl: stop refused: the pair is Faulted; find the fault in the log, then `reset`\n"
    );

    // Refused by the server (out of range): exit 1, nothing reaches the main thread.
    let out = ctl(&["speed", "1.5"], Some(&path));
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("speed scale 1.5 is out of range"), "{}", text(&out.stderr));
    let out = ctl(&["speed", "-1"], Some(&path));
    assert_eq!(out.status.code(), Some(1));
    assert!(text(&out.stderr).contains("speed scale -1 is out of range"), "{}", text(&out.stderr));

    // --socket after the subcommand works too.
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["ctl", "park", "--socket"])
        .arg(&path)
        .output()
        .expect("run hvla ctl");
    assert_eq!(out.status.code(), Some(0), "stderr: {}", text(&out.stderr));
    assert_eq!(text(&out.stdout), "park: parking, then exit\n");

    fx.wait_idle();
    assert_eq!(
        fx.seen(),
        vec![
            OperatorRequest::Status,
            OperatorRequest::Command(OperatorCommand::Start),
            OperatorRequest::Speed(0.5),
            OperatorRequest::Command(OperatorCommand::Stop),
            OperatorRequest::Command(OperatorCommand::Park),
        ]
    );
}

#[test]
fn hvla_ctl_uses_xdg_runtime_dir_and_exits_2_without_a_server() {
    let fx = Fixture::new("ctlxdg");
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["ctl", "confirm"])
        .env("XDG_RUNTIME_DIR", &fx.dir.0)
        .output()
        .expect("run hvla ctl");
    assert_eq!(out.status.code(), Some(0), "stderr: {}", text(&out.stderr));
    assert_eq!(text(&out.stdout), "confirm: re-enabling\n");

    // Nothing listens: exit 2, the path tried and the hint.
    let dir = TempDir::new("ctlnone");
    let out = ctl(&["status"], Some(&dir.sock()));
    assert_eq!(out.status.code(), Some(2));
    let stderr = text(&out.stderr);
    assert!(stderr.contains(&format!("cannot connect to the operator socket {}", dir.sock().display())), "{stderr}");
    assert!(stderr.contains("is `hvla run` running?"), "{stderr}");
    assert!(out.stdout.is_empty());

    // A stale socket file (nobody listening) is the same.
    drop(UnixListener::bind(dir.sock()).expect("bind"));
    let out = ctl(&["start"], Some(&dir.sock()));
    assert_eq!(out.status.code(), Some(2), "{}", text(&out.stderr));

    // No XDG_RUNTIME_DIR and no --socket: exit 2, and what to do.
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["ctl", "status"])
        .env_remove("XDG_RUNTIME_DIR")
        .output()
        .expect("run hvla ctl");
    assert_eq!(out.status.code(), Some(2));
    let stderr = text(&out.stderr);
    assert!(stderr.contains("XDG_RUNTIME_DIR is not set") && stderr.contains("--socket PATH"), "{stderr}");
}
