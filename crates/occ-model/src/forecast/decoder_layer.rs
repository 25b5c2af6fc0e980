//! mmdet `DetrTransformerDecoderLayer` (mmcv `BaseTransformerLayer`, post-norm) with
//! `operation_order = (cross_attn, norm, self_attn, norm, ffn, norm)`; `pos` is added to queries
//! and keys only, all dropouts 0.
//!
//! Spec: official-spec.md §3.4; keys §12 (`attentions.{0=cross,1=self}.attn.*`, `norms.{0,1,2}`,
//! `ffns.0.layers.{0.0,1}`). Burn's `MultiHeadAttention` keeps `query`/`key`/`value`/`output`
//! Linears: at import, split PyTorch's packed `in_proj_weight` (768x256) rows 0..256 / 256..512 /
//! 512..768 into query / key / value and transpose each; `out_proj` -> `output`.

use burn::nn::attention::{MultiHeadAttention, MultiHeadAttentionConfig};
use burn::nn::{LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::relu;

use crate::ops::{Ops, Stock};

/// Configuration of [`DetrDecoderLayer`].
#[derive(Config, Debug)]
pub struct DetrDecoderLayerConfig {
    /// Token width.
    #[config(default = 256)]
    pub embed_dims: usize,
    /// Attention heads.
    #[config(default = 16)]
    pub num_heads: usize,
    /// FFN hidden width (`mlp_ratio * embed_dims`).
    #[config(default = 1024)]
    pub ffn_dims: usize,
    /// LayerNorm epsilon.
    #[config(default = 1e-5)]
    pub ln_eps: f64,
}

/// mmcv `MultiheadAttention` wrapper (`attentions.{i}.attn`).
#[derive(Module, Debug)]
pub struct AttentionBlock {
    /// The attention (dropout 0, unlike burn's default 0.1).
    pub attn: MultiHeadAttention,
}

/// mmcv `FFN` with one hidden layer (`ffns.0.layers.0.0` = fc1, `ffns.0.layers.1` = fc2).
#[derive(Module, Debug)]
pub struct Ffn {
    /// `[fc1, fc2]`.
    pub layers: Vec<Linear>,
}

/// One post-norm DETR decoder layer.
#[derive(Module, Debug)]
pub struct DetrDecoderLayer {
    /// `[cross, self]` attention.
    pub attentions: Vec<AttentionBlock>,
    /// Three post-norms.
    pub norms: Vec<LayerNorm>,
    /// One FFN.
    pub ffns: Vec<Ffn>,
}

impl DetrDecoderLayerConfig {
    /// Builds the layer.
    pub fn init(&self, device: &Device) -> DetrDecoderLayer {
        assert!(
            self.embed_dims.is_multiple_of(self.num_heads),
            "DetrDecoderLayerConfig: embed_dims must be divisible by num_heads (got {} / {})",
            self.embed_dims,
            self.num_heads
        );
        let attn = || AttentionBlock {
            attn: MultiHeadAttentionConfig::new(self.embed_dims, self.num_heads)
                .with_dropout(0.0)
                .init(device),
        };
        let norm = || {
            LayerNormConfig::new(self.embed_dims)
                .with_epsilon(self.ln_eps)
                .init(device)
        };
        DetrDecoderLayer {
            attentions: vec![attn(), attn()],
            norms: vec![norm(), norm(), norm()],
            ffns: vec![Ffn {
                layers: vec![
                    LinearConfig::new(self.embed_dims, self.ffn_dims).init(device),
                    LinearConfig::new(self.ffn_dims, self.embed_dims).init(device),
                ],
            }],
        }
    }
}

impl DetrDecoderLayer {
    /// # Shapes
    /// - `query`: `[n, l, c]` (batch-first; official is sequence-first, same math)
    /// - `key_value`: `[n, s, c]`
    /// - `query_pos`: `[1 | n, l, c]`, `key_pos`: `[1 | n, s, c]`
    /// - output: `[n, l, c]`
    pub fn forward(
        &self,
        query: Tensor<3>,
        key_value: Tensor<3>,
        query_pos: Tensor<3>,
        key_pos: Tensor<3>,
    ) -> Tensor<3> {
        self.forward_with(&Stock, query, key_value, query_pos, key_pos)
    }

    /// [`Self::forward`] with the attention on `ops` ([`crate::ops`]).
    pub fn forward_with(
        &self,
        ops: &impl Ops,
        query: Tensor<3>,
        key_value: Tensor<3>,
        query_pos: Tensor<3>,
        key_pos: Tensor<3>,
    ) -> Tensor<3> {
        let [n, l, c] = query.dims();
        let [_, s, _] = key_value.dims();
        let qp = query_pos.expand([n, l, c]);
        let kp = key_pos.expand([n, s, c]);
        // cross-attention: Q = q + pos, K = kv + pos, V = kv
        let ctx = ops.attend(
            &self.attentions[0].attn,
            query.clone() + qp.clone(),
            key_value.clone() + kp,
            key_value,
        );
        let q1 = self.norms[0].forward(query + ctx);
        // self-attention: Q = K = q1 + pos, V = q1
        let qk = q1.clone() + qp;
        let ctx = ops.attend(&self.attentions[1].attn, qk.clone(), qk, q1.clone());
        let q2 = self.norms[1].forward(q1 + ctx);
        // FFN with identity residual
        let ffn = &self.ffns[0].layers;
        let h = ffn[1].forward(relu(ffn[0].forward(q2.clone())));
        self.norms[2].forward(q2 + h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::count_params;

    #[test]
    fn layer_shapes_and_official_count() {
        let d = Device::flex();
        let layer = DetrDecoderLayerConfig::new().init(&d);
        assert_eq!(count_params(&layer).learnable, 1_053_440);
        let small = DetrDecoderLayerConfig::new()
            .with_embed_dims(16)
            .with_num_heads(4)
            .with_ffn_dims(32)
            .init(&d);
        let q = Tensor::random([3, 10, 16], burn::tensor::Distribution::Default, &d);
        let kv = Tensor::random([3, 7, 16], burn::tensor::Distribution::Default, &d);
        let out = small.forward(
            q,
            kv,
            Tensor::zeros([1, 10, 16], &d),
            Tensor::zeros([1, 7, 16], &d),
        );
        assert_eq!(out.dims(), [3, 10, 16]);
    }
}
