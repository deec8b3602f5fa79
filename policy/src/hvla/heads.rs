//! The two heads and one query through both: conditions built from the contract's blocks (features passed in, conditioning MLPs, wrist projection), KAM, then MPM on the key-action, normalization at both ends.
//!
//! Tensor layout of a weights file (PyTorch names, f32 or any float dtype):
//! `kam.net.*` / `mpm.net.*` the DiTs (`hvla-model.md` §1.3), `{head}.encoders.{block}.{2i}.*`
//! each conditioning MLP (`nn.Sequential` of Linear and activation), `{head}.encoders.{weights}.*`
//! a wrist projector. What the contract does not fix is refused, not guessed.
//!
//! Order of one query (`HvlaHeads::query_with_noise`), all inputs checked for shape and finiteness:
//! 1. state → normalized with the contract's state statistics (f64, then f32);
//! 2. KAM condition = its blocks in order, e.g. [cognition, state_mlp(state_n)]; the null condition
//!    replaces the first block or the whole vector, as the `uncondition` shape says;
//! 3. DDIM (+ CFG) → key-action, normalized; un-normalized with the key-action statistics
//!    (grippers binarized), then normalized again for the MPM (what training fed it: the
//!    normalized ground-truth key-action, grippers 0/1) **[assumption, `hvla-model.md` §6.5]**;
//! 4. MPM condition, e.g. [cognition, dino_cls, wrist_left, wrist_right, wrist_mask_mlp(mask),
//!    state_key_action_mlp([state_n, key_n])]; a wrist view is its patches mean-pooled, projected,
//!    and multiplied by its mask bit (a missing view: zeros in, bit 0, zeros out);
//! 5. DDIM (+ CFG) → the 16 × 14 chunk, un-normalized with the action statistics.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use super::ddim::{self, EmbeddedCondition};
use super::dit::{Dit, Engine, UNUSED_KEYS};
use super::kernels::{self, Epilogue, PackedLinear};
use super::presets::DitConfig;
use super::schedule::{DdimSchedule, TRAIN_STEPS};
use super::weights::{self, WeightMap};
use super::{HeadsError, check_input};
use crate::contract::{Activation, EncoderSpec, HeadSpec, ModelContract, NormalizationSpec};
use crate::{ACTION_DIM, CHUNK_STEPS, DualVector};

/// Tensor prefix of the key-action model.
pub const KAM_PREFIX: &str = "kam.";
/// Tensor prefix of the motion planning model.
pub const MPM_PREFIX: &str = "mpm.";

/// The two heads as a weights file holds them: contract name, tensor prefix, horizon T. One table
/// so the loader and the whole-file check ([`super::weights::expected_tensors`]) cannot disagree.
pub const HEAD_LAYOUT: [(&str, &str, usize); 2] =
    [("key_action_model", KAM_PREFIX, 1), ("motion_planning_model", MPM_PREFIX, CHUNK_STEPS)];

/// The contract entry of head `name` (one of [`HEAD_LAYOUT`]'s names).
pub fn head_spec<'c>(contract: &'c ModelContract, name: &str) -> &'c HeadSpec {
    if name == "key_action_model" { &contract.heads.key_action_model } else { &contract.heads.motion_planning_model }
}

/// The DiT shapes of head `name` from its contract entry: what fixes every tensor shape.
pub fn dit_config(name: &str, spec: &HeadSpec, horizon: usize) -> Result<DitConfig, HeadsError> {
    let dit = spec
        .dit
        .ok_or_else(|| contract_err(format!("heads.{name}.dit is missing (hidden, depth, num_heads, mlp_ratio)")))?;
    Ok(DitConfig {
        dit,
        action_dim: ACTION_DIM,
        horizon,
        cond_dim: spec.condition_width(),
        uncond_dim: spec.uncondition_shape[1],
    })
}

/// The tensors of head `name`'s condition encoders under `prefix` (`{prefix}encoders.*`), with
/// shapes, in the order [`Head::load`] reads them; a wrist projector shared by both views once.
pub fn encoder_tensors(name: &str, spec: &HeadSpec, prefix: &str) -> Result<Vec<(String, Vec<usize>)>, HeadsError> {
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    for b in &spec.condition {
        match &b.encoder {
            None => {}
            Some(EncoderSpec::Mlp { widths, .. }) => {
                for (i, pair) in widths.windows(2).enumerate() {
                    let key = format!("{prefix}encoders.{}.{}", b.name, 2 * i);
                    out.push((format!("{key}.weight"), vec![pair[1], pair[0]]));
                    out.push((format!("{key}.bias"), vec![pair[1]]));
                }
            }
            Some(EncoderSpec::WristProjector { feature_width, weights }) => {
                let key = format!("{prefix}encoders.{weights}");
                let shape = vec![b.width, *feature_width];
                match out.iter().find(|(k, _)| *k == format!("{key}.weight")) {
                    Some((_, s)) if *s == shape => {}
                    Some(_) => {
                        return Err(contract_err(format!(
                            "heads.{name}: wrist projector {weights:?} is shared by blocks of different widths"
                        )));
                    }
                    None => {
                        out.push((format!("{key}.weight"), shape));
                        out.push((format!("{key}.bias"), vec![b.width]));
                    }
                }
            }
        }
    }
    Ok(out)
}

/// What an MLP block reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum MlpInput {
    /// The normalized state (14).
    State,
    /// [normalized state, normalized key-action] (28).
    StateKeyAction,
    /// The wrist-camera mask (2).
    WristMask,
}

impl MlpInput {
    fn for_block(name: &str) -> Option<Self> {
        match name {
            "state_mlp" => Some(MlpInput::State),
            "state_key_action_mlp" => Some(MlpInput::StateKeyAction),
            "wrist_mask_mlp" => Some(MlpInput::WristMask),
            _ => None,
        }
    }
    const fn width(self) -> usize {
        match self {
            MlpInput::State => ACTION_DIM,
            MlpInput::StateKeyAction => 2 * ACTION_DIM,
            MlpInput::WristMask => 2,
        }
    }
}

#[derive(Debug)]
enum Block {
    /// A feature passed in as is.
    Cognition {
        width: usize,
    },
    DinoCls {
        width: usize,
    },
    Mlp {
        input: MlpInput,
        layers: Vec<PackedLinear>,
        activation: Activation,
    },
    /// View 0 = left, 1 = right; `projector` indexes the head's projectors.
    Wrist {
        view: usize,
        feature_width: usize,
        projector: usize,
    },
}

/// The inputs a head's condition may read, before any head-side processing.
#[derive(Clone, Copy, Debug)]
pub struct ConditionInputs<'a> {
    /// The VLM's cognition feature (post-norm hidden state of the action token).
    pub cognition: &'a [f32],
    /// DINOv2's CLS feature (MPM).
    pub dino_cls: &'a [f32],
    /// The normalized state.
    pub state_n: &'a [f32; ACTION_DIM],
    /// The normalized key-action condition (MPM only).
    pub key_action_n: Option<&'a [f32; ACTION_DIM]>,
    /// Per view (left, right): fused patch features, patches × feature_width, row-major; `None`
    /// when the camera is missing.
    pub wrist_patches: [Option<&'a [f32]>; 2],
}

/// One diffusion head: its DiT, its condition blocks, its schedule and guidance.
#[derive(Debug)]
pub struct Head {
    name: &'static str,
    dit: Dit,
    blocks: Vec<Block>,
    projectors: Vec<PackedLinear>,
    schedule: DdimSchedule,
    /// The DiT's t-embedding for each schedule step (constant per head).
    t_embeddings: Vec<Vec<f32>>,
    /// Guidance scale; CFG runs when it is above 1 (as upstream).
    cfg_scale: f32,
}

fn contract_err(message: String) -> HeadsError {
    HeadsError::Contract { message }
}

impl Head {
    /// Builds head `name` (`key_action_model` or `motion_planning_model`) from its contract entry
    /// and the tensors under `prefix`; every shape is checked and every tensor there must be read.
    pub fn load(
        name: &'static str,
        spec: &HeadSpec,
        horizon: usize,
        map: &mut WeightMap,
        prefix: &str,
        engine: Engine,
    ) -> Result<Self, HeadsError> {
        let config = dit_config(name, spec, horizon)?;
        let dit = Dit::load(map, &format!("{prefix}net."), config, engine)?;
        let mut blocks = Vec::with_capacity(spec.condition.len());
        let mut projectors: Vec<PackedLinear> = Vec::new();
        let mut projector_names: HashMap<String, usize> = HashMap::new();
        for b in &spec.condition {
            let block = match (&b.encoder, b.name.as_str()) {
                (None, "cognition") => Block::Cognition { width: b.width },
                (None, "dino_cls") => Block::DinoCls { width: b.width },
                (None, other) => {
                    return Err(contract_err(format!(
                        "heads.{name}.condition block {other:?} has no encoder; only cognition and dino_cls are passed in as is"
                    )));
                }
                (Some(EncoderSpec::Mlp { widths, activation }), block_name) => {
                    let input = MlpInput::for_block(block_name).ok_or_else(|| {
                        contract_err(format!(
                            "heads.{name}.condition block {block_name:?}: an MLP block must be state_mlp, state_key_action_mlp or wrist_mask_mlp"
                        ))
                    })?;
                    if widths.first() != Some(&input.width()) {
                        return Err(contract_err(format!(
                            "heads.{name}.condition block {block_name:?}: the MLP reads {} values, its widths start at {:?}",
                            input.width(),
                            widths.first()
                        )));
                    }
                    let mut layers = Vec::new();
                    for (i, pair) in widths.windows(2).enumerate() {
                        let key = format!("{prefix}encoders.{block_name}.{}", 2 * i);
                        let w = map.get(&format!("{key}.weight"), &[pair[1], pair[0]])?;
                        let bias = map.get(&format!("{key}.bias"), &[pair[1]])?;
                        layers.push(PackedLinear::new(&w.data, &bias.data, pair[1], pair[0]));
                    }
                    Block::Mlp { input, layers, activation: *activation }
                }
                (Some(EncoderSpec::WristProjector { feature_width, weights }), block_name) => {
                    let view = match block_name {
                        "wrist_left" => 0,
                        "wrist_right" => 1,
                        _ => {
                            return Err(contract_err(format!(
                                "heads.{name}.condition block {block_name:?}: a wrist projector block must be wrist_left or wrist_right"
                            )));
                        }
                    };
                    let projector = match projector_names.get(weights) {
                        Some(&i) if (projectors[i].k_in, projectors[i].n_out) == (*feature_width, b.width) => i,
                        Some(_) => {
                            return Err(contract_err(format!(
                                "heads.{name}: wrist projector {weights:?} is shared by blocks of different widths"
                            )));
                        }
                        None => {
                            let key = format!("{prefix}encoders.{weights}");
                            let w = map.get(&format!("{key}.weight"), &[b.width, *feature_width])?;
                            let bias = map.get(&format!("{key}.bias"), &[b.width])?;
                            projectors.push(PackedLinear::new(&w.data, &bias.data, b.width, *feature_width));
                            projector_names.insert(weights.clone(), projectors.len() - 1);
                            projectors.len() - 1
                        }
                    };
                    Block::Wrist { view, feature_width: *feature_width, projector }
                }
            };
            blocks.push(block);
        }
        let allowed: Vec<String> = UNUSED_KEYS.iter().map(|k| format!("net.{k}")).collect();
        map.check_all_read(prefix, &allowed.iter().map(String::as_str).collect::<Vec<_>>())?;
        let schedule = DdimSchedule::new(TRAIN_STEPS, spec.ddim_steps as usize)?;
        let t_embeddings = schedule.steps.iter().map(|s| dit.timestep_embedding(s.t)).collect();
        Ok(Head { name, dit, blocks, projectors, schedule, t_embeddings, cfg_scale: spec.cfg_scale as f32 })
    }

    pub fn name(&self) -> &'static str {
        self.name
    }

    pub fn dit(&self) -> &Dit {
        &self.dit
    }

    pub fn schedule(&self) -> &DdimSchedule {
        &self.schedule
    }

    /// The concatenated condition vector (`cond_dim` values) from the inputs.
    pub fn condition(&self, inputs: &ConditionInputs<'_>) -> Result<Vec<f32>, HeadsError> {
        let mut z = Vec::with_capacity(self.dit.config().cond_dim);
        let mask = [inputs.wrist_patches[0].is_some() as u8 as f32, inputs.wrist_patches[1].is_some() as u8 as f32];
        for block in &self.blocks {
            match block {
                Block::Cognition { width } => {
                    check_input("cognition", inputs.cognition, *width)?;
                    z.extend_from_slice(inputs.cognition);
                }
                Block::DinoCls { width } => {
                    check_input("dino_cls", inputs.dino_cls, *width)?;
                    z.extend_from_slice(inputs.dino_cls);
                }
                Block::Mlp { input, layers, activation } => {
                    let mut x: Vec<f32> = match input {
                        MlpInput::State => inputs.state_n.to_vec(),
                        MlpInput::StateKeyAction => {
                            let key = inputs.key_action_n.ok_or_else(|| {
                                contract_err(format!(
                                    "heads.{}: state_key_action_mlp needs the key-action, which only the motion planning model gets",
                                    self.name
                                ))
                            })?;
                            inputs.state_n.iter().chain(key.iter()).copied().collect()
                        }
                        MlpInput::WristMask => mask.to_vec(),
                    };
                    check_input(input_name(*input), &x, input.width())?;
                    for (i, layer) in layers.iter().enumerate() {
                        let mut y = vec![0.0; layer.n_out];
                        layer.forward(&x, 1, &mut y, Epilogue::Bias);
                        if i + 1 < layers.len() {
                            y.iter_mut().for_each(|v| *v = activate(*activation, *v));
                        }
                        x = y;
                    }
                    z.extend_from_slice(&x);
                }
                Block::Wrist { view, feature_width, projector } => {
                    let proj = &self.projectors[*projector];
                    match inputs.wrist_patches[*view] {
                        Some(patches) => {
                            let what = if *view == 0 { "wrist_left patches" } else { "wrist_right patches" };
                            if patches.is_empty() || patches.len() % feature_width != 0 {
                                return Err(HeadsError::InputShape {
                                    what: what.into(),
                                    expected: *feature_width,
                                    found: patches.len(),
                                });
                            }
                            check_input(what, patches, patches.len())?;
                            let count = patches.len() / feature_width;
                            // Mean over patches (f32 sums, as torch's mean on f32).
                            let mut pooled = vec![0.0f32; *feature_width];
                            for p in patches.chunks_exact(*feature_width) {
                                pooled.iter_mut().zip(p).for_each(|(s, v)| *s += v);
                            }
                            pooled.iter_mut().for_each(|s| *s /= count as f32);
                            let mut y = vec![0.0; proj.n_out];
                            proj.forward(&pooled, 1, &mut y, Epilogue::Bias);
                            z.extend_from_slice(&y);
                        }
                        // Zero-filled and masked: the projection of zeros times bit 0.
                        None => z.extend(std::iter::repeat_n(0.0, proj.n_out)),
                    }
                }
            }
        }
        Ok(z)
    }

    /// The null condition for `z` (`cond_dim` values): the learned vector in place of the first
    /// block, or of the whole condition, as its shape says.
    pub fn uncondition(&self, z: &[f32]) -> Vec<f32> {
        let u = self.dit.uncondition();
        let mut out = u.to_vec();
        out.extend_from_slice(z.get(u.len()..).unwrap_or_default());
        out
    }

    /// Whether this head samples with guidance.
    pub fn uses_cfg(&self) -> bool {
        self.cfg_scale > 1.0
    }

    /// Samples one output (`T · 14`, normalized) for condition `z` from `noise` (`T · 14`).
    pub fn sample(&self, z: &[f32], noise: &[f32]) -> Result<Vec<f32>, HeadsError> {
        check_input("condition", z, self.dit.config().cond_dim)?;
        let h = self.dit.config().hidden();
        let condition = if self.uses_cfg() {
            let mut both = z.to_vec();
            both.extend(self.uncondition(z));
            let mut emb = self.dit.embed_condition(&both, 2)?;
            let uncond = emb.split_off(h);
            EmbeddedCondition { cond: emb, guidance: Some((uncond, self.cfg_scale)) }
        } else {
            EmbeddedCondition { cond: self.dit.embed_condition(z, 1)?, guidance: None }
        };
        ddim::sample(&self.dit, &self.schedule, &self.t_embeddings, &condition, noise, 1)
    }
}

fn input_name(input: MlpInput) -> &'static str {
    match input {
        MlpInput::State => "state",
        MlpInput::StateKeyAction => "state and key-action",
        MlpInput::WristMask => "wrist mask",
    }
}

fn activate(activation: Activation, x: f32) -> f32 {
    match activation {
        Activation::Silu => kernels::silu(x),
        Activation::Gelu => 0.5 * x * (1.0 + candle_core::cpu::erf::erf_f32(x * core::f32::consts::FRAC_1_SQRT_2)),
        Activation::GeluTanh => kernels::gelu_tanh(x),
        Activation::Relu => x.max(0.0),
    }
}

/// One observation's inputs to the heads.
#[derive(Clone, Copy, Debug)]
pub struct HeadsQuery<'a> {
    /// The state `u_obs`, physical units (camera frame, grippers 0/1).
    pub state: DualVector,
    pub cognition: &'a [f32],
    pub dino_cls: &'a [f32],
    /// Fused patch features per wrist view (patches × feature width), `None` = camera missing.
    pub wrist_patches: [Option<&'a [f32]>; 2],
}

/// What one query produces.
#[derive(Clone, Debug, PartialEq)]
pub struct HeadsOutput {
    /// The key-action, physical units (absolute camera-frame pose, grippers 0/1).
    pub key_action: DualVector,
    /// The KAM's raw output (normalized).
    pub key_action_normalized: [f32; ACTION_DIM],
    /// The chunk's 16 deltas, physical units.
    pub chunk: [DualVector; CHUNK_STEPS],
    /// The MPM's raw output (normalized), 16 × 14 row-major.
    pub chunk_normalized: Vec<f32>,
}

/// Both heads with the contract's statistics.
#[derive(Debug)]
pub struct HvlaHeads {
    pub kam: Head,
    pub mpm: Head,
    normalization: NormalizationSpec,
    gripper_indices: [usize; 2],
    gripper_threshold: f64,
}

impl HvlaHeads {
    /// Builds both heads from a validated contract and a weights map. The map is first checked
    /// as a whole against the contract's tensor list ([`weights::check_layout`]: every missing,
    /// unexpected and wrongly shaped tensor in one [`HeadsError::WeightsMismatch`]), then each head
    /// loads strictly (see [`Head::load`]).
    pub fn from_contract(contract: &ModelContract, map: &mut WeightMap, engine: Engine) -> Result<Self, HeadsError> {
        contract.validate().map_err(|e| contract_err(e.to_string()))?;
        weights::check_layout(&weights::expected_tensors(contract)?, map.shapes())?;
        let [(kam_name, kam_prefix, kam_t), (mpm_name, mpm_prefix, mpm_t)] = HEAD_LAYOUT;
        let kam = Head::load(kam_name, head_spec(contract, kam_name), kam_t, map, kam_prefix, engine.clone())?;
        let mpm = Head::load(mpm_name, head_spec(contract, mpm_name), mpm_t, map, mpm_prefix, engine)?;
        Ok(HvlaHeads {
            kam,
            mpm,
            normalization: contract.normalization.clone(),
            gripper_indices: contract.gripper.indices,
            gripper_threshold: contract.gripper.threshold,
        })
    }

    /// [`HvlaHeads::from_contract`] with the tensors of a safetensors file. The file's header
    /// (names, shapes) is checked against the contract before any tensor data is read, so a
    /// checkpoint of the wrong layout fails at once with the full list, not after reading it.
    pub fn load(contract: &ModelContract, path: &Path, engine: Engine) -> Result<Self, HeadsError> {
        contract.validate().map_err(|e| contract_err(e.to_string()))?;
        weights::check_layout(&weights::expected_tensors(contract)?, weights::read_safetensors_shapes(path)?)?;
        Self::from_contract(contract, &mut WeightMap::from_file(path)?, engine)
    }

    /// One query with standard-normal noise drawn here.
    pub fn query(&self, q: &HeadsQuery<'_>) -> Result<HeadsOutput, HeadsError> {
        let draw =
            |n: usize| -> Result<Vec<f32>, HeadsError> { Ok(Tensor::randn(0f32, 1f32, n, &Device::Cpu)?.to_vec1()?) };
        self.query_with_noise(q, &draw(ACTION_DIM)?, &draw(CHUNK_STEPS * ACTION_DIM)?)
    }

    /// One query with the given initial noise (KAM: 14, MPM: 16 × 14): deterministic.
    pub fn query_with_noise(
        &self,
        q: &HeadsQuery<'_>,
        noise_key: &[f32],
        noise_chunk: &[f32],
    ) -> Result<HeadsOutput, HeadsError> {
        if let Some((index, &value)) = q.state.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(HeadsError::NonFinite { what: "state".into(), index, value: value as f32 });
        }
        let norm = &self.normalization;
        let state_n = norm.state.normalize(&q.state).map(|v| v as f32);
        let mut inputs = ConditionInputs {
            cognition: q.cognition,
            dino_cls: q.dino_cls,
            state_n: &state_n,
            key_action_n: None,
            wrist_patches: q.wrist_patches,
        };
        let zk = self.kam.condition(&inputs)?;
        let key_n = self.kam.sample(&zk, noise_key)?;
        let key_action_normalized: [f32; ACTION_DIM] = key_n[..ACTION_DIM].try_into().expect("KAM returns 14 values");
        let key_action = norm.key_action.unnormalize(
            &key_action_normalized.map(|v| v as f64),
            &self.gripper_indices,
            self.gripper_threshold,
        );
        let key_cond = norm.key_action.normalize(&key_action).map(|v| v as f32);
        inputs.key_action_n = Some(&key_cond);
        let za = self.mpm.condition(&inputs)?;
        let chunk_normalized = self.mpm.sample(&za, noise_chunk)?;
        let mut chunk = [[0.0; ACTION_DIM]; CHUNK_STEPS];
        for (row, out) in chunk_normalized.chunks_exact(ACTION_DIM).zip(chunk.iter_mut()) {
            let r: DualVector = core::array::from_fn(|i| row[i] as f64);
            *out = norm.action.unnormalize(&r, &self.gripper_indices, self.gripper_threshold);
        }
        Ok(HeadsOutput { key_action, key_action_normalized, chunk, chunk_normalized })
    }
}
