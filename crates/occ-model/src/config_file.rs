//! Human-edited TOML model files, converted to [`ForecastOccConfig`].
//!
//! burn's `#[derive(Config)]` neither applies its `#[config(default)]`s when loading a file nor
//! rejects unknown keys (STYLE.md §0.6, §2.5), so model files are read into the separate serde
//! structs below: every table has `#[serde(deny_unknown_fields)]` and every key an explicit
//! default, written out in the field's doc line. An empty file is `official_nuscenes`.
//!
//! The defaults are not written here a second time: every table's `Default` reads its values
//! from [`ForecastOccConfig::official_nuscenes`] (the forecaster's kind-specific keys from
//! `ForecastConfig`'s and `NaiveForecasterConfig`'s defaults, which the preset uses as they
//! are), except `pre_process_net.channels`, derived like the values below.
//!
//! Values that the composed model forces to agree are *derived*, not written (so a file cannot
//! contradict itself): `img_neck.in_channels` (backbone outputs), the forecaster's `embed_dims`,
//! `scale_dims` and `num_cams` (neck outputs, top-level `num_cams`), `depth_net.in_channels`
//! (neck width), `depth_net.depth_channels` (number of depth bins), `pre_process_net.in_channels`
//! (context channels), the encoder's `in_channels` (2 x pre-process output: previous + current
//! volume), `img_bev_encoder_neck.in_channels` (sum of encoder stages) and `head.in_channels`
//! (3D neck output).
//!
//! One file per preset ships under `configs/` at the repo root; a test checks that each resolves
//! to its named constructor.
//!
//! Spec: official-spec.md §1.1, §1.9, §6, §11; STYLE.md §2.5.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::backbone::efficientnet::EfficientNetConfig;
use crate::config::ForecastOccConfig;
use crate::forecast::naive::NaiveForecasterConfig;
use crate::forecast::pdcast::PdcastConfig;
use crate::forecast::{ForecastConfig, ForecasterConfig};
use crate::head::OccHeadConfig;
use crate::neck::second_fpn::{Resample, SecondFpnConfig};
use crate::view::{DepthNetConfig, GeometryPrecision, ViewTransformerConfig};
use crate::voxel::fpn3d::LssFpn3dConfig;
use crate::voxel::resnet3d::{Block3dKind, CustomResNet3dConfig};

/// Name used in errors for text that did not come from a file.
const INLINE_SOURCE: &str = "<string>";

/// Name used in errors for a config built in code ([`ForecastOccConfig::validate`]).
const BUILT_SOURCE: &str = "<config>";

/// Why a model file could not be turned into a [`ForecastOccConfig`].
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read model file {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax error, unknown key or wrongly typed value.
    #[error(
        "{}{message} in {path}{}",
        key.as_ref().map(|k| format!("key `{k}`: ")).unwrap_or_default(),
        line.map(|l| format!(" (line {l})")).unwrap_or_default()
    )]
    Parse {
        /// The file (`<string>` for [`ForecastOccConfig::from_toml_str`]).
        path: PathBuf,
        /// Dotted key the error points at (`forecast_head.num_heads`), when known.
        key: Option<String>,
        /// The parser's message (`unknown field `num_haeds`, expected one of ...`).
        message: String,
        /// Line (1-based) of the error, when known.
        line: Option<usize>,
    },
    /// Well-formed but inconsistent or out-of-range value.
    #[error("key `{key}`: {reason} in {path}")]
    Invalid {
        /// The file.
        path: PathBuf,
        /// Dotted key.
        key: String,
        /// What is wrong.
        reason: String,
    },
}

impl ConfigError {
    /// The offending dotted key, when the error names one.
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Read { .. } => None,
            Self::Parse { key, .. } => key.as_deref(),
            Self::Invalid { key, .. } => Some(key),
        }
    }
}

/// A model file (top level).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ModelFile {
    /// Free-form name of the experiment (informational). Default: none.
    pub name: Option<String>,
    /// Cameras per frame. Default 6.
    pub num_cams: usize,
    /// Lift every horizon's forecast (default `true`); `false` = official-compat (§1.7).
    pub lift_all_horizons: bool,
    /// Freeze backbone + neck with eval-mode BN. Default `true`.
    pub freeze_image_encoder: bool,
    /// The training-only image semantic head (not official). Default `false`.
    pub image_semantic_head: bool,
    /// `[img_backbone]`.
    pub img_backbone: BackboneFile,
    /// `[img_neck]`.
    pub img_neck: NeckFile,
    /// `[forecast_head]`.
    pub forecast_head: ForecastFile,
    /// `[img_view_transformer]` (with `[img_view_transformer.depth_net]`).
    pub img_view_transformer: ViewFile,
    /// `[pre_process_net]`.
    pub pre_process_net: PreProcessFile,
    /// `[img_bev_encoder_backbone]`.
    pub img_bev_encoder_backbone: EncoderFile,
    /// `[img_bev_encoder_neck]`.
    pub img_bev_encoder_neck: Fpn3dFile,
    /// `[head]` (`final_conv` + `predicter`).
    pub head: HeadFile,
}

/// The preset every default is read from.
fn official() -> ForecastOccConfig {
    ForecastOccConfig::official_nuscenes()
}

impl Default for ModelFile {
    fn default() -> Self {
        let o = official();
        Self {
            name: None,
            num_cams: o.num_cams,
            lift_all_horizons: o.lift_all_horizons,
            freeze_image_encoder: o.freeze_image_encoder,
            image_semantic_head: o.image_semantic_head,
            img_backbone: BackboneFile::default(),
            img_neck: NeckFile::default(),
            forecast_head: ForecastFile::default(),
            img_view_transformer: ViewFile::default(),
            pre_process_net: PreProcessFile::default(),
            img_bev_encoder_backbone: EncoderFile::default(),
            img_bev_encoder_neck: Fpn3dFile::default(),
            head: HeadFile::default(),
        }
    }
}

/// `[img_backbone]`: EfficientNet (official-spec.md §2.1).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BackboneFile {
    /// Width multiplier. Default 1.2 (b3).
    pub width_mult: f64,
    /// Depth multiplier. Default 1.4 (b3).
    pub depth_mult: f64,
    /// Returned layer indices. Default `[2, 3, 4, 6]`.
    pub out_indices: Vec<usize>,
    /// BatchNorm epsilon. Default 1e-3.
    pub bn_eps: f64,
    /// Image channels. Default 3.
    pub in_channels: usize,
}

impl Default for BackboneFile {
    fn default() -> Self {
        let b = official().img_backbone;
        Self {
            width_mult: b.width_mult,
            depth_mult: b.depth_mult,
            out_indices: b.out_indices,
            bn_eps: b.bn_eps,
            in_channels: b.in_channels,
        }
    }
}

/// One neck branch's resampling, written `{ down = 4 }` or `{ up = 2 }`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum ResampleFile {
    /// Strided conv, kernel = stride = factor.
    Down(usize),
    /// Transposed conv, kernel = stride = factor.
    Up(usize),
}

/// `[img_neck]`: SECONDFPN (official-spec.md §2.2). `in_channels` = backbone outputs.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct NeckFile {
    /// Branch widths, concatenated. Default `[16, 24, 64, 152]`.
    pub out_channels: Vec<usize>,
    /// Branch resampling. Default `[{ down = 4 }, { down = 2 }, { up = 1 }, { up = 2 }]`.
    pub resample: Vec<ResampleFile>,
    /// BatchNorm epsilon. Default 1e-3.
    pub bn_eps: f64,
    /// BatchNorm momentum. Default 0.01.
    pub bn_momentum: f64,
}

impl From<ResampleFile> for Resample {
    fn from(r: ResampleFile) -> Self {
        match r {
            ResampleFile::Down(f) => Resample::Down(f),
            ResampleFile::Up(f) => Resample::Up(f),
        }
    }
}

impl From<Resample> for ResampleFile {
    fn from(r: Resample) -> Self {
        match r {
            Resample::Down(f) => ResampleFile::Down(f),
            Resample::Up(f) => ResampleFile::Up(f),
        }
    }
}

impl Default for NeckFile {
    fn default() -> Self {
        let n = official().img_neck;
        Self {
            out_channels: n.out_channels,
            resample: n.resample.into_iter().map(ResampleFile::from).collect(),
            bn_eps: n.bn_eps,
            bn_momentum: n.bn_momentum,
        }
    }
}

/// Which forecaster sits at `forecast_head`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum ForecasterKind {
    /// The ForecastingModule (official-spec.md §3).
    Transformer,
    /// The paper's Naive baseline.
    Naive,
    /// PDCast (reconstructed), pdcast-reconstructed.md §3.3.
    Pdcast,
}

/// `[forecast_head]`. `embed_dims` / `scale_dims` = neck outputs, `num_cams` = top level.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ForecastFile {
    /// `"transformer"` (default), `"naive"` or `"pdcast"` (PDCast, reconstructed).
    pub kind: ForecasterKind,
    /// Context frames (past + current). Default 4.
    pub num_context: usize,
    /// Forecast horizons. Default 3.
    pub num_future_frames: usize,
    /// Transformer and pdcast: attention heads. Default 16 (pdcast 8).
    pub num_heads: Option<usize>,
    /// Transformer and pdcast: FFN width = `mlp_ratio * width`. Default 4.
    pub mlp_ratio: Option<usize>,
    /// Transformer only: context frame (0 = oldest) attended by each decoder layer; its length is
    /// the number of layers. Default: official, 8 layers cycling the frames (`[0, 1, 2, 3, 0, 1,
    /// 2, 3]` for 4 frames). Paper: `[0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]`.
    pub context_schedule: Option<Vec<usize>>,
    /// Naive only: projected width per frame. Default 64.
    pub proj_dims: Option<usize>,
    /// Pdcast only: width of the Swin stacks. Default 256.
    pub width: Option<usize>,
    /// Pdcast only: Swin blocks per horizon. Default 6.
    pub depth: Option<usize>,
    /// Pdcast only: window side. Default 7.
    pub window: Option<usize>,
}

impl Default for ForecastFile {
    fn default() -> Self {
        let o = official();
        let kind = match o.forecast_head {
            ForecasterConfig::Transformer(_) => ForecasterKind::Transformer,
            ForecasterConfig::Naive(_) => ForecasterKind::Naive,
            ForecasterConfig::Pdcast(_) => ForecasterKind::Pdcast,
        };
        // The kind-specific keys stay unset (setting one for the other kind is an error): their
        // defaults are `ForecastConfig`'s / `NaiveForecasterConfig`'s, applied in `resolve`.
        Self {
            kind,
            num_context: o.num_context(),
            num_future_frames: o.num_horizons(),
            num_heads: None,
            mlp_ratio: None,
            context_schedule: None,
            proj_dims: None,
            width: None,
            depth: None,
            window: None,
        }
    }
}

/// `[img_view_transformer]` (official-spec.md §5).
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ViewFile {
    /// Network input `[h, w]`. Default `[256, 704]`.
    pub image_size: [usize; 2],
    /// Feature stride of the lifted map. Default 16.
    pub downsample: usize,
    /// Feature stride of the stereo map. Default 4.
    pub stereo_downsample: usize,
    /// Depth bins `[start, stop, step]` (m); their count is `depth_net.depth_channels`.
    /// Default `[1.0, 45.0, 0.5]` (88 bins).
    pub depth_bins_m: [f64; 3],
    /// Lower grid corner `(x, y, z)` (m). Default `[-40.0, -40.0, -1.0]`.
    pub grid_lower_m: [f64; 3],
    /// Voxel edge (m). Default 0.4.
    pub voxel_size_m: f64,
    /// Grid `[x, y, z]`. Default `[200, 200, 16]`.
    pub grid_dims: [usize; 3],
    /// Channels per cost-volume group. Default 4.
    pub stereo_group_size: usize,
    /// Cost added where the warped feature is exactly zero. Default 5.0.
    pub stereo_invalid_bias: f64,
    /// Arithmetic of the host geometry (frusta, lift, voxel index, stereo grid): `"f32"`, the
    /// official code's float32 operation for operation (default), or `"f64"`.
    pub geometry: GeometryFile,
    /// `[img_view_transformer.depth_net]`.
    pub depth_net: DepthNetFile,
}

/// `img_view_transformer.geometry`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum GeometryFile {
    /// [`GeometryPrecision::F32`].
    F32,
    /// [`GeometryPrecision::F64`].
    F64,
}

impl From<GeometryFile> for GeometryPrecision {
    fn from(g: GeometryFile) -> Self {
        match g {
            GeometryFile::F32 => GeometryPrecision::F32,
            GeometryFile::F64 => GeometryPrecision::F64,
        }
    }
}

impl From<GeometryPrecision> for GeometryFile {
    fn from(g: GeometryPrecision) -> Self {
        match g {
            GeometryPrecision::F32 => GeometryFile::F32,
            GeometryPrecision::F64 => GeometryFile::F64,
        }
    }
}

impl Default for ViewFile {
    fn default() -> Self {
        let v = official().img_view_transformer;
        Self {
            image_size: v.image_size,
            downsample: v.downsample,
            stereo_downsample: v.stereo_downsample,
            depth_bins_m: v.depth_bins_m,
            grid_lower_m: v.grid_lower_m,
            voxel_size_m: v.voxel_size_m,
            grid_dims: v.grid_dims,
            stereo_group_size: v.stereo_group_size,
            stereo_invalid_bias: v.stereo_invalid_bias,
            geometry: v.geometry.into(),
            depth_net: DepthNetFile::default(),
        }
    }
}

/// `[img_view_transformer.depth_net]` (official-spec.md §5.3). `in_channels` = neck width,
/// `depth_channels` = number of depth bins.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DepthNetFile {
    /// Reduced width. Default 256.
    pub mid_channels: usize,
    /// Context channels (lifted features). Default 64.
    pub context_channels: usize,
    /// ASPP branch width. Default 96.
    pub aspp_mid_channels: usize,
    /// ASPP dilations of the 3x3 branches. Default `[6, 12, 18]`.
    pub aspp_dilations: Vec<usize>,
    /// ASPP output dropout (train only). Default 0.5.
    pub aspp_dropout: f64,
    /// Stereo cost-volume branch. Default `true`.
    pub stereo: bool,
}

impl Default for DepthNetFile {
    fn default() -> Self {
        let d = official().img_view_transformer.depth_net;
        Self {
            mid_channels: d.mid_channels,
            context_channels: d.context_channels,
            aspp_mid_channels: d.aspp_mid_channels,
            aspp_dilations: d.aspp_dilations,
            aspp_dropout: d.aspp_dropout,
            stereo: d.stereo,
        }
    }
}

/// Residual block kind in a file: `"basic"` or `"bottleneck"`.
#[derive(Deserialize, Debug, Clone, Copy, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum BlockFile {
    /// `BasicBlock3D` (official).
    Basic,
    /// `Bottleneck3D` (paper, official-spec.md §11 row 3).
    Bottleneck,
}

impl From<BlockFile> for Block3dKind {
    fn from(b: BlockFile) -> Self {
        match b {
            BlockFile::Basic => Block3dKind::Basic,
            BlockFile::Bottleneck => Block3dKind::Bottleneck,
        }
    }
}

impl From<Block3dKind> for BlockFile {
    fn from(b: Block3dKind) -> Self {
        match b {
            Block3dKind::Basic => BlockFile::Basic,
            Block3dKind::Bottleneck => BlockFile::Bottleneck,
        }
    }
}

/// `[pre_process_net]` (official-spec.md §6.1). `in_channels` = context channels.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct PreProcessFile {
    /// Stage widths. Default: one stage of `depth_net.context_channels` (official `[64]`).
    pub channels: Option<Vec<usize>>,
    /// Blocks per stage. Default `[1]`.
    pub num_blocks: Vec<usize>,
    /// First-block stride per stage. Default `[1]`.
    pub strides: Vec<usize>,
    /// Block kind. Default `"basic"`.
    pub block: BlockFile,
    /// Bottleneck `mid = out / bottleneck_expansion`. Default 4.
    pub bottleneck_expansion: usize,
}

impl Default for PreProcessFile {
    fn default() -> Self {
        let p = official().pre_process_net;
        Self {
            // Derived, not read from the preset: `[depth_net.context_channels]` (the preset's
            // `[64]` follows its context channels), so that it tracks an edited context width.
            channels: None,
            num_blocks: p.num_blocks,
            strides: p.strides,
            block: p.block.into(),
            bottleneck_expansion: p.bottleneck_expansion,
        }
    }
}

/// `[img_bev_encoder_backbone]` (official-spec.md §6.1, §11 row 3). `in_channels` = 2 x the
/// pre-process output.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EncoderFile {
    /// Stage widths. Default `[64, 128, 256]`.
    pub channels: Vec<usize>,
    /// Blocks per stage. Default `[1, 2, 4]` (paper `[1, 2, 2]`).
    pub num_blocks: Vec<usize>,
    /// First-block stride per stage. Default `[1, 2, 2]`.
    pub strides: Vec<usize>,
    /// Block kind. Default `"basic"` (paper `"bottleneck"`).
    pub block: BlockFile,
    /// Bottleneck `mid = out / bottleneck_expansion`. Default 4.
    pub bottleneck_expansion: usize,
}

impl Default for EncoderFile {
    fn default() -> Self {
        let e = official().img_bev_encoder_backbone;
        Self {
            channels: e.channels,
            num_blocks: e.num_blocks,
            strides: e.strides,
            block: e.block.into(),
            bottleneck_expansion: e.bottleneck_expansion,
        }
    }
}

/// `[img_bev_encoder_neck]` (official-spec.md §6.2). `in_channels` = sum of encoder stages.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Fpn3dFile {
    /// Output channels. Default 64.
    pub out_channels: usize,
}

impl Default for Fpn3dFile {
    fn default() -> Self {
        Self {
            out_channels: official().img_bev_encoder_neck.out_channels,
        }
    }
}

/// `[head]` (official-spec.md §7, §11 row 4). `in_channels` = 3D neck output.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct HeadFile {
    /// `final_conv` width. Default 32 (paper 64).
    pub conv_channels: usize,
    /// BatchNorm after `final_conv` (then no conv bias). Default `false` (paper `true`).
    pub conv_norm: bool,
    /// MLP hidden width. Default 64 (paper 128).
    pub hidden_channels: usize,
    /// Classes. Default 18 (Occ3D; SemanticKITTI 20).
    pub num_classes: usize,
}

impl Default for HeadFile {
    fn default() -> Self {
        let h = official().head;
        Self {
            conv_channels: h.conv_channels,
            conv_norm: h.conv_norm,
            hidden_channels: h.hidden_channels,
            num_classes: h.num_classes,
        }
    }
}

/// Collects the first inconsistency as `(key, reason)`.
fn check(cond: bool, key: &str, reason: impl FnOnce() -> String) -> Result<(), (String, String)> {
    if cond {
        Ok(())
    } else {
        Err((key.to_string(), reason()))
    }
}

fn check_stages(
    table: &str,
    channels: &[usize],
    num_blocks: &[usize],
    strides: &[usize],
    block: BlockFile,
    expansion: usize,
) -> Result<(), (String, String)> {
    let n = channels.len();
    check(n > 0, &format!("{table}.channels"), || {
        "needs at least one stage".into()
    })?;
    check(
        num_blocks.len() == n,
        &format!("{table}.num_blocks"),
        || format!("{} entries for {n} stages", num_blocks.len()),
    )?;
    check(
        num_blocks.iter().all(|&b| b > 0),
        &format!("{table}.num_blocks"),
        || "every stage needs a block".into(),
    )?;
    check(strides.len() == n, &format!("{table}.strides"), || {
        format!("{} entries for {n} stages", strides.len())
    })?;
    check(
        strides.iter().all(|&s| s > 0),
        &format!("{table}.strides"),
        || "strides must be positive".into(),
    )?;
    if block == BlockFile::Bottleneck {
        check(
            expansion > 0
                && channels
                    .iter()
                    .all(|&c| c >= expansion && c % expansion == 0),
            &format!("{table}.channels"),
            || format!("bottleneck widths {channels:?} must be multiples of {expansion}"),
        )?;
    }
    Ok(())
}

impl ModelFile {
    /// Resolves the file into a model config; `Err((key, reason))` names the offending key.
    fn resolve(&self) -> Result<ForecastOccConfig, (String, String)> {
        check(self.num_cams > 0, "num_cams", || {
            "must be positive (got 0)".into()
        })?;

        let b = &self.img_backbone;
        check(
            !b.out_indices.is_empty(),
            "img_backbone.out_indices",
            || "needs at least one output".into(),
        )?;
        check(
            b.out_indices.iter().all(|&i| i <= 6),
            "img_backbone.out_indices",
            || "layer indices are 0..=6".into(),
        )?;
        let img_backbone = EfficientNetConfig::new()
            .with_width_mult(b.width_mult)
            .with_depth_mult(b.depth_mult)
            .with_out_indices(b.out_indices.clone())
            .with_bn_eps(b.bn_eps)
            .with_in_channels(b.in_channels);
        let bb_out = img_backbone.out_channels();

        let n = &self.img_neck;
        check(
            n.out_channels.len() == bb_out.len(),
            "img_neck.out_channels",
            || {
                format!(
                    "{} branches for {} backbone outputs",
                    n.out_channels.len(),
                    bb_out.len()
                )
            },
        )?;
        check(
            n.resample.len() == bb_out.len(),
            "img_neck.resample",
            || {
                format!(
                    "{} branches for {} backbone outputs",
                    n.resample.len(),
                    bb_out.len()
                )
            },
        )?;
        let resample = n.resample.iter().copied().map(Resample::from).collect();
        let img_neck = SecondFpnConfig::new(bb_out.clone(), n.out_channels.clone(), resample)
            .with_bn_eps(n.bn_eps)
            .with_bn_momentum(n.bn_momentum);
        let c = img_neck.total_out_channels();

        let f = &self.forecast_head;
        check(f.num_context >= 3, "forecast_head.num_context", || {
            format!(
                "stereo lifting needs >= 3 context frames (got {})",
                f.num_context
            )
        })?;
        check(
            f.num_future_frames > 0,
            "forecast_head.num_future_frames",
            || "must be positive".into(),
        )?;
        if f.kind != ForecasterKind::Pdcast {
            for (set, key) in [
                (f.width.is_some(), "forecast_head.width"),
                (f.depth.is_some(), "forecast_head.depth"),
                (f.window.is_some(), "forecast_head.window"),
            ] {
                check(!set, key, || "only applies to kind = \"pdcast\"".into())?;
            }
        }
        let forecast_head = match f.kind {
            ForecasterKind::Transformer => {
                check(f.proj_dims.is_none(), "forecast_head.proj_dims", || {
                    "only applies to kind = \"naive\"".into()
                })?;
                // official_nuscenes uses `ForecastConfig`'s defaults as they are
                let defaults = ForecastConfig::new();
                let num_heads = f.num_heads.unwrap_or(defaults.num_heads);
                check(
                    num_heads > 0 && c.is_multiple_of(num_heads),
                    "forecast_head.num_heads",
                    || format!("must divide the neck width {c} (got {num_heads})"),
                )?;
                let schedule = f.context_schedule.clone().unwrap_or_else(|| {
                    // the default's number of layers, cycling the frames
                    ForecastConfig::cyclic_schedule(defaults.context_schedule.len(), f.num_context)
                });
                check(
                    !schedule.is_empty() && schedule.iter().all(|&i| i < f.num_context),
                    "forecast_head.context_schedule",
                    || {
                        format!(
                            "needs >= 1 entry, each < num_context {} (got {schedule:?})",
                            f.num_context
                        )
                    },
                )?;
                ForecasterConfig::Transformer(
                    ForecastConfig::new()
                        .with_embed_dims(c)
                        .with_num_heads(num_heads)
                        .with_mlp_ratio(f.mlp_ratio.unwrap_or(defaults.mlp_ratio))
                        .with_num_cams(self.num_cams)
                        .with_scale_dims(n.out_channels.clone())
                        .with_num_context(f.num_context)
                        .with_num_future_frames(f.num_future_frames)
                        .with_context_schedule(schedule),
                )
            }
            ForecasterKind::Naive => {
                for (set, key) in [
                    (f.num_heads.is_some(), "forecast_head.num_heads"),
                    (f.mlp_ratio.is_some(), "forecast_head.mlp_ratio"),
                    (
                        f.context_schedule.is_some(),
                        "forecast_head.context_schedule",
                    ),
                ] {
                    check(!set, key, || {
                        "only applies to kind = \"transformer\"".into()
                    })?;
                }
                let defaults = NaiveForecasterConfig::new();
                let proj_dims = f.proj_dims.unwrap_or(defaults.proj_dims);
                ForecasterConfig::Naive(
                    defaults
                        .with_embed_dims(c)
                        .with_proj_dims(proj_dims)
                        .with_num_context(f.num_context)
                        .with_num_future_frames(f.num_future_frames),
                )
            }
            ForecasterKind::Pdcast => {
                check(
                    f.proj_dims.is_none() && f.context_schedule.is_none(),
                    "forecast_head.proj_dims / context_schedule",
                    || "do not apply to kind = \"pdcast\"".into(),
                )?;
                let defaults = PdcastConfig::new();
                let width = f.width.unwrap_or(defaults.width);
                let num_heads = f.num_heads.unwrap_or(defaults.num_heads);
                check(
                    num_heads > 0 && width.is_multiple_of(num_heads),
                    "forecast_head.num_heads",
                    || format!("must divide the width {width} (got {num_heads})"),
                )?;
                let window = f.window.unwrap_or(defaults.window);
                check(window > 0, "forecast_head.window", || {
                    "must be positive".into()
                })?;
                let mlp_ratio = f.mlp_ratio.unwrap_or(defaults.mlp_ratio);
                check(mlp_ratio > 0, "forecast_head.mlp_ratio", || {
                    "must be positive".into()
                })?;
                let depth = f.depth.unwrap_or(defaults.depth);
                ForecasterConfig::Pdcast(
                    defaults
                        .with_embed_dims(c)
                        .with_width(width)
                        .with_num_heads(num_heads)
                        .with_depth(depth)
                        .with_window(window)
                        .with_mlp_ratio(mlp_ratio)
                        .with_num_context(f.num_context)
                        .with_num_future_frames(f.num_future_frames),
                )
            }
        };

        let v = &self.img_view_transformer;
        let d = &v.depth_net;
        let [start, stop, step] = v.depth_bins_m;
        check(
            step > 0.0 && stop > start,
            "img_view_transformer.depth_bins_m",
            || format!("needs start < stop and step > 0 (got {:?})", v.depth_bins_m),
        )?;
        check(
            v.downsample > 0
                && v.image_size[0].is_multiple_of(v.downsample)
                && v.image_size[1].is_multiple_of(v.downsample),
            "img_view_transformer.image_size",
            || {
                format!(
                    "{:?} must be divisible by downsample {}",
                    v.image_size, v.downsample
                )
            },
        )?;
        let strides = img_backbone.layer_strides();
        check(
            strides[b.out_indices[0]] == v.stereo_downsample,
            "img_view_transformer.stereo_downsample",
            || {
                format!(
                    "must equal the stride {} of the first backbone output",
                    strides[b.out_indices[0]]
                )
            },
        )?;
        // the cost-volume net halves the stereo map twice (official-spec.md §5.3)
        check(
            !d.stereo || v.downsample == 4 * v.stereo_downsample,
            "img_view_transformer.downsample",
            || {
                format!(
                    "must be 4 x stereo_downsample {} with the stereo depth branch (got {}): \
                     the cost volume at stride {} is reduced 4x to the depth features",
                    v.stereo_downsample, v.downsample, v.stereo_downsample
                )
            },
        )?;
        check(
            v.stereo_group_size > 0 && bb_out[0].is_multiple_of(v.stereo_group_size),
            "img_view_transformer.stereo_group_size",
            || format!("must divide the stereo channels {}", bb_out[0]),
        )?;
        let depth_net = DepthNetConfig::new()
            .with_in_channels(c)
            .with_mid_channels(d.mid_channels)
            .with_context_channels(d.context_channels)
            .with_aspp_mid_channels(d.aspp_mid_channels)
            .with_aspp_dilations(d.aspp_dilations.clone())
            .with_aspp_dropout(d.aspp_dropout)
            .with_stereo(d.stereo);
        let mut img_view_transformer = ViewTransformerConfig::new(depth_net, v.image_size)
            .with_downsample(v.downsample)
            .with_stereo_downsample(v.stereo_downsample)
            .with_depth_bins_m(v.depth_bins_m)
            .with_grid_lower_m(v.grid_lower_m)
            .with_voxel_size_m(v.voxel_size_m)
            .with_grid_dims(v.grid_dims)
            .with_stereo_group_size(v.stereo_group_size)
            .with_stereo_invalid_bias(v.stereo_invalid_bias)
            .with_geometry(v.geometry.into());
        img_view_transformer.depth_net.depth_channels = img_view_transformer.depth_bins().len();

        let p = &self.pre_process_net;
        let pre_channels = p
            .channels
            .clone()
            .unwrap_or_else(|| vec![d.context_channels]);
        check_stages(
            "pre_process_net",
            &pre_channels,
            &p.num_blocks,
            &p.strides,
            p.block,
            p.bottleneck_expansion,
        )?;
        let pre_out = *pre_channels.last().unwrap_or(&0);
        let pre_process_net = CustomResNet3dConfig::new(
            d.context_channels,
            pre_channels,
            p.num_blocks.clone(),
            p.strides.clone(),
        )
        .with_block(p.block.into())
        .with_bottleneck_expansion(p.bottleneck_expansion);

        let e = &self.img_bev_encoder_backbone;
        check_stages(
            "img_bev_encoder_backbone",
            &e.channels,
            &e.num_blocks,
            &e.strides,
            e.block,
            e.bottleneck_expansion,
        )?;
        let img_bev_encoder_backbone = CustomResNet3dConfig::new(
            2 * pre_out,
            e.channels.clone(),
            e.num_blocks.clone(),
            e.strides.clone(),
        )
        .with_block(e.block.into())
        .with_bottleneck_expansion(e.bottleneck_expansion);

        let img_bev_encoder_neck = LssFpn3dConfig::new(
            e.channels.iter().sum(),
            self.img_bev_encoder_neck.out_channels,
        );

        let h = &self.head;
        let head = OccHeadConfig::new()
            .with_in_channels(self.img_bev_encoder_neck.out_channels)
            .with_conv_channels(h.conv_channels)
            .with_conv_norm(h.conv_norm)
            .with_hidden_channels(h.hidden_channels)
            .with_num_classes(h.num_classes);

        let cfg = ForecastOccConfig::new(
            img_backbone,
            img_neck,
            forecast_head,
            img_view_transformer,
            pre_process_net,
            img_bev_encoder_backbone,
            img_bev_encoder_neck,
            head,
            self.num_cams,
        )
        .with_lift_all_horizons(self.lift_all_horizons)
        .with_freeze_image_encoder(self.freeze_image_encoder)
        .with_image_semantic_head(self.image_semantic_head);
        cfg.check_values()?;
        Ok(cfg)
    }
}

/// The dotted key whose name or value span covers `pos` (innermost wins).
fn key_at(table: &toml::de::DeTable<'_>, pos: usize, prefix: &str) -> Option<String> {
    for (k, v) in table {
        let path = if prefix.is_empty() {
            k.get_ref().to_string()
        } else {
            format!("{prefix}.{}", k.get_ref())
        };
        if k.span().contains(&pos) {
            return Some(path);
        }
        if let Some(inner) = value_key_at(v, pos, &path) {
            return Some(inner);
        }
    }
    None
}

fn value_key_at(
    v: &toml::Spanned<toml::de::DeValue<'_>>,
    pos: usize,
    path: &str,
) -> Option<String> {
    match v.get_ref() {
        toml::de::DeValue::Table(t) => key_at(t, pos, path),
        toml::de::DeValue::Array(a) => a
            .iter()
            .enumerate()
            .find_map(|(i, item)| value_key_at(item, pos, &format!("{path}[{i}]")))
            .or_else(|| v.span().contains(&pos).then(|| path.to_string())),
        _ => v.span().contains(&pos).then(|| path.to_string()),
    }
}

fn parse_error(text: &str, path: &Path, e: &toml::de::Error) -> ConfigError {
    let pos = e.span().map(|s| s.start);
    let key = pos.and_then(|pos| {
        let doc = toml::de::DeTable::parse(text).ok()?;
        key_at(doc.get_ref(), pos, "")
    });
    let line = pos.map(|p| text[..p.min(text.len())].matches('\n').count() + 1);
    ConfigError::Parse {
        path: path.to_path_buf(),
        key,
        message: e.message().to_string(),
        line,
    }
}

/// Parses `text` as a [`ModelFile`]; `path` only names the source in errors.
pub fn parse_model_file(text: &str, path: &Path) -> Result<ModelFile, ConfigError> {
    toml::from_str(text).map_err(|e| parse_error(text, path, &e))
}

impl ForecastOccConfig {
    /// Reads a TOML model file (see [`crate::config_file`]; presets ship under `configs/`).
    pub fn from_toml_file(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_named(&text, path)
    }

    /// Parses TOML model-file text; errors name the source `<string>`.
    pub fn from_toml_str(text: &str) -> Result<Self, ConfigError> {
        Self::from_toml_named(text, Path::new(INLINE_SOURCE))
    }

    /// Parses TOML model-file text read from `source` (a file the caller already read, e.g. to
    /// store its text); errors name `source`.
    pub fn from_toml_text(text: &str, source: &Path) -> Result<Self, ConfigError> {
        Self::from_toml_named(text, source)
    }

    /// Checks a built config (a preset, or one edited in code) by meaning, as the model files
    /// are: finite positive sizes and multipliers, non-zero widths and cameras, and the largest
    /// voxel tensor within [`crate::config::MAX_VOXEL_TENSOR_BYTES`]. Errors name the model-file
    /// key and the source `<config>`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.check_values()
            .map_err(|(key, reason)| ConfigError::Invalid {
                path: PathBuf::from(BUILT_SOURCE),
                key,
                reason,
            })
    }

    fn from_toml_named(text: &str, path: &Path) -> Result<Self, ConfigError> {
        parse_model_file(text, path)?
            .resolve()
            .map_err(|(key, reason)| ConfigError::Invalid {
                path: path.to_path_buf(),
                key,
                reason,
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PRESET_NAMES;

    fn configs_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
    }

    #[test]
    fn every_shipped_file_is_its_preset() {
        for name in PRESET_NAMES {
            let path = configs_dir().join(format!("{name}.toml"));
            let from_file = ForecastOccConfig::from_toml_file(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let preset = ForecastOccConfig::preset(name).expect("named preset");
            assert_eq!(from_file.to_string(), preset.to_string(), "{name}");
            assert_eq!(format!("{from_file:?}"), format!("{preset:?}"), "{name}");
        }
        // No stray files: every shipped file is a preset.
        let mut shipped: Vec<String> = std::fs::read_dir(configs_dir())
            .expect("configs/")
            .filter_map(|e| {
                let p = e.ok()?.path();
                (p.extension()? == "toml").then(|| p.file_stem()?.to_str().map(String::from))?
            })
            .collect();
        shipped.sort();
        let mut names: Vec<String> = PRESET_NAMES.iter().map(|s| s.to_string()).collect();
        names.sort();
        assert_eq!(shipped, names);
    }

    #[test]
    fn empty_file_is_official() {
        let cfg = ForecastOccConfig::from_toml_str("").expect("empty is valid");
        assert_eq!(
            cfg.to_string(),
            ForecastOccConfig::official_nuscenes().to_string()
        );
    }

    #[test]
    fn text_read_elsewhere_names_its_file_and_line() {
        let source = Path::new("/runs/a/model.toml");
        let err =
            ForecastOccConfig::from_toml_text("[head]\nnum_haeds = 2\n", source).expect_err("typo");
        let msg = err.to_string();
        assert!(
            msg.contains("/runs/a/model.toml (line 2)") && !msg.contains("<string>"),
            "{msg}"
        );
        let err = ForecastOccConfig::from_toml_text("num_cams = 0\n", source).expect_err("0");
        let msg = err.to_string();
        assert!(
            msg.contains("num_cams") && msg.contains("/runs/a/model.toml"),
            "{msg}"
        );
    }

    #[test]
    fn typo_is_rejected_naming_the_key() {
        let text = "num_cams = 6\n\n[forecast_head]\nnum_haeds = 16\n";
        let err = ForecastOccConfig::from_toml_str(text).unwrap_err();
        assert_eq!(err.key(), Some("forecast_head.num_haeds"), "{err}");
        let msg = err.to_string();
        assert!(
            msg.contains("forecast_head.num_haeds") && msg.contains("<string>"),
            "{msg}"
        );
        assert!(
            matches!(err, ConfigError::Parse { line: Some(4), .. }),
            "{err:?}"
        );

        // Top level, dotted keys and inline tables.
        for (text, key) in [
            ("lift_all_horizon = false\n", "lift_all_horizon"),
            (
                "img_view_transformer.depth_net.contxt_channels = 8\n",
                "img_view_transformer.depth_net.contxt_channels",
            ),
            (
                "[img_neck]\nresample = [{ down = 4 }, { dwn = 2 }]\n",
                "img_neck.resample[1].dwn",
            ),
            (
                "[img_bev_encoder_backbone]\nblock = \"botleneck\"\n",
                "img_bev_encoder_backbone.block",
            ),
            ("[head]\nnum_classes = \"18\"\n", "head.num_classes"),
        ] {
            let err = ForecastOccConfig::from_toml_str(text).unwrap_err();
            assert_eq!(err.key(), Some(key), "{text}: {err}");
        }
    }

    #[test]
    fn file_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("occ-model-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("tmp dir");
        let path = dir.join("bad.toml");
        std::fs::write(&path, "[head]\nnum_clases = 20\n").expect("write");
        let err = ForecastOccConfig::from_toml_file(&path).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("head.num_clases") && msg.contains(&path.display().to_string()),
            "{msg}"
        );
        let missing = ForecastOccConfig::from_toml_file(dir.join("absent.toml")).unwrap_err();
        assert!(matches!(missing, ConfigError::Read { .. }), "{missing}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn missing_keys_take_documented_defaults() {
        // Only the paper's head width is set; everything else is the official default.
        let cfg = ForecastOccConfig::from_toml_str("[head]\nconv_channels = 64\n").expect("valid");
        assert_eq!(cfg.head.conv_channels, 64);
        assert_eq!(cfg.head.hidden_channels, 64);
        assert_eq!(cfg.head.num_classes, 18);
        assert!(!cfg.head.conv_norm);
        assert!(cfg.lift_all_horizons && cfg.freeze_image_encoder);
        assert_eq!(cfg.num_cams, 6);
        let ForecasterConfig::Transformer(f) = &cfg.forecast_head else {
            panic!("default forecaster is the transformer");
        };
        assert_eq!(f.context_schedule, vec![0, 1, 2, 3, 0, 1, 2, 3]);
        assert_eq!(f.num_heads, 16);
        assert_eq!(cfg.img_bev_encoder_backbone.num_blocks, vec![1, 2, 4]);
        assert_eq!(cfg.img_bev_encoder_backbone.block, Block3dKind::Basic);
        // Derived: pre-process width follows the context channels, depth channels the bins.
        let cfg = ForecastOccConfig::from_toml_str(
            "[img_view_transformer]\ndepth_bins_m = [2.0, 58.0, 0.5]\n\
             [img_view_transformer.depth_net]\ncontext_channels = 32\n",
        )
        .expect("valid");
        assert_eq!(cfg.img_view_transformer.depth_net.depth_channels, 112);
        assert_eq!(cfg.pre_process_net.channels, vec![32]);
        assert_eq!(cfg.img_bev_encoder_backbone.in_channels, 64);
    }

    #[test]
    fn inconsistent_values_are_rejected_naming_the_key() {
        for (text, key) in [
            (
                "[forecast_head]\ncontext_schedule = [0, 4]\n",
                "forecast_head.context_schedule",
            ),
            (
                "[forecast_head]\nkind = \"naive\"\nnum_heads = 8\n",
                "forecast_head.num_heads",
            ),
            (
                "[forecast_head]\nproj_dims = 8\n",
                "forecast_head.proj_dims",
            ),
            (
                "[img_neck]\nout_channels = [16, 24]\n",
                "img_neck.out_channels",
            ),
            (
                "[img_bev_encoder_backbone]\nblock = \"bottleneck\"\nchannels = [64, 130, 256]\n",
                "img_bev_encoder_backbone.channels",
            ),
            (
                "[img_bev_encoder_backbone]\nnum_blocks = [1, 2]\n",
                "img_bev_encoder_backbone.num_blocks",
            ),
        ] {
            let err = ForecastOccConfig::from_toml_str(text).unwrap_err();
            assert!(matches!(err, ConfigError::Invalid { .. }), "{text}: {err}");
            assert_eq!(err.key(), Some(key), "{text}: {err}");
        }
    }

    #[test]
    fn naive_forecaster_from_file() {
        let cfg =
            ForecastOccConfig::from_toml_str("[forecast_head]\nkind = \"naive\"\n").expect("valid");
        let ForecasterConfig::Naive(n) = &cfg.forecast_head else {
            panic!("naive");
        };
        assert_eq!((n.embed_dims, n.proj_dims, n.num_context), (256, 64, 4));
    }

    #[test]
    fn every_preset_validates() {
        for name in PRESET_NAMES {
            let cfg = ForecastOccConfig::preset(name).expect("named preset");
            cfg.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(
                cfg.voxel_tensor_bytes() < u128::from(crate::config::MAX_VOXEL_TENSOR_BYTES),
                "{name}"
            );
        }
    }

    #[test]
    fn meaningless_values_are_rejected_naming_the_key_and_value() {
        // (file text, key, text the message must show)
        for (text, key, shown) in [
            // non-positive / non-finite sizes and multipliers
            (
                "[img_view_transformer]\nvoxel_size_m = 0.0\n",
                "img_view_transformer.voxel_size_m",
                "got 0",
            ),
            (
                "[img_view_transformer]\nvoxel_size_m = -1.0\n",
                "img_view_transformer.voxel_size_m",
                "got -1",
            ),
            (
                "[img_view_transformer]\nvoxel_size_m = nan\n",
                "img_view_transformer.voxel_size_m",
                "got NaN",
            ),
            (
                "[img_view_transformer]\nvoxel_size_m = inf\n",
                "img_view_transformer.voxel_size_m",
                "got inf",
            ),
            (
                "[img_backbone]\nwidth_mult = 0.0\n",
                "img_backbone.width_mult",
                "got 0",
            ),
            (
                "[img_backbone]\ndepth_mult = nan\n",
                "img_backbone.depth_mult",
                "got NaN",
            ),
            (
                "[img_view_transformer]\ngrid_lower_m = [-40.0, nan, -1.0]\n",
                "img_view_transformer.grid_lower_m",
                "NaN",
            ),
            // depth ranges
            (
                "[img_view_transformer]\ndepth_bins_m = [1.0, inf, 0.5]\n",
                "img_view_transformer.depth_bins_m",
                "inf",
            ),
            (
                "[img_view_transformer]\ndepth_bins_m = [-1.0, 45.0, 0.5]\n",
                "img_view_transformer.depth_bins_m",
                "-1.0",
            ),
            // out-of-range fractions
            (
                "[img_view_transformer.depth_net]\naspp_dropout = 1.5\n",
                "img_view_transformer.depth_net.aspp_dropout",
                "got 1.5",
            ),
            // zero channel counts and cameras
            ("num_cams = 0\n", "num_cams", "0"),
            (
                "[img_neck]\nout_channels = [16, 0, 64, 176]\n",
                "img_neck.out_channels",
                "[16, 0, 64, 176]",
            ),
            (
                "[img_view_transformer.depth_net]\nmid_channels = 0\n",
                "img_view_transformer.depth_net.mid_channels",
                "got 0",
            ),
            (
                "[img_bev_encoder_neck]\nout_channels = 0\n",
                "img_bev_encoder_neck.out_channels",
                "got 0",
            ),
            ("[head]\nnum_classes = 0\n", "head.num_classes", "got 0"),
            (
                "[img_view_transformer]\ngrid_dims = [200, 0, 16]\n",
                "img_view_transformer.grid_dims",
                "[200, 0, 16]",
            ),
            // a grid whose largest voxel tensor would not fit: refused before allocating
            (
                "[img_view_transformer]\ngrid_dims = [4000, 4000, 4000]\n",
                "img_view_transformer.grid_dims",
                "[4000, 4000, 4000] x 448 channels",
            ),
        ] {
            let err = ForecastOccConfig::from_toml_str(text).unwrap_err();
            assert!(matches!(err, ConfigError::Invalid { .. }), "{text}: {err}");
            assert_eq!(err.key(), Some(key), "{text}: {err}");
            let msg = err.to_string();
            assert!(msg.contains(shown), "{text}: {msg}");
        }
    }

    #[test]
    fn oversized_grid_reports_estimate_and_limit() {
        let err = ForecastOccConfig::from_toml_str(
            "[img_view_transformer]\ngrid_dims = [4000, 4000, 4000]\n",
        )
        .unwrap_err();
        let msg = err.to_string();
        // 4000^3 voxels x 448 channels x 4 bytes
        let gib = 4000f64.powi(3) * 448.0 * 4.0 / (1u64 << 30) as f64;
        assert!(msg.contains(&format!("~{gib:.1} GiB")), "{msg}");
        assert!(msg.contains("limit of 64 GiB"), "{msg}");
        // a preset edited in code is checked the same way
        let mut cfg = ForecastOccConfig::tiny();
        cfg.img_view_transformer.grid_dims = [usize::MAX, usize::MAX, usize::MAX];
        let err = cfg.validate().unwrap_err();
        assert_eq!(err.key(), Some("img_view_transformer.grid_dims"), "{err}");
        assert!(err.to_string().contains("<config>"), "{err}");
    }
}
