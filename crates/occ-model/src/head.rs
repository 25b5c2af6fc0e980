//! Semantic occupancy head: `final_conv` (official: Conv3d 3x3x3 with bias + ReLU, no norm; paper:
//! Conv3d + BN3d + ReLU) then the voxel-wise `predicter` MLP (Linear, Softplus(beta=1,
//! threshold=20), Linear) on `[b, x, y, z, c]`.
//!
//! Spec: official-spec.md §7, §11 row 4, §12 (`final_conv.conv.*`, `predicter.{0,2}.*`; burn
//! `predicter.{0,1}`, renumbered by PytorchStore).

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::softplus_with_threshold;

use crate::common::{Act, ConvModule3d};

/// Softplus threshold of PyTorch's default `nn.Softplus`.
const SOFTPLUS_THRESHOLD: f64 = 20.0;

/// Configuration of the head (`final_conv` + `predicter`).
#[derive(Config, Debug)]
pub struct OccHeadConfig {
    /// Input channels (3D neck output).
    #[config(default = 64)]
    pub in_channels: usize,
    /// `final_conv` output channels (official 32, paper 64).
    #[config(default = 32)]
    pub conv_channels: usize,
    /// BatchNorm after `final_conv` (official false, paper true); the conv has a bias iff false.
    #[config(default = false)]
    pub conv_norm: bool,
    /// MLP hidden width (official 64, paper 128).
    #[config(default = 64)]
    pub hidden_channels: usize,
    /// Classes (Occ3D 18, SemanticKITTI 20).
    #[config(default = 18)]
    pub num_classes: usize,
}

impl OccHeadConfig {
    /// `final_conv`.
    pub fn init_final_conv(&self, device: &Device) -> ConvModule3d {
        let bn = self.conv_norm.then_some(1e-5);
        ConvModule3d::new(
            [self.in_channels, self.conv_channels],
            3,
            1,
            !self.conv_norm,
            bn,
            Act::Relu,
            device,
        )
    }

    /// `predicter` = `[Linear(conv, hidden), Linear(hidden, classes)]` (Softplus between).
    pub fn init_predicter(&self, device: &Device) -> Vec<Linear> {
        vec![
            LinearConfig::new(self.conv_channels, self.hidden_channels).init(device),
            LinearConfig::new(self.hidden_channels, self.num_classes).init(device),
        ]
    }
}

/// Runs the head.
///
/// # Shapes
/// - `x`: `[n, c, z, y, x]` -> logits `[n, x, y, z, classes]` (Occ3D `[x, y, z]` index order)
pub fn occ_head_forward(
    final_conv: &ConvModule3d,
    predicter: &[Linear],
    x: Tensor<5>,
) -> Tensor<5> {
    let x = final_conv.forward(x);
    let x = x.permute([0, 4, 3, 2, 1]); // [n, x, y, z, c]
    let x = predicter[0].forward(x);
    let x = softplus_with_threshold(x, 1.0, SOFTPLUS_THRESHOLD);
    predicter[1].forward(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn official_head_counts_and_layout() {
        let d = Device::flex();
        let cfg = OccHeadConfig::new();
        assert_eq!(count_params(&cfg.init_final_conv(&d)).learnable, 55_328);
        assert_eq!(count_params(&cfg.init_predicter(&d)).learnable, 3_282);
        let tiny = OccHeadConfig::new()
            .with_in_channels(4)
            .with_conv_channels(4)
            .with_hidden_channels(8);
        let out = occ_head_forward(
            &tiny.init_final_conv(&d),
            &tiny.init_predicter(&d),
            Tensor::zeros([2, 4, 3, 5, 7], &d),
        );
        assert_eq!(out.dims(), [2, 7, 5, 3, 18]);
    }
}
