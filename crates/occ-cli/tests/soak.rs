//! A bounded soak test: the resident memory (`VmRSS` of `/proc/PID/status`) of 300 training
//! steps and of `predict` over 200 windows levels off.
//!
//! Measured (tiny preset, one synthetic scene of 207 keyframes, 2 cores): training holds 84-94
//! MB from step 10 to step 300 with no trend; `predict` rises from 46.0 to 47.2 MB over its
//! first 110 windows and stays there. The limits: the peak over the last third of the run may
//! exceed the peak over the first third (after a warm-up) by at most [`TRAIN_GROWTH_MB`] /
//! [`PREDICT_GROWTH_MB`]. A leak of about 30 KB per training step or 40 KB per window would
//! fail it. `tools/bench/memory_curve.py` prints the curve of a longer run.

use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::{run_ok, s, tiny_train_args};

const STEPS: usize = 300;
const WINDOWS: usize = 200;
/// Allowed growth of the training peak, first third (after 30 steps) to last third.
const TRAIN_GROWTH_MB: f64 = 10.0;
/// Allowed growth of the predict peak, windows 20-80 to the last 60.
const PREDICT_GROWTH_MB: f64 = 8.0;

fn rss_mb(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib / 1024.0)
}

/// Runs `args`, sampling (progress, RSS MB) every 50 ms, where `progress` counts what the
/// command has done so far. Returns the samples.
fn sampled<S: AsRef<std::ffi::OsStr> + std::fmt::Debug>(
    args: &[S],
    progress: impl Fn() -> usize,
) -> Vec<(usize, f64)> {
    let mut child = crate::forecastocc(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let start = Instant::now();
    let mut samples = Vec::new();
    while child.try_wait().expect("try_wait").is_none() {
        if let Some(mb) = rss_mb(child.id()) {
            samples.push((progress(), mb));
        }
        assert!(start.elapsed() < Duration::from_secs(900), "{args:?} hangs");
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child.wait_with_output().expect("wait");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    samples
}

/// The peak RSS of the samples whose progress lies in `range`.
fn peak(samples: &[(usize, f64)], range: std::ops::Range<usize>) -> f64 {
    let mb: Vec<f64> = samples
        .iter()
        .filter(|(p, _)| range.contains(p))
        .map(|&(_, m)| m)
        .collect();
    assert!(mb.len() >= 3, "too few samples in {range:?}: {samples:?}");
    mb.into_iter().fold(0.0, f64::max)
}

fn lines(path: &Path) -> usize {
    std::fs::read_to_string(path).map_or(0, |t| t.lines().count())
}

fn files(dir: &Path) -> usize {
    std::fs::read_dir(dir).map_or(0, |d| {
        d.flatten()
            .filter(|e| e.file_name().to_string_lossy().ends_with(".npz"))
            .count()
    })
}

#[test]
fn memory_levels_off_over_300_steps_and_200_windows() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("soak");
    let _ = std::fs::remove_dir_all(&root);
    let (data, run, pred) = (root.join("data"), root.join("run"), root.join("pred"));
    // one training scene of 207 keyframes: 201 windows
    run_ok(&[
        "synth",
        "--format",
        "nuscenes",
        "--scenes",
        "1",
        "--val-scenes",
        "0",
        "--keyframes",
        "207",
        "--image-size",
        "32x18",
        "--out",
        s(&data),
    ]);

    let metrics = run.join("metrics.jsonl");
    let train = sampled(&tiny_train_args(&data, &run, STEPS as u64, 100, 0), || {
        lines(&metrics)
    });
    let (early, late) = (peak(&train, 30..130), peak(&train, 200..STEPS + 1));
    eprintln!("train RSS peak: steps 30-130 {early:.1} MB, 200-300 {late:.1} MB");
    assert!(
        late <= early + TRAIN_GROWTH_MB,
        "training memory grows: {early:.1} MB at steps 30-130, {late:.1} MB at 200-300"
    );

    let partial = root.join("pred.partial");
    let predict = sampled(
        &[
            "predict",
            "--weights",
            s(&run),
            "--data",
            s(&data),
            "--split",
            "train",
            "--pngs",
            "0",
            "--out",
            s(&pred),
        ],
        || files(&partial),
    );
    let written = files(&pred);
    assert!(written >= WINDOWS, "{written} windows");
    let (early, late) = (
        peak(&predict, 20..80),
        peak(&predict, written - 60..written + 1),
    );
    eprintln!("predict RSS peak: windows 20-80 {early:.1} MB, last 60 {late:.1} MB");
    assert!(
        late <= early + PREDICT_GROWTH_MB,
        "predict memory grows: {early:.1} MB at windows 20-80, {late:.1} MB at the last 60"
    );
}
