//! What the recorder is fed: the control thread's per-tick [`StateRecord`], camera frames, rollout records and the
//! per-episode metadata, with the producer ends of the bounded rings they travel through.
//!
//! Every producer is non-blocking: a full ring drops the item and counts it (the episode's metadata says how many),
//! because the control thread must never wait on the recorder. When no episode is being recorded the producers
//! drop their input without touching the ring (the recorder's `recording` flag), so an idle recorder costs one
//! atomic load per push.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use hvla_drivers::camera::{CameraFrame, CameraName};
use hvla_policy::DualVector;
use serde::{Deserialize, Serialize};

/// One arm's TCP pose `[x_m, y_m, z_m, roll_rad, pitch_rad, yaw_rad]` (Euler as in `hvla_policy::action`).
pub type PoseXyzRpy = [f64; 6];

/// One control tick as the recorder sees it: plain data, `Copy`, so the 200 Hz thread pushes it into a
/// pre-allocated ring without allocating. Arrays of two arms are `[left, right]`; 12-D joint arrays are the left
/// arm's joints 1–6 then the right arm's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateRecord {
    /// When the feedback this record describes was current, on hvla's one clock (`MonoTime` nanoseconds).
    pub t_ns: u64,
    /// Follower joint positions (firmware angles).
    pub follower_q_rad: [f64; 12],
    /// Follower joint velocities.
    pub follower_qd_rad_s: [f64; 12],
    /// Follower gripper strokes (finger opening), `[left, right]`.
    pub follower_gripper_stroke_m: [f64; 2],
    /// The leader arms' joints: the teleop command, what `action` records.
    pub leader_q_rad: [f64; 12],
    /// The leader grippers' strokes.
    pub leader_gripper_stroke_m: [f64; 2],
    /// What was sent to the followers this tick, after trajectory shaping and the safety projection.
    pub sent_q_rad: [f64; 12],
    /// The gripper strokes sent to the followers.
    pub sent_gripper_stroke_m: [f64; 2],
    /// Whether the safety projection changed the command this tick.
    pub projected: bool,
    /// Each follower's TCP pose in its own base frame (`base_T_tcp` as xyz + rpy), `[left, right]`.
    pub tcp_pose_base: [PoseXyzRpy; 2],
    /// The TCP poses in the third-person camera frame with the commanded binary gripper state: the model's 14-D
    /// `u` (`hvla_policy::action::arm_u_from_base` per arm, then `dual`).
    pub cam_u: DualVector,
}

impl StateRecord {
    /// An all-zero record at `t_ns` (tests and the integrator start from it and fill in what they have).
    pub fn zeroed(t_ns: u64) -> StateRecord {
        StateRecord {
            t_ns,
            follower_q_rad: [0.0; 12],
            follower_qd_rad_s: [0.0; 12],
            follower_gripper_stroke_m: [0.0; 2],
            leader_q_rad: [0.0; 12],
            leader_gripper_stroke_m: [0.0; 2],
            sent_q_rad: [0.0; 12],
            sent_gripper_stroke_m: [0.0; 2],
            projected: false,
            tcp_pose_base: [[0.0; 6]; 2],
            cam_u: [0.0; 14],
        }
    }
}

/// One policy decision during a rollout: which observation a chunk came from and the key-action it predicted.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RolloutRecord {
    /// The observation the chunk was computed from.
    pub obs_id: u64,
    /// The chunk's sequence number.
    pub chunk_seq: u64,
    /// When the chunk was handed to the executor (`MonoTime` nanoseconds).
    pub t_ns: u64,
    /// The predicted 14-D key-action `[u_left, u_right]` in the camera frame.
    pub key_action: DualVector,
}

/// Per-episode facts that are not per-frame: written to the episode's `meta/hvla/episode-NNNNNN.json`. Set once
/// with [`super::RecorderHandle::set_metadata`]; each episode started after that carries it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetadata {
    /// A hash of the calibration in use (camera extrinsics and intrinsics), to group episodes by calibration.
    pub calibration_hash: Option<String>,
    /// The calibration itself as text (the config's TOML section), so a dataset stands on its own.
    pub calibration_text: Option<String>,
    /// Follower firmware versions, `[left, right]` (e.g. `S-V1.8-6`).
    pub firmware_versions: [Option<String>; 2],
    /// Arm serial numbers, `[left, right]`.
    pub arm_serials: [Option<String>; 2],
    /// For policy rollouts: the model contract JSON the policy ran under (None for teleop).
    pub model_contract_json: Option<String>,
    /// `"teleop"` or `"rollout"` (free text; informative).
    pub source: Option<String>,
}

/// Counts shared by a producer and the recorder thread.
#[derive(Debug, Default)]
pub(crate) struct RingCounters {
    /// Items dropped because the ring was full (since the recorder started).
    pub dropped: AtomicU64,
}

/// The control thread's end of the state ring. Pushing never allocates and never blocks.
#[derive(Debug)]
pub struct StateProducer {
    pub(crate) ring: rtrb::Producer<StateRecord>,
    pub(crate) recording: Arc<AtomicBool>,
    pub(crate) counters: Arc<RingCounters>,
}

impl StateProducer {
    /// Offers one tick's record: dropped silently when no episode is recording, dropped and counted when the ring
    /// is full. Returns whether the record went into the ring.
    pub fn push(&mut self, record: &StateRecord) -> bool {
        if !self.recording.load(Ordering::Acquire) {
            return false;
        }
        if self.ring.push(*record).is_err() {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// Records dropped because the ring was full, since the recorder started.
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }
}

/// One camera thread's end of its frame ring. Frames are moved as `Box`es: [`CameraProducer::push`] copies the
/// caller's reused frame into a new box, an allocation of one frame (900 KiB at 640×480) on the *camera* thread,
/// which may allocate (it is not the control thread); the recorder frees it after encoding.
#[derive(Debug)]
pub struct CameraProducer {
    pub(crate) camera: CameraName,
    pub(crate) ring: rtrb::Producer<Box<CameraFrame>>,
    pub(crate) recording: Arc<AtomicBool>,
    pub(crate) counters: Arc<RingCounters>,
}

impl CameraProducer {
    /// The camera this producer is for.
    pub fn camera(&self) -> CameraName {
        self.camera
    }

    /// Offers a copy of `frame` (which the caller keeps and reuses). Nothing is copied while no episode records;
    /// a full ring drops the frame and counts it. Returns whether the frame went into the ring.
    pub fn push(&mut self, frame: &CameraFrame) -> bool {
        if !self.recording.load(Ordering::Acquire) {
            return false;
        }
        if self.ring.is_full() {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        self.push_boxed(Box::new(frame.clone()))
    }

    /// Moves a frame the caller already boxed into the ring (no copy). Same dropping rules as [`Self::push`].
    pub fn push_boxed(&mut self, frame: Box<CameraFrame>) -> bool {
        if !self.recording.load(Ordering::Acquire) {
            return false;
        }
        if self.ring.push(frame).is_err() {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// Frames dropped because the ring was full, since the recorder started.
    pub fn dropped(&self) -> u64 {
        self.counters.dropped.load(Ordering::Relaxed)
    }
}

/// The policy runner's end of the rollout ring (`RolloutRecord` is `Copy`; pushing never allocates).
#[derive(Debug)]
pub struct RolloutProducer {
    pub(crate) ring: rtrb::Producer<RolloutRecord>,
    pub(crate) recording: Arc<AtomicBool>,
    pub(crate) counters: Arc<RingCounters>,
}

impl RolloutProducer {
    /// Offers one record; same dropping rules as [`StateProducer::push`].
    pub fn push(&mut self, record: &RolloutRecord) -> bool {
        if !self.recording.load(Ordering::Acquire) {
            return false;
        }
        if self.ring.push(*record).is_err() {
            self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        true
    }
}
