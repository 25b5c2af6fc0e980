//! The custom training loop for the two official stages (official-spec.md §10, issue 4) and the
//! public entry point [`train`].
//!
//! - [`Stage::Current`]: the current-occupancy model: image encoder (trained by default, on
//!   frame `t` only: [`TrainConfig::train_image_encoder`]), view transformer on `t` (with
//!   `t-1` as the no-grad previous BEV and `t-1`/`t-2` stereo references, §1.2), the 3D
//!   encoder and head; losses = CE on the current labels + depth BCE on the current cameras.
//!   The forecaster is not run and receives no gradient.
//! - [`Stage::Forecast`]: ForecastOcc initialised from a stage-1 checkpoint (every entry but
//!   `forecast_head.*`, which keeps its fresh init; mmcv non-strict `load_from`); losses =
//!   alignment on every decoder layer (x30) + CE on current + 3 horizons + depth BCE x0.05 (§4.4).
//!
//! Each step: reseed the device from `(seed, step)` (dropout), forward, losses, backward,
//! global-norm clip, AdamW with the `forecast_head` group, EMA, metrics line, periodic atomic
//! checkpoint. Resume restores model, optimizer, EMA, step, epoch and the position in the epoch,
//! so the continued run equals an uninterrupted one (CPU).
//!
//! Run folders are guarded ([`train_with_source`]): one process per folder (a lock), no fresh
//! run over an existing one without `overwrite`, resume only with the stored settings
//! ([`resume_mismatches`]), and a failed call leaves nothing it created behind.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::prelude::*;
use occ_model::forecast::{ForecasterConfig, NaiveForecasterConfig};
use occ_model::{ForecastOcc, ForecastOccConfig, ForecastOccInput, ForwardMode, SampleGeometry};

use crate::checkpoint::{
    CHECKPOINT_SUBDIR, CONFIG_FILE, Checkpoint, LOSS_PLOT_FILE, LoopState, METRICS_FILE, RunLock,
    clear_run, describe_run, latest_checkpoint, list_checkpoints, load_checkpoint, read_side_file,
    remove_stale_files, save_checkpoint,
};
use crate::class_weights::{ClassWeighting, class_histogram, class_weights};
use crate::data::{HostBatch, Loader, LoaderConfig, SampleSource, SourceMode, WindowSource, mix};
use crate::ema::{EMA_DECAY, Ema};
use crate::losses::{
    DEPTH_LOSS_WEIGHT, DepthBinning, FSA_LAYER_WEIGHT, FsaVariant, depth_bce, depth_targets,
    fsa_loss, occupancy_ce, occupancy_ce_masked, occupancy_ce_weighted,
};
use crate::optim::{AdamW, AdamWConfig, LrSchedule, ParamGroupRule, clip_global_norm};
use crate::state::{float_entries, host_state, load_host};
use crate::{OccTrainError, Result};

/// Training stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    /// Stage 1: current-frame occupancy.
    Current,
    /// Stage 2: ForecastOcc.
    Forecast,
}

/// Forecaster override of [`TrainConfig::forecaster`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForecasterChoice {
    /// The ForecastingModule with the preset's settings (only meaningful when the preset or
    /// model file has a Naive forecaster: then the tiny-sized default transformer is not known,
    /// so this is rejected).
    Transformer,
    /// The paper's Naive convolutional baseline ([`occ_model::forecast::NaiveForecasterConfig`]).
    Naive,
}

/// The nuScenes version folder of `data_root` for `version` (`auto` = the first of
/// [`Version::ALL`](occ_data::nuscenes::Version::ALL) present).
///
/// # Errors
/// [`OccTrainError::Config`] when `auto` finds no version folder.
pub fn resolve_version(data_root: &Path, version: &str) -> Result<String> {
    if version != "auto" {
        return Ok(version.to_string());
    }
    use occ_data::nuscenes::Version;
    Version::find(data_root)
        .map(|v| v.as_str().to_string())
        .ok_or_else(|| {
            OccTrainError::Config(format!(
                "no nuScenes version folder ({}) under {}",
                Version::all_names(),
                data_root.display()
            ))
        })
}

/// Dataset settings of [`train`].
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// nuScenes version folder (`v1.0-trainval`, `v1.0-mini`, ...), or `auto` (default): the
    /// first of [`occ_data::nuscenes::Version::ALL`] present under the data root.
    pub version: String,
    /// Occ3D root relative to the data root (holding `gts/`).
    pub occ_dir: String,
    /// Official camera indices fed to the model; `None` = the first `num_cams`.
    pub cams: Option<Vec<usize>>,
    /// Random image augmentation.
    pub augment: bool,
    /// LiDAR depth supervision.
    pub depth: bool,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self {
            version: "auto".into(),
            occ_dir: ".".into(),
            cams: None,
            augment: true,
            depth: true,
        }
    }
}

/// Everything [`train`] needs; serde with explicit defaults and `deny_unknown_fields`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Model preset ([`occ_model::PRESET_NAMES`]); ignored when `model_toml` is set.
    pub preset: String,
    /// A model file inline (the TOML text of a `configs/*.toml` file, read by
    /// [`ForecastOccConfig::from_toml_str`]); overrides `preset`. Stored as text so the run's
    /// `config.json` and every checkpoint rebuild the same model without the file.
    pub model_toml: Option<String>,
    /// Replace the preset's forecaster (`None` = keep it). `naive` is the paper's Naive baseline.
    pub forecaster: Option<ForecasterChoice>,
    /// Naive forecaster: projected width per frame (`None` = min(64, neck width)).
    pub naive_proj_dims: Option<usize>,
    /// Stage.
    pub stage: Stage,
    /// Stage-1 checkpoint to initialise stage 2 from (everything but `forecast_head`).
    pub init_from: Option<PathBuf>,
    /// Initialise from the EMA weights of `init_from` instead of the raw ones.
    pub init_from_ema: bool,
    /// Image-backbone weights to start from (after `init_from`): timm's `tf_efficientnet_b3`
    /// ImageNet `.pth` (mapped as `import --kind timm-effnet-b3` does) or the backbone burnpack
    /// that import writes. The official recipe's stage 1 starts from them.
    pub init_image_encoder: Option<PathBuf>,
    /// Epochs (official 12).
    pub epochs: u64,
    /// Stop after this many optimizer steps (all epochs counted).
    pub max_steps: Option<u64>,
    /// Stop after this many seconds of training (checked between steps).
    pub time_budget_s: Option<f64>,
    /// Base learning rate (official 1e-5).
    pub lr: f64,
    /// Learning-rate multiplier of `forecast_head` (official 100).
    pub forecast_lr_mult: f64,
    /// AdamW hyper-parameters.
    pub adamw: AdamWConfig,
    /// Warmup iterations (official 200).
    pub warmup_iters: u64,
    /// Warmup start ratio (official 0.001).
    pub warmup_ratio: f64,
    /// lr x `lr_gamma` at these epochs (official `[100]`).
    pub lr_step_epochs: Vec<u64>,
    /// Step factor.
    pub lr_gamma: f64,
    /// Global gradient-norm clip (official 5); `None` = off.
    pub clip_grad_norm: Option<f64>,
    /// EMA on/off.
    pub ema: bool,
    /// EMA decay (official 0.999).
    pub ema_decay: f64,
    /// EMA starting update count (official ForecastOcc config 10560).
    pub ema_init_updates: u64,
    /// Alignment-loss variant.
    pub fsa_variant: FsaVariant,
    /// Alignment weight per decoder layer (official 30).
    pub fsa_weight: f64,
    /// Depth-loss weight (official 0.05).
    pub depth_weight: f64,
    /// Class weights of the occupancy CE (official: none), computed from the training
    /// labels at the start of the run ([`crate::class_weights`]).
    pub class_weights: ClassWeighting,
    /// Samples per batch (official 1 per GPU).
    pub batch_size: usize,
    /// Loader worker threads.
    pub workers: usize,
    /// Batches prefetched.
    pub prefetch: usize,
    /// Shuffle samples each epoch.
    pub shuffle: bool,
    /// Checkpoint every N steps (0 = only at epoch ends and at the end).
    pub checkpoint_every: u64,
    /// Checkpoints kept (0 = all).
    pub keep_checkpoints: usize,
    /// Run seed.
    pub seed: u64,
    /// Continue from the latest checkpoint of the run folder (fresh start if there is none).
    /// The settings must agree with the run's stored `config.json` except the budget and
    /// bookkeeping ones ([`RESUMABLE_FIELDS`]); [`START_ONLY_FIELDS`] keep their stored values.
    pub resume: bool,
    /// Start fresh in a run folder that already holds a run, deleting that run's files
    /// ([`crate::checkpoint::clear_run`]). Without it (and without `resume`) such a folder is
    /// refused. Excludes `resume`.
    pub overwrite: bool,
    /// The dataset root of the run: recorded by [`train`] (its `data_root` argument replaces
    /// this field) and checked on resume. [`train_with_source`] writes it as given.
    pub data_root: Option<PathBuf>,
    /// Dataset settings.
    pub data: DataConfig,
    /// Train the image encoder (EfficientNet + SECONDFPN) or freeze it (eval mode, no grad);
    /// `None` = by stage: trained in [`Stage::Current`] (the current-occupancy model is where
    /// the official recipe's init checkpoint gets its EfficientNet weights from; the
    /// BEVDet-occupancy recipes fine-tune the backbone), and in [`Stage::Forecast`] the model
    /// config's `freeze_image_encoder` (true in every preset: official-spec.md §10). In stage 1
    /// only frame `t` takes a gradient; `t-1`/`t-2` are encoded in a separate call and
    /// detached. Training it in stage 2 (`Some(true)`, not the official recipe) runs
    /// [`ForecastOcc::forward`], which encodes all frames in one batch, so train-mode BatchNorm
    /// statistics are pooled over the context and future frames there.
    pub train_image_encoder: Option<bool>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            preset: "tiny".into(),
            model_toml: None,
            forecaster: None,
            naive_proj_dims: None,
            stage: Stage::Forecast,
            init_from: None,
            init_from_ema: false,
            init_image_encoder: None,
            epochs: 12,
            max_steps: None,
            time_budget_s: None,
            lr: 1e-5,
            forecast_lr_mult: 100.0,
            adamw: AdamWConfig::OFFICIAL,
            warmup_iters: 200,
            warmup_ratio: 0.001,
            lr_step_epochs: vec![100],
            lr_gamma: 0.1,
            clip_grad_norm: Some(5.0),
            ema: true,
            ema_decay: EMA_DECAY,
            ema_init_updates: 0,
            fsa_variant: FsaVariant::Official,
            fsa_weight: FSA_LAYER_WEIGHT,
            depth_weight: DEPTH_LOSS_WEIGHT,
            class_weights: ClassWeighting::None,
            batch_size: 1,
            workers: 2,
            prefetch: 4,
            shuffle: true,
            checkpoint_every: 500,
            keep_checkpoints: 2,
            seed: 0,
            resume: false,
            overwrite: false,
            data_root: None,
            data: DataConfig::default(),
            train_image_encoder: None,
        }
    }
}

impl TrainConfig {
    /// The model configuration of [`Self::preset`].
    ///
    /// # Errors
    /// [`OccTrainError::Config`] for an unknown preset.
    pub fn model_config(&self) -> Result<ForecastOccConfig> {
        let mut cfg = match &self.model_toml {
            Some(text) => {
                ForecastOccConfig::from_toml_text(text, Path::new("the run config's model_toml"))
                    .map_err(|e| OccTrainError::Config(e.to_string()))?
            }
            None => ForecastOccConfig::preset(&self.preset).ok_or_else(|| {
                OccTrainError::Config(format!(
                    "unknown preset {:?} (known: {})",
                    self.preset,
                    occ_model::PRESET_NAMES.join(", ")
                ))
            })?,
        };
        match (self.forecaster, &cfg.forecast_head) {
            (None, _)
            | (Some(ForecasterChoice::Transformer), ForecasterConfig::Transformer(_))
            | (Some(ForecasterChoice::Naive), ForecasterConfig::Naive(_)) => {}
            (Some(ForecasterChoice::Naive), ForecasterConfig::Transformer(_)) => {
                let c = cfg.img_neck.total_out_channels();
                cfg.forecast_head = ForecasterConfig::Naive(
                    NaiveForecasterConfig::new()
                        .with_embed_dims(c)
                        .with_proj_dims(self.naive_proj_dims.unwrap_or(c.min(64)))
                        .with_num_context(cfg.num_context())
                        .with_num_future_frames(cfg.num_horizons()),
                );
            }
            (Some(ForecasterChoice::Transformer), ForecasterConfig::Naive(_)) => {
                return Err(OccTrainError::Config(
                    "forecaster = transformer needs a model with a transformer forecaster \
                     (use a preset or model file that has one)"
                        .into(),
                ));
            }
        }
        match self.train_image_encoder {
            Some(train) => cfg.freeze_image_encoder = !train,
            None if self.stage == Stage::Current => cfg.freeze_image_encoder = false,
            None => {}
        }
        Ok(cfg)
    }

    /// The learning-rate schedule.
    pub fn schedule(&self) -> LrSchedule {
        LrSchedule {
            base_lr: self.lr,
            warmup_iters: self.warmup_iters,
            warmup_ratio: self.warmup_ratio,
            step_epochs: self.lr_step_epochs.clone(),
            gamma: self.lr_gamma,
        }
    }

    fn validate(&self) -> Result<()> {
        let bad = |m: &str| Err(OccTrainError::Config(m.to_string()));
        self.check_values()?;
        if self.batch_size == 0 {
            return bad("batch_size must be >= 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr must be positive");
        }
        if self.epochs == 0 && self.max_steps.is_none() {
            return bad("epochs must be >= 1");
        }
        if self.resume && self.overwrite {
            return bad(
                "resume and overwrite exclude each other (--resume continues the run in the \
                 folder, --overwrite deletes it and starts fresh)",
            );
        }
        Ok(())
    }

    /// Checks the numeric settings by meaning (finite, in range); the error names the
    /// `config.json` key and the bad value.
    fn check_values(&self) -> Result<()> {
        let bad = |key: &str, want: &str, got: f64| {
            Err(OccTrainError::Config(format!(
                "{key} must be {want} (got {got})"
            )))
        };
        let positive = |key: &str, v: f64| match v.is_finite() && v > 0.0 {
            true => Ok(()),
            false => bad(key, "finite and > 0", v),
        };
        let non_negative = |key: &str, v: f64| match v.is_finite() && v >= 0.0 {
            true => Ok(()),
            false => bad(key, "finite and >= 0", v),
        };
        let unit = |key: &str, v: f64| match (0.0..=1.0).contains(&v) {
            true => Ok(()),
            false => bad(key, "in [0, 1]", v),
        };
        positive("lr", self.lr)?;
        non_negative("forecast_lr_mult", self.forecast_lr_mult)?;
        positive("lr_gamma", self.lr_gamma)?;
        unit("warmup_ratio", self.warmup_ratio)?;
        if let Some(v) = self.clip_grad_norm
            && !(v.is_finite() && v > 0.0)
        {
            return bad(
                "clip_grad_norm",
                "finite and > 0 (null turns clipping off)",
                v,
            );
        }
        unit("ema_decay", self.ema_decay)?;
        if let Some(v) = self.time_budget_s {
            non_negative("time_budget_s", v)?;
        }
        non_negative("fsa_weight", self.fsa_weight)?;
        non_negative("depth_weight", self.depth_weight)?;
        let a = &self.adamw;
        for (key, v) in [("adamw.beta1", a.beta1), ("adamw.beta2", a.beta2)] {
            if !(0.0..1.0).contains(&v) {
                return bad(key, "in [0, 1)", v);
            }
        }
        positive("adamw.eps", a.eps)?;
        non_negative("adamw.weight_decay", a.weight_decay)?;
        if self.naive_proj_dims == Some(0) {
            return Err(OccTrainError::Config(
                "naive_proj_dims must be positive (got 0)".into(),
            ));
        }
        Ok(())
    }
}

/// Loss values of one step.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LossParts {
    /// Total.
    pub loss: f32,
    /// Alignment (all layers, weighted).
    pub loss_fsa: f32,
    /// Occupancy CE.
    pub loss_occ: f32,
    /// Depth BCE (weighted).
    pub loss_depth: f32,
    /// RMS of the alignment targets (the frozen encoder's features of the future frames;
    /// `None` in stage 1). Near zero means the targets carry no information: see
    /// [`FSA_TARGET_RMS_WARN`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fsa_target_rms: Option<f32>,
}

/// Alignment targets with an RMS below this draw a warning. A randomly initialised image
/// encoder left frozen in eval mode gives neck features of RMS ~7e-4 on the demo set (after
/// stage 1 with the encoder trained: ~1.2); the forecaster then fits the cosine of noise.
pub const FSA_TARGET_RMS_WARN: f32 = 1e-2;

/// One metrics line (`metrics.jsonl`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StepRecord {
    /// Step number (1-based, after the update).
    pub step: u64,
    /// Epoch.
    pub epoch: u64,
    /// Losses.
    #[serde(flatten)]
    pub losses: LossParts,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Base learning rate used.
    pub lr: f64,
    /// Wall-clock seconds of this step (incl. waiting for data).
    pub step_s: f64,
    /// Seconds spent waiting for the loader.
    pub data_wait_s: f64,
    /// Samples per second of this step.
    pub samples_per_s: f64,
}

/// Why training stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// All epochs done.
    Epochs,
    /// `max_steps` reached.
    MaxSteps,
    /// Time budget spent.
    TimeBudget,
}

/// What [`train`] returns.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TrainSummary {
    /// Steps done in total (across resumes).
    pub steps: u64,
    /// Steps done by this call.
    pub steps_this_run: u64,
    /// Epoch at the end.
    pub epoch: u64,
    /// Mean of the last (up to 10) total losses.
    pub final_loss: Option<f32>,
    /// First total loss of this call.
    pub first_loss: Option<f32>,
    /// Mean seconds per step of this call.
    pub mean_step_s: f64,
    /// The last checkpoint.
    pub checkpoint: Option<PathBuf>,
    /// Why it stopped.
    pub stop: StopReason,
    /// Whether it resumed.
    pub resumed_from: Option<PathBuf>,
}

/// Progress reporting hooks (the CLI passes [`BarProgress`], tests [`NoProgress`]).
pub trait TrainProgress {
    /// Called before a run of a multi-run driver ([`crate::demo::demo_training`]) with its name.
    fn phase(&self, _name: &str) {}
    /// Called once with the number of steps planned (if known) and the first step.
    fn start(&self, _total_steps: Option<u64>, _first_step: u64) {}
    /// Called after every step.
    fn step(&self, _record: &StepRecord) {}
    /// Called when a checkpoint was written.
    fn checkpoint(&self, _path: &Path) {}
    /// Called at the end.
    fn finish(&self, _summary: &TrainSummary) {}
}

/// No output.
#[derive(Debug, Default, Clone, Copy)]
pub struct NoProgress;
impl TrainProgress for NoProgress {}

/// An indicatif bar with loss, lr and throughput.
#[derive(Debug)]
pub struct BarProgress {
    bar: indicatif::ProgressBar,
}

impl Default for BarProgress {
    fn default() -> Self {
        let bar = indicatif::ProgressBar::new(0);
        let style = indicatif::ProgressStyle::with_template(
            "{prefix} {spinner} [{elapsed_precise}] {wide_bar} {pos}/{len} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
        bar.set_style(style);
        Self { bar }
    }
}

impl TrainProgress for BarProgress {
    fn phase(&self, name: &str) {
        self.bar.reset();
        self.bar.set_prefix(name.to_string());
    }
    fn start(&self, total: Option<u64>, first: u64) {
        if let Some(t) = total {
            self.bar.set_length(t);
        }
        self.bar.set_position(first);
    }
    fn step(&self, r: &StepRecord) {
        self.bar.set_position(r.step);
        self.bar.set_message(format!(
            "loss {:.4} (occ {:.4} fsa {:.4} depth {:.4}) lr {:.2e} {:.2} samples/s",
            r.losses.loss,
            r.losses.loss_occ,
            r.losses.loss_fsa,
            r.losses.loss_depth,
            r.lr,
            r.samples_per_s
        ));
    }
    fn checkpoint(&self, path: &Path) {
        self.bar.println(format!("checkpoint: {}", path.display()));
    }
    fn finish(&self, s: &TrainSummary) {
        self.bar.finish_with_message(format!(
            "done: {} steps, loss {:?}, {:.3} s/step",
            s.steps, s.final_loss, s.mean_step_s
        ));
    }
}

/// Trains on the train split of the dataset under `data_root`, writing checkpoints,
/// `metrics.jsonl`, `loss.svg` and `config.json` into `run_dir`: nuScenes + Occ3D (see
/// [`DataConfig`]), or SemanticKITTI when `data_root` holds `sequences/` (here or in
/// `dataset/`; [`crate::kitti_data::KittiSource`], one-camera presets).
///
/// # Errors
/// Config, data, checkpoint and I/O errors.
pub fn train(
    config: &TrainConfig,
    data_root: &Path,
    run_dir: &Path,
    progress: &dyn TrainProgress,
) -> Result<TrainSummary> {
    let model_cfg = config.model_config()?;
    let mode = SourceMode {
        with_future: config.stage == Stage::Forecast,
        augment: config.data.augment,
        with_depth: config.data.depth,
        with_labels: true,
    };
    let source: Arc<dyn SampleSource> = if crate::kitti_data::is_kitti_root(data_root) {
        if config.data.depth {
            log::warn!(
                "SemanticKITTI: no LiDAR depth targets are loaded yet, so the depth loss is off"
            );
        }
        Arc::new(crate::kitti_data::KittiSource::open(
            &model_cfg,
            data_root,
            occ_data::kitti::KittiSplit::Train,
            mode,
        )?)
    } else {
        Arc::new(WindowSource::open(
            &model_cfg,
            &config.data,
            data_root,
            occ_data::nuscenes::Split::Train,
            mode,
        )?)
    };
    let data_root = std::fs::canonicalize(data_root).unwrap_or_else(|_| data_root.to_path_buf());
    let config = TrainConfig {
        data_root: Some(data_root),
        ..config.clone()
    };
    train_with_source(&config, source, run_dir, progress)
}

/// Folder of the checkpoints of a run.
pub fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(CHECKPOINT_SUBDIR)
}

/// The training state the loop carries.
pub struct Trainer {
    /// Resolved config.
    pub config: TrainConfig,
    /// Model config.
    pub model_cfg: ForecastOccConfig,
    /// Autodiff device.
    pub device: Device,
    /// Model.
    pub model: ForecastOcc,
    /// Optimizer.
    pub optim: AdamW,
    /// EMA.
    pub ema: Option<Ema>,
    /// Loop state.
    pub state: LoopState,
    /// Class weights of the occupancy CE (from [`TrainConfig::class_weights`] and the
    /// training labels; `None` = unweighted). Set by [`Self::set_class_weights`].
    pub class_weights: Option<Vec<f32>>,
}

impl Trainer {
    /// Computes the class weights of [`TrainConfig::class_weights`] from the current-frame
    /// labels of every sample of `source` (nothing to do for [`ClassWeighting::None`]).
    ///
    /// # Errors
    /// Unreadable labels.
    pub fn set_class_weights(&mut self, source: &dyn SampleSource) -> Result<()> {
        self.class_weights = match self.config.class_weights {
            ClassWeighting::None => None,
            kind => {
                let counts = class_histogram(source, self.model_cfg.head.num_classes)?;
                class_weights(kind, &counts)
            }
        };
        Ok(())
    }

    /// A fresh trainer: seeded model init (materialised immediately so the init is reproducible),
    /// stage-2 initialisation from `init_from`.
    ///
    /// # Errors
    /// Unknown preset, unreadable or unfitting `init_from`.
    pub fn new(config: &TrainConfig) -> Result<Self> {
        config.validate()?;
        let model_cfg = config.model_config()?;
        let device = Device::flex().autodiff();
        device.seed(config.seed);
        let mut model = model_cfg.init(&device);
        let _ = float_entries(&model);
        if let Some(path) = config.init_from.as_ref().filter(|p| {
            // burnpack / PyTorch weights (e.g. the official forecastocc.pth): every weight,
            // forecaster included, into this run's architecture
            crate::weights::sniff(p).is_ok_and(|f| f != crate::weights::WeightsFormat::Checkpoint)
        }) {
            let loaded = crate::weights::load_weights(path, Some(&model_cfg), false, &device)?;
            model = loaded.model;
        } else if let Some(path) = &config.init_from {
            read_side_file(path)?;
            let ckpt = load_checkpoint(path)?;
            let src = if config.init_from_ema {
                ckpt.ema.as_ref().ok_or_else(|| {
                    OccTrainError::checkpoint(path, "init_from_ema but the checkpoint has no EMA")
                })?
            } else {
                &ckpt.model
            };
            let keep = |p: &str| !p.starts_with("forecast_head");
            let (m, report) = load_host(model, src, &device, keep);
            if !report.mismatched.is_empty() || !report.unused.is_empty() {
                return Err(OccTrainError::checkpoint(
                    path,
                    format!(
                        "does not fit preset {}: mismatched {:?}, unknown {:?}",
                        config.preset, report.mismatched, report.unused
                    ),
                ));
            }
            model = m;
        }
        if let Some(path) = &config.init_image_encoder {
            let backbone = std::mem::replace(
                &mut model.img_backbone,
                model_cfg.img_backbone.init(&device),
            );
            model.img_backbone = crate::weights::load_image_backbone(path, backbone)?;
        }
        let groups = vec![ParamGroupRule {
            key: "forecast_head".into(),
            lr_mult: config.forecast_lr_mult,
        }];
        let ema = config
            .ema
            .then(|| Ema::new(&model, config.ema_decay, config.ema_init_updates));
        Ok(Self {
            config: config.clone(),
            model_cfg,
            device,
            model,
            optim: AdamW::new(config.adamw, groups),
            state: LoopState {
                step: 0,
                epoch: 0,
                batch_in_epoch: 0,
                seed: config.seed,
                ema_updates: ema.as_ref().map(|e| e.updates),
                optim_steps: Default::default(),
                samples_seen: 0,
                elapsed_s: 0.0,
            },
            class_weights: None,
            ema,
        })
    }

    /// Replaces model, optimizer, EMA and loop state by a checkpoint's.
    ///
    /// # Errors
    /// A checkpoint that does not fit the model.
    pub fn restore(&mut self, path: &Path, ckpt: &Checkpoint) -> Result<()> {
        let model = self.model.clone();
        let (model, report) = load_host(model, &ckpt.model, &self.device, |_| true);
        let total = float_entries(&model).len();
        if report.applied != total || !report.unused.is_empty() {
            return Err(OccTrainError::checkpoint(
                path,
                format!(
                    "does not fit preset {}: {} of {total} entries applied, unknown {:?}",
                    self.config.preset, report.applied, report.unused
                ),
            ));
        }
        self.model = model;
        self.optim
            .load_host(&ckpt.optim, &ckpt.state.optim_steps, &self.device)
            .ok_or_else(|| OccTrainError::checkpoint(path, "optimizer state incomplete"))?;
        self.ema = match (&ckpt.ema, ckpt.state.ema_updates, self.config.ema) {
            (Some(h), Some(u), true) => {
                Some(Ema::from_host(self.config.ema_decay, u, h, &self.device))
            }
            (_, _, false) => None,
            _ => return Err(OccTrainError::checkpoint(path, "EMA enabled but missing")),
        };
        self.state = ckpt.state.clone();
        Ok(())
    }

    /// The in-memory checkpoint of the current state.
    pub fn snapshot(&self) -> Checkpoint {
        let (optim, steps) = self.optim.to_host();
        let mut state = self.state.clone();
        state.optim_steps = steps;
        state.ema_updates = self.ema.as_ref().map(|e| e.updates);
        Checkpoint {
            state,
            model: host_state(&self.model),
            optim,
            ema: self.ema.as_ref().map(Ema::to_host),
        }
    }

    /// One optimisation step on a host batch; returns the losses, grad norm and lr.
    ///
    /// # Errors
    /// A batch that does not fit the model, or a non-finite loss.
    pub fn train_step(&mut self, batch: &HostBatch) -> Result<(LossParts, f64, f64)> {
        self.device
            .seed(mix(&[self.state.seed, self.state.step, 0xD0]));
        let stage = self.config.stage;
        let mut inputs = collate(&self.model_cfg, batch, stage, &self.device)?;
        inputs.class_weights = self
            .class_weights
            .as_ref()
            .map(|w| Tensor::<1>::from_data(TensorData::new(w.clone(), [w.len()]), &self.device));
        let (total, parts) = compute_losses(&self.model, &self.config, &inputs)?;
        if !parts.loss.is_finite() {
            return Err(OccTrainError::NonFinite {
                step: self.state.step,
                value: parts.loss,
            });
        }
        let grads = total.backward();
        let mut gmap = crate::state::gradients(&self.model, &grads);
        drop(grads);
        let norm = match self.config.clip_grad_norm {
            Some(max) => clip_global_norm(&mut gmap, max),
            None => crate::optim::global_grad_norm(&gmap),
        };
        let lr = self.config.schedule().lr(self.state.step, self.state.epoch);
        let model = self.model.clone();
        let (model, _) = self.optim.step(model, &gmap, lr);
        self.model = model;
        if let Some(ema) = &mut self.ema {
            ema.update(&self.model);
        }
        self.state.step += 1;
        self.state.samples_seen += batch.samples.len() as u64;
        Ok((parts, norm, lr))
    }
}

/// Model input and targets of a batch, on the device.
pub struct BatchTensors {
    /// Model input.
    pub input: ForecastOccInput,
    /// Labels `[(1 + horizons) b, x, y, z]` (stage 1: `[b, ...]`), slot-major.
    pub labels: Tensor<4, Int>,
    /// Depth one-hot `[m, h, w, D]` and foreground `[m, h, w]`, or `None` without LiDAR.
    pub depth: Option<(Tensor<4>, Tensor<3>)>,
    /// When some labels are ignored ([`IGNORE_LABEL`], SemanticKITTI): the 0/1 weights of
    /// `labels` (same shape; ignored voxels carry class 0 in `labels`) and the number of
    /// counted voxels. `None` = every voxel counts (Occ3D).
    pub valid: Option<(Tensor<4>, usize)>,
    /// Class weights `[classes]` of the occupancy CE ([`TrainConfig::class_weights`]), or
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
    let geometry: Vec<SampleGeometry> = batch.samples.iter().map(|s| s.geometry.clone()).collect();
    Ok(BatchTensors {
        input: ForecastOccInput {
            images,
            future_images,
            geometry,
        },
        labels,
        depth,
        valid,
        class_weights: None,
    })
}

fn to_f32(t: &Tensor<1>) -> f32 {
    t.clone().into_scalar::<f32>()
}

/// Forward + losses of a batch: `(total, parts)`.
///
/// # Errors
/// Never at present (kept fallible for future checks).
pub fn compute_losses(
    model: &ForecastOcc,
    train: &TrainConfig,
    batch: &BatchTensors,
) -> Result<(Tensor<1>, LossParts)> {
    let device = batch.input.images.device();
    let zero = || Tensor::<1>::zeros([1], &device);
    let mut target_rms = None;
    let (logits, depth_pred, fsa) = match train.stage {
        Stage::Current => {
            let out = model.forward_current(&batch.input);
            let (logits, depth) = (out.logits, out.depth);
            (logits, depth, None)
        }
        Stage::Forecast => {
            let out = model.forward(&batch.input, ForwardMode::Train);
            let current = out.current_logits.clone().ok_or_else(|| {
                OccTrainError::Config("train forward without current logits".into())
            })?;
            let logits = Tensor::cat(vec![current, out.future_logits.clone()], 0);
            target_rms = out
                .future_targets
                .as_ref()
                .map(|t| to_f32(&t.clone().detach().square().mean().sqrt()));
            let fsa = out.future_targets.as_ref().and_then(|t| {
                fsa_loss(
                    &out.forecast_per_layer,
                    t,
                    train.fsa_variant,
                    train.fsa_weight,
                )
            });
            (logits, out.depth, fsa)
        }
    };
    let occ = match (&batch.class_weights, &batch.valid) {
        (Some(w), valid) => occupancy_ce_weighted(
            logits,
            batch.labels.clone(),
            w.clone(),
            valid.as_ref().map(|(v, _)| v.clone()),
        ),
        (None, None) => occupancy_ce(logits, batch.labels.clone()),
        (None, Some((valid, count))) => {
            occupancy_ce_masked(logits, batch.labels.clone(), valid.clone(), *count)
        }
    };
    let depth = match &batch.depth {
        Some((oh, fg)) => {
            depth_bce(depth_pred, oh.clone(), fg.clone()).mul_scalar(train.depth_weight)
        }
        None => zero(),
    };
    let fsa = fsa.unwrap_or_else(zero);
    let parts = LossParts {
        loss: 0.0,
        loss_fsa: to_f32(&fsa),
        loss_occ: to_f32(&occ),
        loss_depth: to_f32(&depth),
        fsa_target_rms: target_rms,
    };
    let total = occ + depth + fsa;
    let parts = LossParts {
        loss: to_f32(&total),
        ..parts
    };
    Ok((total, parts))
}

/// What a call of [`train_with_source`] wrote, for the clean-up after a failure.
#[derive(Debug, Default)]
struct RunOutputs {
    /// Files this call created (not there before it started).
    created: Vec<PathBuf>,
    /// Whether this call created the checkpoint folder.
    created_ckpt_dir: bool,
    /// Steps recorded in `metrics.jsonl` by this call.
    steps_written: u64,
    /// Checkpoints written by this call.
    checkpoints_written: u64,
}

impl RunOutputs {
    /// Notes `path` as created by this call unless it exists already.
    fn note_new(&mut self, path: &Path) {
        if !path.exists() {
            self.created.push(path.to_path_buf());
        }
    }

    /// After a failure: removes what this call created when it recorded no step and no
    /// checkpoint (files of a previous run are never touched), then the lock (and the folder,
    /// if this call created it and it is empty).
    fn clean_up(self, lock: RunLock, ckpt_dir: &Path) {
        if self.steps_written > 0 || self.checkpoints_written > 0 {
            log::warn!(
                "training failed after {} recorded steps; its files are kept in {}",
                self.steps_written,
                lock.run_dir().display()
            );
            return;
        }
        for p in &self.created {
            let _ = std::fs::remove_file(p);
        }
        if self.created_ckpt_dir {
            let _ = std::fs::remove_dir(ckpt_dir);
        }
        lock.release_and_remove();
    }
}

/// Settings that may differ from the stored run on resume (budget and bookkeeping); the given
/// values are used and recorded.
pub const RESUMABLE_FIELDS: [&str; 9] = [
    "epochs",
    "max_steps",
    "time_budget_s",
    "checkpoint_every",
    "keep_checkpoints",
    "workers",
    "prefetch",
    "resume",
    "overwrite",
];

/// Settings used only by a fresh start (the model and EMA count come from the checkpoint on
/// resume): on resume from a checkpoint the stored values are kept (a different given value is
/// ignored with a warning), so `config.json` says what the run did.
pub const START_ONLY_FIELDS: [&str; 4] = [
    "init_from",
    "init_from_ema",
    "init_image_encoder",
    "ema_init_updates",
];

/// Settings that together define the model; compared through the resolved model config.
const MODEL_FIELDS: [&str; 5] = [
    "preset",
    "model_toml",
    "forecaster",
    "naive_proj_dims",
    "train_image_encoder",
];

/// A JSON value for a mismatch message (long ones shortened).
fn show_value(key: &str, v: &serde_json::Value) -> String {
    if key == "model_toml"
        && let Some(t) = v.as_str()
    {
        return format!("<model TOML, {} lines>", t.lines().count());
    }
    let text = v.to_string();
    if text.chars().count() > 80 {
        format!("{}...", text.chars().take(77).collect::<String>())
    } else {
        text
    }
}

/// `key: stored X, given Y` for every leaf that differs (objects recursively, `a.b` keys).
fn json_differences(
    prefix: &str,
    stored: &serde_json::Value,
    given: &serde_json::Value,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    match (stored, given) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let null = Value::Null;
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                json_differences(
                    &key,
                    a.get(k).unwrap_or(&null),
                    b.get(k).unwrap_or(&null),
                    out,
                );
            }
        }
        _ if stored != given => out.push(format!(
            "{prefix}: stored {}, given {}",
            show_value(prefix, stored),
            show_value(prefix, given)
        )),
        _ => {}
    }
}

/// The disagreements of `given` with the `stored` config of a run being resumed (see
/// [`TrainConfig::resume`]), one `field: stored X, given Y` entry each. `checkpoint_seed` is the
/// seed in the checkpoint being restored.
///
/// # Errors
/// JSON serialization errors (naming `stored_path`).
pub fn resume_mismatches(
    stored: &TrainConfig,
    given: &TrainConfig,
    checkpoint_seed: Option<u64>,
    stored_path: &Path,
) -> Result<Vec<String>> {
    let json = |c: &TrainConfig| {
        serde_json::to_value(c).map_err(|e| OccTrainError::Json {
            path: stored_path.to_path_buf(),
            source: e,
        })
    };
    let (a, b) = (json(stored)?, json(given)?);
    let mut out = Vec::new();
    let null = serde_json::Value::Null;
    for key in a.as_object().into_iter().flat_map(|o| o.keys()) {
        let skip = RESUMABLE_FIELDS.contains(&key.as_str())
            || START_ONLY_FIELDS.contains(&key.as_str())
            || MODEL_FIELDS.contains(&key.as_str())
            || (key == "data_root" && (stored.data_root.is_none() || given.data_root.is_none()));
        if !skip {
            json_differences(key, &a[key], b.get(key).unwrap_or(&null), &mut out);
        }
    }
    // the model: equal when both resolve to the same model config (e.g. a preset name next to
    // an identical model file is fine); otherwise name the settings that differ
    let resolved = |c: &TrainConfig| {
        c.model_config()
            .ok()
            .and_then(|m| serde_json::to_value(m).ok())
    };
    // (under one stage: a different stage is reported as such, not as a different model)
    let given_in_stored_stage = TrainConfig {
        stage: stored.stage,
        ..given.clone()
    };
    let (ma, mb) = (resolved(stored), resolved(&given_in_stored_stage));
    if ma.is_none() || ma != mb {
        let before = out.len();
        for key in MODEL_FIELDS {
            json_differences(key, &a[key], &b[key], &mut out);
        }
        if out.len() == before {
            out.push(match ma {
                None => "model: the stored settings no longer resolve to a model".to_string(),
                Some(_) => "model: the stored settings resolve to a different model now".into(),
            });
        }
    }
    if let Some(seed) = checkpoint_seed
        && seed != given.seed
        && !out.iter().any(|m| m.starts_with("seed:"))
    {
        out.push(format!(
            "seed: stored {seed} (in the checkpoint), given {}",
            given.seed
        ));
    }
    Ok(out)
}

/// The stored config of a run folder: `config.json`, else the side file of `checkpoint`.
fn stored_config(
    run_dir: &Path,
    checkpoint: Option<&Path>,
) -> Result<Option<(PathBuf, TrainConfig)>> {
    let path = run_dir.join(CONFIG_FILE);
    if path.exists() {
        let text = std::fs::read(&path).map_err(|e| OccTrainError::io(&path, e))?;
        let cfg = serde_json::from_slice(&text).map_err(|e| OccTrainError::Json {
            path: path.clone(),
            source: e,
        })?;
        return Ok(Some((path, cfg)));
    }
    let Some(ckpt) = checkpoint else {
        return Ok(None);
    };
    let side = read_side_file(ckpt)?;
    let path = crate::checkpoint::side_path(ckpt);
    let cfg = serde_json::from_value(side.config).map_err(|e| OccTrainError::Json {
        path: path.clone(),
        source: e,
    })?;
    Ok(Some((path, cfg)))
}

/// The model's name for plot titles: the preset, `model file`, and the forecaster override.
fn model_cfg_name(config: &TrainConfig) -> String {
    let base = if config.model_toml.is_some() {
        "model file".to_owned()
    } else {
        config.preset.clone()
    };
    match config.forecaster {
        Some(ForecasterChoice::Naive) => format!("{base}, Naive forecaster"),
        _ => base,
    }
}

/// Trains from any [`SampleSource`] (see [`train`]) into `run_dir`.
///
/// The run folder is locked for the whole call ([`RunLock`]: a second process is refused). A
/// fresh run (no `resume`) into a folder that already holds a run is refused unless
/// `overwrite`; `resume` checks the settings against the stored run ([`resume_mismatches`]).
/// Leftovers of killed writers are removed at the start ([`remove_stale_files`]). A call that
/// fails before it records a step leaves nothing it created behind (a new run folder is
/// removed again); files of a previous run are never removed, except by `overwrite`.
///
/// # Errors
/// As [`train`], and [`OccTrainError::RunExists`], [`OccTrainError::RunLocked`],
/// [`OccTrainError::ResumeMismatch`].
pub fn train_with_source(
    config: &TrainConfig,
    source: Arc<dyn SampleSource>,
    run_dir: &Path,
    progress: &dyn TrainProgress,
) -> Result<TrainSummary> {
    // everything that can be checked without touching the folder
    config.validate()?;
    config.model_config()?;
    if source.is_empty() {
        return Err(OccTrainError::Config(
            "the data source has no samples".into(),
        ));
    }
    let lock = RunLock::acquire(run_dir)?;
    let mut outputs = RunOutputs::default();
    match train_locked(config, source, &lock, progress, &mut outputs) {
        Ok(summary) => Ok(summary),
        Err(e) => {
            outputs.clean_up(lock, &checkpoint_dir(run_dir));
            Err(e)
        }
    }
}

/// [`train_with_source`] with the folder locked.
fn train_locked(
    config: &TrainConfig,
    source: Arc<dyn SampleSource>,
    lock: &RunLock,
    progress: &dyn TrainProgress,
    outputs: &mut RunOutputs,
) -> Result<TrainSummary> {
    let run_dir = lock.run_dir();
    let ckpt_dir = checkpoint_dir(run_dir);
    let previous = describe_run(run_dir)?;
    if let Some(found) = &previous
        && !config.resume
        && !config.overwrite
    {
        return Err(OccTrainError::RunExists {
            path: run_dir.to_path_buf(),
            found: found.clone(),
        });
    }
    remove_stale_files(lock)?;
    let mut config = config.clone();
    let mut resume_from = None;
    if config.resume {
        let latest = latest_checkpoint(&ckpt_dir)?;
        let stored = stored_config(run_dir, latest.as_ref().map(|(p, _)| p.as_path()))?;
        if let Some((stored_path, stored)) = stored {
            let fields = resume_mismatches(
                &stored,
                &config,
                latest.as_ref().map(|(_, c)| c.state.seed),
                &stored_path,
            )?;
            if !fields.is_empty() {
                return Err(OccTrainError::ResumeMismatch {
                    path: stored_path,
                    fields,
                });
            }
            if let Some((path, _)) = &latest {
                let (a, b) = (stored, &mut config);
                let mut ignored = Vec::new();
                if a.init_from != b.init_from {
                    ignored.push(format!("init_from {:?}", b.init_from));
                    b.init_from = a.init_from;
                }
                if a.init_from_ema != b.init_from_ema {
                    ignored.push(format!("init_from_ema {}", b.init_from_ema));
                    b.init_from_ema = a.init_from_ema;
                }
                if a.init_image_encoder != b.init_image_encoder {
                    ignored.push(format!("init_image_encoder {:?}", b.init_image_encoder));
                    b.init_image_encoder = a.init_image_encoder;
                }
                if a.ema_init_updates != b.ema_init_updates {
                    ignored.push(format!("ema_init_updates {}", b.ema_init_updates));
                    b.ema_init_updates = a.ema_init_updates;
                }
                if !ignored.is_empty() {
                    log::warn!(
                        "resume: ignoring {} (used by a fresh start only; the model comes from \
                         {}); config.json keeps the stored values",
                        ignored.join(", "),
                        path.display()
                    );
                }
            }
        }
        if latest.is_none() {
            log::info!(
                "resume: no checkpoint in {}, starting fresh",
                ckpt_dir.display()
            );
        }
        resume_from = latest;
    }
    // build (and on resume restore) the trainer before anything is written or cleared, so a
    // bad init_from or an unfitting checkpoint leaves the folder as it was
    let mut trainer = match &resume_from {
        Some((path, ckpt)) => {
            // the checkpoint replaces every weight: the start-only files are not read again
            let mut t = Trainer::new(&TrainConfig {
                init_from: None,
                init_image_encoder: None,
                ..config.clone()
            })?;
            t.restore(path, ckpt)?;
            t.config.init_from.clone_from(&config.init_from);
            t.config
                .init_image_encoder
                .clone_from(&config.init_image_encoder);
            t
        }
        None => Trainer::new(&config)?,
    };
    trainer.set_class_weights(&*source)?;
    if let Some(w) = &trainer.class_weights {
        log::info!("class weights ({}): {w:?}", config.class_weights.as_str());
    }
    let resumed_from = resume_from.map(|(p, _)| p);
    if config.overwrite && previous.is_some() {
        let removed = clear_run(lock)?;
        log::info!(
            "--overwrite: removed {} files of the previous run in {}",
            removed.len(),
            run_dir.display()
        );
    }
    let config = config;
    let config_path = run_dir.join(CONFIG_FILE);
    let config_json = serde_json::to_value(&config).map_err(|e| OccTrainError::Json {
        path: config_path.clone(),
        source: e,
    })?;
    let cfg_text = serde_json::to_vec_pretty(&config_json).map_err(|e| OccTrainError::Json {
        path: config_path.clone(),
        source: e,
    })?;
    outputs.note_new(&config_path);
    occ_data::atomic::write_atomic(&config_path, &cfg_text)?;
    let metrics_path = run_dir.join(METRICS_FILE);
    outputs.note_new(&metrics_path);
    outputs.created_ckpt_dir = !ckpt_dir.exists();
    truncate_metrics(&metrics_path, trainer.state.step)?;
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .map_err(|e| OccTrainError::io(&metrics_path, e))?;

    let loader_cfg = LoaderConfig {
        batch_size: config.batch_size,
        workers: config.workers,
        prefetch: config.prefetch,
        shuffle: config.shuffle,
    };
    let per_epoch = crate::data::batches_per_epoch(source.len(), config.batch_size) as u64;
    let planned = config.max_steps.map_or(per_epoch * config.epochs, |m| {
        m.min(per_epoch * config.epochs.max(1))
    });
    progress.start(
        Some(planned.max(config.max_steps.unwrap_or(0))),
        trainer.state.step,
    );
    let started = Instant::now();
    let elapsed_before = trainer.state.elapsed_s;
    let first_step = trainer.state.step;
    let mut recent: Vec<f32> = Vec::new();
    let mut first_loss = None;
    let mut warned_targets = false;
    let mut last_ckpt: Option<PathBuf> = resumed_from.clone();
    let mut saved_at = trainer.state.step;
    let mut step_time_sum = 0.0;
    let save =
        |trainer: &mut Trainer, saved_at: &mut u64, outputs: &mut RunOutputs| -> Result<PathBuf> {
            trainer.state.elapsed_s = elapsed_before + started.elapsed().as_secs_f64();
            let p = save_checkpoint(
                &ckpt_dir,
                &trainer.snapshot(),
                &config_json,
                config.keep_checkpoints,
            )?;
            outputs.checkpoints_written += 1;
            *saved_at = trainer.state.step;
            progress.checkpoint(&p);
            Ok(p)
        };
    let stop = 'outer: loop {
        if trainer.state.epoch >= config.epochs {
            break StopReason::Epochs;
        }
        let mut loader = Loader::new(
            Arc::clone(&source),
            loader_cfg,
            config.seed,
            trainer.state.epoch,
            trainer.state.batch_in_epoch as usize,
        );
        let batches_in_epoch = crate::data::batches_per_epoch(source.len(), loader_cfg.batch_size);
        loop {
            if config.max_steps.is_some_and(|m| trainer.state.step >= m) {
                break 'outer StopReason::MaxSteps;
            }
            if config
                .time_budget_s
                .is_some_and(|b| elapsed_before + started.elapsed().as_secs_f64() >= b)
            {
                break 'outer StopReason::TimeBudget;
            }
            let t0 = Instant::now();
            let Some(batch) = loader.next_batch() else {
                break;
            };
            let batch = batch?;
            let wait = t0.elapsed().as_secs_f64();
            let (parts, grad_norm, lr) = trainer.train_step(&batch)?;
            trainer.state.batch_in_epoch += 1;
            if let Some(rms) = parts.fsa_target_rms
                && !warned_targets
                && rms < FSA_TARGET_RMS_WARN
            {
                warned_targets = true;
                log::warn!(
                    "the alignment targets are almost zero (RMS {rms:.1e}): the frozen image \
                     encoder gives no usable features. Initialise from a stage-1 run that \
                     trained the encoder (stage 1 does unless --train-image-encoder false) or \
                     from pretrained weights"
                );
            }
            let step_s = t0.elapsed().as_secs_f64();
            step_time_sum += step_s;
            first_loss.get_or_insert(parts.loss);
            recent.push(parts.loss);
            if recent.len() > 10 {
                recent.remove(0);
            }
            let record = StepRecord {
                step: trainer.state.step,
                epoch: trainer.state.epoch,
                losses: parts,
                grad_norm,
                lr,
                step_s,
                data_wait_s: wait,
                samples_per_s: batch.samples.len() as f64 / step_s.max(1e-9),
            };
            let line = serde_json::to_string(&record).map_err(|e| OccTrainError::Json {
                path: metrics_path.clone(),
                source: e,
            })?;
            writeln!(metrics, "{line}").map_err(|e| OccTrainError::io(&metrics_path, e))?;
            outputs.steps_written += 1;
            progress.step(&record);
            // the last batch of an epoch is saved by the epoch-end save below (as the start
            // of the next epoch); a second save of the same step here would double the write
            let epoch_ends = trainer.state.batch_in_epoch as usize == batches_in_epoch;
            if config.checkpoint_every > 0
                && trainer.state.step % config.checkpoint_every == 0
                && !epoch_ends
            {
                last_ckpt = Some(save(&mut trainer, &mut saved_at, outputs)?);
            }
        }
        drop(loader);
        trainer.state.epoch += 1;
        trainer.state.batch_in_epoch = 0;
        last_ckpt = Some(save(&mut trainer, &mut saved_at, outputs)?);
    };
    if saved_at != trainer.state.step || last_ckpt.is_none() {
        last_ckpt = Some(save(&mut trainer, &mut saved_at, outputs)?);
    }
    metrics
        .flush()
        .map_err(|e| OccTrainError::io(&metrics_path, e))?;
    let title = format!(
        "{} loss, {} ({})",
        match config.stage {
            Stage::Current => "stage 1 (current occupancy)",
            Stage::Forecast => "stage 2 (forecasting)",
        },
        run_dir.file_name().map_or_else(
            || run_dir.display().to_string(),
            |n| n.to_string_lossy().into_owned()
        ),
        model_cfg_name(&config)
    );
    if let Err(e) = crate::plot::plot_metrics(&metrics_path, &run_dir.join(LOSS_PLOT_FILE), &title)
    {
        log::warn!("loss plot failed: {e}");
    }
    if let Some(p) = &last_ckpt
        && !p.is_file()
    {
        return Err(OccTrainError::checkpoint(
            p,
            "the run's last checkpoint vanished before the end of the run",
        ));
    }
    let steps_this_run = trainer.state.step - first_step;
    let summary = TrainSummary {
        steps: trainer.state.step,
        steps_this_run,
        epoch: trainer.state.epoch,
        final_loss: (!recent.is_empty()).then(|| recent.iter().sum::<f32>() / recent.len() as f32),
        first_loss,
        mean_step_s: step_time_sum / steps_this_run.max(1) as f64,
        checkpoint: last_ckpt,
        stop,
        resumed_from,
    };
    progress.finish(&summary);
    Ok(summary)
}

/// Keeps only the metric lines with `step <= keep_until` (a resumed run rewrites the steps after
/// its checkpoint).
fn truncate_metrics(path: &Path, keep_until: u64) -> Result<()> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(OccTrainError::io(path, e)),
    };
    let kept: String = text
        .lines()
        .filter(|l| {
            serde_json::from_str::<serde_json::Value>(l)
                .ok()
                .and_then(|v| v.get("step").and_then(serde_json::Value::as_u64))
                .is_some_and(|s| s <= keep_until)
        })
        .map(|l| format!("{l}\n"))
        .collect();
    occ_data::atomic::write_atomic(path, kept.as_bytes())?;
    Ok(())
}

/// Loads a trained model from a checkpoint (EMA weights if `use_ema` and present).
///
/// # Errors
/// As [`load_trained`].
pub fn load_trained_model(
    checkpoint: &Path,
    use_ema: bool,
    device: &Device,
) -> Result<(ForecastOcc, TrainConfig)> {
    let t = load_trained(checkpoint, use_ema, device)?;
    Ok((t.model, t.config))
}

/// A model loaded by [`load_trained`].
pub struct TrainedModel {
    /// The model (on the requested device).
    pub model: ForecastOcc,
    /// The training config stored beside the checkpoint (rebuilds the model config).
    pub config: TrainConfig,
    /// The loop state of the checkpoint.
    pub state: LoopState,
    /// Whether the EMA weights were loaded.
    pub used_ema: bool,
    /// The checkpoint file loaded (the newest complete one when a folder was given).
    pub checkpoint: PathBuf,
}

/// Loads a trained model from a checkpoint and the `config` of its side JSON: the EMA weights
/// if `use_ema` and the checkpoint has them, else the raw weights. `checkpoint` is a
/// `step-*.ckpt` file, or a run folder or its `checkpoints/` folder: then the newest complete
/// checkpoint that reads back, by the rule of resume ([`latest_checkpoint`]): a `.ckpt`
/// without its `.json` (a killed writer) is never used.
///
/// # Errors
/// Unreadable checkpoint, missing side JSON (an incomplete checkpoint), a folder without a
/// complete checkpoint ([`OccTrainError::NoCheckpoint`]), or a checkpoint that does not fit its
/// config.
pub fn load_trained(checkpoint: &Path, use_ema: bool, device: &Device) -> Result<TrainedModel> {
    if !checkpoint.is_dir() {
        let side = read_side_file(checkpoint)?;
        let ckpt = load_checkpoint(checkpoint)?;
        return build_trained(checkpoint, side, ckpt, use_ema, device);
    }
    let dir = match checkpoint_dir(checkpoint) {
        d if d.is_dir() => d,
        _ => checkpoint.to_path_buf(),
    };
    let mut all = list_checkpoints(&dir)?;
    let mut newest_error = None;
    while let Some((_, path)) = all.pop() {
        let side = read_side_file(&path)?;
        match load_checkpoint(&path) {
            Ok(ckpt) => return build_trained(&path, side, ckpt, use_ema, device),
            Err(e) => {
                log::warn!("skipping unreadable checkpoint: {e}");
                newest_error.get_or_insert(e);
            }
        }
    }
    // complete checkpoints that all fail to read: the newest one's error says why
    Err(newest_error.unwrap_or(OccTrainError::NoCheckpoint { path: dir }))
}

/// The model of a read checkpoint under the config of its side file.
fn build_trained(
    checkpoint: &Path,
    side: crate::checkpoint::SideFile,
    ckpt: Checkpoint,
    use_ema: bool,
    device: &Device,
) -> Result<TrainedModel> {
    let side_path = crate::checkpoint::side_path(checkpoint);
    let config: TrainConfig =
        serde_json::from_value(side.config).map_err(|e| OccTrainError::Json {
            path: side_path,
            source: e,
        })?;
    let model = config.model_config()?.init(device);
    let (src, used_ema) = match (use_ema, &ckpt.ema) {
        (true, Some(e)) => (e, true),
        _ => (&ckpt.model, false),
    };
    let (model, report) = load_host(model, src, device, |_| true);
    let total = float_entries(&model).len();
    if report.applied != total || !report.unused.is_empty() || !report.mismatched.is_empty() {
        return Err(OccTrainError::checkpoint(
            checkpoint,
            format!(
                "does not fit its config: {} of {total} entries applied, mismatched {:?}, \
                 unknown {:?}",
                report.applied, report.mismatched, report.unused
            ),
        ));
    }
    Ok(TrainedModel {
        model,
        config,
        state: ckpt.state,
        used_ema,
        checkpoint: checkpoint.to_path_buf(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn config_round_trips_and_rejects_unknown_fields() {
        let cfg = TrainConfig::default();
        let text = serde_json::to_string(&cfg).expect("ser");
        let back: TrainConfig = serde_json::from_str(&text).expect("de");
        assert_eq!(back, cfg);
        let partial: TrainConfig =
            serde_json::from_str(r#"{"preset": "tiny", "stage": "current", "max_steps": 3}"#)
                .expect("defaults fill the rest");
        assert_eq!(partial.stage, Stage::Current);
        assert_eq!(partial.adamw, AdamWConfig::OFFICIAL);
        let err = serde_json::from_str::<TrainConfig>(r#"{"lerning_rate": 1.0}"#).unwrap_err();
        assert!(err.to_string().contains("unknown field"), "{err}");
        let bad = TrainConfig {
            preset: "nope".into(),
            ..TrainConfig::default()
        };
        assert!(bad.model_config().is_err());
    }

    #[test]
    fn meaningless_numbers_are_rejected_naming_the_key() {
        TrainConfig::default()
            .validate()
            .expect("defaults are valid");
        let d = TrainConfig::default;
        for (cfg, key, shown) in [
            (
                TrainConfig {
                    lr: f64::NAN,
                    ..d()
                },
                "lr",
                "NaN",
            ),
            (
                TrainConfig {
                    lr: f64::INFINITY,
                    ..d()
                },
                "lr",
                "inf",
            ),
            (TrainConfig { lr: 0.0, ..d() }, "lr", "got 0"),
            (
                TrainConfig {
                    clip_grad_norm: Some(-1.0),
                    ..d()
                },
                "clip_grad_norm",
                "got -1",
            ),
            (
                TrainConfig {
                    clip_grad_norm: Some(f64::NAN),
                    ..d()
                },
                "clip_grad_norm",
                "NaN",
            ),
            (
                TrainConfig {
                    ema_decay: 1.5,
                    ..d()
                },
                "ema_decay",
                "got 1.5",
            ),
            (
                TrainConfig {
                    ema_decay: -0.1,
                    ..d()
                },
                "ema_decay",
                "got -0.1",
            ),
            (
                TrainConfig {
                    warmup_ratio: 2.0,
                    ..d()
                },
                "warmup_ratio",
                "got 2",
            ),
            (
                TrainConfig {
                    time_budget_s: Some(f64::NAN),
                    ..d()
                },
                "time_budget_s",
                "NaN",
            ),
            (
                TrainConfig {
                    time_budget_s: Some(-5.0),
                    ..d()
                },
                "time_budget_s",
                "got -5",
            ),
            (
                TrainConfig {
                    lr_gamma: 0.0,
                    ..d()
                },
                "lr_gamma",
                "got 0",
            ),
            (
                TrainConfig {
                    forecast_lr_mult: f64::NAN,
                    ..d()
                },
                "forecast_lr_mult",
                "NaN",
            ),
            (
                TrainConfig {
                    fsa_weight: -1.0,
                    ..d()
                },
                "fsa_weight",
                "got -1",
            ),
            (
                TrainConfig {
                    adamw: AdamWConfig {
                        beta2: 1.0,
                        ..AdamWConfig::OFFICIAL
                    },
                    ..d()
                },
                "adamw.beta2",
                "got 1",
            ),
            (
                TrainConfig {
                    naive_proj_dims: Some(0),
                    ..d()
                },
                "naive_proj_dims",
                "got 0",
            ),
        ] {
            let err = cfg.validate().unwrap_err();
            assert!(matches!(err, OccTrainError::Config(_)), "{err}");
            let msg = err.to_string();
            assert!(msg.contains(key) && msg.contains(shown), "{key}: {msg}");
        }
        // the off and edge values stay valid
        for cfg in [
            TrainConfig {
                clip_grad_norm: None,
                ..d()
            },
            TrainConfig {
                ema_decay: 0.0,
                ..d()
            },
            TrainConfig {
                ema_decay: 1.0,
                ..d()
            },
            TrainConfig {
                time_budget_s: Some(0.0),
                ..d()
            },
        ] {
            cfg.validate().expect("valid");
        }
    }
}
