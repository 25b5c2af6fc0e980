//! The current-occupancy forward (stage 1 of the official recipe; official-spec.md §1.6, §1.8):
//! frames `t`, `t-1`, `t-2` through the image encoder (gradient from `t` only), the stereo depth
//! of `t` (against `t-1`) and of `t-1` (against `t-2`, no grad), `t-1` lifted as the no-grad
//! previous volume, fused with `t` and decoded. The same modules in the same order as
//! [`ForecastOcc::forward`]'s current slot, without the forecaster.

use burn::prelude::*;

use crate::forecastocc::{ForecastOcc, ForecastOccInput, Lifted, StageTimes};
use crate::ops::{Stages, Stock};
use crate::view::CameraGeometry;

/// What [`ForecastOcc::forward_current`] returns.
#[derive(Debug, Clone)]
pub struct CurrentOutput {
    /// Occupancy logits of frame `t`, `[b, x, y, z, classes]`.
    pub logits: Tensor<5>,
    /// Depth distribution of frame `t`, `[b n, d, h, w]` (the depth loss's input).
    pub depth: Tensor<4>,
    /// Context features of frame `t`, `[b n, c, h, w]` (what is lifted; the input of
    /// [`ForecastOcc::image_semantic_head`]).
    pub context: Tensor<4>,
}

impl ForecastOcc {
    /// The current-occupancy forward (see the module docs). Frame `t` is encoded in a call of
    /// its own: with a trained encoder, train-mode BatchNorm would otherwise pool batch
    /// statistics over `t-1`/`t-2` as well, and its backward would pass gradient into the
    /// encoder through their activations although their outputs are detached.
    ///
    /// # Shapes
    /// - `input.images`: `[b, f, n, 3, h, w]`, `f >= 3`, frames `[t, t-1, t-2, ...]`
    pub fn forward_current(&self, input: &ForecastOccInput) -> CurrentOutput {
        self.forward_current_on(&Stock, input)
    }

    /// [`Self::forward_current`] on `stages` ([`crate::ops`]).
    pub(crate) fn forward_current_on(
        &self,
        stages: &impl Stages,
        input: &ForecastOccInput,
    ) -> CurrentOutput {
        let [b, f, n, _, hi, wi] = input.images.dims();
        let used = 3.min(f);
        let device = input.images.device();
        let vt = &self.img_view_transformer;
        let frames = |first: usize, len: usize| {
            input
                .images
                .clone()
                .narrow(1, first, len)
                .reshape([b * len * n, 3, hi, wi])
        };
        let cur = stages.encode_images(self, frames(0, 1));
        let past = stages.encode_images(self, frames(1, used - 1));
        let [_, c, h, w] = cur.neck.dims();
        let [_, cs, hs, ws] = cur.stereo.dims();
        let past_neck = past.neck.detach().reshape([b, used - 1, n, c, h, w]);
        let past_stereo = past.stereo.detach().reshape([b, used - 1, n, cs, hs, ws]);
        let frame_neck = |k: usize| match k {
            0 => cur.neck.clone(),
            _ => past_neck
                .clone()
                .narrow(1, k - 1, 1)
                .reshape([b * n, c, h, w]),
        };
        let frame_stereo = |k: usize| match k {
            0 => cur.stereo.clone(),
            _ => past_stereo
                .clone()
                .narrow(1, k - 1, 1)
                .reshape([b * n, cs, hs, ws]),
        };
        let depth_of = |frame: usize| {
            let cv = self.observed_cost_volume(
                stages,
                frame,
                frame_stereo(frame),
                frame_stereo(frame + 1),
                &input.geometry,
            );
            vt.depth_with(
                stages,
                frame_neck(frame),
                self.mlp_inputs(&input.geometry, frame, &device),
                cv,
            )
        };
        let rig = |k: usize| -> Vec<&[CameraGeometry]> {
            input
                .geometry
                .iter()
                .map(|g| g.cams[k].as_slice())
                .collect()
        };
        let bdas: Vec<[[f64; 3]; 3]> = input.geometry.iter().map(|g| g.bda).collect();
        let index_prev = vt.pool_index(&rig(1), &bdas);
        let index_cur = vt.pool_index(&rig(0), &bdas);
        let prev_out = depth_of(1);
        let cur_out = depth_of(0);
        let lifted = Lifted {
            prev: Some((&prev_out, &index_prev)),
            cur: (&cur_out, &index_cur),
            fut: None,
            batch: b,
            frustum_dims: vt.frustum().dims(),
            dedupe: false,
        };
        let logits = stages.fuse_and_encode(self, &lifted, &mut StageTimes::default());
        CurrentOutput {
            logits,
            depth: cur_out.depth,
            context: cur_out.context,
        }
    }
}
