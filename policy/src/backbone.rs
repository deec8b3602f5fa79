//! The backbone interface: from an observation to the features the H-VLA heads are conditioned on (the cognition feature f_cog, DINOv2's CLS feature f_cls, per-view wrist patch features and the wrist mask), and a deterministic test backbone that refuses real buses.
//!
//! Dimensions (`hvla-model.md` §2, §4, §6.1): Prismatic `dinosiglip-vit-so-224px` + LLaMA-2-7B
//! gives f_cog = the last layer's post-norm hidden state at the action token, **4096**; f_cls =
//! DINOv2-L's CLS, **1024**; a wrist view = its fused DINO+SigLIP patch features, **256 patches ×
//! 2176** (`[DINO 1024, SigLIP 1152]` per patch), which the MPM's wrist projector mean-pools and
//! projects. A missing wrist camera is `None` with its mask bit 0 (the heads zero-fill it).
//! The contract's condition blocks fix the first two widths ([`BackboneDims::from_contract`]);
//! the wrist layout is not in the contract yet, so it stays at Prismatic's.
//!
//! The real backbone (the Prismatic VLM) is a later issue; it will implement [`Backbone`]. The
//! [`TestBackbone`] stands in for it in tests and simulation: features computed from image
//! statistics and the prompt, deterministic, in [−1, 1]. It means nothing, so it refuses
//! [`BusKind::Real`] always (SPEC §4: the embedded backend with a test backbone is refused outside
//! tests); there is no override, unlike the demo's.

use core::fmt;

use crate::backends::demo::BusKind;
use crate::contract::ModelContract;
use crate::observation::{CameraFrame, Observation};

/// The feature sizes a backbone produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BackboneDims {
    /// f_cog width (4096).
    pub cognition: usize,
    /// f_cls width (1024).
    pub dino_cls: usize,
    /// Patches per wrist view (256 = 16 × 16 at 224 px, patch 14).
    pub wrist_patches: usize,
    /// Features per wrist patch (2176 = DINO 1024 + SigLIP 1152).
    pub wrist_feature_width: usize,
}

impl BackboneDims {
    /// Prismatic `prism-dinosiglip-224px+7b`, as H-VLA (through CogACT) uses it.
    pub const PRISMATIC_DINOSIGLIP_224: BackboneDims =
        BackboneDims { cognition: 4096, dino_cls: 1024, wrist_patches: 256, wrist_feature_width: 2176 };

    /// f_cog and f_cls widths from the contract's `cognition` / `dino_cls` condition blocks (the
    /// wrist layout from Prismatic's); a block missing from both heads keeps Prismatic's width,
    /// two heads that disagree are refused.
    pub fn from_contract(contract: &ModelContract) -> Result<BackboneDims, BackboneError> {
        let mut dims = BackboneDims::PRISMATIC_DINOSIGLIP_224;
        for (name, slot) in [("cognition", &mut dims.cognition), ("dino_cls", &mut dims.dino_cls)] {
            let heads = [&contract.heads.key_action_model, &contract.heads.motion_planning_model];
            let widths: Vec<usize> =
                heads.iter().flat_map(|h| h.condition.iter()).filter(|b| b.name == name).map(|b| b.width).collect();
            if let Some(&first) = widths.first() {
                if widths.iter().any(|&w| w != first) {
                    return Err(BackboneError::Contract {
                        detail: format!("the heads' `{name}` blocks disagree on the width: {widths:?}"),
                    });
                }
                *slot = first;
            }
        }
        Ok(dims)
    }

    /// Floats in one wrist view.
    pub const fn wrist_len(&self) -> usize {
        self.wrist_patches * self.wrist_feature_width
    }
}

/// What a backbone hands the heads for one observation.
#[derive(Clone, PartialEq)]
pub struct BackboneFeatures {
    /// The cognition feature f_cog.
    pub f_cog: Vec<f32>,
    /// DINOv2's CLS feature f_cls.
    pub f_cls: Vec<f32>,
    /// Per wrist view `[left, right]`: patches × feature width, row-major; `None` where the camera
    /// is missing.
    pub wrist: [Option<Vec<f32>>; 2],
    /// `[left, right]`: whether each view is present (always `wrist[i].is_some()`).
    pub wrist_mask: [bool; 2],
}

impl fmt::Debug for BackboneFeatures {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("BackboneFeatures")
            .field("f_cog_len", &self.f_cog.len())
            .field("f_cls_len", &self.f_cls.len())
            .field("wrist_len", &self.wrist.each_ref().map(|w| w.as_ref().map(Vec::len)))
            .field("wrist_mask", &self.wrist_mask)
            .finish()
    }
}

impl BackboneFeatures {
    /// Checks sizes, finiteness and the mask against `dims`; a backbone calls this on what it
    /// returns, so the heads never see a mis-sized or non-finite feature.
    pub fn check(&self, dims: &BackboneDims) -> Result<(), BackboneError> {
        let sized = |what: &'static str, v: &[f32], expected: usize| -> Result<(), BackboneError> {
            if v.len() != expected {
                return Err(BackboneError::Shape { what, expected, got: v.len() });
            }
            match v.iter().position(|x| !x.is_finite()) {
                Some(index) => Err(BackboneError::NonFinite { what, index }),
                None => Ok(()),
            }
        };
        sized("f_cog", &self.f_cog, dims.cognition)?;
        sized("f_cls", &self.f_cls, dims.dino_cls)?;
        for (i, what) in ["wrist_left", "wrist_right"].into_iter().enumerate() {
            if self.wrist_mask[i] != self.wrist[i].is_some() {
                return Err(BackboneError::MaskMismatch { view: what, mask: self.wrist_mask[i] });
            }
            if let Some(w) = &self.wrist[i] {
                sized(what, w, dims.wrist_len())?;
            }
        }
        Ok(())
    }

    /// The wrist views as slices, in the heads' `[left, right]` order.
    pub fn wrist_views(&self) -> [Option<&[f32]>; 2] {
        self.wrist.each_ref().map(|w| w.as_deref())
    }
}

/// Why a backbone gave no features, or could not be built.
#[derive(Clone, Debug, PartialEq)]
pub enum BackboneError {
    /// The test backbone asked to drive real arms.
    TestBackboneOnRealBuses,
    /// A feature of the wrong size (a backbone bug, or dims that disagree with the heads).
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    NonFinite {
        what: &'static str,
        index: usize,
    },
    /// A wrist view present with its mask bit 0, or missing with it 1.
    MaskMismatch {
        view: &'static str,
        mask: bool,
    },
    /// The model contract's widths do not fit together.
    Contract {
        detail: String,
    },
    /// The backbone could not run on this observation (what and why).
    Failed {
        detail: String,
    },
}

impl BackboneError {
    /// The reason named in events and reports.
    pub const fn reason(&self) -> &'static str {
        match self {
            BackboneError::TestBackboneOnRealBuses => "test_backbone_refused",
            BackboneError::Shape { .. } | BackboneError::NonFinite { .. } | BackboneError::MaskMismatch { .. } => {
                "backbone_output_invalid"
            }
            BackboneError::Contract { .. } => "backbone_contract",
            BackboneError::Failed { .. } => "backbone_error",
        }
    }
}

impl fmt::Display for BackboneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BackboneError::TestBackboneOnRealBuses => write!(
                f,
                "the test backbone computes features from image statistics, not a VLM; it never drives real \
                 arms. Use hil_mock, or the remote backend until the Prismatic backbone lands"
            ),
            BackboneError::Shape { what, expected, got } => {
                write!(f, "backbone {what} has {got} values, the heads expect {expected}")
            }
            BackboneError::NonFinite { what, index } => write!(f, "backbone {what}[{index}] is not finite"),
            BackboneError::MaskMismatch { view, mask } => write!(
                f,
                "backbone {view}: mask bit {} but the view is {}",
                u8::from(*mask),
                if *mask { "missing" } else { "present" }
            ),
            BackboneError::Contract { detail } => write!(f, "backbone dimensions from the model contract: {detail}"),
            BackboneError::Failed { detail } => write!(f, "backbone failed: {detail}"),
        }
    }
}

impl std::error::Error for BackboneError {}

/// A vision-language backbone: one observation in, the heads' features out. Called on the policy
/// runner's worker thread (it may take long; the runner times it out).
pub trait Backbone: Send {
    /// Short name for messages (`test`, `prismatic`).
    fn name(&self) -> &str;
    /// The sizes of what [`Backbone::features`] returns.
    fn dims(&self) -> BackboneDims;
    /// The features of one observation (checked with [`BackboneFeatures::check`]).
    fn features(&mut self, observation: &Observation) -> Result<BackboneFeatures, BackboneError>;
}

/// Per-channel mean and standard deviation of a frame (0–1), plus a cheap spatial term (the mean
/// of the top half minus the bottom half), so features move when the scene does.
fn image_stats(frame: &CameraFrame) -> [f32; 7] {
    let rgb = frame.rgb();
    let n = (rgb.len() / 3).max(1) as f64;
    let mut sum = [0.0f64; 3];
    let mut sq = [0.0f64; 3];
    for px in rgb.chunks_exact(3) {
        for c in 0..3 {
            let v = f64::from(px[c]) / 255.0;
            sum[c] += v;
            sq[c] += v * v;
        }
    }
    let half = rgb.len() / 2 / 3 * 3;
    let mean_of = |b: &[u8]| b.iter().map(|&v| f64::from(v)).sum::<f64>() / (b.len().max(1) as f64 * 255.0);
    let spatial = mean_of(&rgb[..half]) - mean_of(&rgb[half..]);
    let mut out = [0.0f32; 7];
    for c in 0..3 {
        let mean = sum[c] / n;
        out[c] = mean as f32;
        out[3 + c] = (sq[c] / n - mean * mean).max(0.0).sqrt() as f32;
    }
    out[6] = spatial as f32;
    out
}

/// Mean RGB (0–1) of each cell of a `side × side` grid over the frame (the "patches").
fn patch_means(frame: &CameraFrame, side: usize) -> Vec<[f32; 3]> {
    let (w, h) = (frame.width_px() as usize, frame.height_px() as usize);
    let rgb = frame.rgb();
    let mut out = Vec::with_capacity(side * side);
    for gy in 0..side {
        for gx in 0..side {
            let (y0, y1) = (gy * h / side, ((gy + 1) * h / side).max(gy * h / side + 1).min(h));
            let (x0, x1) = (gx * w / side, ((gx + 1) * w / side).max(gx * w / side + 1).min(w));
            let mut sum = [0.0f64; 3];
            let mut n = 0.0f64;
            for y in y0..y1 {
                for x in x0..x1 {
                    let i = (y * w + x) * 3;
                    for c in 0..3 {
                        sum[c] += f64::from(rgb[i + c]);
                    }
                    n += 1.0;
                }
            }
            let n = n.max(1.0) * 255.0;
            out.push([(sum[0] / n) as f32, (sum[1] / n) as f32, (sum[2] / n) as f32]);
        }
    }
    out
}

/// FNV-1a of the prompt, folded to [0, 1): the prompt's contribution.
fn prompt_phase(prompt: &str) -> f32 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in prompt.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// A fixed "projection" of a few statistics to `n` features in [−1, 1]: feature i is
/// `sin(Σ_k s_k·w_ik + φ_i)` with weights and phases from i and k alone.
fn expand(stats: &[f32], n: usize, salt: f32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let fi = i as f32 + 1.0;
            let arg = stats
                .iter()
                .enumerate()
                .map(|(k, s)| s * (0.37 * fi * (k as f32 + 1.0) + salt).sin() * 3.0)
                .sum::<f32>()
                + 0.11 * fi
                + salt;
            arg.sin()
        })
        .collect()
}

/// A deterministic stand-in for the VLM: features from image statistics and the prompt.
#[derive(Clone, Debug)]
pub struct TestBackbone {
    dims: BackboneDims,
}

impl TestBackbone {
    /// Refuses real buses, always: its features mean nothing.
    pub fn new(dims: BackboneDims, buses: BusKind) -> Result<Self, BackboneError> {
        if buses == BusKind::Real {
            return Err(BackboneError::TestBackboneOnRealBuses);
        }
        for (what, n) in [
            ("f_cog", dims.cognition),
            ("f_cls", dims.dino_cls),
            ("wrist patches", dims.wrist_patches),
            ("wrist feature width", dims.wrist_feature_width),
        ] {
            if n == 0 {
                return Err(BackboneError::Shape { what, expected: 1, got: 0 });
            }
        }
        Ok(TestBackbone { dims })
    }
}

impl Backbone for TestBackbone {
    fn name(&self) -> &str {
        "test"
    }

    fn dims(&self) -> BackboneDims {
        self.dims
    }

    fn features(&mut self, observation: &Observation) -> Result<BackboneFeatures, BackboneError> {
        let mut high = image_stats(&observation.cam_high).to_vec();
        high.push(prompt_phase(&observation.prompt));
        let f_cog = expand(&high, self.dims.cognition, 0.5);
        let f_cls = expand(&high[..7], self.dims.dino_cls, 1.7);
        // A near-square grid with at least as many cells as patches; patch p uses cell p.
        let side = (self.dims.wrist_patches as f64).sqrt().ceil() as usize;
        let mut wrist = [None, None];
        for (i, slot) in wrist.iter_mut().enumerate() {
            let Some(frame) = observation.wrist[i].as_ref().filter(|_| observation.wrist_mask[i]) else { continue };
            let cells = patch_means(frame, side);
            let width = self.dims.wrist_feature_width;
            let mut v = Vec::with_capacity(self.dims.wrist_len());
            for cell in cells.iter().take(self.dims.wrist_patches) {
                // Per patch: the cell's colour through a cheap fixed map (cos of a linear form).
                let base = cell[0] * 2.0 + cell[1] * 3.0 + cell[2] * 5.0;
                v.extend((0..width).map(|k| (base * (0.013 * (k as f32 + 1.0)) + i as f32).cos()));
            }
            *slot = Some(v);
        }
        let wrist_mask = [wrist[0].is_some(), wrist[1].is_some()];
        let features = BackboneFeatures { f_cog, f_cls, wrist, wrist_mask };
        features.check(&self.dims)?;
        Ok(features)
    }
}
