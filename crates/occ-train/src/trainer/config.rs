//! The training configuration (official-spec.md §10 recipe, as the defaults): [`TrainConfig`]
//! (serde, explicit defaults, `deny_unknown_fields`) with its dataset settings [`DataConfig`]
//! (from [`crate::data_config`]) and the [`Stage`] and [`ForecasterChoice`] choices.

use std::path::{Path, PathBuf};

use occ_model::ForecastOccConfig;
use occ_model::forecast::{ForecasterConfig, NaiveForecasterConfig, PdcastConfig};

use crate::class_weights::ClassWeighting;
pub use crate::data_config::{DataConfig, resolve_version};
use crate::ema::EMA_DECAY;
use crate::losses::{DEPTH_LOSS_WEIGHT, FSA_LAYER_WEIGHT, FsaVariant};
use crate::optim::{AdamWConfig, LrSchedule};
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
    /// PDCast (reconstructed) ([`occ_model::forecast::PdcastConfig`]): the spec's design at the
    /// model's neck width (at most 256), 8 heads, 6 blocks per horizon, windows of 7 tokens (or
    /// the feature map's smaller side).
    Pdcast,
}

/// [`ForecasterChoice::Pdcast`] for `cfg`: the reconstruction's defaults at the model's neck
/// width (the width of the stacks capped at the spec's 256) and a window no larger than the
/// feature map.
fn pdcast_for(cfg: &ForecastOccConfig) -> PdcastConfig {
    let c = cfg.img_neck.total_out_channels();
    let defaults = PdcastConfig::new();
    let v = &cfg.img_view_transformer;
    let [h, w] = v.image_size.map(|s| s / v.downsample.max(1));
    let width = c.min(defaults.width);
    let heads = if width.is_multiple_of(defaults.num_heads) {
        defaults.num_heads
    } else {
        1
    };
    let window = defaults.window.min(h.min(w)).max(1);
    defaults
        .with_embed_dims(c)
        .with_width(width)
        .with_num_heads(heads)
        .with_window(window)
        .with_num_context(cfg.num_context())
        .with_num_future_frames(cfg.num_horizons())
}

/// Everything [`train`](crate::trainer::train) needs; serde with explicit defaults and
/// `deny_unknown_fields`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Model preset ([`occ_model::PRESET_NAMES`]); ignored when `model_toml` is set.
    pub preset: String,
    /// A model file inline (the TOML text of a `configs/*.toml` file, read by
    /// [`ForecastOccConfig::from_toml_str`]); overrides `preset`. Stored as text so the run's
    /// `config.json` and every checkpoint rebuild the same model without the file.
    pub model_toml: Option<String>,
    /// Replace the preset's forecaster (`None` = keep it). `naive` is the paper's Naive baseline,
    /// `pdcast` PDCast (reconstructed).
    pub forecaster: Option<ForecasterChoice>,
    /// Naive forecaster: projected width per frame (`None` = min(64, neck width)).
    pub naive_proj_dims: Option<usize>,
    /// Stage.
    pub stage: Stage,
    /// Stage-1 checkpoint to initialise stage 2 from (everything but `forecast_head`).
    #[serde(with = "occ_core::path_serde::option")]
    pub init_from: Option<PathBuf>,
    /// Initialise from the EMA weights of `init_from` instead of the raw ones.
    pub init_from_ema: bool,
    /// Image-backbone weights to start from (after `init_from`): timm's `tf_efficientnet_b3`
    /// ImageNet `.pth` (mapped as `import --kind timm-effnet-b3` does) or the backbone burnpack
    /// that import writes. The official recipe's stage 1 starts from them.
    #[serde(with = "occ_core::path_serde::option")]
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
    /// Alignment weight per decoder layer (official 30); 0 turns the alignment loss off (the
    /// paper's "task loss only" ablation).
    pub fsa_weight: f64,
    /// The alignment loss's regression term (smooth-L1 / Huber; official: on).
    pub fsa_regression: bool,
    /// The alignment loss's cosine term (official: on).
    pub fsa_cosine: bool,
    /// The task loss, the occupancy cross-entropy (official: on). Off in stage 2 is the paper's
    /// "alignment loss only" ablation; it is still computed and logged, but not trained on.
    pub task_loss: bool,
    /// Depth-loss weight (official 0.05).
    pub depth_weight: f64,
    /// Weight of the image semantic loss ([`crate::losses::image_semantic_ce`]: the model's
    /// `image_semantic_head` on the current frame's context features against the LiDAR
    /// points' Occ3D classes). Not official: 0 (the default) turns it off; above 0 it needs a
    /// model with `image_semantic_head = true`, stage 1 and a nuScenes + Occ3D set.
    pub image_semantic_weight: f64,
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
    /// bookkeeping ones ([`RESUMABLE_FIELDS`](crate::trainer::resume::RESUMABLE_FIELDS));
    /// [`START_ONLY_FIELDS`](crate::trainer::resume::START_ONLY_FIELDS) keep their stored values.
    pub resume: bool,
    /// Start fresh in a run folder that already holds a run, deleting that run's files
    /// ([`crate::checkpoint::clear_run`]). Without it (and without `resume`) such a folder is
    /// refused. Excludes `resume`.
    pub overwrite: bool,
    /// The dataset root of the run: recorded by [`train`](crate::trainer::train) (its
    /// `data_root` argument replaces this field) and checked on resume.
    /// [`train_with_source`](crate::trainer::train_with_source) writes it as given.
    #[serde(with = "occ_core::path_serde::option")]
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
    /// [`ForecastOcc::forward`](occ_model::ForecastOcc::forward), which encodes all frames in
    /// one batch, so train-mode BatchNorm statistics are pooled over the context and future
    /// frames there.
    pub train_image_encoder: Option<bool>,
    /// Where it trains ([`occ_model::device`]): `cpu` (default) or a wgpu adapter (`gpu`,
    /// `gpu:N`, `gpu-cpu`; the cargo feature `gpu`). A run may continue on another device.
    #[serde(default)]
    pub device: occ_model::DeviceChoice,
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
            fsa_regression: true,
            fsa_cosine: true,
            task_loss: true,
            depth_weight: DEPTH_LOSS_WEIGHT,
            image_semantic_weight: 0.0,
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
            device: occ_model::DeviceChoice::Cpu,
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
            | (Some(ForecasterChoice::Naive), ForecasterConfig::Naive(_))
            | (Some(ForecasterChoice::Pdcast), ForecasterConfig::Pdcast(_)) => {}
            (Some(ForecasterChoice::Naive), _) => {
                let c = cfg.img_neck.total_out_channels();
                cfg.forecast_head = ForecasterConfig::Naive(
                    NaiveForecasterConfig::new()
                        .with_embed_dims(c)
                        .with_proj_dims(self.naive_proj_dims.unwrap_or(c.min(64)))
                        .with_num_context(cfg.num_context())
                        .with_num_future_frames(cfg.num_horizons()),
                );
            }
            (Some(ForecasterChoice::Pdcast), _) => {
                cfg.forecast_head = ForecasterConfig::Pdcast(pdcast_for(&cfg));
            }
            (Some(ForecasterChoice::Transformer), _) => {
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

    pub(crate) fn validate(&self) -> Result<()> {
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
        if self.image_semantic_weight > 0.0 {
            if self.stage != Stage::Current {
                return bad(
                    "image_semantic_weight is a stage-1 loss (stage 2 keeps the image encoder \
                     frozen); set it to 0 for stage 2",
                );
            }
            if !self.model_config()?.image_semantic_head {
                return bad(
                    "image_semantic_weight > 0 needs a model with image_semantic_head = true",
                );
            }
        }
        if !self.fsa_regression && !self.fsa_cosine && self.fsa_weight > 0.0 {
            return bad(
                "fsa_regression and fsa_cosine are both off: set fsa_weight to 0 to turn the \
                 alignment loss off",
            );
        }
        if !self.task_loss && (self.stage == Stage::Current || self.fsa_weight == 0.0) {
            return bad(
                "task_loss off leaves nothing to train: stage 1 has no other main loss, and \
                 stage 2 then needs the alignment loss (fsa_weight > 0)",
            );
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
        non_negative("image_semantic_weight", self.image_semantic_weight)?;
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
