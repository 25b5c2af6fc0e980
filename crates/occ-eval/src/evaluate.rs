//! Dataset-level evaluation of forecast predictions: one confusion per
//! horizon and convention, accumulated over every official window of a split, then scored with
//! [`crate::metrics`] and written as `metrics.json` and Markdown tables.
//!
//! - **nuScenes** (official-spec.md §8.2, §9; data-formats.md §2.5, §2.6): the windows of
//!   [`occ_data::window::build_windows`]; prediction `h` of `DIR/<current token>.npz` (layout in
//!   [`crate::predictions`]) is scored against the raw `semantics` of future keyframe `r + 2h`
//!   (its own ego frame, no warping). Conventions: [`Metric::Official`] (ForecastOcc: full
//!   volume, mIoU over 0..=16 with absent classes 0, geometric IoU/precision/recall) and
//!   [`Metric::Occ3d`] (only `mask_camera != 0`, nanmean over present classes).
//! - **SemanticKITTI** (data-formats.md §3.4; window in `occ_data::kitti`'s module doc): the
//!   targets `f+10, f+20, f+30` of every sample of the split, [`Metric::Ssc`] (invalid and
//!   ignore excluded, mIoU over 1..=19, completion IoU).
//!
//! File reading runs in parallel (rayon); confusions are integer sums, so results do not depend
//! on the thread schedule, and when several files are bad the first in dataset order is reported.
//!
//! `metrics.json`: the headline convention (ForecastOcc for nuScenes, SSC for KITTI) at the top
//! level with the official key names `+1s_miou`, `+1s_iou`, `+1s_precision`, `+1s_recall`,
//! `+1s_iou_<class>`, ... (values in %), an `occ3d` object with the same keys (`null` where
//! Occ3D leaves a class undefined), `meta`, the raw `confusion` matrices, `windows` (each
//! window's key and its own headline `miou` and `iou` per horizon, in split order) and the
//! metric `card` (`crate::card`: convention, horizons, lifting, model and weights hash, split
//! and windows); [`crate::metrics_json`] writes it. Each window's confusions stay in [`EvalResult::windows`] for the paired
//! bootstrap of [`crate::bootstrap`].

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use indicatif::ProgressBar;
use occ_core::classes::{KITTI_CLASS_NAMES, OCC3D_CLASS_NAMES, OCC3D_FREE};
use occ_data::OccDataError;
use occ_data::kitti::{KittiLayout, KittiSample, KittiSplit, VoxelFile, kitti_sequence_samples};
use occ_data::nuscenes::{NuScenes, Split, Version};
use occ_data::occ3d::{Occ3dLabels, read_semantics};
use occ_data::window::{Window, build_windows};
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Map, Value};

use crate::metrics::{
    Confusion, MetricError, Scores, add_forecastocc, add_occ3d, add_ssc, forecastocc_scores,
    occ3d_confusion, occ3d_scores, ssc_confusion, ssc_scores,
};
use crate::predictions::{
    ForecastGrid, HORIZON_LABELS, NUM_HORIZONS, is_side_file, key_of, kitti_key, prediction_path,
    read_forecast_file,
};
use crate::provenance::Provenance;

/// Everything that can go wrong while evaluating.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A dataset or prediction file that cannot be read or is malformed (names the file).
    #[error(transparent)]
    Data(#[from] OccDataError),
    /// Prediction files are missing.
    #[error("{missing} of {total} prediction files are missing; the first, for `{key}`: {path}")]
    MissingPrediction {
        /// Sample token or `SEQ/FRAME` of the first missing file (dataset order).
        key: String,
        /// Its expected path.
        path: PathBuf,
        /// How many are missing.
        missing: usize,
        /// How many the split needs.
        total: usize,
    },
    /// A GT and prediction pair that the metric rejects.
    #[error("{source}: {path}")]
    Metric {
        /// The metric's error.
        #[source]
        source: MetricError,
        /// The prediction file.
        path: PathBuf,
    },
    /// Files in the prediction folder that are not a prediction of the split, with
    /// [`ExtraFilePolicy::Error`].
    #[error("{dir}: {extra} (--strict)")]
    ExtraFiles {
        /// The files.
        extra: ExtraFiles,
        /// The prediction folder.
        dir: PathBuf,
    },
    /// A dataset folder that yields nothing to evaluate.
    #[error("{reason}: {path}")]
    NoSamples {
        /// Why.
        reason: String,
        /// The dataset root.
        path: PathBuf,
    },
}

/// What evaluation does with files in the prediction folder that are not a prediction for a
/// sample of the split ([`ExtraFiles`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum ExtraFilePolicy {
    /// Score anyway and list them in [`EvalResult::extra`] (the CLI prints a warning).
    #[default]
    Warn,
    /// Fail with [`EvalError::ExtraFiles`] before scoring.
    Error,
}

/// How many names [`ExtraFiles`]' message lists per kind.
pub const EXTRA_FILES_SHOWN: usize = 10;

/// Files of a prediction folder that evaluation does not read: a `.npz` whose key is not a
/// sample of the evaluated split, and any other file except what `predict` writes beside the
/// predictions ([`crate::predictions::is_side_file`]). Paths are relative to the folder,
/// `/`-separated, sorted.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ExtraFiles {
    /// `<key>.npz` files whose key is not a sample of the split.
    pub not_in_split: Vec<String>,
    /// Files that are not `.npz` predictions at all.
    pub unexpected: Vec<String>,
}

impl ExtraFiles {
    /// Lists `pred_dir` recursively and keeps what is not `<key>.npz` for a key of `keys`.
    ///
    /// # Errors
    /// A folder that cannot be listed (named).
    pub fn find<'a>(
        pred_dir: &Path,
        keys: impl IntoIterator<Item = &'a str>,
    ) -> Result<Self, OccDataError> {
        let keys: std::collections::HashSet<&str> = keys.into_iter().collect();
        let mut out = Self::default();
        let mut stack = vec![(pred_dir.to_path_buf(), String::new())];
        while let Some((dir, prefix)) = stack.pop() {
            let io = |e| OccDataError::io(&dir, e);
            for entry in std::fs::read_dir(&dir).map_err(io)? {
                let entry = entry.map_err(io)?;
                let name = entry.file_name().to_string_lossy().into_owned();
                let rel = format!("{prefix}{name}");
                if entry.file_type().map_err(io)?.is_dir() {
                    stack.push((entry.path(), format!("{rel}/")));
                } else if !is_side_file(&rel) {
                    match key_of(&rel) {
                        Some(key) if keys.contains(key) => {}
                        Some(_) => out.not_in_split.push(rel),
                        None => out.unexpected.push(rel),
                    }
                }
            }
        }
        out.not_in_split.sort();
        out.unexpected.sort();
        Ok(out)
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.not_in_split.is_empty() && self.unexpected.is_empty()
    }

    /// How many there are.
    pub fn len(&self) -> usize {
        self.not_in_split.len() + self.unexpected.len()
    }
}

impl std::fmt::Display for ExtraFiles {
    /// `N file(s) are not predictions for a sample of the split: K prediction(s) for samples
    /// not in the split (a.npz, ...) and U unexpected file(s) (notes.txt, ...)`, at most
    /// [`EXTRA_FILES_SHOWN`] names per kind.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let list = |names: &[String]| {
            let mut s = names
                .iter()
                .take(EXTRA_FILES_SHOWN)
                .map(String::as_str)
                .collect::<Vec<_>>()
                .join(", ");
            if names.len() > EXTRA_FILES_SHOWN {
                let _ = write!(s, ", ... and {} more", names.len() - EXTRA_FILES_SHOWN);
            }
            s
        };
        write!(
            f,
            "{} file(s) are not predictions for a sample of the evaluated split",
            self.len()
        )?;
        let mut parts = Vec::new();
        if !self.not_in_split.is_empty() {
            parts.push(format!(
                "{} prediction(s) for samples not in the split ({})",
                self.not_in_split.len(),
                list(&self.not_in_split)
            ));
        }
        if !self.unexpected.is_empty() {
            parts.push(format!(
                "{} unexpected file(s) ({})",
                self.unexpected.len(),
                list(&self.unexpected)
            ));
        }
        if !parts.is_empty() {
            write!(f, ": {}", parts.join(" and "))?;
        }
        Ok(())
    }
}

/// [`ExtraFiles::find`], then the policy: `Ok` with the list for [`ExtraFilePolicy::Warn`],
/// [`EvalError::ExtraFiles`] for [`ExtraFilePolicy::Error`] when there are any.
fn check_extra<'a>(
    pred_dir: &Path,
    keys: impl IntoIterator<Item = &'a str>,
    policy: ExtraFilePolicy,
) -> Result<ExtraFiles, EvalError> {
    let extra = ExtraFiles::find(pred_dir, keys)?;
    if policy == ExtraFilePolicy::Error && !extra.is_empty() {
        return Err(EvalError::ExtraFiles {
            extra,
            dir: pred_dir.to_path_buf(),
        });
    }
    Ok(extra)
}

/// Which nuScenes convention(s) to score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Convention {
    /// The ForecastOcc code's metric (full volume, absent classes 0).
    Official,
    /// The Occ3D metric (mask_camera, nanmean).
    Occ3d,
    /// Both, labelled.
    #[default]
    Both,
}

impl Convention {
    /// Whether [`Metric::Official`] is scored.
    pub fn official(self) -> bool {
        matches!(self, Convention::Official | Convention::Both)
    }

    /// Whether [`Metric::Occ3d`] is scored.
    pub fn occ3d(self) -> bool {
        matches!(self, Convention::Occ3d | Convention::Both)
    }

    /// The command-line name.
    pub fn as_str(self) -> &'static str {
        match self {
            Convention::Official => "official",
            Convention::Occ3d => "occ3d",
            Convention::Both => "both",
        }
    }
}

impl std::str::FromStr for Convention {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "official" => Ok(Convention::Official),
            "occ3d" => Ok(Convention::Occ3d),
            "both" => Ok(Convention::Both),
            _ => Err(format!(
                "unknown convention {s:?} (official, occ3d or both)"
            )),
        }
    }
}

impl std::fmt::Display for Convention {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// One scoring convention.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Metric {
    /// ForecastOcc (official-spec.md §9).
    Official,
    /// Occ3D (data-formats.md §2.5).
    Occ3d,
    /// SemanticKITTI SSC (data-formats.md §3.4).
    Ssc,
}

impl Metric {
    /// Short name (`forecastocc`, `occ3d`, `ssc`), used as JSON section names.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Official => "forecastocc",
            Metric::Occ3d => "occ3d",
            Metric::Ssc => "ssc",
        }
    }

    /// One line describing the convention, printed above its tables.
    pub fn description(self) -> &'static str {
        match self {
            Metric::Official => {
                "ForecastOcc official convention: full 200x200x16 volume, no mask; mIoU = mean \
                 over classes 0..16 (absent classes count 0); IoU = occupied vs free"
            }
            Metric::Occ3d => {
                "Occ3D convention: voxels with mask_camera only; mIoU = nanmean over classes \
                 0..16 (absent classes dropped); IoU = occupied vs free on the masked voxels"
            }
            Metric::Ssc => {
                "SemanticKITTI SSC convention: invalid and ignored voxels excluded; mIoU = mean \
                 over classes 1..19; IoU = completion (occupied vs empty)"
            }
        }
    }

    /// The classes whose IoU enters the mIoU, with their names.
    pub fn classes(self) -> impl Iterator<Item = (usize, &'static str)> {
        let (names, range): (&'static [&'static str], std::ops::Range<usize>) = match self {
            Metric::Official | Metric::Occ3d => (&OCC3D_CLASS_NAMES, 0..usize::from(OCC3D_FREE)),
            Metric::Ssc => (&KITTI_CLASS_NAMES, 1..KITTI_CLASS_NAMES.len()),
        };
        range.map(move |c| (c, names[c]))
    }

    /// The scores of a confusion in this convention.
    pub fn scores(self, c: &Confusion) -> Scores {
        match self {
            Metric::Official => forecastocc_scores(c),
            Metric::Occ3d => occ3d_scores(c),
            Metric::Ssc => ssc_scores(c),
        }
    }
}

/// The result of one horizon in one convention.
#[derive(Debug, Clone, PartialEq)]
pub struct HorizonResult {
    /// The dataset-level confusion (rows GT, columns prediction).
    pub confusion: Confusion,
    /// Its scores (%).
    pub scores: Scores,
}

/// The three horizons of one convention.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricResult {
    /// The convention.
    pub metric: Metric,
    /// +1 s, +2 s, +3 s.
    pub horizons: [HorizonResult; NUM_HORIZONS],
}

impl MetricResult {
    /// Scores accumulated confusions.
    pub fn from_confusions(metric: Metric, confusions: [Confusion; NUM_HORIZONS]) -> Self {
        Self {
            metric,
            horizons: confusions.map(|confusion| HorizonResult {
                scores: metric.scores(&confusion),
                confusion,
            }),
        }
    }

    /// mIoU per horizon.
    pub fn miou(&self) -> [f64; NUM_HORIZONS] {
        std::array::from_fn(|h| self.horizons[h].scores.miou)
    }

    /// Geometric IoU per horizon.
    pub fn iou(&self) -> [f64; NUM_HORIZONS] {
        std::array::from_fn(|h| self.horizons[h].scores.iou)
    }

    /// The flat metrics with the official key names, in a fixed order: per horizon `miou`,
    /// `iou`, `precision`, `recall`, then `iou_<class>` for the mIoU classes.
    pub fn flat(&self) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (label, h) in HORIZON_LABELS.iter().zip(&self.horizons) {
            let s = &h.scores;
            out.push((format!("{label}_miou"), s.miou));
            out.push((format!("{label}_iou"), s.iou));
            out.push((format!("{label}_precision"), s.precision));
            out.push((format!("{label}_recall"), s.recall));
            for (c, name) in self.metric.classes() {
                out.push((format!("{label}_iou_{name}"), s.class_iou[c]));
            }
        }
        out
    }

    pub(crate) fn flat_json(&self) -> Map<String, Value> {
        self.flat()
            .into_iter()
            .map(|(k, v)| (k, json_number(v)))
            .collect()
    }
}

/// NaN/inf become `null` (JSON has no NaN).
pub(crate) fn json_number(v: f64) -> Value {
    serde_json::Number::from_f64(v).map_or(Value::Null, Value::Number)
}

/// Which dataset a result is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetKind {
    /// nuScenes + Occ3D-nuScenes.
    Nuscenes,
    /// SemanticKITTI.
    Kitti,
}

/// The evaluation of one method on one split.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalResult {
    /// The dataset.
    pub dataset: DatasetKind,
    /// Split name (`val`, ...).
    pub split: String,
    /// Number of windows (samples) evaluated.
    pub num_samples: usize,
    /// ForecastOcc convention (nuScenes), if scored.
    pub official: Option<MetricResult>,
    /// Occ3D convention (nuScenes), if scored.
    pub occ3d: Option<MetricResult>,
    /// SSC convention (SemanticKITTI).
    pub ssc: Option<MetricResult>,
    /// Files of the prediction folder that were not evaluated (with [`ExtraFilePolicy::Warn`]).
    pub extra: ExtraFiles,
    /// Scored against the current frame's labels in every horizon slot
    /// ([`evaluate_nuscenes_current`]) instead of the futures'.
    pub current_frame: bool,
    /// What `predict` recorded about the predictions, for the metric card (empty unless the
    /// caller reads it: [`Provenance::read`]).
    pub provenance: Provenance,
    /// Each window's own confusions, in split order: what the paired bootstrap of
    /// `crate::bootstrap` resamples.
    pub windows: Vec<WindowConfusions>,
}

/// One window's (sample's) confusions per horizon, for each convention scored.
#[derive(Debug, Clone, PartialEq)]
pub struct WindowConfusions {
    /// Sample token (nuScenes) or `SS/FFFFFF` (KITTI).
    pub key: String,
    /// Per convention scored: its three confusions.
    pub confusions: Vec<(Metric, [Confusion; NUM_HORIZONS])>,
}

impl WindowConfusions {
    /// The confusions of `metric`, if scored.
    pub fn get(&self, metric: Metric) -> Option<&[Confusion; NUM_HORIZONS]> {
        self.confusions
            .iter()
            .find(|(m, _)| *m == metric)
            .map(|(_, c)| c)
    }
}

impl EvalResult {
    /// The result of one convention, if scored.
    pub fn get(&self, metric: Metric) -> Option<&MetricResult> {
        match metric {
            Metric::Official => self.official.as_ref(),
            Metric::Occ3d => self.occ3d.as_ref(),
            Metric::Ssc => self.ssc.as_ref(),
        }
    }

    /// The convention reported at the top level: ForecastOcc, else SSC, else Occ3D.
    pub fn headline(&self) -> Option<&MetricResult> {
        self.official
            .as_ref()
            .or(self.ssc.as_ref())
            .or(self.occ3d.as_ref())
    }

    /// The conventions present, headline first.
    pub fn metrics(&self) -> Vec<&MetricResult> {
        let mut out: Vec<&MetricResult> = self.headline().into_iter().collect();
        for m in [&self.official, &self.ssc, &self.occ3d]
            .into_iter()
            .flatten()
        {
            if !out.iter().any(|o| o.metric == m.metric) {
                out.push(m);
            }
        }
        out
    }
}

// ---------------------------------------------------------------------------------------------
// nuScenes
// ---------------------------------------------------------------------------------------------

/// Which dataset lives under `root`: nuScenes if a `v1.0-*` folder exists, SemanticKITTI if a
/// `sequences/` (or `dataset/sequences/`) folder does.
pub fn detect_dataset(root: impl AsRef<Path>) -> Option<DatasetKind> {
    let root = root.as_ref();
    if Version::find(root).is_some() {
        Some(DatasetKind::Nuscenes)
    } else if KittiLayout::discover(root).is_ok() {
        Some(DatasetKind::Kitti)
    } else {
        None
    }
}

/// Loads the first nuScenes version of [`Version::ALL`] found under `data_root`.
///
/// # Errors
/// No version folder, or a table that does not load.
pub fn load_nuscenes(data_root: impl AsRef<Path>) -> Result<NuScenes, EvalError> {
    let root = data_root.as_ref();
    match Version::find(root) {
        Some(version) => Ok(NuScenes::load(root, version.as_str())?),
        None => Err(EvalError::NoSamples {
            reason: format!("no nuScenes version folder ({})", Version::all_names()),
            path: root.to_path_buf(),
        }),
    }
}

/// [`evaluate_nuscenes_with`] without a progress bar.
///
/// # Errors
/// As [`evaluate_nuscenes_with`].
pub fn evaluate_nuscenes(
    data_root: impl AsRef<Path>,
    pred_dir: impl AsRef<Path>,
    split: Split,
    convention: Convention,
) -> Result<EvalResult, EvalError> {
    evaluate_nuscenes_with(
        data_root,
        pred_dir,
        split,
        convention,
        ExtraFilePolicy::Warn,
        &ProgressBar::hidden(),
    )
}

/// Scores the predictions in `pred_dir` on every official window of `split` of the nuScenes +
/// Occ3D set at `data_root` (Occ3D `gts/` inside the data root, as the synthetic writer and
/// the official layout put it).
///
/// Files in `pred_dir` that are not the prediction of a window of `split` are listed in
/// [`EvalResult::extra`], or fail the call with [`ExtraFilePolicy::Error`].
///
/// # Errors
/// A split without windows, missing predictions (all counted, the first named), extra files
/// with [`ExtraFilePolicy::Error`], a malformed prediction or GT file (named).
pub fn evaluate_nuscenes_with(
    data_root: impl AsRef<Path>,
    pred_dir: impl AsRef<Path>,
    split: Split,
    convention: Convention,
    extra: ExtraFilePolicy,
    progress: &ProgressBar,
) -> Result<EvalResult, EvalError> {
    let data_root = data_root.as_ref();
    let windows = split_windows(data_root, split)?;
    evaluate_windows(
        data_root,
        &windows,
        pred_dir.as_ref(),
        convention,
        split.as_str(),
        extra,
        progress,
    )
}

/// The official forecasting windows of `split` of the set at `data_root`; none is an error.
fn split_windows(data_root: &Path, split: Split) -> Result<Vec<Window>, EvalError> {
    let nusc = load_nuscenes(data_root)?;
    let windows = build_windows(&nusc, split)?;
    if windows.is_empty() {
        return Err(EvalError::NoSamples {
            reason: format!(
                "split `{split}` has no forecasting window (a scene needs at least 7 keyframes)"
            ),
            path: data_root.to_path_buf(),
        });
    }
    Ok(windows)
}

/// Scores the predictions in `pred_dir` against the **current** frame's GT of every official
/// window of `split` instead of the future frames': each of the three stored horizons is
/// compared with the labels at `t`. For copy-current predictions (`predict --copy-current`,
/// the model's current-frame output repeated) all three horizons then carry the current-frame
/// score of the stage-1 model, the number a current-occupancy model is judged by (Occ3D's
/// task). The split is labelled `<split> (current frame)`.
///
/// # Errors
/// As [`evaluate_nuscenes_with`].
pub fn evaluate_nuscenes_current(
    data_root: impl AsRef<Path>,
    pred_dir: impl AsRef<Path>,
    split: Split,
    convention: Convention,
    extra: ExtraFilePolicy,
    progress: &ProgressBar,
) -> Result<EvalResult, EvalError> {
    let data_root = data_root.as_ref();
    let windows: Vec<Window> = split_windows(data_root, split)?
        .into_iter()
        .map(|w| Window {
            future_gt: std::array::from_fn(|_| w.current_gt.clone()),
            ..w
        })
        .collect();
    let mut result = evaluate_windows(
        data_root,
        &windows,
        pred_dir.as_ref(),
        convention,
        &format!("{} (current frame)", split.as_str()),
        extra,
        progress,
    )?;
    result.current_frame = true;
    Ok(result)
}

/// Scores `windows` (GT paths relative to `occ_root`) against `pred_dir`.
///
/// # Errors
/// As [`evaluate_nuscenes_with`].
pub fn evaluate_windows(
    occ_root: &Path,
    windows: &[Window],
    pred_dir: &Path,
    convention: Convention,
    split_name: &str,
    extra: ExtraFilePolicy,
    progress: &ProgressBar,
) -> Result<EvalResult, EvalError> {
    check_present(pred_dir, windows.iter().map(|w| w.current.clone()))?;
    let extra = check_extra(pred_dir, windows.iter().map(|w| w.current.as_str()), extra)?;
    progress.set_length(windows.len() as u64);
    let parts = par_score(windows, |w| {
        let r = score_window(occ_root, w, pred_dir, convention);
        progress.inc(1);
        r
    })?;
    let mut total: [[Confusion; NUM_HORIZONS]; 2] =
        std::array::from_fn(|_| std::array::from_fn(|_| occ3d_confusion()));
    for part in &parts {
        for (a, p) in total.iter_mut().zip(part) {
            for (a, b) in a.iter_mut().zip(p) {
                a.merge(b);
            }
        }
    }
    let per_window = windows
        .iter()
        .zip(parts)
        .map(|(w, [official, occ3d])| {
            let mut confusions = Vec::new();
            if convention.official() {
                confusions.push((Metric::Official, official));
            }
            if convention.occ3d() {
                confusions.push((Metric::Occ3d, occ3d));
            }
            WindowConfusions {
                key: w.current.clone(),
                confusions,
            }
        })
        .collect();
    let [official, occ3d] = total;
    Ok(EvalResult {
        dataset: DatasetKind::Nuscenes,
        split: split_name.to_string(),
        num_samples: windows.len(),
        official: convention
            .official()
            .then(|| MetricResult::from_confusions(Metric::Official, official)),
        occ3d: convention
            .occ3d()
            .then(|| MetricResult::from_confusions(Metric::Occ3d, occ3d)),
        ssc: None,
        extra,
        current_frame: false,
        provenance: Provenance::default(),
        windows: per_window,
    })
}

/// Scores `items` in parallel, each part kept in `items` order (the totals are integer sums,
/// so they do not depend on the schedule). On failure the error of the first failing item in
/// `items` order is returned, whatever the schedule.
fn par_score<T: Sync, A: Send>(
    items: &[T],
    score: impl Fn(&T) -> Result<A, EvalError> + Sync + Send,
) -> Result<Vec<A>, EvalError> {
    let parts: Vec<Result<A, EvalError>> = items.par_iter().map(score).collect();
    parts.into_iter().collect()
}

/// Fails with [`EvalError::MissingPrediction`] if any `DIR/<key>.npz` is absent.
fn check_present(pred_dir: &Path, keys: impl Iterator<Item = String>) -> Result<(), EvalError> {
    let mut total = 0;
    let mut missing = 0;
    let mut first = None;
    for key in keys {
        total += 1;
        let path = prediction_path(pred_dir, &key);
        if !path.is_file() {
            missing += 1;
            first.get_or_insert((key, path));
        }
    }
    match first {
        None => Ok(()),
        Some((key, path)) => Err(EvalError::MissingPrediction {
            key,
            path,
            missing,
            total,
        }),
    }
}

/// `[official, occ3d]` confusions of one window.
fn score_window(
    occ_root: &Path,
    w: &Window,
    pred_dir: &Path,
    convention: Convention,
) -> Result<[[Confusion; NUM_HORIZONS]; 2], EvalError> {
    let pred_path = prediction_path(pred_dir, &w.current);
    let pred = read_forecast_file(&pred_path, ForecastGrid::Occ3d)?;
    let mut official: [Confusion; NUM_HORIZONS] = std::array::from_fn(|_| occ3d_confusion());
    let mut occ3d: [Confusion; NUM_HORIZONS] = std::array::from_fn(|_| occ3d_confusion());
    let metric_err = |source| EvalError::Metric {
        source,
        path: pred_path.clone(),
    };
    for h in 0..NUM_HORIZONS {
        let gt_path = occ_root.join(&w.future_gt[h]);
        if convention.occ3d() {
            let labels = Occ3dLabels::read(&gt_path)?;
            add_occ3d(
                &mut occ3d[h],
                &labels.semantics,
                &pred[h],
                &labels.mask_camera,
            )
            .map_err(metric_err)?;
            if convention.official() {
                add_forecastocc(&mut official[h], &labels.semantics, &pred[h])
                    .map_err(metric_err)?;
            }
        } else {
            let gt = read_semantics(&gt_path)?;
            add_forecastocc(&mut official[h], &gt, &pred[h]).map_err(metric_err)?;
        }
    }
    Ok([official, occ3d])
}

// ---------------------------------------------------------------------------------------------
// SemanticKITTI
// ---------------------------------------------------------------------------------------------

/// The forecasting samples of `split` under a SemanticKITTI root, sequences ascending (only the
/// split's sequences present on disk).
///
/// # Errors
/// No `sequences/` folder, or a voxel folder that cannot be listed.
pub fn kitti_split_samples(
    root: impl AsRef<Path>,
    split: KittiSplit,
) -> Result<(KittiLayout, Vec<KittiSample>), EvalError> {
    let layout = KittiLayout::discover(root)?;
    let mut samples = Vec::new();
    for &seq in split.sequences() {
        if layout.voxels_dir(seq).is_dir() {
            samples.extend(kitti_sequence_samples(&layout, seq)?);
        }
    }
    Ok((layout, samples))
}

/// The name of a KITTI split (`train`, `val`, `test`).
pub fn kitti_split_name(split: KittiSplit) -> &'static str {
    match split {
        KittiSplit::Train => "train",
        KittiSplit::Val => "val",
        KittiSplit::Test => "test",
    }
}

/// [`evaluate_kitti_with`] without a progress bar.
///
/// # Errors
/// As [`evaluate_kitti_with`].
pub fn evaluate_kitti(
    root: impl AsRef<Path>,
    pred_dir: impl AsRef<Path>,
    split: KittiSplit,
) -> Result<EvalResult, EvalError> {
    evaluate_kitti_with(
        root,
        pred_dir,
        split,
        ExtraFilePolicy::Warn,
        &ProgressBar::hidden(),
    )
}

/// Scores `pred_dir/<SS>/<FFFFFF>.npz` with the SSC metric against the targets `f+10, f+20,
/// f+30` of every sample of `split` (a missing `.invalid` masks nothing).
///
/// Extra files in `pred_dir` are handled as in [`evaluate_nuscenes_with`].
///
/// # Errors
/// No samples, missing predictions (counted, the first named), extra files with
/// [`ExtraFilePolicy::Error`], malformed files or raw label ids outside `learning_map` (named).
pub fn evaluate_kitti_with(
    root: impl AsRef<Path>,
    pred_dir: impl AsRef<Path>,
    split: KittiSplit,
    extra: ExtraFilePolicy,
    progress: &ProgressBar,
) -> Result<EvalResult, EvalError> {
    let root = root.as_ref();
    let pred_dir = pred_dir.as_ref();
    let (layout, samples) = kitti_split_samples(root, split)?;
    if samples.is_empty() {
        return Err(EvalError::NoSamples {
            reason: format!(
                "split `{}` has no forecasting sample (a sequence needs labelled frames f..f+30)",
                kitti_split_name(split)
            ),
            path: root.to_path_buf(),
        });
    }
    let keys: Vec<String> = samples
        .iter()
        .map(|s| kitti_key(s.sequence, s.frame))
        .collect();
    check_present(pred_dir, keys.iter().cloned())?;
    let extra = check_extra(pred_dir, keys.iter().map(String::as_str), extra)?;
    progress.set_length(samples.len() as u64);
    let parts = par_score(&samples, |s| {
        let r = score_kitti_sample(&layout, s, pred_dir);
        progress.inc(1);
        r
    })?;
    let mut total: [Confusion; NUM_HORIZONS] = std::array::from_fn(|_| ssc_confusion());
    for part in &parts {
        for (a, b) in total.iter_mut().zip(part) {
            a.merge(b);
        }
    }
    let per_window = keys
        .into_iter()
        .zip(parts)
        .map(|(key, c)| WindowConfusions {
            key,
            confusions: vec![(Metric::Ssc, c)],
        })
        .collect();
    Ok(EvalResult {
        dataset: DatasetKind::Kitti,
        split: kitti_split_name(split).to_string(),
        num_samples: samples.len(),
        official: None,
        occ3d: None,
        ssc: Some(MetricResult::from_confusions(Metric::Ssc, total)),
        extra,
        current_frame: false,
        provenance: Provenance::default(),
        windows: per_window,
    })
}

/// The SSC classes and 0/1 invalid bytes of a labelled frame.
pub(crate) fn kitti_target(
    layout: &KittiLayout,
    sequence: u32,
    frame: u32,
) -> Result<(Vec<u8>, Vec<u8>), OccDataError> {
    let raw =
        occ_data::kitti::read_ssc_label(layout.voxel_path(sequence, frame, VoxelFile::Label))?;
    let invalid_path = layout.voxel_path(sequence, frame, VoxelFile::Invalid);
    let invalid = if invalid_path.is_file() {
        occ_data::kitti::read_bits(&invalid_path)?
            .into_iter()
            .map(u8::from)
            .collect()
    } else {
        vec![0; raw.len()]
    };
    Ok((occ_data::kitti::ssc_classes(&raw), invalid))
}

fn score_kitti_sample(
    layout: &KittiLayout,
    s: &KittiSample,
    pred_dir: &Path,
) -> Result<[Confusion; NUM_HORIZONS], EvalError> {
    let pred_path = prediction_path(pred_dir, &kitti_key(s.sequence, s.frame));
    let pred = read_forecast_file(&pred_path, ForecastGrid::Kitti)?;
    let mut out: [Confusion; NUM_HORIZONS] = std::array::from_fn(|_| ssc_confusion());
    for (h, &target) in s.target_frames.iter().enumerate() {
        let (gt, invalid) = kitti_target(layout, s.sequence, target)?;
        add_ssc(&mut out[h], &gt, &pred[h], &invalid).map_err(|source| EvalError::Metric {
            source,
            path: pred_path.clone(),
        })?;
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Markdown
// ---------------------------------------------------------------------------------------------

fn cell(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "–".to_string()
    }
}

fn mean3(v: [f64; NUM_HORIZONS]) -> f64 {
    v.iter().sum::<f64>() / NUM_HORIZONS as f64
}

/// The paper's Table I for the headline convention of the first result (ForecastOcc for
/// nuScenes, SSC for KITTI): rows = methods, columns = mIoU and IoU at +1/+2/+3 s with their
/// average, and FPS (`–` when unknown or when a method lacks that convention).
pub fn table_markdown(results: &[(&str, &EvalResult, Option<f64>)]) -> String {
    let metric = results
        .iter()
        .find_map(|(_, r, _)| r.headline())
        .map_or(Metric::Official, |m| m.metric);
    table_markdown_metric(results, metric)
}

/// [`table_markdown`] for a chosen convention, preceded by a line naming it.
pub fn table_markdown_metric(
    results: &[(&str, &EvalResult, Option<f64>)],
    metric: Metric,
) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "_{}_\n", metric.description());
    s.push_str(
        "| Method | mIoU 1s | mIoU 2s | mIoU 3s | mIoU Avg. | IoU 1s | IoU 2s | IoU 3s | IoU Avg. | FPS |\n",
    );
    s.push_str("|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|\n");
    for (name, result, fps) in results {
        let _ = write!(s, "| {} |", escape_cell(name));
        match result.get(metric) {
            Some(m) => {
                for v in [m.miou(), m.iou()] {
                    for x in v {
                        let _ = write!(s, " {} |", cell(x));
                    }
                    let _ = write!(s, " {} |", cell(mean3(v)));
                }
            }
            None => s.push_str(&" – |".repeat(8)),
        }
        let _ = writeln!(
            s,
            " {} |",
            fps.map_or("–".to_string(), |f| format!("{f:.2}"))
        );
    }
    s
}

/// Per-class IoU, one table per horizon: rows = methods, columns = the classes of the mIoU.
pub fn class_table_markdown(results: &[(&str, &EvalResult)], metric: Metric) -> String {
    let classes: Vec<(usize, &str)> = metric.classes().collect();
    let mut s = String::new();
    for (h, label) in HORIZON_LABELS.iter().enumerate() {
        let _ = writeln!(s, "Per-class IoU at {label} ({}):\n", metric.name());
        s.push_str("| Method |");
        for (_, name) in &classes {
            let _ = write!(s, " {name} |");
        }
        s.push_str(" mIoU |\n|:--|");
        s.push_str(&"--:|".repeat(classes.len() + 1));
        s.push('\n');
        // every method is scored against the same GT: its share of the voxels per class
        if let Some(m) = results.iter().find_map(|(_, r)| r.get(metric)) {
            let c = &m.horizons[h].confusion;
            let row = |g: usize| (0..c.num_classes).map(|p| c.get(g, p)).sum::<u64>();
            let total: u64 = (0..c.num_classes).map(row).sum();
            s.push_str("| _GT voxels (%)_ |");
            for (g, _) in &classes {
                let share = 100.0 * row(*g) as f64 / total.max(1) as f64;
                let _ = write!(s, " _{share:.2}_ |");
            }
            s.push_str(" |\n");
        }
        for (name, result) in results {
            let _ = write!(s, "| {} |", escape_cell(name));
            match result.get(metric) {
                Some(m) => {
                    let sc = &m.horizons[h].scores;
                    for (c, _) in &classes {
                        let _ = write!(s, " {} |", cell(sc.class_iou[*c]));
                    }
                    let _ = write!(s, " {} |", cell(sc.miou));
                }
                None => s.push_str(&" – |".repeat(classes.len() + 1)),
            }
            s.push('\n');
        }
        s.push('\n');
    }
    s
}

fn escape_cell(s: &str) -> String {
    s.replace('|', "\\|")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn result_with(miou_scale: u64) -> EvalResult {
        // 2 voxels car->car and `miou_scale` free->car: IoU(car) = 2 / (2 + k).
        let confusions: [Confusion; 3] = std::array::from_fn(|h| {
            let mut c = occ3d_confusion();
            let k = miou_scale + h as u64;
            c.counts[4 * 18 + 4] = 2;
            c.counts[17 * 18 + 4] = k;
            c.counts[17 * 18 + 17] = 10;
            c
        });
        EvalResult {
            dataset: DatasetKind::Nuscenes,
            split: "val".into(),
            num_samples: 1,
            official: Some(MetricResult::from_confusions(
                Metric::Official,
                confusions.clone(),
            )),
            occ3d: Some(MetricResult::from_confusions(Metric::Occ3d, confusions)),
            ssc: None,
            extra: ExtraFiles::default(),
            current_frame: false,
            provenance: Provenance::default(),
            windows: Vec::new(),
        }
    }

    #[test]
    fn extra_files_are_classified_and_listed() {
        let dir = tempfile::tempdir().expect("tempdir");
        let files = [
            "tok.npz",
            "08/000000.npz",
            "other.npz",
            "08/000005.npz",
            "notes.txt",
            "tok.npy",
            "predict.json",
            "png/tok.png",
            "png/stray.txt",
        ];
        for f in files {
            let p = dir.path().join(f);
            std::fs::create_dir_all(p.parent().expect("parent")).expect("mkdir");
            std::fs::write(p, b"x").expect("write");
        }
        let extra = ExtraFiles::find(dir.path(), ["tok", "08/000000"]).expect("list");
        assert_eq!(extra.not_in_split, ["08/000005.npz", "other.npz"]);
        assert_eq!(extra.unexpected, ["notes.txt", "png/stray.txt", "tok.npy"]);
        let msg = extra.to_string();
        assert!(
            msg.starts_with("5 file(s) are not predictions")
                && msg.contains("2 prediction(s) for samples not in the split (08/000005.npz")
                && msg.contains("3 unexpected file(s) (notes.txt, png/stray.txt, tok.npy)"),
            "{msg}"
        );
        assert!(
            ExtraFiles::find(dir.path(), ["tok", "08/000000", "other", "08/000005"])
                .expect("list")
                .not_in_split
                .is_empty()
        );
        // many: the first EXTRA_FILES_SHOWN names and a count
        for i in 0..12 {
            std::fs::write(dir.path().join(format!("junk{i:02}.bin")), b"x").expect("write");
        }
        let msg = ExtraFiles::find(dir.path(), ["tok"])
            .expect("list")
            .to_string();
        assert!(
            msg.contains("15 unexpected file(s) (junk00.bin, ")
                && msg.contains("junk09.bin, ... and 5 more)")
                && !msg.contains("junk10.bin"),
            "{msg}"
        );
    }

    #[test]
    fn json_has_official_keys_and_null_for_undefined_occ3d_classes() {
        let v = result_with(2).to_json();
        let iou = v["+1s_iou"].as_f64().expect("number");
        assert!((iou - 50.0).abs() < 1e-9, "{iou}");
        assert!(v["+3s_iou_car"].as_f64().is_some());
        assert!(v["+2s_recall"].as_f64().is_some());
        assert_eq!(v["+1s_iou_others"].as_f64(), Some(0.0));
        assert!(v["occ3d"]["+1s_iou_others"].is_null());
        assert!((v["occ3d"]["+1s_miou"].as_f64().expect("n") - 50.0).abs() < 1e-9);
        assert_eq!(v["meta"]["dataset"], "nuscenes");
        assert_eq!(v["confusion"]["forecastocc"]["+1s"][17][4], 2);
    }

    #[test]
    fn table_has_paper_columns_and_dashes() {
        let a = result_with(2);
        let mut b = result_with(6);
        b.official = None;
        let t = table_markdown(&[("copy-current GT", &a, None), ("Naive", &b, Some(7.3))]);
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].contains("ForecastOcc official"), "{t}");
        assert!(lines[2].starts_with("| Method | mIoU 1s |") && lines[2].ends_with("FPS |"));
        // car IoU 50, 40, 33.33 over 17 classes; geometric IoU 50, 40, 33.33.
        assert!(
            lines[4].starts_with("| copy-current GT | 2.94 | 2.35 | 1.96 | 2.42 | 50.00 |"),
            "{t}"
        );
        assert!(lines[4].ends_with("| – |"), "{t}");
        assert_eq!(lines[5], format!("| Naive |{} 7.30 |", " – |".repeat(8)));
        let occ = table_markdown_metric(&[("Naive", &b, None)], Metric::Occ3d);
        assert!(occ.contains("| Naive | 25.00 |"), "{occ}");
        let classes = class_table_markdown(&[("x", &a)], Metric::Official);
        assert_eq!(classes.matches("Per-class IoU at").count(), 3);
        assert!(
            classes.contains("| Method | others | barrier |"),
            "{classes}"
        );
    }

    #[test]
    fn convention_parses() {
        for c in [Convention::Official, Convention::Occ3d, Convention::Both] {
            assert_eq!(c.as_str().parse::<Convention>(), Ok(c));
        }
        assert!("mask".parse::<Convention>().is_err());
    }
}
