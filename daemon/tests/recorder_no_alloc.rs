//! The control thread's side of the recorder allocates nothing: pushing a `StateRecord` (recording or not, ring full
//! or not) and a rollout record, under a counting allocator.

mod counting_alloc;

use counting_alloc::{CountingAllocator, allocations_in};
use hvla_daemon::recorder::{RecorderConfig, RolloutRecord, StateRecord, spawn_recorder};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn pushing_state_records_never_allocates() {
    let ffmpeg_ok = std::process::Command::new("ffmpeg").arg("-version").output().is_ok_and(|o| o.status.success());
    if !ffmpeg_ok {
        if std::env::var("HVLA_REQUIRE_FFMPEG").as_deref() == Ok("1") {
            panic!("HVLA_REQUIRE_FFMPEG=1 but ffmpeg cannot run: install ffmpeg: apt install ffmpeg");
        }
        println!("skipped: pushing_state_records_never_allocates: ffmpeg not installed (apt install ffmpeg)");
        return;
    }
    let root = std::env::temp_dir().join(format!("hvla-rec-noalloc-{}", std::process::id()));
    let mut config = RecorderConfig::new(&root);
    config.cameras = Vec::new();
    config.state_ring_capacity = 8;
    let (handle, mut inputs) = spawn_recorder(config).expect("spawn");
    let record = StateRecord::zeroed(1_000);
    let rollout = RolloutRecord { obs_id: 1, chunk_seq: 2, t_ns: 3, key_action: [0.0; 14] };
    // Idle: dropped without touching the ring.
    assert_eq!(allocations_in(|| assert!(!inputs.state.push(&record))), 0);
    handle.start_episode("no alloc").expect("start");
    // Recording, then (pushing far more than the ring holds) full: counted drops.
    let (state, rollouts) = (&mut inputs.state, &mut inputs.rollout);
    let n = allocations_in(move || {
        for i in 0..1000u64 {
            let mut r = record;
            r.t_ns = 1_000 + i * 5_000_000;
            state.push(&r);
            rollouts.push(&rollout);
        }
    });
    assert_eq!(n, 0, "StateProducer::push / RolloutProducer::push allocated");
    handle.discard_episode().expect("discard");
    drop(handle);
    let _ = std::fs::remove_dir_all(&root);
}
