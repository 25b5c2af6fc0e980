//! The metric card: what a number in `metrics.json` means, written beside it. Papers in this
//! field compare mIoUs computed under different conventions without saying so; each of our
//! results says which convention (mask, and what an absent class counts), which horizons
//! (keyframe offsets), which lifting mode, which model and weights (with their sha256), and
//! which split and how many windows.
//!
//! Conventions: official-spec.md §9 (ForecastOcc), data-formats.md §2.5 (Occ3D) and §3.4
//! (SemanticKITTI SSC); horizons: official-spec.md §9 (nuScenes keyframes r+2, r+4, r+6 at
//! 2 Hz), data-formats.md §3 (KITTI frames f+10, f+20, f+30 at 10 Hz); lifting: official-spec.md
//! §1.7. The model and weights come from the `predict.json` that `forecastocc predict` writes
//! into its prediction folder; predictions made by other tools have none, and the card says so.

use std::fmt::Write as _;

use serde_json::{Value, json};

use crate::evaluate::{DatasetKind, EvalResult, Metric};
use crate::predictions::HORIZON_LABELS;
pub use crate::provenance::Provenance;

/// How a convention scores, in words: (mask, absent classes, classes in the mean).
fn convention_terms(metric: Metric) -> (&'static str, &'static str, &'static str) {
    match metric {
        Metric::Official => (
            "none: every voxel of the 200x200x16 volume",
            "counts as IoU 0 (the official code's 1e-6 epsilon)",
            "classes 0..16 (17 semantic classes)",
        ),
        Metric::Occ3d => (
            "mask_camera: only voxels the cameras observe",
            "dropped from the mean (nanmean)",
            "classes 0..16 present in GT or prediction",
        ),
        Metric::Ssc => (
            "SSC: .invalid voxels and label 255 excluded",
            "counts as IoU 0",
            "classes 1..19 (0 = empty is not in the mean)",
        ),
    }
}

fn lifting_words(lifting: Option<&str>) -> &'static str {
    match lifting {
        Some("all") => "all horizons lifted (our default)",
        Some("official_compat") => {
            "official compat: only +1 s lifted, as the released code does (official-spec §1.7)"
        }
        Some(_) => "as recorded in predict.json",
        None => "unknown (no predict.json)",
    }
}

fn horizon_terms(result: &EvalResult) -> (Vec<i64>, &'static str) {
    match (result.dataset, result.current_frame) {
        (_, true) => (vec![0, 0, 0], "current frame t in every horizon slot"),
        (DatasetKind::Nuscenes, false) => (
            vec![2, 4, 6],
            "keyframes t+2, t+4, t+6 at 2 Hz = +1, +2, +3 s",
        ),
        (DatasetKind::Kitti, false) => (
            vec![10, 20, 30],
            "frames f+10, f+20, f+30 at 10 Hz = +1, +2, +3 s",
        ),
    }
}

/// The `card` section of `metrics.json`.
pub fn card_json(result: &EvalResult) -> Value {
    let prov = &result.provenance;
    let conventions: Vec<Value> = result
        .metrics()
        .iter()
        .map(|m| {
            let (mask, absent, classes) = convention_terms(m.metric);
            json!({"name": m.metric.name(), "mask": mask, "absent_class": absent, "mean_over": classes})
        })
        .collect();
    let (offsets, words) = horizon_terms(result);
    let model = prov.record.as_ref().map(|record| {
        json!({
            "method": prov.method,
            "architecture": prov.architecture,
            "weights": prov.weights,
            "weights_format": prov.weights_format,
            "weights_sha256": prov.weights_sha256,
            "ema": prov.used_ema,
            "record": record.display().to_string(),
        })
    });
    json!({
        "conventions": conventions,
        "horizons": {"labels": HORIZON_LABELS, "offsets": offsets, "definition": words},
        "lifting": prov.lifting.clone().unwrap_or_else(|| "unknown".into()),
        "lifting_definition": lifting_words(prov.lifting.as_deref()),
        "model": model,
        "split": result.split,
        "windows": result.num_samples,
    })
}

/// The card as the lines `eval` prints under its table.
pub fn card_text(result: &EvalResult) -> String {
    let prov = &result.provenance;
    let mut out = String::from("Metric card\n");
    for m in result.metrics() {
        let (mask, absent, classes) = convention_terms(m.metric);
        let _ = writeln!(
            out,
            "  {:<12} mask: {mask}; absent class: {absent}; mean over {classes}",
            m.metric.name()
        );
    }
    let (offsets, words) = horizon_terms(result);
    let _ = writeln!(out, "  horizons     {words} (offsets {offsets:?})");
    let _ = writeln!(
        out,
        "  lifting      {}",
        lifting_words(prov.lifting.as_deref())
    );
    match &prov.record {
        Some(_) => {
            let _ = writeln!(
                out,
                "  model        {} · {} · weights {} ({}, sha256 {}){}",
                prov.method.as_deref().unwrap_or("?"),
                prov.architecture.as_deref().unwrap_or("?"),
                prov.weights.as_deref().unwrap_or("?"),
                prov.weights_format.as_deref().unwrap_or("?"),
                prov.weights_sha256
                    .as_deref()
                    .map_or("not recorded", short_hash),
                match prov.used_ema {
                    Some(true) => ", EMA",
                    _ => "",
                }
            );
        }
        None => {
            let _ = writeln!(
                out,
                "  model        unknown: the prediction folder has no predict.json"
            );
        }
    }
    let _ = writeln!(
        out,
        "  data         split {}, {} windows",
        result.split, result.num_samples
    );
    out
}

fn short_hash(h: &str) -> &str {
    h.get(..16).unwrap_or(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn provenance_from_predict_json_and_without_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert_eq!(Provenance::read(dir.path()), (Provenance::default(), None));
        std::fs::write(dir.path().join("predict.json"), "{oops").expect("write");
        let (p, warning) = Provenance::read(dir.path());
        assert_eq!(p, Provenance::default());
        assert!(warning.expect("warning").contains("not JSON"));
        std::fs::write(
            dir.path().join("predict.json"),
            r#"{"method":"forecastocc","architecture":"preset official_nuscenes",
                "checkpoint":"w.pth","weights_format":"pth","weights_sha256":"ab12",
                "used_ema":false,"lifting":"official_compat","end_to_end_fps":0.5}"#,
        )
        .expect("write");
        let (p, warning) = Provenance::read(dir.path());
        assert!(warning.is_none());
        assert!(p.official_compat());
        assert_eq!(p.weights.as_deref(), Some("w.pth"));
        assert_eq!(p.weights_sha256.as_deref(), Some("ab12"));
        assert_eq!(p.fps, Some(0.5));
    }
}
