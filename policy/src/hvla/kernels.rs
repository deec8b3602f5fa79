//! CPU kernels of the heads: a matmul against weights packed once at load (bias, tanh-GELU or the residual fused into its last pass), non-affine LayerNorm, attention over a few tokens, a fast exp.
//!
//! Why not candle's CPU matmul here: `Linear` hands gemm the transposed weight view, which gemm
//! re-packs on every call (the whole matrix, each of the 48 linears of each DDIM step), the
//! batched form runs one small gemm per sample instead of one of 2·(T+1) rows, and
//! `Tensor::gelu` is a scalar libm tanh on CPU (`hvla-model.md` §5.5). The heads multiply the same
//! weights by 2 to 34 rows hundreds of times per query, so the weights are packed once into the
//! panel order the kernel streams (KAM is bound by that stream, MPM by the FMAs).
//!
//! The AVX2+FMA kernel is chosen at run time; the portable kernel computes the same sums in the
//! same order (one accumulator per output, k ascending), so results agree to rounding.

/// Output columns per panel: two 8-lane vectors.
pub const NR: usize = 16;
/// Rows per register tile (6 × 2 accumulators + 2 weight vectors + 1 broadcast = 15 of 16 ymm).
pub const MR: usize = 6;
/// Inner dimension per pass: one panel slice is KC·NR·4 B = 32 KiB, about L1.
pub const KC: usize = 512;

/// √(2/π)·2: tanh(u) = 2σ(2u) − 1, so ½x(1 + tanh(u)) = x·σ(2u).
const GELU_2C: f32 = 1.595_769;
const GELU_A: f32 = 0.044715;

/// What happens to a finished output tile before it is stored.
#[derive(Clone, Copy, Debug)]
pub enum Epilogue<'a> {
    /// `y = x·Wᵀ + b`.
    Bias,
    /// `y = gelu_tanh(x·Wᵀ + b)`.
    BiasGelu,
    /// `y = r + x·Wᵀ + b` (r has the output's shape and must not be the output).
    BiasResidual(&'a [f32]),
}

/// A `Linear(k_in → n_out)` with its weight packed for [`PackedLinear::forward`].
#[derive(Clone, Debug)]
pub struct PackedLinear {
    pub n_out: usize,
    pub k_in: usize,
    panels: usize,
    /// For each k-block (KC rows of k), each panel (NR outputs), k ascending, NR values: zero-padded.
    packed: Vec<f32>,
    /// Bias padded to `panels · NR`.
    bias: Vec<f32>,
}

impl PackedLinear {
    /// From PyTorch's layout: `weight` [n_out, k_in] row-major, `bias` [n_out].
    pub fn new(weight: &[f32], bias: &[f32], n_out: usize, k_in: usize) -> Self {
        assert_eq!(weight.len(), n_out * k_in, "weight shape");
        assert_eq!(bias.len(), n_out, "bias shape");
        let panels = n_out.div_ceil(NR);
        let npad = panels * NR;
        let mut packed = vec![0.0f32; npad * k_in];
        let mut offset = 0;
        for k0 in (0..k_in).step_by(KC) {
            let kc = KC.min(k_in - k0);
            for p in 0..panels {
                for k in 0..kc {
                    for j in 0..NR {
                        let n = p * NR + j;
                        if n < n_out {
                            packed[offset + k * NR + j] = weight[n * k_in + k0 + k];
                        }
                    }
                }
                offset += kc * NR;
            }
        }
        let mut padded = bias.to_vec();
        padded.resize(npad, 0.0);
        PackedLinear { n_out, k_in, panels, packed, bias: padded }
    }

    /// `out[m, n_out] = epilogue(x[m, k_in]·Wᵀ + b)`, all row-major and contiguous.
    pub fn forward(&self, x: &[f32], m: usize, out: &mut [f32], epilogue: Epilogue<'_>) {
        assert_eq!(x.len(), m * self.k_in, "input shape");
        assert_eq!(out.len(), m * self.n_out, "output shape");
        if let Epilogue::BiasResidual(r) = epilogue {
            assert_eq!(r.len(), out.len(), "residual shape");
        }
        #[cfg(target_arch = "x86_64")]
        if avx2_fma() {
            // SAFETY: the CPU has AVX2 and FMA (checked just above); every pointer the kernel
            // forms stays inside `x`, `out`, the residual and `self.packed`, whose lengths were
            // checked against m, k_in and n_out at the top of this function and in `new`.
            unsafe { x86::forward(self, x, m, out, epilogue) };
            return;
        }
        self.forward_portable(x, m, out, epilogue);
    }

    /// The same sums without SIMD (also the parity reference for the SIMD kernel).
    pub fn forward_portable(&self, x: &[f32], m: usize, out: &mut [f32], epilogue: Epilogue<'_>) {
        let (n_out, k_in) = (self.n_out, self.k_in);
        let mut acc = [0.0f32; NR];
        for row in 0..m {
            for p in 0..self.panels {
                acc.iter_mut().for_each(|a| *a = 0.0);
                let mut offset = 0;
                for k0 in (0..k_in).step_by(KC) {
                    let kc = KC.min(k_in - k0);
                    let panel = &self.packed[offset + p * kc * NR..offset + (p + 1) * kc * NR];
                    for k in 0..kc {
                        let a = x[row * k_in + k0 + k];
                        for j in 0..NR {
                            acc[j] += a * panel[k * NR + j];
                        }
                    }
                    offset += kc * NR * self.panels;
                }
                for j in 0..NR {
                    let n = p * NR + j;
                    if n < n_out {
                        let v = acc[j] + self.bias[n];
                        out[row * n_out + n] = match epilogue {
                            Epilogue::Bias => v,
                            Epilogue::BiasGelu => gelu_tanh(v),
                            Epilogue::BiasResidual(r) => r[row * n_out + n] + v,
                        };
                    }
                }
            }
        }
    }
}

/// Whether the AVX2+FMA kernels can run (checked once).
#[cfg(target_arch = "x86_64")]
fn avx2_fma() -> bool {
    use std::sync::OnceLock;
    static HAS: OnceLock<bool> = OnceLock::new();
    *HAS.get_or_init(|| std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"))
}

/// e^x in f32 (Cephes' `expf` polynomial after x = n·ln2 + r; ≤ 2 ulp on [−87, 88]).
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    let x = x.clamp(-87.3, 88.3);
    let n = (x * core::f32::consts::LOG2_E).round();
    let r = x - n * 0.693_359_4 + n * 2.121_944_4e-4;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// tanh-approximated GELU, written as x·σ(2·√(2/π)·(x + 0.044715x³)) (algebraically PyTorch's
/// `GELU(approximate="tanh")`).
#[inline(always)]
pub fn gelu_tanh(x: f32) -> f32 {
    x / (1.0 + exp_f32(-GELU_2C * (x + GELU_A * x * x * x)))
}

/// x·σ(x).
#[inline(always)]
pub fn silu(x: f32) -> f32 {
    x / (1.0 + exp_f32(-x))
}

/// Non-affine LayerNorm over rows of `width`: (x − mean)/√(var + eps), moments in f64.
pub fn layer_norm(x: &[f32], width: usize, eps: f32, out: &mut [f32]) {
    assert_eq!(x.len(), out.len(), "layer_norm shape");
    for (xr, or) in x.chunks_exact(width).zip(out.chunks_exact_mut(width)) {
        let mean = xr.iter().map(|&v| v as f64).sum::<f64>() / width as f64;
        let var = xr.iter().map(|&v| (v as f64 - mean) * (v as f64 - mean)).sum::<f64>() / width as f64;
        let rstd = (1.0 / (var + eps as f64).sqrt()) as f32;
        let mean = mean as f32;
        for (o, &v) in or.iter_mut().zip(xr) {
            *o = (v - mean) * rstd;
        }
    }
}

/// Softmax attention with no mask. `qkv` holds `batch·tokens` rows of `3·heads·head_dim`, each
/// laid out (3, heads, head_dim) as timm's fused qkv; `out` gets `batch·tokens` rows of
/// `heads·head_dim` (the heads concatenated, ready for `proj`).
pub fn attention(qkv: &[f32], batch: usize, tokens: usize, heads: usize, head_dim: usize, out: &mut [f32]) {
    let width = heads * head_dim;
    assert_eq!(qkv.len(), batch * tokens * 3 * width, "qkv shape");
    assert_eq!(out.len(), batch * tokens * width, "attention output shape");
    let scale = (head_dim as f32).powf(-0.5);
    let mut p = vec![0.0f32; tokens];
    for b in 0..batch {
        let rows = &qkv[b * tokens * 3 * width..(b + 1) * tokens * 3 * width];
        for h in 0..heads {
            for i in 0..tokens {
                let q = &rows[i * 3 * width + h * head_dim..][..head_dim];
                let mut max = f32::NEG_INFINITY;
                for (j, pj) in p.iter_mut().enumerate() {
                    let k = &rows[j * 3 * width + width + h * head_dim..][..head_dim];
                    *pj = q.iter().zip(k).map(|(a, b)| a * b).sum::<f32>() * scale;
                    max = max.max(*pj);
                }
                let mut sum = 0.0f32;
                for pj in p.iter_mut() {
                    *pj = exp_f32(*pj - max);
                    sum += *pj;
                }
                let o = &mut out[(b * tokens + i) * width + h * head_dim..][..head_dim];
                o.iter_mut().for_each(|v| *v = 0.0);
                for (j, &pj) in p.iter().enumerate() {
                    let v = &rows[j * 3 * width + 2 * width + h * head_dim..][..head_dim];
                    let w = pj / sum;
                    for (od, &vd) in o.iter_mut().zip(v) {
                        *od += w * vd;
                    }
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use core::arch::x86_64::*;

    use super::{Epilogue, GELU_2C, GELU_A, KC, MR, NR, PackedLinear};

    /// The packed matmul: k-blocks outermost (the weight stream is read once, in order), then
    /// panels, then tiles of MR rows that reuse the L1-resident panel slice.
    ///
    /// # Safety
    /// The CPU must support AVX2 and FMA; the shapes must have been checked by the caller
    /// (`x`: m·k_in, `out` and a residual: m·n_out).
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn forward(w: &PackedLinear, x: &[f32], m: usize, out: &mut [f32], epilogue: Epilogue<'_>) {
        // SAFETY: the caller checked the CPU features and the shapes; each tile's pointers stay
        // inside `x` (rows m0..m0+rows < m, columns k0..k0+kc ≤ k_in) and the packed panel
        // slice (kc·NR values at this k-block's panel offset), and `run` indexes `out` and the
        // residual through bounds-checked slices.
        unsafe {
            let (n_out, k_in, panels) = (w.n_out, w.k_in, w.panels);
            let mut offset = 0;
            for k0 in (0..k_in).step_by(KC) {
                let kc = KC.min(k_in - k0);
                let first = k0 == 0;
                let last = k0 + kc == k_in;
                for p in 0..panels {
                    let panel = w.packed[offset + p * kc * NR..].as_ptr();
                    let n0 = p * NR;
                    let cols = NR.min(n_out - n0);
                    let mut m0 = 0;
                    while m0 < m {
                        let rows = MR.min(m - m0);
                        let tile =
                            Tile { x: x.as_ptr().add(m0 * k_in + k0), ldx: k_in, panel, kc, n0, cols, m0, first, last };
                        match rows {
                            6 => tile.run::<6>(w, out, n_out, epilogue),
                            5 => tile.run::<5>(w, out, n_out, epilogue),
                            4 => tile.run::<4>(w, out, n_out, epilogue),
                            3 => tile.run::<3>(w, out, n_out, epilogue),
                            2 => tile.run::<2>(w, out, n_out, epilogue),
                            _ => tile.run::<1>(w, out, n_out, epilogue),
                        }
                        m0 += rows;
                    }
                }
                offset += kc * NR * panels;
            }
        }
    }

    struct Tile {
        x: *const f32,
        ldx: usize,
        panel: *const f32,
        kc: usize,
        n0: usize,
        cols: usize,
        m0: usize,
        first: bool,
        last: bool,
    }

    impl Tile {
        /// One R × NR tile over one k-block; partial sums live in `out` between k-blocks.
        #[target_feature(enable = "avx2,fma")]
        #[inline]
        unsafe fn run<const R: usize>(&self, w: &PackedLinear, out: &mut [f32], n_out: usize, epilogue: Epilogue<'_>) {
            // SAFETY: AVX2/FMA are present (the caller's contract); `self.x` points at R rows of
            // at least kc values (stride ldx) and `self.panel` at kc·NR values, as `forward`
            // built them; the bias has panels·NR values, so n0 + 16 ≤ its length; every load
            // or store into `out`, the residual or `spill` goes through a slice of ≥ 16 values
            // (a full tile) or the 16-value stack copy.
            unsafe {
                let mut acc0 = [_mm256_setzero_ps(); R];
                let mut acc1 = [_mm256_setzero_ps(); R];
                // A full-width tile is loaded and stored in place; the last, partial panel goes
                // through a stack copy so nothing past n_out is touched.
                let mut spill = [[0.0f32; NR]; R];
                let full = self.cols == NR;
                if !self.first {
                    for r in 0..R {
                        let row = &out[(self.m0 + r) * n_out + self.n0..][..self.cols];
                        if full {
                            acc0[r] = _mm256_loadu_ps(row.as_ptr());
                            acc1[r] = _mm256_loadu_ps(row.as_ptr().add(8));
                        } else {
                            spill[r][..self.cols].copy_from_slice(row);
                            acc0[r] = _mm256_loadu_ps(spill[r].as_ptr());
                            acc1[r] = _mm256_loadu_ps(spill[r].as_ptr().add(8));
                        }
                    }
                }
                for k in 0..self.kc {
                    let b0 = _mm256_loadu_ps(self.panel.add(k * NR));
                    let b1 = _mm256_loadu_ps(self.panel.add(k * NR + 8));
                    for r in 0..R {
                        let a = _mm256_broadcast_ss(&*self.x.add(r * self.ldx + k));
                        acc0[r] = _mm256_fmadd_ps(a, b0, acc0[r]);
                        acc1[r] = _mm256_fmadd_ps(a, b1, acc1[r]);
                    }
                }
                if self.last {
                    let bias0 = _mm256_loadu_ps(w.bias.as_ptr().add(self.n0));
                    let bias1 = _mm256_loadu_ps(w.bias.as_ptr().add(self.n0 + 8));
                    for r in 0..R {
                        acc0[r] = _mm256_add_ps(acc0[r], bias0);
                        acc1[r] = _mm256_add_ps(acc1[r], bias1);
                        match epilogue {
                            Epilogue::Bias => {}
                            Epilogue::BiasGelu => {
                                acc0[r] = gelu8(acc0[r]);
                                acc1[r] = gelu8(acc1[r]);
                            }
                            Epilogue::BiasResidual(res) => {
                                let row = &res[(self.m0 + r) * n_out + self.n0..][..self.cols];
                                let mut tmp = [0.0f32; NR];
                                tmp[..self.cols].copy_from_slice(row);
                                acc0[r] = _mm256_add_ps(_mm256_loadu_ps(tmp.as_ptr()), acc0[r]);
                                acc1[r] = _mm256_add_ps(_mm256_loadu_ps(tmp.as_ptr().add(8)), acc1[r]);
                            }
                        }
                    }
                }
                for r in 0..R {
                    let row = &mut out[(self.m0 + r) * n_out + self.n0..][..self.cols];
                    if full {
                        _mm256_storeu_ps(row.as_mut_ptr(), acc0[r]);
                        _mm256_storeu_ps(row.as_mut_ptr().add(8), acc1[r]);
                    } else {
                        _mm256_storeu_ps(spill[r].as_mut_ptr(), acc0[r]);
                        _mm256_storeu_ps(spill[r].as_mut_ptr().add(8), acc1[r]);
                        row.copy_from_slice(&spill[r][..self.cols]);
                    }
                }
            }
        }
    }

    /// [`super::exp_f32`] on 8 lanes (the same polynomial and reduction).
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn exp8(x: __m256) -> __m256 {
        let x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.3)), _mm256_set1_ps(88.3));
        let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
            x,
            _mm256_set1_ps(core::f32::consts::LOG2_E),
        ));
        // Separate multiplies and adds, no FMA: the same roundings as the scalar exp_f32.
        let r = _mm256_add_ps(
            _mm256_sub_ps(x, _mm256_mul_ps(n, _mm256_set1_ps(0.693_359_4))),
            _mm256_mul_ps(n, _mm256_set1_ps(2.121_944_4e-4)),
        );
        let mut p = _mm256_set1_ps(1.987_569_1e-4);
        for c in [1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5] {
            p = _mm256_add_ps(_mm256_mul_ps(p, r), _mm256_set1_ps(c));
        }
        let y = _mm256_add_ps(_mm256_add_ps(_mm256_mul_ps(_mm256_mul_ps(p, r), r), r), _mm256_set1_ps(1.0));
        let pow2 = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(
            _mm256_cvtps_epi32(n),
            _mm256_set1_epi32(127),
        )));
        _mm256_mul_ps(y, pow2)
    }

    /// [`super::gelu_tanh`] on 8 lanes.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn gelu8(x: __m256) -> __m256 {
        let x3 = _mm256_mul_ps(_mm256_mul_ps(x, x), x);
        let u = _mm256_add_ps(x, _mm256_mul_ps(_mm256_set1_ps(GELU_A), x3));
        let e = exp8(_mm256_mul_ps(_mm256_set1_ps(-GELU_2C), u));
        _mm256_div_ps(x, _mm256_add_ps(_mm256_set1_ps(1.0), e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    fn naive(w: &[f32], b: &[f32], x: &[f32], m: usize, n: usize, k: usize) -> Vec<f32> {
        let mut y = vec![0.0; m * n];
        for r in 0..m {
            for o in 0..n {
                y[r * n + o] = (0..k).map(|i| x[r * k + i] as f64 * w[o * k + i] as f64).sum::<f64>() as f32 + b[o];
            }
        }
        y
    }

    #[test]
    fn packed_matmul_matches_a_naive_one_for_every_tile_shape() {
        // n not a multiple of 16, k over two k-blocks, m covering every tile height.
        for (m, n, k) in [(1, 14, 3), (7, 40, 600), (13, 16, 1100), (34, 33, 64)] {
            let w = lcg(n * k, 1);
            let b = lcg(n, 2);
            let x = lcg(m * k, 3);
            let lin = PackedLinear::new(&w, &b, n, k);
            let want = naive(&w, &b, &x, m, n, k);
            let mut fast = vec![0.0; m * n];
            let mut portable = vec![0.0; m * n];
            lin.forward(&x, m, &mut fast, Epilogue::Bias);
            lin.forward_portable(&x, m, &mut portable, Epilogue::Bias);
            for i in 0..m * n {
                assert!((fast[i] - want[i]).abs() < 1e-4, "({m},{n},{k})[{i}]: {} vs {}", fast[i], want[i]);
                assert!((portable[i] - fast[i]).abs() < 1e-4);
            }
            let res = lcg(m * n, 4);
            lin.forward(&x, m, &mut fast, Epilogue::BiasResidual(&res));
            lin.forward(&x, m, &mut portable, Epilogue::BiasGelu);
            for i in 0..m * n {
                assert!((fast[i] - (want[i] + res[i])).abs() < 1e-4);
                assert!((portable[i] - gelu_tanh(want[i])).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn fast_exp_and_gelu_are_accurate() {
        for i in -8700..8800 {
            let x = i as f32 * 0.01;
            let (e, want) = (exp_f32(x), (x as f64).exp());
            assert!(((e as f64 - want) / want).abs() < 3e-7, "exp({x}) = {e}, want {want}");
        }
        for i in -1000..1000 {
            let x = i as f64 * 0.01;
            let want = 0.5 * x * (1.0 + ((2.0 / core::f64::consts::PI).sqrt() * (x + 0.044715 * x * x * x)).tanh());
            assert!((gelu_tanh(x as f32) as f64 - want).abs() < 1e-6, "gelu({x})");
        }
        // exp is clamped at e^88.3, so the far negative tail is ~1e-36, not exactly 0.
        assert!(gelu_tanh(-200.0).abs() < 1e-30);
        assert_eq!(gelu_tanh(200.0), 200.0);
    }
}
