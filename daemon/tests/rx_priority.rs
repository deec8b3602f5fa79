//! The RX thread of a threaded bus (socketcand over loopback) raised to SCHED_FIFO one below the control thread.
//!
//! Needs CAP_SYS_NICE (root in CI's container has it). Without it the test checks that the refusal names the
//! call and says how to grant the privilege, which is what `hvla run` prints before refusing real buses.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::Arc;
use std::time::Duration;

use hvla_daemon::config::Config;
use hvla_daemon::control::rt;
use hvla_drivers::bus::{BusUrl, open_with_link};
use hvla_drivers::time::MonotonicClock;

/// Plays socketcand's side of the handshake, then holds the connection until the client hangs up.
fn handshake_server() -> (u16, std::thread::JoinHandle<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    let server = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().unwrap();
        s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        for (send, expect) in [(&b"< hi >"[..], &b"< open can_left >"[..]), (b"< ok >", b"< rawmode >")] {
            s.write_all(send).unwrap();
            let mut got = vec![0u8; expect.len()];
            s.read_exact(&mut got).unwrap();
            assert_eq!(String::from_utf8_lossy(&got), String::from_utf8_lossy(expect));
        }
        s.write_all(b"< ok >").unwrap();
        let mut rest = Vec::new();
        let _ = s.read_to_end(&mut rest);
    });
    (port, server)
}

#[test]
fn rx_thread_runs_sched_fifo_one_below_the_control_thread() {
    let (port, server) = handshake_server();
    let url: BusUrl = format!("socketcand://127.0.0.1:{port}/can_left").parse().unwrap();
    let opened = open_with_link(&url, Arc::new(MonotonicClock), None).expect("socketcand handshake");
    let rx = opened.rx_thread.expect("a socketcand bus has an RX thread");
    assert_eq!(rt::thread_policy(rx).unwrap(), (libc::SCHED_OTHER, 0), "it starts as an ordinary thread");

    let priority = i32::from(Config::default_in_process().control.rx_priority());
    assert_eq!(priority, 79, "SPEC default: control 80, RX one below");
    match rt::raise_thread(rx, priority) {
        Ok(()) => assert_eq!(rt::thread_policy(rx).unwrap(), (libc::SCHED_FIFO, priority)),
        Err(e) => {
            let text = e.to_string();
            assert!(text.contains("pthread_setschedparam (bus RX thread)"), "{text}");
            assert!(text.contains("setcap cap_sys_nice"), "{text}");
            assert_eq!(rt::thread_policy(rx).unwrap(), (libc::SCHED_OTHER, 0), "a refusal changes nothing");
        }
    }
    drop(opened); // joins the RX and TX threads: the server then sees the hang-up
    server.join().unwrap();
}
