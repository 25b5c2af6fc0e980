//! The seam between the model and whatever runs it. The model's forwards are written once,
//! against two traits:
//! - [`Ops`], the leaf operations that have a faster implementation than burn's: conv + BN (+
//!   residual) + activation in the DepthNet, and the forecaster's multi-head attention;
//! - [`Stages`], the stages of the forward that run as a whole elsewhere: the image encoder, the
//!   stereo cost volume, and the 3D half (pooling, `pre_process_net`, the fusion of each slot's
//!   pair, the 3D encoder and the head).
//!
//! [`Stock`] runs burn's ops on any backend (training, the GPU, the reference); the compiled CPU
//! engine ([`crate::engine::CpuForecastOcc`]) runs its folded kernels. Neither the model files nor
//! the burn modules know which one runs them.
//!
//! Spec: official-spec.md §1 (data flow), §3.4 (decoder layer attention), §5.3 (DepthNet),
//! §5.4 (cost volume), §5.5 and §1.8 (pooling, fusion, 3D encoder).

use burn::nn::BatchNorm;
use burn::nn::attention::{MhaInput, MultiHeadAttention};
use burn::nn::conv::Conv2d;
use burn::prelude::*;

use crate::common::Act;
use crate::forecastocc::{EncodedImages, ForecastOcc, Lifted, StageTimes};
use crate::view::CameraGeometry;

/// The leaf operations of the model's forwards.
pub trait Ops {
    /// `act(bn(conv(x)) + residual)`.
    ///
    /// # Shapes
    /// - `x`: `[n, c_in, h, w]`, `residual`: the output's shape -> `[n, c_out, h', w']`
    fn conv2d(
        &self,
        conv: &Conv2d,
        bn: Option<&BatchNorm>,
        act: Act,
        x: Tensor<4>,
        residual: Option<Tensor<4>>,
    ) -> Tensor<4>;

    /// `attn(q, k, v).context`.
    ///
    /// # Shapes
    /// - `q`: `[b, l, d]`, `k` / `v`: `[b, s, d]` -> `[b, l, d]`
    fn attend(
        &self,
        attn: &MultiHeadAttention,
        q: Tensor<3>,
        k: Tensor<3>,
        v: Tensor<3>,
    ) -> Tensor<3>;
}

/// The whole-stage operations of the model's forwards (see the module docs).
pub(crate) trait Stages: Ops {
    /// Backbone + neck of `[m, 3, h, w]` images.
    fn encode_images(&self, model: &ForecastOcc, images: Tensor<4>) -> EncodedImages;

    /// The stereo cost volume `[n, d, hs, ws]` of `curr` against `prev` (both `[n, c, hs, ws]`).
    fn cost_volume(
        &self,
        model: &ForecastOcc,
        curr: Tensor<4>,
        prev: Tensor<4>,
        cams: &[CameraGeometry],
        curr2adj: &[[[f64; 4]; 4]],
    ) -> Tensor<4>;

    /// Pools, runs `pre_process_net`, fuses each slot's pair and decodes it: logits
    /// `[slots * b, x, y, z, classes]` (slot order: see [`Lifted`]).
    fn fuse_and_encode(
        &self,
        model: &ForecastOcc,
        lifted: &Lifted<'_>,
        times: &mut StageTimes,
    ) -> Tensor<5>;
}

/// burn's own ops, on any backend.
#[derive(Debug, Clone, Copy, Default)]
pub struct Stock;

impl Ops for Stock {
    fn conv2d(
        &self,
        conv: &Conv2d,
        bn: Option<&BatchNorm>,
        act: Act,
        x: Tensor<4>,
        residual: Option<Tensor<4>>,
    ) -> Tensor<4> {
        let y = conv.forward(x);
        let y = match bn {
            Some(bn) => crate::common::batch_norm(bn, y),
            None => y,
        };
        let y = match residual {
            Some(r) => y + r,
            None => y,
        };
        act.apply(y)
    }

    fn attend(
        &self,
        attn: &MultiHeadAttention,
        q: Tensor<3>,
        k: Tensor<3>,
        v: Tensor<3>,
    ) -> Tensor<3> {
        attn.forward(MhaInput::new(q, k, v)).context
    }
}

impl Stages for Stock {
    fn encode_images(&self, model: &ForecastOcc, images: Tensor<4>) -> EncodedImages {
        model.encode_images(images)
    }

    fn cost_volume(
        &self,
        model: &ForecastOcc,
        curr: Tensor<4>,
        prev: Tensor<4>,
        cams: &[CameraGeometry],
        curr2adj: &[[[f64; 4]; 4]],
    ) -> Tensor<4> {
        model
            .img_view_transformer
            .cost_volume(curr, prev, cams, curr2adj)
    }

    fn fuse_and_encode(
        &self,
        model: &ForecastOcc,
        lifted: &Lifted<'_>,
        times: &mut StageTimes,
    ) -> Tensor<5> {
        model.fuse_and_encode(lifted, times)
    }
}
