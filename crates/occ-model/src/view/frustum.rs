//! Camera frusta (BEVDet convention: pixel coordinates from `linspace(0, W_in - 1, W_feat)`, not
//! patch centres) and the lift of frustum points into the key-ego frame (`get_lidar_coor`).
//!
//! Spec: official-spec.md §5.2 (frusta), §5.5 (lift). Host-side, f64.

use glam::{DMat3, DVec3};

use super::CameraGeometry;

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
}

impl Frustum {
    /// Frustum of a `feat_hw` map on a `image_hw` input.
    pub fn new(image_hw: [usize; 2], feat_hw: [usize; 2], bins: DepthBins) -> Self {
        Self {
            us: linspace(0.0, image_hw[1] as f64 - 1.0, feat_hw[1]),
            vs: linspace(0.0, image_hw[0] as f64 - 1.0, feat_hw[0]),
            depths: bins.values(),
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

    /// Points of one camera in the key-ego frame (after `bda`), `[d][h][w]` order.
    ///
    /// `p = inv(post_rot) (u, v, d) - post_tran)`, `p = (p_x p_z, p_y p_z, p_z)`,
    /// `p = R inv(K) p + t` (sensor2keyego), `p = bda p`.
    pub fn lift(&self, cam: &CameraGeometry, bda: &[[f64; 3]; 3]) -> Vec<DVec3> {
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
        let f = Frustum::new([256, 704], [16, 44], bins);
        assert_eq!(f.dims(), [88, 16, 44]);
        assert!((f.us[43] - 703.0).abs() < 1e-12 && (f.vs[15] - 255.0).abs() < 1e-12);
        assert!((f.depths[87] - 44.5).abs() < 1e-12);
    }

    #[test]
    fn lift_of_the_principal_point_is_on_the_optical_axis() {
        let cam = CameraGeometry::pinhole_forward(100.0, [32.0, 16.0], [0.0, 0.0, 1.5]);
        let f = Frustum {
            us: vec![32.0],
            vs: vec![16.0],
            depths: vec![2.0, 10.0],
        };
        let id = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let pts = f.lift(&cam, &id);
        // camera looks along ego +x, 1.5 m up.
        assert!(
            (pts[0] - DVec3::new(2.0, 0.0, 1.5)).length() < 1e-9,
            "{:?}",
            pts[0]
        );
        assert!((pts[1] - DVec3::new(10.0, 0.0, 1.5)).length() < 1e-9);
    }
}
