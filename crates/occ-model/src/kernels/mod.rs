//! Inference kernels for the CPU (flex) backend: the 3D convolutions of `pre_process_net`, the
//! 3D encoder and the head as an implicit GEMM over channels-last volumes, the 2D convolutions of
//! the image backbone and the DepthNet as GEMMs on NCHW maps, with BatchNorm folded into the
//! convolution, instead of burn-flex's im2col `conv3d` / `conv2d`.
//!
//! - [`volume::ClVolume`]: a `[z, y, x, c]` volume with a one-voxel zero border and zero margins,
//!   so that every shifted read of a 3x3x3 stencil stays inside the buffer.
//! - [`conv3d::FoldedConv3d`]: `ConvModule3d` (conv + BN, eval mode) folded into one weight
//!   matrix `[k^3 * c_in, c_out]` and a bias. Stride 1 convolutions sum `k^2` GEMMs whose left
//!   operand is a strided view of the input itself (`k * c_in` consecutive values of the
//!   flattened padded volume: the `k` taps along x are adjacent rows), so no im2col buffer
//!   exists; strided convolutions gather their taps per tile of output rows (an im2col tile of a
//!   few hundred KiB). Bias, residual and ReLU are applied per tile while it is in cache.
//! - [`attention`]: multi-head attention (scores GEMM, vectorised softmax, context GEMM per head).
//! - [`conv2d`]: `ConvModule2d` / conv + BN pairs folded (1x1 convolutions as one GEMM on the
//!   NCHW map, depthwise convolutions as row updates, others via im2col), one image per task.
//! - [`efficientnet`]: the EfficientNet image backbone end to end on those.
//! - [`resnet3d`]: `CustomResNet3D` (BasicBlock3D and Bottleneck3D) run end to end in that layout,
//!   converting to burn's `[n, c, z, y, x]` only at the stage outputs.
//!
//! The kernels are reached only through the compiled CPU engine ([`crate::engine`]), which
//! folds the weights once and runs them at inference on a flex device; the burn modules keep
//! their stock forward (training, other backends, the reference). Each kernel covers only the
//! modules it can express exactly (3D: cubic kernels 1 or 3, padding `k / 2`, dilation 1, one
//! group, ReLU or no activation; 2D: square kernels, one group or depthwise, no dilation with
//! `Same` padding); the engine runs anything else on the stock ops. The arithmetic is the same
//! convolution with a different summation order and BN folded into the weights, so outputs
//! differ from the stock path by float rounding only; `kernels::tests` compare each kernel
//! with the stock ops for every shape class, and `engine::tests` the engine with the model.
//!
//! - [`stereo`]: the BEVStereo cost volume fused (bilinear warp, `|curr - warped|` sum, invalid
//!   bias, softmax) instead of one `grid_sample` per channel group.
//! - [`occ3d`]: the 3D half of the model (pooling to logits) on channels-last volumes, with the
//!   3D FPN and the head's MLP fused.
//! - [`winograd`]: the stride-1 3x3x3 convolutions (94 % of the 3D FLOPs of the official model)
//!   as Winograd F(2x2x2, 3x3x3): 64 GEMMs per tile block instead of 27 taps' worth.
//!
//! Spec: official-spec.md §6.1 (BasicBlock3D, BN eps 1e-5 in eval mode), §11 (paper
//! Bottleneck3D), burn-notes.md §1.1 (why: flex conv3d is 2.1-2.3x slower than PyTorch).

use std::sync::OnceLock;
use std::sync::atomic::{AtomicU8, Ordering};

pub mod attention;
pub mod conv2d;
pub mod conv3d;
pub mod efficientnet;
pub mod epilogue;
pub(crate) mod fold;
mod gemm;
pub mod occ3d;
pub mod resnet3d;
pub mod stereo;
pub mod volume;
pub mod winograd;

/// The SIMD level of the kernels' element-wise loops (the Winograd transforms, the stereo cost
/// volume, the attention softmax, the head's Softplus): the best one the CPU has (AVX-512, else
/// AVX2 + FMA, else scalar), capped by `FORECASTOCC_SIMD=scalar|avx2` or [`cap_simd_level`].
/// The loops are written so that the compiler may vectorise but not reorder them, so every level
/// gives the same bits (tested); the cap exists to prove that on any machine. gemm, which the
/// kernels and burn-flex call for the reductions, picks its microkernel itself and offers no
/// such switch.
pub(crate) fn simd_arch() -> pulp::Arch {
    let cap = match SIMD_CAP.load(Ordering::Relaxed) {
        0 => *SIMD_ENV_CAP.get_or_init(|| {
            match std::env::var("FORECASTOCC_SIMD")
                .ok()
                .as_deref()
                .map(str::trim)
            {
                Some("scalar") => SimdLevel::Scalar,
                Some("avx2") => SimdLevel::Avx2,
                _ => SimdLevel::Best,
            }
        }),
        1 => SimdLevel::Scalar,
        2 => SimdLevel::Avx2,
        _ => SimdLevel::Best,
    };
    match cap {
        SimdLevel::Scalar => pulp::Arch::Scalar,
        #[cfg(target_arch = "x86_64")]
        SimdLevel::Avx2 => pulp::x86::V3::try_new().map_or(pulp::Arch::Scalar, pulp::Arch::V3),
        _ => pulp::Arch::new(),
    }
}

/// A cap on [`simd_arch`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SimdLevel {
    /// No SIMD target features.
    Scalar,
    /// AVX2 + FMA at most.
    Avx2,
    /// The best the CPU has.
    Best,
}

impl SimdLevel {
    /// The levels this CPU runs, lowest first.
    pub fn available() -> Vec<SimdLevel> {
        let mut v = vec![SimdLevel::Scalar];
        #[cfg(target_arch = "x86_64")]
        {
            if pulp::x86::V3::try_new().is_some() {
                v.push(SimdLevel::Avx2);
            }
            if pulp::x86::V4::try_new().is_some() {
                v.push(SimdLevel::Best);
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        v.push(SimdLevel::Best);
        v
    }
}

static SIMD_CAP: AtomicU8 = AtomicU8::new(0);
static SIMD_ENV_CAP: OnceLock<SimdLevel> = OnceLock::new();

/// Caps the kernels' SIMD level for the whole process (`None`: back to `FORECASTOCC_SIMD` or
/// the best level).
pub fn cap_simd_level(level: Option<SimdLevel>) {
    let code = match level {
        None => 0,
        Some(SimdLevel::Scalar) => 1,
        Some(SimdLevel::Avx2) => 2,
        Some(SimdLevel::Best) => 3,
    };
    SIMD_CAP.store(code, Ordering::Relaxed);
}

#[cfg(test)]
pub(crate) mod tests;
