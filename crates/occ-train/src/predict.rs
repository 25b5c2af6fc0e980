//! Inference: a trained checkpoint's forecasts for every official window of a split, written in
//! the prediction layout that `eval` reads (occ-eval [`occ_eval::predictions`]):
//! `DIR/<sample_token>.npz`, key `semantics`, uint8 `(3, 200, 200, 16)` = +1 s, +2 s, +3 s in
//! Occ3D `[x][y][z]` order, written atomically. On a SemanticKITTI root
//! ([`crate::kitti_data`]): `DIR/<SS>/<FFFFFF>.npz`, `(3, 256, 256, 32)` on the SSC grid.
//!
//! Per window: the four context frames with the deterministic test transform (no
//! augmentation), the model on a non-autodiff device (BatchNorm on running statistics, dropout
//! off), EMA weights by default, arg-max per horizon on the model grid, then
//! [`model_to_occ3d`] onto the Occ3D grid.
//!
//! Two methods share the code ([`PredictMethod`]):
//! - [`PredictMethod::Forecast`]: the model's +1/+2/+3 s forecasts ([`ForwardMode::Inference`]);
//! - [`PredictMethod::CopyCurrent`]: the issue's *copy-current* baseline, the model's own
//!   current-frame prediction (the stage-1 forward, [`ForecastOcc::forward_current`], which is the current
//!   slot of [`ForwardMode::Train`] without the forecaster) repeated for all three horizons.
//!
//! Streaming ([`PredictOptions::streaming`], `forecastocc stream`): consecutive windows of a
//! scene share three of their four context frames; the stream buffer keeps their encoded images
//! so that each window runs the image encoder on its newest frame only. The loader still decodes
//! all four frames' JPEGs per window.
//!
//! Timing: `forward_s` is the model alone (input upload, forward, arg-max, download); the end to
//! end time also counts loading (JPEG decode, resize, normalisation; one prefetching worker),
//! the grid mapping and the compressed writes.

pub use crate::grid_map::model_to_occ3d;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use burn::prelude::*;
use indicatif::ProgressBar;
use occ_core::VoxelGridSpec;
use occ_core::classes::OCC3D_FREE;
use occ_data::camera_input::WindowInputs;
use occ_data::kitti::KittiSplit;
use occ_data::nuscenes::Split;
use occ_eval::predictions::{ForecastGrid, NUM_HORIZONS, prediction_path, write_forecast};
use occ_model::forecast::ForecasterConfig;
use occ_model::{
    DeviceChoice, Engine, ForecastOccConfig, ForecastOccInput, ForwardMode, KernelMode, Precision,
    StageTimes, StreamingForecaster,
};

use crate::checkpoint::{LOCK_FILE, RunLock};
use crate::data::{Loader, LoaderConfig, Sample, SampleSource, SourceMode, WindowSource};
use crate::kitti_data::{KittiSource, is_kitti_root, model_to_kitti};
use crate::weights::{Architecture, WeightsFormat, load_weights};
use crate::{OccTrainError, Result};

/// What [`predict_with`] writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictMethod {
    /// The model's forecasts for +1/+2/+3 s.
    Forecast,
    /// The model's current-frame prediction repeated for the three horizons.
    CopyCurrent,
}

impl PredictMethod {
    /// Lower-case name (`forecast`, `copy_current`).
    pub fn as_str(self) -> &'static str {
        match self {
            PredictMethod::Forecast => "forecast",
            PredictMethod::CopyCurrent => "copy_current",
        }
    }
}

/// Options of [`predict_with`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PredictOptions {
    /// Forecasts or copy-current.
    pub method: PredictMethod,
    /// Use the checkpoint's EMA weights when it has them (default); else the raw weights.
    pub use_ema: bool,
    /// Only the window whose current keyframe is this sample token.
    pub sample: Option<String>,
    /// Loader threads (0 = load on the calling thread).
    pub workers: usize,
    /// Streaming inference ([`occ_model::StreamingForecaster`]): windows in scene order share
    /// the encoded images of their common frames, so each window encodes only the frames not
    /// yet buffered (one per window inside a scene). Forecasts only.
    pub streaming: bool,
    /// The architecture of a burnpack or PyTorch weights file ([`crate::weights`]); `None`
    /// for a training checkpoint, which carries its own.
    pub architecture: Option<Architecture>,
    /// Reproduce the official code's horizon lifting (official-spec.md §1.7: only +1 s is
    /// splatted, later horizons get zero volumes) instead of lifting every horizon.
    pub compat: bool,
    /// Windows that also get a picture, `DIR/png/<sample_token>.png`
    /// ([`occ_eval::figures::forecast_figure`]: cameras, GT and the prediction per horizon):
    /// this many, evenly spaced over the split (all of them when there are fewer; the one
    /// window of [`Self::sample`]). 0 = none.
    pub pngs: usize,
    /// What runs the model ([`occ_model::engine`]): the CPU kernels (default) or burn's ops.
    pub kernels: KernelMode,
    /// Where it runs ([`occ_model::device`]): the CPU (default; the CPU kernels) or a wgpu
    /// adapter (burn's stock ops).
    pub device: DeviceChoice,
    /// Float precision ([`occ_model::precision`]): f32 (default), f16 / bf16 on a GPU kind.
    pub precision: Precision,
    /// Continue a prediction stopped by SIGTERM, SIGINT or a kill: the windows already in
    /// `<out>.partial` are kept and skipped ([`Staging`]). The options and weights must be the
    /// ones it was started with. Without it a left-over `<out>.partial` is discarded.
    pub resume: bool,
}

impl Default for PredictOptions {
    fn default() -> Self {
        Self {
            method: PredictMethod::Forecast,
            use_ema: true,
            sample: None,
            workers: 1,
            streaming: false,
            architecture: None,
            compat: false,
            pngs: 0,
            kernels: KernelMode::Fast,
            device: DeviceChoice::Cpu,
            precision: Precision::F32,
            resume: false,
        }
    }
}

/// What [`predict_with`] did, with timings.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PredictSummary {
    /// The weights file read (the newest complete checkpoint of a run folder).
    #[serde(with = "occ_core::path_serde")]
    pub checkpoint: PathBuf,
    /// Its format.
    pub weights_format: WeightsFormat,
    /// Its sha256 (hex), for the metric card of `eval`.
    pub weights_sha256: String,
    /// The architecture the weights were loaded into (a preset name, a model file, or the
    /// training checkpoint's own config).
    pub architecture: String,
    /// Horizon lifting: `all` (every horizon lifted, the default) or `official_compat`
    /// (official-spec.md §1.7: only +1 s).
    pub lifting: String,
    /// What ran the model: `fast` or `direct` (the compiled CPU engine) or `stock` (burn's
    /// ops); empty in summaries written before it was recorded.
    #[serde(default)]
    pub kernels: String,
    /// Where the model ran: `cpu`, `gpu`, `gpu:N` or `gpu-cpu` ([`occ_model::device`]); empty
    /// in summaries written before it was recorded.
    #[serde(default)]
    pub device: String,
    /// Float precision of weights and arithmetic: `f32`, `f16` or `bf16`
    /// ([`occ_model::precision`]); empty in summaries written before it was recorded.
    #[serde(default)]
    pub precision: String,
    /// The prediction folder.
    #[serde(with = "occ_core::path_serde")]
    pub out_dir: PathBuf,
    /// Method.
    pub method: PredictMethod,
    /// Whether EMA weights were used.
    pub used_ema: bool,
    /// Split name.
    pub split: String,
    /// Files written (one per window), including the ones a resumed call found done.
    pub files: usize,
    /// Of these, the windows found done in `<out>.partial` by `--resume`.
    #[serde(default)]
    pub resumed: usize,
    /// The model grid the arg-max was taken on.
    pub model_grid: VoxelGridSpec,
    /// Seconds in the model (upload, forward, arg-max, download), all windows.
    pub forward_s: f64,
    /// Windows per second of the model alone.
    pub forward_fps: f64,
    /// Seconds waiting for the loader.
    pub load_wait_s: f64,
    /// Seconds mapping to Occ3D and writing files.
    pub write_s: f64,
    /// Wall-clock seconds of the whole call (model load, data, model, writes).
    pub total_s: f64,
    /// Windows per second end to end (`files / total_s`).
    pub end_to_end_fps: f64,
    /// Frames whose images went through the image encoder (`windows x context frames`
    /// without streaming).
    pub frames_encoded: usize,
    /// Pictures written under `out_dir/png/`.
    #[serde(with = "occ_core::path_serde::vec")]
    pub pngs: Vec<PathBuf>,
}

/// [`predict_with`] with the default options: the forecasts, EMA weights, every window.
///
/// # Errors
/// As [`predict_with`].
pub fn predict(
    checkpoint: &Path,
    data_root: &Path,
    split: Split,
    out_dir: &Path,
    progress: &ProgressBar,
) -> Result<PredictSummary> {
    predict_with(
        checkpoint,
        data_root,
        split,
        out_dir,
        &PredictOptions::default(),
        progress,
    )
}

/// The copy-current baseline of a checkpoint (EMA weights, every window) into `out_dir`.
///
/// # Errors
/// As [`predict_with`].
pub fn predict_copy_current(
    checkpoint: &Path,
    data_root: &Path,
    split: Split,
    out_dir: &Path,
    progress: &ProgressBar,
) -> Result<PredictSummary> {
    let opts = PredictOptions {
        method: PredictMethod::CopyCurrent,
        ..PredictOptions::default()
    };
    predict_with(checkpoint, data_root, split, out_dir, &opts, progress)
}

/// The windows `predict_with` runs over, by dataset.
enum PredictSet {
    /// nuScenes + Occ3D: keys are sample tokens, forecasts on the Occ3D grid.
    Nuscenes {
        source: Arc<WindowSource>,
        keys: Vec<String>,
        contexts: Vec<Vec<String>>,
    },
    /// SemanticKITTI: keys `SS/FFFFFF`, forecasts on the 256x256x32 SSC grid.
    Kitti {
        source: Arc<KittiSource>,
        keys: Vec<String>,
        contexts: Vec<Vec<String>>,
    },
}

impl PredictSet {
    fn keys(&self) -> (&[String], &[Vec<String>]) {
        match self {
            Self::Nuscenes { keys, contexts, .. } | Self::Kitti { keys, contexts, .. } => {
                (keys, contexts)
            }
        }
    }

    fn source(&self) -> Arc<dyn SampleSource> {
        match self {
            Self::Nuscenes { source, .. } => source.clone(),
            Self::Kitti { source, .. } => source.clone(),
        }
    }

    fn target(&self) -> ForecastGrid {
        match self {
            Self::Nuscenes { .. } => ForecastGrid::Occ3d,
            Self::Kitti { .. } => ForecastGrid::Kitti,
        }
    }

    fn to_target_grid(&self, model: &[u8], grid: &VoxelGridSpec) -> Vec<u8> {
        match self {
            Self::Nuscenes { .. } => model_to_occ3d(model, grid),
            Self::Kitti { .. } => model_to_kitti(model, grid),
        }
    }

    fn figure(
        &self,
        index: usize,
        methods: &[(&str, &[Vec<u8>; NUM_HORIZONS])],
    ) -> Result<image::RgbImage> {
        Ok(match self {
            Self::Nuscenes { source, .. } => occ_eval::figures::forecast_figure(
                &source.nusc,
                &source.occ_root,
                &source.windows[index],
                methods,
            )?,
            Self::Kitti { source, .. } => occ_eval::figures::kitti_forecast_figure(
                &source.layout,
                &source.samples[index],
                methods,
            )?,
        })
    }
}

/// Runs the checkpoint's model on every official window of `split` of the nuScenes + Occ3D set
/// at `data_root` (cameras and data settings from the checkpoint's training config) and writes
/// `out_dir/<sample_token>.npz` per window (see the module docs). `checkpoint` is a
/// `step-*.ckpt` (with its `.json`) or a run folder: then its newest complete checkpoint
/// ([`load_trained`]).
///
/// Output is all or nothing: the files are written into a sibling folder `<out_dir>.partial`
/// that is moved into place only once every window is done ([`Staging`]:
/// renamed when `out_dir` does not exist, else its files moved in, replacing same-named files
/// and keeping the others). On an error the temporary folder is removed and `out_dir` is left
/// as it was (not created when it did not exist). On SIGTERM or SIGINT ([`crate::interrupt`])
/// the call stops after the window it is writing and keeps `<out_dir>.partial`;
/// [`PredictOptions::resume`] continues it.
///
/// # Errors
/// An unreadable, incomplete or unfitting checkpoint, a model with other than 3 horizons (on
/// SemanticKITTI also other than 1 camera and 20 classes), a split without windows (or without `opts.sample`), unreadable inputs, I/O.
pub fn predict_with(
    checkpoint: &Path,
    data_root: &Path,
    split: Split,
    out_dir: &Path,
    opts: &PredictOptions,
    progress: &ProgressBar,
) -> Result<PredictSummary> {
    let started = Instant::now();
    occ_data::places::input_dir(data_root, "the dataset folder")?;
    occ_data::places::output_dir(out_dir, "the output folder")?;
    let device = opts.device.device()?;
    opts.precision.check_device(opts.device, &device)?;
    // a run folder or checkpoint folder resolves to its newest complete checkpoint
    let arch = opts
        .architecture
        .as_ref()
        .map(Architecture::resolve)
        .transpose()?;
    let loaded = load_weights(checkpoint, arch.as_ref(), opts.use_ema, &device)?;
    let checkpoint = loaded.path.clone();
    let (mut model, data_cfg, used_ema) = (
        opts.precision.cast_model(loaded.model),
        loaded.data,
        loaded.used_ema,
    );
    let mut model_cfg = loaded.model_config;
    if opts.compat {
        model.lift_all_horizons = false;
        model_cfg.lift_all_horizons = false;
    }
    let architecture = match (&opts.architecture, &loaded.train_config) {
        (Some(a), _) => a.to_string(),
        (None, Some(t)) if t.model_toml.is_some() => "the checkpoint's model file".into(),
        (None, Some(t)) => format!("preset {} (from the checkpoint)", t.preset),
        (None, None) => "unknown".into(),
    };
    if model_cfg.num_horizons() != NUM_HORIZONS {
        return Err(OccTrainError::Predict(format!(
            "the model forecasts {} horizons, the prediction layout holds {NUM_HORIZONS}",
            model_cfg.num_horizons()
        )));
    }
    if opts.streaming && opts.method != PredictMethod::Forecast {
        return Err(OccTrainError::Predict(
            "streaming applies to the forecasts, not to copy-current".into(),
        ));
    }
    let f = model_cfg.num_context();
    let set = if is_kitti_root(data_root) {
        let kitti_split = match split {
            Split::Train => KittiSplit::Train,
            Split::Val => KittiSplit::Val,
            Split::Test => {
                return Err(OccTrainError::Predict(
                    "the SemanticKITTI test sequences have no labels and so no forecasting \
                     window (targets need voxel labels)"
                        .into(),
                ));
            }
        };
        let mut source =
            KittiSource::open(&model_cfg, data_root, kitti_split, SourceMode::INFERENCE)?;
        if let Some(key) = &opts.sample {
            source
                .samples
                .retain(|s| &occ_eval::predictions::kitti_key(s.sequence, s.frame) == key);
        }
        let keys = (0..source.samples.len()).map(|i| source.key(i)).collect();
        let contexts = (0..source.samples.len())
            .map(|i| source.context_keys(i))
            .collect();
        PredictSet::Kitti {
            source: Arc::new(source),
            keys,
            contexts,
        }
    } else {
        let mut source = WindowSource::open(
            &model_cfg,
            &data_cfg,
            data_root,
            split,
            SourceMode::INFERENCE,
        )?;
        if let Some(token) = &opts.sample {
            source.windows.retain(|w| &w.current == token);
        }
        let keys = source.windows.iter().map(|w| w.current.clone()).collect();
        let contexts = source
            .windows
            .iter()
            .map(|w| w.frames()[..f].iter().map(|s| s.to_string()).collect())
            .collect();
        PredictSet::Nuscenes {
            source: Arc::new(source),
            keys,
            contexts,
        }
    };
    let (keys, contexts) = set.keys();
    if keys.is_empty() {
        return Err(OccTrainError::Predict(match &opts.sample {
            Some(key) => format!("sample {key} is not the current keyframe of a `{split}` window"),
            None => format!(
                "split `{split}` has no forecasting window under {}",
                data_root.display()
            ),
        }));
    }
    let weights_sha256 = crate::weights::sha256_file(&checkpoint)?;
    let identity = serde_json::json!({
        "weights_sha256": weights_sha256,
        "method": opts.method.as_str(),
        "use_ema": opts.use_ema,
        "split": split.as_str(),
        "sample": opts.sample,
        "compat": opts.compat,
        "architecture": architecture,
        "streaming": opts.streaming,
        "kernels": format!("{:?}", opts.kernels),
        "device": opts.device.to_string(),
        "precision": opts.precision.to_string(),
        "windows": keys.len(),
    });
    let mut staging = Staging::open(out_dir, &identity, opts.resume)?;
    let tmp_dir = staging.dir.clone();
    // the windows still to do (all of them unless resumed)
    let todo: Vec<usize> = (0..keys.len())
        .filter(|&i| !prediction_path(&tmp_dir, &keys[i]).is_file())
        .collect();
    let resumed = keys.len() - todo.len();
    if resumed > 0 {
        log::warn!(
            "resuming: {resumed} of {} windows already done in {}",
            keys.len(),
            tmp_dir.display()
        );
    }
    let engine = Engine::new(model, opts.kernels);
    let kernels = engine.kernels();
    let mut stream = opts.streaming.then(|| StreamingForecaster::new(&engine));
    let mut frames_encoded = 0;
    let grid = model_cfg.img_view_transformer.grid();
    let pictured = pictured_windows(keys.len(), opts.pngs);
    let method_name = match (opts.method, &model_cfg.forecast_head) {
        (PredictMethod::CopyCurrent, _) => "copy-current",
        (PredictMethod::Forecast, ForecasterConfig::Transformer(_)) => "ForecastOcc",
        (PredictMethod::Forecast, ForecasterConfig::Naive(_)) => "Naive",
        (PredictMethod::Forecast, ForecasterConfig::Pdcast(_)) => occ_model::forecast::PDCAST_NAME,
    };
    let mut pngs = Vec::new();
    let source: Arc<dyn SampleSource> = Arc::new(Subset {
        inner: set.source(),
        indices: todo.clone(),
    });
    let loader_cfg = LoaderConfig {
        batch_size: 1,
        workers: opts.workers,
        prefetch: 2,
        shuffle: false,
    };
    let mut loader = Loader::new(source, loader_cfg, 0, 0, 0);
    progress.set_length(keys.len() as u64);
    progress.set_position(resumed as u64);
    let (mut forward_s, mut load_wait_s, mut write_s) = (0.0, 0.0, 0.0);
    let mut files = resumed;
    while let Some(batch) = {
        let t = Instant::now();
        let b = loader.next_batch();
        load_wait_s += t.elapsed().as_secs_f64();
        b
    } {
        let batch = batch?;
        for (&at, sample) in batch.indices.iter().zip(&batch.samples) {
            let index = todo[at];
            let t = Instant::now();
            let horizons = match stream.as_mut() {
                Some(st) => {
                    let (h, encoded) =
                        infer_streaming(st, &model_cfg, &contexts[index], sample, &device)?;
                    frames_encoded += encoded;
                    h
                }
                None => {
                    frames_encoded += f;
                    infer(&engine, &model_cfg, sample, opts.method, &device)?
                }
            };
            forward_s += t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mapped = horizons.map(|h| set.to_target_grid(&h, &grid));
            write_forecast(&tmp_dir, &keys[index], &mapped, set.target())?;
            if pictured.contains(&index) {
                let figure = set.figure(index, &[(method_name, &mapped)])?;
                let file = |dir: &Path| prediction_path(dir.join("png"), &keys[index]);
                occ_eval::figures::save_png(&figure, &file(&tmp_dir).with_extension("png"))?;
            }
            write_s += t.elapsed().as_secs_f64();
            files += 1;
            progress.inc(1);
            if let Some(signal) = crate::interrupt::requested() {
                staging.keep();
                return Err(OccTrainError::Interrupted {
                    signal,
                    done: files,
                    total: keys.len(),
                    partial: tmp_dir,
                });
            }
        }
    }
    drop(loader);
    for &index in &pictured {
        let file =
            |dir: &Path| prediction_path(dir.join("png"), &keys[index]).with_extension("png");
        if file(&tmp_dir).is_file() {
            pngs.push(file(out_dir));
        }
    }
    staging.commit()?;
    let total_s = started.elapsed().as_secs_f64();
    Ok(PredictSummary {
        weights_sha256,
        checkpoint,
        weights_format: loaded.format,
        architecture,
        lifting: if model_cfg.lift_all_horizons {
            "all".into()
        } else {
            "official_compat".into()
        },
        kernels: kernels.name().into(),
        device: opts.device.to_string(),
        precision: opts.precision.to_string(),
        out_dir: out_dir.to_path_buf(),
        method: opts.method,
        used_ema,
        split: split.as_str().to_string(),
        files,
        resumed,
        model_grid: grid,
        forward_s,
        forward_fps: files as f64 / forward_s.max(1e-9),
        load_wait_s,
        write_s,
        total_s,
        end_to_end_fps: files as f64 / total_s.max(1e-9),
        frames_encoded,
        pngs,
    })
}

/// The folder `<out>.partial` that [`predict_with`] writes into, so that a failed run leaves no
/// partial output and a stopped one can be resumed: [`Self::commit`] moves it into place.
///
/// - `<out>` missing: the whole folder is renamed into place (atomic on one filesystem);
/// - `<out>` exists (empty or not): each new file is moved into it, replacing a file of the
///   same name and leaving other files alone (as when predict wrote into it directly), so a
///   failure changes nothing there.
///
/// It is locked ([`RunLock`], a second process is refused) and records what it was started
/// with in `partial.json`. Dropped uncommitted (an error or a panic), a folder this call created
/// is removed; one it resumed is kept, and so is one marked [`Self::keep`] (SIGTERM). Each
/// prediction file in it is complete (written atomically), so `--resume` skips the windows whose
/// file is there.
struct Staging {
    /// The staging folder `<out>.partial`.
    dir: PathBuf,
    /// The final output folder.
    out: PathBuf,
    lock: Option<RunLock>,
    /// Whether this call started the folder (not resumed it).
    fresh: bool,
    kept: bool,
    committed: bool,
}

/// The suffix of the staging folder of [`Staging`].
pub const PARTIAL_SUFFIX: &str = ".partial";
/// What a staging folder was started with (weights, method, options).
const PARTIAL_FILE: &str = "partial.json";

impl Staging {
    /// Opens `<out>.partial` for a prediction with `identity`: resumed when `resume` and it
    /// holds one with the same identity, else started afresh (a left-over one is discarded).
    fn open(out: &Path, identity: &serde_json::Value, resume: bool) -> Result<Self> {
        occ_data::places::output_dir(out, "the output folder")?;
        // `.`, `..` or `dir/..` have no usable name of their own: resolve them first
        let resolved = match out.canonicalize() {
            Ok(p) => p,
            Err(_) => out.to_path_buf(),
        };
        let Some(name) = resolved.file_name() else {
            return Err(OccTrainError::Predict(format!(
                "the output folder has no name: {}",
                out.display()
            )));
        };
        let mut name = name.to_os_string();
        name.push(PARTIAL_SUFFIX);
        let dir = resolved.with_file_name(name);
        let lock = RunLock::acquire(&dir)?;
        let record = dir.join(PARTIAL_FILE);
        let found = match std::fs::read(&record) {
            Ok(bytes) => serde_json::from_slice::<serde_json::Value>(&bytes).ok(),
            Err(_) => None,
        };
        let mut staging = Self {
            dir: dir.clone(),
            out: out.to_path_buf(),
            lock: Some(lock),
            fresh: true,
            kept: false,
            committed: false,
        };
        match found {
            Some(found) if resume => {
                if &found != identity {
                    let differ: Vec<String> = identity
                        .as_object()
                        .into_iter()
                        .flatten()
                        .filter(|(k, v)| found.get(k.as_str()) != Some(v))
                        .map(|(k, v)| {
                            format!(
                                "{k}: {} now, {} then",
                                v,
                                found.get(k.as_str()).unwrap_or(&serde_json::Value::Null)
                            )
                        })
                        .collect();
                    staging.kept = true;
                    return Err(OccTrainError::Predict(format!(
                        "--resume: {} was started with other settings ({}); run the command it \
                         was started with, or drop --resume to start over",
                        dir.display(),
                        differ.join("; ")
                    )));
                }
                staging.fresh = false;
                return Ok(staging);
            }
            Some(_) => log::warn!(
                "discarding the interrupted prediction in {} (--resume would continue it)",
                dir.display()
            ),
            None => {}
        }
        // a fresh start: everything but the lock goes
        for entry in std::fs::read_dir(&dir).map_err(|e| OccTrainError::io(&dir, e))? {
            let entry = entry.map_err(|e| OccTrainError::io(&dir, e))?;
            if entry.file_name() == LOCK_FILE {
                continue;
            }
            let path = entry.path();
            let removed = if path.is_dir() && !path.is_symlink() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            removed.map_err(|e| OccTrainError::io(&path, e))?;
        }
        let text = serde_json::to_vec_pretty(identity).map_err(|e| OccTrainError::Json {
            path: record.clone(),
            source: e,
        })?;
        occ_data::atomic::write_atomic(&record, &text)?;
        Ok(staging)
    }

    /// Keeps the folder when dropped uncommitted (a stop to be resumed).
    fn keep(&mut self) {
        self.kept = true;
    }

    /// Moves the staged files into the output folder.
    fn commit(mut self) -> Result<()> {
        for name in [PARTIAL_FILE, LOCK_FILE] {
            let p = self.dir.join(name);
            std::fs::remove_file(&p).map_err(|e| OccTrainError::io(&p, e))?;
        }
        if !self.out.exists() {
            std::fs::rename(&self.dir, &self.out).map_err(|e| OccTrainError::io(&self.out, e))?;
        } else {
            merge_into(&self.dir, &self.out)?;
            std::fs::remove_dir_all(&self.dir).map_err(|e| OccTrainError::io(&self.dir, e))?;
        }
        self.committed = true;
        drop(self.lock.take());
        Ok(())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        drop(self.lock.take());
        if !self.committed && self.fresh && !self.kept {
            // best effort: the error that got us here is the one to report
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Sample `indices[i]` of `inner` as sample `i`: the windows a resumed prediction still has to
/// do.
struct Subset {
    inner: Arc<dyn SampleSource>,
    indices: Vec<usize>,
}

impl SampleSource for Subset {
    fn len(&self) -> usize {
        self.indices.len()
    }

    fn get(&self, index: usize, aug_seed: u64) -> Result<Sample> {
        self.inner.get(self.indices[index], aug_seed)
    }
}

/// Moves every file under `from` to the same relative path under `to` (folders created).
fn merge_into(from: &Path, to: &Path) -> Result<()> {
    std::fs::create_dir_all(to).map_err(|e| OccTrainError::io(to, e))?;
    for entry in std::fs::read_dir(from).map_err(|e| OccTrainError::io(from, e))? {
        let entry = entry.map_err(|e| OccTrainError::io(from, e))?;
        let (src, dst) = (entry.path(), to.join(entry.file_name()));
        if entry
            .file_type()
            .map_err(|e| OccTrainError::io(&src, e))?
            .is_dir()
        {
            merge_into(&src, &dst)?;
        } else {
            std::fs::rename(&src, &dst).map_err(|e| OccTrainError::io(&dst, e))?;
        }
    }
    Ok(())
}

/// Indices of the `count` windows (of `total`) that get a picture: evenly spaced, the first
/// one included; all of them when `count >= total`.
fn pictured_windows(total: usize, count: usize) -> Vec<usize> {
    if count == 0 || total == 0 {
        return Vec::new();
    }
    let count = count.min(total);
    (0..count).map(|k| k * total / count).collect()
}

/// The model input of one host sample (images and geometry only).
fn sample_input(cfg: &ForecastOccConfig, s: &Sample, device: &Device) -> Result<ForecastOccInput> {
    let [f, n, _, hi, wi] = image_dims(cfg, s)?;
    Ok(ForecastOccInput {
        images: Tensor::<6>::from_data(
            TensorData::new(s.images.clone(), [1, f, n, 3, hi, wi]),
            device,
        ),
        future_images: None,
        geometry: vec![s.geometry.clone()],
    })
}

/// `[frames, cameras, 3, h, w]` of the model's image input, checked against the sample's images.
fn image_dims(cfg: &ForecastOccConfig, s: &Sample) -> Result<[usize; 5]> {
    let [hi, wi] = cfg.img_view_transformer.image_size;
    let (f, n) = (cfg.num_context(), cfg.num_cams);
    if s.images.len() != f * n * 3 * hi * wi {
        return Err(OccTrainError::Predict(format!(
            "sample images have {} values, the model takes {f}x{n}x3x{hi}x{wi}",
            s.images.len()
        )));
    }
    Ok([f, n, 3, hi, wi])
}

/// One window's forecasts on the Occ3D grid (`[x][y][z]`, 200x200x16 per horizon) from its
/// camera inputs as the official pipeline prepares them ([`WindowInputs`], official-spec.md
/// §8: normalised images, `sensor2egos`, `ego2globals`, `intrins`, `post_rots`,
/// `post_trans`), for the official camera indices `cams` (all six for the official presets).
/// What `predict` writes for that window, for callers that bring their own inputs (the Python
/// bindings).
///
/// # Errors
/// Inputs whose sizes do not fit the model.
pub fn forecast_inputs(
    model: &Engine,
    cfg: &ForecastOccConfig,
    inputs: &WindowInputs,
    cams: &[usize],
    method: PredictMethod,
) -> Result<[Vec<u8>; NUM_HORIZONS]> {
    let f = cfg.num_context();
    let bad = |what: String| OccTrainError::Predict(what);
    if inputs.num_frames < f {
        return Err(bad(format!(
            "{} frames given, the model takes {f} context frames",
            inputs.num_frames
        )));
    }
    let [h, w] = cfg.img_view_transformer.image_size;
    if [inputs.height, inputs.width] != [h, w] {
        return Err(bad(format!(
            "images are {}x{}, the model takes {h}x{w}",
            inputs.height, inputs.width
        )));
    }
    let n_imgs = occ_data::camera_input::NUM_CAMS * inputs.num_frames;
    let lens = [
        inputs.sensor2egos.len(),
        inputs.ego2globals.len(),
        inputs.intrins.len(),
        inputs.post_rots.len(),
        inputs.post_trans.len(),
    ];
    if inputs.imgs.len() != n_imgs * 3 * h * w || lens.iter().any(|&l| l != n_imgs) {
        return Err(bad(format!(
            "expected {n_imgs} images of 3x{h}x{w} and {n_imgs} matrices of each kind (6 cameras \
             x {} frames), got {} values and {lens:?}",
            inputs.num_frames,
            inputs.imgs.len()
        )));
    }
    let repeated = cams.iter().enumerate().any(|(i, c)| cams[..i].contains(c));
    if cams.len() != cfg.num_cams
        || repeated
        || cams.iter().any(|&c| c >= occ_data::camera_input::NUM_CAMS)
    {
        return Err(bad(format!(
            "cams {cams:?}: the model takes {} distinct indices < 6",
            cfg.num_cams
        )));
    }
    let sample = crate::data::sample_from_inputs(inputs, cams, f);
    let device = Device::flex();
    let grid = cfg.img_view_transformer.grid();
    Ok(infer(model, cfg, &sample, method, &device)?.map(|h| model_to_occ3d(&h, &grid)))
}

/// Arg-max classes per horizon on the model grid (`[x][y][z]`, model order) for one sample.
fn infer(
    model: &Engine,
    cfg: &ForecastOccConfig,
    sample: &Sample,
    method: PredictMethod,
    device: &Device,
) -> Result<[Vec<u8>; NUM_HORIZONS]> {
    let input = sample_input(cfg, sample, device)?;
    let classes: Tensor<4, Int> = match method {
        PredictMethod::Forecast => model
            .forward(&input, ForwardMode::Inference)
            .future_occupancy(),
        PredictMethod::CopyCurrent => {
            let logits = model.forward_current(&input).logits;
            let [b, x, y, z, _] = logits.dims();
            logits.argmax(4).reshape([b, x, y, z])
        }
    };
    horizons_from_classes(classes, cfg, method)
}

/// [`infer`] through the stream buffer: pushes the window's frames that are not buffered yet
/// (oldest first) and forecasts from the buffer. Returns the horizons and the frames encoded.
fn infer_streaming(
    stream: &mut StreamingForecaster<'_>,
    cfg: &ForecastOccConfig,
    context: &[String],
    sample: &Sample,
    device: &Device,
) -> Result<([Vec<u8>; NUM_HORIZONS], usize)> {
    let [f, n, _, hi, wi] = image_dims(cfg, sample)?;
    assert_eq!(context.len(), f, "one frame id per context frame");
    let per_frame = n * 3 * hi * wi;
    let mut encoded = 0;
    for k in (0..context.len()).rev() {
        if stream.contains(&context[k]) {
            continue;
        }
        let images = Tensor::<4>::from_data(
            TensorData::new(
                sample.images[k * per_frame..(k + 1) * per_frame].to_vec(),
                [n, 3, hi, wi],
            ),
            device,
        );
        stream.push(&context[k], images);
        encoded += 1;
    }
    let keys: Vec<&str> = context.iter().map(String::as_str).collect();
    let out = stream
        .forecast(&keys, &sample.geometry, &mut StageTimes::default())
        .map_err(|e| OccTrainError::Predict(e.to_string()))?;
    let classes = out.future_occupancy();
    Ok((
        horizons_from_classes(classes, cfg, PredictMethod::Forecast)?,
        encoded,
    ))
}

/// Arg-max classes `[b, x, y, z]` (b = horizons for forecasts, 1 for copy-current) -> one
/// `u8` block per horizon.
fn horizons_from_classes(
    classes: Tensor<4, Int>,
    cfg: &ForecastOccConfig,
    method: PredictMethod,
) -> Result<[Vec<u8>; NUM_HORIZONS]> {
    let values: Vec<i64> = classes
        .try_into_vec_as::<i64>()
        .map_err(|e| OccTrainError::Predict(format!("reading the prediction back: {e:?}")))?;
    let voxels = cfg.img_view_transformer.grid().num_voxels();
    let to_u8 = |chunk: &[i64]| -> Vec<u8> {
        chunk
            .iter()
            .map(|&c| u8::try_from(c).unwrap_or(OCC3D_FREE))
            .collect()
    };
    let blocks: Vec<Vec<u8>> = values.chunks(voxels).map(to_u8).collect();
    Ok(match method {
        PredictMethod::Forecast => {
            let [a, b, c]: [Vec<u8>; NUM_HORIZONS] = blocks.try_into().map_err(|v: Vec<_>| {
                OccTrainError::Predict(format!("expected {NUM_HORIZONS} horizons, got {}", v.len()))
            })?;
            [a, b, c]
        }
        PredictMethod::CopyCurrent => {
            let current = blocks
                .into_iter()
                .next()
                .ok_or_else(|| OccTrainError::Predict("empty current-frame prediction".into()))?;
            [current.clone(), current.clone(), current]
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn staging_moves_into_place_or_leaves_nothing() {
        let root = tempfile::tempdir().expect("tempdir");
        let out = root.path().join("pred");
        let id = serde_json::json!({"weights_sha256": "ab", "windows": 2});
        // dropped uncommitted (an error): nothing is left, not even the staging folder
        let staging = Staging::open(&out, &id, false).expect("open");
        std::fs::write(staging.dir.join("a.npz"), b"a").expect("write");
        drop(staging);
        assert!(names(root.path()).is_empty(), "{:?}", names(root.path()));
        // committed to a missing folder: renamed into place, without its bookkeeping
        let staging = Staging::open(&out, &id, false).expect("open");
        std::fs::create_dir_all(staging.dir.join("08")).expect("mkdir");
        std::fs::write(staging.dir.join("08/000000.npz"), b"new").expect("write");
        staging.commit().expect("commit");
        assert_eq!(names(root.path()), ["pred"]);
        assert_eq!(names(&out), ["08"]);
        assert_eq!(
            std::fs::read(out.join("08/000000.npz")).expect("read"),
            b"new"
        );
        // committed to an existing folder: same names replaced, other files kept
        std::fs::write(out.join("keep.txt"), b"old").expect("write");
        let staging = Staging::open(&out, &id, false).expect("open");
        std::fs::create_dir_all(staging.dir.join("08")).expect("mkdir");
        std::fs::write(staging.dir.join("08/000000.npz"), b"newer").expect("write");
        staging.commit().expect("commit");
        assert_eq!(names(root.path()), ["pred"]);
        assert_eq!(names(&out), ["08", "keep.txt"]);
        assert_eq!(
            std::fs::read(out.join("08/000000.npz")).expect("read"),
            b"newer"
        );
        // a file in the way is refused before anything is written
        let file = root.path().join("file");
        std::fs::write(&file, b"x").expect("write");
        assert!(Staging::open(&file, &id, false).is_err());
        assert_eq!(names(root.path()), ["file", "pred"]);
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(dir)
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_kept_staging_folder_resumes_only_with_the_same_settings() {
        let root = tempfile::tempdir().expect("tempdir");
        let out = root.path().join("pred");
        let id = serde_json::json!({"weights_sha256": "ab", "windows": 2});
        let mut staging = Staging::open(&out, &id, false).expect("open");
        std::fs::write(staging.dir.join("a.npz"), b"a").expect("write");
        // a second process is refused while the first holds it
        let err = Staging::open(&out, &id, true)
            .err()
            .expect("locked")
            .to_string();
        assert!(err.contains("another process"), "{err}");
        staging.keep();
        drop(staging);
        assert_eq!(names(root.path()), ["pred.partial"]);
        // other weights: refused, naming the difference, and the folder is kept
        let other = serde_json::json!({"weights_sha256": "cd", "windows": 2});
        let err = Staging::open(&out, &other, true)
            .err()
            .expect("mismatch")
            .to_string();
        assert!(
            err.contains("weights_sha256: \"cd\" now, \"ab\" then"),
            "{err}"
        );
        assert_eq!(
            names(&root.path().join("pred.partial")),
            [".lock", "a.npz", "partial.json"]
        );
        // the same settings: resumed with the file; an error now keeps the folder
        let staging = Staging::open(&out, &id, true).expect("resume");
        assert!(staging.dir.join("a.npz").is_file());
        drop(staging);
        assert!(root.path().join("pred.partial/a.npz").is_file());
        // without --resume the left-over is discarded
        let staging = Staging::open(&out, &id, false).expect("fresh");
        assert_eq!(names(&staging.dir), [".lock", "partial.json"]);
        drop(staging);
        assert!(names(root.path()).is_empty(), "{:?}", names(root.path()));
    }

    #[test]
    fn pictures_are_spread_evenly_over_the_split() {
        assert_eq!(pictured_windows(10, 0), Vec::<usize>::new());
        assert_eq!(pictured_windows(0, 4), Vec::<usize>::new());
        assert_eq!(pictured_windows(10, 4), vec![0, 2, 5, 7]);
        assert_eq!(pictured_windows(3, 4), vec![0, 1, 2]);
        assert_eq!(pictured_windows(1, 1), vec![0]);
    }
}
