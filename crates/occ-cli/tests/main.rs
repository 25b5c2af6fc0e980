//! The integration tests of occ-cli, one target (one link) with a module per topic.

mod bench_train;
mod broken_pipe;
mod corruptions;
mod device;
mod disk_full;
mod eval_compare;
mod eval_record;
mod kill_resume;
mod odd_places;
mod preempt;
mod soak;
mod view;

use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Output};

/// The `forecastocc` binary with `args` (RUST_LOG removed, so log output is the default).
fn forecastocc<S: AsRef<OsStr>>(args: &[S]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_forecastocc"));
    c.args(args).env_remove("RUST_LOG");
    c
}

/// Runs `forecastocc` with `args`, asserts that it succeeded (showing its stderr otherwise) and
/// returns its output.
fn run_ok<S: AsRef<OsStr> + std::fmt::Debug>(args: &[S]) -> Output {
    let out = forecastocc(args).output().expect("forecastocc runs");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// [`run_ok`], returning its stdout.
fn forecastocc_ok(args: &[&str]) -> String {
    String::from_utf8_lossy(&run_ok(args).stdout).into_owned()
}

/// The sorted file names in `dir` (empty when it cannot be read).
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// `path` as UTF-8 text (the tests' own folders are).
fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Writes a synthetic nuScenes set of `scenes` x `keyframes` with `WxH` cameras to `out`.
fn synth_nuscenes(out: &Path, scenes: usize, keyframes: usize, size: &str) {
    let (scenes, keyframes) = (scenes.to_string(), keyframes.to_string());
    let mut args: Vec<&OsStr> = [
        "synth",
        "--format",
        "nuscenes",
        "--scenes",
        &scenes,
        "--keyframes",
        &keyframes,
        "--image-size",
        size,
        "--out",
    ]
    .into_iter()
    .map(OsStr::new)
    .collect();
    args.push(out.as_os_str());
    run_ok(&args);
}

/// `train` of the tiny preset's stage 1: `steps` steps from `data` into `run`, no warm-up, a
/// checkpoint every `checkpoint_every` steps, seed `seed`.
fn tiny_train_args(
    data: &Path,
    run: &Path,
    steps: u64,
    checkpoint_every: u64,
    seed: u64,
) -> Vec<String> {
    let (steps, every, seed) = (
        steps.to_string(),
        checkpoint_every.to_string(),
        seed.to_string(),
    );
    [
        "train",
        "--preset",
        "tiny",
        "--stage",
        "current",
        "--epochs",
        "1000",
        "--warmup",
        "0",
        "--checkpoint-every",
        &every,
        "--seed",
        &seed,
        "--max-steps",
        &steps,
        "--data",
        s(data),
        "--run",
        s(run),
    ]
    .map(String::from)
    .to_vec()
}
