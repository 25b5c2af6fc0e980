//! Multi-head attention at inference on the CPU: burn's `MultiHeadAttention` projections (burn
//! `Linear`), then per (sample, head, block of 64 query rows) one GEMM for the scores, a row
//! softmax with a vectorised `exp` (compiled for AVX2 / AVX-512 by pulp's run-time dispatch), and
//! one GEMM for the context, all on strided views of the projected tensors, in parallel over the
//! blocks (the block's scores stay in cache between the three steps). burn-flex's module materialises per-head copies and runs the
//! K = 16 batched matmuls and the softmax as separate tensor ops (burn-notes.md §1.1: MHA fwd
//! 2.5x PyTorch).
//!
//! Same function as `MultiHeadAttention::forward` without masks (official-spec.md §3.4: the
//! forecaster's attention has none): `softmax(q k^T / sqrt(d_k)) v`, then the output projection;
//! the scale is applied inside the exponent (`exp((s - max s) / sqrt(d_k))`, equal up to
//! rounding). Quiet softmax falls back to the stock module.

use burn::nn::attention::MultiHeadAttention;
use burn::prelude::*;
use rayon::prelude::*;

use super::fold::values_f32;
use super::gemm::gemm_strided;

/// `e^x` for `x <= 88.7` to about 2 ulp (Cephes `expf`: `x = n ln 2 + r`, degree-5 polynomial on
/// `|r| <= ln 2 / 2`, `2^n` from the exponent bits), branch-free so that loops vectorise.
#[inline(always)]
pub fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4;
    const C2: f32 = -2.121_944_4e-4;
    // round to nearest via the 1.5 * 2^23 trick (no SSE4.1 `round` needed)
    const MAGIC: f32 = 12_582_912.0;
    let x = x.clamp(-87.0, 88.5);
    let t = x * LOG2E + MAGIC;
    let n = t - MAGIC;
    // the low mantissa bits of `t` hold `n` (two's complement): integer ops only, no saturating
    // float -> int cast (which does not vectorise)
    let ni = t.to_bits().wrapping_sub(MAGIC.to_bits());
    let r = x - n * C1 - n * C2;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let y = p * r * r + r + 1.0;
    y * f32::from_bits(ni.wrapping_add(127) << 23)
}

/// Query rows per attention task (a `[64, 704]` block of scores is 176 KiB).
const QUERY_ROWS: usize = 64;

/// [`softmax_scaled`] on every `len`-value row (a `pulp::WithSimd` op so that the loops get the
/// dispatched target features: AVX2 + FMA, or AVX-512).
struct SoftmaxRows<'a> {
    scores: &'a mut [f32],
    len: usize,
    scale: f32,
}

impl pulp::WithSimd for SoftmaxRows<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        for row in self.scores.chunks_mut(self.len) {
            softmax_scaled(row, self.scale);
        }
    }
}

/// In-place `softmax(row * scale)`. Written as separate max / exp / sum / scale passes with
/// 16 independent lanes so that each pass vectorises (a running sum inside the exp loop would
/// serialise it).
#[inline(always)]
fn softmax_scaled(row: &mut [f32], scale: f32) {
    const L: usize = 16;
    let mut lanes = [f32::NEG_INFINITY; L];
    let mut chunks = row.chunks_exact(L);
    for c in &mut chunks {
        for i in 0..L {
            lanes[i] = if c[i] > lanes[i] { c[i] } else { lanes[i] };
        }
    }
    let max = chunks
        .remainder()
        .iter()
        .chain(lanes.iter())
        .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    let shift = max * scale;
    for v in row.iter_mut() {
        *v = exp_f32(*v * scale - shift);
    }
    let mut acc = [0.0f32; L];
    let mut chunks = row.chunks_exact(L);
    for c in &mut chunks {
        for i in 0..L {
            acc[i] += c[i];
        }
    }
    let sum: f32 = acc.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>();
    let inv = 1.0 / sum;
    for v in row.iter_mut() {
        *v *= inv;
    }
}

/// `mha.forward(MhaInput::new(query, key, value)).context`; `None` when the module uses quiet
/// softmax (the caller then takes the stock path).
///
/// # Shapes
/// - `query`: `[b, l, d]`, `key` / `value`: `[b, s, d]` -> `[b, l, d]`
pub fn mha_forward(
    mha: &MultiHeadAttention,
    query: Tensor<3>,
    key: Tensor<3>,
    value: Tensor<3>,
) -> Option<Tensor<3>> {
    if mha.quiet_softmax {
        return None;
    }
    let [b, l, d] = query.dims();
    let [_, s, _] = key.dims();
    let (heads, dk) = (mha.n_heads, mha.d_k);
    assert_eq!(heads * dk, d, "mha_forward: heads x d_k must be d_model");
    let device = query.device();
    let q = values_f32(mha.query.forward(query));
    let k = values_f32(mha.key.forward(key));
    let v = values_f32(mha.value.forward(value));
    let scale = 1.0 / (dk as f32).sqrt();
    // one task per (sample, head, block of query rows): the block's scores stay in cache from
    // the scores GEMM through the softmax to the context GEMM
    let blocks = l.div_ceil(QUERY_ROWS);
    let arch = super::simd_arch();
    let parts: Vec<Vec<f32>> = (0..b * heads * blocks)
        .into_par_iter()
        .map(|t| {
            let (bh, blk) = (t / blocks, t % blocks);
            let (bi, hi) = (bh / heads, bh % heads);
            let r0 = blk * QUERY_ROWS;
            let m = QUERY_ROWS.min(l - r0);
            let mut scores = vec![0.0f32; m * s];
            // scores[i][j] = q[bi, r0 + i, hi*dk + c] * k[bi, j, hi*dk + c]
            gemm_strided(
                [m, s, dk],
                &mut scores,
                s,
                false,
                &q,
                [(bi * l + r0) * d + hi * dk, d, 1],
                &k,
                [bi * s * d + hi * dk, 1, d],
            );
            arch.dispatch(SoftmaxRows {
                scores: &mut scores,
                len: s,
                scale,
            });
            let mut ctx = vec![0.0f32; m * dk];
            gemm_strided(
                [m, dk, s],
                &mut ctx,
                dk,
                false,
                &scores,
                [0, s, 1],
                &v,
                [bi * s * d + hi * dk, d, 1],
            );
            ctx
        })
        .collect();
    let mut ctx = vec![0.0f32; b * l * d];
    for (t, part) in parts.iter().enumerate() {
        let (bh, blk) = (t / blocks, t % blocks);
        let (bi, hi) = (bh / heads, bh % heads);
        for (i, src) in part.chunks(dk).enumerate() {
            let o = (bi * l + blk * QUERY_ROWS + i) * d + hi * dk;
            ctx[o..o + dk].copy_from_slice(src);
        }
    }
    let ctx = Tensor::<3>::from_data(TensorData::new(ctx, [b, l, d]), &device);
    Some(mha.output.forward(ctx))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tolerance::{ErrorBudget, relative_deviation};
    use burn::nn::attention::{MhaInput, MultiHeadAttentionConfig};
    use burn::tensor::Distribution;

    #[test]
    fn exp_is_accurate_over_the_softmax_range() {
        let mut worst = 0.0f64;
        for i in 0..=20_000 {
            let x = -87.0 + 87.0 * i as f32 / 20_000.0 + 0.5 * (i % 7) as f32 / 7.0;
            let x = x.min(1.0);
            let e = (x as f64).exp();
            let rel = ((exp_f32(x) as f64 - e) / e).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 5e-7, "worst relative error {worst}");
        assert_eq!(exp_f32(0.0), 1.0);
    }

    #[test]
    fn matches_the_stock_module_for_cross_and_self_attention() {
        let d = Device::flex();
        let mha = MultiHeadAttentionConfig::new(32, 4).init(&d);
        // one block of query rows, and three with a partial last block
        for (l, s) in [(11, 7), (2 * QUERY_ROWS + 22, 90)] {
            let q = Tensor::<3>::random([3, l, 32], Distribution::Uniform(-2.0, 2.0), &d);
            let kv = Tensor::<3>::random([3, s, 32], Distribution::Uniform(-2.0, 2.0), &d);
            check_against_stock(&mha, q, kv);
        }
    }

    fn check_against_stock(mha: &MultiHeadAttention, q: Tensor<3>, kv: Tensor<3>) {
        for (key, value) in [(kv.clone(), kv.clone() * 0.5), (q.clone(), q.clone())] {
            let stock = mha
                .forward(MhaInput::new(q.clone(), key.clone(), value.clone()))
                .context;
            let fast = mha_forward(mha, q.clone(), key, value).expect("plain softmax");
            assert_eq!(fast.dims(), stock.dims());
            // the projections, the scores over the head dim, the softmax and the context sum
            // over the keys (`crate::tolerance`)
            let keys = kv.dims()[1].max(q.dims()[1]);
            let budget = ErrorBudget::of_module(mha)
                .reduction("softmax over keys", keys)
                .reduction("context over keys", keys)
                .elementwise("exp and scale", 4);
            let err = relative_deviation(fast, stock);
            let bound = budget.between_two_f32_paths();
            eprintln!("attention: rel diff {err:.2e}, bound {bound:.2e}");
            assert!(err <= bound, "rel diff {err:.3e} > {bound:.3e}");
        }
    }
}
