//! The official `ForecastingModule`: per horizon, a `FutureStateSynthesizer` (`module_a[h]`, a
//! stack of DETR decoder layers + `post_norm`) whose queries (raw current features) cross-attend
//! one context frame per layer (same camera), with scale / temporal / camera embeddings on the
//! context and a future-state MLP with a learned scale after every layer.
//!
//! Spec: official-spec.md §3.1-3.3, §11 row 1 (paper schedule), §12 (`forecast_head.*` keys).
//! Import notes: `scale_factor.{h}` is a 0-d tensor in PyTorch and `[1]` here;
//! `future_embed.{h}.{0,2,4}` maps to `future_embed.{h}.{0,1,2}` (PytorchStore renumbers gaps).

use burn::module::Param;
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::relu;

use super::ForecastOutput;
use super::decoder_layer::{DetrDecoderLayer, DetrDecoderLayerConfig};
use super::positional::sine_positional_encoding;
use crate::ops::{Ops, Stock};

/// Configuration of [`ForecastingModule`].
#[derive(Config, Debug)]
pub struct ForecastConfig {
    /// Token width (= neck output channels).
    #[config(default = 256)]
    pub embed_dims: usize,
    /// Attention heads.
    #[config(default = 16)]
    pub num_heads: usize,
    /// FFN hidden width = `mlp_ratio * embed_dims`.
    #[config(default = 4)]
    pub mlp_ratio: usize,
    /// Cameras per frame.
    #[config(default = 6)]
    pub num_cams: usize,
    /// Channel split of the neck output (one scale embedding each); sums to `embed_dims`.
    #[config(default = "vec![16, 24, 64, 152]")]
    pub scale_dims: Vec<usize>,
    /// Context frames (past + current).
    #[config(default = 4)]
    pub num_context: usize,
    /// Forecast horizons.
    #[config(default = 3)]
    pub num_future_frames: usize,
    /// Context frame attended by each decoder layer (0 = oldest). Official: 8 layers cycling
    /// `[0, 1, 2, 3, 0, 1, 2, 3]`; paper: `L` layers per frame, oldest first.
    #[config(default = "vec![0, 1, 2, 3, 0, 1, 2, 3]")]
    pub context_schedule: Vec<usize>,
}

impl ForecastConfig {
    /// Official schedule: `num_layers` layers cycling through the context frames (`l mod n`).
    pub fn cyclic_schedule(num_layers: usize, num_context: usize) -> Vec<usize> {
        (0..num_layers).map(|l| l % num_context).collect()
    }

    /// Paper schedule: `layers_per_frame` consecutive layers per context frame, oldest first.
    pub fn blocked_schedule(layers_per_frame: usize, num_context: usize) -> Vec<usize> {
        (0..num_context)
            .flat_map(|f| std::iter::repeat_n(f, layers_per_frame))
            .collect()
    }

    /// Builds the module.
    pub fn init(&self, device: &Device) -> ForecastingModule {
        assert!(
            self.scale_dims.iter().sum::<usize>() == self.embed_dims,
            "ForecastConfig: scale_dims must sum to embed_dims (got {:?} vs {})",
            self.scale_dims,
            self.embed_dims
        );
        assert!(
            !self.context_schedule.is_empty()
                && self.context_schedule.iter().all(|&c| c < self.num_context),
            "ForecastConfig: context_schedule entries must be < num_context (got {:?})",
            self.context_schedule
        );
        let c = self.embed_dims;
        let layer_cfg = DetrDecoderLayerConfig::new()
            .with_embed_dims(c)
            .with_num_heads(self.num_heads)
            .with_ffn_dims(self.mlp_ratio * c);
        let nh = self.num_future_frames;
        let normal = Distribution::Normal(0.0, 1.0);
        let module_a = (0..nh)
            .map(|_| FutureStateSynthesizer {
                layers: self
                    .context_schedule
                    .iter()
                    .map(|_| layer_cfg.init(device))
                    .collect(),
                post_norm: LayerNormConfig::new(c).init(device),
            })
            .collect();
        let future_embed = (0..nh)
            .map(|_| {
                (0..3)
                    .map(|_| LinearConfig::new(c, c).init(device))
                    .collect()
            })
            .collect();
        ForecastingModule {
            module_a,
            future_embed,
            temporal_embed: (0..nh)
                .map(|_| {
                    Param::from_tensor(Tensor::random([self.num_context, c, 1, 1], normal, device))
                })
                .collect(),
            cam_embed: (0..nh)
                .map(|_| {
                    Param::from_tensor(Tensor::random([self.num_cams, c, 1, 1], normal, device))
                })
                .collect(),
            scale_factor: (0..nh)
                .map(|_| Param::from_tensor(Tensor::ones([1], device)))
                .collect(),
            scale_embed: self
                .scale_dims
                .iter()
                .map(|&d| Param::from_tensor(Tensor::random([nh, d], normal, device)))
                .collect(),
            context_schedule: self.context_schedule.clone(),
            num_cams: self.num_cams,
            num_context: self.num_context,
        }
    }
}

/// mmcv `TransformerLayerSequence` of decoder layers + `post_norm` (`module_a.{h}`).
#[derive(Module, Debug)]
pub struct FutureStateSynthesizer {
    /// Decoder layers.
    pub layers: Vec<DetrDecoderLayer>,
    /// LayerNorm applied before the future-state MLP.
    pub post_norm: LayerNorm,
}

/// The ForecastingModule (`forecast_head`).
#[derive(Module, Debug)]
pub struct ForecastingModule {
    /// One synthesizer per horizon.
    pub module_a: Vec<FutureStateSynthesizer>,
    /// Future-state MLP per horizon: Linear, ReLU, Linear, ReLU, Linear.
    pub future_embed: Vec<Vec<Linear>>,
    /// `[num_context, c, 1, 1]` per horizon.
    pub temporal_embed: Vec<Param<Tensor<4>>>,
    /// `[num_cams, c, 1, 1]` per horizon.
    pub cam_embed: Vec<Param<Tensor<4>>>,
    /// Learned output scale per horizon (`[1]`).
    pub scale_factor: Vec<Param<Tensor<1>>>,
    /// `[num_horizons, dim_s]` per neck scale, shared across horizons (row `h` used by horizon h).
    pub scale_embed: Vec<Param<Tensor<2>>>,
    /// Context frame per layer.
    pub context_schedule: Vec<usize>,
    /// Cameras per frame.
    pub num_cams: usize,
    /// Context frames.
    pub num_context: usize,
}

impl ForecastingModule {
    /// Scale embedding of horizon `h` as one `[1, 1, c, 1, 1]` vector (scales concatenated).
    fn scale_vector(&self, h: usize) -> Tensor<5> {
        let parts: Vec<Tensor<2>> = self
            .scale_embed
            .iter()
            .map(|p| p.val().narrow(0, h, 1))
            .collect();
        let v = Tensor::cat(parts, 1); // [1, c]
        let [_, c] = v.dims();
        v.reshape([1, 1, c, 1, 1])
    }

    /// # Shapes
    /// - `past`: `[b, (num_context - 1) * n_cam, c, h, w]`, frames oldest first
    /// - `current`: `[b, n_cam, c, h, w]`
    /// - output: [`ForecastOutput`] with one entry per decoder layer
    pub fn forward(&self, past: Tensor<5>, current: Tensor<5>) -> ForecastOutput {
        self.forward_with(&Stock, past, current)
    }

    /// [`Self::forward`] with the attention on `ops` ([`crate::ops`]).
    pub fn forward_with(
        &self,
        ops: &impl Ops,
        past: Tensor<5>,
        current: Tensor<5>,
    ) -> ForecastOutput {
        let [b, n, c, h, w] = current.dims();
        let [_, np, _, _, _] = past.dims();
        assert!(
            n == self.num_cams,
            "ForecastingModule: expected {} cameras (got {n})",
            self.num_cams
        );
        assert!(
            np == (self.num_context - 1) * n,
            "ForecastingModule: past must hold {} frames x {n} cameras (got {np} slots)",
            self.num_context - 1
        );
        let device = current.device();
        let l = h * w;
        let pos = sine_positional_encoding(h, w, c / 2, &device).unsqueeze_dim::<3>(0); // [1, l, c]
        let pos = crate::common::in_dtype_of(pos, &current);
        // Queries from the raw current features: [b, n, c, h, w] -> [b*n, l, c]
        let query0 = current.clone().reshape([b * n, c, l]).swap_dims(1, 2);
        let num_layers = self.context_schedule.len();
        let mut per_layer: Vec<Vec<Tensor<5>>> = vec![Vec::new(); num_layers];
        for hz in 0..self.module_a.len() {
            let scale = self.scale_vector(hz);
            let ctx = Tensor::cat(
                vec![past.clone() + scale.clone(), current.clone() + scale],
                1,
            );
            // temporal + camera embedding: [t, 1, c, 1, 1] + [1, n, c, 1, 1] -> [t*n, c, 1, 1]
            let t = self.num_context;
            let te = self.temporal_embed[hz].val().reshape([t, 1, c, 1, 1]);
            let ce = self.cam_embed[hz].val().reshape([1, n, c, 1, 1]);
            let emb = (te + ce).reshape([1, t * n, c, 1, 1]);
            let ctx = ctx + emb; // [b, t*n, c, h, w]
            let synth = &self.module_a[hz];
            let mlp = &self.future_embed[hz];
            let scale_factor = self.scale_factor[hz].val().reshape([1, 1, 1]);
            let mut query = query0.clone();
            for (li, layer) in synth.layers.iter().enumerate() {
                let frame = self.context_schedule[li];
                let kv = ctx
                    .clone()
                    .narrow(1, frame * n, n) // [b, n, c, h, w]
                    .reshape([b * n, c, l])
                    .swap_dims(1, 2); // [b*n, l, c]
                query = layer.forward_with(ops, query, kv, pos.clone(), pos.clone());
                let y = synth.post_norm.forward(query.clone());
                let y = mlp[2].forward(relu(mlp[1].forward(relu(mlp[0].forward(y)))));
                let y = y * scale_factor.clone(); // [b*n, l, c]
                per_layer[li].push(y.swap_dims(1, 2).reshape([b, n, c, h, w]));
            }
        }
        let per_layer: Vec<Tensor<5>> = per_layer.into_iter().map(|v| Tensor::cat(v, 0)).collect();
        let futures = per_layer
            .last()
            .cloned()
            .unwrap_or_else(|| Tensor::zeros([0, n, c, h, w], &device));
        ForecastOutput { per_layer, futures }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn official_forecaster_parameter_count() {
        let m = ForecastConfig::new().init(&Device::flex());
        assert_eq!(count_params(&m).learnable, 25_884_675);
    }

    #[test]
    fn schedules() {
        assert_eq!(
            ForecastConfig::cyclic_schedule(8, 4),
            vec![0, 1, 2, 3, 0, 1, 2, 3]
        );
        assert_eq!(
            ForecastConfig::blocked_schedule(3, 4),
            vec![0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]
        );
    }

    #[test]
    fn tiny_forecaster_shapes() {
        let d = Device::flex();
        let cfg = ForecastConfig::new()
            .with_embed_dims(16)
            .with_num_heads(2)
            .with_mlp_ratio(2)
            .with_num_cams(2)
            .with_scale_dims(vec![4, 4, 4, 4])
            .with_context_schedule(ForecastConfig::cyclic_schedule(3, 4));
        let m = cfg.init(&d);
        let past = Tensor::random([1, 6, 16, 2, 3], Distribution::Default, &d);
        let cur = Tensor::random([1, 2, 16, 2, 3], Distribution::Default, &d);
        let out = m.forward(past, cur);
        assert_eq!(out.per_layer.len(), 3);
        for p in &out.per_layer {
            assert_eq!(p.dims(), [3, 2, 16, 2, 3]);
        }
        assert_eq!(out.futures.dims(), [3, 2, 16, 2, 3]);
    }

    #[test]
    #[should_panic = "scale_dims must sum to embed_dims"]
    fn rejects_bad_scale_dims() {
        ForecastConfig::new()
            .with_scale_dims(vec![1])
            .init(&Device::flex());
    }
}
