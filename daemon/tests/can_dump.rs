//! `hvla can dump` against a socketcand transcript server on loopback: the JSON lines it prints.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use hvla_daemon::can_tool::decode_line;
use hvla_drivers::protocol::FirmwareProfile;
use serde_json::Value;

/// Upper bound for anything to happen; reached only when something is broken.
const PATIENCE: Duration = Duration::from_secs(20);

/// Frames the server sends (as candump's ID#DATA, and as socketcand lines): more than --count.
const FRAMES: [(&str, &str); 4] = [
    ("2A5#00015F90FFFFFFFF", "< frame 2A5 1700000000.000001 00015F90FFFFFFFF >"),
    ("2A1#0100000000000000", "< frame 2A1 1700000000.000002 0100000000000000 >"),
    ("251#0064000003E8000A", "< frame 251 1700000000.000003 0064000003E8000A >"),
    ("2A6#0000000000000000", "< frame 2A6 1700000000.000004 0000000000000000 >"),
];

fn expect(s: &mut impl Read, want: &[u8]) {
    let mut got = vec![0u8; want.len()];
    s.read_exact(&mut got).expect("the client's handshake");
    assert_eq!(String::from_utf8_lossy(&got), String::from_utf8_lossy(want));
}

#[test]
fn dump_prints_the_decode_objects_with_receive_times() {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.set_read_timeout(Some(PATIENCE)).unwrap();
        s.write_all(b"< hi >").unwrap();
        expect(&mut s, b"< open can_left >");
        s.write_all(b"< ok >").unwrap();
        expect(&mut s, b"< rawmode >");
        // The last `< ok >` and the frames in one write.
        let mut stream = b"< ok >".to_vec();
        for (_, line) in FRAMES {
            stream.extend_from_slice(line.as_bytes());
        }
        s.write_all(&stream).unwrap();
        // Until the client hangs up (it exits after --count frames).
        let mut rest = Vec::new();
        let _ = s.read_to_end(&mut rest);
    });

    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["can", "dump", &format!("socketcand://127.0.0.1:{port}/can_left"), "--count", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start hvla");
    let deadline = Instant::now() + PATIENCE;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("hvla can dump did not end after --count 3");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut stdout = String::new();
    let mut stderr = String::new();
    child.stdout.take().unwrap().read_to_string(&mut stdout).unwrap();
    child.stderr.take().unwrap().read_to_string(&mut stderr).unwrap();
    assert!(status.success(), "exit {status}; stderr:\n{stderr}");
    server.join().unwrap();

    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), 3, "stdout:\n{stdout}");
    let mut last_t_s = 0.0;
    for (line, (candump, _)) in lines.iter().zip(FRAMES) {
        let mut got: Value = serde_json::from_str(line).unwrap();
        let t_s = got.as_object_mut().unwrap().remove("t_s").expect("t_s").as_f64().unwrap();
        // This host's monotonic clock, not the server's 1700000000 s stamps.
        assert!(t_s > 0.0 && t_s < 1.0e9 && t_s >= last_t_s, "t_s {t_s}");
        last_t_s = t_s;
        let want: Value = serde_json::from_str(&decode_line(candump, &FirmwareProfile::SDK_DEFAULT).unwrap()).unwrap();
        assert_eq!(got, want);
        assert!(line.starts_with("{\"t_s\":"), "{line}");
    }
    assert!(stderr.contains("state error_active"), "stderr:\n{stderr}");
    assert!(stderr.contains("counters rx_frames="), "stderr:\n{stderr}");
}

#[test]
fn dump_of_a_bus_nobody_serves_says_what_to_start() {
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let out = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(["can", "dump", &format!("socketcand://127.0.0.1:{port}/can_left"), "--count", "1"])
        .output()
        .expect("run hvla");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("hvla mock --listen"), "{stderr}");
}
