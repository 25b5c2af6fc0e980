//! The composed ForecastOcc detector: encode the context frames (frozen EfficientNet + SECONDFPN),
//! forecast future image features, lift the current and previous frames with the stereo DepthNet
//! and the forecasts with a zero cost volume, fuse in 3D (prev+current, current+each horizon),
//! encode (CustomResNet3D + LSSFPN3D) and predict voxel logits.
//!
//! Spec: official-spec.md §1.2 (frame roles), §1.6 (context extraction, no-grad past frames),
//! §1.7 (forecast lifting and the official-compat quirk), §1.8 (3D fusion), §1.10 (head/outputs).
//!
//! Behaviour switches: [`ForecastOccConfig::lift_all_horizons`] (default on; off reproduces §1.7);
//! [`ForwardMode::Inference`] skips the current-time encoder slot (the official code computes and
//! discards it) together with the lifting of frame t-1, which feeds only that slot (its stereo
//! cost volume, DepthNet, pooling and `pre_process_net`), and, in official-compat mode, encodes
//! the identical +2 s / +3 s inputs once.
//!
//! The forwards are written once against [`crate::ops::Stages`]: [`ForecastOcc::forward`] runs
//! them on burn's ops, the compiled CPU engine ([`crate::engine`]) on its kernels.

use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::prelude::*;

use crate::backbone::efficientnet::EfficientNet;
use crate::common::{ConvModule3d, StageClock};
use crate::config::ForecastOccConfig;
use crate::forecast::Forecaster;
use crate::head::occ_head_forward;
use crate::neck::second_fpn::SecondFpn;
use crate::ops::{Stages, Stock};
use crate::view::voxel_pool::PoolIndexHost;
use crate::view::{CameraGeometry, DepthNetOutput, MLP_INPUT_DIM, ViewTransformer, mlp_input};
use crate::voxel::fpn3d::LssFpn3d;
use crate::voxel::resnet3d::CustomResNet3d;

/// Geometry of one sample.
#[derive(Debug, Clone)]
pub struct SampleGeometry {
    /// `cams[frame][cam]`, frames in image order (0 = current t, 1 = t-1, ...).
    pub cams: Vec<Vec<CameraGeometry>>,
    /// `curr2adj[frame][cam]`: camera at `frame` -> the same camera at `frame + 1` (older),
    /// needed for frames 0 and 1 (stereo).
    pub curr2adj: Vec<Vec<[[f64; 4]; 4]>>,
    /// BEV data augmentation (identity in the official config).
    pub bda: [[f64; 3]; 3],
}

impl SampleGeometry {
    /// Builds the geometry of one sample from flat, **frame-major** per-image lists (entry
    /// `frame * num_cams + cam`, the official layout of official-spec.md §1.3).
    ///
    /// # Panics
    /// If the lists do not all hold `num_frames * num_cams` entries (a programmer error).
    pub fn from_frame_major(
        num_cams: usize,
        intrins: &[[[f64; 3]; 3]],
        post_rot: &[[[f64; 3]; 3]],
        post_tran: &[[f64; 3]],
        sensor2keyego: &[[[f64; 4]; 4]],
        curr2adj: &[[[f64; 4]; 4]],
        bda: [[f64; 3]; 3],
    ) -> Self {
        assert!(
            num_cams > 0,
            "SampleGeometry::from_frame_major: num_cams must be positive"
        );
        let len = intrins.len();
        assert!(
            len.is_multiple_of(num_cams)
                && [
                    post_rot.len(),
                    post_tran.len(),
                    sensor2keyego.len(),
                    curr2adj.len()
                ]
                .iter()
                .all(|&l| l == len),
            "SampleGeometry::from_frame_major: per-image lists of unequal length or not a \
             multiple of num_cams ({num_cams})"
        );
        let num_frames = len / num_cams;
        let cams = (0..num_frames)
            .map(|fr| {
                (0..num_cams)
                    .map(|c| {
                        let i = fr * num_cams + c;
                        CameraGeometry {
                            intrins: intrins[i],
                            post_rot: post_rot[i],
                            post_tran: post_tran[i],
                            sensor2keyego: sensor2keyego[i],
                        }
                    })
                    .collect()
            })
            .collect();
        let curr2adj = curr2adj.chunks(num_cams).map(<[_]>::to_vec).collect();
        Self {
            cams,
            curr2adj,
            bda,
        }
    }
}

/// Model input.
#[derive(Debug, Clone)]
pub struct ForecastOccInput {
    /// `[b, num_context, n_cam, 3, h, w]`, frames `[t, t-1, t-2, t-3]` (official order).
    pub images: Tensor<6>,
    /// Optional `[b, num_horizons, n_cam, 3, h, w]` future images (+1 s, +2 s, +3 s); their encoded
    /// features are the Future-State-Alignment targets (training).
    pub future_images: Option<Tensor<6>>,
    /// One entry per sample.
    pub geometry: Vec<SampleGeometry>,
}

/// What the forward computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForwardMode {
    /// The official training batch: current slot + every horizon, nothing deduplicated.
    Train,
    /// Horizons only; identical encoder inputs (official-compat +2 s / +3 s) computed once.
    Inference,
}

/// Wall-clock seconds per stage of one forward ([`ForecastOcc::forward_timed`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Backbone + neck (context frames and future targets).
    pub image_encoder_s: f64,
    /// Forecaster.
    pub forecaster_s: f64,
    /// Stereo cost volumes of the two observed frames.
    pub stereo_s: f64,
    /// DepthNet (observed frames and forecasts).
    pub depth_net_s: f64,
    /// Pooling-index construction + voxel pooling.
    pub pooling_s: f64,
    /// `pre_process_net` on every lifted volume.
    pub pre_process_s: f64,
    /// 3D encoder backbone (`img_bev_encoder_backbone`).
    pub encoder_3d_backbone_s: f64,
    /// 3D FPN (`img_bev_encoder_neck`).
    pub encoder_3d_neck_s: f64,
    /// `final_conv` + `predicter`.
    pub head_s: f64,
}

impl StageTimes {
    /// `(stage name, seconds)` in forward order; the names are the ones `flops::estimate` and
    /// `tools/bench_pytorch.py` use.
    pub fn stages(&self) -> [(&'static str, f64); 9] {
        [
            ("image_encoder", self.image_encoder_s),
            ("forecaster", self.forecaster_s),
            ("stereo", self.stereo_s),
            ("depth_net", self.depth_net_s),
            ("pooling", self.pooling_s),
            ("pre_process", self.pre_process_s),
            ("encoder_3d_backbone", self.encoder_3d_backbone_s),
            ("encoder_3d_neck", self.encoder_3d_neck_s),
            ("head", self.head_s),
        ]
    }

    /// Sum over the stages.
    pub fn total_s(&self) -> f64 {
        self.stages().iter().map(|(_, t)| t).sum()
    }
}

/// Model output.
#[derive(Debug, Clone)]
pub struct ForecastOccOutput {
    /// Current-time logits `[b, x, y, z, classes]` (train mode only).
    pub current_logits: Option<Tensor<5>>,
    /// Forecast logits `[num_horizons * b, x, y, z, classes]`, horizon-major (+1 s block first).
    pub future_logits: Tensor<5>,
    /// Per-layer forecasts `[num_horizons * b, n_cam, c, h, w]` for deep supervision.
    pub forecast_per_layer: Vec<Tensor<5>>,
    /// Encoded future images `[num_horizons * b, n_cam, c, h, w]` (when future images were given).
    pub future_targets: Option<Tensor<5>>,
    /// Depth probabilities `[(1 + num_horizons) * b * n_cam, d, h, w]`: current cameras, then each
    /// horizon's cameras.
    pub depth: Tensor<4>,
    /// Number of horizons.
    pub num_horizons: usize,
}

impl ForecastOccOutput {
    /// Logits of horizon `h` (0 = +1 s): `[b, x, y, z, classes]`.
    pub fn horizon_logits(&self, h: usize) -> Tensor<5> {
        let [nb, _, _, _, _] = self.future_logits.dims();
        let b = nb / self.num_horizons;
        self.future_logits.clone().narrow(0, h * b, b)
    }

    /// Arg-max classes `[num_horizons * b, x, y, z]` (the official `future_occ`).
    pub fn future_occupancy(&self) -> Tensor<4, Int> {
        let [n, x, y, z, _] = self.future_logits.dims();
        self.future_logits.clone().argmax(4).reshape([n, x, y, z])
    }
}

/// The ForecastOcc model; field names are the official state-dict prefixes.
#[derive(Module, Debug)]
pub struct ForecastOcc {
    /// EfficientNet-B3 (frozen, eval-mode BN, when `freeze_image_encoder` is on: every preset).
    pub img_backbone: EfficientNet,
    /// SECONDFPN (frozen like `img_backbone`).
    pub img_neck: SecondFpn,
    /// Forecaster.
    pub forecast_head: Forecaster,
    /// DepthNet + lift + pooling.
    pub img_view_transformer: ViewTransformer,
    /// 3D block on every lifted volume.
    pub pre_process_net: CustomResNet3d,
    /// 3D encoder.
    pub img_bev_encoder_backbone: CustomResNet3d,
    /// 3D FPN.
    pub img_bev_encoder_neck: LssFpn3d,
    /// Head conv.
    pub final_conv: ConvModule3d,
    /// Head MLP (official indices 0 and 2).
    pub predicter: Vec<Linear>,
    /// Cameras per frame.
    pub num_cams: usize,
    /// Context frames.
    pub num_context: usize,
    /// Horizons.
    pub num_horizons: usize,
    /// See [`ForecastOccConfig::lift_all_horizons`].
    pub lift_all_horizons: bool,
    /// Training-only head on the current frame's context features, `[m, C_ctx, h, w] ->
    /// [m, classes, h, w]` ([`ForecastOccConfig::image_semantic_head`]; `None` in the official
    /// model, so its state dict is unchanged).
    pub image_semantic_head: Option<Conv2d>,
}

/// Encoded images.
#[derive(Debug, Clone)]
pub struct EncodedImages {
    /// Stride-4 backbone features (stereo) `[m, c_s, h / 4, w / 4]`.
    pub stereo: Tensor<4>,
    /// Neck features `[m, c, h / 16, w / 16]`.
    pub neck: Tensor<4>,
}

/// Encoded context frames of a batch, frame-major as the model input.
#[derive(Debug, Clone)]
pub struct EncodedFrames {
    /// Neck features `[b, f, n, c, h, w]`, frames `[t, t-1, ...]`.
    pub neck: Tensor<6>,
    /// Stereo features `[b, f, n, c_s, h_s, w_s]`.
    pub stereo: Tensor<6>,
}

impl ForecastOccConfig {
    /// Builds the model (validates that the sub-configs fit together).
    pub fn init(&self, device: &Device) -> ForecastOcc {
        let bb_out = self.img_backbone.out_channels();
        assert!(
            self.img_neck.in_channels == bb_out,
            "ForecastOccConfig: img_neck.in_channels {:?} != backbone outputs {bb_out:?}",
            self.img_neck.in_channels
        );
        let c = self.img_neck.total_out_channels();
        let vt = &self.img_view_transformer;
        assert!(
            vt.depth_net.in_channels == c,
            "ForecastOccConfig: depth_net.in_channels {} != neck output {c}",
            vt.depth_net.in_channels
        );
        let strides = self.img_backbone.layer_strides();
        assert!(
            strides[self.img_backbone.out_indices[0]] == vt.stereo_downsample,
            "ForecastOccConfig: the first backbone output must have stride {}",
            vt.stereo_downsample
        );
        assert!(
            !vt.depth_net.stereo || vt.downsample == 4 * vt.stereo_downsample,
            "ForecastOccConfig: downsample {} must be 4 x stereo_downsample {} with stereo",
            vt.downsample,
            vt.stereo_downsample
        );
        assert!(
            bb_out[0].is_multiple_of(vt.stereo_group_size),
            "ForecastOccConfig: stereo channels {} not divisible by stereo_group_size {}",
            bb_out[0],
            vt.stereo_group_size
        );
        let ctx = vt.depth_net.context_channels;
        assert!(
            self.pre_process_net.in_channels == ctx,
            "ForecastOccConfig: pre_process_net.in_channels != context channels {ctx}"
        );
        let pre_out = *self.pre_process_net.channels.last().unwrap_or(&0);
        assert!(
            self.img_bev_encoder_backbone.in_channels == 2 * pre_out,
            "ForecastOccConfig: encoder in_channels must be 2 x pre_process output ({})",
            2 * pre_out
        );
        assert!(
            self.img_bev_encoder_neck.in_channels
                == self.img_bev_encoder_backbone.channels.iter().sum::<usize>(),
            "ForecastOccConfig: img_bev_encoder_neck.in_channels must be the sum of encoder stages"
        );
        assert!(
            self.head.in_channels == self.img_bev_encoder_neck.out_channels,
            "ForecastOccConfig: head.in_channels != 3D neck output"
        );
        if let crate::forecast::ForecasterConfig::Transformer(f) = &self.forecast_head {
            assert!(
                f.embed_dims == c,
                "ForecastOccConfig: forecaster embed_dims {} != neck {c}",
                f.embed_dims
            );
            assert!(
                f.num_cams == self.num_cams,
                "ForecastOccConfig: forecaster num_cams != num_cams"
            );
        }
        assert!(
            self.num_context() >= 3,
            "ForecastOccConfig: stereo lifting needs >= 3 context frames"
        );
        let mut img_backbone = self.img_backbone.init(device);
        let mut img_neck = self.img_neck.init(device);
        if self.freeze_image_encoder {
            img_backbone = img_backbone.freeze();
            img_neck = img_neck.freeze();
        }
        ForecastOcc {
            img_backbone,
            img_neck,
            forecast_head: self.forecast_head.init(device),
            img_view_transformer: vt.init(device),
            pre_process_net: self.pre_process_net.init(device),
            img_bev_encoder_backbone: self.img_bev_encoder_backbone.init(device),
            img_bev_encoder_neck: self.img_bev_encoder_neck.init(device),
            final_conv: self.head.init_final_conv(device),
            predicter: self.head.init_predicter(device),
            num_cams: self.num_cams,
            num_context: self.num_context(),
            num_horizons: self.num_horizons(),
            lift_all_horizons: self.lift_all_horizons,
            image_semantic_head: self
                .image_semantic_head
                .then(|| Conv2dConfig::new([ctx, self.head.num_classes], [1, 1]).init(device)),
        }
    }
}

impl ForecastOcc {
    /// Backbone + neck.
    ///
    /// # Shapes
    /// - `images`: `[m, 3, h, w]` -> stereo `[m, c_s, h/4, w/4]`, neck `[m, c, h/16, w/16]`
    pub fn encode_images(&self, images: Tensor<4>) -> EncodedImages {
        // the images follow the weights' dtype (f16 / bf16 inference, the f64 reference:
        // `crate::precision`)
        let images = crate::common::in_dtype_of(images, &self.final_conv.conv.weight.val());
        self.encode_features(self.img_backbone.forward(images).features)
    }

    /// The neck on backbone features (finest first): the stereo map is the finest one.
    pub(crate) fn encode_features(&self, feats: Vec<Tensor<4>>) -> EncodedImages {
        let stereo = feats[0].clone();
        let neck = self.img_neck.forward(feats);
        EncodedImages { stereo, neck }
    }

    /// 3D encoder + head on a batch of fused volumes.
    ///
    /// # Shapes
    /// - `x`: `[s, 2 c_ctx, z, y, x]` -> logits `[s, x, y, z, classes]`
    pub fn encode_volume(&self, x: Tensor<5>) -> Tensor<5> {
        let stages = self.img_bev_encoder_backbone.forward(x).stages;
        let v = self.img_bev_encoder_neck.forward(stages);
        occ_head_forward(&self.final_conv, &self.predicter, v)
    }

    pub(crate) fn pre_process(&self, v: Tensor<5>) -> Tensor<5> {
        self.pre_process_net
            .forward(v)
            .stages
            .pop()
            .expect("pre_process_net has a stage")
    }

    pub(crate) fn mlp_inputs(
        &self,
        geometry: &[SampleGeometry],
        frame: usize,
        device: &Device,
    ) -> Tensor<2> {
        let mut data = Vec::with_capacity(geometry.len() * self.num_cams * MLP_INPUT_DIM);
        for g in geometry {
            for (cam, key) in g.cams[frame].iter().zip(&g.cams[0]) {
                data.extend_from_slice(&mlp_input(cam, key, &g.bda));
            }
        }
        Tensor::from_data(
            TensorData::new(data, [geometry.len() * self.num_cams, MLP_INPUT_DIM]),
            device,
        )
    }

    /// Stereo cost volume of one observed frame (`frame` 0 or 1) against the frame before it
    /// (no-grad inputs); `None` when the config has no stereo branch.
    pub(crate) fn observed_cost_volume(
        &self,
        stages: &impl Stages,
        frame: usize,
        stereo_curr: Tensor<4>,
        stereo_prev: Tensor<4>,
        geometry: &[SampleGeometry],
    ) -> Option<Tensor<4>> {
        let vt = &self.img_view_transformer;
        vt.config.depth_net.stereo.then(|| {
            let cams: Vec<CameraGeometry> = geometry
                .iter()
                .flat_map(|g| g.cams[frame].iter().copied())
                .collect();
            let k2s: Vec<[[f64; 4]; 4]> = geometry
                .iter()
                .flat_map(|g| g.curr2adj[frame].iter().copied())
                .collect();
            stages.cost_volume(
                self,
                stereo_curr.detach(),
                stereo_prev.detach(),
                &cams,
                &k2s,
            )
        })
    }

    /// Pools, runs `pre_process_net` and returns the fused pairs' logits on the stock ops:
    /// `[slots * b, x, y, z, classes]`, slots (of `b` samples each) the current-time pair
    /// `[t-1, t]` when `l.prev` is given, then `[t, horizon]` per distinct horizon.
    pub(crate) fn fuse_and_encode(&self, l: &Lifted<'_>, times: &mut StageTimes) -> Tensor<5> {
        let mut clock = StageClock::start();
        let vt = &self.img_view_transformer;
        let (b, nh) = (l.batch, self.num_horizons);
        let device = l.cur.0.depth.device();
        let prev = l.prev.map(|(out, idx)| {
            let vol = vt.pool(out, &idx.to_device(&device), b).detach();
            clock.lap(&mut times.pooling_s);
            let bev = self.pre_process(vol).detach();
            clock.lap(&mut times.pre_process_s);
            bev
        });
        let (cur_out, index_cur) = l.cur;
        let index_cur_dev = index_cur.to_device(&device);
        let vol_cur = vt.pool(cur_out, &index_cur_dev, b);
        clock.lap(&mut times.pooling_s);
        let bev_cur = self.pre_process(vol_cur);
        clock.lap(&mut times.pre_process_s);
        let pre = l.fut.map(|fut| {
            let (index, out_batch) = l.fut_index(self);
            let index = index.map_or(index_cur_dev, |i| i.to_device(&device));
            let vol = vt.pool(fut, &index, out_batch);
            clock.lap(&mut times.pooling_s);
            let pre = self.pre_process(vol);
            clock.lap(&mut times.pre_process_s);
            pre
        });
        let mut slots = Vec::new();
        if let Some(bev_prev) = prev {
            slots.push(Tensor::cat(vec![bev_prev, bev_cur.clone()], 1));
        }
        if let Some(pre) = pre {
            for k in 0..l.distinct_horizons(nh) {
                let fb = pre.clone().narrow(0, k * b, b);
                slots.push(Tensor::cat(vec![bev_cur.clone(), fb], 1));
            }
        }
        let stages = self
            .img_bev_encoder_backbone
            .forward(Tensor::cat(slots, 0))
            .stages;
        clock.lap(&mut times.encoder_3d_backbone_s);
        let v = self.img_bev_encoder_neck.forward(stages);
        clock.lap(&mut times.encoder_3d_neck_s);
        let logits = occ_head_forward(&self.final_conv, &self.predicter, v);
        clock.lap(&mut times.head_s);
        logits
    }

    /// The forward pass.
    ///
    /// # Shapes
    /// - see [`ForecastOccInput`] and [`ForecastOccOutput`]
    pub fn forward(&self, input: &ForecastOccInput, mode: ForwardMode) -> ForecastOccOutput {
        self.forward_on(&Stock, input, mode, &mut StageTimes::default())
    }

    /// [`Self::forward`] with wall-clock time per stage (meaningful on eager CPU backends).
    pub fn forward_timed(
        &self,
        input: &ForecastOccInput,
        mode: ForwardMode,
    ) -> (ForecastOccOutput, StageTimes) {
        let mut times = StageTimes::default();
        let out = self.forward_on(&Stock, input, mode, &mut times);
        (out, times)
    }

    /// The forward pass on `stages`.
    pub(crate) fn forward_on(
        &self,
        stages: &impl Stages,
        input: &ForecastOccInput,
        mode: ForwardMode,
        times: &mut StageTimes,
    ) -> ForecastOccOutput {
        let mut clock = StageClock::start();
        let [b, f, n, _, hi, wi] = input.images.dims();
        assert!(
            f == self.num_context,
            "ForecastOcc: expected {} frames (got {f})",
            self.num_context
        );
        assert!(
            n == self.num_cams,
            "ForecastOcc: expected {} cameras (got {n})",
            self.num_cams
        );
        // 1. image encoder on every context frame
        let enc = stages.encode_images(self, input.images.clone().reshape([b * f * n, 3, hi, wi]));
        let [_, c, h, w] = enc.neck.dims();
        let [_, cs, hs, ws] = enc.stereo.dims();
        let neck = enc.neck.reshape([b, f, n, c, h, w]);
        let stereo = enc.stereo.reshape([b, f, n, cs, hs, ws]);
        clock.lap(&mut times.image_encoder_s);
        self.forward_features_on(
            stages,
            EncodedFrames { neck, stereo },
            input.future_images.as_ref(),
            &input.geometry,
            mode,
            times,
        )
    }

    /// The forward pass from already encoded context frames (see [`crate::streaming`], which
    /// keeps the encodings of the last frames so that a new frame costs one image encoding).
    ///
    /// # Shapes
    /// - `frames.neck`: `[b, f, n, c, h, w]`, `frames.stereo`: `[b, f, n, c_s, h_s, w_s]`,
    ///   frames `[t, t-1, ..., t-f+1]` as in [`ForecastOccInput::images`]
    /// - `future_images`: as [`ForecastOccInput::future_images`]
    pub fn forward_features(
        &self,
        frames: EncodedFrames,
        future_images: Option<&Tensor<6>>,
        geometry: &[SampleGeometry],
        mode: ForwardMode,
        times: &mut StageTimes,
    ) -> ForecastOccOutput {
        self.forward_features_on(&Stock, frames, future_images, geometry, mode, times)
    }

    /// [`Self::forward_features`] on `stages`.
    pub(crate) fn forward_features_on(
        &self,
        stages: &impl Stages,
        frames: EncodedFrames,
        future_images: Option<&Tensor<6>>,
        geometry: &[SampleGeometry],
        mode: ForwardMode,
        times: &mut StageTimes,
    ) -> ForecastOccOutput {
        let mut clock = StageClock::start();
        let EncodedFrames { neck, stereo } = frames;
        let [b, f, n, c, h, w] = neck.dims();
        let [_, _, _, cs, hs, ws] = stereo.dims();
        assert!(
            f == self.num_context && n == self.num_cams,
            "ForecastOcc: expected {} frames of {} cameras (got {f} x {n})",
            self.num_context,
            self.num_cams
        );
        assert!(
            geometry.len() == b,
            "ForecastOcc: one SampleGeometry per sample"
        );
        let nh = self.num_horizons;
        let device = neck.device();
        let vt = &self.img_view_transformer;
        // frames >= 1 carry no gradient (§1.6)
        let frame_neck = |k: usize| {
            let x = neck.clone().narrow(1, k, 1).reshape([b, n, c, h, w]);
            if k == 0 { x } else { x.detach() }
        };
        let frame_stereo = |k: usize| {
            stereo
                .clone()
                .narrow(1, k, 1)
                .reshape([b * n, cs, hs, ws])
                .detach()
        };

        // 2. forecast from [t-3, ..., t-1] + t
        let past = Tensor::cat((1..f).rev().map(frame_neck).collect(), 1); // [b, (f-1) n, c, h, w]
        let current = frame_neck(0);
        let forecast = self
            .forecast_head
            .forward_with(stages, past, current.clone());
        clock.lap(&mut times.forecaster_s);

        // 3. alignment targets
        let future_targets = future_images.map(|fi| {
            let [_, nhf, _, _, hi, wi] = fi.dims();
            let x = fi.clone().swap_dims(0, 1).reshape([nhf * b * n, 3, hi, wi]);
            stages
                .encode_images(self, x)
                .neck
                .detach()
                .reshape([nhf * b, n, c, h, w])
        });
        clock.lap(&mut times.image_encoder_s);

        // 4. pooling indices: per frame geometry, computed once and reused (BEVPool-v2); frame
        // t-1 feeds only the current-time slot, which inference skips (its stereo, depth, pooling
        // and pre_process_net would be discarded)
        let with_current = mode == ForwardMode::Train;
        let frustum_dims = vt.frustum().dims();
        let rig = |k: usize| -> Vec<&[CameraGeometry]> {
            geometry.iter().map(|g| g.cams[k].as_slice()).collect()
        };
        let bdas: Vec<[[f64; 3]; 3]> = geometry.iter().map(|g| g.bda).collect();
        let index_cur = vt.pool_index(&rig(0), &bdas);
        let index_prev = with_current.then(|| vt.pool_index(&rig(1), &bdas));
        clock.lap(&mut times.pooling_s);

        // 5. depth and context of t-1 (train only) and t with their cost volumes
        let cv_prev = with_current.then(|| {
            self.observed_cost_volume(stages, 1, frame_stereo(1), frame_stereo(2), geometry)
        });
        let cv_cur =
            self.observed_cost_volume(stages, 0, frame_stereo(0), frame_stereo(1), geometry);
        clock.lap(&mut times.stereo_s);
        let prev_out = cv_prev.map(|cv| {
            vt.depth_with(
                stages,
                frame_neck(1).reshape([b * n, c, h, w]),
                self.mlp_inputs(geometry, 1, &device),
                cv,
            )
        });
        let cur_out = vt.depth_with(
            stages,
            current.reshape([b * n, c, h, w]),
            self.mlp_inputs(geometry, 0, &device),
            cv_cur,
        );

        // 6. the forecasts with the current geometry and a zero cost volume (§1.7)
        let futures = forecast.futures.clone().reshape([nh * b * n, c, h, w]);
        let mlp_cur = self.mlp_inputs(geometry, 0, &device).repeat_dim(0, nh);
        let depth_bins = vt.config.depth_net.depth_channels;
        let zero_cv = vt
            .config
            .depth_net
            .stereo
            .then(|| Tensor::zeros([nh * b * n, depth_bins, hs, ws], &device));
        let fut_out = vt.depth_with(stages, futures, mlp_cur, zero_cv);
        clock.lap(&mut times.depth_net_s);

        // 7. pooling, pre_process_net, 3D fusion, encoder, head
        let dedupe = mode == ForwardMode::Inference && !self.lift_all_horizons && nh > 1;
        let lifted = Lifted {
            prev: prev_out.as_ref().zip(index_prev.as_ref()),
            cur: (&cur_out, &index_cur),
            fut: Some(&fut_out),
            batch: b,
            frustum_dims,
            dedupe,
        };
        let logits = stages.fuse_and_encode(self, &lifted, times);
        let off = if with_current { b } else { 0 };
        let current_logits = with_current.then(|| logits.clone().narrow(0, 0, b));
        let future_logits = if dedupe {
            let first = logits.clone().narrow(0, off, b);
            let rest = logits.narrow(0, off + b, b);
            Tensor::cat(
                std::iter::once(first)
                    .chain(std::iter::repeat_n(rest, nh - 1))
                    .collect(),
                0,
            )
        } else {
            logits.narrow(0, off, nh * b)
        };
        let depth = Tensor::cat(vec![cur_out.depth, fut_out.depth], 0);
        ForecastOccOutput {
            current_logits,
            future_logits,
            forecast_per_layer: forecast.per_layer,
            future_targets,
            depth,
            num_horizons: nh,
        }
    }
}

/// What the 3D half of the forward pass starts from: the DepthNet outputs and pooling indices.
/// Its slots (of `batch` samples each) are the current-time pair `[t-1, t]` when `prev` is
/// given, then `[t, horizon]` per distinct horizon when `fut` is.
pub(crate) struct Lifted<'a> {
    /// t-1 (only with the current-time slot).
    pub(crate) prev: Option<(&'a DepthNetOutput, &'a PoolIndexHost)>,
    /// t.
    pub(crate) cur: (&'a DepthNetOutput, &'a PoolIndexHost),
    /// The forecasts, `[horizon * b * n, ..]`, pooled with the current geometry (`None`: the
    /// current-occupancy forward).
    pub(crate) fut: Option<&'a DepthNetOutput>,
    /// Samples.
    pub(crate) batch: usize,
    /// Frustum `[d, h, w]`.
    pub(crate) frustum_dims: [usize; 3],
    /// Official-compat inference: +2 s / +3 s share one input, encoded once.
    pub(crate) dedupe: bool,
}

impl Lifted<'_> {
    /// The pooling index of the forecasts (`None`: the current frame's index) and the number of
    /// volumes pooled: every horizon lifted, or (official-compat, §1.7) the geometry covering
    /// batch block 0 only and the rest zero (two blocks when deduplicated).
    pub(crate) fn fut_index(&self, model: &ForecastOcc) -> (Option<PoolIndexHost>, usize) {
        let (b, nh) = (self.batch, model.num_horizons);
        if model.lift_all_horizons {
            let idx = self
                .cur
                .1
                .repeat_batches(nh, model.num_cams, self.frustum_dims);
            (Some(idx), nh * b)
        } else if self.dedupe {
            (None, 2 * b)
        } else {
            (None, nh * b)
        }
    }

    /// Distinct forecast slots encoded (when `fut` is given): 2 when deduplicated (+1 s and the
    /// shared later input), else one per horizon.
    pub(crate) fn distinct_horizons(&self, nh: usize) -> usize {
        if self.dedupe { 2 } else { nh }
    }
}

/// A synthetic batch for tests and demos: `n_cam` cameras evenly spread in yaw at the ego origin,
/// a static ego (identity `curr2adj`), random images.
pub fn synthetic_input(
    cfg: &ForecastOccConfig,
    batch: usize,
    with_future: bool,
    device: &Device,
) -> ForecastOccInput {
    use crate::view::{IDENTITY3, IDENTITY4};
    let [hi, wi] = cfg.img_view_transformer.image_size;
    let n = cfg.num_cams;
    let f = cfg.num_context();
    let cams: Vec<CameraGeometry> = (0..n)
        .map(|i| {
            CameraGeometry::pinhole_forward(
                wi as f64 / 2.0,
                [(wi as f64 - 1.0) / 2.0, (hi as f64 - 1.0) / 2.0],
                [0.0, 0.0, 0.5],
            )
            .yawed(i as f64 * std::f64::consts::TAU / n as f64)
        })
        .collect();
    let geometry = (0..batch)
        .map(|_| SampleGeometry {
            cams: vec![cams.clone(); f],
            curr2adj: vec![vec![IDENTITY4; n]; f],
            bda: IDENTITY3,
        })
        .collect();
    let dist = burn::tensor::Distribution::Normal(0.0, 1.0);
    ForecastOccInput {
        images: Tensor::random([batch, f, n, 3, hi, wi], dist, device),
        future_images: with_future
            .then(|| Tensor::random([batch, cfg.num_horizons(), n, 3, hi, wi], dist, device)),
        geometry,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::is_running_stat;
    use burn::module::{ModuleVisitor, Param};
    use burn::tensor::Gradients;

    fn assert_shapes(cfg: &ForecastOccConfig) {
        let d = Device::flex();
        let model = cfg.init(&d);
        let input = synthetic_input(cfg, 1, true, &d);
        let out = model.forward(&input, ForwardMode::Train);
        let [gx, gy, gz] = cfg.img_view_transformer.grid_dims;
        let nh = cfg.num_horizons();
        let n = cfg.num_cams;
        let k = cfg.head.num_classes;
        let c = cfg.img_neck.total_out_channels();
        let [h, w] = cfg.img_view_transformer.feature_size();
        let dbins = cfg.img_view_transformer.depth_net.depth_channels;
        assert_eq!(out.future_logits.dims(), [nh, gx, gy, gz, k]);
        assert_eq!(
            out.current_logits.as_ref().map(|t| t.dims()),
            Some([1, gx, gy, gz, k])
        );
        assert_eq!(
            out.forecast_per_layer.len(),
            model.forecast_head_num_layers()
        );
        for p in &out.forecast_per_layer {
            assert_eq!(p.dims(), [nh, n, c, h, w]);
        }
        assert_eq!(
            out.future_targets.as_ref().map(|t| t.dims()),
            Some([nh, n, c, h, w])
        );
        assert_eq!(out.depth.dims(), [(1 + nh) * n, dbins, h, w]);
        assert_eq!(out.future_occupancy().dims(), [nh, gx, gy, gz]);
        let inf = model.forward(&input, ForwardMode::Inference);
        assert!(inf.current_logits.is_none());
        assert_eq!(inf.future_logits.dims(), [nh, gx, gy, gz, k]);
    }

    #[test]
    fn tiny_model_shapes() {
        assert_shapes(&ForecastOccConfig::tiny());
    }

    #[test]
    fn kitti_mono_tiny_model_shapes() {
        assert_shapes(&ForecastOccConfig::kitti_mono_tiny());
    }

    #[test]
    fn naive_forecaster_drops_in() {
        let mut cfg = ForecastOccConfig::tiny();
        cfg.forecast_head = crate::forecast::ForecasterConfig::Naive(
            crate::forecast::NaiveForecasterConfig::new()
                .with_embed_dims(32)
                .with_proj_dims(8),
        );
        assert_shapes(&cfg);
    }

    fn max_abs_diff(a: Tensor<5>, b: Tensor<5>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    #[test]
    fn official_compat_gives_identical_later_horizons_and_the_default_does_not() {
        let d = Device::flex();
        let cfg = ForecastOccConfig::tiny();
        let input = synthetic_input(&cfg, 1, false, &d);
        // the same weights in both modes: only the switch differs
        let mut model = cfg.init(&d);
        let default_out = model.forward(&input, ForwardMode::Inference);
        model.lift_all_horizons = false;
        for mode in [ForwardMode::Inference, ForwardMode::Train] {
            let compat = model.forward(&input, mode);
            assert!(
                max_abs_diff(compat.horizon_logits(1), compat.horizon_logits(2)) == 0.0,
                "{mode:?}"
            );
            // +1 s is lifted identically in both modes
            let diff = crate::tolerance::relative_deviation(
                compat.horizon_logits(0),
                default_out.horizon_logits(0),
            );
            let bound = crate::tolerance::model_budget(&model, &cfg).between_two_f32_paths();
            eprintln!("compat vs default +1 s: rel diff {diff:.2e}, bound {bound:.2e}");
            assert!(
                diff <= bound,
                "{mode:?}: +1 s differs by {diff:.3e} > {bound:.3e}"
            );
        }
        assert!(max_abs_diff(default_out.horizon_logits(1), default_out.horizon_logits(2)) > 1e-6);
        // in compat mode +2 s does not depend on the forecaster
        let compat = model.forward(&input, ForwardMode::Inference);
        assert!(max_abs_diff(compat.horizon_logits(1), default_out.horizon_logits(1)) > 1e-6);
    }

    /// Visits every float parameter with its dotted path.
    struct GradCheck<'a> {
        grads: &'a Gradients,
        path: Vec<String>,
        missing: Vec<String>,
        leaked: Vec<String>,
        trainable: usize,
        frozen: usize,
    }

    impl ModuleVisitor for GradCheck<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if is_running_stat(&self.path) {
                return;
            }
            let name = self.path.join(".");
            let frozen_prefix = name.starts_with("img_backbone") || name.starts_with("img_neck");
            let t = param.val();
            let grad = t.grad(self.grads);
            if frozen_prefix {
                self.frozen += 1;
                if t.is_require_grad() || grad.is_some() {
                    self.leaked.push(name);
                }
            } else {
                self.trainable += 1;
                let nonzero = grad.is_some_and(|g| g.abs().sum().into_scalar::<f32>() > 0.0);
                if !t.is_require_grad() || !nonzero {
                    self.missing.push(name);
                }
            }
        }
    }

    #[test]
    fn gradients_reach_every_trainable_parameter_and_no_frozen_one() {
        let d = Device::flex().autodiff();
        let cfg = ForecastOccConfig::tiny();
        let model = cfg.init(&d);
        let input = synthetic_input(&cfg, 1, true, &d);
        let out = model.forward(&input, ForwardMode::Train);
        let dist = burn::tensor::Distribution::Normal(0.0, 1.0);
        let weigh5 = |t: Tensor<5>| (t.clone() * t.random_like(dist)).sum();
        let mut loss = weigh5(out.future_logits.clone());
        loss = loss + weigh5(out.current_logits.clone().expect("train mode"));
        for p in &out.forecast_per_layer {
            loss = loss + weigh5(p.clone());
        }
        loss = loss + (out.depth.clone() * out.depth.random_like(dist)).sum();
        let grads = loss.backward();
        let mut check = GradCheck {
            grads: &grads,
            path: vec![],
            missing: vec![],
            leaked: vec![],
            trainable: 0,
            frozen: 0,
        };
        model.visit(&mut check);
        assert!(
            check.trainable > 100 && check.frozen > 100,
            "{} / {}",
            check.trainable,
            check.frozen
        );
        assert!(check.missing.is_empty(), "no gradient: {:?}", check.missing);
        assert!(
            check.leaked.is_empty(),
            "frozen but graded: {:?}",
            check.leaked
        );
    }
}
