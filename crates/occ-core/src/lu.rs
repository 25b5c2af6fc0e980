//! `torch.inverse` on the CPU, operation for operation: LAPACK `getrf` (LU with partial
//! pivoting) then `getrs` against the identity, as MKL runs them for small matrices
//! (official-spec.md §1.5 for the float64 4x4 transforms of `prepare_inputs`, §5.2 for the
//! float32 3x3 camera matrices).
//!
//! The official code inverts with this general LU inverse, never by transposing a rotation.
//! Rotation matrices that were stored in float32 are not exactly orthonormal, so a rigid
//! (transpose) inverse gives other values, and after the cast to float32 they differ in up to
//! half of the entries by an ulp: enough to move a stereo sample across the image border on a
//! rig with pitch and roll. The rounding of each step is LAPACK's:
//! - the pivot is the first entry of largest magnitude at or below the diagonal;
//! - the column below the pivot is scaled by the reciprocal of the pivot (`dscal(1 / a_kk)`);
//! - the trailing block is updated one rank-1 product at a time, row `k` first;
//! - the triangular solves skip zero right-hand sides (`trsm`'s `IF B(K,J) .NE. ZERO`) and
//!   scale by the reciprocal of the diagonal.

use std::ops::{Div, Mul, MulAssign, Sub, SubAssign};

/// The float types [`lu_inverse`] runs in.
pub trait LuScalar:
    Copy
    + PartialOrd
    + Mul<Output = Self>
    + Sub<Output = Self>
    + Div<Output = Self>
    + MulAssign
    + SubAssign
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// |x|.
    fn magnitude(self) -> Self;
}

impl LuScalar for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn magnitude(self) -> Self {
        self.abs()
    }
}

impl LuScalar for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    fn magnitude(self) -> Self {
        self.abs()
    }
}

/// The inverse of a row-major `N x N` matrix as `torch.inverse` computes it on the CPU (module
/// docs). A singular matrix gives non-finite entries, as PyTorch's batched inverse on a GPU
/// does; callers that take matrices from files check them first.
// Index loops on purpose: the order of every update is LAPACK's, which the rounding depends on.
#[allow(clippy::needless_range_loop)]
pub fn lu_inverse<T: LuScalar, const N: usize>(m: &[[T; N]; N]) -> [[T; N]; N] {
    let mut a = *m;
    let mut perm: [usize; N] = std::array::from_fn(|i| i);
    for k in 0..N {
        let mut p = k;
        for i in k + 1..N {
            if a[i][k].magnitude() > a[p][k].magnitude() {
                p = i;
            }
        }
        if p != k {
            a.swap(p, k);
            perm.swap(p, k);
        }
        let r = T::ONE / a[k][k];
        for i in k + 1..N {
            a[i][k] *= r;
        }
        for i in k + 1..N {
            for j in k + 1..N {
                let update = a[i][k] * a[k][j];
                a[i][j] -= update;
            }
        }
    }
    // B = P I, then the unit-lower and the upper solves, column by column.
    let mut b = [[T::ZERO; N]; N];
    for (row, &src) in perm.iter().enumerate() {
        b[row][src] = T::ONE;
    }
    for j in 0..N {
        for k in 0..N {
            if b[k][j] != T::ZERO {
                for i in k + 1..N {
                    let update = b[k][j] * a[i][k];
                    b[i][j] -= update;
                }
            }
        }
        for k in (0..N).rev() {
            if b[k][j] != T::ZERO {
                b[k][j] *= T::ONE / a[k][k];
                for i in 0..k {
                    let update = b[k][j] * a[i][k];
                    b[i][j] -= update;
                }
            }
        }
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverts_a_general_matrix_and_needs_the_pivot() {
        // a zero leading entry: without row exchanges the first step divides by zero
        let m = [
            [0.0, 2.0, 1.0, 0.5],
            [1.0, 0.0, 3.0, -1.0],
            [4.0, 1.0, 0.0, 2.0],
            [0.5, -2.0, 1.0, 3.0],
        ];
        let inv = lu_inverse(&m);
        for (i, row) in m.iter().enumerate() {
            for j in 0..4 {
                let v: f64 = row.iter().zip(&inv).map(|(a, r)| a * r[j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-13, "({i},{j}) = {v}");
            }
        }
    }

    #[test]
    fn an_upper_triangular_matrix_inverts_by_reciprocal_pivots() {
        // the intrinsics' case: no exchange, and the diagonal of the inverse is 1 / a_kk
        let k: [[f32; 3]; 3] = [
            [1266.4172, 0.0, 816.267],
            [0.0, 1266.4172, 491.50708],
            [0.0, 0.0, 1.0],
        ];
        let inv = lu_inverse(&k);
        assert_eq!(inv[0][0], 1.0 / 1266.4172f32);
        assert_eq!(inv[2][2], 1.0);
        assert_eq!(inv[1][0], 0.0);
    }

    #[test]
    fn a_singular_matrix_gives_non_finite_entries() {
        let inv = lu_inverse(&[[1.0f64, 2.0], [2.0, 4.0]]);
        assert!(inv.iter().flatten().any(|v| !v.is_finite()));
    }
}
