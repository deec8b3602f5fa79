//! Chunks (SPEC section 5): the backend's raw reply, the validated [`Chunk`], and the [`PolicyBackend`] trait every backend implements.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::action::integrate_deltas;
use crate::backends::remote::RemoteError;
use crate::observation::{JointState, Observation};
use crate::{CHUNK_STEPS, DualVector};

/// What a chunk's rows mean (the remote schema's `action_space`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionSpace {
    /// Camera-frame deltas `Δa` with absolute grippers (H-VLA).
    CamDelta,
    /// Absolute joint targets `[q_left(6), g_left, q_right(6), g_right]` (π0-style baselines), run
    /// through the same safety layer.
    JointAbs,
}

impl ActionSpace {
    pub const fn name(self) -> &'static str {
        match self {
            ActionSpace::CamDelta => "cam_delta",
            ActionSpace::JointAbs => "joint_abs",
        }
    }
}

/// A backend's reply before validation, in un-normalized units. Rows are kept as they came so
/// that a mis-shaped reply can be named ([`crate::prepare::validate_chunk`]) instead of crashing.
#[derive(Clone, Debug, PartialEq)]
pub struct RawChunk {
    /// The observation this answers.
    pub obs_id: u64,
    pub action_space: ActionSpace,
    /// The rate the rows are meant for.
    pub action_hz: f64,
    /// H rows of 14 (deltas for `cam_delta`, joints for `joint_abs`).
    pub actions: Vec<Vec<f64>>,
    /// The predicted key-action (absolute camera-frame `u`, 14), if the backend has one.
    pub key_action: Option<Vec<f64>>,
}

/// A validated chunk. Step j ∈ 1…16 is due at `t_obs + j/action_hz`; step 0 is the anchor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chunk {
    pub obs_id: u64,
    /// Capture time of the observation's third-person frame (ns).
    pub t_obs_ns: u64,
    /// Exactly the state given to the policy, `u_obs`.
    pub anchor_u: DualVector,
    /// The joint state at t_obs (IK seed, executor's step-0 tangent).
    pub joints_at_obs: JointState,
    pub key_action: Option<DualVector>,
    pub action_space: ActionSpace,
    /// Row j−1 is step j: deltas for `cam_delta` (grippers absolute and binary), joint targets for
    /// `joint_abs`.
    pub actions: [DualVector; CHUNK_STEPS],
    pub action_hz: f64,
}

impl Chunk {
    /// When step `j` (0 = the anchor, 16 = the last) is due (ns, rounded to the nearest ns).
    pub fn step_due_ns(&self, step: usize) -> u64 {
        self.t_obs_ns + (step as f64 * 1e9 / self.action_hz).round() as u64
    }

    /// The camera-frame target `u` of steps 1…16 (`cam_delta` only): anchor + cumulative deltas,
    /// grippers absolute.
    pub fn cam_targets(&self) -> Option<[DualVector; CHUNK_STEPS]> {
        match self.action_space {
            ActionSpace::CamDelta => Some(integrate_deltas(&self.anchor_u, &self.actions)),
            ActionSpace::JointAbs => None,
        }
    }
}

/// Why a backend gave no reply.
#[derive(Clone, Debug, PartialEq)]
pub enum BackendError {
    /// A replay file has no more chunks (and does not loop).
    Exhausted { backend: String, chunks: usize },
    /// The backend cannot answer this observation (a named reason and what to do).
    Failed { backend: String, message: String },
    /// The remote backend's failures, each with its own reason ([`RemoteError::reason`]).
    Remote(RemoteError),
}

impl BackendError {
    /// A short reason for events and reports.
    pub const fn reason(&self) -> &'static str {
        match self {
            BackendError::Exhausted { .. } => "backend_exhausted",
            BackendError::Failed { .. } => "backend_error",
            BackendError::Remote(e) => e.reason(),
        }
    }
}

impl fmt::Display for BackendError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BackendError::Exhausted { backend, chunks } => write!(
                f,
                "{backend}: all {chunks} chunks have been played; the arms hold. Set looping, or record a longer file"
            ),
            BackendError::Failed { backend, message } => write!(f, "{backend}: {message}"),
            BackendError::Remote(e) => write!(f, "remote: {e}"),
        }
    }
}

impl std::error::Error for BackendError {}

/// A policy backend: one observation in, one raw chunk out. The runner calls it on a worker thread
/// of its own, so a call may block (remote), take seconds (embedded on CPU), panic (caught) or hang
/// (timed out, reported); the control thread never waits for it.
pub trait PolicyBackend: Send {
    /// Short name for messages (`demo`, `replay`, `remote`, `embedded`).
    fn name(&self) -> &str;
    /// Answers one observation.
    fn infer(&mut self, observation: &Observation) -> Result<RawChunk, BackendError>;
}
