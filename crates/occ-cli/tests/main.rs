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

/// Whether `name` is an atomic writer's temporary, `<name>.tmp-<pid>`.
fn is_temp(name: &str) -> bool {
    name.rsplit_once(".tmp-").is_some_and(|(b, pid)| {
        !b.is_empty() && !pid.is_empty() && pid.bytes().all(|c| c.is_ascii_digit())
    })
}

/// A parsed checkpoint file: header JSON and the raw tensor data.
struct Ckpt {
    /// The JSON header.
    header: serde_json::Value,
    /// The tensor data.
    data: Vec<u8>,
}

/// Reads a checkpoint file, checking that it is whole (the data length matches the header).
fn read_ckpt(path: &Path) -> Ckpt {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        bytes.len() >= 16 && &bytes[..8] == b"OCCCKPT1",
        "{}: magic",
        path.display()
    );
    let hlen = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes")) as usize;
    let header: serde_json::Value =
        serde_json::from_slice(&bytes[16..16 + hlen]).expect("checkpoint header");
    let data = bytes[16 + hlen..].to_vec();
    let want: u64 = header["tensors"]
        .as_array()
        .expect("tensors")
        .iter()
        .map(|t| t["len"].as_u64().expect("len") * 4)
        .sum();
    assert_eq!(
        data.len() as u64,
        want,
        "{}: a half checkpoint",
        path.display()
    );
    Ckpt { header, data }
}

/// Removes the wall-clock seconds from a loop state (the only non-deterministic field).
fn without_elapsed(mut state: serde_json::Value) -> serde_json::Value {
    state
        .as_object_mut()
        .expect("state object")
        .remove("elapsed_s")
        .expect("elapsed_s");
    state
}
