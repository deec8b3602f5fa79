//! The hand-off of the prepared joint chunk from the runner thread to the 200 Hz control thread: wait-free, allocation-free, newest wins.
//!
//! Why `triple_buffer`: the control thread needs "the newest prepared chunk, if a new one arrived"
//! and nothing else. A triple buffer is exactly that for one producer and one consumer: both sides
//! are a single atomic swap (wait-free, no lock, no syscall), the three `PreparedChunk` values are
//! allocated once at construction and reused in place, and a newer chunk simply replaces one the
//! consumer has not read yet. `arc-swap` would make the control thread hold an `Arc` whose last
//! drop frees memory on that thread; an `rtrb` ring keeps stale chunks queued behind the newest
//! (the consumer would have to drain it) and refuses a push when full. The crate is small
//! (one file, one dependency, `crossbeam-utils`), maintained, and used by Firefox.

use triple_buffer::{Input, Output, triple_buffer};

use crate::observation::JointState;
use crate::{ArmJoints, CHUNK_STEPS, DualVector};

/// A chunk ready for the executor: joint waypoints of steps 1…16 and everything it needs to
/// time and blend them. Plain data (`Copy`), about 2 KiB.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PreparedChunk {
    /// Hand-off sequence number, from 1; 0 only in the never-published initial value.
    pub seq: u64,
    pub obs_id: u64,
    /// Capture time of the third-person frame; step j is due at `t_obs_ns + j/action_hz`.
    pub t_obs_ns: u64,
    pub action_hz: f64,
    /// When the executor asked for this inference, and when it was handed off (ns).
    pub t_trigger_ns: u64,
    pub t_handoff_ns: u64,
    /// The joint state at t_obs (step 0; its velocity is the step-0 tangent).
    pub joints_at_obs: JointState,
    /// Joint waypoints of steps 1…16, `[left, right]`.
    pub q_rad: [[ArmJoints; CHUNK_STEPS]; 2],
    /// Binary gripper command of steps 1…16, `[left, right]` (absolute, 1 open).
    pub gripper: [[f64; CHUNK_STEPS]; 2],
    /// The anchor `u_obs` and the predicted key-action (recorded with the rollout).
    pub anchor_u: DualVector,
    pub key_action: Option<DualVector>,
    /// p95 policy latency (trigger → hand-off) over the last queries, cold start excluded (ns).
    pub latency_p95_ns: Option<u64>,
    pub near_singular: [bool; 2],
    pub near_gimbal: bool,
}

impl PreparedChunk {
    /// The initial value of the buffer (never handed out by [`ChunkConsumer`]).
    pub const EMPTY: PreparedChunk = PreparedChunk {
        seq: 0,
        obs_id: 0,
        t_obs_ns: 0,
        action_hz: 0.0,
        t_trigger_ns: 0,
        t_handoff_ns: 0,
        joints_at_obs: JointState { q_rad: [[0.0; 6]; 2], qd_rad_s: [[0.0; 6]; 2], gripper_stroke_m: [0.0; 2] },
        q_rad: [[[0.0; 6]; CHUNK_STEPS]; 2],
        gripper: [[0.0; CHUNK_STEPS]; 2],
        anchor_u: [0.0; 14],
        key_action: None,
        latency_p95_ns: None,
        near_singular: [false; 2],
        near_gimbal: false,
    };

    /// When step `j` (0…16) is due (ns).
    pub fn step_due_ns(&self, step: usize) -> u64 {
        self.t_obs_ns + (step as f64 * 1e9 / self.action_hz).round() as u64
    }
}

/// Creates the hand-off: the publisher for the runner thread, the consumer for the control thread.
/// Allocates the three buffers now, once.
pub fn chunk_handoff() -> (ChunkPublisher, ChunkConsumer) {
    let (input, output) = triple_buffer(&PreparedChunk::EMPTY);
    (ChunkPublisher { input, next_seq: 1 }, ChunkConsumer { output, seen_any: false })
}

/// The runner's side.
pub struct ChunkPublisher {
    input: Input<PreparedChunk>,
    next_seq: u64,
}

impl core::fmt::Debug for ChunkPublisher {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ChunkPublisher").field("next_seq", &self.next_seq).finish_non_exhaustive()
    }
}

impl ChunkPublisher {
    /// Publishes a chunk (its `seq` is overwritten with the next sequence number, returned).
    /// Writes in place and swaps one atomic; never blocks.
    pub fn publish(&mut self, chunk: &PreparedChunk) -> u64 {
        let seq = self.next_seq;
        self.next_seq += 1;
        let slot = self.input.input_buffer_mut();
        *slot = *chunk;
        slot.seq = seq;
        self.input.publish();
        seq
    }
}

/// The control thread's side.
///
/// **Real-time contract:** [`ChunkConsumer::poll`] and [`ChunkConsumer::latest`] never allocate,
/// never lock and never make a system call: `poll` is one relaxed load and, when a new chunk is
/// there, one atomic swap; both return a reference into a buffer allocated at construction. This
/// is what the 200 Hz thread may call (proved allocation-free by `tests/no_alloc.rs`).
pub struct ChunkConsumer {
    output: Output<PreparedChunk>,
    seen_any: bool,
}

impl core::fmt::Debug for ChunkConsumer {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ChunkConsumer").field("seen_any", &self.seen_any).finish_non_exhaustive()
    }
}

impl ChunkConsumer {
    /// The newest chunk if one arrived since the last call, else `None`. Chunks published in
    /// between are skipped (newest wins; `seq` shows the gap).
    pub fn poll(&mut self) -> Option<&PreparedChunk> {
        if self.output.update() {
            self.seen_any = true;
            Some(self.output.peek_output_buffer())
        } else {
            None
        }
    }

    /// The last chunk received by [`ChunkConsumer::poll`] (`None` before the first). Does not
    /// fetch a newer one.
    pub fn latest(&self) -> Option<&PreparedChunk> {
        if self.seen_any { Some(self.output.peek_output_buffer()) } else { None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_wins_and_poll_reports_once() {
        let (mut publisher, mut consumer) = chunk_handoff();
        assert!(consumer.poll().is_none());
        assert!(consumer.latest().is_none());
        let mut c = PreparedChunk::EMPTY;
        c.obs_id = 7;
        publisher.publish(&c);
        c.obs_id = 8;
        let seq = publisher.publish(&c);
        let got = consumer.poll().expect("a chunk was published");
        assert_eq!((got.obs_id, got.seq), (8, seq));
        assert!(consumer.poll().is_none());
        assert_eq!(consumer.latest().map(|c| c.obs_id), Some(8));
    }
}
