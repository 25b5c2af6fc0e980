//! BEVDet `CustomResNet3D` of `BasicBlock3D`s: conv3x3x3(stride)-BN-ReLU, conv3x3x3-BN, + identity
//! or downsample (the first block of every stage always has a `downsample` ConvModule, even when
//! shape is unchanged), ReLU. Used for `pre_process_net` and `img_bev_encoder_backbone`.
//!
//! Spec: official-spec.md §6.1, §12 (`layers.{stage}.{block}.{conv1,conv2,downsample}.{conv,bn}`,
//! identical in burn).

use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::common::{Act, ConvModule3d};

/// BatchNorm3d epsilon of the 3D blocks.
const BN_EPS_3D: f64 = 1e-5;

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
                        BasicBlock3d::new(i, cout, stride, b == 0, device)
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

/// `CustomResNet3D`.
#[derive(Module, Debug)]
pub struct CustomResNet3d {
    /// Stages of blocks.
    pub layers: Vec<Vec<BasicBlock3d>>,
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
}
