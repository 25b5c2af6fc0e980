//! 2D convolutions at inference on the CPU: a `ConvModule2d` (or a conv + BN pair given apart)
//! folded with its eval-mode BatchNorm into one weight and bias, applied to one image's maps
//! `[c, h, w]` at a time.
//!
//! - 1x1 convolutions are one GEMM per image, `[c_out, c_in] x [c_in, h w]`, on the NCHW map as
//!   it is: no layout change, no im2col.
//! - Depthwise kxk convolutions run per channel as row updates (`out_row += w * in_row`, a
//!   contiguous slice product for stride 1).
//! - Other dense convolutions (the EfficientNet stem, DepthNet's 3x3 and dilated convs) gather an
//!   im2col matrix, then one GEMM.
//! - Padding as burn's conv2d computes it: `Same` = total `(ceil(h / s) - 1) s + k - h`, the odd
//!   pixel at the end (TF "SAME", mmcv `Conv2dAdaptivePadding`); `Valid`; `Explicit`.
//! - Bias, residual and activation (ReLU, or Swish / sigmoid with the branch-free [`exp_f32`])
//!   are applied per block of output channels, right after its GEMM (or depthwise pass).
//! - One image per rayon task; with fewer images than threads, blocks of output channels are
//!   spread over the threads instead.
//!
//! The arithmetic is burn's convolution with another summation order and BN folded into the
//! weights, so outputs differ from the stock path by float rounding only (`kernels::tests`).
//! Spec: official-spec.md §2.1 (EfficientNet ConvModules, BN eps 1e-3), §5.2 (DepthNet).

use burn::nn::conv::Conv2d;
use burn::nn::{BatchNorm, PaddingConfig2d};
use burn::prelude::*;
use rayon::prelude::*;

use super::attention::exp_f32;
use super::fold::{fold_batch_norm, values_f32, values_f64};
use super::gemm::gemm_rowmajor;
use crate::common::{Act, ConvModule2d};

/// The feature maps of one image, `[c, h, w]` row-major.
#[derive(Debug, Clone, Default)]
pub(crate) struct Map {
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) data: Vec<f32>,
}

/// A `ConvModule2d` (conv + eval-mode BN + activation) folded into one weight and bias.
#[derive(Debug, Clone)]
pub struct FoldedConv2d {
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    dilation: usize,
    depthwise: bool,
    padding: PaddingConfig2d,
    act: Act,
    /// Dense: `[c_out, c_in k k]`; depthwise: `[c, k k]`; BN scale folded in.
    weight: Vec<f32>,
    bias: Vec<f32>,
}

impl FoldedConv2d {
    /// Folds a module; `None` when the kernels do not cover it (non-square kernel, stride or
    /// dilation, dilation with `Same` padding, or groups other than 1 or depthwise).
    pub fn fold(m: &ConvModule2d) -> Option<Self> {
        Self::fold_parts(&m.conv, m.bn.as_ref(), m.act)
    }

    /// Folds `act(bn(conv(x)))` given as separate modules (see [`Self::fold`]).
    pub fn fold_parts(conv: &Conv2d, bn: Option<&BatchNorm>, act: Act) -> Option<Self> {
        let [k, k1] = conv.kernel_size;
        let [s, s1] = conv.stride;
        let [dil, dil1] = conv.dilation;
        let [cout, cin_g, _, _] = conv.weight.dims();
        let depthwise = conv.groups > 1 && conv.groups == cout && cin_g == 1;
        let ok = k == k1 && s == s1 && s >= 1 && dil == dil1 && dil >= 1;
        // burn's `Same` padding ignores the dilation: not reproduced here
        let same_dilated = dil > 1 && conv.padding == PaddingConfig2d::Same;
        if !ok || same_dilated || !(conv.groups == 1 || depthwise) {
            return None;
        }
        let cin = if depthwise { cout } else { cin_g };
        let (scale, shift) = fold_batch_norm(bn, conv.bias.as_ref(), cout);
        let w = values_f64(conv.weight.val());
        let per_out = cin_g * k * k;
        let weight = w
            .iter()
            .enumerate()
            .map(|(i, &v)| (v * scale[i / per_out]) as f32)
            .collect();
        Some(Self {
            cin,
            cout,
            k,
            stride: s,
            dilation: dil,
            depthwise,
            padding: conv.padding.clone(),
            act,
            weight,
            bias: shift.into_iter().map(|v| v as f32).collect(),
        })
    }

    /// Applies the folded module to a batch `[n, c_in, h, w]` (`n > 0`, non-empty maps), with
    /// `residual` (the output's shape) added before the activation: one image per rayon task,
    /// or the output channels spread over the threads when there are fewer images than threads.
    pub fn forward_batch(&self, x: Tensor<4>, residual: Option<Tensor<4>>) -> Tensor<4> {
        let device = x.device();
        let [n, _, h, w] = x.dims();
        let (_, _, ho, wo) = self.geometry(h, w);
        let res: Option<Vec<Map>> = residual.map(split_maps);
        let maps = per_image(split_maps(x), |i, img, split| {
            self.forward(&img, res.as_ref().map(|r| &r[i]), split)
        });
        maps_to_tensor(&maps, [n, self.cout, ho, wo], &device)
    }

    /// A 1x1 stride-1 convolution without padding on a single group: what [`Self::matvec`]
    /// computes on a `1 x 1` map.
    pub(crate) fn is_plain_pointwise(&self) -> bool {
        self.k == 1
            && self.stride == 1
            && !self.depthwise
            && matches!(self.padding, PaddingConfig2d::Valid | PaddingConfig2d::Same)
    }

    /// `(pad_top, pad_left, h_out, w_out)` for an `h x w` input, as burn's conv2d pads.
    fn geometry(&self, h: usize, w: usize) -> (usize, usize, usize, usize) {
        let (k, s) = (self.k, self.stride);
        let same = |len: usize| {
            let out = len.div_ceil(s);
            let total = ((out.max(1) - 1) * s + k).saturating_sub(len);
            (total / 2, out)
        };
        let span = (k - 1) * self.dilation + 1;
        let valid = |len: usize, a: usize, b: usize| {
            let room = (len + a + b)
                .checked_sub(span)
                .expect("FoldedConv2d: the padded input is smaller than the kernel");
            room / s + 1
        };
        match self.padding {
            PaddingConfig2d::Same => {
                let ((top, ho), (left, wo)) = (same(h), same(w));
                (top, left, ho, wo)
            }
            PaddingConfig2d::Valid => (0, 0, valid(h, 0, 0), valid(w, 0, 0)),
            PaddingConfig2d::Explicit(top, left, bottom, right) => {
                (top, left, valid(h, top, bottom), valid(w, left, right))
            }
        }
    }

    /// Applies the convolution; `residual` (same shape as the output) is added before the
    /// activation when given (MBConv projection, BasicBlock). `split` spreads the output
    /// channels over the rayon threads (for batches with fewer images than threads).
    pub(crate) fn forward(&self, x: &Map, residual: Option<&Map>, split: bool) -> Map {
        assert_eq!(x.c, self.cin, "FoldedConv2d: input channels");
        let (top, left, ho, wo) = self.geometry(x.h, x.w);
        let plane = ho * wo;
        if let Some(r) = residual {
            assert_eq!(
                (r.c, r.h, r.w),
                (self.cout, ho, wo),
                "FoldedConv2d: residual shape"
            );
        }
        let pointwise =
            self.k == 1 && self.stride == 1 && top == 0 && left == 0 && plane == x.h * x.w;
        // the GEMM's right operand: the map itself (1x1) or its im2col matrix
        let cols = (!self.depthwise && !pointwise).then(|| self.im2col(x, top, left, ho, wo));
        let rhs = cols.as_deref().unwrap_or(&x.data);
        let kdim = if self.depthwise { 0 } else { rhs.len() / plane };
        let block = if split {
            self.cout.div_ceil(4 * rayon::current_num_threads()).max(1)
        } else {
            self.cout
        };
        let mut out = vec![0.0f32; self.cout * plane];
        out.par_chunks_mut(block * plane)
            .enumerate()
            .for_each(|(bi, chunk)| {
                let o0 = bi * block;
                let rows = chunk.len() / plane;
                if self.depthwise {
                    self.depthwise_into(x, o0, (top, left, ho, wo), chunk);
                } else {
                    gemm_rowmajor(
                        rows,
                        plane,
                        kdim,
                        chunk,
                        plane,
                        false,
                        &self.weight,
                        o0 * kdim,
                        kdim,
                        rhs,
                    );
                }
                for (j, row) in chunk.chunks_exact_mut(plane).enumerate() {
                    let o = o0 + j;
                    let b = self.bias[o];
                    match residual {
                        Some(r) => row
                            .iter_mut()
                            .zip(&r.data[o * plane..(o + 1) * plane])
                            .for_each(|(v, r)| *v += b + r),
                        None => row.iter_mut().for_each(|v| *v += b),
                    }
                    activate(row, self.act);
                }
            });
        Map {
            c: self.cout,
            h: ho,
            w: wo,
            data: out,
        }
    }

    /// The input row of output row `oy` for kernel row `ky`, `None` in the padding.
    fn input_row(&self, oy: usize, ky: usize, top: usize, h: usize) -> Option<usize> {
        (oy * self.stride + ky * self.dilation)
            .checked_sub(top)
            .filter(|&iy| iy < h)
    }

    /// The range of output columns whose input column `ox s + kx - left` lies in `0..w` (`kx`
    /// = the tap's offset, dilation included).
    fn valid_cols(&self, kx: usize, left: usize, w: usize, wo: usize) -> std::ops::Range<usize> {
        let s = self.stride;
        let lo = left.saturating_sub(kx).div_ceil(s);
        // largest ox with ox s + kx <= w - 1 + left
        let hi = if w + left > kx {
            ((w - 1 + left - kx) / s + 1).min(wo)
        } else {
            0
        };
        lo..hi.max(lo)
    }

    /// Depthwise output channels `c0..` into `out` (whole planes).
    fn depthwise_into(
        &self,
        x: &Map,
        c0: usize,
        (top, left, ho, wo): (usize, usize, usize, usize),
        out: &mut [f32],
    ) {
        let (k, s, h, w, dil) = (self.k, self.stride, x.h, x.w, self.dilation);
        let cols: Vec<_> = (0..k)
            .map(|kx| self.valid_cols(kx * dil, left, w, wo))
            .collect();
        for (j, oplane) in out.chunks_exact_mut(ho * wo).enumerate() {
            let c = c0 + j;
            let iplane = &x.data[c * h * w..(c + 1) * h * w];
            let taps = &self.weight[c * k * k..(c + 1) * k * k];
            for (oy, orow) in oplane.chunks_exact_mut(wo).enumerate() {
                for ky in 0..k {
                    let Some(iy) = self.input_row(oy, ky, top, h) else {
                        continue;
                    };
                    let irow = &iplane[iy * w..(iy + 1) * w];
                    for (kx, r) in cols.iter().enumerate() {
                        let wv = taps[ky * k + kx];
                        if r.is_empty() {
                            continue;
                        }
                        // input column of output column r.start
                        let i0 = r.start * s + kx * dil - left;
                        let dst = &mut orow[r.clone()];
                        let len = dst.len();
                        if s == 1 {
                            dst.iter_mut()
                                .zip(&irow[i0..i0 + len])
                                .for_each(|(o, i)| *o += wv * i);
                        } else {
                            dst.iter_mut()
                                .zip(irow[i0..].iter().step_by(s))
                                .for_each(|(o, i)| *o += wv * i);
                        }
                    }
                }
            }
        }
    }

    /// `[c_in k k, h_out w_out]`, zero where the tap falls into the padding.
    fn im2col(&self, x: &Map, top: usize, left: usize, ho: usize, wo: usize) -> Vec<f32> {
        let (k, s, h, w, dil) = (self.k, self.stride, x.h, x.w, self.dilation);
        let plane = ho * wo;
        let mut cols = vec![0.0f32; self.cin * k * k * plane];
        for (row, dst) in cols.chunks_exact_mut(plane).enumerate() {
            let (c, ky, kx) = (row / (k * k), row / k % k, row % k);
            let r = self.valid_cols(kx * dil, left, w, wo);
            for (oy, drow) in dst.chunks_exact_mut(wo).enumerate() {
                let Some(iy) = self.input_row(oy, ky, top, h) else {
                    continue;
                };
                let irow = &x.data[(c * h + iy) * w..(c * h + iy + 1) * w];
                if r.is_empty() {
                    continue;
                }
                let i0 = r.start * s + kx * dil - left;
                if s == 1 {
                    drow[r.clone()].copy_from_slice(&irow[i0..i0 + r.len()]);
                } else {
                    for (d, i) in drow[r.clone()].iter_mut().zip(irow[i0..].iter().step_by(s)) {
                        *d = *i;
                    }
                }
            }
        }
        cols
    }

    /// `act(W v + b)` for a `[c_in]` vector (the 1x1 convs of squeeze-excitation).
    pub(crate) fn matvec(&self, v: &[f32]) -> Vec<f32> {
        assert_eq!(v.len(), self.cin, "FoldedConv2d::matvec: input length");
        let mut out: Vec<f32> = self
            .weight
            .chunks_exact(self.cin)
            .zip(&self.bias)
            .map(|(row, b)| row.iter().zip(v).map(|(w, x)| w * x).sum::<f32>() + b)
            .collect();
        activate(&mut out, self.act);
        out
    }
}

/// In-place activation.
fn activate(v: &mut [f32], act: Act) {
    match act {
        Act::Identity => {}
        Act::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        Act::Swish => v.iter_mut().for_each(|x| *x /= 1.0 + exp_f32(-*x)),
        Act::Sigmoid => v.iter_mut().for_each(|x| *x = 1.0 / (1.0 + exp_f32(-*x))),
    }
}

/// `f(index, image, split)` for every image: one image per rayon task (`split = false`), or,
/// with fewer images than threads, one image after another with `split = true` so that `f`
/// spreads the output channels over the threads instead.
pub(crate) fn per_image<R: Send>(
    imgs: Vec<Map>,
    f: impl Fn(usize, Map, bool) -> R + Sync,
) -> Vec<R> {
    if imgs.len() < rayon::current_num_threads() {
        imgs.into_iter()
            .enumerate()
            .map(|(i, img)| f(i, img, true))
            .collect()
    } else {
        imgs.into_par_iter()
            .enumerate()
            .map(|(i, img)| f(i, img, false))
            .collect()
    }
}

/// The images of a `[n, c, h, w]` tensor as maps.
pub(crate) fn split_maps(x: Tensor<4>) -> Vec<Map> {
    let [_, c, h, w] = x.dims();
    let data = values_f32(x);
    data.chunks_exact((c * h * w).max(1))
        .map(|d| Map {
            c,
            h,
            w,
            data: d.to_vec(),
        })
        .collect()
}

/// Stacks equal-sized maps into a tensor of shape `dims` (`[n, c, h, w]`).
pub(crate) fn maps_to_tensor(maps: &[Map], dims: [usize; 4], device: &Device) -> Tensor<4> {
    let mut flat = Vec::with_capacity(dims.iter().product());
    for m in maps {
        debug_assert_eq!([m.c, m.h, m.w], [dims[1], dims[2], dims[3]]);
        flat.extend_from_slice(&m.data);
    }
    Tensor::from_data(TensorData::new(flat, dims), device)
}
