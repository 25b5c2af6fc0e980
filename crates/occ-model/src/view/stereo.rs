//! BEVStereo cost volume: warp the older frame's stride-4 features into this frame for every
//! stereo-frustum depth hypothesis (`gen_grid`, bilinear `grid_sample`, align_corners=True, zero
//! padding), accumulate `sum_ch |curr - warped|` over channel groups, add 5.0 where the last
//! group's first warped channel is exactly 0, softmax(-cost) over depth.
//!
//! Spec: official-spec.md §5.4. The grid is geometry (no gradient) and is computed on the host,
//! in the frustum's precision: by default the official float32 arithmetic
//! ([`super::geometry_f32`]). The compiled CPU engine runs the cost volume fused instead
//! ([`crate::kernels::stereo`]).

use burn::prelude::*;
use burn::tensor::activation::softmax;
use burn::tensor::ops::{GridSampleOptions, GridSamplePaddingMode, InterpolateMode};
use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;

use super::CameraGeometry;
use super::frustum::{Frustum, GeometryPrecision, mat3};
use super::geometry_f32 as g32;

/// Below this camera depth (m) a warped point is invalid (grid set to `(-2, -2)`).
const MIN_WARP_DEPTH_M: f64 = 1e-3;

/// Sampling grid of each camera: stereo-frustum points of this frame, moved by `curr2adj`
/// (this camera -> the same camera at the older frame) and projected into the older image.
///
/// # Shapes
/// - output: `[cams.len(), d * h, w, 2]`, normalised `(x, y)` in `[-1, 1]` over `image_hw`
pub fn stereo_grid(
    frustum: &Frustum,
    cams: &[CameraGeometry],
    curr2adj: &[[[f64; 4]; 4]],
    image_hw: [usize; 2],
    device: &Device,
) -> Tensor<4> {
    let [nd, nh, nw] = frustum.dims();
    let data = stereo_grid_values(frustum, cams, curr2adj, image_hw);
    Tensor::from_data(TensorData::new(data, [cams.len(), nd * nh, nw, 2]), device)
}

/// The values of [`stereo_grid`] on the host, row-major; cameras in parallel.
pub fn stereo_grid_values(
    frustum: &Frustum,
    cams: &[CameraGeometry],
    curr2adj: &[[[f64; 4]; 4]],
    image_hw: [usize; 2],
) -> Vec<f32> {
    assert_eq!(
        cams.len(),
        curr2adj.len(),
        "stereo_grid: one curr2adj per camera"
    );
    match frustum.precision {
        GeometryPrecision::F32 => stereo_grid_f32(frustum, cams, curr2adj, image_hw),
        GeometryPrecision::F64 => stereo_grid_f64(frustum, cams, curr2adj, image_hw),
    }
}

/// The official float32 `gen_grid`.
fn stereo_grid_f32(
    frustum: &Frustum,
    cams: &[CameraGeometry],
    curr2adj: &[[[f64; 4]; 4]],
    image_hw: [usize; 2],
) -> Vec<f32> {
    // `wi - 1.0` and `hi - 1.0` are Python floats, cast to float32 by the division.
    let (hi, wi) = (
        (image_hw[0] as f64 - 1.0) as f32,
        (image_hw[1] as f64 - 1.0) as f32,
    );
    let min_depth = MIN_WARP_DEPTH_M as f32;
    grid_per_camera(frustum, cams, curr2adj, |cam, k2s| {
        let post_rot = g32::mat3_f32(&cam.post_rot);
        let post_tran = cam.post_tran.map(|v| v as f32);
        let k = g32::mat3_f32(&cam.intrins);
        let un = g32::Unproject::new(
            &post_rot,
            post_tran,
            &g32::rotation_f32(k2s),
            &k,
            g32::translation_f32(k2s),
        );
        move |u, v, d| {
            let p = un.apply(u as f32, v as f32, d as f32);
            if p[2] < min_depth {
                return [-2.0, -2.0];
            }
            let q = g32::matvec(&k, p);
            let (x, y) = (q[0] / q[2], q[1] / q[2]);
            let x2 = post_rot[0][0] * x + post_rot[0][1] * y + post_tran[0];
            let y2 = post_rot[1][0] * x + post_rot[1][1] * y + post_tran[1];
            [x2 / wi * 2.0 - 1.0, y2 / hi * 2.0 - 1.0]
        }
    })
}

/// `gen_grid` in f64 (cast to float32 at the end).
fn stereo_grid_f64(
    frustum: &Frustum,
    cams: &[CameraGeometry],
    curr2adj: &[[[f64; 4]; 4]],
    image_hw: [usize; 2],
) -> Vec<f32> {
    let (hi, wi) = (image_hw[0] as f64, image_hw[1] as f64);
    grid_per_camera(frustum, cams, curr2adj, |cam, k2s| {
        let post_rot = mat3(&cam.post_rot);
        let inv_post = post_rot.inverse();
        let post_t = DVec3::from_array(cam.post_tran);
        let k = mat3(&cam.intrins);
        let rot = mat3(&[
            [k2s[0][0], k2s[0][1], k2s[0][2]],
            [k2s[1][0], k2s[1][1], k2s[1][2]],
            [k2s[2][0], k2s[2][1], k2s[2][2]],
        ]);
        let trans = DVec3::new(k2s[0][3], k2s[1][3], k2s[2][3]);
        let combine: DMat3 = rot * k.inverse();
        move |u, v, d| {
            let p = inv_post * (DVec3::new(u, v, d) - post_t);
            let p = DVec3::new(p.x * p.z, p.y * p.z, p.z);
            let p = combine * p + trans;
            if p.z < MIN_WARP_DEPTH_M {
                return [-2.0, -2.0];
            }
            let q = k * p;
            let uv = DVec2::new(q.x / q.z, q.y / q.z);
            let uv = DVec2::new(
                post_rot.x_axis.x * uv.x + post_rot.y_axis.x * uv.y + post_t.x,
                post_rot.x_axis.y * uv.x + post_rot.y_axis.y * uv.y + post_t.y,
            );
            let gx = uv.x / (wi - 1.0) * 2.0 - 1.0;
            let gy = uv.y / (hi - 1.0) * 2.0 - 1.0;
            [gx as f32, gy as f32]
        }
    })
}

/// The sampling positions of every frustum point, `[cam][d][h][w][x, y]`, cameras in parallel:
/// `warp_of` builds one camera's map from a frustum point `(u, v, d)` to its position in the
/// older image (`(-2, -2)` where the point is behind it), in either precision.
fn grid_per_camera<W>(
    frustum: &Frustum,
    cams: &[CameraGeometry],
    curr2adj: &[[[f64; 4]; 4]],
    warp_of: impl Fn(&CameraGeometry, &[[f64; 4]; 4]) -> W + Sync,
) -> Vec<f32>
where
    W: Fn(f64, f64, f64) -> [f32; 2],
{
    let per_cam: Vec<Vec<f32>> = cams
        .par_iter()
        .zip(curr2adj)
        .map(|(cam, k2s)| {
            let warp = warp_of(cam, k2s);
            let mut data = Vec::with_capacity(frustum.num_points() * 2);
            for &d in &frustum.depths {
                for &v in &frustum.vs {
                    for &u in &frustum.us {
                        data.extend_from_slice(&warp(u, v, d));
                    }
                }
            }
            data
        })
        .collect();
    per_cam.concat()
}

/// The cost volume.
///
/// # Shapes
/// - `curr`, `prev`: `[n, c, h, w]` stride-4 features (c divisible by `group_size`)
/// - `grid`: `[n, d * h, w, 2]` from [`stereo_grid`]
/// - output: `[n, d, h, w]`, a softmax over `d`
pub fn cost_volume(
    curr: Tensor<4>,
    prev: Tensor<4>,
    grid: Tensor<4>,
    num_depth: usize,
    group_size: usize,
    invalid_bias: f64,
) -> Tensor<4> {
    let [n, c, h, w] = curr.dims();
    assert!(
        c.is_multiple_of(group_size) && c >= group_size,
        "cost_volume: channels ({c}) must be a positive multiple of group_size ({group_size})"
    );
    let opts = || {
        GridSampleOptions::new(InterpolateMode::Bilinear)
            .with_padding_mode(GridSamplePaddingMode::Zeros)
            .with_align_corners(true)
    };
    let mut cost = crate::common::in_dtype_of(
        Tensor::<4>::zeros([n, num_depth, h, w], &curr.device()),
        &curr,
    );
    let mut last_first_channel = None;
    for g in 0..c / group_size {
        let p = prev.clone().narrow(1, g * group_size, group_size);
        let warped = p.grid_sample_2d(grid.clone(), opts()); // [n, g, d*h, w]
        let warped = warped.reshape([n, group_size, num_depth, h, w]);
        let cur = curr
            .clone()
            .narrow(1, g * group_size, group_size)
            .unsqueeze_dim::<5>(2);
        let diff = (cur - warped.clone())
            .abs()
            .sum_dim(1)
            .reshape([n, num_depth, h, w]);
        cost = cost + diff;
        last_first_channel = Some(warped.narrow(1, 0, 1).reshape([n, num_depth, h, w]));
    }
    if let Some(first) = last_first_channel {
        let invalid = first.equal_elem(0.0);
        let bias = crate::common::in_dtype_of(
            Tensor::<4>::zeros([n, num_depth, h, w], &cost.device()),
            &cost,
        )
        .mask_fill(invalid, invalid_bias);
        cost = cost + bias;
    }
    softmax(cost.neg(), 1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::view::frustum::DepthBins;

    #[test]
    fn both_precisions_give_the_same_grid() {
        // a moved camera (rotation about z and a translation) at the official input size
        let cam = CameraGeometry::pinhole_forward(560.0, [351.5, 127.5], [0.0, 0.0, 1.5]);
        let (c, s) = (0.05f64.cos(), 0.05f64.sin());
        let k2s = [
            [c, -s, 0.0, 0.4],
            [s, c, 0.0, -0.1],
            [0.0, 0.0, 1.0, 0.05],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let bins = DepthBins {
            start_m: 1.0,
            stop_m: 45.0,
            step_m: 0.5,
        };
        let grid = |p| {
            let f = Frustum::new([256, 704], [64, 176], bins, p);
            stereo_grid_values(&f, &[cam, cam], &[k2s, k2s], [256, 704])
        };
        let (a, b) = (grid(GeometryPrecision::F32), grid(GeometryPrecision::F64));
        assert_eq!(a.len(), 2 * 88 * 64 * 176 * 2);
        let invalid = a.iter().filter(|v| **v == -2.0).count();
        assert_eq!(invalid, b.iter().filter(|v| **v == -2.0).count());
        let diff = a
            .iter()
            .zip(&b)
            .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(diff < 1e-4, "f32 and f64 grids differ by {diff}");
    }

    #[test]
    fn identity_warp_samples_the_same_pixel() {
        let d = Device::flex();
        let cam = CameraGeometry::pinhole_forward(20.0, [7.5, 3.5], [0.0, 0.0, 0.0]);
        let f = Frustum::new(
            [8, 16],
            [4, 8],
            DepthBins {
                start_m: 1.0,
                stop_m: 3.0,
                step_m: 1.0,
            },
            GeometryPrecision::F32,
        );
        let id = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let grid = stereo_grid(&f, &[cam], &[id], [8, 16], &d);
        assert_eq!(grid.dims(), [1, 2 * 4, 8, 2]);
        let g: Vec<f32> = grid.into_data().try_into_vec().expect("f32");
        // point (d=0, h=0, w=0) is pixel (0, 0) -> (-1, -1); (w=7) is pixel 15 -> x = 1
        assert!((g[0] + 1.0).abs() < 1e-5 && (g[1] + 1.0).abs() < 1e-5);
        assert!((g[14] - 1.0).abs() < 1e-5);
        // identical frames and an identity warp: zero cost at every depth -> uniform softmax
        let feat = Tensor::<4>::random(
            [1, 8, 4, 8],
            burn::tensor::Distribution::Uniform(0.5, 1.0),
            &d,
        );
        let grid = stereo_grid(&f, &[cam], &[id], [8, 16], &d);
        let cv = cost_volume(feat.clone(), feat, grid, 2, 4, 5.0);
        assert_eq!(cv.dims(), [1, 2, 4, 8]);
        let v: Vec<f32> = cv.into_data().try_into_vec().expect("f32");
        assert!(v.iter().all(|x| (x - 0.5).abs() < 1e-4), "{v:?}");
    }
}
