//! BEVDet `LSSFPN3D`: trilinear (align_corners=True) upsampling of stage `k` by `2^k` (official
//! `up1` x2, `up2` x4) and, where that misses the finest size (odd grids), a second trilinear
//! resize to it; concatenation, 1x1x1 Conv3d (no bias) + BN3d + ReLU (computed without the
//! concatenation, see [`LssFpn3d::forward`]). burn has no 5-D interpolate (burn-notes.md §2), so
//! trilinear is built from separable passes: on the CPU (flex) two bilinear passes, elsewhere
//! three linear passes as products with small `[in, out]` interpolation matrices, because burn's
//! cubecl (GPU) backends have no backward for the bilinear interpolate. Both are the same
//! function up to float rounding (tested); the CPU keeps the form its parity numbers and the
//! demo's reproducible trajectory were measured with.
//!
//! Spec: official-spec.md §6.2, §12 (`img_bev_encoder_neck.conv.{conv,bn}`).

use burn::prelude::*;
use burn::tensor::module::{conv3d, interpolate};
use burn::tensor::ops::{ConvOptions, InterpolateMode, InterpolateOptions};

use crate::common::{Act, ConvModule3d};

/// The `[in, out]` matrix of PyTorch's 1-D linear resize from `input` to `output` samples
/// (`align_corners`: the end samples map onto each other; otherwise half-pixel centres, source
/// positions below 0 clamped): column `o` holds the (at most two) weights of output `o`.
pub fn linear_resize_matrix(input: usize, output: usize, align_corners: bool) -> Vec<f32> {
    let mut m = vec![0f32; input * output];
    for o in 0..output {
        let src = if align_corners {
            if output > 1 {
                o as f64 * (input as f64 - 1.0) / (output as f64 - 1.0)
            } else {
                0.0
            }
        } else {
            ((o as f64 + 0.5) * input as f64 / output as f64 - 0.5).max(0.0)
        };
        let i0 = (src.floor() as usize).min(input - 1);
        let i1 = (i0 + 1).min(input - 1);
        let frac = (src - i0 as f64) as f32;
        m[i0 * output + o] += 1.0 - frac;
        m[i1 * output + o] += frac;
    }
    m
}

/// Linear resize of the last axis of `x` (`[.., in]` -> `[.., out]`).
fn resize_last<const D: usize>(x: Tensor<D>, output: usize, align_corners: bool) -> Tensor<D> {
    let dims = x.dims();
    let input = dims[D - 1];
    if input == output {
        return x;
    }
    let rows = dims[..D - 1].iter().product::<usize>();
    let w = Tensor::<2>::from_data(
        TensorData::new(
            linear_resize_matrix(input, output, align_corners),
            [input, output],
        ),
        &x.device(),
    );
    // in the activations' type: wgpu reads an f32 operand of an f16 matmul as f16 bits
    let w = crate::common::in_dtype_of(w, &x);
    let mut out_dims = dims;
    out_dims[D - 1] = output;
    x.reshape([rows, input]).matmul(w).reshape(out_dims)
}

/// Trilinear resize of `[n, c, d, h, w]` to `[n, c, od, oh, ow]` (PyTorch `F.interpolate(mode=
/// "trilinear", align_corners=...)`): [`trilinear_bilinear`] on the CPU, [`trilinear_matmul`]
/// on every other device (see the module docs).
pub fn trilinear(x: Tensor<5>, size: [usize; 3], align_corners: bool) -> Tensor<5> {
    if x.device().inner() == Device::flex() {
        trilinear_bilinear(x, size, align_corners)
    } else {
        trilinear_matmul(x, size, align_corners)
    }
}

/// [`trilinear`] as a bilinear pass over `(h, w)` then one over `(d, h*w)`.
pub fn trilinear_bilinear(x: Tensor<5>, size: [usize; 3], align_corners: bool) -> Tensor<5> {
    let [n, c, d, h, w] = x.dims();
    let [od, oh, ow] = size;
    let opts = |s: [usize; 2]| {
        InterpolateOptions::new(InterpolateMode::Bilinear)
            .with_align_corners(align_corners)
            .with_output_size(s)
    };
    let x = x.reshape([n, c * d, h, w]);
    let x = interpolate(x, opts([oh, ow])); // [n, c*d, oh, ow]
    let x = x.reshape([n * c, d, oh * ow]).unsqueeze_dim::<4>(1); // [n*c, 1, d, oh*ow]
    // second pass along d only: treat (d, oh*ow) as an image whose width is kept
    let x = interpolate(x, opts([od, oh * ow])); // [n*c, 1, od, oh*ow]
    x.reshape([n, c, od, oh, ow])
}

/// [`trilinear`] as linear passes along `w`, `h` and `d`, each a matrix product (differentiable
/// on every backend).
pub fn trilinear_matmul(x: Tensor<5>, size: [usize; 3], align_corners: bool) -> Tensor<5> {
    let [od, oh, ow] = size;
    let x = resize_last(x, ow, align_corners);
    let x = resize_last(x.swap_dims(3, 4), oh, align_corners).swap_dims(3, 4);
    resize_last(x.swap_dims(2, 4), od, align_corners).swap_dims(2, 4)
}

/// Configuration of [`LssFpn3d`].
#[derive(Config, Debug)]
pub struct LssFpn3dConfig {
    /// Sum of the stage channels (official 64 + 128 + 256 = 448).
    pub in_channels: usize,
    /// Output channels (official 64).
    pub out_channels: usize,
}

/// `LSSFPN3D`.
#[derive(Module, Debug)]
pub struct LssFpn3d {
    /// 1x1x1 ConvModule.
    pub conv: ConvModule3d,
}

impl LssFpn3dConfig {
    /// Builds the neck.
    pub fn init(&self, device: &Device) -> LssFpn3d {
        LssFpn3d {
            conv: ConvModule3d::new(
                [self.in_channels, self.out_channels],
                1,
                1,
                false,
                Some(1e-5),
                Act::Relu,
                device,
            ),
        }
    }
}

impl LssFpn3d {
    /// # Shapes
    /// - `stages`: `[n, c_i, z_i, y_i, x_i]`, finest first
    /// - output: `[n, out, z_0, y_0, x_0]`
    ///
    /// Computed as the official `conv(cat(up(stage_i)))` rearranged: the 1x1x1 convolution and
    /// trilinear upsampling are both linear and act on different axes, so each stage's slice of
    /// the 1x1x1 weight is applied at the stage's own resolution and only the `out`-channel
    /// results are upsampled and summed before BN + ReLU. Same function up to float rounding
    /// (parity_resnet3d_fpn3d), and the 448-channel full-resolution concatenation never exists.
    pub fn forward(&self, stages: Vec<Tensor<5>>) -> Tensor<5> {
        let [_, _, z, y, x] = stages[0].dims();
        let conv = &self.conv.conv;
        let weight = conv.weight.val(); // [out, sum c_i, 1, 1, 1]
        let [out_c, total, _, _, _] = weight.dims();
        let mut offset = 0;
        let mut acc: Option<Tensor<5>> = None;
        for (k, s) in stages.into_iter().enumerate() {
            let ci = s.dims()[1];
            let w = weight.clone().narrow(1, offset, ci);
            offset += ci;
            let part = conv3d(s, w, None, ConvOptions::new([1; 3], [0; 3], [1; 3], 1));
            let part = upsample_stage(part, k, [z, y, x]);
            acc = Some(match acc {
                Some(a) => a + part,
                None => part,
            });
        }
        assert_eq!(
            offset, total,
            "LssFpn3d: stage channels must sum to the conv input"
        );
        let mut v = acc.expect("LssFpn3d: at least one stage");
        if let Some(b) = &conv.bias {
            v = v + b.val().reshape([1, out_c, 1, 1, 1]);
        }
        let v = match &self.conv.bn {
            Some(bn) => crate::common::batch_norm(bn, v),
            None => v,
        };
        self.conv.act.apply(v)
    }
}

/// Brings stage `k` to the finest size `[z, y, x]`: official `nn.Upsample(scale_factor=2^k)`
/// (up1 = x2, up2 = x4), then a second trilinear resize only where that misses the finest size
/// (odd grids). One direct resize differs from the two-step one there (parity_resnet3d_fpn3d,
/// odd sizes).
fn upsample_stage(s: Tensor<5>, k: usize, size: [usize; 3]) -> Tensor<5> {
    let [_, _, sz, sy, sx] = s.dims();
    if [sz, sy, sx] == size {
        return s;
    }
    let f = 1usize << k;
    let scaled = [sz * f, sy * f, sx * f];
    let s = trilinear(s, scaled, true);
    if scaled == size {
        s
    } else {
        trilinear(s, size, true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn resize_matrices_are_partitions_of_unity() {
        for (input, output, ac) in [(4, 16, true), (5, 3, true), (4, 7, false), (1, 3, true)] {
            let m = linear_resize_matrix(input, output, ac);
            for o in 0..output {
                let sum: f32 = (0..input).map(|i| m[i * output + o]).sum();
                assert!(
                    (sum - 1.0).abs() < 1e-6,
                    "{input}->{output} column {o}: {sum}"
                );
            }
        }
        // align_corners keeps the end samples
        let m = linear_resize_matrix(4, 7, true);
        assert_eq!((m[0], m[3 * 7 + 6]), (1.0, 1.0));
    }

    #[test]
    fn both_trilinear_forms_agree() {
        let d = Device::flex();
        let x = Tensor::<5>::random(
            [2, 3, 4, 5, 6],
            burn::tensor::Distribution::Normal(0.0, 1.0),
            &d,
        );
        for (size, ac) in [
            ([8, 10, 12], true),
            ([16, 20, 24], true),
            ([7, 9, 11], true),
            ([8, 10, 12], false),
        ] {
            let a = trilinear_bilinear(x.clone(), size, ac);
            let b = trilinear_matmul(x.clone(), size, ac);
            let diff = (a - b).abs().max().into_scalar::<f32>();
            assert!(diff < 1e-5, "{size:?} align_corners {ac}: {diff}");
        }
    }

    #[test]
    fn the_matmul_form_computes_in_the_input_type() {
        // an f16 volume (`--precision f16`) stays f16 and close to the f32 result
        let d = Device::flex();
        let x = Tensor::<5>::random([1, 2, 2, 3, 4], burn::tensor::Distribution::Default, &d);
        let want = trilinear_matmul(x.clone(), [4, 6, 8], true);
        let half = trilinear_matmul(x.cast(burn::tensor::FloatDType::F16), [4, 6, 8], true);
        assert_eq!(half.dtype(), burn::tensor::DType::F16);
        let diff = (half.cast(burn::tensor::FloatDType::F32) - want)
            .abs()
            .max()
            .into_scalar::<f32>();
        assert!(diff < 2e-3, "f16 trilinear off by {diff}");
    }

    #[test]
    fn trilinear_align_corners_matches_hand_computation() {
        let d = Device::flex();
        // [1, 1, 2, 2, 2] with values v(z, y, x) = 4z + 2y + x, upsampled to 3x3x3 with
        // align_corners=True: output coordinates are 0, 0.5, 1 on each axis and the function is
        // linear, so out(k, j, i) = 4(k/2) + 2(j/2) + i/2 = 2k + j + i/2.
        let x = Tensor::<5>::from_data(
            TensorData::new(
                (0..8).map(|v| v as f32).collect::<Vec<_>>(),
                [1, 1, 2, 2, 2],
            ),
            &d,
        );
        let out = trilinear(x, [3, 3, 3], true);
        assert_eq!(out.dims(), [1, 1, 3, 3, 3]);
        let v: Vec<f32> = out.into_data().try_into_vec().expect("f32");
        for k in 0..3 {
            for j in 0..3 {
                for i in 0..3 {
                    let e = 2.0 * k as f32 + j as f32 + 0.5 * i as f32;
                    let got = v[(k * 3 + j) * 3 + i];
                    assert!((got - e).abs() < 1e-5, "({k},{j},{i}): {got} vs {e}");
                }
            }
        }
    }

    #[test]
    fn trilinear_nonlinear_corner_case() {
        // 1x1x2x2x2 with a single 1 at (1, 1, 1) -> 3x3x3: the centre gets 1/8, the far corner 1.
        let d = Device::flex();
        let mut data = vec![0.0f32; 8];
        data[7] = 1.0;
        let x = Tensor::<5>::from_data(TensorData::new(data, [1, 1, 2, 2, 2]), &d);
        let v: Vec<f32> = trilinear(x, [3, 3, 3], true)
            .into_data()
            .try_into_vec()
            .expect("f32");
        assert!((v[13] - 0.125).abs() < 1e-6);
        assert!((v[26] - 1.0).abs() < 1e-6);
        assert!((v[0]).abs() < 1e-6);
        assert!((v[14] - 0.25).abs() < 1e-6); // (1, 1, 2): 0.5 * 0.5 * 1
    }

    #[test]
    fn neck_shapes_and_count() {
        let d = Device::flex();
        assert_eq!(
            count_params(&LssFpn3dConfig::new(448, 64).init(&d)).learnable,
            28_800
        );
        let neck = LssFpn3dConfig::new(28, 4).init(&d);
        let out = neck.forward(vec![
            Tensor::zeros([2, 4, 4, 8, 8], &d),
            Tensor::zeros([2, 8, 2, 4, 4], &d),
            Tensor::zeros([2, 16, 1, 2, 2], &d),
        ]);
        assert_eq!(out.dims(), [2, 4, 4, 8, 8]);
    }
}
