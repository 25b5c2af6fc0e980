//! Voxel grids: Occ3D-nuScenes (200x200x16, 0.4 m) and SemanticKITTI (256x256x32, 0.2 m).
//!
//! Both datasets store voxels in C order with axis order `[x][y][z]` (z fastest), in the
//! dataset's ego / velodyne frame (data-formats.md §0, §2.2, §3.2). Voxel `(i, j, k)` has its
//! centre at `lower + (idx + 0.5) * voxel_size`.
//!
//! Two index rules exist and both are needed:
//! - [`VoxelGridSpec::index_floor`]: the geometric voxel containing a point (labels, masks).
//! - [`VoxelGridSpec::index_trunc`]: the official BEVPool-v2 rule (official-spec.md §5.5), which
//!   truncates `(p - lower) / size` toward zero, so points up to one voxel *below* a lower bound
//!   still land in index 0. The model's voxel pooling must use this one.

use glam::DVec3;
use serde::{Deserialize, Serialize};

/// An axis-aligned voxel grid in a metric frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VoxelGridSpec {
    /// Lower corner `(x, y, z)` of voxel `(0, 0, 0)` (metres).
    pub lower_m: [f64; 3],
    /// Edge length of a cubic voxel (metres).
    pub voxel_size_m: f64,
    /// Number of voxels along x, y, z.
    pub dims: [usize; 3],
}

impl VoxelGridSpec {
    /// Occ3D-nuScenes: x, y in [-40, 40), z in [-1, 5.4), 0.4 m, 200x200x16.
    pub const OCC3D: VoxelGridSpec = VoxelGridSpec {
        lower_m: [-40.0, -40.0, -1.0],
        voxel_size_m: 0.4,
        dims: [200, 200, 16],
    };

    /// SemanticKITTI SSC: x in [0, 51.2), y in [-25.6, 25.6), z in [-2, 4.4), 0.2 m, 256x256x32.
    pub const KITTI: VoxelGridSpec = VoxelGridSpec {
        lower_m: [0.0, -25.6, -2.0],
        voxel_size_m: 0.2,
        dims: [256, 256, 32],
    };

    /// Total number of voxels.
    pub fn num_voxels(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    /// Upper corner of the grid (metres).
    pub fn upper_m(&self) -> [f64; 3] {
        std::array::from_fn(|a| self.lower_m[a] + self.dims[a] as f64 * self.voxel_size_m)
    }

    /// C-order linear index of voxel `(i, j, k)` (z fastest).
    #[inline]
    pub fn linear_index(&self, [i, j, k]: [usize; 3]) -> usize {
        (i * self.dims[1] + j) * self.dims[2] + k
    }

    /// Inverse of [`Self::linear_index`].
    #[inline]
    pub fn unravel(&self, index: usize) -> [usize; 3] {
        let k = index % self.dims[2];
        let j = (index / self.dims[2]) % self.dims[1];
        let i = index / (self.dims[1] * self.dims[2]);
        [i, j, k]
    }

    /// Centre of voxel `(i, j, k)` in the grid's frame (metres).
    pub fn voxel_center(&self, idx: [usize; 3]) -> DVec3 {
        let c = |a: usize| self.lower_m[a] + (idx[a] as f64 + 0.5) * self.voxel_size_m;
        DVec3::new(c(0), c(1), c(2))
    }

    /// The voxel that geometrically contains `point` (floor rule), or `None` outside the grid.
    pub fn index_floor(&self, point: DVec3) -> Option<[usize; 3]> {
        self.index_of_rounded(self.ratios(point).map(f64::floor))
    }

    /// The official BEVPool-v2 voxel index (official-spec.md §5.5): `((p - lower) / size)`
    /// truncated toward zero (`Tensor.long()`), kept when `0 <= idx < dims`. Ratios in `(-1, 0)`
    /// therefore map to index 0: points up to one voxel below the lower bound are kept.
    pub fn index_trunc(&self, point: DVec3) -> Option<[usize; 3]> {
        self.index_of_rounded(self.ratios(point).map(f64::trunc))
    }

    /// The voxel of per-axis ratios `(p - lower) / size` already rounded to whole numbers (by
    /// floor or truncation, computed in any precision), or `None` unless `0 <= r < dims` on
    /// every axis (a NaN ratio is outside).
    pub fn index_of_rounded(&self, r: [f64; 3]) -> Option<[usize; 3]> {
        let mut idx = [0usize; 3];
        for a in 0..3 {
            if !(r[a] >= 0.0 && r[a] < self.dims[a] as f64) {
                return None;
            }
            idx[a] = r[a] as usize;
        }
        Some(idx)
    }

    /// `(p - lower) / size` per axis, in f64.
    fn ratios(&self, point: DVec3) -> [f64; 3] {
        let p = point.to_array();
        std::array::from_fn(|a| (p[a] - self.lower_m[a]) / self.voxel_size_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occ3d_voxel_centres_match_the_official_formula() {
        let g = VoxelGridSpec::OCC3D;
        assert_eq!(g.num_voxels(), 640_000);
        let c = g.voxel_center([0, 199, 15]);
        assert!(
            (c.x - -39.8).abs() < 1e-9 && (c.y - 39.8).abs() < 1e-9 && (c.z - 5.2).abs() < 1e-9
        );
        assert_eq!(g.upper_m(), [40.0, 40.0, 5.4].map(|v: f64| v + 0.0));
    }

    #[test]
    fn linear_index_is_c_order_with_z_fastest() {
        let g = VoxelGridSpec::KITTI;
        assert_eq!(g.linear_index([0, 0, 1]), 1);
        assert_eq!(g.linear_index([0, 1, 0]), 32);
        assert_eq!(g.linear_index([1, 0, 0]), 256 * 32);
        assert_eq!(g.unravel(g.linear_index([17, 200, 31])), [17, 200, 31]);
    }

    #[test]
    fn truncation_keeps_points_just_below_the_lower_bound() {
        let g = VoxelGridSpec::OCC3D;
        // 0.1 m below x = -40: floor rejects it, the official truncation puts it in voxel 0.
        let p = DVec3::new(-40.1, 0.05, 0.0);
        assert_eq!(g.index_floor(p), None);
        assert_eq!(g.index_trunc(p), Some([0, 100, 2]));
        // A full voxel below is rejected by both.
        let p = DVec3::new(-40.45, 0.05, 0.0);
        assert_eq!(g.index_trunc(p), None);
        // Inside the grid both rules agree.
        let p = DVec3::new(12.34, -7.77, 3.3);
        assert_eq!(g.index_floor(p), Some([130, 80, 10]));
        assert_eq!(g.index_trunc(p), g.index_floor(p));
        assert_eq!(g.index_floor(DVec3::new(40.0, 0.0, 0.0)), None);
    }
}
