//! Reference predictions that need no model, written in the [`crate::predictions`] layout, to
//! sanity-check the metric (official-spec.md §9, data-formats.md §3.4) and the demo.
//!
//! - [`copy_current_gt`] — **"copy-current GT" (oracle input)**: the *ground truth* of the
//!   current frame repeated for all three horizons. It sees the true present, so it is not a
//!   method; it is an upper-ish reference for "nothing moves". It is distinct from the issue's
//!   **copy-current** baseline, which repeats a *model's* current-frame prediction.
//! - [`future_gt_oracle`] — the future GT itself: scores IoU 100 (and the Occ3D mIoU 100), the
//!   ForecastOcc mIoU `100 · present classes / 17`. A test of the evaluation plumbing.
//!
//! SemanticKITTI GT carries 255 (ignore / invalid), which is no prediction class: those voxels
//! are written as 0 (empty); they are excluded from the metric anyway when the GT is the target,
//! but not when the current frame's ignore region differs from the future frame's.

use std::path::Path;

use indicatif::ProgressBar;
use occ_core::classes::KITTI_IGNORE;
use occ_data::kitti::KittiSplit;
use occ_data::nuscenes::Split;
use occ_data::occ3d::read_semantics;
use occ_data::window::build_windows;
use rayon::prelude::*;

use crate::evaluate::{EvalError, kitti_split_samples, kitti_target, load_nuscenes};
use crate::predictions::{ForecastGrid, kitti_key, write_forecast};

/// Table label of [`copy_current_gt`].
pub const COPY_CURRENT_GT_NAME: &str = "copy-current GT (oracle input)";

/// Table label of [`future_gt_oracle`].
pub const FUTURE_GT_ORACLE_NAME: &str = "future GT (oracle)";

/// Which frame a GT baseline copies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Source {
    Current,
    Future,
}

/// Writes the "copy-current GT" prediction of every window of `split` (nuScenes) into `out`.
/// Returns the number of files written.
///
/// # Errors
/// Dataset or GT files that cannot be read, or I/O (naming the file).
pub fn copy_current_gt(
    data_root: impl AsRef<Path>,
    out: impl AsRef<Path>,
    split: Split,
    progress: &ProgressBar,
) -> Result<usize, EvalError> {
    nuscenes_gt_baseline(
        data_root.as_ref(),
        out.as_ref(),
        split,
        Source::Current,
        progress,
    )
}

/// Writes the future GT of every window of `split` (nuScenes) as its prediction into `out`.
///
/// # Errors
/// As [`copy_current_gt`].
pub fn future_gt_oracle(
    data_root: impl AsRef<Path>,
    out: impl AsRef<Path>,
    split: Split,
    progress: &ProgressBar,
) -> Result<usize, EvalError> {
    nuscenes_gt_baseline(
        data_root.as_ref(),
        out.as_ref(),
        split,
        Source::Future,
        progress,
    )
}

fn nuscenes_gt_baseline(
    data_root: &Path,
    out: &Path,
    split: Split,
    source: Source,
    progress: &ProgressBar,
) -> Result<usize, EvalError> {
    let nusc = load_nuscenes(data_root)?;
    let windows = build_windows(&nusc, split)?;
    progress.set_length(windows.len() as u64);
    let results: Vec<Result<(), EvalError>> = windows
        .par_iter()
        .map(|w| {
            let horizons: [Vec<u8>; 3] = match source {
                Source::Current => {
                    let current = read_semantics(data_root.join(&w.current_gt))?;
                    [current.clone(), current.clone(), current]
                }
                Source::Future => {
                    let [a, b, c] = &w.future_gt;
                    [
                        read_semantics(data_root.join(a))?,
                        read_semantics(data_root.join(b))?,
                        read_semantics(data_root.join(c))?,
                    ]
                }
            };
            write_forecast(out, &w.current, &horizons, ForecastGrid::Occ3d)?;
            progress.inc(1);
            Ok(())
        })
        .collect();
    results.into_iter().collect::<Result<Vec<()>, _>>()?;
    Ok(windows.len())
}

/// The SemanticKITTI "copy-current GT": the current frame's SSC classes (255 written as 0)
/// for all three horizons, for every sample of `split`.
///
/// # Errors
/// As [`copy_current_gt`].
pub fn copy_current_gt_kitti(
    root: impl AsRef<Path>,
    out: impl AsRef<Path>,
    split: KittiSplit,
    progress: &ProgressBar,
) -> Result<usize, EvalError> {
    let out = out.as_ref();
    let (layout, samples) = kitti_split_samples(root, split)?;
    progress.set_length(samples.len() as u64);
    let results: Vec<Result<(), EvalError>> = samples
        .par_iter()
        .map(|s| {
            let (mut classes, _) = kitti_target(&layout, s.sequence, s.frame)?;
            for c in &mut classes {
                if *c == KITTI_IGNORE {
                    *c = 0;
                }
            }
            let horizons = [classes.clone(), classes.clone(), classes];
            write_forecast(
                out,
                &kitti_key(s.sequence, s.frame),
                &horizons,
                ForecastGrid::Kitti,
            )?;
            progress.inc(1);
            Ok(())
        })
        .collect();
    results.into_iter().collect::<Result<Vec<()>, _>>()?;
    Ok(samples.len())
}

/// For tests: a small synthetic nuScenes set (seed 5, 2 scenes x 8 keyframes, 96x54 images)
/// and the future-GT oracle's predictions of its val split: `(data, predictions, files)`.
#[cfg(test)]
pub(crate) fn oracle_on_a_small_set() -> (tempfile::TempDir, tempfile::TempDir, usize) {
    let data = tempfile::tempdir().expect("tempdir");
    let config = occ_synth::NuScenesSynthConfig {
        seed: 5,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    };
    occ_synth::write_nuscenes(&config, data.path(), &ProgressBar::hidden()).expect("synth");
    let pred = tempfile::tempdir().expect("tempdir");
    let n = future_gt_oracle(data.path(), pred.path(), Split::Val, &ProgressBar::hidden())
        .expect("oracle");
    (data, pred, n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{Convention, ExtraFilePolicy, evaluate_nuscenes_with};
    use crate::predictions::prediction_path;

    #[test]
    fn eval_warns_about_an_extra_file_and_strict_fails_naming_it() {
        let (data, pred, n) = oracle_on_a_small_set();
        assert_eq!(n, 2);
        let eval = |policy| {
            evaluate_nuscenes_with(
                data.path(),
                pred.path(),
                Split::Val,
                Convention::Official,
                policy,
                &ProgressBar::hidden(),
            )
        };
        // clean folder: nothing to report either way
        assert!(
            eval(ExtraFilePolicy::Error)
                .expect("clean")
                .extra
                .is_empty()
        );
        std::fs::write(pred.path().join("stale-notes.txt"), b"x").expect("write");
        // a prediction of a train-split sample is not part of val
        let train = build_windows(&load_nuscenes(data.path()).expect("load"), Split::Train)
            .expect("windows");
        let train_key = &train[0].current;
        std::fs::copy(
            std::fs::read_dir(pred.path())
                .expect("dir")
                .map(|e| e.expect("entry").path())
                .find(|p| p.extension().is_some_and(|e| e == "npz"))
                .expect("a prediction"),
            prediction_path(pred.path(), train_key),
        )
        .expect("copy");
        let r = eval(ExtraFilePolicy::Warn).expect("warn only");
        assert!((r.official.as_ref().expect("official").iou()[0] - 100.0).abs() < 1e-9);
        assert_eq!(r.extra.unexpected, ["stale-notes.txt"]);
        assert_eq!(r.extra.not_in_split, [format!("{train_key}.npz")]);
        let err = eval(ExtraFilePolicy::Error)
            .expect_err("strict")
            .to_string();
        assert!(
            err.contains("stale-notes.txt")
                && err.contains(&format!("{train_key}.npz"))
                && err.contains("--strict"),
            "{err}"
        );
    }
}
