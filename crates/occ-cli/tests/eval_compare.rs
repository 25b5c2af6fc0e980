//! `eval --against B`: both folders scored on the same windows, and the paired bootstrap of the
//! difference per horizon (crates/occ-eval/src/bootstrap.rs) in the tables and metrics.json.

use std::path::Path;

use crate::forecastocc_ok as forecastocc;

#[test]
fn eval_against_a_second_folder_reports_a_paired_bootstrap() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let data = s(&dir.path().join("data"));
    let (oracle, copy) = (
        s(&dir.path().join("future-gt")),
        s(&dir.path().join("copy-gt")),
    );
    forecastocc(&[
        "synth",
        "--scenes",
        "3",
        "--val-scenes",
        "1",
        "--keyframes",
        "10",
        "--image-size",
        "64x36",
        "--out",
        &data,
    ]);
    forecastocc(&["baseline", "future-gt", "--data", &data, "--out", &oracle]);
    forecastocc(&["baseline", "copy-gt", "--data", &data, "--out", &copy]);
    let metrics = dir.path().join("metrics.json");
    let out = forecastocc(&[
        "eval",
        "--pred",
        &oracle,
        "--data",
        &data,
        "--out",
        &s(&metrics),
        "--against",
        &copy,
        "--resamples",
        "300",
    ]);
    assert!(out.contains("| future-gt - copy-gt |"), "{out}");
    assert!(out.contains("300 resamples"), "{out}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&metrics).expect("read")).expect("json");
    let boot = &json["comparison"]["paired_bootstrap"];
    assert_eq!(json["comparison"]["b"], "copy-gt");
    let windows = json["windows"].as_array().expect("per-window scores");
    assert_eq!(boot["windows"].as_u64(), Some(windows.len() as u64));
    assert!(windows.len() >= 3, "{} windows", windows.len());
    for h in 0..3 {
        // the future itself beats repeating the present on every window
        let d = &boot["miou"][h];
        let (lo, obs) = (
            d["lo"].as_f64().expect("lo"),
            d["observed"].as_f64().expect("o"),
        );
        assert!(lo > 0.0 && obs >= lo, "+{}s: {d}", h + 1);
        // the oracle's own geometry is exact on each window (its mIoU is not 100 there: the
        // official convention counts a class absent from a window as IoU 0)
        assert_eq!(windows[0]["iou"][h].as_f64(), Some(100.0));
    }
    // a folder against itself: every difference is exactly zero
    let same = forecastocc(&[
        "eval",
        "--pred",
        &copy,
        "--data",
        &data,
        "--out",
        &s(&metrics),
        "--against",
        &copy,
    ]);
    assert!(same.contains("+0.00 [+0.00, +0.00]"), "{same}");
}
