//! Preemption as a cluster scheduler does it (`occ_train::interrupt`): SIGTERM during `train`
//! checkpoints the step it finished and exits with status 75; `--resume` then ends exactly where
//! an uninterrupted run ends. A second signal exits at once (143) and still leaves only
//! complete checkpoints. SIGTERM during `predict` keeps the finished windows in `OUT.partial`,
//! and `predict --resume` writes only the others, giving the uninterrupted run's files.
//!
//! Only `std::process`: this test does not link burn.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::{
    forecastocc as command, is_temp, names, read_ckpt, run_ok, s, synth_nuscenes, tiny_train_args,
    without_elapsed,
};

const MAX_STEPS: u64 = 16;
const EXIT_INTERRUPTED: i32 = 75;

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// One scene of 30 keyframes per split: 23 windows to predict, steps of about 0.1 s.
fn dataset(root: &Path) -> PathBuf {
    static ONE_WRITER: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = ONE_WRITER.lock().unwrap_or_else(|e| e.into_inner());
    let data = root.join("data");
    if !data.join("v1.0-trainval").is_dir() {
        synth_nuscenes(&data, 2, 30, "64x36");
    }
    data
}

fn train_args(data: &Path, run: &Path) -> Vec<String> {
    // checkpoint-every 1000: only a signal writes a checkpoint before the end
    tiny_train_args(data, run, MAX_STEPS, 1000, 5)
}

fn signal(child: &Child, name: &str) {
    let status = Command::new("kill")
        .args([format!("-{name}"), child.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(status.success(), "kill -{name} {}", child.id());
}

/// Waits (at most 60 s) until `ready()`, failing if the process ends first.
fn wait_until(child: &mut Child, what: &str, ready: impl Fn() -> bool) {
    let start = Instant::now();
    while !ready() {
        if let Some(status) = child.try_wait().expect("try_wait") {
            panic!("the process ended ({status:?}) before {what}");
        }
        assert!(start.elapsed() < Duration::from_secs(60), "never {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Whether no signal waits for delivery to the process `pid` (`SigPnd` and `ShdPnd` of
/// `/proc/PID/status` are zero).
fn no_signal_pending(pid: u32) -> bool {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    status
        .lines()
        .filter(|l| l.starts_with("SigPnd:") || l.starts_with("ShdPnd:"))
        .all(|l| {
            l.split_whitespace()
                .nth(1)
                .is_some_and(|v| v.bytes().all(|b| b == b'0'))
        })
}

fn metric_lines(run: &Path) -> usize {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .map(|t| t.lines().count())
        .unwrap_or(0)
}

/// The steps of the complete checkpoints of `run`, checking that each `.ckpt` has its `.json`
/// and that the folder holds nothing else but killed writers' temporaries (returned).
fn checkpoints(run: &Path) -> (Vec<u64>, Vec<String>) {
    let mut steps = Vec::new();
    let mut temporaries = Vec::new();
    let all = names(&run.join("checkpoints"));
    for n in &all {
        if is_temp(n) {
            temporaries.push(n.clone());
        } else if let Some(step) = n
            .strip_prefix("step-")
            .and_then(|r| r.strip_suffix(".ckpt"))
        {
            assert!(
                all.contains(&format!("step-{step}.json")),
                "{n} without its side file: {all:?}"
            );
            steps.push(step.parse().expect("step number"));
        }
    }
    (steps, temporaries)
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The checkpoint's header and data with the wall-clock `elapsed_s` removed.
fn checkpoint_without_clock(path: &Path) -> (serde_json::Value, Vec<u8>) {
    let mut ckpt = read_ckpt(path);
    ckpt.header["state"] = without_elapsed(ckpt.header["state"].take());
    (ckpt.header, ckpt.data)
}

#[test]
fn sigterm_checkpoints_the_step_exits_75_and_resumes_exactly() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_train");
    let _ = std::fs::remove_dir_all(&root);
    let data = dataset(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_data"));
    let reference = root.join("reference");
    run_ok(&train_args(&data, &reference));

    let run = root.join("preempted");
    let args = train_args(&data, &run);
    let mut child = command(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    wait_until(&mut child, "three steps were recorded", || {
        metric_lines(&run) >= 3
    });
    signal(&child, "TERM");
    let out = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(EXIT_INTERRUPTED), "{err}");
    assert!(
        err.contains("stopped by SIGTERM") && err.contains("--resume"),
        "{err}"
    );
    // the checkpoint is of the last recorded step (checkpoint-every is 1000: only the signal
    // wrote one), complete, and nothing else is left
    let done = metric_lines(&run) as u64;
    assert!(done < MAX_STEPS, "the run finished before the signal");
    let (steps, temporaries) = checkpoints(&run);
    assert_eq!(steps, [done], "{:?}", names(&run.join("checkpoints")));
    assert!(temporaries.is_empty(), "{temporaries:?}");

    let mut resume = args.clone();
    resume.push("--resume".into());
    let out = run_ok(&resume);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!("{MAX_STEPS} steps ({} this run", MAX_STEPS - done)),
        "{stdout}"
    );
    let last = format!("checkpoints/step-{MAX_STEPS:08}.ckpt");
    assert_eq!(
        checkpoint_without_clock(&run.join(&last)),
        checkpoint_without_clock(&reference.join(&last)),
        "the resumed run differs from the uninterrupted one"
    );
}

#[test]
fn a_second_signal_exits_at_once_leaving_only_complete_checkpoints() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_twice");
    let _ = std::fs::remove_dir_all(&root);
    let data = dataset(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_data"));
    let run = root.join("run");
    // a checkpoint every step: the second signal may land in the middle of a write
    let args = tiny_train_args(&data, &run, MAX_STEPS, 1, 5);
    let mut child = command(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn");
    wait_until(&mut child, "two steps were recorded", || {
        metric_lines(&run) >= 2
    });
    // the first signal, once delivered (its handler sets the flag), then the process stopped
    // wherever it is (in the step or in the checkpoint write it asked for) and the second
    // signal made to arrive there: it ends the process at once
    signal(&child, "TERM");
    let pid = child.id();
    wait_until(&mut child, "the first signal was delivered", || {
        no_signal_pending(pid)
    });
    signal(&child, "STOP");
    signal(&child, "TERM");
    signal(&child, "CONT");
    let status = child.wait().expect("wait");
    assert_eq!(
        status.code(),
        Some(128 + 15),
        "not the immediate exit of a second signal: {status:?}"
    );
    let (steps, _temporaries) = checkpoints(&run);
    assert!(!steps.is_empty(), "no complete checkpoint");
    // every standing checkpoint is whole: resume picks the newest and runs to the end
    let mut resume = args.clone();
    resume.push("--resume".into());
    run_ok(&resume);
    let (steps, temporaries) = checkpoints(&run);
    assert!(steps.contains(&MAX_STEPS), "{steps:?}");
    assert!(temporaries.is_empty(), "the resume left {temporaries:?}");
}

#[test]
fn sigterm_during_predict_keeps_the_windows_and_resume_finishes_them() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_predict");
    let _ = std::fs::remove_dir_all(&root);
    let data = dataset(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("preempt_data"));
    let run = root.join("run");
    run_ok(&tiny_train_args(&data, &run, 2, 1000, 5));
    let predict = |out: &Path| -> Vec<String> {
        strings(&[
            "predict",
            "--weights",
            s(&run),
            "--data",
            s(&data),
            "--pngs",
            "0",
            "--out",
            s(out),
        ])
    };
    let reference = root.join("reference");
    run_ok(&predict(&reference));
    let files = names(&reference);
    let windows = files.iter().filter(|n| n.ends_with(".npz")).count();
    assert!(windows >= 10, "{files:?}");

    let out = root.join("pred");
    let partial = root.join("pred.partial");
    let mut child = command(&predict(&out))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    wait_until(&mut child, "a window was written", || {
        names(&partial).iter().any(|n| n.ends_with(".npz"))
    });
    signal(&child, "TERM");
    let result = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&result.stderr);
    assert_eq!(result.status.code(), Some(EXIT_INTERRUPTED), "{err}");
    assert!(err.contains("stopped by SIGTERM after"), "{err}");
    assert!(!out.exists(), "the output folder appeared before the end");
    let kept: Vec<String> = names(&partial)
        .into_iter()
        .filter(|n| n.ends_with(".npz"))
        .collect();
    assert!(
        !kept.is_empty() && kept.len() < windows,
        "{} of {windows} windows kept",
        kept.len()
    );
    for n in &kept {
        assert_eq!(read(&partial.join(n)), read(&reference.join(n)), "{n}");
    }

    // other settings are refused and keep the folder; the same ones finish it
    let mut other = predict(&out);
    other.push("--copy-current".into());
    other.push("--resume".into());
    let refused = command(&other).output().expect("runs");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(
        err.contains("method: \"copy_current\" now, \"forecast\" then"),
        "{err}"
    );
    let mut resume = predict(&out);
    resume.push("--resume".into());
    run_ok(&resume);
    assert!(!partial.exists(), "OUT.partial left after the resumed run");
    assert_eq!(names(&out), files);
    for n in files.iter().filter(|n| n.ends_with(".npz")) {
        assert_eq!(read(&out.join(n)), read(&reference.join(n)), "{n}");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&read(&out.join("predict.json"))).expect("predict.json");
    assert_eq!(summary["files"].as_u64(), Some(windows as u64));
    assert_eq!(summary["resumed"].as_u64(), Some(kept.len() as u64));
}
