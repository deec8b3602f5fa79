//! The CogACT-style DiT (`hvla-model.md` §1.1): in-context condition token (timestep embedding + projected condition), learned positional embedding, pre-LN blocks with non-affine LayerNorm, fused qkv, tanh-GELU MLP, ε out (no learned σ).
//!
//! Two engines compute the same forward: [`Engine::Cpu`] with the packed kernels of
//! [`super::kernels`] (the fast path on CPU), and [`Engine::Candle`] with candle ops on any device
//! (CUDA with the `cuda` feature; on CPU it is the slow cross-check). The embeddings that do not
//! depend on the noisy actions (timestep MLP, condition projection) are computed on the host,
//! once per query or per schedule, not per forward.

use candle_core::{Device, Tensor};

use super::kernels::{self, Epilogue, PackedLinear};
use super::presets::{DitConfig, FREQ_DIM, LN_EPS, MAX_PERIOD};
use super::weights::{HostTensor, WeightMap};
use super::{HeadsError, check_input};

/// Where the transformer blocks run.
#[derive(Clone, Debug)]
pub enum Engine {
    /// Packed f32 kernels on this thread (AVX2+FMA when the CPU has them).
    Cpu,
    /// candle ops on a device: `Device::Cpu`, or `Device::new_cuda(0)` with the `cuda` feature.
    Candle(Device),
}

/// One block's tensors on the host, PyTorch layout ([out, in]).
#[derive(Clone, Debug)]
struct BlockWeights {
    qkv: (HostTensor, HostTensor),
    proj: (HostTensor, HostTensor),
    fc1: (HostTensor, HostTensor),
    fc2: (HostTensor, HostTensor),
}

#[derive(Debug)]
struct CpuBlock {
    qkv: PackedLinear,
    proj: PackedLinear,
    fc1: PackedLinear,
    fc2: PackedLinear,
}

/// A linear layer for the candle engine: Wᵀ made contiguous once ([in, out]), and the bias.
#[derive(Debug)]
struct CandleLinear {
    weight_t: Tensor,
    bias: Tensor,
}

impl CandleLinear {
    fn new((w, b): &(HostTensor, HostTensor), device: &Device) -> Result<Self, HeadsError> {
        let weight = Tensor::from_slice(&w.data, (w.shape[0], w.shape[1]), device)?;
        Ok(CandleLinear { weight_t: weight.t()?.contiguous()?, bias: Tensor::from_slice(&b.data, b.shape[0], device)? })
    }

    /// `x` [rows, in] → [rows, out]: one matmul over every row of the batch.
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.matmul(&self.weight_t)?.broadcast_add(&self.bias)
    }
}

#[derive(Debug)]
struct CandleBlock {
    qkv: CandleLinear,
    proj: CandleLinear,
    fc1: CandleLinear,
    fc2: CandleLinear,
}

#[derive(Debug)]
struct CandleDit {
    device: Device,
    blocks: Vec<CandleBlock>,
    final_layer: CandleLinear,
    ln_ones: Tensor,
    ln_zeros: Tensor,
}

#[derive(Debug)]
enum Blocks {
    Cpu { blocks: Vec<CpuBlock>, final_layer: PackedLinear },
    Candle(Box<CandleDit>),
}

/// One head's DiT.
#[derive(Debug)]
pub struct Dit {
    config: DitConfig,
    x_embedder: PackedLinear,
    t_mlp0: PackedLinear,
    t_mlp2: PackedLinear,
    z_embedder: PackedLinear,
    /// The learned null condition, `[1, uncond_dim]` flattened.
    uncondition: Vec<f32>,
    /// `[T + 1, H]`.
    pos: Vec<f32>,
    blocks: Blocks,
}

/// Tensor keys under `{prefix}` that exist in CogACT checkpoints but are never read.
pub const UNUSED_KEYS: &[&str] = &["history_embedder."];

fn linear(map: &mut WeightMap, key: &str, out: usize, inp: usize) -> Result<(HostTensor, HostTensor), HeadsError> {
    Ok((map.get(&format!("{key}.weight"), &[out, inp])?, map.get(&format!("{key}.bias"), &[out])?))
}

fn pack((w, b): &(HostTensor, HostTensor)) -> PackedLinear {
    PackedLinear::new(&w.data, &b.data, w.shape[0], w.shape[1])
}

impl Dit {
    /// Every tensor [`Dit::load`] reads under `prefix`, with its shape, in load order: the whole-file
    /// check ([`super::weights::check_layout`]) compares a file with this list before anything is
    /// read, so it must name exactly what `load` reads (the test `hvla_weights.rs` holds them equal).
    pub fn expected_tensors(prefix: &str, config: &DitConfig) -> Vec<(String, Vec<usize>)> {
        let (h, a, c) = (config.hidden(), config.action_dim, config.cond_dim);
        let mut out = Vec::with_capacity(12 + 8 * config.dit.depth);
        let mut linear = |key: String, rows: usize, cols: usize| {
            out.push((format!("{prefix}{key}.weight"), vec![rows, cols]));
            out.push((format!("{prefix}{key}.bias"), vec![rows]));
        };
        linear("x_embedder.linear".into(), h, a);
        linear("t_embedder.mlp.0".into(), h, FREQ_DIM);
        linear("t_embedder.mlp.2".into(), h, h);
        linear("z_embedder.linear".into(), h, c);
        for i in 0..config.dit.depth {
            linear(format!("blocks.{i}.attn.qkv"), 3 * h, h);
            linear(format!("blocks.{i}.attn.proj"), h, h);
            linear(format!("blocks.{i}.mlp.fc1"), config.mlp_hidden(), h);
            linear(format!("blocks.{i}.mlp.fc2"), h, config.mlp_hidden());
        }
        linear("final_layer.linear".into(), a, h);
        out.push((format!("{prefix}z_embedder.uncondition"), vec![1, config.uncond_dim]));
        out.push((format!("{prefix}positional_embedding"), vec![config.tokens(), h]));
        out
    }

    /// Reads `{prefix}x_embedder.linear.*`, `t_embedder.mlp.{0,2}.*`, `z_embedder.*`,
    /// `positional_embedding`, `blocks.{i}.*` and `final_layer.linear.*` with the shapes `config`
    /// implies. A block beyond `depth` shows up as an unexpected tensor in
    /// [`WeightMap::check_all_read`].
    pub fn load(map: &mut WeightMap, prefix: &str, config: DitConfig, engine: Engine) -> Result<Self, HeadsError> {
        let (h, a, c) = (config.hidden(), config.action_dim, config.cond_dim);
        let p = |s: &str| format!("{prefix}{s}");
        let x_embedder = linear(map, &p("x_embedder.linear"), h, a)?;
        let t_mlp0 = linear(map, &p("t_embedder.mlp.0"), h, FREQ_DIM)?;
        let t_mlp2 = linear(map, &p("t_embedder.mlp.2"), h, h)?;
        let z_embedder = linear(map, &p("z_embedder.linear"), h, c)?;
        let uncondition = map.get(&p("z_embedder.uncondition"), &[1, config.uncond_dim])?.data;
        let pos = map.get(&p("positional_embedding"), &[config.tokens(), h])?;
        let mut blocks = Vec::with_capacity(config.dit.depth);
        for i in 0..config.dit.depth {
            let b = |s: &str| p(&format!("blocks.{i}.{s}"));
            blocks.push(BlockWeights {
                qkv: linear(map, &b("attn.qkv"), 3 * h, h)?,
                proj: linear(map, &b("attn.proj"), h, h)?,
                fc1: linear(map, &b("mlp.fc1"), config.mlp_hidden(), h)?,
                fc2: linear(map, &b("mlp.fc2"), h, config.mlp_hidden())?,
            });
        }
        let final_layer = linear(map, &p("final_layer.linear"), a, h)?;
        let blocks = match engine {
            Engine::Cpu => Blocks::Cpu {
                blocks: blocks
                    .iter()
                    .map(|b| CpuBlock { qkv: pack(&b.qkv), proj: pack(&b.proj), fc1: pack(&b.fc1), fc2: pack(&b.fc2) })
                    .collect(),
                final_layer: pack(&final_layer),
            },
            Engine::Candle(device) => {
                let lin = |w: &(HostTensor, HostTensor)| CandleLinear::new(w, &device);
                let mut cb = Vec::with_capacity(blocks.len());
                for b in &blocks {
                    cb.push(CandleBlock {
                        qkv: lin(&b.qkv)?,
                        proj: lin(&b.proj)?,
                        fc1: lin(&b.fc1)?,
                        fc2: lin(&b.fc2)?,
                    });
                }
                Blocks::Candle(Box::new(CandleDit {
                    blocks: cb,
                    final_layer: lin(&final_layer)?,
                    ln_ones: Tensor::ones(h, candle_core::DType::F32, &device)?,
                    ln_zeros: Tensor::zeros(h, candle_core::DType::F32, &device)?,
                    device,
                }))
            }
        };
        Ok(Dit {
            config,
            x_embedder: pack(&x_embedder),
            t_mlp0: pack(&t_mlp0),
            t_mlp2: pack(&t_mlp2),
            z_embedder: pack(&z_embedder),
            uncondition,
            pos: pos.data,
            blocks,
        })
    }

    pub fn config(&self) -> &DitConfig {
        &self.config
    }

    /// The learned null condition `z_embedder.uncondition` (`uncond_dim` values).
    pub fn uncondition(&self) -> &[f32] {
        &self.uncondition
    }

    /// The timestep sinusoid, [cos(t·f), sin(t·f)] with f_i = exp(−ln(10⁴)·i/128), in f32 as DiT
    /// computes it.
    pub fn timestep_sinusoid(t: f32) -> [f32; FREQ_DIM] {
        let half = FREQ_DIM / 2;
        let neg_log = -(MAX_PERIOD.ln()) as f32;
        let mut out = [0.0f32; FREQ_DIM];
        for i in 0..half {
            let freq = (neg_log * i as f32 / half as f32).exp();
            let arg = t * freq;
            out[i] = arg.cos();
            out[half + i] = arg.sin();
        }
        out
    }

    /// `t_embedder(t)`: the sinusoid, Linear(256 → H), SiLU, Linear(H → H). Constant per
    /// timestep, so a head computes it once per schedule step at load.
    pub fn timestep_embedding(&self, t: u32) -> Vec<f32> {
        let h = self.config.hidden();
        let s = Self::timestep_sinusoid(t as f32);
        let mut hidden = vec![0.0; h];
        self.t_mlp0.forward(&s, 1, &mut hidden, Epilogue::Bias);
        hidden.iter_mut().for_each(|v| *v = kernels::silu(*v));
        let mut out = vec![0.0; h];
        self.t_mlp2.forward(&hidden, 1, &mut out, Epilogue::Bias);
        out
    }

    /// `z_embedder.linear` over `rows` condition vectors (`cond_dim` each) → `rows · H`.
    /// Computed once per query: the condition does not change across DDIM steps.
    pub fn embed_condition(&self, z: &[f32], rows: usize) -> Result<Vec<f32>, HeadsError> {
        check_input("condition", z, rows * self.config.cond_dim)?;
        let mut out = vec![0.0; rows * self.config.hidden()];
        self.z_embedder.forward(z, rows, &mut out, Epilogue::Bias);
        Ok(out)
    }

    /// ε̂ for `batch` samples: `x` is `batch · T · A` noisy actions, `cond_tokens` is `batch · H`,
    /// each sample's t-embedding plus its condition embedding (the in-context token before the
    /// positional embedding). Returns `batch · T · A`.
    pub fn forward(&self, x: &[f32], batch: usize, cond_tokens: &[f32]) -> Result<Vec<f32>, HeadsError> {
        let cfg = &self.config;
        let (t, a, h, n) = (cfg.horizon, cfg.action_dim, cfg.hidden(), cfg.tokens());
        check_input("noisy actions", x, batch * t * a)?;
        check_input("condition token", cond_tokens, batch * h)?;
        // The token sequence [c, x_emb] + pos, on the host (tiny): [batch · n, H].
        let mut x_emb = vec![0.0; batch * t * h];
        self.x_embedder.forward(x, batch * t, &mut x_emb, Epilogue::Bias);
        let mut seq = vec![0.0f32; batch * n * h];
        for b in 0..batch {
            for tok in 0..n {
                let src = if tok == 0 { &cond_tokens[b * h..][..h] } else { &x_emb[(b * t + tok - 1) * h..][..h] };
                let dst = &mut seq[(b * n + tok) * h..][..h];
                for ((d, &s), &p) in dst.iter_mut().zip(src).zip(&self.pos[tok * h..][..h]) {
                    *d = s + p;
                }
            }
        }
        match &self.blocks {
            Blocks::Cpu { blocks, final_layer } => Ok(self.forward_cpu(seq, batch, blocks, final_layer)),
            Blocks::Candle(c) => Ok(self.forward_candle(&seq, batch, c)?),
        }
    }

    fn forward_cpu(
        &self,
        mut seq: Vec<f32>,
        batch: usize,
        blocks: &[CpuBlock],
        final_layer: &PackedLinear,
    ) -> Vec<f32> {
        let cfg = &self.config;
        let (t, a, h, n) = (cfg.horizon, cfg.action_dim, cfg.hidden(), cfg.tokens());
        let rows = batch * n;
        // Buffers reused by every block: the residual stream ping-pongs between `seq` and `mid`.
        let mut normed = vec![0.0f32; rows * h];
        let mut qkv = vec![0.0f32; rows * 3 * h];
        let mut attn = vec![0.0f32; rows * h];
        let mut mid = vec![0.0f32; rows * h];
        let mut mlp = vec![0.0f32; rows * cfg.mlp_hidden()];
        for blk in blocks {
            kernels::layer_norm(&seq, h, LN_EPS, &mut normed);
            blk.qkv.forward(&normed, rows, &mut qkv, Epilogue::Bias);
            kernels::attention(&qkv, batch, n, cfg.dit.num_heads, cfg.head_dim(), &mut attn);
            blk.proj.forward(&attn, rows, &mut mid, Epilogue::BiasResidual(&seq));
            kernels::layer_norm(&mid, h, LN_EPS, &mut normed);
            blk.fc1.forward(&normed, rows, &mut mlp, Epilogue::BiasGelu);
            blk.fc2.forward(&mlp, rows, &mut seq, Epilogue::BiasResidual(&mid));
        }
        // The final layer sees only the action tokens: the condition token's output is dropped.
        let mut actions = vec![0.0f32; batch * t * h];
        for b in 0..batch {
            kernels::layer_norm(
                &seq[(b * n + 1) * h..(b + 1) * n * h],
                h,
                LN_EPS,
                &mut actions[b * t * h..(b + 1) * t * h],
            );
        }
        let mut eps = vec![0.0f32; batch * t * a];
        final_layer.forward(&actions, batch * t, &mut eps, Epilogue::Bias);
        eps
    }

    fn forward_candle(&self, seq: &[f32], batch: usize, c: &CandleDit) -> candle_core::Result<Vec<f32>> {
        let cfg = &self.config;
        let (t, h, n) = (cfg.horizon, cfg.hidden(), cfg.tokens());
        let (heads, hd) = (cfg.dit.num_heads, cfg.head_dim());
        let ln = |x: &Tensor| candle_nn::ops::layer_norm(&x.contiguous()?, &c.ln_ones, &c.ln_zeros, LN_EPS);
        let mut s = Tensor::from_slice(seq, (batch * n, h), &c.device)?;
        let scale = (hd as f64).powf(-0.5);
        for blk in &c.blocks {
            let qkv = blk.qkv.forward(&ln(&s)?)?.reshape((batch, n, 3, heads, hd))?.permute((2, 0, 3, 1, 4))?;
            let (q, k, v) = (qkv.get(0)?.contiguous()?, qkv.get(1)?.contiguous()?, qkv.get(2)?.contiguous()?);
            let w = candle_nn::ops::softmax_last_dim(&(q.matmul(&k.t()?.contiguous()?)? * scale)?)?;
            let o = w.matmul(&v)?.transpose(1, 2)?.reshape((batch * n, h))?;
            s = (s + blk.proj.forward(&o)?)?;
            s = (&s + blk.fc2.forward(&blk.fc1.forward(&ln(&s)?)?.gelu()?)?)?;
        }
        let y = ln(&s.reshape((batch, n, h))?.narrow(1, 1, t)?.reshape((batch * t, h))?)?;
        c.final_layer.forward(&y)?.flatten_all()?.to_vec1::<f32>()
    }
}
