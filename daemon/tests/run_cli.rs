//! `hvla run` end to end, the README's main job: no CONFIG = in-process simulated arms and the demo policy; it
//! enables from the rest pose, runs the demo script once, parks, disables and exits 0.

use std::process::Command;
use std::sync::{Mutex, MutexGuard};

/// One wall-clock `hvla run` at a time: several at once on a 2-core CI machine (each with its simulated world,
/// camera renderer and policy threads, and no real-time priority) can starve one another's control loop past
/// `feedback_lost_s` — a real fault the supervisor is right to latch, but not what these tests are about.
static ONE_RUN_AT_A_TIME: Mutex<()> = Mutex::new(());

fn one_run_at_a_time() -> MutexGuard<'static, ()> {
    ONE_RUN_AT_A_TIME.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[test]
fn hvla_run_without_a_config_runs_the_demo_parks_and_exits_0() {
    let _serial = one_run_at_a_time();
    // --no-rt: the test machine may not grant SCHED_FIFO (without it the in-process run warns and goes on anyway).
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["run", "--no-rt"])
        .current_dir(std::env::temp_dir())
        .output()
        .expect("hvla runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "stderr:\n{stderr}");
    for expected in [
        "Disabled → Enabling",
        "Enabling → Holding",
        "Holding → Running",
        "demo: left Done, right Done",
        "Parking → Disabled (none, parked)",
        "hvla run: summary",
        "exit 0: arms parked and disabled",
    ] {
        assert!(stderr.contains(expected), "missing {expected:?} in:\n{stderr}");
    }
    assert!(!stderr.contains("Faulted"), "{stderr}");
    // Nothing on stdout: everything the operator reads is on stderr.
    assert!(out.stdout.is_empty(), "{}", String::from_utf8_lossy(&out.stdout));
}

#[test]
fn a_bad_config_is_refused_with_the_key_named() {
    let _serial = one_run_at_a_time();
    let dir = std::env::temp_dir().join(format!("hvla-run-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let path = dir.join("bad.toml");
    std::fs::write(&path, "[control]\ntick_hz = 200\nwobble = 1\n").expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_hvla")).args(["run", "--no-rt"]).arg(&path).output().expect("hvla runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("wobble"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn ctrl_c_parks_and_exits_0_the_same_way() {
    let _serial = one_run_at_a_time();
    use std::io::{BufRead, BufReader};
    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["run", "--no-rt"])
        .current_dir(std::env::temp_dir())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("hvla runs");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = Vec::new();
    let mut signalled = false;
    for line in BufReader::new(stderr).lines() {
        let line = line.expect("utf-8 stderr");
        // Once the policy runs, interrupt it as an operator would.
        if !signalled && line.contains("Holding → Running") {
            // SAFETY: kill(2) with a valid pid of our own child and SIGINT; no memory is involved.
            let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
            assert_eq!(rc, 0);
            signalled = true;
        }
        lines.push(line);
    }
    let status = child.wait().expect("hvla exits");
    let text = lines.join("\n");
    assert!(signalled, "never reached Running:\n{text}");
    assert_eq!(status.code(), Some(0), "{text}");
    assert!(text.contains("signal: shutting down"), "{text}");
    assert!(text.contains("Parking → Disabled (none, parked)"), "{text}");
    assert!(!text.contains("demo: left Done, right Done"), "the demo should have been cut short:\n{text}");
}

#[test]
fn hvla_ctl_drives_a_running_daemon_through_its_socket() {
    let _serial = one_run_at_a_time();
    use std::io::{BufRead, BufReader};
    let dir = std::env::temp_dir().join(format!("hvla-run-ctl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let socket = dir.join("hvla.sock");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["run", "--no-rt", "--hold-only", "--socket"])
        .arg(&socket)
        .current_dir(&dir)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("hvla runs");
    let stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let mut lines = stderr.lines();
    // Wait until it holds (the run script enables it; --hold-only keeps the policy off).
    let mut seen = Vec::new();
    for line in lines.by_ref() {
        let line = line.expect("utf-8");
        let holding = line.contains("Enabling → Holding");
        seen.push(line);
        if holding {
            break;
        }
    }
    assert!(seen.iter().any(|l| l.contains("operator API on")), "{seen:#?}");
    let ctl = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_hvla"))
            .arg("ctl")
            .arg("--socket")
            .arg(&socket)
            .args(args)
            .output()
            .expect("ctl")
    };
    let status = ctl(&["status"]);
    assert_eq!(status.status.code(), Some(0), "{}", String::from_utf8_lossy(&status.stderr));
    let json: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status is JSON");
    assert_eq!(json["state"], "Holding");
    assert!(json["arms"]["left"]["feedback_age_ms"].as_f64().is_some_and(|ms| ms < 50.0), "{json}");
    // The supervisor's refusal comes back with its reason.
    let reset = ctl(&["reset"]);
    assert_eq!(reset.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&reset.stderr).contains("reset refused"), "{reset:?}");
    assert_eq!(ctl(&["speed", "0.5"]).status.code(), Some(0));
    let park = ctl(&["park"]);
    assert_eq!(park.status.code(), Some(0), "{}", String::from_utf8_lossy(&park.stderr));
    assert!(String::from_utf8_lossy(&park.stdout).contains("park accepted"));
    let rest: Vec<String> = lines.map(|l| l.expect("utf-8")).collect();
    let status = child.wait().expect("exit");
    assert_eq!(status.code(), Some(0), "{rest:#?}");
    assert!(rest.iter().any(|l| l.contains("Parking → Disabled")), "{rest:#?}");
    assert!(!socket.exists(), "the socket file is removed at exit");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_out_of_range_speed_scale_is_refused_before_anything_starts() {
    let out =
        Command::new(env!("CARGO_BIN_EXE_hvla")).args(["run", "--no-rt", "--speed-scale", "2"]).output().expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("--speed-scale 2 is not allowed: expected 0.1 to 1.0"), "{stderr}");
    assert!(!stderr.contains("Enabling"), "nothing may start: {stderr}");
}

/// A panic in `hvla run`'s main loop (the test hook panics it 2 s in, while the demo runs): the pair stops
/// protectively with reason thread_panic, the flight recorder is written, the degraded loop still logs and honours
/// SIGTERM, and the arms park and disable (exit 0). The logs are JSON lines throughout (HVLA_LOG_FORMAT=json), the
/// panic hook's own message being the one plain-text exception.
#[test]
fn a_main_loop_panic_stops_protectively_records_and_still_parks_on_sigterm() {
    let _serial = one_run_at_a_time();
    use std::io::{BufRead, BufReader};
    let dir = std::env::temp_dir().join(format!("hvla-run-panic-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["run", "--no-rt", "--socket"])
        .arg(dir.join("hvla.sock"))
        .current_dir(&dir)
        .env(hvla_daemon::run_cmd::MAIN_LOOP_PANIC_VAR, "2.0")
        .env("HVLA_LOG_FORMAT", "json")
        .env("RUST_BACKTRACE", "0")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("hvla runs");
    let stderr = BufReader::new(child.stderr.take().expect("stderr"));
    let mut events: Vec<serde_json::Value> = Vec::new();
    let mut plain = Vec::new();
    let mut signalled = false;
    for line in stderr.lines() {
        let line = line.expect("utf-8");
        let Ok(event) = serde_json::from_str::<serde_json::Value>(&line) else {
            plain.push(line);
            continue;
        };
        for key in ["timestamp", "level", "target", "message"] {
            assert!(event.get(key).is_some(), "{key} missing in {event}");
        }
        if !signalled && event["from"] == "Stopping" && event["to"] == "Holding" {
            // SAFETY: kill(2) with a valid pid of our own child and SIGTERM; no memory is involved.
            assert_eq!(unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) }, 0);
            signalled = true;
        }
        events.push(event);
    }
    let status = child.wait().expect("exit");
    let dump = || format!("{events:#?}\nplain: {plain:#?}");
    assert!(signalled, "never stopped and held: {}", dump());
    assert_eq!(status.code(), Some(0), "{}", dump());
    // The only plain lines are the panic hook's (a blank line, its message and the backtrace note).
    assert!(plain.iter().any(|l| l.contains("test hook: HVLA_TEST_PANIC_MAIN_LOOP_S")), "{}", dump());
    assert!(
        plain
            .iter()
            .all(|l| l.is_empty() || l.starts_with("thread '") || l.starts_with("test hook") || l.starts_with("note:")),
        "{}",
        dump()
    );
    let transitions: Vec<(String, String, String)> = events
        .iter()
        .filter(|e| e.get("from").is_some())
        .map(|e| {
            let s = |k: &str| e[k].as_str().unwrap_or_default().to_owned();
            (s("from"), s("to"), s("reason"))
        })
        .collect();
    let position = |from: &str, to: &str, reason: &str| {
        transitions.iter().position(|t| (t.0.as_str(), t.1.as_str(), t.2.as_str()) == (from, to, reason))
    };
    let stop = position("Running", "Stopping", "thread_panic").unwrap_or_else(|| panic!("{transitions:#?}"));
    let park = position("Holding", "Parking", "signal").unwrap_or_else(|| panic!("{transitions:#?}"));
    let parked = position("Parking", "Disabled", "parked").unwrap_or_else(|| panic!("{transitions:#?}"));
    assert!(stop < park && park < parked, "{transitions:#?}");
    assert!(
        events
            .iter()
            .any(|e| e["level"] == "ERROR"
                && e["message"].as_str().is_some_and(|m| m.contains("the main loop panicked")))
    );
    // The summary and the pre-flight list come as events too.
    assert!(events.iter().any(|e| e["target"] == "hvla::report" && e["message"] == "hvla run: summary"));
    let recorded: Vec<_> = std::fs::read_dir(dir.join("flight_recorder"))
        .expect("the flight recorder directory")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    assert!(recorded.iter().any(|f| f.ends_with("-thread_panic.jsonl")), "{recorded:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
