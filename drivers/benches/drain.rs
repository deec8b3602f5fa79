//! Benchmark of one control tick's receive work: drain four buses and aggregate their frames.
//!
//! Run: `cargo bench -p hvla-drivers --bench drain`. Two followers (17 frames per 5 ms tick each:
//! 0x2A1–0x2A8, 0x251–0x256, and on average a bit more than one 0x26x) and two leaders (5 frames
//! each), on in-process buses. Only the drain + decode + aggregate is timed.

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, criterion_group, criterion_main};
use hvla_drivers::arm::FollowerFeedback;
use hvla_drivers::bus::{Bus, MemBus, MemEndpoint};
use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
use hvla_drivers::protocol::{FirmwareProfile, Frame};
use hvla_drivers::time::{MonoTime, SimClock};

fn bench_drain(c: &mut Criterion) {
    let profile = FirmwareProfile::SDK_DEFAULT;
    let clock = SimClock::new(MonoTime::ZERO);
    let mut pairs: Vec<(MemEndpoint, MemEndpoint)> = (0..4)
        .map(|i| {
            let mut eps = MemBus::endpoints(&format!("bus{i}"), clock.clone(), 2, 1024);
            let host = eps.pop().unwrap();
            let arm = eps.pop().unwrap();
            (arm, host)
        })
        .collect();
    let follower_tick: Vec<Frame> = (0x2A1..=0x2A8u16)
        .chain(0x251..=0x256)
        .chain([0x261, 0x262])
        .enumerate()
        .map(|(i, id)| Frame::from_payload(id, [(i as u8).wrapping_mul(37); 8]))
        .collect();
    let leader_tick: Vec<Frame> =
        [0x151u16, 0x155, 0x156, 0x157, 0x159].iter().map(|&id| Frame::from_payload(id, [0x10; 8])).collect();
    let mut followers = [FollowerFeedback::default(), FollowerFeedback::default()];
    let mut leaders =
        [LeaderReader::new(LeaderReaderConfig::default()), LeaderReader::new(LeaderReaderConfig::default())];

    c.bench_function("drain_aggregate/four_buses_one_tick", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                for (i, (arm, _)) in pairs.iter_mut().enumerate() {
                    let frames = if i < 2 { &follower_tick } else { &leader_tick };
                    for f in frames {
                        arm.send(f).unwrap();
                    }
                }
                clock.advance(Duration::from_millis(5));
                let start = Instant::now();
                for (i, (_, host)) in pairs.iter_mut().enumerate() {
                    while let Some(rx) = host.try_recv() {
                        if i < 2 {
                            let _ = followers[i].ingest(&rx, &profile);
                        } else {
                            let _ = black_box(leaders[i - 2].ingest(&rx, &profile));
                        }
                    }
                }
                black_box(followers[0].joint_state());
                total += start.elapsed();
            }
            total
        })
    });
}

criterion_group!(benches, bench_drain);
criterion_main!(benches);
