//! The socketcand server over a wall-clock world on loopback: the exact protocol on a raw socket, hvla's own client driving an arm, several clients per bus, malformed lines.

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hvla_drivers::arm::FollowerFeedback;
use hvla_drivers::arm::commands::{TxBatch, enable_all, mode_move_j, push_joint_targets};
use hvla_drivers::bus::socketcand::{SocketcandOptions, connect};
use hvla_drivers::bus::{Bus, BusOpenError, BusState, ThreadedBus};
use hvla_drivers::protocol::{FirmwareProfile, FirmwareVersion, Frame};
use hvla_drivers::time::{Clock, MonotonicClock};
use hvla_hil_mock::faults::{ArmName, FaultSchedule};
use hvla_hil_mock::socketcand_server::{MockServer, ServerOptions};
use hvla_hil_mock::world::{World, WorldConfig};

/// Upper bound for anything to happen; reached only when something is broken.
const PATIENCE: Duration = Duration::from_secs(20);

fn start(options: ServerOptions) -> MockServer {
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
    let world = World::new(WorldConfig::default(), clock.clone(), FaultSchedule::default());
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    MockServer::start(world, clock, listener, Duration::from_millis(1), options).unwrap()
}

fn client(server: &MockServer, channel: &str) -> Result<ThreadedBus, BusOpenError> {
    connect("127.0.0.1", server.local_addr().port(), channel, Arc::new(MonotonicClock), &SocketcandOptions::default())
}

/// A socketcand connection read message by message.
struct Raw {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Raw {
    fn connect(server: &MockServer) -> Raw {
        let stream = TcpStream::connect(server.local_addr()).unwrap();
        stream.set_read_timeout(Some(PATIENCE)).unwrap();
        Raw { stream, buf: Vec::new() }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.stream.write_all(bytes).unwrap();
    }

    /// The next `< … >` message, whole (bytes outside messages are a test failure: the server
    /// never sends any).
    fn next(&mut self) -> String {
        let deadline = Instant::now() + PATIENCE;
        loop {
            if let Some(end) = self.buf.iter().position(|&b| b == b'>') {
                let msg: Vec<u8> = self.buf.drain(..=end).collect();
                let text = String::from_utf8(msg).unwrap();
                assert!(text.starts_with("< "), "bytes outside a message: {text:?}");
                return text;
            }
            assert!(Instant::now() < deadline, "no message within {PATIENCE:?}; have {:?}", self.buf);
            let mut chunk = [0u8; 4096];
            let n = self.stream.read(&mut chunk).unwrap();
            assert!(n > 0, "the server closed the connection");
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }

    /// Exactly what the next read returns (the handshake replies come in reads of their own).
    fn read_once(&mut self) -> String {
        assert!(self.buf.is_empty());
        let mut chunk = [0u8; 4096];
        let n = self.stream.read(&mut chunk).unwrap();
        String::from_utf8(chunk[..n].to_vec()).unwrap()
    }
}

/// `< frame ID SECS.USECS HEX >` with ID exactly 3 upper-case hex digits and contiguous upper-case hex data.
fn parse_strict_frame(line: &str) -> Option<Frame> {
    let body = line.strip_prefix("< frame ")?.strip_suffix(" >")?;
    let mut parts = body.splitn(3, ' ');
    let (id, stamp, data) = (parts.next()?, parts.next()?, parts.next()?);
    let upper_hex = |s: &str| s.bytes().all(|b| b.is_ascii_digit() || (b'A'..=b'F').contains(&b));
    if id.len() != 3 || !upper_hex(id) || !upper_hex(data) || data.len() % 2 != 0 || data.len() > 16 {
        return None;
    }
    let (secs, micros) = stamp.split_once('.')?;
    if secs.is_empty() || !secs.bytes().all(|b| b.is_ascii_digit()) || micros.len() != 6 {
        return None;
    }
    let bytes: Vec<u8> =
        (0..data.len() / 2).map(|i| u8::from_str_radix(&data[2 * i..2 * i + 2], 16).unwrap()).collect();
    Frame::new(u32::from_str_radix(id, 16).ok()?, &bytes).ok()
}

#[test]
fn the_handshake_frames_and_errors_are_exactly_socketcand() {
    // A long hold: frames may only start because the client sent a command, never by timing.
    let server = start(ServerOptions { frame_hold: Duration::from_secs(60), ..Default::default() });
    let mut raw = Raw::connect(&server);
    assert_eq!(raw.read_once(), "< hi >");
    raw.send(b"< open can_nowhere >");
    let e = raw.next();
    assert!(e.starts_with("< error ") && e.contains("can_left, can_right, can_left_ld, can_right_ld"), "{e}");
    raw.send(b"< rawmode >");
    assert!(raw.next().contains("open a channel before rawmode"));
    raw.send(b"< open can_left >");
    assert_eq!(raw.read_once(), "< ok >");
    raw.send(b"< rawmode >");
    assert_eq!(raw.read_once(), "< ok >", "the rawmode reply comes alone, no frame in its segment");
    // Nothing follows until the client speaks again (the hold is 60 s; this waits 0.3 s).
    raw.stream.set_read_timeout(Some(Duration::from_millis(300))).unwrap();
    let mut probe = [0u8; 64];
    let quiet = matches!(raw.stream.read(&mut probe), Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut));
    assert!(quiet, "frames before the client's first command");
    raw.stream.set_read_timeout(Some(PATIENCE)).unwrap();

    // Malformed lines, then the firmware query as python-can writes it (1-digit lower-case bytes).
    raw.send(b"hello< bogus >< send 800 1 0 >< send 4af 8 1 0 0 0 0 0 0 0 >");
    let mut errors = Vec::new();
    let mut firmware_text = Vec::new();
    let mut ids = std::collections::BTreeSet::new();
    while firmware_text.len() < 88 {
        let msg = raw.next();
        if msg.starts_with("< error ") {
            errors.push(msg);
            continue;
        }
        let frame = parse_strict_frame(&msg).unwrap_or_else(|| panic!("not a strict socketcand frame: {msg:?}"));
        ids.insert(frame.id());
        if frame.id() == 0x4AF {
            firmware_text.extend_from_slice(frame.data());
        }
    }
    assert_eq!(errors.len(), 3, "{errors:?}");
    assert!(errors[0].contains("malformed input"), "{}", errors[0]);
    assert!(errors[1].contains("unknown command bogus"), "{}", errors[1]);
    assert!(errors[2].contains("above 7FF"), "{}", errors[2]);
    assert!(
        String::from_utf8_lossy(&firmware_text).contains("S-V1.8-6"),
        "{:?}",
        String::from_utf8_lossy(&firmware_text)
    );
    // The follower's 200 Hz feedback came with it.
    for id in [0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x251] {
        assert!(ids.contains(&id), "no 0x{id:03X} among {ids:X?}");
    }
    assert!(server.server().unwrap().stats().bad_messages >= 5);
}

fn wait_for(bus: &mut dyn Bus, what: &str, mut pred: impl FnMut(&Frame) -> bool) {
    let deadline = Instant::now() + PATIENCE;
    while Instant::now() < deadline {
        if let Some(rx) = bus.recv_timeout(Duration::from_millis(50))
            && pred(&rx.frame)
        {
            return;
        }
    }
    panic!("{what}: not seen within {PATIENCE:?}");
}

#[test]
fn our_client_drives_an_arm_while_other_clients_share_the_bus() {
    let server = start(ServerOptions::default());
    let profile = FirmwareProfile::SDK_DEFAULT;
    let mut a = client(&server, "can_left").unwrap();
    let mut b = client(&server, "can_left").unwrap();
    let mut raw = Raw::connect(&server);
    assert_eq!(raw.next(), "< hi >");
    raw.send(b"< open can_left >");
    assert_eq!(raw.next(), "< ok >");
    raw.send(b"< rawmode >");
    assert_eq!(raw.next(), "< ok >");

    // A frame from A reaches B and the raw client, with malformed lines from the raw client in between.
    let marker = Frame::new(0x7EE, &[1, 2, 3]).unwrap();
    raw.send(b"< send 7EE 9 >junk< frame 123 1.0 00 >");
    a.send(&marker).unwrap();
    wait_for(&mut b, "A's frame on B", |f| *f == marker);
    let mut errors = 0;
    loop {
        let msg = raw.next();
        if msg.starts_with("< error ") {
            errors += 1;
        } else if parse_strict_frame(&msg) == Some(marker) {
            break;
        }
    }
    // A never gets its own frame back (it would have come with B's copy; give it 0.2 s more).
    let until = Instant::now() + Duration::from_millis(200);
    while Instant::now() < until {
        if let Some(rx) = a.recv_timeout(Duration::from_millis(20)) {
            assert_ne!(rx.frame, marker, "a client saw its own frame");
        }
    }
    // The raw client's three bad lines were answered (and only on its connection).
    while errors < 3 {
        if raw.next().starts_with("< error ") {
            errors += 1;
        }
    }
    for bus in [&a, &b] {
        let c = bus.counters();
        assert_eq!((c.rx_malformed, c.error_frames), (0, 0), "{c:?}");
    }

    // A enables the arm and moves it in MOVE J; B watches the feedback.
    let target = [0.3, 0.6, -0.5, 0.2, 0.3, -0.4];
    let mut batch = TxBatch::new();
    let mut fb = FollowerFeedback::default();
    let deadline = Instant::now() + PATIENCE;
    let reached = loop {
        assert!(Instant::now() < deadline, "the arm did not reach {target:?}: {:?}", fb.joint_state());
        batch.clear();
        batch.push(enable_all()).unwrap();
        batch.push(mode_move_j(100).encode(&profile).unwrap()).unwrap();
        push_joint_targets(&mut batch, &target, &profile).unwrap();
        batch.send_all(&mut a).unwrap();
        let until = Instant::now() + Duration::from_millis(20);
        while let Some(rx) = b.recv_timeout(until.saturating_duration_since(Instant::now())) {
            let _ = fb.ingest(&rx, &profile);
        }
        if let Some(js) = fb.joint_state()
            && js.q_rad.iter().zip(&target).all(|(q, t)| (q - t).abs() < 1e-3)
        {
            break js;
        }
    };
    assert!(fb.all_joints_enabled_since(hvla_drivers::time::MonoTime::ZERO));
    {
        let world = server.world().lock().unwrap();
        let q = world.follower(ArmName::Left).unwrap().q_rad;
        for i in 0..6 {
            assert!(
                (q[i] - reached.q_rad[i]).abs() < 0.01,
                "J{}: world {} vs feedback {}",
                i + 1,
                q[i],
                reached.q_rad[i]
            );
        }
        assert_eq!(world.follower(ArmName::Right).unwrap().q_rad, [0.0; 6], "the other arm is on another bus");
    }
    assert!(fb.end_pose().is_some());
    let stats = server.server().unwrap().stats();
    assert!(stats.frames_from_clients > 10 && stats.connections == 3, "{stats}");
}

#[test]
fn every_channel_is_served_and_a_wrong_one_is_refused_by_name() {
    let server = start(ServerOptions::default());
    let mut fb = FollowerFeedback::default();
    let profile = FirmwareProfile::SDK_DEFAULT;
    let mut right = client(&server, "can_right").unwrap();
    right.send(&hvla_drivers::arm::commands::firmware_query()).unwrap();
    let deadline = Instant::now() + PATIENCE;
    while fb.firmware_version().is_none() {
        assert!(Instant::now() < deadline, "no firmware reply on can_right");
        if let Some(rx) = right.recv_timeout(Duration::from_millis(50)) {
            let _ = fb.ingest(&rx, &profile);
        }
    }
    assert_eq!(fb.firmware_version(), Some(FirmwareVersion::S_V1_8_6));
    // The leaders emit their control frames (0x155–0x157) on their own buses.
    for channel in ["can_left_ld", "can_right_ld"] {
        let mut leader = client(&server, channel).unwrap();
        wait_for(&mut leader, channel, |f| f.id() == 0x155);
    }
    let e = client(&server, "can_nowhere").unwrap_err();
    assert!(matches!(e, BusOpenError::ChannelRefused { .. }), "{e}");
    assert!(e.to_string().contains("can_left, can_right, can_left_ld, can_right_ld"), "{e}");
}

#[test]
fn shutting_the_server_down_takes_the_clients_down() {
    let server = start(ServerOptions::default());
    let mut a = client(&server, "can_left").unwrap();
    wait_for(&mut a, "feedback", |f| f.id() == 0x2A1);
    server.shutdown();
    let deadline = Instant::now() + PATIENCE;
    while a.state() != BusState::Down {
        assert!(Instant::now() < deadline, "the client did not notice the server went away");
        let _ = a.recv_timeout(Duration::from_millis(20));
    }
    assert!(a.last_error().unwrap().contains("closed the connection"), "{:?}", a.last_error());
}
