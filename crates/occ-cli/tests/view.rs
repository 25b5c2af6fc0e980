//! `forecastocc view`: one self-contained HTML page per sample with the ground truth and the
//! forecasts (the page itself is tested in a browser by tools/test_viewer.sh), and clear errors
//! for files that are not forecasts and samples that start no window.

use std::path::Path;
use std::process::{Command, Output};

use crate::forecastocc_ok as ok;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_forecastocc"))
        .args(args)
        .output()
        .expect("runs")
}

fn fails(args: &[&str]) -> String {
    let out = run(args);
    assert_eq!(out.status.code(), Some(2), "{args:?} should fail");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The JSON data block of a page.
fn data_of(html: &str) -> serde_json::Value {
    let start = html.find("id=\"occ-data\">").expect("data block") + 14;
    let end = start + html[start..].find("</script>").expect("end");
    serde_json::from_str(&html[start..end].replace("<\\/", "</")).expect("json")
}

#[test]
fn view_writes_one_offline_page_with_gt_and_forecasts() {
    let dir = tempfile::tempdir().expect("tempdir");
    let s = |p: &Path| p.to_str().expect("utf-8").to_string();
    let data = s(&dir.path().join("data"));
    let (copy, future) = (dir.path().join("copy"), dir.path().join("future"));
    ok(&[
        "synth",
        "--scenes",
        "2",
        "--keyframes",
        "7",
        "--image-size",
        "64x36",
        "--out",
        &data,
    ]);
    ok(&["baseline", "copy-gt", "--data", &data, "--out", &s(&copy)]);
    ok(&[
        "baseline",
        "future-gt",
        "--data",
        &data,
        "--out",
        &s(&future),
    ]);
    let file = std::fs::read_dir(&copy)
        .expect("dir")
        .map(|e| e.expect("entry").path())
        .find(|p| p.extension().is_some_and(|e| e == "npz"))
        .expect("a prediction");
    let token = file.file_stem().and_then(|t| t.to_str()).expect("token");
    let out = dir.path().join("view.html");
    let stdout = ok(&[
        "view",
        &s(&file),
        &s(&future.join(format!("{token}.npz"))),
        "--gt",
        &data,
        "--name",
        "copy-current GT",
        "--out",
        &s(&out),
    ]);
    assert!(stdout.contains("3 panels"), "{stdout}");
    let html = std::fs::read_to_string(&out).expect("page");
    assert!(
        !html.contains("src=\"http"),
        "no CDN: everything is inlined"
    );
    let d = data_of(&html);
    let names: Vec<&str> = d["panels"]
        .as_array()
        .expect("panels")
        .iter()
        .map(|p| p["name"].as_str().expect("name"))
        .collect();
    assert_eq!(names, ["ground truth", "copy-current GT", "future"]);
    assert_eq!(d["panels"][0]["masked"], true);
    assert!(d["subtitle"].as_str().expect("s").contains(token));

    // a file that is not a forecast, a sample that starts no window, more names than files
    let labels = std::fs::read_dir(dir.path().join("data/gts"))
        .expect("gts")
        .flat_map(|scene| std::fs::read_dir(scene.expect("scene").path()).expect("scene dir"))
        .map(|s| s.expect("sample").path().join("labels.npz"))
        .next()
        .expect("a labels.npz");
    let err = fails(&["view", &s(&labels), "--out", &s(&out)]);
    assert!(err.contains("labels.npz"), "{err}");
    let err = fails(&[
        "view",
        &s(&file),
        "--gt",
        &data,
        "--sample",
        "no-such-token",
        "--out",
        &s(&out),
    ]);
    assert!(
        err.contains("no-such-token is not the current keyframe"),
        "{err}"
    );
    let err = fails(&["view", &s(&file), "--name", "a", "--name", "b"]);
    assert!(
        err.contains("2 --name values for 1 forecast files"),
        "{err}"
    );
    // the failed runs left the page as it was
    assert_eq!(std::fs::read_to_string(&out).expect("page"), html);
}
