//! Camera frusta (BEVDet convention: pixel coordinates from `linspace(0, W_in - 1, W_feat)`, not
//! patch centres) and the lift of frustum points into the key-ego frame (`get_lidar_coor`).
//!
//! Spec: official-spec.md §5.2 (frusta), §5.5 (lift). Host-side, in the official float32
//! arithmetic by default ([`GeometryPrecision::F32`], [`super::geometry_f32`]), or in f64.

use burn::config::Config;
use glam::{DMat3, DVec3};
use occ_core::VoxelGridSpec;

use super::CameraGeometry;
use super::geometry_f32 as g32;

/// Arithmetic of the host geometry (frusta, lift, voxel index, stereo sampling grid).
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum GeometryPrecision {
    /// The official code's: `sensor2keyego` and `curr2adj` cast to float32, then every step in
    /// float32, rounded as PyTorch rounds it ([`super::geometry_f32`]).
    F32,
    /// Every step in f64 from the same inputs (frustum points exact to about 1e-13 m).
    F64,
}

/// Depth bins `start, start + step, ... < stop` (official `arange(1.0, 45.0, 0.5)`, 88 bins).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthBins {
    /// First bin (metres).
    pub start_m: f64,
    /// Exclusive end (metres).
    pub stop_m: f64,
    /// Bin width (metres).
    pub step_m: f64,
}

impl DepthBins {
    /// Number of bins (`ceil((stop - start) / step)`, as `torch.arange`).
    pub fn len(&self) -> usize {
        ((self.stop_m - self.start_m) / self.step_m - 1e-9)
            .ceil()
            .max(0.0) as usize
    }
    /// True when there is no bin.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Bin values (metres).
    pub fn values(&self) -> Vec<f64> {
        (0..self.len())
            .map(|i| self.start_m + i as f64 * self.step_m)
            .collect()
    }
}

/// `torch.linspace(start, end, n)`.
pub fn linspace(start: f64, end: f64, n: usize) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![start],
        _ => (0..n)
            .map(|i| start + (end - start) * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

/// A frustum of `(u, v, d)` points in `[d][h][w]` order.
#[derive(Debug, Clone, PartialEq)]
pub struct Frustum {
    /// Pixel x per feature column (image pixels of the network input).
    pub us: Vec<f64>,
    /// Pixel y per feature row.
    pub vs: Vec<f64>,
    /// Depth per bin (metres).
    pub depths: Vec<f64>,
    /// Arithmetic of the values above and of everything computed from them.
    pub precision: GeometryPrecision,
}

impl Frustum {
    /// Frustum of a `feat_hw` map on a `image_hw` input; in [`GeometryPrecision::F32`] the
    /// values are those of the official float32 `linspace` / `arange`.
    pub fn new(
        image_hw: [usize; 2],
        feat_hw: [usize; 2],
        bins: DepthBins,
        precision: GeometryPrecision,
    ) -> Self {
        let (wi, hi) = (image_hw[1] as f64 - 1.0, image_hw[0] as f64 - 1.0);
        match precision {
            GeometryPrecision::F64 => Self {
                us: linspace(0.0, wi, feat_hw[1]),
                vs: linspace(0.0, hi, feat_hw[0]),
                depths: bins.values(),
                precision,
            },
            GeometryPrecision::F32 => {
                let wide = |v: Vec<f32>| v.into_iter().map(f64::from).collect();
                Self {
                    us: wide(g32::linspace(0.0, wi as f32, feat_hw[1])),
                    vs: wide(g32::linspace(0.0, hi as f32, feat_hw[0])),
                    depths: wide(g32::arange(bins.start_m, bins.step_m, bins.len())),
                    precision,
                }
            }
        }
    }

    /// `[d, h, w]`.
    pub fn dims(&self) -> [usize; 3] {
        [self.depths.len(), self.vs.len(), self.us.len()]
    }

    /// Number of points.
    pub fn num_points(&self) -> usize {
        self.depths.len() * self.vs.len() * self.us.len()
    }

    /// Points of one camera in the key-ego frame (after `bda`), `[d][h][w]` order, in the
    /// frustum's precision (float32 values are returned widened, exactly).
    ///
    /// `p = inv(post_rot) (u, v, d) - post_tran)`, `p = (p_x p_z, p_y p_z, p_z)`,
    /// `p = R inv(K) p + t` (sensor2keyego), `p = bda p`.
    pub fn lift(&self, cam: &CameraGeometry, bda: &[[f64; 3]; 3]) -> Vec<DVec3> {
        match self.precision {
            GeometryPrecision::F64 => self.lift_f64(cam, bda),
            GeometryPrecision::F32 => self
                .lift_f32(cam, bda)
                .into_iter()
                .map(|p| DVec3::new(p[0].into(), p[1].into(), p[2].into()))
                .collect(),
        }
    }

    /// The voxel of every point of [`Self::lift`] (`None` outside the grid), with the official
    /// truncating index computed in the frustum's precision.
    pub fn voxels(
        &self,
        cam: &CameraGeometry,
        bda: &[[f64; 3]; 3],
        grid: &VoxelGridSpec,
    ) -> Vec<Option<[usize; 3]>> {
        match self.precision {
            GeometryPrecision::F64 => self
                .lift_f64(cam, bda)
                .into_iter()
                .map(|p| grid.index_trunc(p))
                .collect(),
            GeometryPrecision::F32 => self
                .lift_f32(cam, bda)
                .into_iter()
                .map(|p| g32::voxel_index(p, grid))
                .collect(),
        }
    }

    /// The official float32 lift (`get_lidar_coor`).
    fn lift_f32(&self, cam: &CameraGeometry, bda: &[[f64; 3]; 3]) -> Vec<g32::Vec3> {
        let s2e = &cam.sensor2keyego;
        let un = g32::Unproject::new(
            &g32::mat3_f32(&cam.post_rot),
            cam.post_tran.map(|v| v as f32),
            &g32::rotation_f32(s2e),
            &g32::mat3_f32(&cam.intrins),
            g32::translation_f32(s2e),
        );
        let bda = g32::mat3_f32(bda);
        let mut out = Vec::with_capacity(self.num_points());
        for &d in &self.depths {
            for &v in &self.vs {
                for &u in &self.us {
                    out.push(g32::matvec(&bda, un.apply(u as f32, v as f32, d as f32)));
                }
            }
        }
        out
    }

    /// The lift in f64.
    fn lift_f64(&self, cam: &CameraGeometry, bda: &[[f64; 3]; 3]) -> Vec<DVec3> {
        let inv_post = mat3(&cam.post_rot).inverse();
        let post_t = DVec3::from_array(cam.post_tran);
        let s2e = &cam.sensor2keyego;
        let rot = DMat3::from_cols_array_2d(&[
            [s2e[0][0], s2e[1][0], s2e[2][0]],
            [s2e[0][1], s2e[1][1], s2e[2][1]],
            [s2e[0][2], s2e[1][2], s2e[2][2]],
        ]);
        let trans = DVec3::new(s2e[0][3], s2e[1][3], s2e[2][3]);
        let combine = rot * mat3(&cam.intrins).inverse();
        let bda = mat3(bda);
        let mut out = Vec::with_capacity(self.num_points());
        for &d in &self.depths {
            for &v in &self.vs {
                for &u in &self.us {
                    let p = inv_post * (DVec3::new(u, v, d) - post_t);
                    let p = DVec3::new(p.x * p.z, p.y * p.z, p.z);
                    out.push(bda * (combine * p + trans));
                }
            }
        }
        out
    }
}

/// Row-major `[[f64; 3]; 3]` -> glam (column-major) matrix.
pub fn mat3(m: &[[f64; 3]; 3]) -> DMat3 {
    DMat3::from_cols_array_2d(&[
        [m[0][0], m[1][0], m[2][0]],
        [m[0][1], m[1][1], m[2][1]],
        [m[0][2], m[1][2], m[2][2]],
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_frustum_sizes() {
        let bins = DepthBins {
            start_m: 1.0,
            stop_m: 45.0,
            step_m: 0.5,
        };
        assert_eq!(bins.len(), 88);
        for precision in [GeometryPrecision::F32, GeometryPrecision::F64] {
            let f = Frustum::new([256, 704], [16, 44], bins, precision);
            assert_eq!(f.dims(), [88, 16, 44]);
            assert!((f.us[43] - 703.0).abs() < 1e-12 && (f.vs[15] - 255.0).abs() < 1e-12);
            assert!((f.depths[87] - 44.5).abs() < 1e-12);
        }
    }

    #[test]
    fn lift_of_the_principal_point_is_on_the_optical_axis() {
        let cam = CameraGeometry::pinhole_forward(100.0, [32.0, 16.0], [0.0, 0.0, 1.5]);
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for (precision, tol) in [
            (GeometryPrecision::F64, 1e-9),
            (GeometryPrecision::F32, 1e-5),
        ] {
            let f = Frustum {
                us: vec![32.0],
                vs: vec![16.0],
                depths: vec![2.0, 10.0],
                precision,
            };
            let pts = f.lift(&cam, &id);
            // camera looks along ego +x, 1.5 m up.
            assert!(
                (pts[0] - DVec3::new(2.0, 0.0, 1.5)).length() < tol,
                "{:?}",
                pts[0]
            );
            assert!((pts[1] - DVec3::new(10.0, 0.0, 1.5)).length() < tol);
        }
    }
}
