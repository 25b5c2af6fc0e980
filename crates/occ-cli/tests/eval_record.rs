//! `eval` shows what `predict` recorded in `predict.json`: its end-to-end windows/s in the FPS
//! column (unless `--fps` is given), the official-compat horizon lifting in the method name, and
//! the metric card (under the table and as `card` in metrics.json).

use std::path::Path;

use crate::forecastocc_ok as forecastocc;

fn row<'a>(table: &'a str, name: &str) -> &'a str {
    table
        .lines()
        .find(|l| l.starts_with(&format!("| {name}")))
        .unwrap_or_else(|| panic!("no row {name} in\n{table}"))
}

#[test]
fn eval_shows_the_recorded_fps_and_lifting() {
    let dir = tempfile::tempdir().expect("tempdir");
    let data = dir.path().join("data");
    let pred = dir.path().join("pred");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    forecastocc(&[
        "synth",
        "--scenes",
        "2",
        "--keyframes",
        "7",
        "--image-size",
        "64x36",
        "--out",
        &s(&data),
    ]);
    forecastocc(&[
        "baseline",
        "copy-gt",
        "--data",
        &s(&data),
        "--out",
        &s(&pred),
    ]);
    let metrics = s(&dir.path().join("metrics.json"));
    let (pred_s, data_s) = (s(&pred), s(&data));
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval", "--pred", &pred_s, "--data", &data_s, "--out", &metrics,
        ];
        args.extend_from_slice(extra);
        forecastocc(&args)
    };
    let card = || -> serde_json::Value {
        let text = std::fs::read_to_string(&metrics).expect("metrics.json");
        serde_json::from_str::<serde_json::Value>(&text).expect("json")["card"].clone()
    };
    // nothing recorded: no FPS, the folder's name, a card that says the model is unknown
    let plain = eval(&[]);
    assert!(
        row(&plain, "pred |").trim_end().ends_with("| – |"),
        "{plain}"
    );
    assert!(plain.contains("Metric card\n"), "{plain}");
    assert!(plain.contains("model        unknown: the prediction folder has no predict.json"));
    let c = card();
    assert_eq!(c["model"], serde_json::Value::Null);
    assert_eq!(c["lifting"], "unknown");
    assert_eq!(c["split"], "val");
    assert_eq!(c["windows"], 1, "2 scenes x 7 keyframes: one val window");
    assert_eq!(c["horizons"]["offsets"], serde_json::json!([2, 4, 6]));
    let names: Vec<&str> = c["conventions"]
        .as_array()
        .expect("conventions")
        .iter()
        .map(|v| v["name"].as_str().expect("name"))
        .collect();
    assert_eq!(names, ["forecastocc", "occ3d"]);
    assert!(
        c["conventions"][1]["mask"]
            .as_str()
            .expect("mask")
            .starts_with("mask_camera")
    );
    assert!(
        c["conventions"][0]["absent_class"]
            .as_str()
            .expect("a")
            .contains("IoU 0")
    );
    assert!(
        c["conventions"][1]["absent_class"]
            .as_str()
            .expect("a")
            .contains("nanmean")
    );
    let current = eval(&["--current-frame"]);
    assert!(
        current.contains("current frame t in every horizon slot"),
        "{current}"
    );
    assert_eq!(card()["horizons"]["offsets"], serde_json::json!([0, 0, 0]));
    std::fs::write(
        pred.join("predict.json"),
        r#"{"end_to_end_fps": 2.5, "lifting": "official_compat", "method": "forecast",
            "architecture": "preset official_nuscenes", "checkpoint": "official.pth",
            "weights_format": "pth", "weights_sha256": "0123456789abcdef0123", "used_ema": false}"#,
    )
    .expect("write");
    let recorded = eval(&[]);
    let r = row(&recorded, "pred (official-compat lifting) |");
    assert!(r.trim_end().ends_with("| 2.50 |"), "{r}");
    assert!(
        recorded.contains(
            "model        forecast · preset official_nuscenes · weights official.pth (pth, \
             sha256 0123456789abcdef)"
        ),
        "{recorded}"
    );
    assert!(recorded.contains("lifting      official compat: only +1 s lifted"));
    let c = card();
    assert_eq!(c["lifting"], "official_compat");
    assert_eq!(c["model"]["weights_sha256"], "0123456789abcdef0123");
    assert_eq!(c["model"]["architecture"], "preset official_nuscenes");
    let md = std::fs::read_to_string(dir.path().join("metrics.md")).expect("md");
    assert!(md.contains("Metric card"), "the .md carries the card too");
    // --fps wins over the record
    let given = eval(&["--fps", "7"]);
    let r = row(&given, "pred (official-compat lifting) |");
    assert!(r.trim_end().ends_with("| 7.00 |"), "{r}");
}
