//! The embedded H-VLA heads: the Key-Action Model and the Motion Planning Model (CogACT-style DiTs), their conditioning, DDIM with classifier-free guidance, and the adaptive ensemble.
//!
//! What the heads compute is `shared/docs/hvla-model.md` section 1 and the paper's model
//! sections; the widths the paper leaves open come from the model contract
//! ([`crate::contract::EncoderSpec`], [`crate::contract::DitSpec`]) and are checked against the
//! tensor shapes at load. Everything is f32 except the schedule tables (f64, cast per step as
//! upstream does). Parity with a PyTorch rewrite of the same maths is asserted in
//! `policy/tests/hvla_parity.rs` on fixtures made by `tools/hvla_heads_reference.py`.
//!
//! Modules, in data-flow order:
//! - [`presets`]: DiT-S/B/L, the tiny test size, and a head's [`presets::DitConfig`].
//! - [`weights`]: tensors from safetensors; the whole file checked against the contract's tensor
//!   list first (every missing, unexpected, wrongly shaped key in one error), then read strictly.
//! - [`kernels`]: CPU kernels (packed matmul with fused bias/GELU/residual, LayerNorm, attention).
//! - [`dit`]: the DiT forward, on CPU with [`kernels`] or on any candle device (`cuda`).
//! - [`schedule`]: the cosine schedule, "ddimN" respacing, per-step f32 coefficients.
//! - [`ddim`]: the η = 0 sampler with CFG batched as one forward of two.
//! - [`heads`]: the two heads with their conditioning MLPs, wrist projection, normalization.
//! - [`ensemble`]: CogACT's adaptive ensembler over successive chunks.

pub mod ddim;
pub mod dit;
pub mod ensemble;
pub mod heads;
pub mod kernels;
pub mod presets;
pub mod schedule;
pub mod weights;

use core::fmt;

pub use dit::{Dit, Engine};
pub use ensemble::AdaptiveEnsembler;
pub use heads::{Head, HeadsOutput, HeadsQuery, HvlaHeads};
pub use presets::{DitConfig, Preset};
pub use schedule::DdimSchedule;

/// Why the heads could not be built or could not answer. Each names what to fix.
#[derive(Debug)]
pub enum HeadsError {
    /// A tensor the contract implies is not in the weights file.
    MissingTensor { key: String },
    /// A tensor has another shape than the contract implies.
    TensorShape { key: String, expected: Vec<usize>, found: Vec<usize> },
    /// A tensor under a head's prefix that nothing reads (a layout the loader does not know).
    UnexpectedTensor { key: String },
    /// The whole file against the contract's tensor list ([`weights::check_layout`]), before any
    /// head loads: every missing tensor with the shape it should have, every tensor nothing reads
    /// (with its shape), every wrong shape as (key, expected, found).
    WeightsMismatch {
        missing: Vec<(String, Vec<usize>)>,
        unexpected: Vec<(String, Vec<usize>)>,
        wrong_shape: Vec<(String, Vec<usize>, Vec<usize>)>,
    },
    /// The weights file cannot be read as safetensors (opened, header parsed).
    WeightsFile { path: String, message: String },
    /// The contract lacks something the heads need, or names something they do not know.
    Contract { message: String },
    /// An input has the wrong length.
    InputShape { what: String, expected: usize, found: usize },
    /// An input holds a NaN or an infinity.
    NonFinite { what: String, index: usize, value: f32 },
    /// The DDIM spacing cannot be built.
    Schedule { message: String },
    /// The tensor library failed (file, device, kernel).
    Candle(candle_core::Error),
}

impl fmt::Display for HeadsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HeadsError::MissingTensor { key } => {
                write!(
                    f,
                    "tensor `{key}` is missing from the weights; re-export the checkpoint with the contract's layout"
                )
            }
            HeadsError::TensorShape { key, expected, found } => write!(
                f,
                "tensor `{key}` has shape {found:?}, the contract implies {expected:?}; the contract and the weights disagree"
            ),
            HeadsError::UnexpectedTensor { key } => {
                write!(f, "tensor `{key}` is not read by the heads; the contract does not describe these weights")
            }
            HeadsError::WeightsMismatch { missing, unexpected, wrong_shape } => {
                weights::fmt_mismatch(f, missing, unexpected, wrong_shape)
            }
            HeadsError::WeightsFile { path, message } => write!(f, "weights file `{path}`: {message}"),
            HeadsError::Contract { message } => write!(f, "model contract: {message}"),
            HeadsError::InputShape { what, expected, found } => {
                write!(f, "input `{what}` has {found} values, expected {expected}")
            }
            HeadsError::NonFinite { what, index, value } => {
                write!(f, "input `{what}`[{index}] = {value} is not finite; the heads refuse it")
            }
            HeadsError::Schedule { message } => write!(f, "DDIM schedule: {message}"),
            HeadsError::Candle(e) => write!(f, "tensor library: {e}"),
        }
    }
}

impl std::error::Error for HeadsError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            HeadsError::Candle(e) => Some(e),
            _ => None,
        }
    }
}

impl From<candle_core::Error> for HeadsError {
    fn from(e: candle_core::Error) -> Self {
        HeadsError::Candle(e)
    }
}

/// Refuses a wrong length or a non-finite value, naming the input.
pub(crate) fn check_input(what: &str, values: &[f32], expected: usize) -> Result<(), HeadsError> {
    if values.len() != expected {
        return Err(HeadsError::InputShape { what: what.to_string(), expected, found: values.len() });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(HeadsError::NonFinite { what: what.to_string(), index, value });
    }
    Ok(())
}
