//! BEVDet `CustomResNet3D`, built of one of two residual block kinds ([`Block3dKind`]):
//!
//! - **`BasicBlock3D`** (official code, official-spec.md §6.1): conv3x3x3(stride)-BN-ReLU,
//!   conv3x3x3-BN, + identity or downsample (the first block of every stage always has a
//!   `downsample` ConvModule, even when shape is unchanged), ReLU.
//! - **`Bottleneck3D`** (the paper's 3D encoder, official-spec.md §11 row 3): a standard ResNet
//!   bottleneck, 1x1x1 reduce-BN-ReLU, 3x3x3(stride)-BN-ReLU, 1x1x1 expand-BN, + identity or a
//!   1x1x1(stride)-BN `downsample` where the shape changes, ReLU. The paper gives no expansion;
//!   we use ResNet's 4 with `mid = out / 4`, so that the *stage outputs* are the paper's
//!   64 / 128 / 256 channels (BEVDet's 2D `CustomResNet` with `block_type='BottleNeck'` makes the
//!   same choice: `Bottleneck(in, out // 4)`). The stride sits on the 3x3x3 conv (torchvision
//!   "ResNet v1.5", mmdet `style='pytorch'`).
//!
//! Used for `pre_process_net` and `img_bev_encoder_backbone`.
//!
//! Spec: official-spec.md §6.1, §11 row 3, §12
//! (`layers.{stage}.{block}.{conv1,conv2,downsample}.{conv,bn}`; the [`Block3d`] enum variant is
//! dropped from the path by `import`, so the burn layout is identical).

use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::common::{Act, ConvModule3d};

/// BatchNorm3d epsilon of the 3D blocks.
const BN_EPS_3D: f64 = 1e-5;

/// Default bottleneck expansion (ResNet's 4): `mid = out / 4`.
pub const BOTTLENECK_EXPANSION: usize = 4;

/// Residual block kind of a [`CustomResNet3d`].
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum Block3dKind {
    /// `BasicBlock3D`: two 3x3x3 convs (official code).
    Basic,
    /// `Bottleneck3D`: 1x1x1 reduce, 3x3x3, 1x1x1 expand (paper, official-spec.md §11 row 3).
    Bottleneck,
}

/// Configuration of [`CustomResNet3d`].
#[derive(Config, Debug)]
pub struct CustomResNet3dConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels per stage.
    pub channels: Vec<usize>,
    /// Blocks per stage.
    pub num_blocks: Vec<usize>,
    /// Stride of the first block of each stage.
    pub strides: Vec<usize>,
    /// Residual block kind (official `Basic`, paper `Bottleneck`).
    #[config(default = "Block3dKind::Basic")]
    pub block: Block3dKind,
    /// Bottleneck width divisor: `mid = out / bottleneck_expansion` (unused by `Basic`).
    #[config(default = "BOTTLENECK_EXPANSION")]
    pub bottleneck_expansion: usize,
}

impl CustomResNet3dConfig {
    /// `pre_process_net`: one stage, one block `c -> c`, stride 1.
    pub fn pre_process(channels: usize) -> Self {
        Self::new(channels, vec![channels], vec![1], vec![1])
    }

    /// Official `img_bev_encoder_backbone`: `128 -> [64, 128, 256]`, blocks `[1, 2, 4]`,
    /// strides `[1, 2, 2]`.
    pub fn official_encoder() -> Self {
        Self::new(128, vec![64, 128, 256], vec![1, 2, 4], vec![1, 2, 2])
    }

    /// The paper's `img_bev_encoder_backbone` (official-spec.md §11 row 3): `128 -> [64, 128,
    /// 256]` of bottleneck blocks `[1, 2, 2]`, strides `[1, 2, 2]`, expansion 4.
    pub fn paper_encoder() -> Self {
        Self::new(128, vec![64, 128, 256], vec![1, 2, 2], vec![1, 2, 2])
            .with_block(Block3dKind::Bottleneck)
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> CustomResNet3d {
        let n = self.channels.len();
        assert!(
            n > 0 && self.num_blocks.len() == n && self.strides.len() == n,
            "CustomResNet3dConfig: channels, num_blocks and strides must have equal non-zero length"
        );
        assert!(
            self.num_blocks.iter().all(|&b| b > 0),
            "CustomResNet3dConfig: every stage needs a block"
        );
        if self.block == Block3dKind::Bottleneck {
            let e = self.bottleneck_expansion;
            assert!(
                e > 0 && self.channels.iter().all(|&c| c % e == 0 && c >= e),
                "CustomResNet3dConfig: bottleneck channels must be positive multiples of \
                 bottleneck_expansion {e} (got {:?})",
                self.channels
            );
        }
        let mut cin = self.in_channels;
        let layers = (0..n)
            .map(|s| {
                let cout = self.channels[s];
                let blocks = (0..self.num_blocks[s])
                    .map(|b| {
                        let (i, stride) = if b == 0 {
                            (cin, self.strides[s])
                        } else {
                            (cout, 1)
                        };
                        match self.block {
                            Block3dKind::Basic => {
                                Block3d::Basic(BasicBlock3d::new(i, cout, stride, b == 0, device))
                            }
                            Block3dKind::Bottleneck => Block3d::Bottleneck(Bottleneck3d::new(
                                i,
                                cout / self.bottleneck_expansion,
                                cout,
                                stride,
                                device,
                            )),
                        }
                    })
                    .collect();
                cin = cout;
                blocks
            })
            .collect();
        CustomResNet3d { layers }
    }
}

/// `BasicBlock3D`.
#[derive(Module, Debug)]
pub struct BasicBlock3d {
    /// Conv(stride) + BN + ReLU.
    pub conv1: ConvModule3d,
    /// Conv + BN.
    pub conv2: ConvModule3d,
    /// Conv(stride) + BN on the identity path (first block of a stage).
    pub downsample: Option<ConvModule3d>,
}

impl BasicBlock3d {
    fn new(cin: usize, cout: usize, stride: usize, with_downsample: bool, device: &Device) -> Self {
        let eps = Some(BN_EPS_3D);
        Self {
            conv1: ConvModule3d::new([cin, cout], 3, stride, false, eps, Act::Relu, device),
            conv2: ConvModule3d::new([cout, cout], 3, 1, false, eps, Act::Identity, device),
            downsample: with_downsample.then(|| {
                ConvModule3d::new([cin, cout], 3, stride, false, eps, Act::Identity, device)
            }),
        }
    }

    /// # Shapes
    /// - `x`: `[n, in, z, y, x]` -> `[n, out, ceil(z / s), ceil(y / s), ceil(x / s)]`
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let identity = match &self.downsample {
            Some(ds) => ds.forward(x.clone()),
            None => x.clone(),
        };
        relu(self.conv2.forward(self.conv1.forward(x)) + identity)
    }
}

/// `Bottleneck3D` (paper): 1x1x1 reduce, 3x3x3 (stride), 1x1x1 expand, each + BN (ReLU after
/// the first two), + identity or downsample, ReLU.
#[derive(Module, Debug)]
pub struct Bottleneck3d {
    /// 1x1x1 `in -> mid` + BN + ReLU.
    pub conv1: ConvModule3d,
    /// 3x3x3 (stride) `mid -> mid` + BN + ReLU.
    pub conv2: ConvModule3d,
    /// 1x1x1 `mid -> out` + BN.
    pub conv3: ConvModule3d,
    /// 1x1x1 (stride) `in -> out` + BN, present iff `in != out` or `stride != 1`.
    pub downsample: Option<ConvModule3d>,
}

impl Bottleneck3d {
    fn new(cin: usize, mid: usize, cout: usize, stride: usize, device: &Device) -> Self {
        let eps = Some(BN_EPS_3D);
        Self {
            conv1: ConvModule3d::new([cin, mid], 1, 1, false, eps, Act::Relu, device),
            conv2: ConvModule3d::new([mid, mid], 3, stride, false, eps, Act::Relu, device),
            conv3: ConvModule3d::new([mid, cout], 1, 1, false, eps, Act::Identity, device),
            downsample: (cin != cout || stride != 1).then(|| {
                ConvModule3d::new([cin, cout], 1, stride, false, eps, Act::Identity, device)
            }),
        }
    }

    /// # Shapes
    /// - `x`: `[n, in, z, y, x]` -> `[n, out, ceil(z / s), ceil(y / s), ceil(x / s)]`
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        let identity = match &self.downsample {
            Some(ds) => ds.forward(x.clone()),
            None => x.clone(),
        };
        let y = self.conv1.forward(x);
        let y = self.conv2.forward(y);
        relu(self.conv3.forward(y) + identity)
    }
}

/// One residual block of either kind.
// At most a handful of blocks per network: the size difference of the variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Block3d {
    /// `BasicBlock3D`.
    Basic(BasicBlock3d),
    /// `Bottleneck3D`.
    Bottleneck(Bottleneck3d),
}

impl Block3d {
    /// # Shapes
    /// - `x`: `[n, in, z, y, x]` -> `[n, out, ceil(z / s), ceil(y / s), ceil(x / s)]`
    pub fn forward(&self, x: Tensor<5>) -> Tensor<5> {
        match self {
            Self::Basic(b) => b.forward(x),
            Self::Bottleneck(b) => b.forward(x),
        }
    }
}

/// `CustomResNet3D`.
#[derive(Module, Debug)]
pub struct CustomResNet3d {
    /// Stages of blocks.
    pub layers: Vec<Vec<Block3d>>,
}

/// Per-stage outputs, finest first.
#[derive(Debug, Clone)]
pub struct StageFeatures {
    /// One volume per stage.
    pub stages: Vec<Tensor<5>>,
}

impl CustomResNet3d {
    /// # Shapes
    /// - `x`: `[n, in, z, y, x]`
    /// - output stage `i`: `[n, channels[i], z / S_i, y / S_i, x / S_i]` (`S_i` = product of strides)
    pub fn forward(&self, x: Tensor<5>) -> StageFeatures {
        let mut x = x;
        let mut stages = Vec::with_capacity(self.layers.len());
        for stage in &self.layers {
            x = stage.iter().fold(x, |x, b| b.forward(x));
            stages.push(x.clone());
        }
        StageFeatures { stages }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn official_parameter_counts() {
        let d = Device::flex();
        assert_eq!(
            count_params(&CustomResNet3dConfig::pre_process(64).init(&d)).learnable,
            332_160
        );
        assert_eq!(
            count_params(&CustomResNet3dConfig::official_encoder().init(&d)).learnable,
            16_484_480
        );
    }

    #[test]
    fn tiny_encoder_stage_shapes() {
        let d = Device::flex();
        let net =
            CustomResNet3dConfig::new(8, vec![4, 8, 16], vec![1, 2, 1], vec![1, 2, 2]).init(&d);
        let out = net.forward(Tensor::zeros([2, 8, 4, 8, 8], &d));
        let dims: Vec<[usize; 5]> = out.stages.iter().map(|s| s.dims()).collect();
        assert_eq!(
            dims,
            vec![[2, 4, 4, 8, 8], [2, 8, 2, 4, 4], [2, 16, 1, 2, 2]]
        );
    }

    /// Learnable parameters of one bias-free conv `k^3` + BatchNorm (gamma, beta).
    fn conv_bn(cin: usize, cout: usize, k: usize) -> usize {
        cin * cout * k * k * k + 2 * cout
    }

    /// Hand formula of a `Bottleneck3D`.
    fn bottleneck_params(cin: usize, cout: usize, stride: usize) -> usize {
        let mid = cout / BOTTLENECK_EXPANSION;
        let ds = if cin != cout || stride != 1 {
            conv_bn(cin, cout, 1)
        } else {
            0
        };
        conv_bn(cin, mid, 1) + conv_bn(mid, mid, 3) + conv_bn(mid, cout, 1) + ds
    }

    #[test]
    fn bottleneck_parameter_counts_match_formula() {
        let d = Device::flex();
        // One block with and one without a downsample branch.
        for (cin, cout, stride) in [(128, 64, 1), (64, 64, 1), (64, 128, 2)] {
            let b = Bottleneck3d::new(cin, cout / BOTTLENECK_EXPANSION, cout, stride, &d);
            assert_eq!(b.downsample.is_some(), cin != cout || stride != 1);
            assert_eq!(
                count_params(&b).learnable,
                bottleneck_params(cin, cout, stride),
                "{cin}->{cout} s{stride}"
            );
        }
        // 128->64 (mid 16): 128*16+32 + 16*16*27+32 + 16*64+128 + 128*64+128 = 18,496.
        assert_eq!(bottleneck_params(128, 64, 1), 18_496);
        let paper = CustomResNet3dConfig::paper_encoder();
        let expected = bottleneck_params(128, 64, 1)
            + bottleneck_params(64, 128, 2)
            + bottleneck_params(128, 128, 1)
            + bottleneck_params(128, 256, 2)
            + bottleneck_params(256, 256, 1);
        assert_eq!(count_params(&paper.init(&d)).learnable, expected);
    }

    #[test]
    fn paper_encoder_stage_shapes() {
        let d = Device::flex();
        let net = CustomResNet3dConfig::paper_encoder().init(&d);
        let kinds: Vec<usize> = net.layers.iter().map(Vec::len).collect();
        assert_eq!(kinds, vec![1, 2, 2]);
        assert!(
            net.layers
                .iter()
                .flatten()
                .all(|b| matches!(b, Block3d::Bottleneck(_)))
        );
        // Official 16x200x200 grid scaled down: 4x8x8 -> 4x8x8, 2x4x4, 1x2x2.
        let out = net.forward(Tensor::zeros([1, 128, 4, 8, 8], &d));
        let dims: Vec<[usize; 5]> = out.stages.iter().map(|s| s.dims()).collect();
        assert_eq!(
            dims,
            vec![[1, 64, 4, 8, 8], [1, 128, 2, 4, 4], [1, 256, 1, 2, 2]]
        );
    }

    #[test]
    #[should_panic = "positive multiples of bottleneck_expansion"]
    fn bottleneck_rejects_indivisible_channels() {
        CustomResNet3dConfig::new(8, vec![6], vec![1], vec![1])
            .with_block(Block3dKind::Bottleneck)
            .init(&Device::flex());
    }
}
