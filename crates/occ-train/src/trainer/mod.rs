//! The custom training loop for the two official stages (official-spec.md §10) and the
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
//!
//! The configuration ([`config`]), the progress hooks ([`progress`]), batch collation
//! ([`batch`]), the resume checks ([`resume`]) and the loading of trained models ([`trained`])
//! live in their own files of this folder and are re-exported here.

pub mod batch;
pub mod config;
pub mod progress;
pub mod resume;
pub mod trained;

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::prelude::*;
use occ_model::{ForecastOcc, ForecastOccConfig, ForwardMode};

pub use crate::checkpoint::checkpoint_dir;
use crate::checkpoint::{
    CONFIG_FILE, Checkpoint, LOSS_PLOT_FILE, LoopState, METRICS_FILE, RunLock, clear_run,
    describe_run, latest_checkpoint, load_checkpoint, read_side_file, remove_stale_files,
    save_checkpoint,
};
use crate::class_weights::{ClassWeighting, class_histogram, class_weights};
use crate::data::{HostBatch, Loader, LoaderConfig, SampleSource, SourceMode, WindowSource, mix};
use crate::ema::Ema;
use crate::losses::{
    FsaTerms, depth_bce, fsa_loss, image_semantic_ce, occupancy_ce, occupancy_ce_masked,
    occupancy_ce_weighted,
};
use crate::optim::{AdamW, ParamGroupRule, clip_global_norm};
use crate::state::{float_entries, host_state, load_host};
pub use crate::trainer::batch::{BatchTensors, IGNORE_LABEL, collate};
pub use crate::trainer::config::{
    DataConfig, ForecasterChoice, Stage, TrainConfig, resolve_version,
};
pub use crate::trainer::progress::{
    BarProgress, LossParts, NoProgress, StepRecord, StopReason, TrainProgress, TrainSummary,
};
use crate::trainer::resume::stored_config;
pub use crate::trainer::resume::{RESUMABLE_FIELDS, START_ONLY_FIELDS, resume_mismatches};
pub use crate::trainer::trained::{TrainedModel, load_trained, load_trained_model};
use crate::{OccTrainError, Result};

/// Alignment targets with an RMS below this draw a warning. A randomly initialised image
/// encoder left frozen in eval mode gives neck features of RMS ~7e-4 on the demo set (after
/// stage 1 with the encoder trained: ~1.2); the forecaster then fits the cosine of noise.
pub const FSA_TARGET_RMS_WARN: f32 = 1e-2;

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
    // a device this binary cannot run is the first error, before any data or run folder
    config.device.device()?;
    occ_data::places::input_dir(data_root, "the dataset folder")?;
    occ_data::places::output_dir(run_dir, "the run folder")?;
    let model_cfg = config.model_config()?;
    let mode = SourceMode {
        with_future: config.stage == Stage::Forecast,
        augment: config.data.augment,
        with_depth: config.data.depth,
        with_labels: true,
        with_semantics: config.image_semantic_weight > 0.0,
    };
    let source: Arc<dyn SampleSource> = if crate::kitti_data::is_kitti_root(data_root) {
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
        let device = config.device.device()?.autodiff();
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

    /// One optimisation step on a host batch ([`Self::gradients`], then
    /// [`Self::apply_gradients`]); returns the losses, grad norm and lr.
    ///
    /// # Errors
    /// A batch that does not fit the model, or a non-finite loss.
    pub fn train_step(&mut self, batch: &HostBatch) -> Result<(LossParts, f64, f64)> {
        let (parts, grads) = self.gradients(batch)?;
        let (norm, lr) = self.apply_gradients(grads, batch.samples.len());
        Ok((parts, norm, lr))
    }

    /// The forward, the losses and the backward of one step on a host batch: the losses and
    /// the gradient of every parameter that has one, by path (what [`Self::apply_gradients`]
    /// takes). Train-mode BatchNorm statistics move, as in any training forward.
    ///
    /// # Errors
    /// A batch that does not fit the model, or a non-finite loss.
    pub fn gradients(
        &mut self,
        batch: &HostBatch,
    ) -> Result<(LossParts, BTreeMap<String, Tensor<1>>)> {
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
        Ok((parts, crate::state::gradients(&self.model, &grads)))
    }

    /// The rest of a step: global-norm clipping, the AdamW update at this step's learning
    /// rate, the EMA, the step count (`samples` = the batch size). Returns the gradient norm
    /// before clipping and the learning rate.
    pub fn apply_gradients(
        &mut self,
        mut grads: BTreeMap<String, Tensor<1>>,
        samples: usize,
    ) -> (f64, f64) {
        let norm = match self.config.clip_grad_norm {
            Some(max) => clip_global_norm(&mut grads, max),
            None => crate::optim::global_grad_norm(&grads),
        };
        let lr = self.config.schedule().lr(self.state.step, self.state.epoch);
        let model = self.model.clone();
        let (model, _) = self.optim.step(model, &grads, lr);
        self.model = model;
        if let Some(ema) = &mut self.ema {
            ema.update(&self.model);
        }
        self.state.step += 1;
        self.state.samples_seen += samples as u64;
        (norm, lr)
    }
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
    let mut semantic = None;
    let (logits, depth_pred, fsa) = match train.stage {
        Stage::Current => {
            let out = model.forward_current(&batch.input);
            if train.image_semantic_weight > 0.0 {
                let head = model.image_semantic_head.as_ref().ok_or_else(|| {
                    OccTrainError::Config(
                        "image_semantic_weight > 0 needs a model with image_semantic_head".into(),
                    )
                })?;
                let (targets, fg) = batch.semantics.clone().ok_or_else(|| {
                    OccTrainError::Config(
                        "image_semantic_weight > 0 needs per-pixel semantic targets (a nuScenes \
                         + Occ3D set; SemanticKITTI has none)"
                            .into(),
                    )
                })?;
                let ce = image_semantic_ce(head.forward(out.context), targets, fg);
                semantic = Some(ce.mul_scalar(train.image_semantic_weight));
            }
            (out.logits, out.depth, None)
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
                    FsaTerms {
                        regression: train.fsa_regression,
                        cosine: train.fsa_cosine,
                    },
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
    let loss_semantic = semantic.as_ref().map(to_f32);
    let parts = LossParts {
        loss: 0.0,
        loss_fsa: to_f32(&fsa),
        loss_occ: to_f32(&occ),
        loss_depth: to_f32(&depth),
        loss_semantic,
        fsa_target_rms: target_rms,
    };
    // the task loss off (an ablation): logged above, not trained on
    let task = if train.task_loss { occ } else { zero() };
    let total = match semantic {
        Some(sem) => task + depth + fsa + sem,
        None => task + depth + fsa,
    };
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
            if let Some(signal) = crate::interrupt::requested() {
                log::warn!(
                    "{signal}: saving a checkpoint of step {} and stopping",
                    trainer.state.step
                );
                break 'outer StopReason::Interrupted;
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
