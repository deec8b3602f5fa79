//! The diffusion schedule: CogACT's squaredcos_cap_v2 betas in f64, the "ddimN" respacing, and the per-step DDIM coefficients cast to f32 as upstream does.
//!
//! Our own, not candle's: candle's `betas_for_alpha_bar` divides integers (every beta but the
//! last is 0), and its DDIM follows Stable Diffusion's "leading" spacing with ᾱ_prev = ᾱ₀ at the
//! end, where CogACT keeps {0, 10, …, 90} and ᾱ_prev = 1 (`hvla-model.md` §1.4, §5.1).

use super::HeadsError;

/// Training diffusion steps (`diffusion_steps=100`).
pub const TRAIN_STEPS: usize = 100;
/// Betas are capped here (the last one is).
pub const MAX_BETA: f64 = 0.999;

/// ᾱ(s) = cos²(((s + 0.008)/1.008)·π/2), s ∈ [0, 1].
fn alpha_bar(s: f64) -> f64 {
    let c = ((s + 0.008) / 1.008 * core::f64::consts::PI / 2.0).cos();
    c * c
}

/// β_i = min(1 − ᾱ((i+1)/n)/ᾱ(i/n), 0.999), i = 0..n (f64, as `betas_for_alpha_bar`).
pub fn cosine_betas(train_steps: usize) -> Vec<f64> {
    let n = train_steps as f64;
    (0..train_steps).map(|i| (1.0 - alpha_bar((i + 1) as f64 / n) / alpha_bar(i as f64 / n)).min(MAX_BETA)).collect()
}

/// GaussianDiffusion's f64 tables for one set of betas.
#[derive(Clone, Debug, PartialEq)]
pub struct DiffusionTables {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
    /// 1.0 first, then ᾱ shifted by one.
    pub alphas_cumprod_prev: Vec<f64>,
    /// √(1/ᾱ).
    pub sqrt_recip_alphas_cumprod: Vec<f64>,
    /// √(1/ᾱ − 1).
    pub sqrt_recipm1_alphas_cumprod: Vec<f64>,
}

impl DiffusionTables {
    pub fn from_betas(betas: Vec<f64>) -> Self {
        let mut alphas_cumprod = Vec::with_capacity(betas.len());
        let mut prod = 1.0;
        for b in &betas {
            prod *= 1.0 - b; // np.cumprod order: left to right
            alphas_cumprod.push(prod);
        }
        let mut alphas_cumprod_prev = vec![1.0];
        alphas_cumprod_prev.extend_from_slice(&alphas_cumprod[..alphas_cumprod.len().saturating_sub(1)]);
        let sqrt_recip_alphas_cumprod = alphas_cumprod.iter().map(|a| (1.0 / a).sqrt()).collect();
        let sqrt_recipm1_alphas_cumprod = alphas_cumprod.iter().map(|a| (1.0 / a - 1.0).sqrt()).collect();
        DiffusionTables {
            betas,
            alphas_cumprod,
            alphas_cumprod_prev,
            sqrt_recip_alphas_cumprod,
            sqrt_recipm1_alphas_cumprod,
        }
    }
}

/// The kept training timesteps for "ddimN": `range(0, train_steps, stride)` with the integer
/// stride that leaves exactly N; N = 1 is CogACT's special case, the middle step (50 of 100).
pub fn ddim_timesteps(train_steps: usize, ddim_steps: usize) -> Result<Vec<usize>, HeadsError> {
    if ddim_steps == 1 {
        return Ok(vec![train_steps / 2]);
    }
    (1..train_steps)
        .find(|stride| train_steps.div_ceil(*stride) == ddim_steps)
        .map(|stride| (0..train_steps).step_by(stride).collect())
        .ok_or_else(|| HeadsError::Schedule {
            message: format!("no integer stride leaves exactly {ddim_steps} of {train_steps} steps (CogACT's \"ddim{ddim_steps}\" fails too)"),
        })
}

/// One DDIM step's f32 coefficients (η = 0), computed as `ddim_sample` does: the f64 tables
/// indexed and cast to f32, then the square roots taken in f32.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DdimStep {
    /// The original training timestep the network receives (`timestep_map`, not rescaled).
    pub t: u32,
    pub sqrt_recip_alphas_cumprod: f32,
    pub sqrt_recipm1_alphas_cumprod: f32,
    /// √ᾱ_prev (f32).
    pub sqrt_alphas_cumprod_prev: f32,
    /// √(1 − ᾱ_prev) (f32; σ = 0).
    pub sqrt_one_minus_alphas_cumprod_prev: f32,
}

/// The respaced schedule a head samples with.
#[derive(Clone, Debug, PartialEq)]
pub struct DdimSchedule {
    /// Kept training timesteps, ascending (`timestep_map`).
    pub timesteps: Vec<usize>,
    /// The respaced tables (SpacedDiffusion's betas 1 − ᾱ_k/ᾱ_{k−1}, recomputed as upstream).
    pub tables: DiffusionTables,
    /// Steps in sampling order (the last kept timestep first, down to 0).
    pub steps: Vec<DdimStep>,
}

impl DdimSchedule {
    /// CogACT's `create_ddim(ddim_step)` over the cosine schedule of `train_steps`.
    pub fn new(train_steps: usize, ddim_steps: usize) -> Result<Self, HeadsError> {
        let base = DiffusionTables::from_betas(cosine_betas(train_steps));
        let timesteps = ddim_timesteps(train_steps, ddim_steps)?;
        let mut last = 1.0;
        let mut betas = Vec::with_capacity(timesteps.len());
        for &i in &timesteps {
            let ac = base.alphas_cumprod[i];
            betas.push(1.0 - ac / last);
            last = ac;
        }
        let tables = DiffusionTables::from_betas(betas);
        let steps = (0..timesteps.len())
            .rev()
            .map(|k| {
                let prev = tables.alphas_cumprod_prev[k] as f32;
                DdimStep {
                    t: timesteps[k] as u32,
                    sqrt_recip_alphas_cumprod: tables.sqrt_recip_alphas_cumprod[k] as f32,
                    sqrt_recipm1_alphas_cumprod: tables.sqrt_recipm1_alphas_cumprod[k] as f32,
                    sqrt_alphas_cumprod_prev: prev.sqrt(),
                    sqrt_one_minus_alphas_cumprod_prev: (1.0 - prev).sqrt(),
                }
            })
            .collect();
        Ok(DdimSchedule { timesteps, tables, steps })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cogact_spacings() {
        assert_eq!(ddim_timesteps(100, 10).unwrap(), (0..100).step_by(10).collect::<Vec<_>>());
        assert_eq!(ddim_timesteps(100, 5).unwrap(), vec![0, 20, 40, 60, 80]);
        assert_eq!(ddim_timesteps(100, 1).unwrap(), vec![50]);
        assert!(ddim_timesteps(100, 40).unwrap_err().to_string().contains("ddim40"));
    }

    #[test]
    fn the_documented_alpha_bar_values() {
        // hvla-model.md §1.4's table (7 significant digits) and the capped last beta.
        let t = DiffusionTables::from_betas(cosine_betas(TRAIN_STEPS));
        for (i, v) in [(0, 9.993687e-01), (10, 9.667167e-01), (50, 4.782646e-01), (90, 1.954438e-02)] {
            assert!((t.alphas_cumprod[i] - v).abs() < 1e-6 * v.max(1e-2), "alpha_bar[{i}] = {}", t.alphas_cumprod[i]);
        }
        assert_eq!(t.betas[99], MAX_BETA);
        let s = DdimSchedule::new(TRAIN_STEPS, 10).unwrap();
        assert_eq!(s.steps[0].t, 90);
        assert_eq!(s.steps[9].t, 0);
        assert_eq!(s.steps[9].sqrt_alphas_cumprod_prev, 1.0, "the last step lands on x0 exactly");
    }
}
