//! How a model runs at inference: the compiled CPU engine, and the one place that chooses it.
//!
//! - [`CpuForecastOcc`] ([`ForecastOcc::compile_cpu`]) owns the model's weights folded for the
//!   CPU kernels ([`crate::kernels`]), folded once: the EfficientNet, the DepthNet's conv + BN
//!   pairs, and the whole 3D half (`pre_process_net`, the 3D encoder and FPN, the head, with
//!   their Winograd transforms). The stereo cost volume and the attention run fused on the
//!   weights as they are. It implements the model's seam ([`crate::ops`]), so the model's own
//!   forwards, with their slot assembly, run on it unchanged; its 3D half assembles the slots on
//!   channels-last volumes ([`occ3d`]).
//! - [`Engine`] is a model with the implementation chosen for it: [`KernelMode::Fast`] (the
//!   kernels, Winograd for the stride-1 3x3x3 convolutions), [`KernelMode::Direct`] (the kernels,
//!   every 3D convolution direct) or [`KernelMode::Stock`] (burn's ops). The CPU engine is built
//!   only on a flex device without autodiff; on any other device the engine runs the stock ops.
//!   `predict`, `stream` and `bench` run through it (`--kernels`).
//!
//! Outputs of the engine and of the stock forward differ by float rounding only (other
//! summation orders, BN folded into the weights): `engine::tests` bound that difference for the
//! whole model, both lifting modes and both forward modes, and `kernels::tests` per kernel.
//!
//! Spec: official-spec.md §1 (data flow), §1.7 (lifting), §1.8 (3D fusion); burn-notes.md §1.1
//! (why the kernels exist).

use std::collections::HashMap;
use std::str::FromStr;

use burn::module::ParamId;
use burn::nn::BatchNorm;
use burn::nn::attention::MultiHeadAttention;
use burn::nn::conv::Conv2d;
use burn::prelude::*;

use crate::common::Act;
use crate::current::CurrentOutput;
use crate::forecastocc::{
    EncodedFrames, EncodedImages, ForecastOcc, ForecastOccInput, ForecastOccOutput, ForwardMode,
    Lifted, SampleGeometry, StageTimes,
};
use crate::kernels::conv2d::FoldedConv2d;
use crate::kernels::efficientnet::FoldedEfficientNet;
use crate::kernels::occ3d::Occ3dKernels;
use crate::ops::{Ops, Stages, Stock};
use crate::view::CameraGeometry;
use crate::view::depth_net::DepthNet;

mod occ3d;

#[cfg(test)]
mod tests;

/// Which implementation runs a model at inference on the CPU.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum KernelMode {
    /// The CPU kernels, with the stride-1 3x3x3 convolutions as Winograd F(2x2x2, 3x3x3)
    /// where the volume's dims are even (the default).
    #[default]
    Fast,
    /// The CPU kernels with every 3D convolution as the direct implicit GEMM.
    Direct,
    /// burn's stock ops.
    Stock,
}

impl KernelMode {
    /// Every mode, in the order of [`Self::name`]'s list.
    pub const ALL: [KernelMode; 3] = [Self::Fast, Self::Direct, Self::Stock];

    /// `fast`, `direct` or `stock`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Fast => "fast",
            Self::Direct => "direct",
            Self::Stock => "stock",
        }
    }
}

impl std::fmt::Display for KernelMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for KernelMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|m| m.name() == s.trim())
            .ok_or_else(|| format!("unknown kernel mode `{s}` (expected fast, direct or stock)"))
    }
}

/// Whether `device` runs the CPU kernels: flex, without autodiff (inference).
pub fn runs_cpu_kernels(device: &Device) -> bool {
    !device.is_autodiff() && *device == Device::flex()
}

/// A DepthNet conv + BN pair folded, with the activation it was folded for.
#[derive(Debug, Clone)]
struct FoldedPair {
    act: Act,
    with_bn: bool,
    folded: FoldedConv2d,
}

/// The model's weights folded for the CPU kernels (see the module docs). Each part is `None`
/// when the kernels do not cover one of its modules; that part then runs on the stock ops.
pub struct CpuForecastOcc {
    winograd: bool,
    backbone: Option<FoldedEfficientNet>,
    /// The DepthNet's convolutions, by the id of their weight.
    depth_convs: HashMap<ParamId, FoldedPair>,
    occ3d: Option<Occ3dKernels>,
}

impl ForecastOcc {
    /// Folds the weights for the CPU kernels (`winograd`: see [`KernelMode::Fast`]); `None`
    /// when the model's device does not run them ([`runs_cpu_kernels`]).
    pub fn compile_cpu(&self, winograd: bool) -> Option<CpuForecastOcc> {
        // the kernels compute in float32 (reduced precision runs the stock ops: `precision`)
        let f32_weights = self.final_conv.conv.weight.val().dtype() == burn::tensor::DType::F32;
        if !runs_cpu_kernels(&self.device()) || !f32_weights {
            return None;
        }
        let [gx, gy, gz] = self.img_view_transformer.config.grid().dims;
        Some(CpuForecastOcc {
            winograd,
            backbone: FoldedEfficientNet::fold(&self.img_backbone),
            depth_convs: fold_depth_net(&self.img_view_transformer.depth_net),
            occ3d: Occ3dKernels::fold(
                &self.pre_process_net,
                &self.img_bev_encoder_backbone,
                &self.img_bev_encoder_neck,
                &self.final_conv,
                &self.predicter,
                [gz, gy, gx],
                winograd,
            ),
        })
    }

    /// The device of the model's weights.
    pub fn device(&self) -> Device {
        self.final_conv.conv.weight.device()
    }
}

/// Every conv + BN (+ activation) pair the DepthNet's forward hands to [`Ops::conv2d`], folded.
fn fold_depth_net(net: &DepthNet) -> HashMap<ParamId, FoldedPair> {
    let mut pairs: Vec<(&Conv2d, Option<&BatchNorm>, Act)> = vec![
        (
            &net.reduce_conv.conv,
            net.reduce_conv.bn.as_ref(),
            net.reduce_conv.act,
        ),
        (&net.context_conv, None, Act::Identity),
    ];
    if let Some(cvn) = &net.cost_volumn_net {
        pairs.push((&cvn.conv1, Some(&cvn.bn1), Act::Identity));
        pairs.push((&cvn.conv2, Some(&cvn.bn2), Act::Identity));
    }
    let dc = &net.depth_conv;
    for b in &dc.blocks {
        if let Some(ds) = &b.downsample {
            pairs.push((ds, None, Act::Identity));
        }
        pairs.push((&b.conv1, Some(&b.bn1), Act::Relu));
        pairs.push((&b.conv2, Some(&b.bn2), Act::Relu));
    }
    let aspp = &dc.aspp;
    for br in [&aspp.aspp1, &aspp.aspp2, &aspp.aspp3, &aspp.aspp4] {
        pairs.push((&br.atrous_conv, Some(&br.bn), Act::Relu));
    }
    let gp = &aspp.global_avg_pool;
    pairs.push((&gp.conv, Some(&gp.bn), Act::Relu));
    pairs.push((&aspp.conv1, Some(&aspp.bn1), Act::Relu));
    pairs.push((&dc.out_conv, None, Act::Identity));
    pairs
        .into_iter()
        .filter_map(|(conv, bn, act)| {
            let folded = FoldedConv2d::fold_parts(conv, bn, act)?;
            let with_bn = bn.is_some();
            Some((
                conv.weight.id,
                FoldedPair {
                    act,
                    with_bn,
                    folded,
                },
            ))
        })
        .collect()
}

impl CpuForecastOcc {
    /// Which parts run on the kernels: `(backbone, depth-net convolutions, 3D half)`.
    pub fn coverage(&self) -> (bool, usize, bool) {
        (
            self.backbone.is_some(),
            self.depth_convs.len(),
            self.occ3d.is_some(),
        )
    }
}

impl Ops for CpuForecastOcc {
    fn conv2d(
        &self,
        conv: &Conv2d,
        bn: Option<&BatchNorm>,
        act: Act,
        x: Tensor<4>,
        residual: Option<Tensor<4>>,
    ) -> Tensor<4> {
        let entry = self
            .depth_convs
            .get(&conv.weight.id)
            .filter(|p| p.act == act && p.with_bn == bn.is_some());
        match entry {
            Some(p) if x.dims().iter().product::<usize>() > 0 => {
                p.folded.forward_batch(x, residual)
            }
            _ => Stock.conv2d(conv, bn, act, x, residual),
        }
    }

    fn attend(
        &self,
        attn: &MultiHeadAttention,
        q: Tensor<3>,
        k: Tensor<3>,
        v: Tensor<3>,
    ) -> Tensor<3> {
        match crate::kernels::attention::mha_forward(attn, q.clone(), k.clone(), v.clone()) {
            Some(out) => out,
            None => Stock.attend(attn, q, k, v),
        }
    }
}

impl Stages for CpuForecastOcc {
    fn encode_images(&self, model: &ForecastOcc, images: Tensor<4>) -> EncodedImages {
        match &self.backbone {
            Some(f) if images.dims().iter().product::<usize>() > 0 => {
                model.encode_features(f.forward(images))
            }
            _ => model.encode_images(images),
        }
    }

    fn cost_volume(
        &self,
        model: &ForecastOcc,
        curr: Tensor<4>,
        prev: Tensor<4>,
        cams: &[CameraGeometry],
        curr2adj: &[[[f64; 4]; 4]],
    ) -> Tensor<4> {
        let vt = &model.img_view_transformer;
        let grid = crate::view::stereo::stereo_grid_values(
            &vt.stereo_frustum(),
            cams,
            curr2adj,
            vt.config.image_size,
        );
        crate::kernels::stereo::cost_volume(
            curr,
            prev,
            &grid,
            vt.config.depth_net.depth_channels,
            vt.config.stereo_group_size,
            vt.config.stereo_invalid_bias,
        )
    }

    fn fuse_and_encode(
        &self,
        model: &ForecastOcc,
        lifted: &Lifted<'_>,
        times: &mut StageTimes,
    ) -> Tensor<5> {
        match &self.occ3d {
            Some(k) => occ3d::fuse_and_encode(model, k, lifted, times),
            None => model.fuse_and_encode(lifted, times),
        }
    }
}

/// A model with the implementation that runs it (see the module docs).
pub struct Engine {
    model: ForecastOcc,
    cpu: Option<CpuForecastOcc>,
}

impl Engine {
    /// `model` run by `kernels`: the CPU engine is compiled here, once, unless `kernels` is
    /// [`KernelMode::Stock`] or the model's device does not run the kernels.
    pub fn new(model: ForecastOcc, kernels: KernelMode) -> Self {
        let cpu = match kernels {
            KernelMode::Stock => None,
            KernelMode::Fast => model.compile_cpu(true),
            KernelMode::Direct => model.compile_cpu(false),
        };
        Self { model, cpu }
    }

    /// `model` on burn's stock ops.
    pub fn stock(model: ForecastOcc) -> Self {
        Self::new(model, KernelMode::Stock)
    }

    /// The model.
    pub fn model(&self) -> &ForecastOcc {
        &self.model
    }

    /// Switches the horizon lifting ([`ForecastOcc::lift_all_horizons`]; off reproduces the
    /// official code, official-spec.md §1.7). It changes no weight, so the engine stays valid.
    pub fn set_lift_all_horizons(&mut self, on: bool) {
        self.model.lift_all_horizons = on;
    }

    /// The compiled CPU engine, when one runs.
    pub fn cpu(&self) -> Option<&CpuForecastOcc> {
        self.cpu.as_ref()
    }

    /// What runs the model: [`KernelMode::Stock`] when no CPU engine was compiled.
    pub fn kernels(&self) -> KernelMode {
        match &self.cpu {
            None => KernelMode::Stock,
            Some(c) if c.winograd => KernelMode::Fast,
            Some(_) => KernelMode::Direct,
        }
    }

    /// [`ForecastOcc::forward`].
    pub fn forward(&self, input: &ForecastOccInput, mode: ForwardMode) -> ForecastOccOutput {
        self.forward_timed(input, mode).0
    }

    /// [`ForecastOcc::forward_timed`].
    pub fn forward_timed(
        &self,
        input: &ForecastOccInput,
        mode: ForwardMode,
    ) -> (ForecastOccOutput, StageTimes) {
        let mut times = StageTimes::default();
        let out = match &self.cpu {
            Some(c) => self.model.forward_on(c, input, mode, &mut times),
            None => self.model.forward_on(&Stock, input, mode, &mut times),
        };
        (out, times)
    }

    /// [`ForecastOcc::forward_features`].
    pub fn forward_features(
        &self,
        frames: EncodedFrames,
        future_images: Option<&Tensor<6>>,
        geometry: &[SampleGeometry],
        mode: ForwardMode,
        times: &mut StageTimes,
    ) -> ForecastOccOutput {
        match &self.cpu {
            Some(c) => {
                self.model
                    .forward_features_on(c, frames, future_images, geometry, mode, times)
            }
            None => {
                self.model
                    .forward_features_on(&Stock, frames, future_images, geometry, mode, times)
            }
        }
    }

    /// [`ForecastOcc::forward_current`].
    pub fn forward_current(&self, input: &ForecastOccInput) -> CurrentOutput {
        match &self.cpu {
            Some(c) => self.model.forward_current_on(c, input),
            None => self.model.forward_current_on(&Stock, input),
        }
    }

    /// [`ForecastOcc::encode_images`].
    pub fn encode_images(&self, images: Tensor<4>) -> EncodedImages {
        match &self.cpu {
            Some(c) => c.encode_images(&self.model, images),
            None => self.model.encode_images(images),
        }
    }
}
