//! The model contract (`model_contract.json`, SPEC section 3): what a checkpoint was trained with, parsed strictly and checked against the deployment.
//!
//! Weights ship with this file. The daemon parses it ([`ModelContract::from_json_str`]: every
//! object refuses unknown keys, and the values are checked for consistency), then hands in what
//! config, calibration and dataset metadata say ([`DeploymentFacts`]) and refuses to run when
//! [`ModelContract::check`] lists a disagreement. Every disagreement is listed, not just the first.
//!
//! Fields the paper does not fix (Euler order, wrap flag, camera axes, TCP offset, gripper source,
//! normalization statistics, DDIM steps and CFG scale: CogACT's defaults) are listed under
//! `assumptions` until a real checkpoint confirms them (`hvla-model.md` §6.5); the daemon prints
//! them at start-up. An example: `policy/tests/fixtures/model_contract.json`, described in
//! `policy/README.md`.
//!
//! ```
//! use hvla_policy::contract::ModelContract;
//! let text = include_str!("../tests/fixtures/model_contract.json");
//! let contract = ModelContract::from_json_str(text).expect("the example contract is valid");
//! assert_eq!(contract.horizon, 16);
//! assert!(contract.is_assumption("euler.order"));
//! ```

use core::fmt;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::action::DeltaWrap;
use crate::chunk::ActionSpace;
use crate::normalize::NormStats;
use crate::{ACTION_DIM, CHUNK_STEPS, GRIPPER_INDICES};

/// The `format` string this runtime reads.
pub const CONTRACT_FORMAT: &str = "hvla-model-contract/1";

/// Tolerance when comparing rates (Hz): recorded fps values are decimal.
pub const RATE_TOLERANCE_HZ: f64 = 1e-6;
/// Tolerance when comparing TCP offsets (m): 0.1 mm, below any calibration's accuracy.
pub const TCP_TOLERANCE_M: f64 = 1e-4;

/// The Euler order a checkpoint's angles use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EulerOrder {
    /// `R = Rz(yaw)·Ry(pitch)·Rx(roll)`: the one this runtime implements ([`crate::action`]).
    RzRyRx,
    /// `R = Rx(roll)·Ry(pitch)·Rz(yaw)`: named so a contract or dataset that uses it is refused
    /// with a clear message instead of misread.
    RxRyRz,
}

/// The axes of the third-person camera frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraConvention {
    /// x right, y down, z forward (the one the action space uses).
    Opencv,
    /// x right, y up, z backward.
    Opengl,
    /// ROS body frame: x forward, y left, z up.
    RosBody,
}

/// Where the binary gripper state `g` comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GripperSource {
    /// The commanded state (the leader's 0x159 in teleop, the executed g under the policy).
    Commanded,
    /// The follower's measured stroke, binarized (not what hvla records; named to refuse it).
    Measured,
}

/// What "left" and "right" mean.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LeftRight {
    /// As seen from behind the robot (Cobot Magic, SPEC section 1).
    SeenFromBehindRobot,
    /// As seen from the front (facing the robot, e.g. from the third-person camera).
    SeenFromFrontOfRobot,
}

/// How single-arm data enters the 14-D interface.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SingleArm {
    /// V2: `u → [u, u]` (the final H-VLA models).
    Replicate,
    /// V3: `u → [u, 0]`.
    ZeroPad,
    /// V1: an arm-validity mask.
    ArmMask,
}

/// `euler` block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EulerSpec {
    pub order: EulerOrder,
    /// Rotation differences wrapped to (−π, π].
    pub wrap_rotation_deltas: bool,
}

/// `camera` block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Which camera defines the frame (`cam_high`).
    pub name: String,
    pub convention: CameraConvention,
}

/// `gripper` block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GripperSpec {
    pub source: GripperSource,
    /// Predicted g ≥ threshold → open.
    pub threshold: f64,
    /// Indices of the two grippers in the 14-D vector (6, 13).
    pub indices: [usize; 2],
}

/// `normalization` block: one set of statistics per quantity.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NormalizationSpec {
    pub state: NormStats,
    pub key_action: NormStats,
    pub action: NormStats,
}

/// One block of a head's condition vector, in concatenation order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConditionBlock {
    pub name: String,
    pub width: usize,
    /// How the block is computed inside the heads; absent for a feature passed in as is
    /// (`cognition`, `dino_cls`). Needed by the embedded heads (`policy::hvla`), which check it
    /// against the tensor shapes; the paper fixes only some widths and no activation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoder: Option<EncoderSpec>,
}

/// The activation between the layers of a conditioning MLP.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `x·σ(x)` (`nn.SiLU`).
    Silu,
    /// The exact, erf-based GELU (`nn.GELU()`).
    Gelu,
    /// The tanh approximation (`nn.GELU(approximate="tanh")`).
    GeluTanh,
    Relu,
}

/// How a condition block is computed from the observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum EncoderSpec {
    /// `nn.Sequential(Linear, act, Linear, …)`: `widths` = [input, hidden…, output]; tensors
    /// `{head}.encoders.{block}.{2i}.weight|bias`. The input is fixed by the block's name:
    /// `state_mlp` 14 (normalized state), `state_key_action_mlp` 28 ([state, key-action],
    /// normalized), `wrist_mask_mlp` 2.
    Mlp { widths: Vec<usize>, activation: Activation },
    /// One wrist view (`wrist_left` / `wrist_right`): the view's fused patch features
    /// (`feature_width` each) mean-pooled, then `Linear(feature_width → width)` from tensors
    /// `{head}.encoders.{weights}.weight|bias` (the same `weights` name for both views = shared),
    /// then multiplied by the view's mask bit (a missing view is zero-filled and gives zeros).
    WristProjector { feature_width: usize, weights: String },
}

/// A head's DiT size (`hvla-model.md` section 1.2). The head count cannot be read from tensor
/// shapes, so the contract names it; hidden and depth are checked against the weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DitSpec {
    pub hidden: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub mlp_ratio: usize,
}

/// One diffusion head's sampling settings and condition layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadSpec {
    pub ddim_steps: u32,
    /// Classifier-free guidance scale; ≤ 1 turns CFG off.
    pub cfg_scale: f64,
    /// Condition blocks in concatenation order.
    pub condition: Vec<ConditionBlock>,
    /// Shape of the learned `z_embedder.uncondition` tensor: `[1, width of the first block]`
    /// (only the cognition part is nulled) or `[1, total width]` (the whole condition is nulled).
    pub uncondition_shape: [usize; 2],
    /// The DiT's size; needed by the embedded heads only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dit: Option<DitSpec>,
}

impl HeadSpec {
    /// Sum of the condition blocks' widths.
    pub fn condition_width(&self) -> usize {
        self.condition.iter().map(|b| b.width).sum()
    }
}

/// `heads` block.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsSpec {
    pub key_action_model: HeadSpec,
    pub motion_planning_model: HeadSpec,
}

/// The parsed contract. Field names are the JSON keys.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelContract {
    /// Must be [`CONTRACT_FORMAT`].
    pub format: String,
    /// Free text naming the checkpoint.
    pub model: String,
    pub action_space: ActionSpace,
    /// Rate the training data was recorded at; chunk step j is due at t_obs + j/action_hz.
    pub action_hz: f64,
    /// Chunk length H.
    pub horizon: usize,
    pub action_dim: usize,
    pub euler: EulerSpec,
    pub camera: CameraSpec,
    /// TCP offset along the flange z (m) that the training poses used.
    pub tcp_offset_m: f64,
    pub gripper: GripperSpec,
    pub left_right: LeftRight,
    pub single_arm: SingleArm,
    pub normalization: NormalizationSpec,
    pub heads: HeadsSpec,
    /// Dotted keys whose values are assumptions, not yet confirmed by a real checkpoint.
    pub assumptions: Vec<String>,
}

/// Every key that `assumptions` may name (groups and leaves).
pub const ASSUMPTION_KEYS: &[&str] = &[
    "action_hz",
    "horizon",
    "euler",
    "euler.order",
    "euler.wrap_rotation_deltas",
    "camera",
    "camera.convention",
    "tcp_offset_m",
    "gripper",
    "gripper.source",
    "gripper.threshold",
    "gripper.indices",
    "left_right",
    "single_arm",
    "normalization",
    "normalization.state",
    "normalization.key_action",
    "normalization.action",
    "heads",
    "heads.key_action_model",
    "heads.key_action_model.ddim_steps",
    "heads.key_action_model.cfg_scale",
    "heads.key_action_model.condition",
    "heads.key_action_model.uncondition_shape",
    "heads.key_action_model.dit",
    "heads.motion_planning_model",
    "heads.motion_planning_model.ddim_steps",
    "heads.motion_planning_model.cfg_scale",
    "heads.motion_planning_model.condition",
    "heads.motion_planning_model.uncondition_shape",
    "heads.motion_planning_model.dit",
];

/// Where a deployment fact came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FactSource {
    Config,
    Calibration,
    Dataset,
}

impl FactSource {
    pub const fn name(self) -> &'static str {
        match self {
            FactSource::Config => "config",
            FactSource::Calibration => "calibration",
            FactSource::Dataset => "dataset metadata",
        }
    }
}

/// What the daemon's config says (the parts a contract fixes).
#[derive(Clone, Debug, PartialEq)]
pub struct ConfigFacts {
    /// The executor's chunk rate.
    pub action_hz: f64,
    /// The executor's chunk length.
    pub horizon: usize,
    pub left_right: LeftRight,
    /// The executor's `gripper_threshold`.
    pub gripper_threshold: f64,
}

/// What the calibration says.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationFacts {
    /// Axes of the `cam_T_world` the calibration produced.
    pub camera_convention: CameraConvention,
    /// TCP offset the kinematics use (m).
    pub tcp_offset_m: f64,
}

/// What the dataset's metadata says (fine-tuning data, or a recording's stored contract). Each
/// field is optional: metadata that does not state a value is not compared.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DatasetFacts {
    pub fps_hz: Option<f64>,
    pub euler_order: Option<EulerOrder>,
    pub wrap_rotation_deltas: Option<bool>,
    pub camera_convention: Option<CameraConvention>,
    pub tcp_offset_m: Option<f64>,
    pub gripper_source: Option<GripperSource>,
    pub gripper_indices: Option<[usize; 2]>,
    pub left_right: Option<LeftRight>,
    pub single_arm: Option<SingleArm>,
}

/// Everything the daemon hands in for [`ModelContract::check`].
#[derive(Clone, Debug, PartialEq)]
pub struct DeploymentFacts {
    pub config: ConfigFacts,
    pub calibration: CalibrationFacts,
    /// `None` when no dataset metadata is at hand (e.g. weights downloaded alone).
    pub dataset: Option<DatasetFacts>,
}

/// One disagreement between the contract and a deployment fact.
#[derive(Clone, Debug, PartialEq)]
pub struct ContractMismatch {
    /// The contract key (dotted), e.g. `camera.convention`.
    pub key: &'static str,
    pub source: FactSource,
    pub contract_value: String,
    pub deployed_value: String,
}

impl fmt::Display for ContractMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: the model contract says {}, the {} says {}",
            self.key,
            self.contract_value,
            self.source.name(),
            self.deployed_value
        )
    }
}

/// Why a contract cannot be used.
#[derive(Debug)]
pub enum ContractError {
    /// The file could not be read.
    Read { path: String, source: std::io::Error },
    /// Not valid JSON, a missing or unknown key, or a wrong type.
    Parse { detail: String },
    /// Parsed, but its values are inconsistent or not supported by this runtime (all listed).
    Invalid { problems: Vec<String> },
    /// Consistent, but config / calibration / dataset disagree with it (all listed).
    Mismatch { mismatches: Vec<ContractMismatch> },
}

impl fmt::Display for ContractError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ContractError::Read { path, source } => {
                write!(f, "cannot read the model contract `{path}`: {source}; it ships next to the weights")
            }
            ContractError::Parse { detail } => {
                write!(f, "the model contract is not valid: {detail} (format {CONTRACT_FORMAT}; see policy/README.md)")
            }
            ContractError::Invalid { problems } => {
                write!(f, "the model contract is inconsistent in {} place(s):", problems.len())?;
                for p in problems {
                    write!(f, "\n  - {p}")?;
                }
                Ok(())
            }
            ContractError::Mismatch { mismatches } => {
                write!(
                    f,
                    "refusing to run: the deployment disagrees with the model contract in {} place(s); fix the \
                     config or calibration, or use weights trained for this setup:",
                    mismatches.len()
                )?;
                for m in mismatches {
                    write!(f, "\n  - {m}")?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for ContractError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ContractError::Read { source, .. } => Some(source),
            _ => None,
        }
    }
}

fn within(a: f64, b: f64, tolerance: f64) -> bool {
    (a - b).abs() <= tolerance
}

fn debug_name<T: fmt::Debug>(v: &T) -> String {
    // serde names are snake_case; Debug names CamelCase. Serialize gives the JSON spelling.
    format!("{v:?}")
}

fn json_name<T: Serialize + fmt::Debug>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => format!("\"{s}\""),
        Ok(other) => other.to_string(),
        Err(_) => debug_name(v),
    }
}

impl ModelContract {
    /// Parses and validates a contract.
    pub fn from_json_str(text: &str) -> Result<Self, ContractError> {
        let contract: ModelContract =
            serde_json::from_str(text).map_err(|e| ContractError::Parse { detail: e.to_string() })?;
        contract.validate()?;
        Ok(contract)
    }

    /// Reads, parses and validates a contract file.
    pub fn from_path(path: &Path) -> Result<Self, ContractError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ContractError::Read { path: path.display().to_string(), source })?;
        Self::from_json_str(&text)
    }

    /// Internal consistency and what this runtime supports; every problem is listed.
    pub fn validate(&self) -> Result<(), ContractError> {
        let mut problems = Vec::new();
        if self.format != CONTRACT_FORMAT {
            problems.push(format!("format is \"{}\"; this runtime reads \"{CONTRACT_FORMAT}\"", self.format));
        }
        if !(self.action_hz.is_finite() && self.action_hz > 0.0) {
            problems.push(format!("action_hz = {} must be a positive rate", self.action_hz));
        }
        if self.horizon != CHUNK_STEPS {
            problems.push(format!("horizon = {}; this runtime executes chunks of {CHUNK_STEPS} steps", self.horizon));
        }
        if self.action_dim != ACTION_DIM {
            problems.push(format!("action_dim = {}; the interface is {ACTION_DIM}-D", self.action_dim));
        }
        if self.euler.order != EulerOrder::RzRyRx {
            problems.push(format!(
                "euler.order = {}; this runtime implements only \"rz_ry_rx\" (R = Rz(yaw)·Ry(pitch)·Rx(roll))",
                json_name(&self.euler.order)
            ));
        }
        if self.camera.convention != CameraConvention::Opencv {
            problems.push(format!(
                "camera.convention = {}; the action space is defined in OpenCV axes (\"opencv\")",
                json_name(&self.camera.convention)
            ));
        }
        if !(self.tcp_offset_m.is_finite() && self.tcp_offset_m >= 0.0) {
            problems.push(format!("tcp_offset_m = {} must be a non-negative length", self.tcp_offset_m));
        }
        if self.gripper.indices != GRIPPER_INDICES {
            problems.push(format!(
                "gripper.indices = {:?}; this runtime places the grippers at {:?} (last entry of each arm)",
                self.gripper.indices, GRIPPER_INDICES
            ));
        }
        if !(self.gripper.threshold.is_finite() && self.gripper.threshold > 0.0 && self.gripper.threshold < 1.0) {
            problems.push(format!("gripper.threshold = {} must lie strictly between 0 and 1", self.gripper.threshold));
        }
        for (name, stats) in [
            ("normalization.state", &self.normalization.state),
            ("normalization.key_action", &self.normalization.key_action),
            ("normalization.action", &self.normalization.action),
        ] {
            if let Err(e) = stats.validate(&self.gripper.indices) {
                problems.push(format!("{name}: {e}"));
            }
        }
        for (name, head) in [
            ("heads.key_action_model", &self.heads.key_action_model),
            ("heads.motion_planning_model", &self.heads.motion_planning_model),
        ] {
            if head.ddim_steps == 0 {
                problems.push(format!("{name}.ddim_steps must be at least 1"));
            }
            if !(head.cfg_scale.is_finite() && head.cfg_scale > 0.0) {
                problems.push(format!("{name}.cfg_scale = {} must be positive (≤ 1 turns CFG off)", head.cfg_scale));
            }
            if head.condition.is_empty() {
                problems.push(format!("{name}.condition is empty; list the blocks in concatenation order"));
            }
            for b in &head.condition {
                if b.width == 0 || b.name.is_empty() {
                    problems.push(format!("{name}.condition block {:?} needs a name and a positive width", b.name));
                }
                match &b.encoder {
                    Some(EncoderSpec::Mlp { widths, .. })
                        if widths.len() < 2 || widths.contains(&0) || widths.last() != Some(&b.width) =>
                    {
                        problems.push(format!(
                            "{name}.condition block {:?}: encoder widths {widths:?} must be at least [input, output], \
                             all positive, ending at the block width {}",
                            b.name, b.width
                        ));
                    }
                    Some(EncoderSpec::WristProjector { feature_width, weights })
                        if *feature_width == 0 || weights.is_empty() =>
                    {
                        problems.push(format!(
                            "{name}.condition block {:?}: the wrist projector needs a positive feature_width and a weights name",
                            b.name
                        ));
                    }
                    _ => {}
                }
            }
            if let Some(dit) = head.dit
                && (dit.hidden == 0
                    || dit.depth == 0
                    || dit.num_heads == 0
                    || dit.mlp_ratio == 0
                    || dit.hidden % dit.num_heads != 0)
            {
                problems.push(format!(
                    "{name}.dit = {dit:?}: every size must be positive and hidden a multiple of num_heads"
                ));
            }
            let total = head.condition_width();
            let first = head.condition.first().map_or(0, |b| b.width);
            let [rows, width] = head.uncondition_shape;
            if rows != 1 || (width != first && width != total) {
                problems.push(format!(
                    "{name}.uncondition_shape = [{rows}, {width}]; expected [1, {first}] (the first block nulled) \
                     or [1, {total}] (the whole condition nulled)"
                ));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for key in &self.assumptions {
            if !ASSUMPTION_KEYS.contains(&key.as_str()) {
                problems.push(format!("assumptions names \"{key}\", which is not a contract key"));
            } else if !seen.insert(key.as_str()) {
                problems.push(format!("assumptions names \"{key}\" twice"));
            }
        }
        if problems.is_empty() { Ok(()) } else { Err(ContractError::Invalid { problems }) }
    }

    /// Compares the contract with the deployment; every disagreement is listed.
    pub fn check(&self, facts: &DeploymentFacts) -> Result<(), ContractError> {
        let mut out = Vec::new();
        let mut push = |key: &'static str, source: FactSource, contract_value: String, deployed_value: String| {
            out.push(ContractMismatch { key, source, contract_value, deployed_value });
        };
        // Written as "not within" so a NaN on either side counts as a disagreement.
        let rate_differs = |a: f64, b: f64| !within(a, b, RATE_TOLERANCE_HZ);
        let tcp_differs = |a: f64, b: f64| !within(a, b, TCP_TOLERANCE_M);

        let c = &facts.config;
        if rate_differs(self.action_hz, c.action_hz) {
            push("action_hz", FactSource::Config, format!("{} Hz", self.action_hz), format!("{} Hz", c.action_hz));
        }
        if self.horizon != c.horizon {
            push("horizon", FactSource::Config, format!("{} steps", self.horizon), format!("{} steps", c.horizon));
        }
        if self.left_right != c.left_right {
            push("left_right", FactSource::Config, json_name(&self.left_right), json_name(&c.left_right));
        }
        if !within(self.gripper.threshold, c.gripper_threshold, 1e-9) {
            push(
                "gripper.threshold",
                FactSource::Config,
                self.gripper.threshold.to_string(),
                c.gripper_threshold.to_string(),
            );
        }

        let k = &facts.calibration;
        if self.camera.convention != k.camera_convention {
            push(
                "camera.convention",
                FactSource::Calibration,
                json_name(&self.camera.convention),
                json_name(&k.camera_convention),
            );
        }
        if tcp_differs(self.tcp_offset_m, k.tcp_offset_m) {
            push(
                "tcp_offset_m",
                FactSource::Calibration,
                format!("{} m", self.tcp_offset_m),
                format!("{} m", k.tcp_offset_m),
            );
        }

        if let Some(d) = &facts.dataset {
            let s = FactSource::Dataset;
            if let Some(fps) = d.fps_hz.filter(|&fps| rate_differs(self.action_hz, fps)) {
                push("action_hz", s, format!("{} Hz", self.action_hz), format!("{fps} fps"));
            }
            if let Some(v) = d.euler_order.filter(|&v| v != self.euler.order) {
                push("euler.order", s, json_name(&self.euler.order), json_name(&v));
            }
            if let Some(v) = d.wrap_rotation_deltas.filter(|&v| v != self.euler.wrap_rotation_deltas) {
                push("euler.wrap_rotation_deltas", s, self.euler.wrap_rotation_deltas.to_string(), v.to_string());
            }
            if let Some(v) = d.camera_convention.filter(|&v| v != self.camera.convention) {
                push("camera.convention", s, json_name(&self.camera.convention), json_name(&v));
            }
            if let Some(v) = d.tcp_offset_m.filter(|&v| tcp_differs(self.tcp_offset_m, v)) {
                push("tcp_offset_m", s, format!("{} m", self.tcp_offset_m), format!("{v} m"));
            }
            if let Some(v) = d.gripper_source.filter(|&v| v != self.gripper.source) {
                push("gripper.source", s, json_name(&self.gripper.source), json_name(&v));
            }
            if let Some(v) = d.gripper_indices.filter(|&v| v != self.gripper.indices) {
                push("gripper.indices", s, format!("{:?}", self.gripper.indices), format!("{v:?}"));
            }
            if let Some(v) = d.left_right.filter(|&v| v != self.left_right) {
                push("left_right", s, json_name(&self.left_right), json_name(&v));
            }
            if let Some(v) = d.single_arm.filter(|&v| v != self.single_arm) {
                push("single_arm", s, json_name(&self.single_arm), json_name(&v));
            }
        }
        if out.is_empty() { Ok(()) } else { Err(ContractError::Mismatch { mismatches: out }) }
    }

    /// Whether `key` (or a group containing it) is listed as an unconfirmed assumption.
    pub fn is_assumption(&self, key: &str) -> bool {
        self.assumptions.iter().any(|a| key == a || (key.starts_with(a.as_str()) && key[a.len()..].starts_with('.')))
    }

    /// The wrap flag as the action-space type.
    pub fn delta_wrap(&self) -> DeltaWrap {
        DeltaWrap::from_flag(self.euler.wrap_rotation_deltas)
    }

    /// The facts this contract would agree with (for tests and `hvla check`'s "expected" column).
    pub fn matching_facts(&self) -> DeploymentFacts {
        DeploymentFacts {
            config: ConfigFacts {
                action_hz: self.action_hz,
                horizon: self.horizon,
                left_right: self.left_right,
                gripper_threshold: self.gripper.threshold,
            },
            calibration: CalibrationFacts {
                camera_convention: self.camera.convention,
                tcp_offset_m: self.tcp_offset_m,
            },
            dataset: Some(DatasetFacts {
                fps_hz: Some(self.action_hz),
                euler_order: Some(self.euler.order),
                wrap_rotation_deltas: Some(self.euler.wrap_rotation_deltas),
                camera_convention: Some(self.camera.convention),
                tcp_offset_m: Some(self.tcp_offset_m),
                gripper_source: Some(self.gripper.source),
                gripper_indices: Some(self.gripper.indices),
                left_right: Some(self.left_right),
                single_arm: Some(self.single_arm),
            }),
        }
    }
}
