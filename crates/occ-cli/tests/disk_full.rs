//! A disk that fills up: `train` (a checkpoint write), `predict` (a prediction file) and `eval`
//! (its report) on a small tmpfs that runs out of space while they write. Each stops with
//! status 2 and an error naming the file and "No space left on device"; what stood before stays
//! intact (the previous checkpoint resumes the run to its end) and no partial file is left.
//!
//! The tmpfs lives in a private user + mount namespace (`unshare --user --map-root-user
//! --mount`), so the test needs no privilege and the mount vanishes with the shell that made it:
//! nothing is left on the machine. A script inside the namespace runs the command, fills the
//! disk at the right moment and copies what the command left to a normal folder for the checks.

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::{run_ok, s, synth_nuscenes, tiny_train_args};

const BIN: &str = env!("CARGO_BIN_EXE_forecastocc");
const NO_SPACE: &str = "No space left on device";

/// Runs `script` with `sh -eu` in a fresh user + mount namespace where `$FS` is an empty tmpfs
/// of `size_kib` KiB, `$BIN` the binary and `$KEEP` a normal folder to copy results into.
/// `script` must print `rc=<status>` of the command under test. Returns (status, stderr of the
/// whole script).
fn in_small_fs(root: &Path, size_kib: u64, script: &str) -> (i32, String) {
    let fs = root.join("fs");
    let keep = root.join("keep");
    std::fs::create_dir_all(&fs).expect("mount point");
    std::fs::create_dir_all(&keep).expect("keep");
    let full = format!("mount -t tmpfs -o size={size_kib}k occ-test \"$FS\"\n{script}");
    let out = Command::new("unshare")
        .args(["--user", "--map-root-user", "--mount", "sh", "-euc", &full])
        .env("FS", &fs)
        .env("BIN", BIN)
        .env("KEEP", &keep)
        .env_remove("RUST_LOG")
        .output()
        .expect("unshare runs (util-linux)");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "the namespace script failed: {stdout}\n{stderr}"
    );
    let rc = stdout
        .lines()
        .find_map(|l| l.strip_prefix("rc="))
        .unwrap_or_else(|| panic!("no rc= line: {stdout}\n{stderr}"))
        .trim()
        .parse()
        .expect("rc");
    // the mount point is empty again outside the namespace
    assert!(
        std::fs::read_dir(&fs).expect("fs").next().is_none(),
        "the tmpfs is visible outside its namespace"
    );
    (rc, stderr)
}

/// Shell: fill `$FS` up, then free `kib` KiB again.
fn fill_leaving(kib: u64) -> String {
    format!(
        "dd if=/dev/zero of=\"$FS/filler\" bs=4k 2>/dev/null || true\n\
         truncate -s -{kib}K \"$FS/filler\"\n"
    )
}

/// Shell for [`in_small_fs`]: `prepare`, then the disk filled up to `free_kib` KiB, then
/// `forecastocc COMMAND` with its stderr in `$KEEP/stderr`, then what is left on the disk
/// copied to `$KEEP`, and its status printed as `rc=`.
fn run_on_a_full_disk(prepare: &str, free_kib: u64, command: &str) -> String {
    format!(
        "{prepare}{}\
         rc=0; \"$BIN\" {command} >/dev/null 2>\"$KEEP/stderr\" || rc=$?\n\
         rm \"$FS/filler\"; cp -a \"$FS/.\" \"$KEEP/\"\n\
         echo rc=$rc\n",
        fill_leaving(free_kib)
    )
}

fn names_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).expect("dir").flatten() {
        let p = e.path();
        if p.is_dir() {
            names_under(&p, out);
        }
        out.push(p);
    }
}

fn temporaries(dir: &Path) -> Vec<PathBuf> {
    let mut all = Vec::new();
    names_under(dir, &mut all);
    all.into_iter()
        .filter(|p| {
            let n = p.file_name().map(|n| n.to_string_lossy().into_owned());
            n.is_some_and(|n| n.contains(".tmp-") || n.ends_with(".partial"))
        })
        .collect()
}

/// A small dataset and a 2-step run of the tiny preset on the normal disk, shared by the tests.
fn setup() -> (PathBuf, PathBuf) {
    static ONE_WRITER: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = ONE_WRITER.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("disk_full_setup");
    let (data, run) = (root.join("data"), root.join("run"));
    if !run.join("checkpoints").is_dir() {
        let _ = std::fs::remove_dir_all(&root);
        synth_nuscenes(&data, 2, 30, "64x36");
        run_ok(&train_args(&data, &run, 2));
    }
    (data, run)
}

fn train_args(data: &Path, run: &Path, steps: u64) -> Vec<String> {
    tiny_train_args(data, run, steps, 2, 3)
}

#[test]
fn a_checkpoint_that_does_not_fit_stops_training_and_keeps_the_previous_one() {
    let (data, _) = setup();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("disk_full_train");
    let _ = std::fs::remove_dir_all(&root);
    let args = train_args(&data, Path::new("$FS/run"), 40)
        .iter()
        .map(|a| {
            if a.starts_with('$') {
                format!("\"{a}\"")
            } else {
                format!("'{a}'")
            }
        })
        .collect::<Vec<_>>()
        .join(" ");
    // once the first checkpoint is committed, leave 256 KiB: enough for the metrics lines and a
    // side file, not for the next 6 MB checkpoint
    let script = format!(
        "\"$BIN\" {args} >/dev/null 2>\"$FS/stderr\" & pid=$!\n\
         while [ ! -e \"$FS/run/checkpoints/step-00000002.ckpt\" ] && kill -0 $pid 2>/dev/null; do sleep 0.01; done\n\
         {}\
         rc=0; wait $pid || rc=$?\n\
         rm \"$FS/filler\"; cp -a \"$FS/.\" \"$KEEP/\"\n\
         echo rc=$rc\n",
        fill_leaving(256)
    );
    let (rc, _) = in_small_fs(&root, 24 * 1024, &script);
    let keep = root.join("keep");
    let err = std::fs::read_to_string(keep.join("stderr")).expect("stderr");
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains(NO_SPACE), "{err}");
    assert!(
        err.contains("/run/checkpoints/step-") && err.contains(".ckpt"),
        "the error does not name the checkpoint: {err}"
    );
    let run = keep.join("run");
    assert!(temporaries(&run).is_empty(), "{:?}", temporaries(&run));
    // each standing checkpoint has its side file (no orphan of the failed one), and the newest
    // resumes the run to its end on a disk with room
    let ckpts: Vec<String> = std::fs::read_dir(run.join("checkpoints"))
        .expect("checkpoints")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    for n in &ckpts {
        let other = match n.strip_suffix(".ckpt") {
            Some(stem) => format!("{stem}.json"),
            None => n.replace(".json", ".ckpt"),
        };
        assert!(ckpts.contains(&other), "{n} alone: {ckpts:?}");
    }
    assert!(!ckpts.is_empty());
    let mut resume = train_args(&data, &run, 40);
    resume.push("--resume".into());
    let out = run_ok(&resume);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.starts_with("40 steps ("), "{stdout}");
}

#[test]
fn predictions_that_do_not_fit_stop_predict_and_leave_nothing() {
    let (data, run) = setup();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("disk_full_predict");
    let _ = std::fs::remove_dir_all(&root);
    // room for the bookkeeping and a few of the 23 prediction files (2.8 KB each)
    let command = format!(
        "predict --weights '{}' --data '{}' --pngs 0 --out \"$FS/pred\"",
        s(&run),
        s(&data)
    );
    let script = run_on_a_full_disk("", 20, &command);
    let (rc, _) = in_small_fs(&root, 1024, &script);
    let keep = root.join("keep");
    let err = std::fs::read_to_string(keep.join("stderr")).expect("stderr");
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains(NO_SPACE), "{err}");
    assert!(
        err.contains(".npz"),
        "the error does not name the file: {err}"
    );
    assert_eq!(err.matches(NO_SPACE).count(), 1, "said once: {err}");
    let left: Vec<String> = std::fs::read_dir(&keep)
        .expect("keep")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(left, ["stderr"], "predict left files behind");
}

#[test]
fn a_report_that_does_not_fit_stops_eval_and_leaves_no_partial_file() {
    let (data, run) = setup();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("disk_full_eval");
    let _ = std::fs::remove_dir_all(&root);
    let pred = root.join("pred");
    run_ok(&[
        "predict",
        "--weights",
        s(&run),
        "--data",
        s(&data),
        "--pngs",
        "0",
        "--out",
        s(&pred),
    ]);
    let command = format!(
        "eval --pred '{}' --data '{}' --out \"$FS/report/metrics.json\"",
        s(&pred),
        s(&data)
    );
    let script = run_on_a_full_disk("mkdir \"$FS/report\"\n", 0, &command);
    let (rc, _) = in_small_fs(&root, 1024, &script);
    let keep = root.join("keep");
    let err = std::fs::read_to_string(keep.join("stderr")).expect("stderr");
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains(NO_SPACE), "{err}");
    assert!(
        err.contains("/report/metrics."),
        "the error does not name the file: {err}"
    );
    let report = keep.join("report");
    assert!(
        temporaries(&report).is_empty(),
        "{:?}",
        temporaries(&report)
    );
    assert!(
        std::fs::read_dir(&report).expect("report").next().is_none(),
        "eval left a file in a full report folder"
    );
}
