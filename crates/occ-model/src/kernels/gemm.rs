//! A bounds-checked wrapper over `gemm::gemm` for strided `f32` operands ([`gemm_strided`];
//! [`gemm_rowmajor`] is its row-major case), the only `unsafe` in the crate. The left operand may be an overlapping strided view (row stride smaller than
//! the row length), which is how the stride-1 convolution reads `k` adjacent taps at once.

#![allow(unsafe_code)]

/// `dst[i * dst_rs + j] (+)= sum_l lhs[lhs_off + i * lhs_rs + l] * rhs[l * n + j]` for `i < m`,
/// `j < n`, `l < k`; accumulates into `dst` when `accumulate`, overwrites it otherwise.
///
/// # Panics
/// When any index the product touches lies outside its slice, or destination rows overlap.
#[allow(clippy::too_many_arguments)]
pub fn gemm_rowmajor(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    lhs_off: usize,
    lhs_rs: usize,
    rhs: &[f32],
) {
    gemm_strided(
        [m, n, k],
        dst,
        dst_rs,
        accumulate,
        lhs,
        [lhs_off, lhs_rs, 1],
        rhs,
        [0, n, 1],
    );
}

/// General strided product, `dst[i * dst_rs + j] (+)=
/// sum_l lhs[lhs_off + i * lhs_rs + l * lhs_cs] * rhs[rhs_off + l * rhs_rs + j * rhs_cs]`;
/// accumulates into `dst` when `accumulate`, overwrites it otherwise.
///
/// # Panics
/// When any index the product touches lies outside its slice, or destination rows overlap.
#[allow(clippy::too_many_arguments)]
pub fn gemm_strided(
    [m, n, k]: [usize; 3],
    dst: &mut [f32],
    dst_rs: usize,
    accumulate: bool,
    lhs: &[f32],
    [lhs_off, lhs_rs, lhs_cs]: [usize; 3],
    rhs: &[f32],
    [rhs_off, rhs_rs, rhs_cs]: [usize; 3],
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(n <= dst_rs || m == 1, "gemm: destination rows overlap");
    assert!(
        (m - 1) * dst_rs + n <= dst.len(),
        "gemm: destination too short"
    );
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                dst[i * dst_rs..i * dst_rs + n].fill(0.0);
            }
        }
        return;
    }
    assert!(
        lhs_off + (m - 1) * lhs_rs + (k - 1) * lhs_cs < lhs.len(),
        "gemm: left operand out of bounds"
    );
    assert!(
        rhs_off + (k - 1) * rhs_rs + (n - 1) * rhs_cs < rhs.len(),
        "gemm: right operand out of bounds"
    );
    // SAFETY: the asserts above bound the largest index read from each operand (all strides
    // are non-negative, so it is the one of the last row and column) and written to `dst`
    // inside the slices; `dst` is a unique borrow, so it aliases neither operand, and its rows
    // are disjoint (n <= dst_rs). gemm only reads the operands, so an overlapping lhs view is
    // fine. No parallelism is requested, so no pointer outlives this call.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            dst_rs as isize,
            accumulate,
            lhs.as_ptr().add(lhs_off),
            lhs_cs as isize,
            lhs_rs as isize,
            rhs.as_ptr().add(rhs_off),
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_naive_product_with_overlapping_lhs_and_accumulation() {
        // lhs view: rows start every 2 values but are 3 long (overlapping), m = 4, k = 3
        let lhs: Vec<f32> = (0..20).map(|v| v as f32 * 0.5 - 3.0).collect();
        let rhs: Vec<f32> = (0..6).map(|v| v as f32 - 2.5).collect(); // [3, 2]
        let (m, n, k, off, rs) = (4, 2, 3, 1, 2);
        let mut dst = vec![1.0f32; m * 3]; // dst row stride 3 > n
        gemm_rowmajor(m, n, k, &mut dst, 3, true, &lhs, off, rs, &rhs);
        for i in 0..m {
            for j in 0..n {
                let e: f32 = 1.0
                    + (0..k)
                        .map(|l| lhs[off + i * rs + l] * rhs[l * n + j])
                        .sum::<f32>();
                assert!((dst[i * 3 + j] - e).abs() < 1e-5, "({i},{j})");
            }
            assert_eq!(dst[i * 3 + 2], 1.0, "padding column untouched");
        }
        gemm_rowmajor(m, n, k, &mut dst, 3, false, &lhs, off, rs, &rhs);
        let e: f32 = (0..k).map(|l| lhs[off + l] * rhs[l * n]).sum();
        assert!(
            (dst[0] - e).abs() < 1e-5,
            "overwrite mode ignores old values"
        );
    }

    #[test]
    #[should_panic(expected = "left operand out of bounds")]
    fn rejects_out_of_bounds_lhs() {
        let lhs = vec![0.0f32; 8];
        let rhs = vec![0.0f32; 4];
        let mut dst = vec![0.0f32; 8];
        gemm_rowmajor(4, 2, 2, &mut dst, 2, false, &lhs, 1, 2, &rhs);
    }

    #[test]
    fn strided_product_with_a_transposed_operand() {
        // dst = A B^T with A [3, 4] row-major, B [2, 4] row-major (so B^T has rs 1, cs 4)
        let a: Vec<f32> = (0..12).map(|v| v as f32 - 5.0).collect();
        let b: Vec<f32> = (0..8).map(|v| (v as f32) * 0.25).collect();
        let mut dst = vec![0.0f32; 6];
        gemm_strided([3, 2, 4], &mut dst, 2, false, &a, [0, 4, 1], &b, [0, 1, 4]);
        for i in 0..3 {
            for j in 0..2 {
                let e: f32 = (0..4).map(|l| a[i * 4 + l] * b[j * 4 + l]).sum();
                assert!((dst[i * 2 + j] - e).abs() < 1e-5);
            }
        }
    }
}
