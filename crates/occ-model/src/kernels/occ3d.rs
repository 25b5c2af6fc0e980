//! The 3D half of ForecastOcc at inference, on [`ClVolume`]s from the voxel pooling to the
//! logits: pooling, `pre_process_net`, the pair fusion (channel concatenation), the 3D encoder,
//! the 3D FPN and the head, with one layout conversion in all (the logits, written straight in
//! the head's `[x, y, z, classes]` order). The stock path converts `[n, c, z, y, x]` tensors to
//! channels-last and back around every network and runs the FPN and the head's MLP as separate
//! tensor ops over the full grid.
//!
//! - [`pool_volumes`]: BEVPool-v2 over the sorted index (official-spec.md §5.5), one task per
//!   z-plane; the same products and the same summation order as the stock scatter-add.
//! - [`FoldedFpn3d`]: `LSSFPN3D` (§6.2) with BN folded into the 1x1x1 weight; each stage's slice
//!   of the weight is applied at the stage's own resolution (the rearrangement of
//!   [`crate::voxel::fpn3d::LssFpn3d::forward`]), and the trilinear (align_corners=True)
//!   upsampling, the sum, the BN shift and ReLU run in one pass per output row.
//! - [`FoldedHead`]: `final_conv` (§7, Winograd where the dims are even) and the `predicter` MLP
//!   (Linear, Softplus(beta=1, threshold=20), Linear) on blocks of voxels.
//!
//! Outputs differ from the stock path by float rounding only (`kernels::tests`, and the composed
//! model's parity test `tests/parity_forecastocc.rs` runs through it).

use burn::nn::Linear;
use burn::prelude::*;
use rayon::prelude::*;

use super::attention::exp_f32;
use super::conv3d::{Epilogue, FoldedConv3d};
use super::fold::values_f32;
use super::gemm::gemm_rowmajor;
use super::resnet3d::FoldedResNet3d;
use super::volume::ClVolume;
use crate::common::{ConvModule3d, StageClock};
use crate::view::voxel_pool::PoolIndexHost;
use crate::voxel::fpn3d::LssFpn3d;
use crate::voxel::resnet3d::CustomResNet3d;

/// Rows per GEMM task of the FPN's 1x1x1 products.
const FPN_TILE_ROWS: usize = 1024;
/// x positions per task of the head's MLP (the logits are `[x, y, z, classes]`).
const HEAD_X_BLOCK: usize = 8;
/// PyTorch's default `nn.Softplus` threshold.
const SOFTPLUS_THRESHOLD: f32 = 20.0;

/// Splats `depth x context` into `out_batch` volumes (`[z, y, x, c]`); items the index does not
/// cover stay zero (the official-compat batch, official-spec.md §1.7).
///
/// - `depth`: `[b' n, d, h, w]` row-major, `rows`: the context channels-last, `[b' n, h, w, c]`
///   ([`super::volume::channels_last`]).
pub fn pool_volumes(
    depth: &[f32],
    rows: &[f32],
    c: usize,
    index: &PoolIndexHost,
    out_batch: usize,
) -> Vec<ClVolume> {
    let [gx, gy, gz] = index.grid_dims;
    let plane = gx * gy;
    let per_item = plane * gz;
    let bev = &index.ranks_bev;
    let first_at = |rank: usize| bev.partition_point(|&r| (r as usize) < rank);
    (0..out_batch)
        .map(|b| {
            let mut vol = ClVolume::zeros([gz, gy, gx], c);
            if b >= index.batch {
                return vol;
            }
            let [pz, py, px] = vol.padded();
            let start = vol.margin * c;
            let body = &mut vol.data[start..start + pz * py * px * c];
            body.par_chunks_mut(py * px * c)
                .enumerate()
                .for_each(|(zp, dst)| {
                    if zp == 0 || zp == pz - 1 {
                        return;
                    }
                    let base = b * per_item + (zp - 1) * plane;
                    let (lo, hi) = (first_at(base), first_at(base + plane));
                    for p in lo..hi {
                        let local = bev[p] as usize - base;
                        let (iy, ix) = (local / gx, local % gx);
                        let row = &mut dst[((iy + 1) * px + ix + 1) * c..][..c];
                        let d = depth[index.ranks_depth[p] as usize];
                        let f = &rows[index.ranks_feat[p] as usize * c..][..c];
                        for (o, &v) in row.iter_mut().zip(f) {
                            *o += v * d;
                        }
                    }
                });
            vol
        })
        .collect()
}

/// Per-axis trilinear (align_corners=True) source taps of output index `o`: `(i0, i1, l1)` with
/// `value = (1 - l1) * x[i0] + l1 * x[i1]` (PyTorch's `upsample_trilinear3d`).
fn align_corners_taps(input: usize, output: usize) -> Vec<(usize, usize, f32)> {
    let scale = if output > 1 {
        (input as f32 - 1.0) / (output as f32 - 1.0)
    } else {
        0.0
    };
    (0..output)
        .map(|o| {
            let real = scale * o as f32;
            let i0 = (real as usize).min(input - 1);
            let l1 = (real - i0 as f32).min(1.0);
            let i1 = if i0 + 1 < input { i0 + 1 } else { i0 };
            (i0, i1, l1)
        })
        .collect()
}

/// `LSSFPN3D` folded: per stage a `[c_i, out]` slice of the BN-scaled 1x1x1 weight, the BN shift.
#[derive(Debug, Clone)]
pub struct FoldedFpn3d {
    cout: usize,
    parts: Vec<Vec<f32>>,
    shift: Vec<f32>,
    relu: bool,
}

impl FoldedFpn3d {
    /// Folds the neck for stages of `stage_channels` channels and dims `stage_dims` (finest
    /// first); `None` when the module cannot be folded or a stage is not a single trilinear
    /// resize by `2^k` away from the finest size (odd grids: the stock two-step resize).
    pub fn fold(
        neck: &LssFpn3d,
        stage_channels: &[usize],
        stage_dims: &[[usize; 3]],
        winograd: bool,
    ) -> Option<Self> {
        let f = FoldedConv3d::fold(&neck.conv, winograd)?;
        if f.kernel != 1 || f.stride != 1 || f.cin != stage_channels.iter().sum::<usize>() {
            return None;
        }
        let fine = *stage_dims.first()?;
        for (k, d) in stage_dims.iter().enumerate() {
            if d.map(|v| v << k) != fine {
                return None;
            }
        }
        let mut offset = 0;
        let parts = stage_channels
            .iter()
            .map(|&ci| {
                let p = f.weight()[offset * f.cout..(offset + ci) * f.cout].to_vec();
                offset += ci;
                p
            })
            .collect();
        Some(Self {
            cout: f.cout,
            parts,
            shift: f.bias().to_vec(),
            relu: f.relu,
        })
    }

    /// The 1x1x1 product of stage `k` on every padded row of `x` (border rows give zeros).
    fn project(&self, k: usize, x: &ClVolume) -> ClVolume {
        let mut out = ClVolume::zeros(x.dims, self.cout);
        let (ci, co) = (x.channels, self.cout);
        let first = x.row_offset(0) / ci;
        let rows = x.rows();
        let w = &self.parts[k];
        out.data[first * co..(first + rows) * co]
            .par_chunks_mut(FPN_TILE_ROWS * co)
            .enumerate()
            .for_each(|(t, dst)| {
                let r0 = first + t * FPN_TILE_ROWS;
                gemm_rowmajor(
                    dst.len() / co,
                    co,
                    ci,
                    dst,
                    co,
                    false,
                    &x.data,
                    r0 * ci,
                    ci,
                    w,
                );
            });
        out
    }

    /// `relu(bn(conv(cat(up(stage_k)))))` at the finest stage's dims.
    pub fn forward(&self, stages: &[ClVolume]) -> ClVolume {
        assert_eq!(stages.len(), self.parts.len(), "FoldedFpn3d: stage count");
        let mut out = self.project(0, &stages[0]);
        let low: Vec<ClVolume> = (1..stages.len())
            .map(|k| self.project(k, &stages[k]))
            .collect();
        let [d, h, w] = out.dims;
        let co = self.cout;
        let taps: Vec<[Vec<(usize, usize, f32)>; 3]> = low
            .iter()
            .map(|l| {
                let [ld, lh, lw] = l.dims;
                [
                    align_corners_taps(ld, d),
                    align_corners_taps(lh, h),
                    align_corners_taps(lw, w),
                ]
            })
            .collect();
        let [pz, py, px] = out.padded();
        let start = out.margin * co;
        let body = &mut out.data[start..start + pz * py * px * co];
        body.par_chunks_mut(px * co)
            .enumerate()
            .for_each(|(r, row)| {
                let (zp, yp) = (r / py, r % py);
                if zp == 0 || zp == pz - 1 || yp == 0 || yp == py - 1 {
                    return;
                }
                let (z, y) = (zp - 1, yp - 1);
                let mut line = Vec::new();
                for (l, [tz, ty, tx]) in low.iter().zip(&taps) {
                    let lw = l.dims[2];
                    // bilinear over (z, y) into one low-resolution x line
                    line.clear();
                    line.resize(lw * co, 0.0f32);
                    let (z0, z1, lz) = tz[z];
                    let (y0, y1, ly) = ty[y];
                    for (zi, wz) in [(z0, 1.0 - lz), (z1, lz)] {
                        for (yi, wy) in [(y0, 1.0 - ly), (y1, ly)] {
                            let wzy = wz * wy;
                            if wzy == 0.0 {
                                continue;
                            }
                            let src = &l.data[l.row_offset(l.row_of(zi, yi, 0))..][..lw * co];
                            for (a, &v) in line.iter_mut().zip(src) {
                                *a += wzy * v;
                            }
                        }
                    }
                    // linear along x, added to the output row
                    for (x, &(x0, x1, lx)) in tx.iter().enumerate() {
                        let dst = &mut row[(x + 1) * co..][..co];
                        let a = &line[x0 * co..][..co];
                        let b = &line[x1 * co..][..co];
                        for j in 0..co {
                            dst[j] += (1.0 - lx) * a[j] + lx * b[j];
                        }
                    }
                }
                for v in row[co..(w + 1) * co].chunks_mut(co) {
                    for (o, &s) in v.iter_mut().zip(&self.shift) {
                        let y = *o + s;
                        *o = if self.relu { y.max(0.0) } else { y };
                    }
                }
            });
        out
    }
}

/// The head folded: `final_conv` and the `predicter` weights (`[in, out]` row-major, as burn's
/// `Linear` stores them).
#[derive(Debug, Clone)]
pub struct FoldedHead {
    conv: FoldedConv3d,
    w0: Vec<f32>,
    b0: Vec<f32>,
    w1: Vec<f32>,
    b1: Vec<f32>,
    hidden: usize,
    classes: usize,
}

fn linear_parts(l: &Linear) -> (Vec<f32>, Vec<f32>, [usize; 2]) {
    let [i, o] = l.weight.dims();
    let b = l
        .bias
        .as_ref()
        .map_or_else(|| vec![0.0; o], |b| values_f32(b.val()));
    (values_f32(l.weight.val()), b, [i, o])
}

impl FoldedHead {
    /// Folds `final_conv` and the two-layer `predicter`; `None` when the conv cannot be folded or
    /// the predicter is not two layers of matching widths.
    pub fn fold(final_conv: &ConvModule3d, predicter: &[Linear], winograd: bool) -> Option<Self> {
        let conv = FoldedConv3d::fold(final_conv, winograd)?;
        let [l0, l1] = predicter else {
            return None;
        };
        let (w0, b0, [i0, hidden]) = linear_parts(l0);
        let (w1, b1, [i1, classes]) = linear_parts(l1);
        if i0 != conv.cout || i1 != hidden {
            return None;
        }
        Some(Self {
            conv,
            w0,
            b0,
            w1,
            b1,
            hidden,
            classes,
        })
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.classes
    }

    /// Logits of one volume into `out`, `[x, y, z, classes]` row-major.
    pub fn forward(&self, x: &ClVolume, out: &mut [f32]) {
        let y = self.conv.forward(x, Epilogue::act(self.conv.relu));
        let [d, h, w] = y.dims;
        let (c, hid, nc) = (y.channels, self.hidden, self.classes);
        assert_eq!(out.len(), w * h * d * nc, "FoldedHead: output size");
        out.par_chunks_mut(HEAD_X_BLOCK * h * d * nc)
            .enumerate()
            .for_each(|(t, dst)| {
                let x0 = t * HEAD_X_BLOCK;
                let nx = dst.len() / (h * d * nc);
                let m = d * nx;
                let mut lhs = vec![0.0f32; m * c];
                let mut hidden = vec![0.0f32; m * hid];
                let mut logits = vec![0.0f32; m * nc];
                let arch = super::simd_arch();
                for yy in 0..h {
                    // rows (z, xi) of this y line
                    for z in 0..d {
                        let src = &y.data[y.row_offset(y.row_of(z, yy, x0))..][..nx * c];
                        lhs[z * nx * c..][..nx * c].copy_from_slice(src);
                    }
                    gemm_rowmajor(m, hid, c, &mut hidden, hid, false, &lhs, 0, c, &self.w0);
                    arch.dispatch(SoftplusRows {
                        data: &mut hidden,
                        bias: &self.b0,
                    });
                    gemm_rowmajor(
                        m,
                        nc,
                        hid,
                        &mut logits,
                        nc,
                        false,
                        &hidden,
                        0,
                        hid,
                        &self.w1,
                    );
                    for z in 0..d {
                        for xi in 0..nx {
                            let src = &logits[(z * nx + xi) * nc..][..nc];
                            let o = &mut dst[((xi * h + yy) * d + z) * nc..][..nc];
                            for ((o, &v), &b) in o.iter_mut().zip(src).zip(&self.b1) {
                                *o = v + b;
                            }
                        }
                    }
                }
            });
    }
}

/// `Softplus(beta=1, threshold=20)`: `x` above the threshold, else `log(1 + e^x)`, computed as
/// `max(x, 0) + log1p(e^-|x|)` (no overflow, no cancellation), branch-free so that loops
/// vectorise; within a few ulp of the f64 value (`tests::softplus_is_accurate`).
#[inline(always)]
fn softplus(x: f32) -> f32 {
    let s = x.max(0.0) + log1p_unit(exp_f32(-x.abs()));
    if x > SOFTPLUS_THRESHOLD { x } else { s }
}

/// `ln(1 + t)` for `t` in `[0, 1]`: the Cephes `logf` polynomial on the mantissa of `u = 1 + t`
/// (`u` or `u / 2` in `[sqrt(1/2), sqrt(2)]`), then Goldberg's correction `ln(u) * t / (u - 1)`
/// for the rounding of `u` (`u - 1` is exact); branch-free.
#[inline(always)]
fn log1p_unit(t: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let u = 1.0 + t;
    let big = u >= std::f32::consts::SQRT_2;
    let x = if big { 0.5 * u - 1.0 } else { u - 1.0 };
    let e = if big { 1.0 } else { 0.0 };
    let z = x * x;
    let mut y = 7.037_683_6e-2_f32;
    y = y * x - 1.151_461e-1;
    y = y * x + 1.167_699_9e-1;
    y = y * x - 1.242_014_1e-1;
    y = y * x + 1.424_932_3e-1;
    y = y * x - 1.666_805_8e-1;
    y = y * x + 2.000_071_5e-1;
    y = y * x - 2.499_999_4e-1;
    y = y * x + 3.333_333e-1;
    y = y * x * z + LN2_LO * e - 0.5 * z;
    let ln_u = x + y + LN2_HI * e;
    let d = u - 1.0;
    if d == 0.0 { t } else { ln_u * (t / d) }
}

/// `row[j] = softplus(row[j] + bias[j])` over rows of `bias.len()` values (a `pulp::WithSimd` op
/// so that the loop gets the dispatched target features).
struct SoftplusRows<'a> {
    data: &'a mut [f32],
    bias: &'a [f32],
}

impl pulp::WithSimd for SoftplusRows<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        for row in self.data.chunks_mut(self.bias.len()) {
            for (v, &b) in row.iter_mut().zip(self.bias) {
                *v = softplus(*v + b);
            }
        }
    }
}

/// The 3D networks of the model, folded once (by [`crate::engine`]).
pub struct Occ3dKernels {
    /// `pre_process_net`.
    pub pre_process: FoldedResNet3d,
    /// `img_bev_encoder_backbone`.
    pub encoder: FoldedResNet3d,
    /// `img_bev_encoder_neck`.
    pub fpn: FoldedFpn3d,
    /// `final_conv` + `predicter`.
    pub head: FoldedHead,
}

/// Seconds spent per stage by [`Occ3dKernels::encode`].
#[derive(Debug, Clone, Copy, Default)]
pub struct EncodeTimes {
    /// 3D encoder (incl. the concatenation).
    pub encoder_s: f64,
    /// 3D FPN.
    pub fpn_s: f64,
    /// Head.
    pub head_s: f64,
}

impl Occ3dKernels {
    /// Folds the networks for a grid of `grid_zyx` voxels; `None` when some part cannot run on
    /// the kernels (the caller takes the stock path).
    pub fn fold(
        pre_process: &CustomResNet3d,
        encoder: &CustomResNet3d,
        neck: &LssFpn3d,
        final_conv: &ConvModule3d,
        predicter: &[Linear],
        grid_zyx: [usize; 3],
        winograd: bool,
    ) -> Option<Self> {
        let pre_process = FoldedResNet3d::fold(pre_process, winograd)?;
        let encoder_folded = FoldedResNet3d::fold(encoder, winograd)?;
        let channels = encoder_folded.stage_channels();
        let pre_dims = *pre_process.stage_dims(grid_zyx).last()?;
        let fpn = FoldedFpn3d::fold(
            neck,
            &channels,
            &encoder_folded.stage_dims(pre_dims),
            winograd,
        )?;
        Some(Self {
            pre_process,
            encoder: encoder_folded,
            fpn,
            head: FoldedHead::fold(final_conv, predicter, winograd)?,
        })
    }

    /// Encoder, FPN and head on each fused pair `[a, b]` (channel concatenation); logits
    /// `[pairs, x, y, z, classes]`.
    pub fn encode(
        &self,
        pairs: &[(&ClVolume, &ClVolume)],
        device: &Device,
        times: &mut EncodeTimes,
    ) -> Tensor<5> {
        assert!(!pairs.is_empty(), "Occ3dKernels::encode: no pairs");
        let [d, h, w] = pairs[0].0.dims;
        let nc = self.head.classes();
        let item = w * h * d * nc;
        let mut logits = vec![0.0f32; pairs.len() * item];
        for ((a, b), out) in pairs.iter().zip(logits.chunks_mut(item)) {
            let mut clock = StageClock::start();
            let x = ClVolume::concat_channels(a, b);
            let stages = self.encoder.forward_stages(x, |_| true);
            clock.lap(&mut times.encoder_s);
            let v = self.fpn.forward(&stages);
            drop(stages);
            clock.lap(&mut times.fpn_s);
            self.head.forward(&v, out);
            clock.lap(&mut times.head_s);
        }
        Tensor::from_data(TensorData::new(logits, [pairs.len(), w, h, d, nc]), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_is_accurate() {
        let mut worst = 0.0f64;
        for i in 0..=40_000 {
            let x = -40.0 + 80.0 * i as f32 / 40_000.0 + 0.3 * (i % 11) as f32 / 11.0;
            let e = if x > SOFTPLUS_THRESHOLD {
                x as f64
            } else {
                (x as f64).exp().ln_1p()
            };
            let rel = ((softplus(x) as f64 - e) / e).abs();
            worst = worst.max(rel);
        }
        assert!(worst < 1e-6, "worst relative error {worst}");
        // tiny arguments of log1p keep their value (no 1 + t rounding to 1)
        assert!((log1p_unit(1e-9) - 1e-9).abs() < 1e-15);
        assert_eq!(softplus(25.0), 25.0);
    }
}
