//! Criterion benchmarks of the PiPER codec: decode and encode throughput on one core.
//!
//! Run: `cargo bench -p hvla-drivers --bench codec`. The decode mix is one arm's real feedback
//! stream per 5 ms tick (0x2A1–0x2A8, 0x251–0x256, and a 0x26x frame): what the RX path decodes.

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use hvla_drivers::protocol::{
    AeFlag, ControlMode, FirmwareProfile, FollowMode, Frame, GripperCode, GripperCommand, InstallationPosition,
    JointIndex, Joints12, Joints34, Joints56, Message, MitJointCommand, ModeControl, MoveMode,
};

fn feedback_mix() -> Vec<Frame> {
    let mut frames = Vec::new();
    let mut seed = 0x2545_F491_4F6C_DD1Du64;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        seed
    };
    for _ in 0..64 {
        for id in (0x2A1..=0x2A8).chain(0x251..=0x256).chain([0x261 + (next() % 6) as u16]) {
            frames.push(Frame::from_payload(id, next().to_be_bytes()));
        }
    }
    frames
}

fn tick_commands() -> Vec<Message> {
    let mode = ModeControl {
        control_mode: ControlMode::CanCommand,
        move_mode: MoveMode::MoveJ,
        speed_pct: 100,
        follow_mode: FollowMode::PositionVelocity,
        offline_dwell: 0,
        installation: InstallationPosition::Unchanged,
        reserved: [0; 2],
    };
    vec![
        Message::ModeControl(mode),
        Message::JointTarget12(Joints12 { j1_rad: 0.1, j2_rad: 1.2 }),
        Message::JointTarget34(Joints34 { j3_rad: -0.9, j4_rad: 0.05 }),
        Message::JointTarget56(Joints56 { j5_rad: 0.3, j6_rad: -1.1 }),
        Message::GripperCommand(GripperCommand {
            stroke_m: 0.05,
            effort_n_m: 1.0,
            code: GripperCode::Enable,
            set_zero: AeFlag::No,
        }),
    ]
}

fn bench_decode(c: &mut Criterion) {
    let profile = FirmwareProfile::SDK_DEFAULT;
    let frames = feedback_mix();
    let mut group = c.benchmark_group("decode");
    group.throughput(Throughput::Elements(frames.len() as u64));
    group.bench_function("feedback_mix", |b| {
        b.iter(|| {
            for f in &frames {
                black_box(Message::decode_frame(black_box(f), &profile).ok());
            }
        })
    });
    let mit: Vec<Frame> = (0..64u64)
        .map(|i| Frame::from_payload(0x15A + (i % 6) as u16, (i * 0x9E37_79B9_7F4A_7C15).to_be_bytes()))
        .collect();
    group.throughput(Throughput::Elements(mit.len() as u64));
    group.bench_function("mit_joint_command", |b| {
        b.iter(|| {
            for f in &mit {
                black_box(Message::decode_frame(black_box(f), &profile).ok());
            }
        })
    });
    group.finish();
}

fn bench_encode(c: &mut Criterion) {
    let profile = FirmwareProfile::SDK_DEFAULT;
    let commands = tick_commands();
    let mut group = c.benchmark_group("encode");
    group.throughput(Throughput::Elements(commands.len() as u64));
    group.bench_function("tick_commands", |b| {
        b.iter(|| {
            for m in &commands {
                black_box(black_box(m).encode(&profile).ok());
            }
        })
    });
    let mit: Vec<Message> = (0..6u8)
        .map(|j| {
            Message::MitJointCommand(
                JointIndex::new(j + 1).unwrap(),
                MitJointCommand {
                    p_ref_rad: 0.1 * j as f64,
                    v_ref_rad_s: 0.5,
                    kp_n_m_per_rad: 10.0,
                    kd_n_m_s_per_rad: 0.8,
                    t_ref_n_m: 0.2,
                    crc_raw: None,
                },
            )
        })
        .collect();
    group.throughput(Throughput::Elements(mit.len() as u64));
    group.bench_function("mit_joint_command", |b| {
        b.iter(|| {
            for m in &mit {
                black_box(black_box(m).encode(&profile).ok());
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench_decode, bench_encode);
criterion_main!(benches);
