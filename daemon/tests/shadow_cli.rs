//! Shadow mode end to end: `hvla run --shadow` runs the demo policy against a simulated twin while the "real" arms
//! (another hil_mock, `hvla mock --listen` over socketcand on 127.0.0.1) receive no frame at all — `hvla can dump`
//! on their buses sees only their own feedback — and do not move.

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

#[test]
fn shadow_drives_a_twin_and_sends_the_real_arms_nothing() {
    let mut mock = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["mock", "--listen", "127.0.0.1:0", "--duration-s", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start hvla mock");
    let mut line = String::new();
    BufReader::new(mock.stdout.take().expect("stdout")).read_line(&mut line).expect("its address");
    let addr = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("first line {line:?}")).to_string();

    let dir = std::env::temp_dir().join(format!("hvla-shadow-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    std::fs::write(dir.join("calibration.toml"), hvla_daemon::config::DEFAULT_CALIBRATION_TOML).expect("write");
    let config = hvla_daemon::config::DEFAULT_CONFIG_TOML.replace(
        "left = \"mem:left\"\nright = \"mem:right\"",
        &format!("left = \"socketcand://{addr}/can_left\"\nright = \"socketcand://{addr}/can_right\""),
    );
    assert!(config.contains(&format!("socketcand://{addr}/can_left")), "the default config has a [buses] table");
    std::fs::write(dir.join("shadow.toml"), &config).expect("write");

    // Everything on the real left bus while the shadow runs.
    let dump = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["can", "dump", &format!("socketcand://{addr}/can_left"), "--duration-s", "12"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("hvla can dump");
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["run", "--no-rt", "--shadow", "--duration-s", "8"])
        .arg(dir.join("shadow.toml"))
        .arg("--socket")
        .arg(dir.join("hvla.sock"))
        .env("HVLA_LOG_FORMAT", "text")
        .output()
        .expect("hvla run --shadow");
    let stderr = String::from_utf8_lossy(&out.stderr);
    let dumped = dump.wait_with_output().expect("dump ends");
    let _ = mock.kill();
    let _ = mock.wait();
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    for expected in [
        "shadow mode: the real arms are listened to and sent nothing",
        "Holding → Running",
        "demo: left",
        "shadow: the real arms got 0 frames from hvla",
    ] {
        assert!(stderr.contains(expected), "missing {expected:?} in:\n{stderr}");
    }
    // The twin moved (the demo ran on it) while the real arms held still.
    let summary = stderr.lines().find(|l| l.contains("shadow: the real arms got")).expect("shadow summary");
    let moved: Vec<f64> =
        summary.split_whitespace().filter_map(|w| w.parse::<f64>().ok()).collect::<Vec<_>>()[3..].to_vec();
    assert!(moved.iter().all(|m| *m < 1e-3), "the real arms moved: {summary}");
    // Nothing but the arm's own feedback on its bus: no command ID (0x1xx, 0x4xx) from anyone.
    let frames: Vec<serde_json::Value> =
        String::from_utf8_lossy(&dumped.stdout).lines().filter_map(|l| serde_json::from_str(l).ok()).collect();
    assert!(frames.len() > 1000, "the dump saw only {} frames", frames.len());
    let commands: Vec<&str> = frames
        .iter()
        .filter_map(|f| f["id"].as_str())
        .filter(|id| id.starts_with("0x1") || id.starts_with("0x4"))
        .collect();
    assert!(commands.is_empty(), "frames sent to the real arm: {commands:?}");
    let _ = std::fs::remove_dir_all(&dir);
}
