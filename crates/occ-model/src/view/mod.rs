//! View transformer `LSSViewTransformerBEVStereo`: DepthNet + frustum lift + BEVPool-v2 voxel
//! pooling into a `[b, 64, z, y, x]` volume, plus the camera geometry it needs.
//!
//! Spec: official-spec.md §5 (grid §5.1, frusta §5.2, DepthNet §5.3, cost volume §5.4, lift and
//! pooling §5.5), §1.7 (lifting the forecasts with the current geometry).

pub mod depth_net;
pub mod frustum;
pub mod geometry_f32;
pub mod stereo;
pub mod voxel_pool;

use burn::prelude::*;
use occ_core::VoxelGridSpec;

pub use depth_net::{DepthNet, DepthNetConfig, DepthNetOutput, MLP_INPUT_DIM};
pub use frustum::{DepthBins, Frustum, GeometryPrecision};
pub use voxel_pool::{PoolIndexHost, VoxelPoolIndex, voxel_pool};

/// Calibration of one camera image in one frame (row-major matrices, network-input pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraGeometry {
    /// Raw intrinsics `K` (pixels).
    pub intrins: [[f64; 3]; 3],
    /// Image-augmentation rotation/scale (`post_rot`, acts on `(u, v, d)`).
    pub post_rot: [[f64; 3]; 3],
    /// Image-augmentation translation (`post_tran`, pixels).
    pub post_tran: [f64; 3],
    /// `keyego_from_sensor` 4x4 (metres).
    pub sensor2keyego: [[f64; 4]; 4],
}

impl CameraGeometry {
    /// A camera looking along ego +x (camera z = ego x, camera x = ego -y, camera y = ego -z) at
    /// `position_m`, focal `f` px, principal point `c` px, no augmentation. For tests and demos.
    pub fn pinhole_forward(f: f64, c: [f64; 2], position_m: [f64; 3]) -> Self {
        Self {
            intrins: [[f, 0.0, c[0]], [0.0, f, c[1]], [0.0, 0.0, 1.0]],
            post_rot: IDENTITY3,
            post_tran: [0.0; 3],
            sensor2keyego: [
                [0.0, 0.0, 1.0, position_m[0]],
                [-1.0, 0.0, 0.0, position_m[1]],
                [0.0, -1.0, 0.0, position_m[2]],
                [0.0, 0.0, 0.0, 1.0],
            ],
        }
    }

    /// The same camera rotated about the ego z axis by `yaw_rad` (around the ego origin).
    pub fn yawed(mut self, yaw_rad: f64) -> Self {
        let (s, c) = yaw_rad.sin_cos();
        let m = self.sensor2keyego;
        let mut out = m;
        for col in 0..4 {
            out[0][col] = c * m[0][col] - s * m[1][col];
            out[1][col] = s * m[0][col] + c * m[1][col];
        }
        self.sensor2keyego = out;
        self
    }
}

/// 3x3 identity.
pub const IDENTITY3: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
/// 4x4 identity.
pub const IDENTITY4: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

/// The 27 camera values of the DepthNet MLP (official `get_mlp_input`): `fx, fy, cx, cy`,
/// `post_rot00, post_rot01, post_tran0, post_rot10, post_rot11, post_tran1`,
/// `bda00, bda01, bda10, bda11, bda22`, rows 0..3 of `sensor2keyego` of `key` (the key frame).
pub fn mlp_input(
    cam: &CameraGeometry,
    key: &CameraGeometry,
    bda: &[[f64; 3]; 3],
) -> [f32; MLP_INPUT_DIM] {
    let k = &cam.intrins;
    let pr = &cam.post_rot;
    let pt = &cam.post_tran;
    let mut v = vec![
        k[0][0], k[1][1], k[0][2], k[1][2], pr[0][0], pr[0][1], pt[0], pr[1][0], pr[1][1], pt[1],
        bda[0][0], bda[0][1], bda[1][0], bda[1][1], bda[2][2],
    ];
    for row in key.sensor2keyego.iter().take(3) {
        v.extend_from_slice(row);
    }
    std::array::from_fn(|i| v[i] as f32)
}

/// Configuration of [`ViewTransformer`].
#[derive(Config, Debug)]
pub struct ViewTransformerConfig {
    /// The DepthNet.
    pub depth_net: DepthNetConfig,
    /// Network input `[h, w]` (official 256x704).
    pub image_size: [usize; 2],
    /// Feature stride of the lifted map (official 16).
    #[config(default = 16)]
    pub downsample: usize,
    /// Feature stride of the stereo map (official 4).
    #[config(default = 4)]
    pub stereo_downsample: usize,
    /// Depth bins `[start, stop, step]` in metres (official `[1.0, 45.0, 0.5]`).
    #[config(default = "[1.0, 45.0, 0.5]")]
    pub depth_bins_m: [f64; 3],
    /// Lower grid corner `(x, y, z)` (metres).
    #[config(default = "[-40.0, -40.0, -1.0]")]
    pub grid_lower_m: [f64; 3],
    /// Voxel edge (metres).
    #[config(default = 0.4)]
    pub voxel_size_m: f64,
    /// Grid size `[x, y, z]`.
    #[config(default = "[200, 200, 16]")]
    pub grid_dims: [usize; 3],
    /// Channels per cost-volume group.
    #[config(default = 4)]
    pub stereo_group_size: usize,
    /// Cost added where the warped feature is exactly zero.
    #[config(default = 5.0)]
    pub stereo_invalid_bias: f64,
    /// Arithmetic of the host geometry: the official float32 (default) or f64.
    #[config(default = "GeometryPrecision::F32")]
    pub geometry: GeometryPrecision,
}

impl ViewTransformerConfig {
    /// The voxel grid.
    pub fn grid(&self) -> VoxelGridSpec {
        VoxelGridSpec {
            lower_m: self.grid_lower_m,
            voxel_size_m: self.voxel_size_m,
            dims: self.grid_dims,
        }
    }
    /// The depth bins.
    pub fn depth_bins(&self) -> DepthBins {
        let [start_m, stop_m, step_m] = self.depth_bins_m;
        DepthBins {
            start_m,
            stop_m,
            step_m,
        }
    }
    /// Lifted-feature map size `[h, w]`.
    pub fn feature_size(&self) -> [usize; 2] {
        [
            self.image_size[0] / self.downsample,
            self.image_size[1] / self.downsample,
        ]
    }
    /// Stereo map size `[h, w]`.
    pub fn stereo_size(&self) -> [usize; 2] {
        [
            self.image_size[0] / self.stereo_downsample,
            self.image_size[1] / self.stereo_downsample,
        ]
    }
    /// Builds the view transformer.
    pub fn init(&self, device: &Device) -> ViewTransformer {
        assert!(
            self.depth_bins().len() == self.depth_net.depth_channels,
            "ViewTransformerConfig: {} depth bins but depth_net.depth_channels = {}",
            self.depth_bins().len(),
            self.depth_net.depth_channels
        );
        assert!(
            self.image_size[0].is_multiple_of(self.downsample)
                && self.image_size[1].is_multiple_of(self.downsample),
            "ViewTransformerConfig: image_size {:?} must be divisible by downsample {}",
            self.image_size,
            self.downsample
        );
        ViewTransformer {
            depth_net: self.depth_net.init(device),
            config: self.clone(),
        }
    }
}

/// The view transformer (`img_view_transformer`).
#[derive(Module, Debug)]
pub struct ViewTransformer {
    /// The DepthNet (`img_view_transformer.depth_net`).
    pub depth_net: DepthNet,
    /// Geometry settings (not parameters).
    #[module(skip)]
    pub config: ViewTransformerConfig,
}

impl ViewTransformer {
    /// Frustum of the lifted map.
    pub fn frustum(&self) -> Frustum {
        Frustum::new(
            self.config.image_size,
            self.config.feature_size(),
            self.config.depth_bins(),
            self.config.geometry,
        )
    }

    /// Frustum of the stereo map.
    pub fn stereo_frustum(&self) -> Frustum {
        Frustum::new(
            self.config.image_size,
            self.config.stereo_size(),
            self.config.depth_bins(),
            self.config.geometry,
        )
    }

    /// Pooling index for a batch of rigs: `rigs[b][n]` cameras with `bdas[b]`.
    pub fn pool_index(&self, rigs: &[&[CameraGeometry]], bdas: &[[[f64; 3]; 3]]) -> PoolIndexHost {
        assert_eq!(rigs.len(), bdas.len(), "pool_index: one bda per sample");
        let frustum = self.frustum();
        let grid = self.config.grid();
        let num_cams = rigs.first().map_or(0, |r| r.len());
        let mut voxels = Vec::with_capacity(rigs.len() * num_cams * frustum.num_points());
        for (rig, bda) in rigs.iter().zip(bdas) {
            assert_eq!(
                rig.len(),
                num_cams,
                "pool_index: every sample needs the same camera count"
            );
            for cam in rig.iter() {
                voxels.extend(frustum.voxels(cam, bda, &grid));
            }
        }
        PoolIndexHost::from_voxels(&voxels, rigs.len(), num_cams, frustum.dims(), grid.dims)
    }

    /// Stereo cost volume `[n, d, hs, ws]` of `curr` against `prev` (both `[n, c, hs, ws]`).
    pub fn cost_volume(
        &self,
        curr: Tensor<4>,
        prev: Tensor<4>,
        cams: &[CameraGeometry],
        curr2adj: &[[[f64; 4]; 4]],
    ) -> Tensor<4> {
        let frustum = self.stereo_frustum();
        let grid = stereo::stereo_grid(
            &frustum,
            cams,
            curr2adj,
            self.config.image_size,
            &curr.device(),
        );
        let grid = crate::common::in_dtype_of(grid, &curr);
        stereo::cost_volume(
            curr,
            prev,
            grid,
            self.config.depth_net.depth_channels,
            self.config.stereo_group_size,
            self.config.stereo_invalid_bias,
        )
    }

    /// Depth and context of neck features.
    ///
    /// # Shapes
    /// - `x`: `[n, c, h, w]`, `mlp_input`: `[n, 27]`, `cost_volume`: `[n, d, hs, ws]`
    pub fn depth(
        &self,
        x: Tensor<4>,
        mlp_input: Tensor<2>,
        cost_volume: Option<Tensor<4>>,
    ) -> DepthNetOutput {
        self.depth_with(&crate::ops::Stock, x, mlp_input, cost_volume)
    }

    /// [`Self::depth`] on `ops` ([`crate::ops`]).
    pub fn depth_with(
        &self,
        ops: &impl crate::ops::Ops,
        x: Tensor<4>,
        mlp_input: Tensor<2>,
        cost_volume: Option<Tensor<4>>,
    ) -> DepthNetOutput {
        let mlp_input = crate::common::in_dtype_of(mlp_input, &x);
        let cost_volume = cost_volume.map(|cv| crate::common::in_dtype_of(cv, &x));
        self.depth_net.forward_with(ops, x, mlp_input, cost_volume)
    }

    /// Splats `depth x context` into `[out_batch, c, z, y, x]`.
    pub fn pool(
        &self,
        out: &DepthNetOutput,
        index: &VoxelPoolIndex,
        out_batch: usize,
    ) -> Tensor<5> {
        voxel_pool(out.depth.clone(), out.context.clone(), index, out_batch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mlp_input_layout() {
        let cam = CameraGeometry::pinhole_forward(100.0, [32.0, 16.0], [1.0, 2.0, 3.0]);
        let v = mlp_input(&cam, &cam, &IDENTITY3);
        assert_eq!(&v[0..4], &[100.0, 100.0, 32.0, 16.0]);
        assert_eq!(&v[4..10], &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);
        assert_eq!(&v[10..15], &[1.0, 0.0, 0.0, 1.0, 1.0]);
        assert_eq!(&v[15..19], &[0.0, 0.0, 1.0, 1.0]);
        assert_eq!(v[26], 3.0);
    }
}
