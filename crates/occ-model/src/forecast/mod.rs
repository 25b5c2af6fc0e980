//! Forecasting modules: the official `ForecastingModule` (per-horizon stacks of DETR decoder
//! layers), the paper's *Naive* convolutional baseline and *PDCast (reconstructed)* (per-horizon
//! Swin stacks on temporally pre-aggregated features), behind one interface.
//!
//! Spec: official-spec.md §3 (ForecastingModule), paper "Baselines" (Naive),
//! pdcast-reconstructed.md §3.3 (PDCast).

pub mod decoder_layer;
pub mod module;
pub mod naive;
pub mod pdcast;
pub mod positional;

use burn::prelude::*;

pub use module::{ForecastConfig, ForecastingModule};
pub use naive::{NaiveForecaster, NaiveForecasterConfig};
pub use pdcast::{PDCAST_NAME, PdcastConfig, PdcastForecaster};

/// What every forecaster returns.
#[derive(Debug, Clone)]
pub struct ForecastOutput {
    /// Per-layer predictions for deep supervision; each `[num_horizons * b, n_cam, c, h, w]`,
    /// horizon-major (`[h0 (b); h1 (b); ...]`). The official module has 8 entries.
    pub per_layer: Vec<Tensor<5>>,
    /// Final synthesized features `[num_horizons * b, n_cam, c, h, w]` (= last `per_layer`).
    pub futures: Tensor<5>,
}

/// Which forecaster sits at `forecast_head`.
// One instance per model: the size difference of the variants does not matter.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum Forecaster {
    /// The official / paper ForecastingModule.
    Transformer(ForecastingModule),
    /// The paper's Naive baseline.
    Naive(NaiveForecaster),
    /// PDCast (reconstructed).
    Pdcast(PdcastForecaster),
}

/// Selects and configures the forecaster.
#[derive(Config, Debug)]
pub enum ForecasterConfig {
    /// The ForecastingModule.
    Transformer(ForecastConfig),
    /// The Naive baseline.
    Naive(NaiveForecasterConfig),
    /// PDCast (reconstructed).
    Pdcast(PdcastConfig),
}

impl ForecasterConfig {
    /// Builds the forecaster.
    pub fn init(&self, device: &Device) -> Forecaster {
        match self {
            ForecasterConfig::Transformer(c) => Forecaster::Transformer(c.init(device)),
            ForecasterConfig::Naive(c) => Forecaster::Naive(c.init(device)),
            ForecasterConfig::Pdcast(c) => Forecaster::Pdcast(c.init(device)),
        }
    }

    /// Number of forecast horizons.
    pub fn num_horizons(&self) -> usize {
        match self {
            ForecasterConfig::Transformer(c) => c.num_future_frames,
            ForecasterConfig::Naive(c) => c.num_future_frames,
            ForecasterConfig::Pdcast(c) => c.num_future_frames,
        }
    }

    /// Number of context frames (past + current).
    pub fn num_context(&self) -> usize {
        match self {
            ForecasterConfig::Transformer(c) => c.num_context,
            ForecasterConfig::Naive(c) => c.num_context,
            ForecasterConfig::Pdcast(c) => c.num_context,
        }
    }
}

impl Forecaster {
    /// # Shapes
    /// - `past`: `[b, (num_context - 1) * n_cam, c, h, w]`, frames oldest first, camera-minor
    /// - `current`: `[b, n_cam, c, h, w]`
    /// - output: see [`ForecastOutput`]
    pub fn forward(&self, past: Tensor<5>, current: Tensor<5>) -> ForecastOutput {
        self.forward_with(&crate::ops::Stock, past, current)
    }

    /// [`Self::forward`] with the attention on `ops` ([`crate::ops`]).
    pub fn forward_with(
        &self,
        ops: &impl crate::ops::Ops,
        past: Tensor<5>,
        current: Tensor<5>,
    ) -> ForecastOutput {
        match self {
            Forecaster::Transformer(m) => m.forward_with(ops, past, current),
            Forecaster::Naive(m) => m.forward(past, current),
            Forecaster::Pdcast(m) => m.forward(past, current),
        }
    }
}
