//! `forecastocc train` and `forecastocc predict`: thin drivers over `occ_train::train` and
//! `occ_train::predict` (recipe: official-spec.md §10;
//! prediction layout: `occ_eval::predictions`).

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use occ_data::nuscenes::Split;
use occ_train::class_weights::ClassWeighting;
use occ_train::losses::FsaVariant;
use occ_train::trainer::BarProgress;
use occ_train::{
    Architecture, ForecasterChoice, PredictMethod, PredictOptions, Stage, StopReason, TrainConfig,
};

use crate::bench_cmd::KernelsArg;
use crate::commands::progress_bar;

/// Training stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum StageArg {
    /// Stage 1: the current-occupancy model (encoder, view transformer, 3D encoder, head; CE +
    /// depth on the current frame). Train this first.
    Current,
    /// Stage 2: ForecastOcc (alignment x30 + CE on current and +1/+2/+3 s + depth x0.05);
    /// pass the stage-1 checkpoint with --init-from.
    Forecast,
}

/// Forecaster override.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ForecasterArg {
    /// The ForecastingModule (the preset's).
    Transformer,
    /// The paper's Naive convolutional baseline.
    Naive,
    /// PDCast (reconstructed): the paper's second baseline rebuilt from
    /// shared/spec/pdcast-reconstructed.md (PDcast's method section was not readable): the four
    /// frames merged per pixel, then per horizon six Swin blocks (windowed self-attention).
    Pdcast,
}

/// Alignment-loss variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum FsaArg {
    /// Released code: smooth-L1 (beta 1) + per-camera cosine.
    Official,
    /// Paper: Huber (delta 2) on the norm of the difference + cosine.
    Paper,
}

/// Class weights of the occupancy cross-entropy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ClassWeightsArg {
    /// Every voxel counts the same (official ForecastOcc).
    None,
    /// BEVDet's class balance: 1 / ln(count + 0.001) from the training labels.
    InverseLog,
    /// count^-1/2 from the training labels, mean voxel weight 1 (strong; for short runs).
    InverseSqrt,
}

/// A nuScenes split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PredictSplit {
    /// train (mini_train for v1.0-mini).
    Train,
    /// val (every non-train scene; scene-0103 and scene-0916 of the synthetic mini set).
    Val,
}

/// Arguments of `forecastocc train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Model file (TOML, like configs/tiny.toml); its text is stored in the run's config so
    /// checkpoints rebuild the model without it. Default: --preset.
    #[arg(long, value_name = "FILE.toml", conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// Model preset: tiny (CPU), demo (CPU, the whole Occ3D volume at 2 m), official_nuscenes,
    /// official_compat, paper_nuscenes, pdcast_nuscenes, kitti_mono, kitti_mono_tiny.
    #[arg(long)]
    pub preset: Option<String>,
    /// Start from a training config JSON (a run's config.json); the flags below override it.
    #[arg(long, value_name = "FILE.json")]
    pub train_config: Option<PathBuf>,
    /// Dataset root, trained on its train split: nuScenes (the folder holding `v1.0-*` and
    /// Occ3D `gts/`), or SemanticKITTI (the folder holding `sequences/`, or its parent with
    /// `dataset/`; one-camera presets kitti_mono / kitti_mono_tiny).
    #[arg(long)]
    pub data: PathBuf,
    /// Run folder: checkpoints/, metrics.jsonl, loss.svg, config.json.
    #[arg(long)]
    pub run: PathBuf,
    /// Training stage (default: forecast).
    #[arg(long, value_enum)]
    pub stage: Option<StageArg>,
    /// Weights to start from, recognised by content: a stage-1 training checkpoint (every
    /// weight but the forecaster), or a burnpack / PyTorch file such as the official
    /// `forecastocc.pth` (every weight, forecaster included, into this run's --preset /
    /// --config, with the strict key check of `import`).
    #[arg(long, value_name = "WEIGHTS")]
    pub init_from: Option<PathBuf>,
    /// Initialise from the EMA weights of --init-from instead of the raw ones.
    #[arg(long)]
    pub init_from_ema: bool,
    /// Image-backbone weights to start from: timm's `tf_efficientnet_b3` ImageNet `.pth`
    /// (the official recipe's starting point for stage 1) or the backbone `.bpk` that
    /// `import --kind timm-effnet-b3` writes.
    #[arg(long, value_name = "WEIGHTS")]
    pub init_image_encoder: Option<PathBuf>,
    /// Stop after this many seconds of training (across resumes; checked between steps).
    #[arg(long, value_name = "SECS", value_parser = finite_non_negative, allow_hyphen_values = true)]
    pub budget: Option<f64>,
    /// Continue from the run folder's latest complete checkpoint (model, optimizer, EMA, step,
    /// data order); starts fresh when there is none. The settings must match the run's
    /// config.json (seed, preset or model file, data, stage, optimizer, ...); only the budget
    /// and bookkeeping may change (--max-steps, --epochs, --budget, --checkpoint-every,
    /// --workers), and a different --init-from is ignored.
    #[arg(long, conflicts_with = "overwrite")]
    pub resume: bool,
    /// Replace the run already in --run: first delete the files a run writes there
    /// (checkpoints/step-*.ckpt and .json, config.json, metrics.jsonl, loss.svg, temporaries;
    /// other files are kept), then train from scratch. Without --overwrite or --resume, a
    /// folder that holds a run is refused.
    #[arg(long)]
    pub overwrite: bool,
    /// Stop after this many optimizer steps (all epochs counted).
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Epochs (official 12).
    #[arg(long)]
    pub epochs: Option<u64>,
    /// Base learning rate (official 1e-5).
    #[arg(long, value_parser = finite_positive, allow_hyphen_values = true)]
    pub lr: Option<f64>,
    /// Learning-rate multiplier of the forecaster (official 100).
    #[arg(long, value_parser = finite_non_negative, allow_hyphen_values = true)]
    pub forecast_lr_mult: Option<f64>,
    /// Linear warmup iterations (official 200).
    #[arg(long)]
    pub warmup: Option<u64>,
    /// Replace the preset's forecaster (naive = the paper's Naive baseline, pdcast = PDCast
    /// (reconstructed)).
    #[arg(long, value_enum)]
    pub forecaster: Option<ForecasterArg>,
    /// Alignment-loss variant.
    #[arg(long, value_enum)]
    pub fsa: Option<FsaArg>,
    /// Alignment-loss weight per decoder layer (official 30); 0 turns the alignment loss off
    /// (the paper's "task loss only" ablation).
    #[arg(long, value_name = "W", value_parser = finite_non_negative, allow_hyphen_values = true)]
    pub fsa_weight: Option<f64>,
    /// Class weights of the occupancy CE, computed from the current-frame labels of the
    /// training split at the start (official: none).
    #[arg(long, value_enum)]
    pub class_weights: Option<ClassWeightsArg>,
    /// Official camera indices fed to the model, comma separated (0 CAM_FRONT_LEFT, 1
    /// CAM_FRONT, 2 CAM_FRONT_RIGHT, 3 CAM_BACK_LEFT, 4 CAM_BACK, 5 CAM_BACK_RIGHT). Default:
    /// the first as many as the preset has.
    #[arg(long, value_delimiter = ',')]
    pub cams: Option<Vec<usize>>,
    /// Samples per batch (official 1 per GPU).
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Data-loader worker threads (at most 256).
    #[arg(long, value_parser = worker_count)]
    pub workers: Option<usize>,
    /// Checkpoint every N steps (0 = at epoch ends and at the end only).
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// Run seed (model init, data order, augmentation, dropout).
    #[arg(long)]
    pub seed: Option<u64>,
    /// No random image augmentation.
    #[arg(long)]
    pub no_augment: bool,
    /// No LiDAR depth supervision.
    #[arg(long)]
    pub no_depth: bool,
    /// No EMA of the weights.
    #[arg(long)]
    pub no_ema: bool,
    /// The task loss, the occupancy cross-entropy (default true). `false` in stage 2 with the
    /// alignment loss on is the paper's "alignment loss only" ablation (the CE is still
    /// logged); `--fsa-weight 0` is "task loss only".
    #[arg(long, value_name = "BOOL")]
    pub task_loss: Option<bool>,
    /// The alignment loss's regression term, smooth-L1 (official) or Huber (--fsa paper)
    /// (default true; the paper's ablation of the loss components).
    #[arg(long, value_name = "BOOL")]
    pub fsa_regression: Option<bool>,
    /// The alignment loss's cosine term (default true).
    #[arg(long, value_name = "BOOL")]
    pub fsa_cosine: Option<bool>,
    /// Train (true) or freeze (false) the image encoder. Default: trained in stage `current`,
    /// frozen in stage `forecast` (the official recipe).
    #[arg(long, value_name = "BOOL")]
    pub train_image_encoder: Option<bool>,
    /// Where to train: cpu (default), gpu, gpu:N or gpu-cpu.
    #[arg(long, value_name = "DEVICE", long_help = crate::DEVICE_HELP)]
    pub device: Option<occ_model::DeviceChoice>,
}

/// Most loader threads a `--workers` flag may ask for (each holds decoded samples in memory).
const MAX_WORKERS: usize = 256;

/// A `--workers` value: `0..=MAX_WORKERS` (a typo like 100000 would spawn that many threads).
fn worker_count(s: &str) -> Result<usize, String> {
    let v: usize = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a count: {e}"))?;
    if v <= MAX_WORKERS {
        Ok(v)
    } else {
        Err(format!("at most {MAX_WORKERS} loader threads (got {v})"))
    }
}

/// A number flag that must be finite and `>= 0` (checked here so that the message names the
/// flag, not the `config.json` key it sets).
pub(crate) fn finite_non_negative(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a finite number >= 0 (got {v})"))
    }
}

/// A number flag that must be finite and `> 0`.
pub(crate) fn finite_positive(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|e| format!("{s:?} is not a number: {e}"))?;
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be a finite number > 0 (got {v})"))
    }
}

/// Arguments of `forecastocc predict`.
#[derive(Debug, Args)]
pub struct PredictArgs {
    /// Model weights, recognised by content: a training checkpoint
    /// (`RUN/checkpoints/step-*.ckpt` with its `.json`, or a run folder: its newest complete
    /// checkpoint), a burnpack file from `forecastocc import`, or a PyTorch `.pth` such as the
    /// official `forecastocc.pth` (imported in memory with the strict key check). Burnpack and
    /// PyTorch files need --preset or --config.
    #[arg(long, visible_alias = "checkpoint", value_name = "WEIGHTS")]
    pub weights: PathBuf,
    /// Architecture of a burnpack or PyTorch file (e.g. official_nuscenes; a training
    /// checkpoint carries its own).
    #[arg(long, conflicts_with = "config")]
    pub preset: Option<String>,
    /// TOML model file naming the architecture of a burnpack or PyTorch file.
    #[arg(long, value_name = "MODEL.toml")]
    pub config: Option<PathBuf>,
    /// Reproduce the official code's horizon lifting (official-spec.md §1.7: only the +1 s
    /// forecast is lifted, +2 s and +3 s see zero volumes), to match the paper's released
    /// numbers; the default lifts every horizon. predict.json records which was used.
    #[arg(long)]
    pub compat: bool,
    /// Dataset root: nuScenes (the folder holding `v1.0-*`) or SemanticKITTI (holding
    /// `sequences/`; predictions go to `<SS>/<FFFFFF>.npz`, (3, 256, 256, 32)).
    #[arg(long)]
    pub data: PathBuf,
    /// Split whose official forecasting windows are predicted.
    #[arg(long, value_enum, default_value_t = PredictSplit::Val)]
    pub split: PredictSplit,
    /// Only the window whose current keyframe is this sample token (SemanticKITTI: `SS/FFFFFF`).
    #[arg(long, value_name = "TOKEN")]
    pub sample: Option<String>,
    /// Output folder: `<sample_token>.npz` with `semantics`, uint8 (3, 200, 200, 16) for
    /// +1/+2/+3 s in Occ3D [x][y][z] order (what `forecastocc eval` reads), `predict.json`
    /// (timings) and `png/<sample_token>.png` pictures (see --pngs).
    #[arg(long)]
    pub out: PathBuf,
    /// Write the copy-current baseline instead: the model's current-frame prediction repeated
    /// for all three horizons.
    #[arg(long)]
    pub copy_current: bool,
    /// Use the raw weights instead of the EMA weights.
    #[arg(long)]
    pub no_ema: bool,
    /// Data-loader worker threads (at most 256).
    #[arg(long, default_value_t = 1, value_parser = worker_count)]
    pub workers: usize,
    /// Streaming inference: windows in scene order reuse the encoded images of the frames they
    /// share, so each encodes only its newest frame (what `forecastocc stream` sets).
    #[arg(long, conflicts_with = "copy_current")]
    pub streaming: bool,
    /// Windows that also get a picture in `png/` (the six cameras at t, the ground truth when
    /// the split has labels, and the prediction at +1/+2/+3 s, top-down), evenly spaced over
    /// the split; 0 = none. With --sample, that window.
    #[arg(long, default_value_t = 4, value_name = "N")]
    pub pngs: usize,
    /// What runs the model on the CPU: the compiled engine (fast: folded kernels, Winograd 3D
    /// convolutions; direct: without Winograd) or burn's stock ops. Recorded in predict.json.
    #[arg(long, value_enum, default_value_t = KernelsArg::Fast)]
    pub kernels: KernelsArg,
    /// Where to run: cpu (default; the CPU kernels), gpu, gpu:N or gpu-cpu (burn's stock ops).
    /// Recorded in predict.json.
    #[arg(long, default_value = "cpu", value_name = "DEVICE", long_help = crate::DEVICE_HELP)]
    pub device: occ_model::DeviceChoice,
    /// Float precision of the weights and the arithmetic: f32 (default, as the official model),
    /// or f16 / bf16 on a GPU kind (`--device gpu`, `gpu:N`, `gpu-cpu`) whose adapter has that
    /// arithmetic; docs/gpu.md, "GPUs (wgpu)", gives the error measured against f32. Recorded in
    /// predict.json.
    #[arg(long, default_value = "f32", value_name = "PRECISION")]
    pub precision: occ_model::Precision,
    /// Continue a prediction stopped by SIGTERM or SIGINT (exit status 75) or killed: the
    /// windows already written to `OUT.partial` are kept and skipped. The other options must be
    /// the ones it was started with. Without --resume a left-over `OUT.partial` is discarded.
    #[arg(long)]
    pub resume: bool,
}

/// The training config of `args`: `--train-config` (or the defaults), then every flag given.
///
/// # Errors
/// An unreadable `--train-config` or `--config` file.
pub fn train_config(args: &TrainArgs) -> anyhow::Result<TrainConfig> {
    let mut cfg = match &args.train_config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            serde_json::from_str::<TrainConfig>(&text)
                .with_context(|| format!("parsing the training config {}", path.display()))?
        }
        None => TrainConfig::default(),
    };
    if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the model file {}", path.display()))?;
        // the error names the file (and key and line)
        occ_model::ForecastOccConfig::from_toml_text(&text, path)?;
        cfg.model_toml = Some(text);
    }
    if let Some(p) = &args.preset {
        cfg.preset = p.clone();
        cfg.model_toml = None;
    }
    if let Some(s) = args.stage {
        cfg.stage = match s {
            StageArg::Current => Stage::Current,
            StageArg::Forecast => Stage::Forecast,
        };
    }
    if let Some(p) = &args.init_from {
        cfg.init_from = Some(p.clone());
    }
    cfg.init_from_ema |= args.init_from_ema;
    if let Some(p) = &args.init_image_encoder {
        cfg.init_image_encoder = Some(p.clone());
    }
    if args.budget.is_some() {
        cfg.time_budget_s = args.budget;
    }
    cfg.resume |= args.resume;
    // only ever from the flag: a stored config.json must not delete a run; and the flag
    // means a fresh start even when --train-config came from a resumed run
    cfg.overwrite = args.overwrite;
    cfg.resume &= !args.overwrite;
    if args.max_steps.is_some() {
        cfg.max_steps = args.max_steps;
    }
    macro_rules! set {
        ($($field:ident = $arg:expr),* $(,)?) => {$(if let Some(v) = $arg { cfg.$field = v; })*};
    }
    set!(
        epochs = args.epochs,
        lr = args.lr,
        forecast_lr_mult = args.forecast_lr_mult,
        warmup_iters = args.warmup,
        batch_size = args.batch_size,
        workers = args.workers,
        checkpoint_every = args.checkpoint_every,
        seed = args.seed,
    );
    if let Some(f) = args.forecaster {
        cfg.forecaster = Some(match f {
            ForecasterArg::Transformer => ForecasterChoice::Transformer,
            ForecasterArg::Naive => ForecasterChoice::Naive,
            ForecasterArg::Pdcast => ForecasterChoice::Pdcast,
        });
    }
    if let Some(f) = args.fsa {
        cfg.fsa_variant = match f {
            FsaArg::Official => FsaVariant::Official,
            FsaArg::Paper => FsaVariant::Paper,
        };
    }
    if let Some(w) = args.class_weights {
        cfg.class_weights = match w {
            ClassWeightsArg::None => ClassWeighting::None,
            ClassWeightsArg::InverseLog => ClassWeighting::InverseLog,
            ClassWeightsArg::InverseSqrt => ClassWeighting::InverseSqrt,
        };
    }
    if let Some(c) = &args.cams {
        cfg.data.cams = Some(c.clone());
    }
    cfg.data.augment &= !args.no_augment;
    cfg.data.depth &= !args.no_depth;
    cfg.ema &= !args.no_ema;
    if let Some(w) = args.fsa_weight {
        cfg.fsa_weight = w;
    }
    if let Some(on) = args.task_loss {
        cfg.task_loss = on;
    }
    if let Some(on) = args.fsa_regression {
        cfg.fsa_regression = on;
    }
    if let Some(on) = args.fsa_cosine {
        cfg.fsa_cosine = on;
    }
    if args.train_image_encoder.is_some() {
        cfg.train_image_encoder = args.train_image_encoder;
    }
    if let Some(d) = args.device {
        cfg.device = d;
    }
    Ok(cfg)
}

/// Runs `forecastocc train`.
///
/// # Errors
/// Config, data, training and checkpoint errors.
pub fn train(args: &TrainArgs) -> anyhow::Result<()> {
    let cfg = train_config(args)?;
    occ_train::interrupt::install().context("installing the SIGTERM/SIGINT handlers")?;
    let summary = occ_train::train(&cfg, &args.data, &args.run, &BarProgress::default())
        .with_context(|| format!("training into {}", args.run.display()))?;
    let fmt = |l: Option<f32>| l.map_or_else(|| "-".into(), |v| format!("{v:.4}"));
    println!(
        "{} steps ({} this run, {:?}), loss {} -> {}, {:.3} s/step",
        summary.steps,
        summary.steps_this_run,
        summary.stop,
        fmt(summary.first_loss),
        fmt(summary.final_loss),
        summary.mean_step_s
    );
    if let Some(c) = &summary.checkpoint {
        println!("checkpoint: {}", c.display());
    }
    println!("loss curves: {}", args.run.join("loss.svg").display());
    if summary.stop == StopReason::Interrupted {
        return Err(Interrupted {
            signal: occ_train::interrupt::requested().unwrap_or("a signal"),
            run: args.run.clone(),
        }
        .into());
    }
    Ok(())
}

/// `train` stopped by SIGTERM or SIGINT after checkpointing the step it finished: exit status
/// [`occ_train::interrupt::EXIT_INTERRUPTED`], so a job script can requeue with `--resume`.
#[derive(Debug)]
pub struct Interrupted {
    signal: &'static str,
    run: PathBuf,
}

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "training stopped by {} after saving a checkpoint; continue with the same command \
             and --resume (run folder {})",
            self.signal,
            self.run.display()
        )
    }
}

impl std::error::Error for Interrupted {}

/// Runs `forecastocc predict`.
///
/// # Errors
/// Checkpoint, data and I/O errors.
pub fn predict(args: &PredictArgs) -> anyhow::Result<()> {
    let split = match args.split {
        PredictSplit::Train => Split::Train,
        PredictSplit::Val => Split::Val,
    };
    let opts = PredictOptions {
        method: if args.copy_current {
            PredictMethod::CopyCurrent
        } else {
            PredictMethod::Forecast
        },
        use_ema: !args.no_ema,
        sample: args.sample.clone(),
        workers: args.workers,
        streaming: args.streaming,
        architecture: match (&args.preset, &args.config) {
            (Some(p), _) => Some(Architecture::Preset(p.clone())),
            (None, Some(f)) => Some(Architecture::ModelFile(f.clone())),
            (None, None) => None,
        },
        compat: args.compat,
        pngs: args.pngs,
        kernels: args.kernels.mode(),
        device: args.device,
        precision: args.precision,
        resume: args.resume,
    };
    occ_train::interrupt::install().context("installing the SIGTERM/SIGINT handlers")?;
    let bar = progress_bar(if args.streaming { "stream" } else { "predict" });
    let summary = occ_train::predict_with(&args.weights, &args.data, split, &args.out, &opts, &bar)
        .with_context(|| format!("predicting with {}", args.weights.display()))?;
    bar.finish_and_clear();
    let json = serde_json::to_vec_pretty(&summary)?;
    occ_data::atomic::write_atomic(&args.out.join("predict.json"), &json)?;
    println!(
        "{} predictions ({}, {} weights of a {}, {}, lifting {}) in {}: model {:.2} FPS, end to \
         end {:.2} FPS",
        summary.files,
        summary.method.as_str(),
        if summary.used_ema { "EMA" } else { "raw" },
        summary.weights_format.name(),
        summary.architecture,
        summary.lifting,
        args.out.display(),
        summary.forward_fps,
        summary.end_to_end_fps
    );
    println!(
        "image encoder ran on {} frames for {} windows{}",
        summary.frames_encoded,
        summary.files,
        if args.streaming {
            " (streaming: frames shared by consecutive windows encoded once)"
        } else {
            ""
        }
    );
    if let Some(first) = summary.pngs.first() {
        println!(
            "{} pictures in {}",
            summary.pngs.len(),
            first.parent().unwrap_or(&args.out).display()
        );
    }
    Ok(())
}
