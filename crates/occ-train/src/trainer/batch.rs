//! Collation of a host batch into device tensors ([`collate`] -> [`BatchTensors`]): context and
//! future images, slot-major labels (voxels labelled [`IGNORE_LABEL`], SemanticKITTI's SSC
//! ignore of data-formats.md §3.3, masked out) and the LiDAR depth targets.

use burn::prelude::*;
use occ_model::{ForecastOccConfig, ForecastOccInput, SampleGeometry};

use crate::data::HostBatch;
use crate::losses::{DepthBinning, depth_targets, semantic_patch_targets};
use crate::trainer::config::Stage;
use crate::{OccTrainError, Result};

/// Model input and targets of a batch, on the device.
pub struct BatchTensors {
    /// Model input.
    pub input: ForecastOccInput,
    /// Labels `[(1 + horizons) b, x, y, z]` (stage 1: `[b, ...]`), slot-major.
    pub labels: Tensor<4, Int>,
    /// Depth one-hot `[m, h, w, D]` and foreground `[m, h, w]`, or `None` without LiDAR.
    pub depth: Option<(Tensor<4>, Tensor<3>)>,
    /// Image semantic targets of the current frame, soft per-patch classes `[b n, h, w,
    /// classes]` and foreground `[b n, h, w]` ([`semantic_patch_targets`]), or `None` when
    /// a sample has no [`crate::data::Sample::semantics`].
    pub semantics: Option<(Tensor<4>, Tensor<3>)>,
    /// When some labels are ignored ([`IGNORE_LABEL`], SemanticKITTI): the 0/1 weights of
    /// `labels` (same shape; ignored voxels carry class 0 in `labels`) and the number of
    /// counted voxels. `None` = every voxel counts (Occ3D).
    pub valid: Option<(Tensor<4>, usize)>,
    /// Class weights `[classes]` of the occupancy CE
    /// ([`TrainConfig::class_weights`](crate::trainer::config::TrainConfig::class_weights)), or
    /// `None` for the plain mean.
    pub class_weights: Option<Tensor<1>>,
}

/// The label value the occupancy CE skips (SemanticKITTI's SSC ignore, data-formats.md §3.3).
pub const IGNORE_LABEL: u8 = occ_core::classes::KITTI_IGNORE;

/// Stacks a host batch into tensors.
///
/// # Errors
/// [`OccTrainError::Sample`] for samples whose sizes do not fit the model.
pub fn collate(
    cfg: &ForecastOccConfig,
    batch: &HostBatch,
    stage: Stage,
    device: &Device,
) -> Result<BatchTensors> {
    let b = batch.samples.len();
    let vt = &cfg.img_view_transformer;
    let [hi, wi] = vt.image_size;
    let n = cfg.num_cams;
    let f = cfg.num_context();
    let nh = cfg.num_horizons();
    let [gx, gy, gz] = vt.grid_dims;
    let slots = if stage == Stage::Forecast { 1 + nh } else { 1 };
    let img = 3 * hi * wi;
    let mut images = Vec::with_capacity(b * f * n * img);
    let mut future = Vec::with_capacity(b * nh * n * img);
    let mut labels = vec![0i64; slots * b * gx * gy * gz];
    let mut have_depth = true;
    let mut have_semantics = true;
    let mut ignored = 0usize;
    for (k, s) in batch.samples.iter().enumerate() {
        let index = batch.indices.get(k).copied().unwrap_or(k);
        let bad = |reason: String| OccTrainError::Sample { index, reason };
        if s.images.len() != f * n * img {
            return Err(bad(format!(
                "images have {} values, expected {f}x{n}x3x{hi}x{wi}",
                s.images.len()
            )));
        }
        images.extend_from_slice(&s.images);
        if stage == Stage::Forecast {
            let fi = s
                .future_images
                .as_ref()
                .filter(|v| v.len() == nh * n * img)
                .ok_or_else(|| bad("missing or mis-sized future images".into()))?;
            future.extend_from_slice(fi);
        }
        if s.labels.len() < slots {
            return Err(bad(format!("{} label grids, need {slots}", s.labels.len())));
        }
        for (slot, l) in s.labels.iter().take(slots).enumerate() {
            if l.len() != gx * gy * gz {
                return Err(bad(format!(
                    "label grid has {} voxels, expected {gx}x{gy}x{gz}",
                    l.len()
                )));
            }
            let off = (slot * b + k) * gx * gy * gz;
            for (dst, &c) in labels[off..off + l.len()].iter_mut().zip(l) {
                if c == IGNORE_LABEL {
                    ignored += 1;
                    *dst = -1;
                    continue;
                }
                if usize::from(c) >= cfg.head.num_classes {
                    return Err(bad(format!("class {c} >= {}", cfg.head.num_classes)));
                }
                *dst = i64::from(c);
            }
        }
        if s.depth.len() < slots || s.depth.iter().take(slots).any(|d| d.len() != n * hi * wi) {
            have_depth = false;
        }
        if s.semantics.len() != n * hi * wi {
            have_semantics = false;
        }
        if s.geometry.cams.len() < f || s.geometry.cams.iter().any(|c| c.len() != n) {
            return Err(bad("geometry does not match frames x cameras".into()));
        }
    }
    let images = Tensor::<6>::from_data(TensorData::new(images, [b, f, n, 3, hi, wi]), device);
    let future_images = (stage == Stage::Forecast)
        .then(|| Tensor::<6>::from_data(TensorData::new(future, [b, nh, n, 3, hi, wi]), device));
    let label_dims = [slots * b, gx, gy, gz];
    let valid = (ignored > 0).then(|| {
        let weights: Vec<f32> = labels
            .iter()
            .map(|&c| f32::from(u8::from(c >= 0)))
            .collect();
        for c in &mut labels {
            *c = (*c).max(0);
        }
        (
            Tensor::<4>::from_data(TensorData::new(weights, label_dims), device),
            labels.len() - ignored,
        )
    });
    let labels = Tensor::<4, Int>::from_data(TensorData::new(labels, label_dims), device);
    let depth = have_depth.then(|| {
        let mut maps = Vec::with_capacity(slots * b * n * hi * wi);
        for slot in 0..slots {
            for s in &batch.samples {
                maps.extend_from_slice(&s.depth[slot]);
            }
        }
        let bins = DepthBinning {
            start_m: vt.depth_bins_m[0] as f32,
            step_m: vt.depth_bins_m[2] as f32,
            num_bins: vt.depth_net.depth_channels,
            downsample: vt.downsample,
        };
        let m = slots * b * n;
        let (oh, fg) = depth_targets(&maps, m, hi, wi, bins);
        let (h, w) = (hi / vt.downsample, wi / vt.downsample);
        (
            Tensor::<4>::from_data(TensorData::new(oh, [m, h, w, bins.num_bins]), device),
            Tensor::<3>::from_data(TensorData::new(fg, [m, h, w]), device),
        )
    });
    let semantics = have_semantics.then(|| {
        let maps: Vec<u8> = batch
            .samples
            .iter()
            .flat_map(|s| s.semantics.iter().copied())
            .collect();
        let classes = cfg.head.num_classes;
        let (t, fg) = semantic_patch_targets(&maps, b * n, [hi, wi], vt.downsample, classes);
        let (h, w) = (hi / vt.downsample, wi / vt.downsample);
        (
            Tensor::<4>::from_data(TensorData::new(t, [b * n, h, w, classes]), device),
            Tensor::<3>::from_data(TensorData::new(fg, [b * n, h, w]), device),
        )
    });
    let geometry: Vec<SampleGeometry> = batch.samples.iter().map(|s| s.geometry.clone()).collect();
    Ok(BatchTensors {
        input: ForecastOccInput {
            images,
            future_images,
            geometry,
        },
        labels,
        depth,
        semantics,
        valid,
        class_weights: None,
    })
}
