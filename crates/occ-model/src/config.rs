//! The whole-model configuration and its named presets: `official_nuscenes` (the released code,
//! §1.9 shapes, §12 parameter counts), `paper_nuscenes` (the paper's variant where it differs,
//! §11), `kitti_mono` (monocular SemanticKITTI, §11 row 12) and `tiny` / `kitti_mono_tiny`
//! (same code, CPU-sized) for tests, and `demo` (CPU-sized like `tiny`, but six cameras and a
//! coarse grid over the whole Occ3D volume, for `forecastocc demo`). `official_compat` is `official_nuscenes` with the
//! §1.7 quirk reproduced.
//!
//! Every preset also ships as a human-editable TOML model file under `configs/` at the repo root,
//! read by [`ForecastOccConfig::from_toml_file`] (`crate::config_file`).
//!
//! Spec: official-spec.md §1.1, §1.9, §11, §12.

use burn::prelude::*;

use crate::backbone::efficientnet::EfficientNetConfig;
use crate::forecast::{ForecastConfig, ForecasterConfig};
use crate::head::OccHeadConfig;
use crate::neck::second_fpn::SecondFpnConfig;
use crate::view::{DepthNetConfig, ViewTransformerConfig};
use crate::voxel::fpn3d::LssFpn3dConfig;
use crate::voxel::resnet3d::CustomResNet3dConfig;

/// Names accepted by [`ForecastOccConfig::preset`].
pub const PRESET_NAMES: [&str; 8] = [
    "official_nuscenes",
    "official_compat",
    "paper_nuscenes",
    "pdcast_nuscenes",
    "kitti_mono",
    "tiny",
    "kitti_mono_tiny",
    "demo",
];

const GIB: u64 = 1 << 30;

/// Largest voxel tensor a model config may ask for (bytes, per sample): 64 GiB. A bigger grid
/// is refused when the config is loaded instead of aborting on an allocation failure.
pub const MAX_VOXEL_TENSOR_BYTES: u64 = 64 * GIB;

/// Configuration of [`crate::ForecastOcc`]; field names follow the official state-dict prefixes.
#[derive(Config, Debug)]
pub struct ForecastOccConfig {
    /// EfficientNet image backbone.
    pub img_backbone: EfficientNetConfig,
    /// SECONDFPN neck.
    pub img_neck: SecondFpnConfig,
    /// Forecaster (ForecastingModule, Naive or PDCast (reconstructed)).
    pub forecast_head: ForecasterConfig,
    /// View transformer (DepthNet, frusta, grid).
    pub img_view_transformer: ViewTransformerConfig,
    /// 3D block applied to every lifted volume.
    pub pre_process_net: CustomResNet3dConfig,
    /// 3D encoder.
    pub img_bev_encoder_backbone: CustomResNet3dConfig,
    /// 3D FPN.
    pub img_bev_encoder_neck: LssFpn3dConfig,
    /// `final_conv` + `predicter`.
    pub head: OccHeadConfig,
    /// Cameras per frame.
    pub num_cams: usize,
    /// Lift every horizon's forecast into its own volume (default). `false` = official-compat:
    /// only +1 s is splatted and later horizons get zero volumes (official-spec.md §1.7).
    #[config(default = true)]
    pub lift_all_horizons: bool,
    /// Freeze backbone + neck (no gradients, eval-mode BN), as the official training does.
    #[config(default = true)]
    pub freeze_image_encoder: bool,
    /// An auxiliary 1x1 conv from the DepthNet's context features to the class logits
    /// (`image_semantic_head`), which training supervises with per-pixel classes of the LiDAR
    /// points ([`crate::ForecastOcc::image_semantic_head`]). Not in the official model (off in
    /// every official preset); inference never runs it.
    #[config(default = false)]
    pub image_semantic_head: bool,
}

fn nuscenes_view(depth_net: DepthNetConfig) -> ViewTransformerConfig {
    ViewTransformerConfig::new(depth_net, [256, 704])
}

impl ForecastOccConfig {
    /// The released official model (official-spec.md §1, 60,289,723 learnable parameters).
    pub fn official_nuscenes() -> Self {
        let backbone = EfficientNetConfig::b3();
        let neck = SecondFpnConfig::forecastocc(backbone.out_channels(), vec![16, 24, 64, 152]);
        Self::new(
            backbone,
            neck,
            ForecasterConfig::Transformer(ForecastConfig::new()),
            nuscenes_view(DepthNetConfig::new()),
            CustomResNet3dConfig::pre_process(64),
            CustomResNet3dConfig::official_encoder(),
            LssFpn3dConfig::new(448, 64),
            OccHeadConfig::new(),
            6,
        )
    }

    /// The official model with the §1.7 quirk reproduced (only +1 s lifted).
    pub fn official_compat() -> Self {
        Self::official_nuscenes().with_lift_all_horizons(false)
    }

    /// The paper's variant (official-spec.md §11): `L = 3` decoder layers per context frame
    /// (12 per horizon, row 1); the 3D encoder of bottleneck blocks `[1, 2, 2]` with stage outputs
    /// 64 / 128 / 256 (row 3, expansion 4: [`CustomResNet3dConfig::paper_encoder`]); head Conv3d +
    /// BN + ReLU to 64 and a 128-wide MLP (row 4).
    pub fn paper_nuscenes() -> Self {
        let mut cfg = Self::official_nuscenes();
        cfg.forecast_head = ForecasterConfig::Transformer(
            ForecastConfig::new().with_context_schedule(ForecastConfig::blocked_schedule(3, 4)),
        );
        cfg.img_bev_encoder_backbone = CustomResNet3dConfig::paper_encoder();
        cfg.head = OccHeadConfig::new()
            .with_conv_channels(64)
            .with_conv_norm(true)
            .with_hidden_channels(128);
        cfg
    }

    /// The paper's PDCast baseline at full size: the official model with PDCast
    /// (reconstructed) at `forecast_head` (pdcast-reconstructed.md §3.3, its defaults).
    pub fn pdcast_nuscenes() -> Self {
        let mut cfg = Self::official_nuscenes();
        cfg.forecast_head = ForecasterConfig::Pdcast(crate::forecast::PdcastConfig::new());
        cfg
    }

    /// Monocular SemanticKITTI: 1 front camera, 192x640 input, 256x256x32 grid at 0.2 m from
    /// `(0, -25.6, -2)`, 20 classes. Depth bins `[2, 58) m` at 0.5 m (112; not given by the paper).
    pub fn kitti_mono() -> Self {
        let mut cfg = Self::official_nuscenes().with_cameras(1);
        let depth_net = DepthNetConfig::new().with_depth_channels(112);
        cfg.img_view_transformer = ViewTransformerConfig::new(depth_net, [192, 640])
            .with_depth_bins_m([2.0, 58.0, 0.5])
            .with_grid_lower_m([0.0, -25.6, -2.0])
            .with_voxel_size_m(0.2)
            .with_grid_dims([256, 256, 32]);
        cfg.head = cfg.head.with_num_classes(20);
        cfg
    }

    /// CPU-sized model: same code, widths / resolution / grid reduced; 2 cameras, 64x128 images,
    /// 8 depth bins, a 16x16x4 grid at 1 m.
    pub fn tiny() -> Self {
        let backbone = EfficientNetConfig::new()
            .with_width_mult(0.25)
            .with_depth_mult(0.3);
        let neck_out = vec![4, 4, 8, 16];
        let c = neck_out.iter().sum::<usize>();
        let neck = SecondFpnConfig::forecastocc(backbone.out_channels(), neck_out.clone());
        let forecast = ForecastConfig::new()
            .with_embed_dims(c)
            .with_num_heads(4)
            .with_mlp_ratio(2)
            .with_num_cams(2)
            .with_scale_dims(neck_out)
            .with_context_schedule(ForecastConfig::cyclic_schedule(4, 4));
        let depth_net = DepthNetConfig::new()
            .with_in_channels(c)
            .with_mid_channels(16)
            .with_context_channels(8)
            .with_depth_channels(8)
            .with_aspp_mid_channels(8)
            .with_aspp_dilations(vec![1, 2, 3]);
        let view = ViewTransformerConfig::new(depth_net, [64, 128])
            .with_depth_bins_m([1.0, 9.0, 1.0])
            .with_grid_lower_m([-8.0, -8.0, -1.0])
            .with_voxel_size_m(1.0)
            .with_grid_dims([16, 16, 4]);
        Self::new(
            backbone,
            neck,
            ForecasterConfig::Transformer(forecast),
            view,
            CustomResNet3dConfig::pre_process(8),
            CustomResNet3dConfig::new(16, vec![8, 16, 32], vec![1, 1, 1], vec![1, 2, 2]),
            LssFpn3dConfig::new(56, 8),
            OccHeadConfig::new()
                .with_in_channels(8)
                .with_conv_channels(8)
                .with_hidden_channels(16),
            2,
        )
    }

    /// `tiny` in the monocular KITTI layout: 1 camera, 20 classes, a forward-only grid of
    /// 16x32x8 voxels of 0.5 m from `(0, -8, -2)` in the velodyne frame (z from the KITTI
    /// grid's floor, so the road 1.73 m below the sensor is inside).
    pub fn kitti_mono_tiny() -> Self {
        let mut cfg = Self::tiny().with_cameras(1);
        cfg.img_view_transformer = cfg
            .img_view_transformer
            .with_grid_lower_m([0.0, -8.0, -2.0])
            .with_voxel_size_m(0.5)
            .with_grid_dims([16, 32, 8]);
        cfg.head = cfg.head.with_num_classes(20);
        cfg
    }

    /// `tiny` widths over the whole Occ3D volume (data-formats.md: x, y in [-40, 40) m, z in
    /// [-1, 5.4) m), for the demo: all 6 cameras at 64x128, a 40x40x4 grid of 2 m voxels from
    /// `(-40, -40, -1)` (z up to 7 m: voxels are cubes, and 3 layers would stop at 5 m), and 19
    /// depth bins from 1 m in 3 m steps (1..=55 m, as far as the grid's corner voxel centres at
    /// ~55 m; the official bins stop at 45 m for a grid whose corners are at 57 m), with the
    /// training-only [`Self::image_semantic_head`] that the demo's stage 1 supervises.
    pub fn demo() -> Self {
        let mut cfg = Self::tiny().with_cameras(6);
        let view = &mut cfg.img_view_transformer;
        view.depth_bins_m = [1.0, 58.0, 3.0];
        view.grid_lower_m = [-40.0, -40.0, -1.0];
        view.voxel_size_m = 2.0;
        view.grid_dims = [40, 40, 4];
        view.depth_net.depth_channels = view.depth_bins().len();
        cfg.image_semantic_head = true;
        cfg
    }

    /// The model for `n` cameras per frame: the model's camera count and the forecaster's (its
    /// camera embedding), which must agree.
    pub fn with_cameras(mut self, n: usize) -> Self {
        self.num_cams = n;
        if let ForecasterConfig::Transformer(f) = &mut self.forecast_head {
            f.num_cams = n;
        }
        self
    }

    /// A preset by name (see [`PRESET_NAMES`]).
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "official_nuscenes" => Some(Self::official_nuscenes()),
            "official_compat" => Some(Self::official_compat()),
            "paper_nuscenes" => Some(Self::paper_nuscenes()),
            "pdcast_nuscenes" => Some(Self::pdcast_nuscenes()),
            "kitti_mono" => Some(Self::kitti_mono()),
            "tiny" => Some(Self::tiny()),
            "kitti_mono_tiny" => Some(Self::kitti_mono_tiny()),
            "demo" => Some(Self::demo()),
            _ => None,
        }
    }

    /// Forecast horizons.
    pub fn num_horizons(&self) -> usize {
        self.forecast_head.num_horizons()
    }

    /// Context frames (encoded images per sample per camera).
    pub fn num_context(&self) -> usize {
        self.forecast_head.num_context()
    }

    /// Estimated bytes of the largest voxel tensor: grid voxels x the widest 3D channel count
    /// x 4 bytes (f32), per sample. Saturates instead of overflowing.
    pub fn voxel_tensor_bytes(&self) -> u128 {
        let voxels = self
            .img_view_transformer
            .grid_dims
            .iter()
            .fold(1u128, |acc, &d| acc.saturating_mul(d as u128));
        voxels
            .saturating_mul(self.widest_voxel_channels() as u128)
            .saturating_mul(4)
    }

    /// The widest channel count of any full-resolution voxel tensor (lifted context, 3D
    /// pre-process and encoder, the 3D FPN's concatenation, the head).
    fn widest_voxel_channels(&self) -> usize {
        let pre = &self.pre_process_net;
        let enc = &self.img_bev_encoder_backbone;
        let h = &self.head;
        [
            self.img_view_transformer.depth_net.context_channels,
            pre.in_channels,
            enc.in_channels,
            self.img_bev_encoder_neck.in_channels,
            self.img_bev_encoder_neck.out_channels,
            h.conv_channels,
            h.hidden_channels,
            h.num_classes,
        ]
        .into_iter()
        .chain(pre.channels.iter().copied())
        .chain(enc.channels.iter().copied())
        .max()
        .unwrap_or(0)
    }

    /// Checks values by meaning (finite, positive, in range, the largest voxel tensor within
    /// [`MAX_VOXEL_TENSOR_BYTES`]) before anything is allocated. `Err((key, reason))` names the
    /// model-file key (`img_view_transformer.voxel_size_m`) and the bad value.
    pub(crate) fn check_values(&self) -> Result<(), (String, String)> {
        fn fail(key: &str, reason: String) -> Result<(), (String, String)> {
            Err((key.to_string(), reason))
        }
        fn positive_f(key: &str, v: f64) -> Result<(), (String, String)> {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                fail(key, format!("must be finite and > 0 (got {v})"))
            }
        }
        fn unit_f(key: &str, v: f64) -> Result<(), (String, String)> {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                fail(key, format!("must be in [0, 1] (got {v})"))
            }
        }
        fn nonzero(key: &str, v: usize) -> Result<(), (String, String)> {
            if v > 0 {
                Ok(())
            } else {
                fail(key, "must be positive (got 0)".into())
            }
        }
        fn nonzero_all(key: &str, v: &[usize]) -> Result<(), (String, String)> {
            if v.iter().all(|&c| c > 0) {
                Ok(())
            } else {
                fail(key, format!("every entry must be positive (got {v:?})"))
            }
        }

        nonzero("num_cams", self.num_cams)?;
        let b = &self.img_backbone;
        positive_f("img_backbone.width_mult", b.width_mult)?;
        positive_f("img_backbone.depth_mult", b.depth_mult)?;
        positive_f("img_backbone.bn_eps", b.bn_eps)?;
        nonzero("img_backbone.in_channels", b.in_channels)?;
        let n = &self.img_neck;
        nonzero_all("img_neck.out_channels", &n.out_channels)?;
        positive_f("img_neck.bn_eps", n.bn_eps)?;
        unit_f("img_neck.bn_momentum", n.bn_momentum)?;
        match &self.forecast_head {
            ForecasterConfig::Transformer(f) => {
                nonzero("forecast_head.mlp_ratio", f.mlp_ratio)?;
            }
            ForecasterConfig::Naive(f) => nonzero("forecast_head.proj_dims", f.proj_dims)?,
            ForecasterConfig::Pdcast(f) => {
                nonzero("forecast_head.window", f.window)?;
                nonzero("forecast_head.mlp_ratio", f.mlp_ratio)?;
                nonzero("forecast_head.num_heads", f.num_heads)?;
                if !f.width.is_multiple_of(f.num_heads) {
                    fail(
                        "forecast_head.width",
                        format!("must be a multiple of num_heads {}", f.num_heads),
                    )?;
                }
            }
        }

        let v = &self.img_view_transformer;
        let [start, stop, step] = v.depth_bins_m;
        if !(v.depth_bins_m.iter().all(|x| x.is_finite()) && start >= 0.0 && step > 0.0)
            || stop <= start
        {
            fail(
                "img_view_transformer.depth_bins_m",
                format!(
                    "needs finite 0 <= start < stop and step > 0 (got {:?})",
                    v.depth_bins_m
                ),
            )?;
        }
        nonzero_all("img_view_transformer.image_size", &v.image_size)?;
        if !v.grid_lower_m.iter().all(|x| x.is_finite()) {
            fail(
                "img_view_transformer.grid_lower_m",
                format!("must be finite (got {:?})", v.grid_lower_m),
            )?;
        }
        positive_f("img_view_transformer.voxel_size_m", v.voxel_size_m)?;
        nonzero_all("img_view_transformer.grid_dims", &v.grid_dims)?;
        if !v.stereo_invalid_bias.is_finite() {
            fail(
                "img_view_transformer.stereo_invalid_bias",
                format!("must be finite (got {})", v.stereo_invalid_bias),
            )?;
        }
        let d = &v.depth_net;
        nonzero(
            "img_view_transformer.depth_net.mid_channels",
            d.mid_channels,
        )?;
        nonzero(
            "img_view_transformer.depth_net.context_channels",
            d.context_channels,
        )?;
        nonzero(
            "img_view_transformer.depth_net.aspp_mid_channels",
            d.aspp_mid_channels,
        )?;
        nonzero_all(
            "img_view_transformer.depth_net.aspp_dilations",
            &d.aspp_dilations,
        )?;
        unit_f(
            "img_view_transformer.depth_net.aspp_dropout",
            d.aspp_dropout,
        )?;

        nonzero_all("pre_process_net.channels", &self.pre_process_net.channels)?;
        nonzero_all(
            "img_bev_encoder_backbone.channels",
            &self.img_bev_encoder_backbone.channels,
        )?;
        nonzero(
            "img_bev_encoder_neck.out_channels",
            self.img_bev_encoder_neck.out_channels,
        )?;
        let h = &self.head;
        nonzero("head.conv_channels", h.conv_channels)?;
        nonzero("head.hidden_channels", h.hidden_channels)?;
        nonzero("head.num_classes", h.num_classes)?;

        let bytes = self.voxel_tensor_bytes();
        if bytes > u128::from(MAX_VOXEL_TENSOR_BYTES) {
            let gib = |b: u128| b as f64 / GIB as f64;
            fail(
                "img_view_transformer.grid_dims",
                format!(
                    "grid {:?} x {} channels x 4 bytes: the largest voxel tensor needs ~{:.1} GiB, \
                     over the limit of {:.0} GiB",
                    v.grid_dims,
                    self.widest_voxel_channels(),
                    gib(bytes),
                    gib(u128::from(MAX_VOXEL_TENSOR_BYTES)),
                ),
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use occ_core::VoxelGridSpec;

    #[test]
    fn demo_grid_covers_the_occ3d_volume_and_its_depth_bins_reach_it() {
        let cfg = ForecastOccConfig::demo();
        let grid = cfg.img_view_transformer.grid();
        let occ = VoxelGridSpec::OCC3D;
        for a in 0..3 {
            let lo = grid.lower_m[a];
            let hi = lo + grid.dims[a] as f64 * grid.voxel_size_m;
            let occ_hi = occ.lower_m[a] + occ.dims[a] as f64 * occ.voxel_size_m;
            assert!(lo <= occ.lower_m[a] + 1e-9, "axis {a}: {lo}");
            assert!(hi >= occ_hi - 1e-9, "axis {a}: {hi} < {occ_hi}");
            // no more than one voxel of slack beyond the Occ3D volume
            assert!(hi - occ_hi < grid.voxel_size_m, "axis {a}");
        }
        // the farthest voxel centre (horizontal distance from the ego origin) is within half a
        // bin of the last depth bin, and the first bin is at most 1 m away
        let far = (0..2)
            .map(|a| {
                let c = grid.lower_m[a] + 0.5 * grid.voxel_size_m;
                c * c
            })
            .sum::<f64>()
            .sqrt();
        let bins = cfg.img_view_transformer.depth_bins();
        let values = bins.values();
        assert!(values[0] <= 1.0);
        assert!(
            values[values.len() - 1] + 0.5 * bins.step_m >= far,
            "{values:?} vs {far}"
        );
        assert_eq!(
            cfg.img_view_transformer.depth_net.depth_channels,
            values.len()
        );
        // all six cameras, everywhere the camera count appears
        assert_eq!(cfg.num_cams, 6);
        let ForecasterConfig::Transformer(f) = &cfg.forecast_head else {
            panic!("demo has the transformer forecaster");
        };
        assert_eq!(f.num_cams, 6);
        // widths as tiny: only cameras, grid and depth bins differ
        let tiny = ForecastOccConfig::tiny();
        assert_eq!(
            cfg.img_bev_encoder_backbone.to_string(),
            tiny.img_bev_encoder_backbone.to_string()
        );
        assert_eq!(
            cfg.img_view_transformer.image_size,
            tiny.img_view_transformer.image_size
        );
    }
}
