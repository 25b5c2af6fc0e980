//! SECONDFPN neck (mmdet3d `SECONDFPN`): four backbone levels -> one stride-16 map by per-branch
//! strided conv / transposed conv + BN (eps 1e-3) + ReLU, concatenated in branch order.
//!
//! Spec: official-spec.md §2.2 (branches, channel order used by the forecaster's `scale_dims`),
//! §12 (`img_neck.deblocks.{i}.0/1.*`; burn: `deblocks.{i}.layer.{Down|Up}.weight`,
//! `deblocks.{i}.bn.*`, two remaps at import).

use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Relu};
use burn::prelude::*;

/// How one branch changes resolution; `kernel = stride = factor`.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Resample {
    /// Conv2d with kernel = stride = factor (mmdet3d upsample stride `1 / factor`).
    Down(usize),
    /// ConvTranspose2d with kernel = stride = factor.
    Up(usize),
}

/// Configuration of [`SecondFpn`].
#[derive(Config, Debug)]
pub struct SecondFpnConfig {
    /// Channels per backbone level, finest first.
    pub in_channels: Vec<usize>,
    /// Output channels per branch, concatenated in this order.
    pub out_channels: Vec<usize>,
    /// Resampling of each branch.
    pub resample: Vec<Resample>,
    /// BatchNorm epsilon (mmdet3d SECONDFPN: 1e-3).
    #[config(default = 1e-3)]
    pub bn_eps: f64,
    /// BatchNorm momentum (mmdet3d SECONDFPN: 0.01).
    #[config(default = 0.01)]
    pub bn_momentum: f64,
}

impl SecondFpnConfig {
    /// The ForecastOcc neck: `[32, 48, 136, 1536] -> [16, 24, 64, 152]` at stride 16.
    pub fn forecastocc(in_channels: Vec<usize>, out_channels: Vec<usize>) -> Self {
        Self::new(
            in_channels,
            out_channels,
            vec![
                Resample::Down(4),
                Resample::Down(2),
                Resample::Up(1),
                Resample::Up(2),
            ],
        )
    }

    /// Sum of the branch widths.
    pub fn total_out_channels(&self) -> usize {
        self.out_channels.iter().sum()
    }

    /// Builds the neck.
    pub fn init(&self, device: &Device) -> SecondFpn {
        let n = self.in_channels.len();
        assert!(
            self.out_channels.len() == n && self.resample.len() == n,
            "SecondFpnConfig: in_channels, out_channels and resample must have equal length"
        );
        let deblocks = (0..n)
            .map(|i| {
                let ch = [self.in_channels[i], self.out_channels[i]];
                let layer = match self.resample[i] {
                    Resample::Down(f) => ResampleLayer::Down(
                        Conv2dConfig::new(ch, [f, f])
                            .with_stride([f, f])
                            .with_bias(false)
                            .init(device),
                    ),
                    Resample::Up(f) => ResampleLayer::Up(
                        ConvTranspose2dConfig::new(ch, [f, f])
                            .with_stride([f, f])
                            .with_bias(false)
                            .init(device),
                    ),
                };
                let bn = BatchNormConfig::new(ch[1])
                    .with_epsilon(self.bn_eps)
                    .with_momentum(self.bn_momentum)
                    .init(device);
                Branch {
                    layer,
                    bn,
                    act: Relu::new(),
                }
            })
            .collect();
        SecondFpn { deblocks }
    }
}

/// The resampling layer of one branch.
#[derive(Module, Debug)]
pub enum ResampleLayer {
    /// Strided conv.
    Down(Conv2d),
    /// Transposed conv.
    Up(ConvTranspose2d),
}

/// One branch `[layer, BN, ReLU]` (official `deblocks.{i}.{0,1}`).
#[derive(Module, Debug)]
pub struct Branch {
    /// Resampling conv (official index 0).
    pub layer: ResampleLayer,
    /// BatchNorm2d (official index 1).
    pub bn: BatchNorm,
    /// ReLU.
    pub act: Relu,
}

/// The SECONDFPN neck.
#[derive(Module, Debug)]
pub struct SecondFpn {
    /// One branch per backbone level.
    pub deblocks: Vec<Branch>,
}

impl SecondFpn {
    /// # Shapes
    /// - `features[i]`: `[n, in_channels[i], h_i, w_i]`; every branch lands on the same `[h, w]`
    /// - output: `[n, sum(out_channels), h, w]`
    pub fn forward(&self, features: Vec<Tensor<4>>) -> Tensor<4> {
        assert_eq!(
            features.len(),
            self.deblocks.len(),
            "SecondFpn: one feature map per branch"
        );
        let outs = features
            .into_iter()
            .zip(&self.deblocks)
            .map(|(x, br)| {
                let x = match &br.layer {
                    ResampleLayer::Down(conv) => conv.forward(x),
                    ResampleLayer::Up(deconv) => deconv.forward(x),
                };
                br.act.forward(crate::common::batch_norm(&br.bn, x))
            })
            .collect();
        Tensor::cat(outs, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn forecastocc_neck_lands_on_stride_16() {
        let d = Device::flex();
        let cfg = SecondFpnConfig::forecastocc(vec![32, 48, 136, 1536], vec![16, 24, 64, 152]);
        let neck = cfg.init(&d);
        assert_eq!(count_params(&neck).learnable, 955_904);
        // strides 4, 8, 16, 32 of a 64x160 input
        let feats = vec![
            Tensor::zeros([1, 32, 16, 40], &d),
            Tensor::zeros([1, 48, 8, 20], &d),
            Tensor::zeros([1, 136, 4, 10], &d),
            Tensor::zeros([1, 1536, 2, 5], &d),
        ];
        assert_eq!(neck.forward(feats).dims(), [1, 256, 4, 10]);
    }

    #[test]
    #[should_panic = "must have equal length"]
    fn rejects_ragged_config() {
        SecondFpnConfig::new(vec![32], vec![16], vec![]).init(&Device::flex());
    }
}
