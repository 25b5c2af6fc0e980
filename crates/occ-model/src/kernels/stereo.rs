//! The BEVStereo cost volume in one pass (official-spec.md §5.4): for every stereo-frustum point,
//! the bilinear weights of its sampling position are computed once and every channel of the
//! older frame is warped, compared with this frame (`sum_ch |curr - warped|`) and accumulated
//! while the 4 source pixels are in cache; then the invalid bias and `softmax(-cost)` over
//! depth. The stock path ([`crate::view::stereo::cost_volume`]) runs `grid_sample` once per
//! channel group over the whole grid and materialises every warped group.
//!
//! Same arithmetic: PyTorch's bilinear `grid_sample` with `align_corners=True` and zero padding
//! (`ix = (gx + 1) / 2 * (W - 1)`, corner weights `(ix_se - ix) * (iy_se - iy)` etc., corners
//! outside the image contribute nothing); the sum over all channels equals the official sum
//! over groups of per-group sums up to float rounding. The invalid test reads the warped value
//! of the last group's first channel (channel 28 of 32 officially) exactly as the stock path.

use burn::prelude::*;
use rayon::prelude::*;

use super::volume::channels_last;

/// The cost volume `softmax(-cost)` over depth.
///
/// # Shapes
/// - `curr`, `prev`: `[n, c, h, w]` (c a positive multiple of `group_size`)
/// - `grid`: `[n, d, h, w, 2]` normalised `(x, y)` sampling positions, row-major (the values of
///   [`crate::view::stereo::stereo_grid`])
/// - output: `[n, d, h, w]`
pub fn cost_volume(
    curr: Tensor<4>,
    prev: Tensor<4>,
    grid: &[f32],
    num_depth: usize,
    group_size: usize,
    invalid_bias: f64,
) -> Tensor<4> {
    let [n, c, h, w] = curr.dims();
    assert_eq!(prev.dims(), [n, c, h, w], "stereo kernel: prev shape");
    assert!(
        c.is_multiple_of(group_size) && c >= group_size,
        "stereo kernel: channels ({c}) must be a positive multiple of group_size ({group_size})"
    );
    let d = num_depth;
    assert_eq!(grid.len(), n * d * h * w * 2, "stereo kernel: grid size");
    let device = curr.device();
    let cur = channels_last(curr);
    let prv = channels_last(prev);
    let probe = (c / group_size - 1) * group_size;
    let bias = invalid_bias as f32;
    let plane = h * w;
    let mut cost = vec![0.0f32; n * d * plane];
    let arch = super::simd_arch();
    // one task per (camera, depth) plane
    cost.par_chunks_mut(plane)
        .enumerate()
        .for_each(|(nd, out)| {
            let cam = nd / d;
            arch.dispatch(CostPlane {
                out,
                grid: &grid[nd * plane * 2..][..plane * 2],
                cur: &cur[cam * plane * c..][..plane * c],
                prv: &prv[cam * plane * c..][..plane * c],
                hw: [h, w],
                c,
                probe,
                bias,
            });
        });
    // softmax(-cost) over depth, per pixel
    cost.par_chunks_mut(d * plane).for_each(|cam| {
        let mut col = vec![0.0f32; d];
        for p in 0..plane {
            let mut hi = f32::NEG_INFINITY;
            for (k, v) in col.iter_mut().enumerate() {
                *v = -cam[k * plane + p];
                hi = hi.max(*v);
            }
            let mut sum = 0.0f32;
            for v in &mut col {
                *v = (*v - hi).exp();
                sum += *v;
            }
            for (k, v) in col.iter().enumerate() {
                cam[k * plane + p] = v / sum;
            }
        }
    });
    Tensor::from_data(TensorData::new(cost, [n, d, h, w]), &device)
}

/// One (camera, depth) plane of the cost (a `pulp::WithSimd` op: the channel loops get the
/// dispatched SIMD width).
struct CostPlane<'a> {
    out: &'a mut [f32],
    grid: &'a [f32],
    cur: &'a [f32],
    prv: &'a [f32],
    hw: [usize; 2],
    c: usize,
    probe: usize,
    bias: f32,
}

/// Channels accumulated in separate lanes (so the sum vectorises without reassociation).
const LANES: usize = 8;

impl pulp::WithSimd for CostPlane<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let Self {
            out,
            grid,
            cur,
            prv,
            hw: [h, w],
            c,
            probe,
            bias,
        } = self;
        let zeros = vec![0.0f32; c];
        let (wf, hf) = ((w - 1) as f32, (h - 1) as f32);
        for (p, o) in out.iter_mut().enumerate() {
            let (gx, gy) = (grid[2 * p], grid[2 * p + 1]);
            let ix = (gx + 1.0) / 2.0 * wf;
            let iy = (gy + 1.0) / 2.0 * hf;
            let (x0, y0) = (ix.floor(), iy.floor());
            let (x1, y1) = (x0 + 1.0, y0 + 1.0);
            // PyTorch's corner weights: nw, ne, sw, se
            let wts = [
                (x1 - ix) * (y1 - iy),
                (ix - x0) * (y1 - iy),
                (x1 - ix) * (iy - y0),
                (ix - x0) * (iy - y0),
            ];
            let corner = |xx: f32, yy: f32| -> &[f32] {
                if xx >= 0.0 && yy >= 0.0 && xx <= wf && yy <= hf {
                    let q = yy as usize * w + xx as usize;
                    &prv[q * c..][..c]
                } else {
                    &zeros
                }
            };
            let src = [
                corner(x0, y0),
                corner(x1, y0),
                corner(x0, y1),
                corner(x1, y1),
            ];
            let here = &cur[p * c..][..c];
            let warp = |ch: usize| {
                wts[0] * src[0][ch]
                    + wts[1] * src[1][ch]
                    + wts[2] * src[2][ch]
                    + wts[3] * src[3][ch]
            };
            let mut acc = [0.0f32; LANES];
            let full = c / LANES * LANES;
            for c0 in (0..full).step_by(LANES) {
                for (k, a) in acc.iter_mut().enumerate() {
                    let ch = c0 + k;
                    *a += (here[ch] - warp(ch)).abs();
                }
            }
            let mut total: f32 = acc.iter().sum();
            for (ch, h) in here.iter().enumerate().skip(full) {
                total += (h - warp(ch)).abs();
            }
            if warp(probe) == 0.0 {
                total += bias;
            }
            *o = total;
        }
    }
}
