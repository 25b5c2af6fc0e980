//! The paper's *Naive* forecasting baseline: per-frame 1x1 projection, concatenation, two 3x3
//! Conv-BN-ReLU fusion blocks, a 1x1 deprojection added to the current features for the first
//! forecast; later horizons reproject the previous forecast into the window and refine it with the
//! same blocks. Same interface as the ForecastingModule (one "layer" of deep supervision).
//!
//! Spec: paper (`shared/paper/forecastocc.tex`, "Baselines"). Details the paper leaves open and
//! chosen here: one projection shared by all frames and cameras; the window slides (oldest frame
//! dropped, previous forecast appended); the deprojection output is a residual on the most recent
//! frame (current features, then the previous forecast).

use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;

use super::ForecastOutput;
use crate::common::{Act, ConvModule2d, ConvModule2dSpec};

/// Configuration of [`NaiveForecaster`].
#[derive(Config, Debug)]
pub struct NaiveForecasterConfig {
    /// Feature width (= neck output channels).
    #[config(default = 256)]
    pub embed_dims: usize,
    /// Projected width per frame.
    #[config(default = 64)]
    pub proj_dims: usize,
    /// Context frames.
    #[config(default = 4)]
    pub num_context: usize,
    /// Forecast horizons.
    #[config(default = 3)]
    pub num_future_frames: usize,
}

/// The Naive baseline.
#[derive(Module, Debug)]
pub struct NaiveForecaster {
    /// 1x1 projection `embed -> proj`.
    pub proj: Conv2d,
    /// Two 3x3 Conv-BN-ReLU blocks on the concatenated window.
    pub fuse: Vec<ConvModule2d>,
    /// 1x1 deprojection `proj -> embed`.
    pub deproj: Conv2d,
    /// Context frames.
    pub num_context: usize,
    /// Horizons.
    pub num_future_frames: usize,
}

impl NaiveForecasterConfig {
    /// Builds the baseline.
    pub fn init(&self, device: &Device) -> NaiveForecaster {
        assert!(
            self.num_context >= 1,
            "NaiveForecasterConfig: num_context must be >= 1"
        );
        let p = self.proj_dims;
        let pad = PaddingConfig2d::Explicit(1, 1, 1, 1);
        NaiveForecaster {
            proj: Conv2dConfig::new([self.embed_dims, p], [1, 1]).init(device),
            fuse: vec![
                ConvModule2dSpec::new([p * self.num_context, p], 3, Some(1e-5), Act::Relu)
                    .padding(pad.clone())
                    .init(device),
                ConvModule2dSpec::new([p, p], 3, Some(1e-5), Act::Relu)
                    .padding(pad)
                    .init(device),
            ],
            deproj: Conv2dConfig::new([p, self.embed_dims], [1, 1]).init(device),
            num_context: self.num_context,
            num_future_frames: self.num_future_frames,
        }
    }
}

impl NaiveForecaster {
    /// # Shapes
    /// - `past`: `[b, (num_context - 1) * n_cam, c, h, w]`, frames oldest first
    /// - `current`: `[b, n_cam, c, h, w]`
    /// - output: [`ForecastOutput`] with a single `per_layer` entry
    pub fn forward(&self, past: Tensor<5>, current: Tensor<5>) -> ForecastOutput {
        let [b, n, c, h, w] = current.dims();
        let t = self.num_context;
        // frames as [b*n, c, h, w], oldest first
        let past = past.reshape([b, t - 1, n, c, h, w]);
        let mut window: Vec<Tensor<4>> = (0..t - 1)
            .map(|f| {
                let x = past.clone().narrow(1, f, 1).reshape([b * n, c, h, w]);
                self.proj.forward(x)
            })
            .collect();
        let mut last = current.reshape([b * n, c, h, w]);
        window.push(self.proj.forward(last.clone()));
        let mut preds = Vec::with_capacity(self.num_future_frames);
        for _ in 0..self.num_future_frames {
            let x = Tensor::cat(window.clone(), 1);
            let x = self.fuse.iter().fold(x, |x, m| m.forward(x));
            let pred = last + self.deproj.forward(x);
            preds.push(pred.clone().reshape([b, n, c, h, w]));
            window.remove(0);
            window.push(self.proj.forward(pred.clone()));
            last = pred;
        }
        let futures = Tensor::cat(preds, 0);
        ForecastOutput {
            per_layer: vec![futures.clone()],
            futures,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn naive_shapes_match_the_transformer_interface() {
        let d = Device::flex();
        let m = NaiveForecasterConfig::new()
            .with_embed_dims(8)
            .with_proj_dims(4)
            .init(&d);
        let past = Tensor::random([2, 3, 8, 3, 5], burn::tensor::Distribution::Default, &d);
        let cur = Tensor::random([2, 1, 8, 3, 5], burn::tensor::Distribution::Default, &d);
        let out = m.forward(past, cur);
        assert_eq!(out.per_layer.len(), 1);
        assert_eq!(out.futures.dims(), [6, 1, 8, 3, 5]);
    }
}
