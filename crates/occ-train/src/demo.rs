//! The demo's training (official-spec.md §10 recipe, scaled down): on a synthetic nuScenes +
//! Occ3D set, a **fixed number of optimizer steps** per run, so the same seed gives the same
//! checkpoints and metrics on any machine:
//!
//! 1. **stage 1** — the current-occupancy model of the `demo` preset ([`DEMO_PRESET`]: `tiny`
//!    widths, all six cameras, a 40x40x4 grid of 2 m voxels over the whole Occ3D volume;
//!    [`Stage::Current`]);
//! 2. **ForecastOcc** — stage 2 initialised from stage 1 (forecaster from scratch);
//! 3. **Naive** — stage 2 with the paper's Naive forecaster, from the same stage-1 checkpoint;
//! 4. **PDCast (reconstructed)** — stage 2 with the reconstructed PDCast forecaster
//!    ([`ForecasterChoice::Pdcast`]), from the same stage-1 checkpoint,
//!
//! with [`DEMO_STEPS`] steps each, times a scale ([`demo_steps`]); and on a synthetic
//! SemanticKITTI set ([`demo_kitti_training`]) the monocular model of the `kitti_mono_tiny`
//! preset ([`DEMO_KITTI_PRESET`]: one camera, 64x128 images, a 16x32x8 grid of 0.5 m voxels in
//! front of the car), stage 1 and then ForecastOcc, [`DEMO_KITTI_STEPS`] steps each, with depth
//! supervised from the `velodyne/` scans as nuScenes' is from LIDAR_TOP. Each run resumes from its
//! folder's checkpoints, so a re-run with the same scale returns at once and a larger scale
//! continues the runs (no step decay in the schedule, so a continued run equals a longer one).
//!
//! Hyper-parameters ([`demo_config`]): the official recipe (AdamW, clipping at 5, warmup, EMA
//! with its ramp, alignment + CE + depth losses) with a learning rate sized for a from-scratch
//! tiny model and a few hundred steps: stage 1 at 1e-3, stage 2 at 2e-4 with the forecaster at
//! 10x (the official 1e-5 x 100 assumes 12 epochs of the full dataset), 20 warmup steps, no
//! step decay. Stage 2 at 1e-3 (forecaster 1e-2) was tried: its alignment loss leveled off like
//! 2e-4's and then climbed back after ~200 steps, so the demo stays at 2e-4. The nuScenes
//! stage-1 occupancy CE is weighted by inverse-sqrt class frequency
//! ([`ClassWeighting::InverseSqrt`]; no gain at 300 steps, +0.46 val mIoU at 560 and more
//! classes learnt: docs/demo-recipe.md, "The demo's recipe"); the other runs keep the official
//! unweighted CE.
//! The nuScenes stage 1 also trains the preset's image semantic head
//! ([`TrainConfig::image_semantic_weight`] 1.0, not official): each camera's context features
//! are asked for the classes of the LiDAR points that land in them, a direct signal to the
//! from-scratch image encoder (+0.52 +- 0.16 val mIoU at 600 steps over three seeds).
//!
//! The image encoder is trained in stage 1 and frozen (eval mode) in the two stage-2 runs, as
//! `train` does by default ([`TrainConfig::train_image_encoder`] unset) and as the official
//! recipe has it (a frozen encoder with meaningful features). The demo's encoder starts from
//! random weights (there is no pretrained tiny EfficientNet), and a random encoder left frozen
//! through stage 1 makes the alignment targets degenerate: on a demo window its neck features
//! have an RMS of 7e-4 and vary by 2e-4 over cameras and positions, so the alignment loss is
//! only the cosine of near-zero noise (`examples/fsa_probe.rs`). After 326 stage-1 steps with
//! the encoder trained, the targets have an RMS of 1.24 and the alignment falls steadily.

use std::path::{Path, PathBuf};
use std::time::Instant;

use occ_model::DeviceChoice;

use crate::class_weights::ClassWeighting;
use crate::trainer::config::{DataConfig, ForecasterChoice, Stage, TrainConfig};
use crate::trainer::progress::{TrainProgress, TrainSummary};
use crate::trainer::train;
use crate::{OccTrainError, Result};

/// Optimizer steps of stage 1, ForecastOcc, Naive and PDCast at scale 1 (the default demo).
pub const DEMO_STEPS: [u64; 4] = [600, 300, 300, 300];

/// The model preset of the demo runs.
pub const DEMO_PRESET: &str = "demo";

/// Optimizer steps of the monocular SemanticKITTI stage 1 and ForecastOcc at scale 1.
pub const DEMO_KITTI_STEPS: [u64; 2] = [300, 200];

/// The model preset of the monocular SemanticKITTI runs.
pub const DEMO_KITTI_PRESET: &str = "kitti_mono_tiny";

/// The four demo runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoRunKind {
    /// Stage 1: current occupancy.
    Stage1,
    /// Stage 2: ForecastOcc.
    ForecastOcc,
    /// Stage 2: the Naive baseline.
    Naive,
    /// Stage 2: PDCast (reconstructed).
    Pdcast,
    /// Monocular SemanticKITTI, stage 1.
    KittiStage1,
    /// Monocular SemanticKITTI, stage 2: ForecastOcc.
    KittiForecastOcc,
}

impl DemoRunKind {
    /// The nuScenes runs in training order ([`demo_training`]).
    pub const ALL: [Self; 4] = [Self::Stage1, Self::ForecastOcc, Self::Naive, Self::Pdcast];

    /// The monocular SemanticKITTI runs in training order ([`demo_kitti_training`]).
    pub const KITTI: [Self; 2] = [Self::KittiStage1, Self::KittiForecastOcc];

    /// Folder name under the run root (also the progress label).
    pub fn dir_name(self) -> &'static str {
        match self {
            Self::Stage1 => "stage1",
            Self::ForecastOcc => "forecastocc",
            Self::Naive => "naive",
            Self::Pdcast => "pdcast",
            Self::KittiStage1 => "kitti_stage1",
            Self::KittiForecastOcc => "kitti_forecastocc",
        }
    }

    /// Display name.
    pub fn label(self) -> &'static str {
        match self {
            Self::Stage1 => "stage 1 (current occupancy)",
            Self::ForecastOcc => "ForecastOcc",
            Self::Naive => "Naive",
            Self::Pdcast => occ_model::forecast::PDCAST_NAME,
            Self::KittiStage1 => "monocular stage 1 (SemanticKITTI)",
            Self::KittiForecastOcc => "monocular ForecastOcc (SemanticKITTI)",
        }
    }

    /// Steps at scale 1.
    fn base_steps(self) -> u64 {
        match self {
            Self::Stage1 => DEMO_STEPS[0],
            Self::ForecastOcc => DEMO_STEPS[1],
            Self::Naive => DEMO_STEPS[2],
            Self::Pdcast => DEMO_STEPS[3],
            Self::KittiStage1 => DEMO_KITTI_STEPS[0],
            Self::KittiForecastOcc => DEMO_KITTI_STEPS[1],
        }
    }

    /// Whether this run trains the monocular SemanticKITTI model.
    pub fn is_kitti(self) -> bool {
        matches!(self, Self::KittiStage1 | Self::KittiForecastOcc)
    }
}

/// Steps of `kind` at `scale` (rounded, at least 1).
pub fn demo_steps(kind: DemoRunKind, scale: f64) -> u64 {
    ((kind.base_steps() as f64 * scale).round() as u64).max(1)
}

/// The training config of one demo run (without `init_from`, which [`demo_training`] sets for
/// the stage-2 runs); `resume` is on, so an existing run folder is continued.
pub fn demo_config(kind: DemoRunKind, seed: u64, max_steps: u64) -> TrainConfig {
    let stage = match kind {
        DemoRunKind::Stage1 | DemoRunKind::KittiStage1 => Stage::Current,
        DemoRunKind::ForecastOcc
        | DemoRunKind::Naive
        | DemoRunKind::Pdcast
        | DemoRunKind::KittiForecastOcc => Stage::Forecast,
    };
    TrainConfig {
        preset: if kind.is_kitti() {
            DEMO_KITTI_PRESET
        } else {
            DEMO_PRESET
        }
        .into(),
        forecaster: match kind {
            DemoRunKind::Naive => Some(ForecasterChoice::Naive),
            DemoRunKind::Pdcast => Some(ForecasterChoice::Pdcast),
            _ => None,
        },
        stage,
        epochs: 10_000,
        max_steps: Some(max_steps),
        time_budget_s: None,
        lr: if stage == Stage::Current { 1e-3 } else { 2e-4 },
        forecast_lr_mult: 10.0,
        warmup_iters: 20,
        lr_step_epochs: Vec::new(),
        // nuScenes stage 1: inverse-sqrt weights, measured at 2.52 val mIoU after 560 steps
        // against 2.06 unweighted, with sidewalk learnt too, and rising to 3.26 by 2,000 steps
        // (no gain at 300: docs/demo-recipe.md, "The demo's recipe"); the stage-2 runs and the
        // monocular runs keep the official unweighted CE
        class_weights: if kind == DemoRunKind::Stage1 {
            ClassWeighting::InverseSqrt
        } else {
            ClassWeighting::None
        },
        // nuScenes stage 1: the image semantic loss (the LiDAR points' Occ3D classes on the
        // context features; not official), +0.69 / +0.49 / +0.37 val mIoU at 600 steps, seeds 0-2
        // (docs/demo-recipe.md, "The demo's recipe")
        image_semantic_weight: if kind == DemoRunKind::Stage1 {
            1.0
        } else {
            0.0
        },
        checkpoint_every: 50,
        keep_checkpoints: 2,
        workers: 2,
        prefetch: 4,
        seed,
        resume: true,
        data: DataConfig::default(),
        // stage 1 trains the image encoder, stage 2 keeps it frozen (see the module docs)
        train_image_encoder: None,
        ..TrainConfig::default()
    }
}

/// One finished demo run.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoRun {
    /// Which run.
    pub kind: DemoRunKind,
    /// Its folder (checkpoints, `metrics.jsonl`, `loss.svg`, `config.json`).
    pub run_dir: PathBuf,
    /// The final checkpoint.
    pub checkpoint: PathBuf,
    /// Seconds of this call's training (0 when the folder was already done).
    pub train_s: f64,
    /// Steps in total (across resumes).
    pub steps: u64,
    /// First total loss of the run (from `metrics.jsonl`, across resumes).
    pub first_loss: Option<f32>,
    /// Mean of the last 10 total losses (from `metrics.jsonl`).
    pub final_loss: Option<f32>,
    /// Mean seconds per step over `metrics.jsonl`.
    pub mean_step_s: Option<f64>,
    /// What the last `train` call returned (0 steps when the folder was already done).
    pub summary: TrainSummary,
}

/// What [`demo_training`] returns.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoTraining {
    /// Stage 1.
    pub stage1: DemoRun,
    /// ForecastOcc (stage 2).
    pub forecastocc: DemoRun,
    /// Naive (stage 2).
    pub naive: DemoRun,
    /// PDCast (reconstructed) (stage 2).
    pub pdcast: DemoRun,
    /// Wall-clock seconds of this call.
    pub total_s: f64,
}

impl DemoTraining {
    /// The runs in training order.
    pub fn runs(&self) -> [&DemoRun; 4] {
        [&self.stage1, &self.forecastocc, &self.naive, &self.pdcast]
    }

    /// Checkpoints of stage 1, ForecastOcc, Naive and PDCast.
    pub fn checkpoints(&self) -> [&Path; 4] {
        self.runs().map(|r| r.checkpoint.as_path())
    }
}

/// Trains the four demo runs on the nuScenes + Occ3D set at `data_root` (train split) into
/// `run_root/{stage1, forecastocc, naive, pdcast}`, [`demo_steps`] steps each at `scale` (see the
/// module docs) on `device`; resumes runs whose folders hold checkpoints.
///
/// # Errors
/// A scale that is not a positive finite number; data, training and checkpoint errors of
/// [`train`].
pub fn demo_training(
    data_root: &Path,
    run_root: &Path,
    scale: f64,
    seed: u64,
    device: DeviceChoice,
    progress: &dyn TrainProgress,
) -> Result<DemoTraining> {
    check_scale(scale)?;
    let started = Instant::now();
    let run = |kind: DemoRunKind, init_from: Option<&Path>| {
        demo_run(
            kind, data_root, run_root, scale, seed, device, init_from, progress,
        )
    };
    let stage1 = run(DemoRunKind::Stage1, None)?;
    let forecastocc = run(DemoRunKind::ForecastOcc, Some(&stage1.checkpoint))?;
    let naive = run(DemoRunKind::Naive, Some(&stage1.checkpoint))?;
    let pdcast = run(DemoRunKind::Pdcast, Some(&stage1.checkpoint))?;
    Ok(DemoTraining {
        stage1,
        forecastocc,
        naive,
        pdcast,
        total_s: started.elapsed().as_secs_f64(),
    })
}

/// What [`demo_kitti_training`] returns.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DemoKittiTraining {
    /// Monocular stage 1.
    pub stage1: DemoRun,
    /// Monocular ForecastOcc (stage 2).
    pub forecastocc: DemoRun,
    /// Wall-clock seconds of this call.
    pub total_s: f64,
}

impl DemoKittiTraining {
    /// The runs in training order.
    pub fn runs(&self) -> [&DemoRun; 2] {
        [&self.stage1, &self.forecastocc]
    }
}

/// Trains the two monocular demo runs on the SemanticKITTI set at `kitti_root` (train
/// sequences) into `run_root/{kitti_stage1, kitti_forecastocc}`, [`demo_steps`] steps each at
/// `scale`; resumes runs whose folders hold checkpoints.
///
/// # Errors
/// As [`demo_training`].
pub fn demo_kitti_training(
    kitti_root: &Path,
    run_root: &Path,
    scale: f64,
    seed: u64,
    device: DeviceChoice,
    progress: &dyn TrainProgress,
) -> Result<DemoKittiTraining> {
    check_scale(scale)?;
    let started = Instant::now();
    let stage1 = demo_run(
        DemoRunKind::KittiStage1,
        kitti_root,
        run_root,
        scale,
        seed,
        device,
        None,
        progress,
    )?;
    let forecastocc = demo_run(
        DemoRunKind::KittiForecastOcc,
        kitti_root,
        run_root,
        scale,
        seed,
        device,
        Some(&stage1.checkpoint),
        progress,
    )?;
    Ok(DemoKittiTraining {
        stage1,
        forecastocc,
        total_s: started.elapsed().as_secs_f64(),
    })
}

fn check_scale(scale: f64) -> Result<()> {
    if scale.is_finite() && scale > 0.0 {
        Ok(())
    } else {
        Err(OccTrainError::Config(format!(
            "the demo's step scale must be a positive number (got {scale})"
        )))
    }
}

/// One demo run: [`demo_config`] for `kind` at `scale` on `device`, stage 2 initialised from
/// `init_from`, trained on `data_root` into `run_root/<kind>`.
#[allow(clippy::too_many_arguments)] // one call per run kind, every argument distinct
fn demo_run(
    kind: DemoRunKind,
    data_root: &Path,
    run_root: &Path,
    scale: f64,
    seed: u64,
    device: DeviceChoice,
    init_from: Option<&Path>,
    progress: &dyn TrainProgress,
) -> Result<DemoRun> {
    let config = TrainConfig {
        init_from: init_from.map(Path::to_path_buf),
        device,
        ..demo_config(kind, seed, demo_steps(kind, scale))
    };
    let run_dir = run_root.join(kind.dir_name());
    progress.phase(kind.dir_name());
    let t = Instant::now();
    let summary = train(&config, data_root, &run_dir, progress)?;
    let train_s = t.elapsed().as_secs_f64();
    let checkpoint = summary
        .checkpoint
        .clone()
        .ok_or_else(|| OccTrainError::Config(format!("{} wrote no checkpoint", kind.label())))?;
    let stats = metrics_stats(&run_dir.join("metrics.jsonl"));
    Ok(DemoRun {
        kind,
        run_dir,
        checkpoint,
        train_s,
        steps: summary.steps,
        first_loss: stats.first_loss,
        final_loss: stats.final_loss,
        mean_step_s: stats.mean_step_s,
        summary,
    })
}

/// Loss statistics of a `metrics.jsonl`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MetricsStats {
    /// Lines read.
    pub steps: usize,
    /// First total loss.
    pub first_loss: Option<f32>,
    /// Mean of the last (up to) 10 total losses.
    pub final_loss: Option<f32>,
    /// Mean `step_s`.
    pub mean_step_s: Option<f64>,
}

/// Reads the statistics of a `metrics.jsonl` (missing file or bad lines are skipped).
pub fn metrics_stats(path: &Path) -> MetricsStats {
    let Ok(text) = std::fs::read_to_string(path) else {
        return MetricsStats::default();
    };
    let mut losses = Vec::new();
    let mut step_s = Vec::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        if let Some(l) = v.get("loss").and_then(serde_json::Value::as_f64) {
            losses.push(l as f32);
        }
        if let Some(s) = v.get("step_s").and_then(serde_json::Value::as_f64) {
            step_s.push(s);
        }
    }
    let tail = &losses[losses.len().saturating_sub(10)..];
    MetricsStats {
        steps: losses.len(),
        first_loss: losses.first().copied(),
        final_loss: (!tail.is_empty()).then(|| tail.iter().sum::<f32>() / tail.len() as f32),
        mean_step_s: (!step_s.is_empty()).then(|| step_s.iter().sum::<f64>() / step_s.len() as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_counts_and_configs() {
        assert_eq!(demo_steps(DemoRunKind::Stage1, 1.0), DEMO_STEPS[0]);
        assert_eq!(demo_steps(DemoRunKind::Naive, 2.0), 2 * DEMO_STEPS[2]);
        assert_eq!(demo_steps(DemoRunKind::ForecastOcc, 1e-9), 1);
        let s1 = demo_config(DemoRunKind::Stage1, 3, 100);
        assert_eq!(s1.max_steps, Some(100));
        assert_eq!(s1.time_budget_s, None);
        assert_eq!(s1.class_weights, ClassWeighting::InverseSqrt);
        for kind in [DemoRunKind::ForecastOcc, DemoRunKind::KittiStage1] {
            assert_eq!(
                demo_config(kind, 3, 100).class_weights,
                ClassWeighting::None
            );
        }
        assert_eq!(s1.stage, Stage::Current);
        assert!(s1.resume);
        // only the nuScenes stage 1 has the image semantic loss, and its preset the head
        assert_eq!(s1.image_semantic_weight, 1.0);
        assert!(s1.model_config().expect("stage 1").image_semantic_head);
        assert!(s1.validate().is_ok());
        for kind in [
            DemoRunKind::ForecastOcc,
            DemoRunKind::Naive,
            DemoRunKind::Pdcast,
            DemoRunKind::KittiStage1,
            DemoRunKind::KittiForecastOcc,
        ] {
            let c = demo_config(kind, 3, 100);
            assert_eq!(c.image_semantic_weight, 0.0, "{kind:?}");
            assert!(c.validate().is_ok(), "{kind:?}");
        }
        // stage 1 trains the image encoder, both stage-2 runs keep it frozen (module docs)
        assert!(!s1.model_config().expect("stage 1").freeze_image_encoder);
        let naive = demo_config(DemoRunKind::Naive, 3, 100);
        assert_eq!(naive.stage, Stage::Forecast);
        let cfg = naive.model_config().expect("naive tiny");
        assert!(cfg.freeze_image_encoder);
        assert!(matches!(
            cfg.forecast_head,
            occ_model::forecast::ForecasterConfig::Naive(_)
        ));
        let fo = demo_config(DemoRunKind::ForecastOcc, 3, 100)
            .model_config()
            .expect("tiny");
        assert!(fo.freeze_image_encoder);
        assert!(matches!(
            fo.forecast_head,
            occ_model::forecast::ForecasterConfig::Transformer(_)
        ));
        let pd = demo_config(DemoRunKind::Pdcast, 3, 100)
            .model_config()
            .expect("demo");
        let occ_model::forecast::ForecasterConfig::Pdcast(p) = &pd.forecast_head else {
            panic!("pdcast run: {:?}", pd.forecast_head);
        };
        // the demo's neck width, and windows no larger than its 4x8 feature maps
        assert_eq!((p.embed_dims, p.width, p.window), (32, 32, 4));
        assert!(pd.validate().is_ok());
        // the monocular runs: kitti_mono_tiny, stage 1 then ForecastOcc, depth supervised
        let k1 = demo_config(DemoRunKind::KittiStage1, 3, 10);
        assert_eq!(
            (k1.preset.as_str(), k1.stage),
            (DEMO_KITTI_PRESET, Stage::Current)
        );
        assert!(k1.data.depth, "monocular stage 1 supervises depth");
        let k2 = demo_config(DemoRunKind::KittiForecastOcc, 3, 10);
        assert_eq!(k2.stage, Stage::Forecast);
        let cfg = k2.model_config().expect("kitti_mono_tiny");
        assert!(cfg.num_cams == 1 && cfg.freeze_image_encoder);
        assert_eq!(
            demo_steps(DemoRunKind::KittiStage1, 1.0),
            DEMO_KITTI_STEPS[0]
        );
        assert!(DemoRunKind::KITTI.iter().all(|k| k.is_kitti()));
        assert!(!DemoRunKind::ALL.iter().any(|k| k.is_kitti()));
    }
}
