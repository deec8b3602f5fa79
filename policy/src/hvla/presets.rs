//! DiT sizes: the presets S/B/L of CogACT (`hvla-model.md` §1.2), a tiny size for tests, and the full configuration of one head.

use crate::contract::DitSpec;

/// Sinusoid channels of the timestep embedding (`frequency_embedding_size`).
pub const FREQ_DIM: usize = 256;
/// Epsilon of every (non-affine) LayerNorm in the DiT.
pub const LN_EPS: f32 = 1e-6;
/// `max_period` of the timestep sinusoid.
pub const MAX_PERIOD: f64 = 10_000.0;

/// A named DiT size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// 2 blocks of 32 (4 heads of 8): the parity fixtures' size, fast enough for `cargo test`.
    Tiny,
    /// 6 × 384, 4 heads.
    DitS,
    /// 12 × 768, 12 heads (what the paper's "~89 M" heads match).
    DitB,
    /// 24 × 1024, 16 heads.
    DitL,
}

impl Preset {
    pub const fn spec(self) -> DitSpec {
        let (depth, hidden, num_heads) = match self {
            Preset::Tiny => (2, 32, 4),
            Preset::DitS => (6, 384, 4),
            Preset::DitB => (12, 768, 12),
            Preset::DitL => (24, 1024, 16),
        };
        DitSpec { hidden, depth, num_heads, mlp_ratio: 4 }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Preset::Tiny => "tiny",
            Preset::DitS => "DiT-S",
            Preset::DitB => "DiT-B",
            Preset::DitL => "DiT-L",
        }
    }
}

/// Everything that fixes one head's tensor shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DitConfig {
    pub dit: DitSpec,
    /// A: 14 for the two-arm interface.
    pub action_dim: usize,
    /// T: actions per sample (KAM 1, MPM 16); the sequence has T + 1 tokens.
    pub horizon: usize,
    /// C: width of the concatenated condition vector.
    pub cond_dim: usize,
    /// Width of the learned null condition (`[1, C_u]`): C, or the first block's width.
    pub uncond_dim: usize,
}

impl DitConfig {
    pub const fn hidden(&self) -> usize {
        self.dit.hidden
    }
    pub const fn head_dim(&self) -> usize {
        self.dit.hidden / self.dit.num_heads
    }
    pub const fn mlp_hidden(&self) -> usize {
        self.dit.hidden * self.dit.mlp_ratio
    }
    /// Tokens per sample: the condition token plus T actions.
    pub const fn tokens(&self) -> usize {
        self.horizon + 1
    }
    /// The key-action model: T = 1.
    pub const fn key_action(dit: DitSpec, cond_dim: usize, uncond_dim: usize) -> Self {
        DitConfig { dit, action_dim: crate::ACTION_DIM, horizon: 1, cond_dim, uncond_dim }
    }
    /// The motion planning model: T = H = 16.
    pub const fn motion_planning(dit: DitSpec, cond_dim: usize, uncond_dim: usize) -> Self {
        DitConfig { dit, action_dim: crate::ACTION_DIM, horizon: crate::CHUNK_STEPS, cond_dim, uncond_dim }
    }
}
