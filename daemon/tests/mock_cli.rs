//! `hvla mock` end to end on loopback: the printed address, `hvla can dump` against it, Ctrl-C, and what it refuses.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

/// Upper bound for anything to happen; reached only when something is broken.
const PATIENCE: Duration = Duration::from_secs(30);

fn wait(child: &mut Child, what: &str) -> std::process::ExitStatus {
    let deadline = Instant::now() + PATIENCE;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{what} did not end within {PATIENCE:?}");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn mock_prints_its_port_serves_can_dump_and_ends_on_ctrl_c() {
    let mut mock = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["mock", "--listen", "127.0.0.1:0", "--duration-s", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start hvla mock");
    let mut stdout = BufReader::new(mock.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let addr = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("first line {line:?}")).to_string();
    let port: u16 = addr.rsplit_once(':').unwrap().1.parse().unwrap();
    assert!(addr.starts_with("127.0.0.1:") && port != 0, "{addr}");

    let dump = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["can", "dump", &format!("socketcand://{addr}/can_left"), "--count", "40"])
        .output()
        .expect("run hvla can dump");
    assert!(dump.status.success(), "{}", String::from_utf8_lossy(&dump.stderr));
    let lines: Vec<Value> =
        String::from_utf8(dump.stdout).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 40);
    // The follower's feedback, decoded (a follower at rest, disabled, standby).
    assert!(lines.iter().all(|v| v.get("error").is_none()), "{lines:?}");
    assert!(lines.iter().any(|v| v["id"] == "0x2A5"), "{lines:?}");

    // Ctrl-C (SIGINT) ends it cleanly.
    let kill = Command::new("kill").args(["-INT", &mock.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let status = wait(&mut mock, "hvla mock after SIGINT");
    let mut stderr = String::new();
    mock.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert!(status.success(), "exit {status}; stderr:\n{stderr}");
    assert!(stderr.contains("serving can_left (left), can_right (right), can_left_ld (left_leader)"), "{stderr}");
    assert!(stderr.contains("stopped after") && stderr.contains("connections=1"), "{stderr}");
    let mut rest = String::new();
    stdout.read_to_string(&mut rest).unwrap();
    assert_eq!(rest, "", "stdout has only the listening line");
}

#[test]
fn mock_refuses_a_remote_address_and_a_bad_config_and_says_why() {
    let out = Command::new(env!("CARGO_BIN_EXE_hvla")).args(["mock", "--listen", "0.0.0.0:0"]).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not a loopback address") && stderr.contains("--allow-remote"), "{stderr}");

    let path = std::env::temp_dir().join(format!("hvla-mock-cli-{}.toml", std::process::id()));
    std::fs::File::create(&path)
        .unwrap()
        .write_all(b"seed = 1\n[left]\ninitial_q_rad = [0, 0, 0.5, 0, 0, 0]\n")
        .unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["mock", "--listen", "127.0.0.1:0", path.to_str().unwrap()])
        .output()
        .unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("left.initial_q_rad[2] = 0.5 is outside joint 3's firmware limits"), "{stderr}");
    assert!(out.stdout.is_empty(), "nothing on stdout when it does not listen");
}
