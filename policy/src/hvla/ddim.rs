//! DDIM sampling with η = 0 (CogACT's `ddim_sample_loop`, `clip_denoised=False`) and classifier-free guidance batched as one forward over [x; x] against [cond; uncond].
//!
//! Per step k (t = the kept training timestep): x̂₀ = √(1/ᾱ_k)·x − √(1/ᾱ_k − 1)·ε̂; ε re-derived
//! from x̂₀ as upstream does (equal to ε̂ up to rounding, kept for parity);
//! x ← √ᾱ_prev·x̂₀ + √(1 − ᾱ_prev)·ε. Nothing is clamped; the last step (ᾱ_prev = 1) returns x̂₀.
//! With guidance, ε̂ = ε_u + s·(ε_c − ε_u), one trajectory for both halves.

use super::dit::Dit;
use super::schedule::DdimSchedule;
use super::{HeadsError, check_input};

/// The condition of one sampling run, embedded once (`z_embedder.linear`), for `batch` samples.
#[derive(Clone, Debug)]
pub struct EmbeddedCondition {
    /// `batch · H`.
    pub cond: Vec<f32>,
    /// The null condition's embedding (`batch · H`) and the guidance scale; `None` = no CFG.
    pub guidance: Option<(Vec<f32>, f32)>,
}

/// Runs the schedule from `noise` (`batch · T · A`). `t_embeddings[i]` is the DiT's
/// t-embedding for `schedule.steps[i]` (constant, computed once per head).
pub fn sample(
    dit: &Dit,
    schedule: &DdimSchedule,
    t_embeddings: &[Vec<f32>],
    condition: &EmbeddedCondition,
    noise: &[f32],
    batch: usize,
) -> Result<Vec<f32>, HeadsError> {
    let cfg = dit.config();
    let h = cfg.hidden();
    let len = cfg.horizon * cfg.action_dim;
    check_input("noise", noise, batch * len)?;
    check_input("condition embedding", &condition.cond, batch * h)?;
    if t_embeddings.len() != schedule.steps.len() {
        return Err(HeadsError::Schedule {
            message: format!("{} t-embeddings for {} steps", t_embeddings.len(), schedule.steps.len()),
        });
    }
    let mut x = noise.to_vec();
    let mut scratch = Scratch::default();
    for (step, t_emb) in schedule.steps.iter().zip(t_embeddings) {
        let eps = guided_eps(dit, &x, batch, t_emb, condition, &mut scratch)?;
        let (r, rm1) = (step.sqrt_recip_alphas_cumprod, step.sqrt_recipm1_alphas_cumprod);
        for (xi, &e) in x.iter_mut().zip(&eps) {
            let x0 = r * *xi - rm1 * e;
            let e2 = (r * *xi - x0) / rm1;
            *xi = x0 * step.sqrt_alphas_cumprod_prev + step.sqrt_one_minus_alphas_cumprod_prev * e2;
        }
    }
    Ok(x)
}

/// Buffers [`guided_eps`] reuses across steps.
#[derive(Debug, Default)]
pub struct Scratch {
    tokens: Vec<f32>,
    doubled: Vec<f32>,
}

/// ε̂ at one step: the in-context tokens (t-embedding + condition embedding, f32 as c = t + z
/// upstream), then one forward, or with guidance one forward of [x; x] against [cond; uncond]
/// combined as ε_u + s·(ε_c − ε_u).
pub fn guided_eps(
    dit: &Dit,
    x: &[f32],
    batch: usize,
    t_emb: &[f32],
    condition: &EmbeddedCondition,
    scratch: &mut Scratch,
) -> Result<Vec<f32>, HeadsError> {
    let h = dit.config().hidden();
    check_input("t-embedding", t_emb, h)?;
    check_input("condition embedding", &condition.cond, batch * h)?;
    let tokens = &mut scratch.tokens;
    tokens.clear();
    for b in 0..batch {
        tokens.extend(t_emb.iter().zip(&condition.cond[b * h..(b + 1) * h]).map(|(t, z)| t + z));
    }
    match &condition.guidance {
        None => dit.forward(x, batch, tokens),
        Some((uncond, scale)) => {
            check_input("null condition embedding", uncond, batch * h)?;
            for b in 0..batch {
                tokens.extend(t_emb.iter().zip(&uncond[b * h..(b + 1) * h]).map(|(t, z)| t + z));
            }
            let doubled = &mut scratch.doubled;
            doubled.clear();
            doubled.extend_from_slice(x);
            doubled.extend_from_slice(x);
            let both = dit.forward(doubled, 2 * batch, tokens)?;
            let (c, u) = both.split_at(x.len());
            Ok(u.iter().zip(c).map(|(&u, &c)| u + scale * (c - u)).collect())
        }
    }
}
