//! Chunk preparation (SPEC section 5, "Preparation"): validating a raw reply into a [`Chunk`], the pose targets in each arm's base frame, and the [`ChunkPreparer`] trait the daemon implements with `safety::ik`.
//!
//! Order on the runner thread: [`validate_chunk`] (shape, finiteness, obs_id, rate, position and
//! geodesic rotation steps; grippers re-thresholded) → [`chunk_targets`] (anchor + cumulative deltas
//! → camera-frame poses → `base_T_ee = cam_T_base⁻¹ · cam_T_ee` per arm) → the preparer's IK →
//! joint waypoints, or a named rejection. None of this runs on the control thread.

use core::fmt;

use nalgebra::Isometry3;

use crate::action::{arm_part, pose_from_arm_u};
use crate::chunk::{ActionSpace, Chunk, RawChunk};
use crate::observation::Observation;
use crate::{ACTION_DIM, ARM_DIM, Arm, ArmJoints, CHUNK_STEPS, DualVector, GRIPPER_INDICES};

/// The limits a chunk is validated against (SPEC names in brackets).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidationLimits {
    /// The contract's rate; a reply for another rate is refused.
    pub action_hz: f64,
    /// Grippers are re-thresholded at this (g ≥ threshold → 1).
    pub gripper_threshold: f64,
    /// Largest position step per arm (m) [max_step_m = 0.03].
    pub max_step_m: f64,
    /// Largest geodesic rotation step per arm (rad) [max_step_rot_rad = 0.1].
    pub max_step_rot_rad: f64,
    /// Anchors with |pitch| > π/2 − this are counted as near gimbal lock (rad).
    pub gimbal_margin_rad: f64,
}

impl ValidationLimits {
    /// The SPEC defaults for a contract rate.
    pub fn new(action_hz: f64) -> Self {
        ValidationLimits {
            action_hz,
            gripper_threshold: 0.5,
            max_step_m: 0.03,
            max_step_rot_rad: 0.1,
            gimbal_margin_rad: 0.1,
        }
    }
}

/// Why a raw reply is not a chunk (always reported as `chunk_invalid`).
#[derive(Clone, Debug, PartialEq)]
pub enum ChunkInvalid {
    ObsIdMismatch {
        expected: u64,
        got: u64,
    },
    RowCount {
        got: usize,
    },
    RowWidth {
        row: usize,
        got: usize,
    },
    /// `row` is `None` for the key-action.
    NonFinite {
        row: Option<usize>,
        col: usize,
        value: f64,
    },
    KeyActionWidth {
        got: usize,
    },
    ActionHz {
        expected: f64,
        got: f64,
    },
    PositionStep {
        arm: Arm,
        step: usize,
        step_m: f64,
        limit_m: f64,
    },
    RotationStep {
        arm: Arm,
        step: usize,
        step_rad: f64,
        limit_rad: f64,
    },
    /// The observation's anchor is not finite (a bug upstream; named rather than propagated).
    AnchorNonFinite {
        col: usize,
    },
}

impl fmt::Display for ChunkInvalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ChunkInvalid::ObsIdMismatch { expected, got } => {
                write!(f, "reply is for obs_id {got}, the request was {expected}; the backend answered out of order")
            }
            ChunkInvalid::RowCount { got } => {
                write!(
                    f,
                    "{got} action rows, expected {CHUNK_STEPS}; the backend's horizon disagrees with the contract"
                )
            }
            ChunkInvalid::RowWidth { row, got } => {
                write!(f, "action row {row} has {got} values, expected {ACTION_DIM}")
            }
            ChunkInvalid::NonFinite { row: Some(row), col, value } => {
                write!(f, "action row {row} column {col} is {value}")
            }
            ChunkInvalid::NonFinite { row: None, col, value } => write!(f, "key_action[{col}] is {value}"),
            ChunkInvalid::KeyActionWidth { got } => write!(f, "key_action has {got} values, expected {ACTION_DIM}"),
            ChunkInvalid::ActionHz { expected, got } => write!(
                f,
                "reply is for {got} Hz, the contract says {expected} Hz; the backend was trained or configured \
                 for another rate"
            ),
            ChunkInvalid::PositionStep { arm, step, step_m, limit_m } => {
                write!(f, "{arm} arm step {step} moves {step_m:.4} m, over max_step_m = {limit_m} m")
            }
            ChunkInvalid::RotationStep { arm, step, step_rad, limit_rad } => {
                write!(f, "{arm} arm step {step} turns {step_rad:.4} rad, over max_step_rot_rad = {limit_rad} rad")
            }
            ChunkInvalid::AnchorNonFinite { col } => {
                write!(f, "the observation's state_cam[{col}] is not finite; check the calibration and the feedback")
            }
        }
    }
}

impl std::error::Error for ChunkInvalid {}

/// A chunk that passed validation, and what validation noticed without rejecting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValidatedChunk {
    pub chunk: Chunk,
    /// An anchor arm with |pitch| > π/2 − gimbal margin (`near_gimbal_chunks`).
    pub near_gimbal: bool,
}

fn threshold(value: f64, at: f64) -> f64 {
    if value >= at { 1.0 } else { 0.0 }
}

fn finite_row(row: &[f64], index: Option<usize>) -> Result<(), ChunkInvalid> {
    match row.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((col, &value)) => Err(ChunkInvalid::NonFinite { row: index, col, value }),
        None => Ok(()),
    }
}

/// Validates a raw reply against the observation it answers.
pub fn validate_chunk(
    raw: &RawChunk,
    observation: &Observation,
    limits: &ValidationLimits,
) -> Result<ValidatedChunk, ChunkInvalid> {
    if raw.obs_id != observation.obs_id {
        return Err(ChunkInvalid::ObsIdMismatch { expected: observation.obs_id, got: raw.obs_id });
    }
    let rate_ok = (raw.action_hz - limits.action_hz).abs() <= 1e-6; // false for NaN too
    if !rate_ok {
        return Err(ChunkInvalid::ActionHz { expected: limits.action_hz, got: raw.action_hz });
    }
    if raw.actions.len() != CHUNK_STEPS {
        return Err(ChunkInvalid::RowCount { got: raw.actions.len() });
    }
    let mut actions = [[0.0; ACTION_DIM]; CHUNK_STEPS];
    for (i, row) in raw.actions.iter().enumerate() {
        if row.len() != ACTION_DIM {
            return Err(ChunkInvalid::RowWidth { row: i, got: row.len() });
        }
        finite_row(row, Some(i))?;
        actions[i].copy_from_slice(row);
        for g in GRIPPER_INDICES {
            actions[i][g] = threshold(actions[i][g], limits.gripper_threshold);
        }
    }
    let key_action = match &raw.key_action {
        None => None,
        Some(k) => {
            if k.len() != ACTION_DIM {
                return Err(ChunkInvalid::KeyActionWidth { got: k.len() });
            }
            finite_row(k, None)?;
            let mut out = [0.0; ACTION_DIM];
            out.copy_from_slice(k);
            for g in GRIPPER_INDICES {
                out[g] = threshold(out[g], limits.gripper_threshold);
            }
            Some(out)
        }
    };
    let anchor = observation.state_cam;
    if let Some(col) = anchor.iter().position(|v| !v.is_finite()) {
        return Err(ChunkInvalid::AnchorNonFinite { col });
    }
    let chunk = Chunk {
        obs_id: raw.obs_id,
        t_obs_ns: observation.t_obs_ns,
        anchor_u: anchor,
        joints_at_obs: observation.joints,
        key_action,
        action_space: raw.action_space,
        actions,
        action_hz: raw.action_hz,
    };
    if raw.action_space == ActionSpace::CamDelta {
        check_steps(&chunk, limits)?;
    }
    let near_gimbal = Arm::BOTH.iter().any(|arm| {
        let pitch = anchor[arm.index() * ARM_DIM + 4];
        pitch.abs() > core::f64::consts::FRAC_PI_2 - limits.gimbal_margin_rad
    });
    Ok(ValidatedChunk { chunk, near_gimbal })
}

/// Position steps (‖Δp_j‖) and geodesic rotation steps between consecutive target rotations
/// (step 1 from the anchor).
fn check_steps(chunk: &Chunk, limits: &ValidationLimits) -> Result<(), ChunkInvalid> {
    let Some(targets) = chunk.cam_targets() else { return Ok(()) };
    for arm in Arm::BOTH {
        let base = arm.index() * ARM_DIM;
        let mut previous = pose_from_arm_u(&arm_part(&chunk.anchor_u, arm)).rotation;
        for (j, (delta, target)) in chunk.actions.iter().zip(targets.iter()).enumerate() {
            let step = j + 1;
            let step_m = (delta[base].powi(2) + delta[base + 1].powi(2) + delta[base + 2].powi(2)).sqrt();
            if step_m > limits.max_step_m {
                return Err(ChunkInvalid::PositionStep { arm, step, step_m, limit_m: limits.max_step_m });
            }
            let rotation = pose_from_arm_u(&arm_part(target, arm)).rotation;
            let step_rad = previous.angle_to(&rotation);
            if step_rad > limits.max_step_rot_rad {
                return Err(ChunkInvalid::RotationStep { arm, step, step_rad, limit_rad: limits.max_step_rot_rad });
            }
            previous = rotation;
        }
    }
    Ok(())
}

/// TCP pose targets of a `cam_delta` chunk in each arm's base frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BasePoseTargets {
    /// `base_T_ee` of steps 1…16, `[left, right]`.
    pub base_T_ee: [[Isometry3<f64>; CHUNK_STEPS]; 2],
    /// The binary gripper command of steps 1…16, `[left, right]`.
    pub gripper: [[f64; CHUNK_STEPS]; 2],
}

/// Joint targets of a `joint_abs` chunk, `[left, right]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointTargets {
    pub q_rad: [[ArmJoints; CHUNK_STEPS]; 2],
    pub gripper: [[f64; CHUNK_STEPS]; 2],
}

/// What the preparer is asked to turn into joint waypoints.
// Both variants are ~2 KiB of plain arrays, built once per chunk and passed by reference; boxing one
// would only add an allocation.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ChunkTargets {
    /// IK needed: TCP poses in each arm's base frame.
    BasePoses(BasePoseTargets),
    /// Already joints: the preparer checks them (branch jumps, limits) and passes them on.
    Joints(JointTargets),
}

impl ChunkTargets {
    /// The gripper commands, `[left, right]` per step.
    pub fn gripper(&self) -> &[[f64; CHUNK_STEPS]; 2] {
        match self {
            ChunkTargets::BasePoses(t) => &t.gripper,
            ChunkTargets::Joints(t) => &t.gripper,
        }
    }
}

/// The targets of a validated chunk: for `cam_delta`, anchor + Σ Δ → camera-frame pose →
/// `base_T_ee = cam_T_base⁻¹ · cam_T_ee` per arm (`cam_T_base = [left, right]` from the
/// calibration); for `joint_abs`, the rows split into joints and grippers.
pub fn chunk_targets(chunk: &Chunk, cam_T_base: &[Isometry3<f64>; 2]) -> ChunkTargets {
    let mut gripper = [[0.0; CHUNK_STEPS]; 2];
    match chunk.cam_targets() {
        Some(targets) => {
            let mut base_T_ee = [[Isometry3::identity(); CHUNK_STEPS]; 2];
            for arm in Arm::BOTH {
                let base_T_cam = cam_T_base[arm.index()].inverse();
                for (j, target) in targets.iter().enumerate() {
                    let u = arm_part(target, arm);
                    base_T_ee[arm.index()][j] = base_T_cam * pose_from_arm_u(&u);
                    gripper[arm.index()][j] = u[6];
                }
            }
            ChunkTargets::BasePoses(BasePoseTargets { base_T_ee, gripper })
        }
        None => {
            let mut q_rad = [[[0.0; 6]; CHUNK_STEPS]; 2];
            for arm in Arm::BOTH {
                for (j, row) in chunk.actions.iter().enumerate() {
                    let part = arm_part(row, arm);
                    q_rad[arm.index()][j].copy_from_slice(&part[..6]);
                    gripper[arm.index()][j] = part[6];
                }
            }
            ChunkTargets::Joints(JointTargets { q_rad, gripper })
        }
    }
}

/// One request to the preparer.
#[derive(Clone, Copy, Debug)]
pub struct PrepareRequest<'a> {
    pub chunk: &'a Chunk,
    /// The observation it answers (joint state at t_obs: seed of waypoint 1).
    pub observation: &'a Observation,
    pub targets: &'a ChunkTargets,
}

/// Joint waypoints of steps 1…16, `[left, right]` (firmware coordinates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointWaypoints {
    pub q_rad: [[ArmJoints; CHUNK_STEPS]; 2],
    /// Whether IK damped near a singularity for this arm (`near_singular_chunks`).
    pub near_singular: [bool; 2],
}

/// Why the preparer refused a chunk; [`PrepareRejection::reason`] is the report's reason.
#[derive(Clone, Debug, PartialEq)]
pub enum PrepareRejection {
    /// A residual above 2 mm / 0.02 rad after the fixed iterations.
    IkUnreachable { arm: Arm, step: usize, residual_m: f64, residual_rad: f64 },
    /// |q_j − q_{j−1}|∞ > 1.5·v_max/action_hz.
    IkBranchJump { arm: Arm, step: usize, jump_rad: f64, limit_rad: f64 },
    /// Anything else wrong with the chunk, found by the preparer.
    ChunkInvalid { detail: String },
}

impl PrepareRejection {
    pub const fn reason(&self) -> &'static str {
        match self {
            PrepareRejection::IkUnreachable { .. } => "ik_unreachable",
            PrepareRejection::IkBranchJump { .. } => "ik_branch_jump",
            PrepareRejection::ChunkInvalid { .. } => "chunk_invalid",
        }
    }
}

impl fmt::Display for PrepareRejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PrepareRejection::IkUnreachable { arm, step, residual_m, residual_rad } => write!(
                f,
                "{arm} arm step {step} is out of reach (residual {residual_m:.4} m / {residual_rad:.4} rad); \
                 check the camera calibration (cam_T_world) and the workspace"
            ),
            PrepareRejection::IkBranchJump { arm, step, jump_rad, limit_rad } => write!(
                f,
                "{arm} arm step {step} jumps {jump_rad:.3} rad in joint space (limit {limit_rad:.3} rad): IK \
                 switched branches"
            ),
            PrepareRejection::ChunkInvalid { detail } => write!(f, "chunk invalid: {detail}"),
        }
    }
}

impl std::error::Error for PrepareRejection {}

/// Turns pose (or joint) targets into joint waypoints, or names why not. Implemented by the
/// daemon with `safety::ik` (seed waypoint 1 with `observation.joints`, each next one with the
/// previous solution; fixed iteration count). Called on the runner thread, never the control thread.
pub trait ChunkPreparer: Send {
    fn prepare(&mut self, request: &PrepareRequest<'_>) -> Result<JointWaypoints, PrepareRejection>;
}

/// The first non-finite waypoint, if any (the runner refuses such output from a preparer).
pub fn first_non_finite(waypoints: &JointWaypoints) -> Option<(Arm, usize, usize)> {
    for arm in Arm::BOTH {
        for (step, q) in waypoints.q_rad[arm.index()].iter().enumerate() {
            if let Some(joint) = q.iter().position(|v| !v.is_finite()) {
                return Some((arm, step + 1, joint));
            }
        }
    }
    None
}

/// The anchor plus deltas of one arm, for tests and tools: the 16 camera-frame `u` targets.
pub fn arm_targets(chunk: &Chunk, arm: Arm) -> Option<[[f64; ARM_DIM]; CHUNK_STEPS]> {
    chunk.cam_targets().map(|t| t.map(|row: DualVector| arm_part(&row, arm)))
}
