//! `eval` shows what `predict` recorded in `predict.json`: its end-to-end windows/s in the FPS
//! column (unless `--fps` is given) and the official-compat horizon lifting in the method name.

use std::path::Path;
use std::process::Command;

fn forecastocc(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_forecastocc"))
        .args(args)
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{args:?}: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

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
    // nothing recorded: no FPS, the folder's name
    let plain = eval(&[]);
    assert!(
        row(&plain, "pred |").trim_end().ends_with("| – |"),
        "{plain}"
    );
    std::fs::write(
        pred.join("predict.json"),
        r#"{"end_to_end_fps": 2.5, "lifting": "official_compat"}"#,
    )
    .expect("write");
    let recorded = eval(&[]);
    let r = row(&recorded, "pred (official-compat lifting) |");
    assert!(r.trim_end().ends_with("| 2.50 |"), "{r}");
    // --fps wins over the record
    let given = eval(&["--fps", "7"]);
    let r = row(&given, "pred (official-compat lifting) |");
    assert!(r.trim_end().ends_with("| 7.00 |"), "{r}");
}
