//! The leader reader on a scripted leader: assembly, emission rate, staleness and jumps.

use std::time::Duration;

use hvla_drivers::bus::{Bus, MemBus};
use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
use hvla_drivers::protocol::*;
use hvla_drivers::time::{Clock, MonoTime, SimClock};

fn leader_cycle(q: [f64; 6], stroke_m: f64) -> [Message; 5] {
    [
        Message::ModeControl(ModeControl {
            control_mode: ControlMode::CanCommand,
            move_mode: MoveMode::MoveJ,
            speed_pct: 100,
            follow_mode: FollowMode::Mit,
            ..Default::default()
        }),
        Message::JointTarget12(Joints12 { j1_rad: q[0], j2_rad: q[1] }),
        Message::JointTarget34(Joints34 { j3_rad: q[2], j4_rad: q[3] }),
        Message::JointTarget56(Joints56 { j5_rad: q[4], j6_rad: q[5] }),
        Message::GripperCommand(GripperCommand {
            stroke_m,
            effort_n_m: 1.0,
            code: GripperCode::Enable,
            set_zero: AeFlag::No,
        }),
    ]
}

#[test]
fn a_200_hz_leader_is_assembled_with_its_rate_and_jumps() {
    let clock = SimClock::new(MonoTime::from_nanos(1_000_000));
    let mut eps = MemBus::endpoints("left_leader", clock.clone(), 2, 256);
    let mut leader = eps.pop().unwrap();
    let mut host = eps.pop().unwrap();
    let p = FirmwareProfile::SDK_DEFAULT;
    let mut reader = LeaderReader::new(LeaderReaderConfig::default());
    let mut states = Vec::new();
    for k in 0..400 {
        let mut q = [0.001 * k as f64, 0.5, -0.5, 0.0, 0.0, 0.0];
        if k == 300 {
            q[2] += 0.3; // a jump of 0.3 rad in one frame
        }
        for m in leader_cycle(q, 0.03) {
            leader.send(&m.encode(&p).unwrap()).unwrap();
            // The frames of one cycle are 0.1 ms apart on the wire.
            clock.advance(Duration::from_micros(100));
        }
        clock.advance(Duration::from_micros(4500));
        while let Some(rx) = host.try_recv() {
            if let Some(s) = reader.ingest(&rx, &p).unwrap() {
                states.push(s);
            }
        }
    }
    assert_eq!(states.len(), 400);
    let rate = reader.emission_rate_hz().unwrap();
    assert!((rate - 200.0).abs() < 1.0, "rate {rate}");
    assert!((states[10].q_rad[0] - 0.010).abs() < 1e-5);
    assert_eq!(states[10].gripper_stroke_m, Some(0.03));
    assert!(states[300].jump_rad > 0.29 && states[299].jump_rad < 0.01);
    let now = clock.now();
    assert!(reader.state(now, Duration::from_millis(50)).is_some());
    assert!(reader.state(now + Duration::from_millis(60), Duration::from_millis(50)).is_none(), "stale after 50 ms");
    assert_eq!(reader.mode().unwrap().0.follow_mode, FollowMode::Mit);
    assert_eq!(reader.counters().incomplete_cycles, 0);
}

#[test]
fn torn_cycles_and_foreign_frames_are_counted_not_assembled() {
    let clock = SimClock::new(MonoTime::ZERO);
    let p = FirmwareProfile::SDK_DEFAULT;
    let mut reader = LeaderReader::new(LeaderReaderConfig::default());
    let at = |ms: u64, m: Message| hvla_drivers::bus::TimedFrame {
        frame: m.encode(&p).unwrap(),
        rx_time: MonoTime::from_nanos(ms * 1_000_000),
    };
    let c = leader_cycle([0.0; 6], 0.0);
    // 0x157 without its partners.
    assert_eq!(reader.ingest(&at(0, c[3]), &p).unwrap(), None);
    // Partners 10 ms older than the 0x157: not the same cycle.
    reader.ingest(&at(10, c[1]), &p).unwrap();
    reader.ingest(&at(10, c[2]), &p).unwrap();
    assert_eq!(reader.ingest(&at(20, c[3]), &p).unwrap(), None);
    assert_eq!(reader.counters().incomplete_cycles, 2);
    // A follower's feedback on the leader bus (the firmware-teleop wiring).
    let fb = Message::JointFeedback12(Joints12::default());
    reader.ingest(&at(21, fb), &p).unwrap();
    assert_eq!(reader.counters().foreign_frames, 1);
    // A malformed frame is an error, counted.
    let bad = hvla_drivers::bus::TimedFrame { frame: Frame::new(0x155, &[1]).unwrap(), rx_time: clock.now() };
    assert!(reader.ingest(&bad, &p).is_err());
    assert_eq!(reader.counters().malformed, 1);
    assert!(reader.latest().is_none());
}
