//! `model-summary`: per-prefix parameter counts (official state-dict prefixes), the total and the
//! input/output shapes of a preset, computed without running a forward and without materialising
//! lazily initialised weights.
//!
//! Spec: official-spec.md §1.9 (shapes), §12 (per-prefix counts).

use std::fmt::Write as _;

use burn::prelude::*;

use crate::common::{ParamCount, count_params};
use crate::config::{ForecastOccConfig, PRESET_NAMES};
use crate::forecastocc::ForecastOcc;

/// Errors of [`model_summary`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSummaryError {
    /// The preset name is not one of [`PRESET_NAMES`].
    UnknownPreset {
        /// The requested name.
        name: String,
    },
}

impl std::fmt::Display for ModelSummaryError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ModelSummaryError::UnknownPreset { name } => {
                write!(
                    f,
                    "unknown preset {name:?} (known: {})",
                    PRESET_NAMES.join(", ")
                )
            }
        }
    }
}

impl std::error::Error for ModelSummaryError {}

/// Per-prefix parameter counts of a model, in official order.
pub fn prefix_counts(model: &ForecastOcc) -> Vec<(&'static str, ParamCount)> {
    vec![
        ("img_backbone", count_params(&model.img_backbone)),
        ("img_neck", count_params(&model.img_neck)),
        ("forecast_head", count_params(&model.forecast_head)),
        (
            "img_view_transformer",
            count_params(&model.img_view_transformer),
        ),
        ("pre_process_net", count_params(&model.pre_process_net)),
        (
            "img_bev_encoder_backbone",
            count_params(&model.img_bev_encoder_backbone),
        ),
        (
            "img_bev_encoder_neck",
            count_params(&model.img_bev_encoder_neck),
        ),
        ("final_conv", count_params(&model.final_conv)),
        ("predicter", count_params(&model.predicter)),
    ]
}

fn thousands(v: usize) -> String {
    let s = v.to_string();
    let mut out = String::new();
    for (i, ch) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

/// A text summary of a preset (see the module docs).
///
/// # Errors
/// [`ModelSummaryError::UnknownPreset`] for a name not in [`PRESET_NAMES`].
pub fn model_summary(preset_name: &str) -> Result<String, ModelSummaryError> {
    let cfg =
        ForecastOccConfig::preset(preset_name).ok_or_else(|| ModelSummaryError::UnknownPreset {
            name: preset_name.to_string(),
        })?;
    let model = cfg.init(&Device::flex());
    let counts = prefix_counts(&model);
    let mut s = String::new();
    let _ = writeln!(s, "preset: {preset_name}");
    let _ = writeln!(
        s,
        "lift_all_horizons: {}, image encoder frozen: {}",
        cfg.lift_all_horizons, cfg.freeze_image_encoder
    );
    let _ = writeln!(s, "{:<26} {:>12} {:>10}", "module", "learnable", "buffers");
    let mut total = ParamCount::default();
    for (name, c) in &counts {
        let frozen = if cfg.freeze_image_encoder && (*name == "img_backbone" || *name == "img_neck")
        {
            " (frozen)"
        } else {
            ""
        };
        let _ = writeln!(
            s,
            "{name:<26} {:>12} {:>10}{frozen}",
            thousands(c.learnable),
            thousands(c.buffers)
        );
        total.learnable += c.learnable;
        total.buffers += c.buffers;
    }
    let _ = writeln!(
        s,
        "{:<26} {:>12} {:>10}",
        "total",
        thousands(total.learnable),
        thousands(total.buffers)
    );

    let vt = &cfg.img_view_transformer;
    let [hi, wi] = vt.image_size;
    let [h, w] = vt.feature_size();
    let [hs, ws] = vt.stereo_size();
    let [gx, gy, gz] = vt.grid_dims;
    let n = cfg.num_cams;
    let f = cfg.num_context();
    let nh = cfg.num_horizons();
    let c = cfg.img_neck.total_out_channels();
    let d = vt.depth_net.depth_channels;
    let classes = cfg.head.num_classes;
    let layers = model.forecast_head_num_layers();
    let _ = writeln!(s, "inputs (batch 1):");
    let _ = writeln!(
        s,
        "  images            [1, {f}, {n}, 3, {hi}, {wi}]  frames [t, t-1, t-2, t-3]"
    );
    let _ = writeln!(
        s,
        "  future_images     [1, {nh}, {n}, 3, {hi}, {wi}]  (training targets)"
    );
    let _ = writeln!(s, "intermediate:");
    let _ = writeln!(
        s,
        "  neck features     [{}, {c}, {h}, {w}]   stereo [{}, {}, {hs}, {ws}]",
        f * n,
        f * n,
        cfg.img_backbone.out_channels()[0]
    );
    let _ = writeln!(
        s,
        "  voxel volume      [1, {}, {gz}, {gy}, {gx}]",
        vt.depth_net.context_channels
    );
    let _ = writeln!(s, "outputs:");
    let _ = writeln!(
        s,
        "  future_logits     [{nh}, {gx}, {gy}, {gz}, {classes}]  (+ current [1, ...] in train mode)"
    );
    let _ = writeln!(s, "  future_occupancy  [{nh}, {gx}, {gy}, {gz}]");
    let _ = writeln!(
        s,
        "  forecast_per_layer {layers} x [{nh}, {n}, {c}, {h}, {w}]"
    );
    let _ = writeln!(s, "  depth             [{}, {d}, {h}, {w}]", (1 + nh) * n);
    Ok(s)
}

impl ForecastOcc {
    /// Number of deep-supervision outputs of the forecaster.
    pub fn forecast_head_num_layers(&self) -> usize {
        match &self.forecast_head {
            crate::forecast::Forecaster::Transformer(m) => m.context_schedule.len(),
            crate::forecast::Forecaster::Naive(_) | crate::forecast::Forecaster::Pdcast(_) => 1,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn official_nuscenes_counts_equal_the_spec() {
        let model = ForecastOccConfig::official_nuscenes().init(&Device::flex());
        let expected = [
            ("img_backbone", 10_696_232),
            ("img_neck", 955_904),
            ("forecast_head", 25_884_675),
            ("img_view_transformer", 5_848_862),
            ("pre_process_net", 332_160),
            ("img_bev_encoder_backbone", 16_484_480),
            ("img_bev_encoder_neck", 28_800),
            ("final_conv", 55_328),
            ("predicter", 3_282),
        ];
        let counts = prefix_counts(&model);
        for ((name, c), (en, ev)) in counts.iter().zip(expected) {
            assert_eq!(*name, en);
            assert_eq!(c.learnable, ev, "{name}");
        }
        let total: usize = counts.iter().map(|(_, c)| c.learnable).sum();
        assert_eq!(total, 60_289_723);
    }

    #[test]
    fn every_preset_builds_and_summarises() {
        for name in PRESET_NAMES {
            let s = model_summary(name).expect("known preset");
            assert!(s.contains("total"), "{name}");
        }
        let paper = ForecastOccConfig::paper_nuscenes().init(&Device::flex());
        assert_eq!(paper.forecast_head_num_layers(), 12);
        let kitti = model_summary("kitti_mono").expect("kitti");
        assert!(
            kitti.contains("[3, 256, 256, 32, 20]") && kitti.contains("[1, 4, 1, 3, 192, 640]"),
            "{kitti}"
        );
    }

    #[test]
    fn summary_lists_prefixes_and_total() {
        let s = model_summary("tiny").expect("tiny exists");
        assert!(
            s.contains("img_bev_encoder_backbone")
                && s.contains("total")
                && s.contains("future_logits")
        );
        let err = model_summary("nope").unwrap_err();
        assert!(err.to_string().contains("official_nuscenes"));
    }
}
