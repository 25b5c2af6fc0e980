//! Voxel pooling with precomputed indices (BEVPool-v2 semantics): per camera rig, every frustum
//! point's voxel is computed once on the host (`ranks_depth`, `ranks_feat`, `ranks_bev`, sorted by
//! `ranks_bev`) and reused; pooling is then one gather of depth probabilities and context rows and
//! one scatter-add (`select_assign(.., Add)`) into the flattened grid.
//!
//! Spec: official-spec.md §5.5 (trunc-toward-zero voxel index via
//! [`occ_core::VoxelGridSpec::index_trunc`], `rank_bev = b*Z*Y*X + iz*Y*X + iy*X + ix`, output
//! `[b, c, z, y, x]`), §1.7 (batch comes from the geometry: the official-compat quirk).

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;
use glam::DVec3;
use occ_core::VoxelGridSpec;

/// Host-side pooling index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PoolIndexHost {
    /// Index into the flattened depth `[b, n, d, h, w]`.
    pub ranks_depth: Vec<i64>,
    /// Index into the flattened context rows `[b, n, h, w]`.
    pub ranks_feat: Vec<i64>,
    /// Linear voxel index `b*Z*Y*X + iz*Y*X + iy*X + ix`.
    pub ranks_bev: Vec<i64>,
    /// Geometry batch size (samples covered by the index).
    pub batch: usize,
    /// Grid `[x, y, z]` sizes.
    pub grid_dims: [usize; 3],
}

impl PoolIndexHost {
    /// Builds the index from lifted points in `[b][n][d][h][w]` order (f64 voxel index).
    pub fn from_points(
        points: &[DVec3],
        batch: usize,
        num_cams: usize,
        frustum_dims: [usize; 3],
        grid: &VoxelGridSpec,
    ) -> Self {
        let voxels: Vec<_> = points.iter().map(|p| grid.index_trunc(*p)).collect();
        Self::from_voxels(&voxels, batch, num_cams, frustum_dims, grid.dims)
    }

    /// Builds the index from the voxel of every frustum point (`None`: outside the grid), in
    /// `[b][n][d][h][w]` order.
    pub fn from_voxels(
        voxels: &[Option<[usize; 3]>],
        batch: usize,
        num_cams: usize,
        frustum_dims: [usize; 3],
        grid_dims: [usize; 3],
    ) -> Self {
        let [nd, nh, nw] = frustum_dims;
        assert_eq!(
            voxels.len(),
            batch * num_cams * nd * nh * nw,
            "PoolIndexHost: points must be [b][n][d][h][w]"
        );
        let [gx, gy, gz] = grid_dims;
        let mut entries: Vec<(i64, i64, i64)> = Vec::new();
        for (i, v) in voxels.iter().enumerate() {
            let Some([ix, iy, iz]) = *v else {
                continue;
            };
            let w = i % nw;
            let h = (i / nw) % nh;
            let bn = i / (nw * nh * nd); // b * num_cams + n
            let b = bn / num_cams;
            let feat = (bn * nh + h) * nw + w;
            let bev = ((b * gz + iz) * gy + iy) * gx + ix;
            entries.push((bev as i64, i as i64, feat as i64));
        }
        entries.sort_by_key(|e| e.0); // stable: ties keep frustum order
        Self {
            ranks_bev: entries.iter().map(|e| e.0).collect(),
            ranks_depth: entries.iter().map(|e| e.1).collect(),
            ranks_feat: entries.iter().map(|e| e.2).collect(),
            batch,
            grid_dims,
        }
    }

    /// Number of kept points.
    pub fn num_points(&self) -> usize {
        self.ranks_bev.len()
    }

    /// The same geometry repeated `times` along the batch: copy `k` covers depth/context batch
    /// block `k` (each of `self.batch` samples) and output block `k`.
    pub fn repeat_batches(&self, times: usize, num_cams: usize, frustum_dims: [usize; 3]) -> Self {
        let [nd, nh, nw] = frustum_dims;
        let depth_stride = (self.batch * num_cams * nd * nh * nw) as i64;
        let feat_stride = (self.batch * num_cams * nh * nw) as i64;
        let [gx, gy, gz] = self.grid_dims;
        let bev_stride = (self.batch * gx * gy * gz) as i64;
        let rep = |v: &Vec<i64>, s: i64| -> Vec<i64> {
            (0..times as i64)
                .flat_map(|k| v.iter().map(move |x| x + k * s))
                .collect()
        };
        Self {
            ranks_depth: rep(&self.ranks_depth, depth_stride),
            ranks_feat: rep(&self.ranks_feat, feat_stride),
            ranks_bev: rep(&self.ranks_bev, bev_stride),
            batch: self.batch * times,
            grid_dims: self.grid_dims,
        }
    }

    /// Uploads the index.
    pub fn to_device(&self, device: &Device) -> VoxelPoolIndex {
        let t = |v: &Vec<i64>| {
            Tensor::<1, Int>::from_data(TensorData::new(v.clone(), [v.len()]), device)
        };
        VoxelPoolIndex {
            ranks_depth: t(&self.ranks_depth),
            ranks_feat: t(&self.ranks_feat),
            ranks_bev: t(&self.ranks_bev),
            num_points: self.num_points(),
            batch: self.batch,
            grid_dims: self.grid_dims,
        }
    }
}

/// Device-side pooling index (see [`PoolIndexHost`]).
#[derive(Debug, Clone)]
pub struct VoxelPoolIndex {
    /// Depth gather index.
    pub ranks_depth: Tensor<1, Int>,
    /// Context-row gather index.
    pub ranks_feat: Tensor<1, Int>,
    /// Voxel scatter index.
    pub ranks_bev: Tensor<1, Int>,
    /// Number of kept points.
    pub num_points: usize,
    /// Geometry batch size.
    pub batch: usize,
    /// Grid `[x, y, z]`.
    pub grid_dims: [usize; 3],
}

/// Splats `depth x context` into voxels.
///
/// # Shapes
/// - `depth`: `[b' * n, d, h, w]` (probabilities), `context`: `[b' * n, c, h, w]`
/// - output: `[out_batch, c, z, y, x]`; batches not covered by `index` stay zero
pub fn voxel_pool(
    depth: Tensor<4>,
    context: Tensor<4>,
    index: &VoxelPoolIndex,
    out_batch: usize,
) -> Tensor<5> {
    let [bn, nd, nh, nw] = depth.dims();
    let [_, c, _, _] = context.dims();
    let [gx, gy, gz] = index.grid_dims;
    let device = depth.device();
    let num_voxels = out_batch * gz * gy * gx;
    let grid = crate::common::in_dtype_of(Tensor::<2>::zeros([num_voxels, c], &device), &context);
    if index.num_points == 0 {
        return grid
            .reshape([out_batch, gz, gy, gx, c])
            .permute([0, 4, 1, 2, 3]);
    }
    let depth_flat = depth.reshape([bn * nd * nh * nw]);
    let rows = context.permute([0, 2, 3, 1]).reshape([bn * nh * nw, c]); // [b'n*h*w, c]
    let d = depth_flat.select(0, index.ranks_depth.clone()); // [p]
    let f = rows.select(0, index.ranks_feat.clone()); // [p, c]
    let values = f * d.unsqueeze_dim::<2>(1);
    let grid = grid.select_assign(0, index.ranks_bev.clone(), values, IndexingUpdateOp::Add);
    grid.reshape([out_batch, gz, gy, gx, c])
        .permute([0, 4, 1, 2, 3]) // [b, c, z, y, x]
}

/// Reference implementation: a host loop over every frustum point (no index), for tests.
///
/// `points` in `[b][n][d][h][w]` order for the `geometry_batch` samples; `depth` is
/// `[b*n, d, h, w]`, `context` `[b*n, c, h, w]` as flat row-major slices. Returns `[b, c, z, y, x]`
/// row-major.
#[allow(clippy::too_many_arguments)]
pub fn voxel_pool_naive(
    points: &[DVec3],
    depth: &[f32],
    context: &[f32],
    num_cams: usize,
    frustum_dims: [usize; 3],
    channels: usize,
    grid: &VoxelGridSpec,
    out_batch: usize,
) -> Vec<f32> {
    let [nd, nh, nw] = frustum_dims;
    let [gx, gy, gz] = grid.dims;
    let mut out = vec![0.0f32; out_batch * channels * gz * gy * gx];
    for (i, p) in points.iter().enumerate() {
        let Some([ix, iy, iz]) = grid.index_trunc(*p) else {
            continue;
        };
        let w = i % nw;
        let h = (i / nw) % nh;
        let bn = i / (nw * nh * nd);
        let b = bn / num_cams;
        for ch in 0..channels {
            let ctx = context[((bn * channels + ch) * nh + h) * nw + w];
            let o = (((b * channels + ch) * gz + iz) * gy + iy) * gx + ix;
            out[o] += depth[i] * ctx;
        }
    }
    out
}

/// `n` deterministic pseudo-random points in the box `lower + [0, extent)` (tests).
#[cfg(test)]
pub(crate) fn scattered_points(n: usize, lower: [f64; 3], extent: [f64; 3]) -> Vec<DVec3> {
    (0..n)
        .map(|i| {
            let f = |k: u64| (((i as u64 * 2654435761 + k * 40503) % 1000) as f64) / 1000.0;
            DVec3::new(
                lower[0] + extent[0] * f(1),
                lower[1] + extent[1] * f(2),
                lower[2] + extent[2] * f(3),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    /// 4x3x2 grid at 1 m from (0, 0, 0).
    fn grid() -> VoxelGridSpec {
        VoxelGridSpec {
            lower_m: [0.0, 0.0, 0.0],
            voxel_size_m: 1.0,
            dims: [4, 3, 2],
        }
    }

    #[test]
    fn hand_made_points_land_in_hand_computed_voxels() {
        // frustum [d=1, h=1, w=5], one camera, one sample
        let pts = vec![
            DVec3::new(0.5, 0.5, 0.5),  // voxel (0,0,0) -> rank 0
            DVec3::new(3.9, 2.1, 1.2),  // (3,2,1) -> 1*12 + 2*4 + 3 = 23
            DVec3::new(-0.3, 1.5, 0.2), // ratio -0.3 truncates to 0: kept in (0,1,0) -> 4
            DVec3::new(-1.2, 0.5, 0.5), // ratio -1.2 -> -1: dropped
            DVec3::new(1.0, 0.0, 2.0),  // z = 2 is out of range: dropped
        ];
        let idx = PoolIndexHost::from_points(&pts, 1, 1, [1, 1, 5], &grid());
        assert_eq!(idx.ranks_bev, vec![0, 4, 23]);
        assert_eq!(idx.ranks_depth, vec![0, 2, 1]);
        assert_eq!(idx.ranks_feat, vec![0, 2, 1]);
        // pooled values: depth prob x context
        let d = Device::flex();
        let depth = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 0.5, 2.0, 1.0, 1.0], [1, 1, 1, 5]),
            &d,
        );
        let ctx = Tensor::<4>::from_data(
            TensorData::new(vec![1.0f32, 2.0, 3.0, 4.0, 5.0], [1, 1, 1, 5]),
            &d,
        );
        let out = voxel_pool(depth, ctx, &idx.to_device(&d), 1);
        assert_eq!(out.dims(), [1, 1, 2, 3, 4]);
        let v: Vec<f32> = out.into_data().try_into_vec().expect("f32");
        let mut expected = vec![0.0f32; 24];
        expected[0] = 1.0; // 1.0 * 1.0
        expected[4] = 6.0; // 2.0 * 3.0 (the truncation edge case)
        expected[23] = 1.0; // 0.5 * 2.0
        assert_eq!(v, expected);
    }

    #[test]
    fn duplicate_points_accumulate() {
        let pts = vec![DVec3::new(1.5, 1.5, 0.5); 3];
        let idx = PoolIndexHost::from_points(&pts, 1, 1, [3, 1, 1], &grid());
        let d = Device::flex();
        let depth =
            Tensor::<4>::from_data(TensorData::new(vec![0.2f32, 0.3, 0.5], [1, 3, 1, 1]), &d);
        let ctx = Tensor::<4>::from_data(TensorData::new(vec![2.0f32], [1, 1, 1, 1]), &d);
        let v: Vec<f32> = voxel_pool(depth, ctx, &idx.to_device(&d), 1)
            .into_data()
            .try_into_vec()
            .expect("f32");
        assert!((v[4 + 1] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn indexed_pooling_equals_naive_scatter_add() {
        let g = VoxelGridSpec {
            lower_m: [-2.0, -2.0, -1.0],
            voxel_size_m: 0.5,
            dims: [8, 8, 4],
        };
        let (b, n, fd, c) = (2usize, 2usize, [3usize, 2, 4], 3usize);
        let np = b * n * fd[0] * fd[1] * fd[2];
        // deterministic pseudo-random points in and around the grid
        let pts = scattered_points(np, [-2.3, -2.3, -1.2], [4.6, 4.6, 2.4]);
        let d = Device::flex();
        let depth = Tensor::<4>::random([b * n, fd[0], fd[1], fd[2]], Distribution::Default, &d);
        let ctx = Tensor::<4>::random([b * n, c, fd[1], fd[2]], Distribution::Default, &d);
        let idx = PoolIndexHost::from_points(&pts, b, n, fd, &g);
        let fast: Vec<f32> = voxel_pool(depth.clone(), ctx.clone(), &idx.to_device(&d), b)
            .into_data()
            .try_into_vec()
            .expect("f32");
        let dv: Vec<f32> = depth.into_data().try_into_vec().expect("f32");
        let cv: Vec<f32> = ctx.into_data().try_into_vec().expect("f32");
        let slow = voxel_pool_naive(&pts, &dv, &cv, n, fd, c, &g, b);
        assert_eq!(fast.len(), slow.len());
        for (a, s) in fast.iter().zip(&slow) {
            assert!((a - s).abs() < 1e-5, "{a} vs {s}");
        }
        assert!(slow.iter().any(|v| *v != 0.0));
    }

    #[test]
    fn repeated_index_fills_every_batch_block() {
        let pts = vec![DVec3::new(0.5, 0.5, 0.5)];
        let idx = PoolIndexHost::from_points(&pts, 1, 1, [1, 1, 1], &grid()).repeat_batches(
            3,
            1,
            [1, 1, 1],
        );
        assert_eq!(idx.ranks_bev, vec![0, 24, 48]);
        assert_eq!(idx.ranks_depth, vec![0, 1, 2]);
        assert_eq!(idx.batch, 3);
    }
}
