//! Eval-mode BatchNorm folded into the preceding convolution, shared by the 2D and 3D kernels.
//! The running statistics are read with `value()` as burn's own inference BatchNorm does. Also
//! the host copies of tensor values the kernels start from.
//! Spec: official-spec.md §2.1, §6.1 (ConvModule = conv, BN, activation; BN in eval mode).

use burn::module::Param;
use burn::nn::BatchNorm;
use burn::prelude::*;

/// The values of a tensor (a parameter being folded), row-major, as f64.
pub(crate) fn values_f64<const D: usize>(t: Tensor<D>) -> Vec<f64> {
    t.into_data()
        .convert::<f64>()
        .try_into_vec::<f64>()
        .expect("f64 tensor data")
}

/// The values of a tensor, row-major, as f32 (what the kernels compute on).
pub(crate) fn values_f32<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32 tensor data")
}

/// Eval-mode BatchNorm after a convolution as a per-channel `(scale, shift)`:
/// `y = conv(x) * scale + shift`, with `scale = gamma / sqrt(var + eps)` and
/// `shift = (bias - mean) * scale + beta` (computed in f64); no norm = `(1, bias)`.
pub(crate) fn fold_batch_norm(
    bn: Option<&BatchNorm>,
    conv_bias: Option<&Param<Tensor<1>>>,
    cout: usize,
) -> (Vec<f64>, Vec<f64>) {
    let conv_bias = conv_bias.map_or_else(|| vec![0.0; cout], |b| values_f64(b.val()));
    match bn {
        Some(bn) => {
            let g = values_f64(bn.gamma.val());
            let beta = values_f64(bn.beta.val());
            let mean = values_f64(bn.running_mean.value());
            let var = values_f64(bn.running_var.value());
            let s: Vec<f64> = (0..cout)
                .map(|o| g[o] / (var[o] + bn.epsilon).sqrt())
                .collect();
            let shift = (0..cout)
                .map(|o| (conv_bias[o] - mean[o]) * s[o] + beta[o])
                .collect();
            (s, shift)
        }
        None => (vec![1.0; cout], conv_bias),
    }
}
