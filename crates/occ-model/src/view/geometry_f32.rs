//! The official geometry's float32 arithmetic, operation for operation: the frustum's
//! `torch.linspace` / `torch.arange`, `torch.inverse` of the 3x3 camera matrices, the small
//! matrix products of `get_lidar_coor` and `gen_grid`, and the voxel index. The official code
//! computes `sensor2keyego` and `curr2adjsensor` in float64 and casts them to float32; everything
//! after that is float32 (official-spec.md §1.5, §5.2, §5.4, §5.5). Matching the algebra is not
//! enough: a frustum point one float32 ulp across a voxel face, or a warped stereo sample one ulp
//! outside the older image (where the cost volume adds 5.0), changes the network's output.
//!
//! How PyTorch's CPU kernels round (torch 2.16, x86-64, checked by
//! `crates/occ-model/tests/geometry_f32.rs` on values PyTorch computed):
//! - `torch.linspace(a, b, n)` in float32: `step = (b - a) / (n - 1)`; element `i < n / 2` is
//!   `a + step * i`, the others `b - step * (n - 1 - i)`, each one fused multiply-add (the
//!   kernel is compiled with FMA for the AVX2 and AVX-512 capabilities; a CPU without FMA rounds
//!   the product first).
//! - `torch.arange(a, b, s)` in float32: `a + s * i` accumulated in float64, then cast.
//! - `torch.inverse` of a float32 3x3 (LAPACK `getrf` + `getrs` from MKL): LU with partial
//!   pivoting where each division is a multiplication by the float32 reciprocal of the pivot.
//!   Bit-exact for the intrinsics (upper triangular) and the augmentation's `post_rot`
//!   (rotation and scale); a general 3x3 may differ by an ulp.
//! - `matmul` of 3x3 by 3x1 (or 3x3), batched by broadcasting: `bmm`'s small-matrix kernel,
//!   `(a0 b0 + a1 b1) + a2 b2` with every product and sum rounded (no FMA).
//! - elementwise `+ - * /`, also by a Python scalar (cast to float32 first): IEEE float32.

use occ_core::VoxelGridSpec;

/// Row-major float32 3x3.
pub type Mat3 = [[f32; 3]; 3];

/// Float32 vector.
pub type Vec3 = [f32; 3];

/// `torch.linspace(start, end, n, dtype=torch.float)`.
pub fn linspace(start: f32, end: f32, n: usize) -> Vec<f32> {
    match n {
        0 => vec![],
        1 => vec![start],
        _ => {
            let step = (end - start) / (n - 1) as f32;
            let half = n / 2;
            (0..n)
                .map(|i| {
                    if i < half {
                        step.mul_add(i as f32, start)
                    } else {
                        (-step).mul_add((n - 1 - i) as f32, end)
                    }
                })
                .collect()
        }
    }
}

/// `torch.arange(start, stop, step, dtype=torch.float)` with `len` elements.
pub fn arange(start: f64, step: f64, len: usize) -> Vec<f32> {
    (0..len).map(|i| (start + step * i as f64) as f32).collect()
}

/// `m v`, rounded as PyTorch's small `bmm`.
pub fn matvec(m: &Mat3, v: Vec3) -> Vec3 {
    std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
}

/// `a b`, rounded as PyTorch's small `bmm`.
pub fn matmul(a: &Mat3, b: &Mat3) -> Mat3 {
    std::array::from_fn(|r| {
        std::array::from_fn(|c| a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c])
    })
}

/// `torch.inverse` of a float32 3x3 (LU with partial pivoting, reciprocal pivots:
/// [`occ_core::lu::lu_inverse`]). A singular matrix gives non-finite entries, as in PyTorch's
/// `inverse` of such a matrix on a GPU.
pub fn inverse(m: &Mat3) -> Mat3 {
    occ_core::lu::lu_inverse(m)
}

/// A float64 3x3 cast to float32 (`.float()`).
pub fn mat3_f32(m: &[[f64; 3]; 3]) -> Mat3 {
    m.map(|r| r.map(|v| v as f32))
}

/// The rotation block of a float64 4x4, cast to float32.
pub fn rotation_f32(m: &[[f64; 4]; 4]) -> Mat3 {
    std::array::from_fn(|r| std::array::from_fn(|c| m[r][c] as f32))
}

/// The translation column of a float64 4x4, cast to float32.
pub fn translation_f32(m: &[[f64; 4]; 4]) -> Vec3 {
    std::array::from_fn(|r| m[r][3] as f32)
}

/// The part shared by the lift and the stereo grid: `p = inv(post_rot) ((u, v, d) - post_tran)`,
/// `p = (p_x p_z, p_y p_z, p_z)`, then `combine p + trans`.
#[derive(Debug, Clone, Copy)]
pub struct Unproject {
    inv_post: Mat3,
    post_tran: Vec3,
    combine: Mat3,
    trans: Vec3,
}

impl Unproject {
    /// `combine = rot inv(intrins)`.
    pub fn new(post_rot: &Mat3, post_tran: Vec3, rot: &Mat3, intrins: &Mat3, trans: Vec3) -> Self {
        Self {
            inv_post: inverse(post_rot),
            post_tran,
            combine: matmul(rot, &inverse(intrins)),
            trans,
        }
    }

    /// One frustum point.
    pub fn apply(&self, u: f32, v: f32, d: f32) -> Vec3 {
        let t = self.post_tran;
        let p = matvec(&self.inv_post, [u - t[0], v - t[1], d - t[2]]);
        let p = matvec(&self.combine, [p[0] * p[2], p[1] * p[2], p[2]]);
        [
            p[0] + self.trans[0],
            p[1] + self.trans[1],
            p[2] + self.trans[2],
        ]
    }
}

/// The official voxel index of a float32 point: `((p - lower) / interval).long()` with `lower`
/// and `interval` the grid's, cast to float32 (truncation toward zero, so ratios in (-1, 0) land
/// in index 0), kept when inside the grid ([`VoxelGridSpec::index_of_rounded`]).
pub fn voxel_index(p: Vec3, grid: &VoxelGridSpec) -> Option<[usize; 3]> {
    let interval = grid.voxel_size_m as f32;
    grid.index_of_rounded(std::array::from_fn(|a| {
        f64::from(((p[a] - grid.lower_m[a] as f32) / interval).trunc())
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn linspace_ends_are_exact_and_halves_meet() {
        let v = linspace(0.0, 703.0, 44);
        assert_eq!(v.len(), 44);
        assert_eq!(v[0], 0.0);
        assert_eq!(v[43], 703.0);
        assert!(v.windows(2).all(|w| w[1] > w[0]));
        assert_eq!(linspace(2.0, 5.0, 1), vec![2.0]);
    }

    #[test]
    fn inverse_of_intrinsics_uses_reciprocals() {
        let k: Mat3 = [
            [1266.4172, 0.0, 816.267],
            [0.0, 1266.4172, 491.50708],
            [0.0, 0.0, 1.0],
        ];
        let inv = inverse(&k);
        let r = 1.0f32 / 1266.4172;
        assert_eq!(inv[0][0], r);
        assert_eq!(inv[0][2], -(816.267 * r));
        assert_eq!(inv[1][2], -(491.50708 * r));
        assert_eq!(inv[2], [0.0, 0.0, 1.0]);
        let id = matmul(&k, &inv);
        for (r, row) in id.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let e = if r == c { 1.0 } else { 0.0 };
                assert!((v - e).abs() < 1e-4, "{id:?}");
            }
        }
    }

    #[test]
    fn inverse_pivots() {
        let m: Mat3 = [[0.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 4.0]];
        assert_eq!(
            inverse(&m),
            [[0.0, 1.0, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.25]]
        );
    }

    #[test]
    fn voxel_index_truncates_toward_zero() {
        let g = &VoxelGridSpec::OCC3D;
        // 0.2 m below the lower bound: ratio -0.5 -> index 0, kept.
        assert_eq!(voxel_index([-40.2, 0.0, -1.2], g), Some([0, 100, 0]));
        assert_eq!(voxel_index([-40.5, 0.0, 0.0], g), None);
        assert_eq!(voxel_index([40.0, 0.0, 0.0], g), None);
        assert_eq!(voxel_index([f32::NAN, 0.0, 0.0], g), None);
    }
}
