//! BEVDet `LSSFPN3D`: trilinear (align_corners=True) upsampling of stage `k` by `2^k` (official
//! `up1` x2, `up2` x4) and, where that misses the finest size (odd grids), a second trilinear
//! resize to it; concatenation, 1x1x1 Conv3d (no bias) + BN3d + ReLU (computed without the
//! concatenation, see [`LssFpn3d::forward`]). Trilinear is two separable
//! bilinear passes (burn has no 5-D interpolate; see burn-notes.md §2).
//!
//! Spec: official-spec.md §6.2, §12 (`img_bev_encoder_neck.conv.{conv,bn}`).

use burn::prelude::*;
use burn::tensor::module::{conv3d, interpolate};
use burn::tensor::ops::{ConvOptions, InterpolateMode, InterpolateOptions};

use crate::common::{Act, ConvModule3d};

/// Trilinear resize of `[n, c, d, h, w]` to `[n, c, od, oh, ow]` (PyTorch `F.interpolate(mode=
/// "trilinear", align_corners=...)`), as a bilinear pass over `(h, w)` then one over `(d, h*w)`.
pub fn trilinear(x: Tensor<5>, size: [usize; 3], align_corners: bool) -> Tensor<5> {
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
