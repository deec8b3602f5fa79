//! The socketcand client against a transcript server on loopback: handshake, fragmentation, errors, TX bytes, loss.
//!
//! Each test starts a one-connection server on 127.0.0.1:0 that plays a list of steps (send these
//! bytes, expect exactly those bytes, close). Timeouts are upper bounds that only a broken build
//! reaches; nothing asserts how fast anything was.

use std::io::{Read, Write};
use std::net::TcpListener;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use hvla_drivers::bus::socketcand::{SocketcandOptions, connect};
use hvla_drivers::bus::{Bus, BusState, BusUrl, SendError, ThreadedBus, TimedFrame, open};
use hvla_drivers::protocol::Frame;
use hvla_drivers::time::{MonoTime, SimClock};

/// Upper bound for anything to happen; reached only when something is broken.
const PATIENCE: Duration = Duration::from_secs(10);

enum Step {
    /// Write these bytes in one `write`.
    Send(&'static [u8]),
    /// Write these bytes one `write` (one TCP segment: no Nagle) at a time.
    SendBytewise(&'static [u8]),
    /// Read exactly these bytes from the client.
    Expect(&'static [u8]),
    /// Close the connection.
    Close,
    /// Read until the client closes.
    WaitForClose,
}

use Step::*;

const HANDSHAKE: [Step; 5] =
    [Send(b"< hi >"), Expect(b"< open can_left >"), Send(b"< ok >"), Expect(b"< rawmode >"), Send(b"< ok >")];

/// Serves one connection; the thread's result is the first mismatch, if any.
fn serve(steps: Vec<Step>) -> (u16, JoinHandle<Result<(), String>>) {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a loopback port");
    let port = listener.local_addr().unwrap().port();
    let handle = std::thread::spawn(move || {
        let (mut s, _) = listener.accept().map_err(|e| e.to_string())?;
        s.set_nodelay(true).map_err(|e| e.to_string())?;
        s.set_read_timeout(Some(PATIENCE)).map_err(|e| e.to_string())?;
        for step in steps {
            match step {
                Send(bytes) => s.write_all(bytes).map_err(|e| e.to_string())?,
                SendBytewise(bytes) => {
                    for b in bytes {
                        s.write_all(std::slice::from_ref(b)).map_err(|e| e.to_string())?;
                        // Gives each byte its own read on the client side (usually; the test holds either way).
                        std::thread::sleep(Duration::from_micros(300));
                    }
                }
                Expect(want) => {
                    let mut got = vec![0u8; want.len()];
                    s.read_exact(&mut got)
                        .map_err(|e| format!("expecting {:?}: {e}", String::from_utf8_lossy(want)))?;
                    if got != want {
                        return Err(format!(
                            "expected {:?}, got {:?}",
                            String::from_utf8_lossy(want),
                            String::from_utf8_lossy(&got)
                        ));
                    }
                }
                Close => return Ok(()),
                WaitForClose => {
                    let mut sink = Vec::new();
                    s.read_to_end(&mut sink).map_err(|e| e.to_string())?;
                    if !sink.is_empty() {
                        return Err(format!("unexpected bytes from the client: {:?}", String::from_utf8_lossy(&sink)));
                    }
                    return Ok(());
                }
            }
        }
        Ok(())
    });
    (port, handle)
}

fn with_handshake(rest: impl IntoIterator<Item = Step>) -> Vec<Step> {
    HANDSHAKE.into_iter().chain(rest).collect()
}

const CLOCK_S: f64 = 42.0;

fn clock() -> Arc<SimClock> {
    SimClock::new(MonoTime::from_secs_f64(CLOCK_S))
}

fn client(port: u16, channel: &str) -> ThreadedBus {
    connect("127.0.0.1", port, channel, clock(), &SocketcandOptions::default())
        .expect("connect to the transcript server")
}

fn recv(bus: &mut dyn Bus) -> TimedFrame {
    bus.recv_timeout(PATIENCE).expect("a frame within the patience bound")
}

fn finish(server: JoinHandle<Result<(), String>>) {
    server.join().expect("server thread").expect("the server saw what it expected");
}

fn wait_until(what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + PATIENCE;
    while !cond() {
        assert!(Instant::now() < deadline, "never happened: {what}");
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn normal_handshake_through_the_url_then_frames_stamped_with_the_local_clock() {
    let (port, server) = serve(with_handshake([
        Send(b"< frame 2A1 1700000000.000001 0102030405060708 >"),
        Send(b"< frame 2A5 1700000000.005000 00015F90FFFFFFFF >"),
        WaitForClose,
    ]));
    let url: BusUrl = format!("socketcand://127.0.0.1:{port}/can_left").parse().unwrap();
    let mut bus = open(&url, clock(), None).expect("open the socketcand URL");
    assert_eq!(bus.name(), url.to_string());
    assert_eq!(bus.state(), BusState::ErrorActive);
    let a = recv(bus.as_mut());
    let b = recv(bus.as_mut());
    assert_eq!(a.frame, Frame::from_payload(0x2A1, [1, 2, 3, 4, 5, 6, 7, 8]));
    assert_eq!(b.frame, Frame::from_payload(0x2A5, [0x00, 0x01, 0x5F, 0x90, 0xFF, 0xFF, 0xFF, 0xFF]));
    // The (simulated) local clock, not the server's stamp.
    assert_eq!((a.rx_time, b.rx_time), (MonoTime::from_secs_f64(CLOCK_S), MonoTime::from_secs_f64(CLOCK_S)));
    assert_eq!(bus.counters().rx_frames, 2);
    drop(bus); // closes the connection: the server's WaitForClose ends
    finish(server);
}

#[test]
fn frames_coalesced_with_the_last_ok_are_not_lost() {
    let (port, server) = serve(vec![
        Send(b"< hi >"),
        Expect(b"< open can_left >"),
        Send(b"< ok >"),
        Expect(b"< rawmode >"),
        Send(b"< ok >< frame 2A1 1.000000 11 >< frame 2A2 1.000000 22 >"),
        WaitForClose,
    ]);
    let mut bus = client(port, "can_left");
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A1, &[0x11]).unwrap());
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A2, &[0x22]).unwrap());
    drop(bus);
    finish(server);
}

#[test]
fn a_server_that_sends_everything_at_once_still_completes_the_handshake() {
    // No gap at all: greeting, both replies and the first frame before the client said anything.
    let (port, server) = serve(vec![
        Send(b"< hi >< ok >< ok >< frame 2A1 1.000000 0102 >"),
        Expect(b"< open can_left >< rawmode >"),
        WaitForClose,
    ]);
    let mut bus = client(port, "can_left");
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A1, &[1, 2]).unwrap());
    drop(bus);
    finish(server);
}

#[test]
fn a_frame_split_byte_by_byte_arrives_whole() {
    let (port, server) = serve(with_handshake([
        SendBytewise(b"< frame 2A6 1700000000.123456 FFFF0000FFFF0000 >\n< frame 2A7 1.0 01 >"),
        WaitForClose,
    ]));
    let mut bus = client(port, "can_left");
    assert_eq!(recv(&mut bus).frame, Frame::from_payload(0x2A6, [0xFF, 0xFF, 0, 0, 0xFF, 0xFF, 0, 0]));
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A7, &[1]).unwrap());
    assert_eq!(bus.counters().rx_malformed, 0);
    drop(bus);
    finish(server);
}

#[test]
fn an_error_reply_to_open_names_the_channel() {
    let (port, server) =
        serve(vec![Send(b"< hi >"), Expect(b"< open can_nope >"), Send(b"< error could not open bus >"), Close]);
    let e = connect("127.0.0.1", port, "can_nope", clock(), &SocketcandOptions::default()).unwrap_err().to_string();
    assert!(e.contains("refused channel `can_nope`") && e.contains("could not open bus"), "{e}");
    assert!(e.contains(&format!("127.0.0.1:{port}")), "{e}");
    finish(server);
}

#[test]
fn malformed_lines_and_error_replies_are_counted_and_the_stream_goes_on() {
    let (port, server) = serve(with_handshake([
        Send(b"< frame 2A1 1.000000 XYZ >"),
        Send(b"garbage\r\n< frame 12345678 1.000000 00 >< frame 2A2 1.000000 01 >"),
        Send(b"< error bus error on can_left >"),
        Send(b"< frame 2A3 1.000000 02 >"),
        WaitForClose,
    ]));
    let mut bus = client(port, "can_left");
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A2, &[1]).unwrap());
    assert_eq!(recv(&mut bus).frame, Frame::new(0x2A3, &[2]).unwrap());
    // Counted in stream order, so they are final once 0x2A3 is here.
    let c = bus.counters();
    assert_eq!((c.rx_frames, c.rx_malformed, c.error_frames), (2, 3, 1), "{c:?}");
    assert_eq!(bus.state(), BusState::ErrorActive, "an error reply is not a lost connection");
    assert!(bus.last_error().unwrap().contains("bus error on can_left"));
    drop(bus);
    finish(server);
}

#[test]
fn send_lines_are_exactly_what_the_server_receives() {
    let (port, server) = serve(with_handshake([
        Expect(b"< send 151 8 01 01 64 00 00 00 00 00 >"),
        Expect(b"< send 4AF 1 01 >"),
        Expect(b"< send 00A 0 >"),
        WaitForClose,
    ]));
    let mut bus = client(port, "can_left");
    bus.send(&Frame::from_payload(0x151, [0x01, 0x01, 0x64, 0, 0, 0, 0, 0])).unwrap();
    bus.send(&Frame::new(0x4AF, &[0x01]).unwrap()).unwrap();
    bus.send(&Frame::new(0x00A, &[]).unwrap()).unwrap();
    wait_until("three frames written", || bus.counters().tx_frames == 3);
    assert_eq!(bus.counters().tx_dropped, 0);
    drop(bus);
    finish(server);
}

#[test]
fn a_closed_connection_puts_the_bus_down_with_the_reason() {
    let (port, server) = serve(with_handshake([Send(b"< frame 2A1 1.000000 01 >"), Close]));
    let mut bus = client(port, "can_left");
    assert_eq!(recv(&mut bus).frame.id(), 0x2A1);
    finish(server);
    wait_until("the bus is down", || bus.state() == BusState::Down);
    let reason = bus.last_error().expect("a reason");
    assert!(reason.contains("closed the connection") && reason.contains(&port.to_string()), "{reason}");
    assert_eq!(bus.send(&Frame::from_payload(0x150, [0; 8])), Err(SendError::NotSending(BusState::Down)));
    assert_eq!(bus.try_recv(), None);
}

#[test]
fn a_silent_server_times_out_with_a_hint() {
    let (port, server) = serve(vec![WaitForClose]);
    let options = SocketcandOptions { handshake_timeout: Duration::from_millis(200), ..SocketcandOptions::default() };
    let e = connect("127.0.0.1", port, "can_left", clock(), &options).unwrap_err().to_string();
    assert!(e.contains("did not greet within 0.2 s"), "{e}");
    assert!(e.contains("hvla mock --listen"), "{e}");
    finish(server);
}

#[test]
fn nothing_listening_says_what_to_start() {
    let port = {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    // Nothing accepts on the port now (the listener is gone).
    let e = connect("127.0.0.1", port, "can_left", clock(), &SocketcandOptions::default()).unwrap_err().to_string();
    assert!(e.contains(&format!("127.0.0.1:{port}")) && e.contains("hvla mock --listen"), "{e}");
}
