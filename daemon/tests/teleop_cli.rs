//! `hvla teleop` end to end on the wall clock: the built-in demo (in-process simulated arms and leaders) enables,
//! aligns both followers to their leaders, follows them, answers `hvla ctl` (status with each arm's teleop state,
//! `disengage left`), and on SIGINT parks, disables and exits 0. Passive shared-bus listening sends nothing.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};

fn socket_path(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("hvla-teleop-cli-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join("hvla.sock")
}

fn ctl(socket: &std::path::Path, args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_hvla")).arg("ctl").arg("--socket").arg(socket).args(args).output().expect("ctl")
}

#[test]
fn the_teleop_demo_aligns_follows_answers_ctl_and_parks_on_sigint() {
    let socket = socket_path("demo");
    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["teleop", "--no-rt", "--socket"])
        .arg(&socket)
        .current_dir(std::env::temp_dir())
        .env("HVLA_LOG_FORMAT", "text")
        .stderr(Stdio::piped())
        .spawn()
        .expect("hvla teleop runs");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = Vec::new();
    let mut status = None;
    let mut disengage = None;
    let mut signalled = false;
    for line in BufReader::new(stderr).lines() {
        let line = line.expect("utf-8 stderr");
        if status.is_none() && line.contains("teleop left: engaged") {
            status = Some(ctl(&socket, &["status"]));
            disengage = Some(ctl(&socket, &["disengage", "left"]));
        }
        if !signalled && line.contains("teleop left: disengaged") {
            // SAFETY: kill(2) with a valid pid of our own child and SIGINT; no memory is involved.
            let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
            assert_eq!(rc, 0);
            signalled = true;
        }
        lines.push(line);
    }
    let code = child.wait().expect("exit").code();
    let all = lines.join("\n");
    assert_eq!(code, Some(0), "{all}");
    for expected in [
        "hvla teleop: pre-flight",
        "teleop: engage within 0.1 rad, align ≤ 0.3 rad/s",
        "teleop demo: aligning both followers",
        "teleop left: aligning",
        "teleop left: engaged",
        "teleop left: disengaged (operator)",
        "Parking → Disabled (none, parked)",
        "hvla teleop: summary",
        "exit 0: arms parked and disabled",
    ] {
        assert!(all.contains(expected), "missing {expected:?} in:\n{all}");
    }
    let status = status.expect("status asked");
    assert_eq!(status.status.code(), Some(0), "{}", String::from_utf8_lossy(&status.stderr));
    let json: serde_json::Value = serde_json::from_slice(&status.stdout).expect("status is JSON");
    assert!(json["teleop"]["left"]["state"].is_string(), "{json}");
    assert!(json["teleop"]["left"]["leader_age_ms"].is_number(), "{json}");
    let d = disengage.expect("disengage sent");
    assert_eq!(d.status.code(), Some(0), "{}", String::from_utf8_lossy(&d.stderr));
    assert!(String::from_utf8_lossy(&d.stdout).contains("disengage for the left arm"), "{d:?}");
}

#[test]
fn passive_listening_on_shared_buses_says_safety_does_not_apply_and_sends_nothing() {
    let dir = std::env::temp_dir().join(format!("hvla-teleop-passive-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).expect("write");
    let config = format!(
        "{}\n[teleop]\ntopology = \"shared_bus\"\n\n[mock.left_leader]\nhold_q_rad = [0.2, 0.4, -0.3, 0.0, 0.0, 0.0]\n",
        hvla_daemon::config::DEFAULT_CONFIG_TOML
    );
    let path = dir.join("passive.toml");
    std::fs::write(&path, config).expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["teleop", "--duration-s", "1.5"])
        .arg(&path)
        .env("HVLA_LOG_FORMAT", "text")
        .output()
        .expect("hvla teleop runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("hvla sends NOTHING here"), "{stderr}");
    assert!(stderr.contains("do NOT apply"), "{stderr}");
    assert!(stderr.contains("left: leader states"), "{stderr}");
    assert!(stderr.contains("hvla sent 0 frames"), "{stderr}");
    // The left leader (held at J1 = 0.2) was heard on the shared bus.
    assert!(!stderr.contains("left: leader states 0,"), "{stderr}");
    let _ = std::fs::remove_dir_all(&dir);
}
