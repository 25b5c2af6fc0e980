//! `ConvModule3d` (conv + eval-mode BatchNorm + ReLU/none) folded into one weight matrix and run
//! as an implicit GEMM over [`ClVolume`]s (see the module docs of [`crate::kernels`]). Folded
//! with `winograd` set, a stride-1 3x3x3 module also carries its Winograd transform
//! ([`super::winograd`]) and takes that path for volumes with even dims.
//!
//! Folding (official-spec.md §6.1, BN eps 1e-5): `bn(conv(x) + b) = conv_{w * s}(x) + (b - mean)
//! * s + beta` with `s = gamma / sqrt(var + eps)`, computed in f64 and stored in f32.

use burn::nn::PaddingConfig3d;
use rayon::prelude::*;

pub use super::epilogue::Epilogue;
use super::fold::{fold_batch_norm, values_f64};
use super::gemm::gemm_rowmajor;
use super::volume::ClVolume;
use super::winograd::{SharedInput, WinogradWeights};
use crate::common::{Act, ConvModule3d};

/// Rows per tile of the stride-1 path (a 64-channel tile is 128 KiB).
const SHIFT_TILE_ROWS: usize = 512;
/// Target size of one im2col tile of the strided path, in f32 values.
const GATHER_TILE_VALUES: usize = 1 << 16;

/// A folded 3D convolution.
#[derive(Debug, Clone)]
pub struct FoldedConv3d {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Cubic kernel size (1 or 3).
    pub kernel: usize,
    /// Stride (all axes).
    pub stride: usize,
    /// The module's activation is ReLU (else identity).
    pub relu: bool,
    /// `[k, k, k, cin]` x `cout`, row-major (tap-major rows).
    weight: Vec<f32>,
    /// `[cout]`.
    bias: Vec<f32>,
    /// The Winograd transform of the kernel (3x3x3 stride 1, folded with `winograd`); used for
    /// volumes with even dims.
    winograd: Option<WinogradWeights>,
}

impl FoldedConv3d {
    /// Folds a module; `None` when the kernels cannot express it exactly (kernel other than
    /// 1 or 3, non-cubic kernel or stride, padding other than `k / 2`, dilation, groups, or an
    /// activation other than ReLU / identity). `winograd`: a stride-1 3x3x3 module also gets
    /// its Winograd transform (computed here, once).
    pub fn fold(m: &ConvModule3d, winograd: bool) -> Option<Self> {
        let conv = &m.conv;
        let [k, k1, k2] = conv.kernel_size;
        let [s, s1, s2] = conv.stride;
        let p = k / 2;
        let ok = (k == 1 || k == 3)
            && k1 == k
            && k2 == k
            && s >= 1
            && s1 == s
            && s2 == s
            && conv.dilation == [1; 3]
            && conv.groups == 1
            && conv.padding == PaddingConfig3d::Explicit(p, p, p)
            && matches!(m.act, Act::Relu | Act::Identity);
        if !ok {
            return None;
        }
        let [cout, cin, _, _, _] = conv.weight.dims();
        let w = values_f64(conv.weight.val());
        let (scale, shift) = fold_batch_norm(m.bn.as_ref(), conv.bias.as_ref(), cout);
        let taps = k * k * k;
        let mut folded = vec![0.0f64; taps * cin * cout];
        for o in 0..cout {
            for i in 0..cin {
                for t in 0..taps {
                    folded[(t * cin + i) * cout + o] = w[(o * cin + i) * taps + t] * scale[o];
                }
            }
        }
        let winograd =
            (winograd && k == 3 && s == 1).then(|| WinogradWeights::from_taps(&folded, cin, cout));
        Some(Self {
            cin,
            cout,
            kernel: k,
            stride: s,
            relu: m.act == Act::Relu,
            weight: folded.into_iter().map(|v| v as f32).collect(),
            bias: shift.into_iter().map(|v| v as f32).collect(),
            winograd,
        })
    }

    /// The folded weight, `[k, k, k, cin]` x `cout` row-major.
    pub fn weight(&self) -> &[f32] {
        &self.weight
    }

    /// The folded bias (BN shift), `[cout]`.
    pub fn bias(&self) -> &[f32] {
        &self.bias
    }

    /// Output dims for input dims (PyTorch: `(d + 2p - k) / s + 1`).
    pub fn out_dims(&self, dims: [usize; 3]) -> [usize; 3] {
        let p = self.kernel / 2;
        dims.map(|d| (d + 2 * p - self.kernel) / self.stride + 1)
    }

    /// Whether [`Self::forward`] takes the Winograd path for a volume of these dims.
    pub fn uses_winograd(&self, dims: [usize; 3]) -> bool {
        self.winograd.is_some() && WinogradWeights::tiles(dims)
    }

    /// `epilogue(conv(x))` into a new volume.
    pub fn forward(&self, x: &ClVolume, ep: Epilogue<'_>) -> ClVolume {
        assert_eq!(x.channels, self.cin, "FoldedConv3d: input channels");
        if let Some(wg) = &self.winograd
            && WinogradWeights::tiles(x.dims)
        {
            return wg.forward(x, &self.bias, ep);
        }
        let dims = self.out_dims(x.dims);
        let mut out = ClVolume::zeros(dims, self.cout);
        if let Some(r) = ep.residual {
            assert!(
                r.dims == dims && r.channels == self.cout,
                "FoldedConv3d: residual shape"
            );
        }
        // rows from the first to the last interior voxel (border rows in between are zeroed)
        let first = out.row_of(0, 0, 0);
        let last = out.row_of(dims[0] - 1, dims[1] - 1, dims[2] - 1) + 1;
        let c = self.cout;
        let start = out.row_offset(first);
        let padded = out.padded();
        let region = &mut out.data[start..start + (last - first) * c];
        let tile_rows = if self.stride == 1 {
            SHIFT_TILE_ROWS
        } else {
            (GATHER_TILE_VALUES / (self.kernel.pow(3) * self.cin)).clamp(16, SHIFT_TILE_ROWS)
        };
        region
            .par_chunks_mut(tile_rows * c)
            .enumerate()
            .for_each(|(t, dst)| {
                let r0 = first + t * tile_rows;
                let m = dst.len() / c;
                if self.stride == 1 {
                    self.tile_shift(x, r0, m, dst);
                } else {
                    self.tile_gather(x, padded, r0, m, dst);
                }
                self.tile_epilogue(dst, r0, padded, &ep);
            });
        out
    }

    /// `(a(x), b(x))` for two convolutions of the same input (a block's `conv1` and
    /// `downsample`), each with its own activation: when both take the Winograd path for `x`,
    /// one input transform feeds both ([`WinogradWeights::forward_shared`]).
    pub fn forward_pair(a: &Self, b: &Self, x: &ClVolume) -> (ClVolume, ClVolume) {
        if let (Some(wa), Some(wb)) = (&a.winograd, &b.winograd)
            && WinogradWeights::tiles(x.dims)
        {
            let shared = [(a, wa), (b, wb)].map(|(c, w)| SharedInput {
                weights: w,
                bias: &c.bias,
                ep: Epilogue::act(c.relu),
            });
            let mut outs = WinogradWeights::forward_shared(x, &shared);
            let ob = outs.pop().expect("two outputs");
            let oa = outs.pop().expect("two outputs");
            return (oa, ob);
        }
        (
            a.forward(x, Epilogue::act(a.relu)),
            b.forward(x, Epilogue::act(b.relu)),
        )
    }

    /// Stride 1: output row `r` = sum over taps of `x[r + off(tap)] W_tap`; for each `(kz, ky)`
    /// the `k` taps along x are `k` adjacent rows, i.e. one `k * cin` wide strided view.
    fn tile_shift(&self, x: &ClVolume, r0: usize, m: usize, dst: &mut [f32]) {
        let k = self.kernel;
        let p = k / 2;
        let [_, py, px] = x.padded();
        let kc = k * self.cin;
        let mut first = true;
        for a in 0..k {
            for b in 0..k {
                // row of tap (a, b, 0) for output row r0, relative to the padded volume
                let row = (r0 + x.margin + a * py * px + b * px)
                    .checked_sub(p * py * px + p * px + p)
                    .expect("ClVolume margin covers the stencil");
                let w = &self.weight[(a * k + b) * kc * self.cout..][..kc * self.cout];
                gemm_rowmajor(
                    m,
                    self.cout,
                    kc,
                    dst,
                    self.cout,
                    !first,
                    &x.data,
                    row * self.cin,
                    self.cin,
                    w,
                );
                first = false;
            }
        }
    }

    /// Strided: gathers the `k^3` taps of each interior output row into an im2col tile.
    fn tile_gather(
        &self,
        x: &ClVolume,
        out_padded: [usize; 3],
        r0: usize,
        m: usize,
        dst: &mut [f32],
    ) {
        let (k, s, cin) = (self.kernel, self.stride, self.cin);
        let p = k / 2;
        let taps = k * k * k;
        let [_, oy, ox] = out_padded;
        let [_, iy, ix] = x.padded();
        let mut col = vec![0.0f32; m * taps * cin];
        for (i, row) in col.chunks_mut(taps * cin).enumerate() {
            let r = r0 + i;
            let (z, rem) = (r / (oy * ox), r % (oy * ox));
            let (y, xx) = (rem / ox, rem % ox);
            if z == 0 || y == 0 || xx == 0 || z > out_padded[0] - 2 || y > oy - 2 || xx > ox - 2 {
                continue; // border row: zeroed by the epilogue
            }
            // padded input coordinate of tap a: s * (o - 1) + a + 1 - p
            let base = |o: usize| s * (o - 1) + 1 - p;
            let (bz, by, bx) = (base(z), base(y), base(xx));
            for a in 0..k {
                for b in 0..k {
                    for e in 0..k {
                        let ir = ((bz + a) * iy + by + b) * ix + bx + e;
                        let src = &x.data[x.row_offset(ir)..][..cin];
                        row[((a * k + b) * k + e) * cin..][..cin].copy_from_slice(src);
                    }
                }
            }
        }
        gemm_rowmajor(
            m,
            self.cout,
            taps * cin,
            dst,
            self.cout,
            false,
            &col,
            0,
            taps * cin,
            &self.weight,
        );
    }

    fn tile_epilogue(&self, dst: &mut [f32], r0: usize, padded: [usize; 3], ep: &Epilogue<'_>) {
        let c = self.cout;
        let res = ep
            .residual
            .map(|v| &v.data[v.row_offset(r0)..v.row_offset(r0) + dst.len()]);
        for (i, row) in dst.chunks_mut(c).enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                let mut y = *v + self.bias[j];
                if ep.relu {
                    y = y.max(0.0);
                }
                if let Some(res) = res {
                    y += res[i * c + j];
                }
                if ep.relu_after_residual {
                    y = y.max(0.0);
                }
                *v = y;
            }
        }
        ClVolume::zero_border_rows(dst, r0, padded, c);
    }
}
