//! BEVDepth/BEVStereo `DepthNet`: camera-aware (27-value MLP input, BN1d) SE gates on a reduced
//! feature map, a context branch (64 ch) and a depth branch fused with the stereo cost volume
//! (`cost_volumn_net`, official spelling), three BasicBlocks, ASPP and a 1x1 conv to the depth bins.
//!
//! Spec: official-spec.md §5.3 (DepthNet), §5.4 (cost volume input), §12
//! (`img_view_transformer.depth_net.*`). Import remaps: `reduce_conv.{0,1}` -> `reduce_conv.{conv,bn}`,
//! `cost_volumn_net.{0,1,2,3}` -> `cost_volumn_net.{conv1,bn1,conv2,bn2}`, `depth_conv.{0,1,2}` ->
//! `depth_conv.blocks.{0,1,2}`, `depth_conv.3` -> `depth_conv.aspp`, `depth_conv.4` ->
//! `depth_conv.out_conv`, `aspp.global_avg_pool.{1,2}` -> `aspp.global_avg_pool.{conv,bn}`.
//!
//! Every conv + BN (+ ReLU, + residual) goes through [`Ops::conv2d`], so the compiled CPU engine
//! runs them folded ([`crate::ops`]).

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{
    BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig, PaddingConfig2d,
};
use burn::prelude::*;
use burn::tensor::activation::{relu, sigmoid, softmax};

use crate::common::{Act, ConvModule2d, ConvModule2dSpec};
use crate::ops::{Ops, Stock};

/// Length of the camera-parameter vector fed to the DepthNet MLPs.
pub const MLP_INPUT_DIM: usize = 27;

/// Configuration of [`DepthNet`].
#[derive(Config, Debug)]
pub struct DepthNetConfig {
    /// Input (neck) channels.
    #[config(default = 256)]
    pub in_channels: usize,
    /// Reduced width.
    #[config(default = 256)]
    pub mid_channels: usize,
    /// Context channels (lifted features).
    #[config(default = 64)]
    pub context_channels: usize,
    /// Depth bins.
    #[config(default = 88)]
    pub depth_channels: usize,
    /// ASPP branch width.
    #[config(default = 96)]
    pub aspp_mid_channels: usize,
    /// ASPP dilations of the three 3x3 branches.
    #[config(default = "vec![6, 12, 18]")]
    pub aspp_dilations: Vec<usize>,
    /// ASPP output dropout (train only).
    #[config(default = 0.5)]
    pub aspp_dropout: f64,
    /// Use the stereo cost volume branch.
    #[config(default = true)]
    pub stereo: bool,
}

/// BEVDepth `Mlp`: Linear, ReLU, Linear.
#[derive(Module, Debug)]
pub struct Mlp {
    /// `27 -> mid`.
    pub fc1: Linear,
    /// `mid -> mid`.
    pub fc2: Linear,
}

/// BEVDepth `SELayer` gate driven by the camera MLP.
#[derive(Module, Debug)]
pub struct SeGate {
    /// 1x1 conv with bias.
    pub conv_reduce: Conv2d,
    /// 1x1 conv with bias.
    pub conv_expand: Conv2d,
}

impl SeGate {
    /// # Shapes
    /// - `x`: `[n, c, h, w]`, `x_se`: `[n, c, 1, 1]` -> `[n, c, h, w]`
    pub fn forward(&self, x: Tensor<4>, x_se: Tensor<4>) -> Tensor<4> {
        let g = self
            .conv_expand
            .forward(relu(self.conv_reduce.forward(x_se)));
        x * sigmoid(g)
    }
}

/// `cost_volumn_net`: Conv3x3 s2 (+bias), BN, Conv3x3 s2 (+bias), BN (no ReLU).
#[derive(Module, Debug)]
pub struct CostVolumeNet {
    /// Official index 0.
    pub conv1: Conv2d,
    /// Official index 1.
    pub bn1: BatchNorm,
    /// Official index 2.
    pub conv2: Conv2d,
    /// Official index 3.
    pub bn2: BatchNorm,
}

/// mmdet `BasicBlock` (conv3x3-BN-ReLU, conv3x3-BN, + identity / downsample, ReLU).
#[derive(Module, Debug)]
pub struct BasicBlock2d {
    /// First conv (no bias).
    pub conv1: Conv2d,
    /// First BN.
    pub bn1: BatchNorm,
    /// Second conv (no bias).
    pub conv2: Conv2d,
    /// Second BN.
    pub bn2: BatchNorm,
    /// 1x1 conv with bias when `in != out`.
    pub downsample: Option<Conv2d>,
}

impl BasicBlock2d {
    fn new(cin: usize, cout: usize, device: &Device) -> Self {
        let conv3 = |a, b| {
            Conv2dConfig::new([a, b], [3, 3])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .with_bias(false)
                .init(device)
        };
        Self {
            conv1: conv3(cin, cout),
            bn1: BatchNormConfig::new(cout).init(device),
            conv2: conv3(cout, cout),
            bn2: BatchNormConfig::new(cout).init(device),
            downsample: (cin != cout).then(|| Conv2dConfig::new([cin, cout], [1, 1]).init(device)),
        }
    }

    /// # Shapes
    /// - `x`: `[n, in, h, w]` -> `[n, out, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_with(&Stock, x)
    }

    /// [`Self::forward`] on `ops`.
    pub fn forward_with(&self, ops: &impl Ops, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(ds) => ops.conv2d(ds, None, Act::Identity, x.clone(), None),
            None => x.clone(),
        };
        let y = ops.conv2d(&self.conv1, Some(&self.bn1), Act::Relu, x, None);
        ops.conv2d(&self.conv2, Some(&self.bn2), Act::Relu, y, Some(identity))
    }
}

/// One ASPP branch (`atrous_conv` no bias + `bn` + ReLU).
#[derive(Module, Debug)]
pub struct AsppBranch {
    /// Dilated conv.
    pub atrous_conv: Conv2d,
    /// BN.
    pub bn: BatchNorm,
}

/// Image-pool branch (avg-pool, 1x1 conv no bias, BN, ReLU, broadcast back).
#[derive(Module, Debug)]
pub struct GlobalPoolBranch {
    /// Official index 1.
    pub conv: Conv2d,
    /// Official index 2.
    pub bn: BatchNorm,
}

/// BEVDepth `ASPP`.
#[derive(Module, Debug)]
pub struct Aspp {
    /// 1x1 branch.
    pub aspp1: AsppBranch,
    /// Dilation 6.
    pub aspp2: AsppBranch,
    /// Dilation 12.
    pub aspp3: AsppBranch,
    /// Dilation 18.
    pub aspp4: AsppBranch,
    /// Image pooling.
    pub global_avg_pool: GlobalPoolBranch,
    /// `5 * mid -> in` 1x1 conv (no bias).
    pub conv1: Conv2d,
    /// BN after `conv1`.
    pub bn1: BatchNorm,
    /// Dropout 0.5 (train only).
    pub dropout: Dropout,
}

impl Aspp {
    fn new(cin: usize, mid: usize, dilations: &[usize], dropout: f64, device: &Device) -> Self {
        assert!(
            dilations.len() == 3,
            "DepthNetConfig: aspp_dilations needs 3 entries (got {dilations:?})"
        );
        let branch = |k: usize, dil: usize| AsppBranch {
            atrous_conv: Conv2dConfig::new([cin, mid], [k, k])
                .with_dilation([dil, dil])
                .with_padding(if k == 1 {
                    PaddingConfig2d::Valid
                } else {
                    PaddingConfig2d::Explicit(dil, dil, dil, dil)
                })
                .with_bias(false)
                .init(device),
            bn: BatchNormConfig::new(mid).init(device),
        };
        Self {
            aspp1: branch(1, 1),
            aspp2: branch(3, dilations[0]),
            aspp3: branch(3, dilations[1]),
            aspp4: branch(3, dilations[2]),
            global_avg_pool: GlobalPoolBranch {
                conv: Conv2dConfig::new([cin, mid], [1, 1])
                    .with_bias(false)
                    .init(device),
                bn: BatchNormConfig::new(mid).init(device),
            },
            conv1: Conv2dConfig::new([5 * mid, cin], [1, 1])
                .with_bias(false)
                .init(device),
            bn1: BatchNormConfig::new(cin).init(device),
            dropout: DropoutConfig::new(dropout).init(),
        }
    }

    /// # Shapes
    /// - `x`: `[n, c, h, w]` -> `[n, c, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.forward_with(&Stock, x)
    }

    /// [`Self::forward`] on `ops`.
    pub fn forward_with(&self, ops: &impl Ops, x: Tensor<4>) -> Tensor<4> {
        let [n, _, h, w] = x.dims();
        let br = |b: &AsppBranch, x: Tensor<4>| {
            ops.conv2d(&b.atrous_conv, Some(&b.bn), Act::Relu, x, None)
        };
        let x1 = br(&self.aspp1, x.clone());
        let x2 = br(&self.aspp2, x.clone());
        let x3 = br(&self.aspp3, x.clone());
        let x4 = br(&self.aspp4, x.clone());
        let pooled = crate::common::spatial_mean(x); // [n, c, 1, 1]
        let gp = &self.global_avg_pool;
        let x5 = ops.conv2d(&gp.conv, Some(&gp.bn), Act::Relu, pooled, None);
        let [_, mid, _, _] = x5.dims();
        // bilinear align_corners=True upsampling of a 1x1 map = broadcast
        let x5 = x5.expand([n, mid, h, w]);
        let y = Tensor::cat(vec![x1, x2, x3, x4, x5], 1);
        let y = ops.conv2d(&self.conv1, Some(&self.bn1), Act::Relu, y, None);
        self.dropout.forward(y)
    }
}

/// `depth_conv`: BasicBlock(in -> mid, 1x1 downsample with bias), 2 BasicBlocks, ASPP, 1x1 conv.
#[derive(Module, Debug)]
pub struct DepthConv {
    /// Official indices 0..=2.
    pub blocks: Vec<BasicBlock2d>,
    /// Official index 3.
    pub aspp: Aspp,
    /// Official index 4: `mid -> depth` 1x1 conv with bias.
    pub out_conv: Conv2d,
}

/// The DepthNet.
#[derive(Module, Debug)]
pub struct DepthNet {
    /// Conv3x3 (+bias) + BN + ReLU.
    pub reduce_conv: ConvModule2d,
    /// 1x1 conv `mid -> context` (+bias).
    pub context_conv: Conv2d,
    /// BatchNorm1d over the 27 camera values.
    pub bn: BatchNorm,
    /// Depth-branch camera MLP.
    pub depth_mlp: Mlp,
    /// Depth-branch SE gate.
    pub depth_se: SeGate,
    /// Context-branch camera MLP.
    pub context_mlp: Mlp,
    /// Context-branch SE gate.
    pub context_se: SeGate,
    /// Cost-volume downsampling (stereo only).
    pub cost_volumn_net: Option<CostVolumeNet>,
    /// Depth head.
    pub depth_conv: DepthConv,
}

/// DepthNet output.
#[derive(Debug, Clone)]
pub struct DepthNetOutput {
    /// Softmax depth distribution `[n, d, h, w]`.
    pub depth: Tensor<4>,
    /// Context features `[n, c_ctx, h, w]`.
    pub context: Tensor<4>,
}

impl DepthNetConfig {
    /// Builds the DepthNet.
    pub fn init(&self, device: &Device) -> DepthNet {
        let mid = self.mid_channels;
        let mlp = || Mlp {
            fc1: LinearConfig::new(MLP_INPUT_DIM, mid).init(device),
            fc2: LinearConfig::new(mid, mid).init(device),
        };
        let se = || SeGate {
            conv_reduce: Conv2dConfig::new([mid, mid], [1, 1]).init(device),
            conv_expand: Conv2dConfig::new([mid, mid], [1, 1]).init(device),
        };
        let d = self.depth_channels;
        let cv_conv = || {
            Conv2dConfig::new([d, d], [3, 3])
                .with_stride([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(device)
        };
        let depth_in = if self.stereo { mid + d } else { mid };
        DepthNet {
            reduce_conv: ConvModule2dSpec::new([self.in_channels, mid], 3, Some(1e-5), Act::Relu)
                .padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .bias(true)
                .init(device),
            context_conv: Conv2dConfig::new([mid, self.context_channels], [1, 1]).init(device),
            bn: BatchNormConfig::new(MLP_INPUT_DIM).init(device),
            depth_mlp: mlp(),
            depth_se: se(),
            context_mlp: mlp(),
            context_se: se(),
            cost_volumn_net: self.stereo.then(|| CostVolumeNet {
                conv1: cv_conv(),
                bn1: BatchNormConfig::new(d).init(device),
                conv2: cv_conv(),
                bn2: BatchNormConfig::new(d).init(device),
            }),
            depth_conv: DepthConv {
                blocks: vec![
                    BasicBlock2d::new(depth_in, mid, device),
                    BasicBlock2d::new(mid, mid, device),
                    BasicBlock2d::new(mid, mid, device),
                ],
                aspp: Aspp::new(
                    mid,
                    self.aspp_mid_channels,
                    &self.aspp_dilations,
                    self.aspp_dropout,
                    device,
                ),
                out_conv: Conv2dConfig::new([mid, d], [1, 1]).init(device),
            },
        }
    }
}

impl DepthNet {
    /// # Shapes
    /// - `x`: `[n, in, h, w]` neck features; `mlp_input`: `[n, 27]`
    /// - `cost_volume`: `[n, d, 4h, 4w]` (stereo; zeros for forecast features), ignored without
    ///   stereo
    /// - output: depth `[n, d, h, w]` (softmax), context `[n, c_ctx, h, w]`
    pub fn forward(
        &self,
        x: Tensor<4>,
        mlp_input: Tensor<2>,
        cost_volume: Option<Tensor<4>>,
    ) -> DepthNetOutput {
        self.forward_with(&Stock, x, mlp_input, cost_volume)
    }

    /// [`Self::forward`] on `ops`.
    pub fn forward_with(
        &self,
        ops: &impl Ops,
        x: Tensor<4>,
        mlp_input: Tensor<2>,
        cost_volume: Option<Tensor<4>>,
    ) -> DepthNetOutput {
        let [n, _] = mlp_input.dims();
        let m = crate::common::batch_norm(&self.bn, mlp_input); // [n, 27]
        let x = self.reduce_conv.forward_with(ops, x);
        let mlp = |p: &Mlp, m: Tensor<2>| -> Tensor<4> {
            let y = p.fc2.forward(relu(p.fc1.forward(m)));
            let [_, c] = y.dims();
            y.reshape([n, c, 1, 1])
        };
        let context_se = mlp(&self.context_mlp, m.clone());
        let context = ops.conv2d(
            &self.context_conv,
            None,
            Act::Identity,
            self.context_se.forward(x.clone(), context_se),
            None,
        );
        let depth_se = mlp(&self.depth_mlp, m);
        let mut depth = self.depth_se.forward(x, depth_se);
        if let Some(cvn) = &self.cost_volumn_net {
            let cv = cost_volume.expect("DepthNet: the stereo branch needs a cost volume");
            let cv = ops.conv2d(&cvn.conv1, Some(&cvn.bn1), Act::Identity, cv, None);
            let cv = ops.conv2d(&cvn.conv2, Some(&cvn.bn2), Act::Identity, cv, None);
            depth = Tensor::cat(vec![depth, cv], 1);
        }
        let dc = &self.depth_conv;
        let depth = dc.blocks.iter().fold(depth, |y, b| b.forward_with(ops, y));
        let depth = ops.conv2d(
            &dc.out_conv,
            None,
            Act::Identity,
            dc.aspp.forward_with(ops, depth),
            None,
        );
        DepthNetOutput {
            depth: softmax(depth, 1),
            context,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn official_depth_net_parameter_count() {
        let net = DepthNetConfig::new().init(&Device::flex());
        assert_eq!(count_params(&net).learnable, 5_848_862);
    }

    #[test]
    fn tiny_depth_net_shapes() {
        let d = Device::flex();
        let net = DepthNetConfig::new()
            .with_in_channels(16)
            .with_mid_channels(16)
            .with_context_channels(8)
            .with_depth_channels(6)
            .with_aspp_mid_channels(8)
            .with_aspp_dilations(vec![1, 2, 3])
            .init(&d);
        let out = net.forward(
            Tensor::zeros([2, 16, 4, 8], &d),
            Tensor::zeros([2, MLP_INPUT_DIM], &d),
            Some(Tensor::zeros([2, 6, 16, 32], &d)),
        );
        assert_eq!(out.depth.dims(), [2, 6, 4, 8]);
        assert_eq!(out.context.dims(), [2, 8, 4, 8]);
    }
}
