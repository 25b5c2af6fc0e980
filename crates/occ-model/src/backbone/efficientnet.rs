//! EfficientNet image backbone as mmcls builds it (`EfficientNet(arch='b3', out_indices=(2,3,4,6))`):
//! TF-"SAME" padding (mmcv `Conv2dAdaptivePadding` = burn `PaddingConfig2d::Same`), BatchNorm
//! eps 1e-3, Swish, squeeze-excitation, and the B0 block table scaled by width/depth multipliers
//! (mmcls `model_scaling` / `make_divisible`). Frozen with eval-mode BN in ForecastOcc.
//!
//! Spec: official-spec.md §2.1 (architecture, per-block table), §12 (`img_backbone.*` keys).
//! Burn keys: `layers.{l}.Blocks.{b}.expand_conv.conv.weight`, ... (PytorchStore strips the enum
//! variant, so they equal the official `layers.{l}.{b}.expand_conv.conv.weight`).

use burn::nn::PaddingConfig2d;
use burn::prelude::*;

use crate::common::{Act, ConvModule2d, ConvModule2dSpec};

/// BatchNorm epsilon of mmcls EfficientNet.
pub const BN_EPS_MMCLS: f64 = 1e-3;

/// One group of blocks of equal output width in the B0 table (mmcls `layer_settings['b']`).
#[derive(Debug, Clone, Copy)]
struct GroupSpec {
    kernel: usize,
    out_channels: usize,
    stride: usize,
    expand: usize,
    repeats: usize,
}

const fn g(
    kernel: usize,
    out_channels: usize,
    stride: usize,
    expand: usize,
    repeats: usize,
) -> GroupSpec {
    GroupSpec {
        kernel,
        out_channels,
        stride,
        expand,
        repeats,
    }
}

/// Stem output channels of B0 (layer 0, 3x3 stride 2).
const B0_STEM_CHANNELS: usize = 32;
/// Output channels of the final 1x1 ConvModule of B0 (layer 6).
const B0_HEAD_CHANNELS: usize = 1280;
/// Squeeze-excitation ratio of mmcls (`se_ratio = 4`, times the expand ratio).
const SE_RATIO: usize = 4;

/// B0 layers 1..5; a group whose first stride is 1 is merged into its layer (mmcls merge rule).
const B0_LAYERS: [&[GroupSpec]; 5] = [
    &[g(3, 16, 1, 1, 1)],
    &[g(3, 24, 2, 6, 2)],
    &[g(5, 40, 2, 6, 2)],
    &[g(3, 80, 2, 6, 3), g(5, 112, 1, 6, 3)],
    &[g(5, 192, 2, 6, 4), g(3, 320, 1, 6, 1)],
];

/// mmcls `make_divisible(value, divisor, min_ratio=0.9)`.
pub fn make_divisible(value: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut new_value = (((value + d / 2.0) as usize) / divisor * divisor).max(divisor);
    if (new_value as f64) < 0.9 * value {
        new_value += divisor;
    }
    new_value
}

/// Derived per-block settings (official-spec.md §2.1 lists them as `(in, mid, out, k, sq)`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BlockSpec {
    /// Input channels.
    pub in_channels: usize,
    /// Expanded channels (`in * expand`).
    pub mid_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Depthwise kernel size.
    pub kernel: usize,
    /// Depthwise stride.
    pub stride: usize,
    /// Squeeze-excitation width.
    pub squeeze_channels: usize,
}

/// Configuration of [`EfficientNet`].
#[derive(Config, Debug)]
pub struct EfficientNetConfig {
    /// Width multiplier (b3: 1.2).
    #[config(default = 1.2)]
    pub width_mult: f64,
    /// Depth multiplier (b3: 1.4); repeats are `ceil(repeats * depth_mult)`.
    #[config(default = 1.4)]
    pub depth_mult: f64,
    /// Layer indices whose outputs are returned (0 = stem, 6 = final 1x1 conv).
    #[config(default = "vec![2, 3, 4, 6]")]
    pub out_indices: Vec<usize>,
    /// BatchNorm epsilon.
    #[config(default = 1e-3)]
    pub bn_eps: f64,
    /// Input image channels.
    #[config(default = 3)]
    pub in_channels: usize,
}

impl EfficientNetConfig {
    /// EfficientNet-B3 as used by ForecastOcc.
    pub fn b3() -> Self {
        Self::new()
    }

    /// Stem channels after width scaling.
    pub fn stem_channels(&self) -> usize {
        make_divisible(B0_STEM_CHANNELS as f64 * self.width_mult, 8)
    }

    /// Final 1x1 ConvModule channels after width scaling.
    pub fn head_channels(&self) -> usize {
        make_divisible(B0_HEAD_CHANNELS as f64 * self.width_mult, 8)
    }

    /// Per-layer block settings of layers 1..=5 after width and depth scaling.
    pub fn block_specs(&self) -> Vec<Vec<BlockSpec>> {
        let mut in_ch = self.stem_channels();
        B0_LAYERS
            .iter()
            .map(|groups| {
                let mut blocks = Vec::new();
                for grp in groups.iter() {
                    let out = make_divisible(grp.out_channels as f64 * self.width_mult, 8);
                    let repeats = ((grp.repeats as f64 * self.depth_mult).ceil() as usize).max(1);
                    for r in 0..repeats {
                        let mid = in_ch * grp.expand;
                        blocks.push(BlockSpec {
                            in_channels: in_ch,
                            mid_channels: mid,
                            out_channels: out,
                            kernel: grp.kernel,
                            stride: if r == 0 { grp.stride } else { 1 },
                            squeeze_channels: (mid / (grp.expand * SE_RATIO)).max(1),
                        });
                        in_ch = out;
                    }
                }
                blocks
            })
            .collect()
    }

    /// Output channels of every layer 0..=6.
    pub fn layer_channels(&self) -> Vec<usize> {
        let mut ch = vec![self.stem_channels()];
        ch.extend(
            self.block_specs()
                .iter()
                .map(|l| l.last().map_or(0, |b| b.out_channels)),
        );
        ch.push(self.head_channels());
        ch
    }

    /// Channels of the returned feature maps (in `out_indices` order).
    pub fn out_channels(&self) -> Vec<usize> {
        let ch = self.layer_channels();
        self.out_indices.iter().map(|&i| ch[i]).collect()
    }

    /// Output stride of every layer 0..=6.
    pub fn layer_strides(&self) -> Vec<usize> {
        let mut s = 2;
        let mut strides = vec![s];
        for layer in self.block_specs() {
            s *= layer.iter().map(|b| b.stride).product::<usize>();
            strides.push(s);
        }
        strides.push(s);
        strides
    }

    /// Builds the backbone.
    pub fn init(&self, device: &Device) -> EfficientNet {
        assert!(
            !self.out_indices.is_empty() && self.out_indices.iter().all(|&i| i <= 6),
            "EfficientNetConfig: out_indices must be in 0..=6 (got {:?})",
            self.out_indices
        );
        assert!(
            self.out_indices.windows(2).all(|w| w[0] < w[1]),
            "EfficientNetConfig: out_indices must be increasing (got {:?})",
            self.out_indices
        );
        let eps = Some(self.bn_eps);
        let same = PaddingConfig2d::Same;
        let stem =
            ConvModule2dSpec::new([self.in_channels, self.stem_channels()], 3, eps, Act::Swish)
                .stride(2)
                .padding(same.clone())
                .init(device);
        let mut layers = vec![EffLayer::Conv(stem)];
        let specs = self.block_specs();
        for layer in &specs {
            let blocks = layer
                .iter()
                .map(|b| InvertedResidual::new(b, self.bn_eps, device))
                .collect();
            layers.push(EffLayer::Blocks(blocks));
        }
        let last_in = specs
            .last()
            .and_then(|l| l.last())
            .map_or(0, |b| b.out_channels);
        let head = ConvModule2dSpec::new([last_in, self.head_channels()], 1, eps, Act::Swish)
            .padding(same)
            .init(device);
        layers.push(EffLayer::Conv(head));
        EfficientNet {
            layers,
            out_indices: self.out_indices.clone(),
        }
    }
}

/// One entry of `layers`: the stem / final ConvModule, or a list of inverted residual blocks.
// Seven entries per model: the size difference of the variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum EffLayer {
    /// Layers 0 and 6.
    Conv(ConvModule2d),
    /// Layers 1..=5.
    Blocks(Vec<InvertedResidual>),
}

/// mmcls `SELayer`: avg-pool -> 1x1 conv (+bias) -> Swish -> 1x1 conv (+bias) -> Sigmoid -> scale.
#[derive(Module, Debug)]
pub struct SeLayer {
    /// Squeeze conv `mid -> sq`.
    pub conv1: ConvModule2d,
    /// Excite conv `sq -> mid`.
    pub conv2: ConvModule2d,
}

impl SeLayer {
    /// # Shapes
    /// - `x`: `[n, c, h, w]` -> same
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let pooled = crate::common::spatial_mean(x.clone()); // [n, c, 1, 1]
        let gate = self.conv2.forward(self.conv1.forward(pooled));
        x * gate
    }
}

/// mmcls `InvertedResidual` (MBConv): expand -> depthwise -> SE -> linear -> (+ input).
#[derive(Module, Debug)]
pub struct InvertedResidual {
    /// 1x1 expansion ConvModule (absent when `mid == in`).
    pub expand_conv: Option<ConvModule2d>,
    /// Depthwise kxk ConvModule (TF-SAME padding).
    pub depthwise_conv: ConvModule2d,
    /// Squeeze-excitation.
    pub se: SeLayer,
    /// 1x1 projection ConvModule without activation.
    pub linear_conv: ConvModule2d,
    /// Residual connection iff stride 1 and `in == out`.
    pub with_residual: bool,
}

impl InvertedResidual {
    fn new(b: &BlockSpec, bn_eps: f64, device: &Device) -> Self {
        let eps = Some(bn_eps);
        let same = PaddingConfig2d::Same;
        let expand_conv = (b.mid_channels != b.in_channels).then(|| {
            ConvModule2dSpec::new([b.in_channels, b.mid_channels], 1, eps, Act::Swish)
                .padding(same.clone())
                .init(device)
        });
        let depthwise_conv =
            ConvModule2dSpec::new([b.mid_channels, b.mid_channels], b.kernel, eps, Act::Swish)
                .stride(b.stride)
                .groups(b.mid_channels)
                .padding(same.clone())
                .init(device);
        let se = SeLayer {
            conv1: ConvModule2dSpec::new([b.mid_channels, b.squeeze_channels], 1, None, Act::Swish)
                .init(device),
            conv2: ConvModule2dSpec::new(
                [b.squeeze_channels, b.mid_channels],
                1,
                None,
                Act::Sigmoid,
            )
            .init(device),
        };
        let linear_conv =
            ConvModule2dSpec::new([b.mid_channels, b.out_channels], 1, eps, Act::Identity)
                .padding(same)
                .init(device);
        Self {
            expand_conv,
            depthwise_conv,
            se,
            linear_conv,
            with_residual: b.stride == 1 && b.in_channels == b.out_channels,
        }
    }

    /// # Shapes
    /// - `x`: `[n, in, h, w]` -> `[n, out, ceil(h / s), ceil(w / s)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mut out = x.clone();
        if let Some(expand) = &self.expand_conv {
            out = expand.forward(out);
        }
        let out = self.depthwise_conv.forward(out);
        let out = self.se.forward(out);
        let out = self.linear_conv.forward(out);
        if self.with_residual { out + x } else { out }
    }
}

/// The EfficientNet backbone.
#[derive(Module, Debug)]
pub struct EfficientNet {
    /// Layers 0..=6 (official `layers.*`).
    pub layers: Vec<EffLayer>,
    /// Returned layer indices.
    pub out_indices: Vec<usize>,
}

/// Multi-scale backbone output.
#[derive(Debug, Clone)]
pub struct BackboneFeatures {
    /// One map per `out_indices` entry, finest first (b3: strides 4, 8, 16, 32).
    pub features: Vec<Tensor<4>>,
}

impl EfficientNet {
    /// # Shapes
    /// - `images`: `[n, 3, h, w]`
    /// - output `features[i]`: `[n, c_i, ceil(h / s_i), ceil(w / s_i)]` for the `out_indices`
    ///   (b3 at 256x704: 32x64x176, 48x32x88, 136x16x44, 1536x8x22)
    pub fn forward(&self, images: Tensor<4>) -> BackboneFeatures {
        let last = *self.out_indices.last().unwrap_or(&0);
        let mut x = images;
        let mut features = Vec::with_capacity(self.out_indices.len());
        for (i, layer) in self.layers.iter().enumerate().take(last + 1) {
            x = match layer {
                EffLayer::Conv(c) => c.forward(x),
                EffLayer::Blocks(blocks) => blocks.iter().fold(x, |x, b| b.forward(x)),
            };
            if self.out_indices.contains(&i) {
                features.push(x.clone());
            }
        }
        BackboneFeatures { features }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn b3_block_table_matches_the_spec() {
        let specs = EfficientNetConfig::b3().block_specs();
        let flat = |l: usize| -> Vec<(usize, usize, usize, usize, usize)> {
            specs[l - 1]
                .iter()
                .map(|b| {
                    (
                        b.in_channels,
                        b.mid_channels,
                        b.out_channels,
                        b.kernel,
                        b.squeeze_channels,
                    )
                })
                .collect()
        };
        assert_eq!(flat(1), vec![(40, 40, 24, 3, 10), (24, 24, 24, 3, 6)]);
        assert_eq!(
            flat(2),
            vec![
                (24, 144, 32, 3, 6),
                (32, 192, 32, 3, 8),
                (32, 192, 32, 3, 8)
            ]
        );
        assert_eq!(
            flat(3),
            vec![
                (32, 192, 48, 5, 8),
                (48, 288, 48, 5, 12),
                (48, 288, 48, 5, 12)
            ]
        );
        let l4 = flat(4);
        assert_eq!(l4.len(), 10);
        assert_eq!(l4[0], (48, 288, 96, 3, 12));
        assert_eq!(l4[5], (96, 576, 136, 5, 24));
        assert_eq!(l4[9], (136, 816, 136, 5, 34));
        let l5 = flat(5);
        assert_eq!(l5.len(), 8);
        assert_eq!(l5[0], (136, 816, 232, 5, 34));
        assert_eq!(l5[6], (232, 1392, 384, 3, 58));
        assert_eq!(l5[7], (384, 2304, 384, 3, 96));
        assert_eq!(
            EfficientNetConfig::b3().out_channels(),
            vec![32, 48, 136, 1536]
        );
        assert_eq!(
            EfficientNetConfig::b3().layer_strides(),
            vec![2, 2, 4, 8, 16, 32, 32]
        );
    }

    #[test]
    fn b3_has_the_official_parameter_count() {
        let net = EfficientNetConfig::b3().init(&Device::flex());
        assert_eq!(count_params(&net).learnable, 10_696_232);
    }

    #[test]
    fn tiny_backbone_shapes() {
        let d = Device::flex();
        let cfg = EfficientNetConfig::new()
            .with_width_mult(0.25)
            .with_depth_mult(0.3);
        let net = cfg.init(&d);
        let out = net.forward(Tensor::zeros([2, 3, 64, 128], &d));
        let ch = cfg.out_channels();
        let dims: Vec<[usize; 4]> = out.features.iter().map(|f| f.dims()).collect();
        assert_eq!(
            dims,
            vec![
                [2, ch[0], 16, 32],
                [2, ch[1], 8, 16],
                [2, ch[2], 4, 8],
                [2, ch[3], 2, 4]
            ]
        );
    }

    #[test]
    #[should_panic = "out_indices must be in 0..=6"]
    fn rejects_bad_out_index() {
        EfficientNetConfig::new()
            .with_out_indices(vec![7])
            .init(&Device::flex());
    }
}
