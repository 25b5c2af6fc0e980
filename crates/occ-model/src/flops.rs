//! Analytic FLOP estimate of one forward, per stage, for any [`ForecastOccConfig`], mirroring
//! what the Rust model computes (`ForecastOcc::forward_inner`, `forecastocc.rs`).
//!
//! Counting rule (that of PyTorch's `torch.utils.flop_counter.FlopCounterMode`, so the two can be
//! compared; `tools/bench_pytorch.py`): 2 FLOP per multiply-accumulate of convolutions (2D / 3D,
//! strided, dilated, grouped and depthwise, transposed), linear layers / matmuls and attention
//! (Q/K/V/output projections, `Q K^T` and `A V`). Biases, norms, activations, softmax,
//! elementwise arithmetic, interpolation, `grid_sample` and scatter pooling count 0. Hence the
//! `stereo` and `pooling` stages are 0 here; FlopCounterMode sees a few 3x3 geometry matmuls in
//! them (frustum lift, stereo grid) that the Rust model runs on the host.
//!
//! Stages (the names of the Rust bench JSON): `image_encoder`, `forecaster`, `stereo`,
//! `depth_net` (incl. `cost_volumn_net`), `pooling`, `pre_process`, `encoder_3d_backbone`,
//! `encoder_3d_neck`, `head`.
//!
//! Spec: official-spec.md §1.9 (shapes), §2.1 (EfficientNet), §2.2 (SECONDFPN), §3 (forecasting
//! module, decoder layer §3.4), §5.3 (DepthNet), §5.4 (cost volume), §5.5 (pooling), §1.7 / §1.8
//! (forecast lifting, 3D fusion), §6.1 / §6.2 (CustomResNet3D, LSSFPN3D), §7 (head), §11 (paper
//! variants: bottleneck 3D encoder, Naive forecaster).

use crate::backbone::efficientnet::EfficientNetConfig;
use crate::config::ForecastOccConfig;
use crate::forecast::{ForecastConfig, ForecasterConfig, NaiveForecasterConfig, PdcastConfig};
use crate::neck::second_fpn::{Resample, SecondFpnConfig};
use crate::view::{DepthNetConfig, MLP_INPUT_DIM};
use crate::voxel::resnet3d::{Block3dKind, CustomResNet3dConfig};

/// The stage names, in forward order.
pub const STAGE_NAMES: [&str; 9] = [
    "image_encoder",
    "forecaster",
    "stereo",
    "depth_net",
    "pooling",
    "pre_process",
    "encoder_3d_backbone",
    "encoder_3d_neck",
    "head",
];

/// What forward to count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FlopOptions {
    /// Samples per batch.
    pub batch: usize,
    /// Also run the current-time slot (`[prev, current]`) through the 3D encoder, 3D neck and
    /// head, and lift frame t-1 for it (its DepthNet and `pre_process_net`), as the official code
    /// does (and discards at test time). Everything else stays the Rust inference path
    /// (`ForwardMode::Inference`, incl. the official-compat deduplication).
    pub include_current_slot: bool,
    /// Encode only the newest frame's images (the older frames' features come from a cache).
    pub streaming: bool,
    /// Count the 3D FPN as the official code runs it (1x1x1 conv on the full-resolution
    /// concatenation of the upsampled stages) instead of the per-stage form the Rust model
    /// runs (each stage's weight slice at the stage's own resolution, `voxel::fpn3d`).
    pub concat_fpn: bool,
}

impl Default for FlopOptions {
    /// One sample, the Rust inference forward.
    fn default() -> Self {
        Self {
            batch: 1,
            include_current_slot: false,
            streaming: false,
            concat_fpn: false,
        }
    }
}

/// FLOPs of one stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageFlop {
    /// One of [`STAGE_NAMES`].
    pub name: &'static str,
    /// FLOPs (2 per multiply-accumulate).
    pub flop: f64,
}

/// Per-stage estimate, stages in [`STAGE_NAMES`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct FlopEstimate {
    /// One entry per stage.
    pub stages: Vec<StageFlop>,
}

impl FlopEstimate {
    /// Sum over the stages.
    pub fn total(&self) -> f64 {
        self.stages.iter().map(|s| s.flop).sum()
    }

    /// FLOPs of stage `name` (`None` for an unknown name).
    pub fn stage(&self, name: &str) -> Option<f64> {
        self.stages.iter().find(|s| s.name == name).map(|s| s.flop)
    }
}

/// Output length of a convolution along one axis (PyTorch / burn formula).
pub fn conv_out_len(
    n: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    dilation: usize,
) -> usize {
    (n + 2 * padding - dilation * (kernel - 1) - 1) / stride + 1
}

/// FLOPs of a convolution: `2 * batch * out_positions * c_out * (c_in / groups) * kernel_volume`.
pub fn conv_flop(
    batch: usize,
    channels: [usize; 2],
    kernel_volume: usize,
    groups: usize,
    out_positions: usize,
) -> f64 {
    let [cin, cout] = channels;
    2.0 * (batch * out_positions) as f64 * (cout * (cin / groups) * kernel_volume) as f64
}

/// FLOPs of a linear layer on `rows` vectors (also a `[rows, c_in] x [c_in, c_out]` matmul).
pub fn linear_flop(rows: usize, c_in: usize, c_out: usize) -> f64 {
    2.0 * rows as f64 * (c_in * c_out) as f64
}

/// FLOPs of one multi-head attention on `batch` sequences, `lq` queries, `lk` keys, width
/// `embed` (any head count): Q, K, V and output projections plus `Q K^T` and `A V`.
pub fn attention_flop(batch: usize, lq: usize, lk: usize, embed: usize) -> f64 {
    let proj = 2.0 * linear_flop(lq, embed, embed) + 2.0 * linear_flop(lk, embed, embed);
    let scores = 2.0 * 2.0 * (lq * lk) as f64 * embed as f64;
    batch as f64 * (proj + scores)
}

/// Backbone + neck on `images` images of `hw`: `(flop, stereo map [h, w], neck map [h, w])`.
fn image_encoder(
    bb: &EfficientNetConfig,
    neck: &SecondFpnConfig,
    images: usize,
    hw: [usize; 2],
) -> (f64, [usize; 2], [usize; 2]) {
    // TF-SAME padding: every layer maps n to ceil(n / stride)
    let down = |[h, w]: [usize; 2], s: usize| [h.div_ceil(s), w.div_ceil(s)];
    let area = |[h, w]: [usize; 2]| h * w;
    let last = *bb.out_indices.last().unwrap_or(&0);
    let mut flop = 0.0;
    let mut feats = Vec::new();
    // layer 0: stem 3x3 s2
    let mut x = down(hw, 2);
    flop += conv_flop(images, [bb.in_channels, bb.stem_channels()], 9, 1, area(x));
    if bb.out_indices.contains(&0) {
        feats.push(x);
    }
    for (i, layer) in bb.block_specs().iter().enumerate().take(last) {
        for b in layer {
            let mid = b.mid_channels;
            if mid != b.in_channels {
                flop += conv_flop(images, [b.in_channels, mid], 1, 1, area(x));
            }
            x = down(x, b.stride);
            flop += conv_flop(images, [mid, mid], b.kernel * b.kernel, mid, area(x));
            // squeeze-excitation: two 1x1 convs on the pooled 1x1 map
            flop += 2.0 * conv_flop(images, [mid, b.squeeze_channels], 1, 1, 1);
            flop += conv_flop(images, [mid, b.out_channels], 1, 1, area(x));
        }
        if bb.out_indices.contains(&(i + 1)) {
            feats.push(x);
        }
    }
    if last == 6 {
        let last_in = bb.layer_channels()[5];
        flop += conv_flop(images, [last_in, bb.head_channels()], 1, 1, area(x));
        feats.push(x);
    }
    let mut neck_hw = [0, 0];
    for (i, f) in feats.iter().enumerate() {
        let ch = [neck.in_channels[i], neck.out_channels[i]];
        let [h, w] = *f;
        match neck.resample[i] {
            Resample::Down(k) => {
                neck_hw = [conv_out_len(h, k, k, 0, 1), conv_out_len(w, k, k, 0, 1)];
                flop += conv_flop(images, ch, k * k, 1, area(neck_hw));
            }
            // counted on the input positions (each input pixel scatters a k x k patch)
            Resample::Up(k) => {
                neck_hw = [h * k, w * k];
                flop += conv_flop(images, ch, k * k, 1, h * w);
            }
        }
    }
    (flop, feats[0], neck_hw)
}

/// Forecaster on `seqs = b * n_cam` camera maps of `l` tokens, width `c`.
fn forecaster(cfg: &ForecasterConfig, b: usize, n: usize, hw: [usize; 2], c: usize) -> f64 {
    let l = hw[0] * hw[1];
    match cfg {
        ForecasterConfig::Transformer(f) => transformer_forecaster(f, b * n, l, c),
        ForecasterConfig::Naive(f) => naive_forecaster(f, b * n, l),
        ForecasterConfig::Pdcast(f) => pdcast_forecaster(f, b * n, hw),
    }
}

/// PDCast (reconstructed): the temporal merge, then per horizon `depth` Swin blocks (QKV,
/// window attention and the output projection on the padded map, the MLP on the real tokens)
/// and the output head (pdcast-reconstructed.md §4.2).
fn pdcast_forecaster(f: &PdcastConfig, seqs: usize, hw: [usize; 2]) -> f64 {
    let (c, w) = (f.width, f.window);
    let l = seqs * hw[0] * hw[1];
    let padded = seqs * hw[0].div_ceil(w) * w * hw[1].div_ceil(w) * w;
    let merge = linear_flop(l, f.num_context * f.embed_dims, c);
    let block = linear_flop(padded, c, 3 * c)
        + 2.0 * 2.0 * (padded * w * w * c) as f64 // Q K^T and A V over each window
        + linear_flop(padded, c, c)
        + linear_flop(l, c, f.mlp_ratio * c)
        + linear_flop(l, f.mlp_ratio * c, c);
    let head = linear_flop(l, c, f.embed_dims);
    merge + f.num_future_frames as f64 * (f.depth as f64 * block + head)
}

fn transformer_forecaster(f: &ForecastConfig, seqs: usize, l: usize, c: usize) -> f64 {
    let per_layer = 2.0 * attention_flop(seqs, l, l, c) // cross- and self-attention
        + linear_flop(seqs * l, c, f.mlp_ratio * c)
        + linear_flop(seqs * l, f.mlp_ratio * c, c) // FFN
        + 3.0 * linear_flop(seqs * l, c, c); // future-state MLP after every layer
    (f.num_future_frames * f.context_schedule.len()) as f64 * per_layer
}

fn naive_forecaster(f: &NaiveForecasterConfig, seqs: usize, l: usize) -> f64 {
    let (c, p, t) = (f.embed_dims, f.proj_dims, f.num_context);
    let proj = conv_flop(seqs, [c, p], 1, 1, l);
    let per_horizon = conv_flop(seqs, [p * t, p], 9, 1, l)
        + conv_flop(seqs, [p, p], 9, 1, l)
        + conv_flop(seqs, [p, c], 1, 1, l)
        + proj; // the new forecast is projected into the window (also after the last horizon)
    t as f64 * proj + f.num_future_frames as f64 * per_horizon
}

/// DepthNet on `m` neck maps of `hw` (stereo: with a cost volume of `stereo_hw`).
fn depth_net(dn: &DepthNetConfig, m: usize, hw: [usize; 2], stereo_hw: [usize; 2]) -> f64 {
    let (cin, mid, d) = (dn.in_channels, dn.mid_channels, dn.depth_channels);
    let (am, p) = (dn.aspp_mid_channels, hw[0] * hw[1]);
    let mut flop = conv_flop(m, [cin, mid], 9, 1, p); // reduce_conv
    // camera MLPs (27 -> mid -> mid) and SE gates (two 1x1 convs on [m, mid, 1, 1]), x2 branches
    flop += 2.0 * (linear_flop(m, MLP_INPUT_DIM, mid) + linear_flop(m, mid, mid));
    flop += 2.0 * 2.0 * conv_flop(m, [mid, mid], 1, 1, 1);
    flop += conv_flop(m, [mid, dn.context_channels], 1, 1, p);
    let depth_in = if dn.stereo {
        let h1 = stereo_hw.map(|n| conv_out_len(n, 3, 2, 1, 1));
        let h2 = h1.map(|n| conv_out_len(n, 3, 2, 1, 1));
        flop += conv_flop(m, [d, d], 9, 1, h1[0] * h1[1]);
        flop += conv_flop(m, [d, d], 9, 1, h2[0] * h2[1]);
        mid + d
    } else {
        mid
    };
    // BasicBlock(depth_in -> mid, 1x1 downsample), 2 x BasicBlock(mid)
    flop += conv_flop(m, [depth_in, mid], 9, 1, p) + conv_flop(m, [mid, mid], 9, 1, p);
    if depth_in != mid {
        flop += conv_flop(m, [depth_in, mid], 1, 1, p);
    }
    flop += 4.0 * conv_flop(m, [mid, mid], 9, 1, p);
    // ASPP: 1x1, three dilated 3x3 (same size), pooled 1x1, 5*am -> mid 1x1
    flop += conv_flop(m, [mid, am], 1, 1, p) + 3.0 * conv_flop(m, [mid, am], 9, 1, p);
    flop += conv_flop(m, [mid, am], 1, 1, 1) + conv_flop(m, [5 * am, mid], 1, 1, p);
    flop + conv_flop(m, [mid, d], 1, 1, p) // out_conv
}

/// CustomResNet3D on `n` volumes `[zyx]`: `(flop, per-stage dims)`.
pub fn resnet3d_flop(
    cfg: &CustomResNet3dConfig,
    n: usize,
    zyx: [usize; 3],
) -> (f64, Vec<[usize; 3]>) {
    let vol = |d: [usize; 3]| d[0] * d[1] * d[2];
    let mut flop = 0.0;
    let mut dims = zyx;
    let mut cin = cfg.in_channels;
    let mut stages = Vec::new();
    for (s, &cout) in cfg.channels.iter().enumerate() {
        for blk in 0..cfg.num_blocks[s] {
            let (i, stride) = if blk == 0 {
                (cin, cfg.strides[s])
            } else {
                (cout, 1)
            };
            let out = dims.map(|a| conv_out_len(a, 3, stride, 1, 1));
            match cfg.block {
                Block3dKind::Basic => {
                    flop += conv_flop(n, [i, cout], 27, 1, vol(out));
                    flop += conv_flop(n, [cout, cout], 27, 1, vol(out));
                    if blk == 0 {
                        flop += conv_flop(n, [i, cout], 27, 1, vol(out)); // 3x3x3 downsample
                    }
                }
                Block3dKind::Bottleneck => {
                    let mid = cout / cfg.bottleneck_expansion;
                    flop += conv_flop(n, [i, mid], 1, 1, vol(dims));
                    flop += conv_flop(n, [mid, mid], 27, 1, vol(out));
                    flop += conv_flop(n, [mid, cout], 1, 1, vol(out));
                    if i != cout || stride != 1 {
                        flop += conv_flop(n, [i, cout], 1, 1, vol(out));
                    }
                }
            }
            dims = out;
        }
        cin = cout;
        stages.push(dims);
    }
    (flop, stages)
}

/// The estimate for one forward of `cfg` (see [`FlopOptions`]).
pub fn estimate(cfg: &ForecastOccConfig, opts: FlopOptions) -> FlopEstimate {
    let b = opts.batch;
    let n = cfg.num_cams;
    let f = cfg.num_context();
    let nh = cfg.num_horizons();
    let vt = &cfg.img_view_transformer;
    let c = cfg.img_neck.total_out_channels();

    // 1. image encoder: every context frame, or only the newest when streaming
    let images = if opts.streaming { b * n } else { b * f * n };
    let (image_encoder, stereo_hw, neck_hw) =
        image_encoder(&cfg.img_backbone, &cfg.img_neck, images, vt.image_size);
    // 2. forecaster on [b, n] current queries
    let forecaster = forecaster(&cfg.forecast_head, b, n, neck_hw, c);
    // 3. DepthNet: frame t (and t-1 for the current slot) with cost volumes, then the horizons
    //    (zero cost volumes)
    let prev = usize::from(opts.include_current_slot);
    let depth_net = depth_net(&vt.depth_net, (1 + prev + nh) * b * n, neck_hw, stereo_hw);
    // 4. pre_process_net: (prev +) current + the lifted horizons (official-compat inference
    //    computes +1 s and the shared zero volume once)
    let dedupe = !cfg.lift_all_horizons && nh > 1;
    let distinct = if dedupe { 2 } else { nh };
    let [gx, gy, gz] = vt.grid_dims;
    let volumes = (1 + prev + distinct) * b;
    let (pre_process, _) = resnet3d_flop(&cfg.pre_process_net, volumes, [gz, gy, gx]);
    // 5. 3D encoder, 3D FPN and head on the fused slots
    let slots = (distinct + usize::from(opts.include_current_slot)) * b;
    let (encoder, stage_dims) = resnet3d_flop(&cfg.img_bev_encoder_backbone, slots, [gz, gy, gx]);
    let fine = stage_dims.first().map_or(0, |d| d[0] * d[1] * d[2]);
    let fpn = &cfg.img_bev_encoder_neck;
    let neck_3d = if opts.concat_fpn {
        conv_flop(slots, [fpn.in_channels, fpn.out_channels], 1, 1, fine)
    } else {
        cfg.img_bev_encoder_backbone
            .channels
            .iter()
            .zip(&stage_dims)
            .map(|(&ci, d)| conv_flop(slots, [ci, fpn.out_channels], 1, 1, d[0] * d[1] * d[2]))
            .sum()
    };
    let hd = &cfg.head;
    let head = conv_flop(slots, [hd.in_channels, hd.conv_channels], 27, 1, fine)
        + linear_flop(slots * fine, hd.conv_channels, hd.hidden_channels)
        + linear_flop(slots * fine, hd.hidden_channels, hd.num_classes);

    let flops = [
        image_encoder,
        forecaster,
        0.0, // stereo: grid_sample + abs-diff sums + softmax, no MACs
        depth_net,
        0.0, // pooling: host geometry + scatter-add
        pre_process,
        encoder,
        neck_3d,
        head,
    ];
    FlopEstimate {
        stages: STAGE_NAMES
            .iter()
            .zip(flops)
            .map(|(&name, flop)| StageFlop { name, flop })
            .collect(),
    }
}

/// The reduced configuration of `tools/bench_pytorch.py --small`: `official_nuscenes` (all
/// network widths official) with 2 cameras, 128x352 images, a 50x50x8 grid at 1.6 m from
/// (-40, -40, -1) and the official 88 depth bins.
pub fn small_bench_config() -> ForecastOccConfig {
    let mut cfg = ForecastOccConfig::official_nuscenes().with_cameras(2);
    let vt = &mut cfg.img_view_transformer;
    vt.image_size = [128, 352];
    vt.voxel_size_m = 1.6;
    vt.grid_dims = [50, 50, 8];
    cfg
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::forecast::NaiveForecasterConfig;

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs().max(f64::MIN_POSITIVE)
    }

    #[test]
    fn single_conv_and_linear_by_hand() {
        // 3x3 conv 4 -> 8 on a 1x4x5x5 map, padding 1: 25 outputs x 8 x 4 x 9 MACs
        assert_eq!(conv_out_len(5, 3, 1, 1, 1), 5);
        assert_eq!(conv_flop(1, [4, 8], 9, 1, 25), 2.0 * 25.0 * 8.0 * 4.0 * 9.0);
        // stride 2 and dilation 2 shrink the output as PyTorch does
        assert_eq!(conv_out_len(7, 3, 2, 1, 1), 4);
        assert_eq!(conv_out_len(10, 3, 1, 0, 2), 6);
        assert_eq!(conv_out_len(10, 3, 1, 2, 2), 10);
        // depthwise: one input channel per output channel
        assert_eq!(
            conv_flop(2, [6, 6], 25, 6, 10),
            2.0 * 2.0 * 10.0 * 6.0 * 25.0
        );
        assert_eq!(linear_flop(10, 3, 7), 420.0);
    }

    #[test]
    fn attention_by_hand() {
        // 1 sequence, 2 queries, 3 keys, width 4: projections (2 + 3 + 3 + 2) * 16 MACs,
        // Q K^T 2 * 3 * 4 MACs, A V 2 * 3 * 4 MACs
        let macs = (2 + 3 + 3 + 2) * 16 + 2 * 3 * 4 + 2 * 3 * 4;
        assert_eq!(attention_flop(1, 2, 3, 4), 2.0 * macs as f64);
        assert_eq!(attention_flop(5, 2, 3, 4), 5.0 * attention_flop(1, 2, 3, 4));
    }

    #[test]
    fn official_forecaster_by_hand() {
        // 6 cameras x 704 tokens x 256 ch, 3 horizons x 8 layers; per layer cross + self attention
        // (4 l c^2 + 2 l^2 c MACs each), FFN 2 l c 4c, future-state MLP 3 l c^2
        let (n, l, c) = (6.0, 704.0, 256.0);
        let per_layer =
            n * (2.0 * (4.0 * l * c * c + 2.0 * l * l * c) + 8.0 * l * c * c + 3.0 * l * c * c);
        let est = estimate(
            &ForecastOccConfig::official_nuscenes(),
            FlopOptions::default(),
        );
        assert_eq!(est.stage("forecaster"), Some(2.0 * 24.0 * per_layer));
    }

    #[test]
    fn stages_are_named_and_ordered() {
        let est = estimate(&ForecastOccConfig::tiny(), FlopOptions::default());
        let names: Vec<&str> = est.stages.iter().map(|s| s.name).collect();
        assert_eq!(names, STAGE_NAMES);
        assert_eq!(est.stage("stereo"), Some(0.0));
        assert_eq!(est.stage("pooling"), Some(0.0));
        assert_eq!(est.stage("nope"), None);
        assert!(
            est.stages
                .iter()
                .filter(|s| s.name != "stereo" && s.name != "pooling")
                .all(|s| s.flop > 0.0)
        );
        assert_eq!(est.total(), est.stages.iter().map(|s| s.flop).sum::<f64>());
    }

    #[test]
    fn streaming_encodes_one_frame_of_four() {
        for name in ["official_nuscenes", "tiny", "kitti_mono"] {
            let cfg = ForecastOccConfig::preset(name).expect("preset");
            let full = estimate(&cfg, FlopOptions::default());
            let stream = estimate(
                &cfg,
                FlopOptions {
                    streaming: true,
                    ..FlopOptions::default()
                },
            );
            assert!(stream.total() < full.total(), "{name}");
            let ratio =
                stream.stage("image_encoder").unwrap() / full.stage("image_encoder").unwrap();
            assert!(
                rel(ratio, 1.0 / cfg.num_context() as f64) < 1e-12,
                "{name}: {ratio}"
            );
            for s in STAGE_NAMES.iter().filter(|&&s| s != "image_encoder") {
                assert_eq!(stream.stage(s), full.stage(s), "{name} {s}");
            }
        }
    }

    #[test]
    fn current_slot_adds_one_slot_of_encoder_neck_and_head_and_the_lifting_of_t_minus_1() {
        for name in [
            "official_nuscenes",
            "official_compat",
            "paper_nuscenes",
            "tiny",
        ] {
            let cfg = ForecastOccConfig::preset(name).expect("preset");
            let inf = estimate(&cfg, FlopOptions::default());
            let off = estimate(
                &cfg,
                FlopOptions {
                    include_current_slot: true,
                    ..FlopOptions::default()
                },
            );
            let slots = if cfg.lift_all_horizons {
                cfg.num_horizons()
            } else {
                2
            };
            // frame t-1: one more DepthNet frame (of 1 + horizons) and pre_process_net volume
            // (of 1 + distinct horizons)
            let nh = cfg.num_horizons();
            for s in STAGE_NAMES {
                let (a, b) = (inf.stage(s).unwrap(), off.stage(s).unwrap());
                let share = match s {
                    "encoder_3d_backbone" | "encoder_3d_neck" | "head" => Some(slots),
                    "depth_net" => Some(1 + nh),
                    "pre_process" => Some(1 + slots),
                    _ => None,
                };
                match share {
                    Some(k) => assert!(rel(b - a, a / k as f64) < 1e-12, "{name} {s}: {a} -> {b}"),
                    None => assert_eq!(a, b, "{name} {s}"),
                }
            }
        }
    }

    #[test]
    fn linear_in_batch() {
        let cfg = ForecastOccConfig::tiny();
        let one = estimate(&cfg, FlopOptions::default());
        let three = estimate(
            &cfg,
            FlopOptions {
                batch: 3,
                ..FlopOptions::default()
            },
        );
        for (a, b) in one.stages.iter().zip(&three.stages) {
            assert!(rel(b.flop, 3.0 * a.flop) < 1e-12, "{}", a.name);
        }
    }

    #[test]
    fn official_compat_deduplicates_the_zero_horizons() {
        let a = estimate(
            &ForecastOccConfig::official_nuscenes(),
            FlopOptions::default(),
        );
        let b = estimate(
            &ForecastOccConfig::official_compat(),
            FlopOptions::default(),
        );
        // 4 vs 3 pre-processed volumes (current + horizons), 3 vs 2 encoder slots
        let pre = |e: &FlopEstimate| e.stage("pre_process").unwrap();
        assert!(rel(pre(&b), pre(&a) * 3.0 / 4.0) < 1e-12);
        let enc = |e: &FlopEstimate| e.stage("encoder_3d_backbone").unwrap();
        assert!(rel(enc(&b), enc(&a) * 2.0 / 3.0) < 1e-12);
        assert_eq!(a.stage("depth_net"), b.stage("depth_net"));
    }

    #[test]
    fn variants_change_the_right_stages() {
        let off = estimate(
            &ForecastOccConfig::official_nuscenes(),
            FlopOptions::default(),
        );
        let paper = estimate(&ForecastOccConfig::paper_nuscenes(), FlopOptions::default());
        // 12 decoder layers per horizon instead of 8
        assert!(
            rel(
                paper.stage("forecaster").unwrap(),
                off.stage("forecaster").unwrap() * 1.5
            ) < 1e-12
        );
        // bottleneck encoder is cheaper than the basic one; the paper head is wider
        assert!(
            paper.stage("encoder_3d_backbone").unwrap() < off.stage("encoder_3d_backbone").unwrap()
        );
        assert!(paper.stage("head").unwrap() > off.stage("head").unwrap());
        assert_eq!(paper.stage("image_encoder"), off.stage("image_encoder"));
        // Naive forecaster: 4 projections + 3 x (two 3x3 fusions, deprojection, projection)
        let mut naive = ForecastOccConfig::official_nuscenes();
        let nf = NaiveForecasterConfig::new();
        naive.forecast_head = ForecasterConfig::Naive(nf.clone());
        let seqs_l = 6.0 * 704.0;
        let (c, p) = (256.0, 64.0);
        let proj = 2.0 * seqs_l * c * p;
        let expect =
            4.0 * proj + 3.0 * (2.0 * seqs_l * (4.0 * p * p * 9.0 + p * p * 9.0 + p * c) + proj);
        let got = estimate(&naive, FlopOptions::default())
            .stage("forecaster")
            .unwrap();
        assert!(rel(got, expect) < 1e-12, "{got} vs {expect}");
    }

    /// `tools/bench_pytorch.py --small --skip-current-slot --json-out F` (PyTorch 2.15.0 CPU,
    /// FlopCounterMode in a separate untimed forward, seed 0): per-stage FLOPs of the reference
    /// at [`small_bench_config`], 4 encoder slots (official) and 3 (skip_current_slot).
    const TORCH_SMALL_OFFICIAL: [(&str, f64); 9] = [
        ("image_encoder", 14_530_543_616.0),
        ("forecaster", 24_083_693_568.0),
        ("stereo", 61_456_600.0),
        ("depth_net", 19_783_936_000.0),
        ("pooling", 3_345_624.0),
        ("pre_process", 66_355_200_000.0),
        ("encoder_3d_backbone", 162_140_258_304.0),
        ("encoder_3d_neck", 4_587_520_000.0),
        ("head", 9_359_360_000.0),
    ];
    const TORCH_SMALL_SKIP: [(&str, f64); 3] = [
        ("encoder_3d_backbone", 121_605_193_728.0),
        ("encoder_3d_neck", 3_440_640_000.0),
        ("head", 7_019_520_000.0),
    ];
    /// FlopCounterMode's `stereo` / `pooling` FLOPs are the 3x3 geometry matmuls of the stereo
    /// grid (`gen_grid`: inverse(post_rot), rot K^-1, K, post_rot[:2, :2] = 9 + 9 + 9 + 4 MACs
    /// per point) and the frustum lift (`get_lidar_coor`: 9 + 9 + 9), plus one 3x3 x 3x3 product
    /// per camera and frame, over frames t and t-1. The Rust model does them on the host in f64
    /// and the estimate counts 0 for them.
    fn torch_geometry_flop(cfg: &ForecastOccConfig) -> (f64, f64) {
        let vt = &cfg.img_view_transformer;
        let d = vt.depth_net.depth_channels;
        let cams = 2 * cfg.num_cams; // frames t and t-1
        let [hs, ws] = vt.stereo_size();
        let [h, w] = vt.feature_size();
        let stereo = 2 * (31 * cams * d * hs * ws + 27 * cams);
        let lift = 2 * (27 * cams * d * h * w + 27 * cams);
        (stereo as f64, lift as f64)
    }

    #[test]
    fn small_config_agrees_with_pytorch_flop_counter() {
        let cfg = small_bench_config();
        let official = estimate(
            &cfg,
            FlopOptions {
                include_current_slot: true,
                concat_fpn: true,
                ..FlopOptions::default()
            },
        );
        let (stereo_geometry, lift_geometry) = torch_geometry_flop(&cfg);
        for (name, torch) in TORCH_SMALL_OFFICIAL {
            let ours = official.stage(name).unwrap();
            match name {
                "stereo" => assert!(ours == 0.0 && torch == stereo_geometry, "{torch}"),
                "pooling" => assert!(ours == 0.0 && torch == lift_geometry, "{torch}"),
                _ => assert_eq!(ours, torch, "{name}"),
            }
        }
        let skip = estimate(
            &cfg,
            FlopOptions {
                concat_fpn: true,
                ..FlopOptions::default()
            },
        );
        for (name, torch) in TORCH_SMALL_SKIP {
            assert_eq!(skip.stage(name).unwrap(), torch, "{name}");
        }
    }

    #[test]
    fn official_full_size_matches_the_issue_figures() {
        // the figures measured with the reference: 8.5 TFLOP in all, 3D encoder 5.1, pre_process 2.1 (5 volumes), 3D FPN 0.15;
        // the official code runs 4 encoder slots (current time + 3 horizons)
        let cfg = ForecastOccConfig::official_nuscenes();
        let est = estimate(
            &cfg,
            FlopOptions {
                include_current_slot: true,
                concat_fpn: true,
                ..FlopOptions::default()
            },
        );
        let t = 1e12;
        for (name, issue) in [
            ("encoder_3d_backbone", 5.1),
            ("pre_process", 2.1),
            ("encoder_3d_neck", 0.15),
        ] {
            let ours = est.stage(name).unwrap() / t;
            assert!(rel(ours, issue) < 0.03, "{name}: {ours} TFLOP vs {issue}");
        }
        assert!(
            rel(est.total() / t, 8.5) < 0.03,
            "total {}",
            est.total() / t
        );
        // the Rust inference path skips one of the 4 slots and frame t-1's lifting (1 of the 5
        // pre_process_net volumes, 6 of the 6 x (2 + 3) DepthNet images)
        let inf = estimate(
            &cfg,
            FlopOptions {
                concat_fpn: true,
                ..FlopOptions::default()
            },
        );
        let saved = |s: &str| est.stage(s).unwrap() - inf.stage(s).unwrap();
        for (stage, share) in [
            ("encoder_3d_backbone", 4.0),
            ("encoder_3d_neck", 4.0),
            ("head", 4.0),
            ("pre_process", 5.0),
            ("depth_net", 5.0),
        ] {
            let expected = est.stage(stage).unwrap() / share;
            assert!(rel(saved(stage), expected) < 1e-12, "{stage}");
        }
        assert_eq!(saved("image_encoder"), 0.0);
        assert_eq!(saved("forecaster"), 0.0);
    }

    #[test]
    fn per_stage_fpn_counts_each_stage_at_its_own_resolution() {
        // official: stages 64 @ 16x200x200, 128 @ 8x100x100, 256 @ 4x50x50 -> 64 channels,
        // 3 inference slots; the concatenated form is 448 -> 64 at 16x200x200
        let cfg = ForecastOccConfig::official_nuscenes();
        let per_stage = estimate(&cfg, FlopOptions::default());
        let concat = estimate(
            &cfg,
            FlopOptions {
                concat_fpn: true,
                ..FlopOptions::default()
            },
        );
        let slot =
            2.0 * (64.0 * 64.0 * 640_000.0 + 128.0 * 64.0 * 80_000.0 + 256.0 * 64.0 * 10_000.0);
        assert_eq!(per_stage.stage("encoder_3d_neck").unwrap(), 3.0 * slot);
        assert_eq!(
            concat.stage("encoder_3d_neck").unwrap(),
            3.0 * 2.0 * 448.0 * 64.0 * 640_000.0
        );
    }
}
