//! Proves the codec's hot path allocates nothing: decode and encode of every known message under a counting allocator.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use hvla_drivers::protocol::{FirmwareProfile, Frame, KNOWN_IDS, Message, MitLayout};

thread_local! {
    // Counted per thread so the test harness's own threads do not disturb the count.
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

struct CountingAllocator;

// SAFETY: every method forwards to the system allocator with the caller's arguments unchanged; the
// counter is a thread-local Cell that does not allocate (const-initialized).
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged; the caller upholds GlobalAlloc::alloc's contract.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this `layout` (we never allocate elsewhere).
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: forwarded unchanged; the caller upholds GlobalAlloc::realloc's contract.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations() -> u64 {
    ALLOCATIONS.with(Cell::get)
}

#[test]
fn decode_and_encode_allocate_nothing() {
    let profiles = [
        FirmwareProfile::SDK_DEFAULT,
        FirmwareProfile { mit_layout: MitLayout::Torque12NoCrc, ..FirmwareProfile::SDK_DEFAULT },
    ];
    // Build the inputs first: the measured region below touches only stack data.
    let mut frames = [Frame::from_payload(0, [0; 8]); 256];
    for (i, f) in frames.iter_mut().enumerate() {
        let id = KNOWN_IDS[i % KNOWN_IDS.len()];
        *f = Frame::from_payload(id, (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15).to_be_bytes());
    }
    let before = allocations();
    let mut checksum = 0u64;
    for profile in &profiles {
        for f in &frames {
            let m = Message::decode_frame(f, profile).expect("8-byte known frames decode");
            let back = m.encode_verbatim(profile).expect("decoded frames re-encode");
            checksum = checksum.wrapping_add(back.data()[0] as u64);
            // Strict encode too (it may refuse forbidden values, without allocating).
            if let Ok(strict) = m.encode(profile) {
                checksum = checksum.wrapping_add(strict.id() as u64);
            }
            // Errors are plain values as well.
            let _ = Message::decode(f.id() as u32, &f.data()[..3], profile);
        }
    }
    let after = allocations();
    assert!(checksum > 0);
    assert_eq!(after - before, 0, "the codec allocated {} times", after - before);
}

#[test]
fn the_counter_counts() {
    // Guard against a test that cannot fail: a Vec allocation is seen.
    let before = allocations();
    let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(64));
    assert!(allocations() > before);
    drop(v);
}

#[test]
fn a_driver_tick_allocates_nothing() {
    use hvla_drivers::arm::{FollowerCommand, FollowerFeedback, TxBatch, push_tick_commands};
    use hvla_drivers::bus::{Bus, MemBus};
    use hvla_drivers::leader::{LeaderReader, LeaderReaderConfig};
    use hvla_drivers::protocol::GripperCode;
    use hvla_drivers::time::{Clock, MonoTime, SimClock};
    use std::time::Duration;

    let profile = FirmwareProfile::SDK_DEFAULT;
    let clock = SimClock::new(MonoTime::ZERO);
    let mut eps = MemBus::endpoints("left", clock.clone(), 2, 256);
    let mut arm = eps.pop().unwrap();
    let mut host = eps.pop().unwrap();
    let mut fb = FollowerFeedback::default();
    let mut leader = LeaderReader::new(LeaderReaderConfig::default());
    let mut batch = TxBatch::new();
    let feedback: Vec<Frame> = (0x2A1..=0x2A8u16)
        .chain(0x251..=0x256)
        .chain(0x261..=0x266)
        .map(|id| Frame::from_payload(id, [0x01; 8]))
        .collect();
    let cmd = FollowerCommand {
        q_rad: [0.1; 6],
        gripper_stroke_m: 0.02,
        gripper_effort_n_m: 1.0,
        gripper_code: GripperCode::Enable,
        speed_pct: 100,
    };
    let before = allocations();
    for _ in 0..200 {
        for f in &feedback {
            arm.send(f).unwrap();
        }
        clock.advance(Duration::from_millis(5));
        while let Some(rx) = host.try_recv() {
            let _ = fb.ingest(&rx, &profile);
            let _ = leader.ingest(&rx, &profile);
        }
        let _ = fb.joints_fresh(clock.now(), Duration::from_millis(25));
        batch.clear();
        push_tick_commands(&mut batch, &cmd, &profile).unwrap();
        batch.send_all(&mut host).unwrap();
        while arm.try_recv().is_some() {}
    }
    let after = allocations();
    assert!(fb.joint_state().is_some());
    assert_eq!(after - before, 0, "a driver tick allocated {} times", after - before);
}
