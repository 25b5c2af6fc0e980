//! `forecastocc train` killed with SIGKILL at several moments (start-up, mid-step, while a
//! checkpoint is being written, right after one is committed, at seeded random delays), then
//! resumed with `--resume` until `--max-steps`: after every kill the run folder holds only
//! complete checkpoints (a `.ckpt` never without its `.json`) besides killed writers'
//! temporaries, the next start removes those, the left-over `.lock` does not block it, and the
//! end result is bit-identical to an uninterrupted run with the same seed: every kept
//! checkpoint (weights, AdamW moments, EMA, loop state but the wall-clock `elapsed_s`),
//! `config.json`, the deterministic fields of `metrics.jsonl` and `predict`'s files. Resume
//! restores the exact RNG and data-order state (`../shared/spec/burn-notes.md` §5, "index order
//! from `(seed, epoch)` so `(epoch, iter)` resumes exactly").
//!
//! Only `std::process`: this test does not link burn. The checkpoint format (magic, `u64`
//! header length, JSON header, f32 data) is read directly.

use std::collections::BTreeMap;
use std::os::unix::process::ExitStatusExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use crate::{forecastocc as command, is_temp, names, read_ckpt, run_ok, s, without_elapsed};
const MAX_STEPS: u64 = 30;

/// When a training process is killed.
#[derive(Debug, Clone, Copy)]
enum Moment {
    /// This long after the spawn.
    After(Duration),
    /// As soon as a temporary appears in `checkpoints/` (a side file or checkpoint write in
    /// progress).
    DuringWrite,
    /// As soon as a `.ckpt` temporary appears (the checkpoint data being written).
    DuringCkptWrite,
    /// As soon as a checkpoint newer than the one resumed from is committed; first a second
    /// process on the folder must be refused.
    AfterCommitWithIntruder,
    /// As soon as a `.json` stands without its `.ckpt` (between the two renames, or pruning).
    SideFileAlone,
}

fn base_args(data: &Path, run: &Path) -> Vec<String> {
    let mut v: Vec<String> = [
        "train",
        "--preset",
        "tiny",
        "--stage",
        "current",
        "--epochs",
        "100",
        "--lr",
        "1e-3",
        "--warmup",
        "0",
        "--checkpoint-every",
        "2",
        "--seed",
        "11",
        "--max-steps",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    v.push(MAX_STEPS.to_string());
    v.extend([
        "--data".into(),
        s(data).into(),
        "--run".into(),
        s(run).into(),
    ]);
    v
}

/// `step` of `step-<digits>.<ext>`.
fn step_of(name: &str, ext: &str) -> Option<u64> {
    name.strip_prefix("step-")?
        .strip_suffix(ext)?
        .strip_suffix('.')?
        .parse()
        .ok()
}

/// The checkpoints of a killed run's folder, checked: a `.ckpt` never stands without its
/// `.json` (the `.ckpt` rename is the commit point), every complete one is whole and names its
/// step. Returns the complete steps and the names of killed writers' leftovers.
fn check_after_kill(run: &Path) -> (Vec<u64>, Vec<String>) {
    let dir = run.join("checkpoints");
    let all = names(&dir);
    let mut steps = Vec::new();
    let mut leftovers: Vec<String> = names(run).into_iter().filter(|n| is_temp(n)).collect();
    for n in &all {
        if is_temp(n) {
            leftovers.push(format!("checkpoints/{n}"));
        } else if let Some(step) = step_of(n, "ckpt") {
            let json = format!("step-{step:08}.json");
            assert!(
                all.contains(&json),
                "{n} without its side file after a kill: {all:?}"
            );
            let side: serde_json::Value =
                serde_json::from_slice(&std::fs::read(dir.join(&json)).expect("json"))
                    .expect("a committed side file parses");
            assert_eq!(side["state"]["step"].as_u64(), Some(step), "{json}");
            let ckpt = read_ckpt(&dir.join(n));
            assert_eq!(ckpt.header["state"]["step"].as_u64(), Some(step), "{n}");
            steps.push(step);
        } else if let Some(step) = step_of(n, "json")
            && !all.contains(&format!("step-{step:08}.ckpt"))
        {
            leftovers.push(format!("checkpoints/{n}"));
        }
    }
    (steps, leftovers)
}

/// The deterministic fields of every `metrics.jsonl` line by step (a torn last line of a killed
/// writer is skipped); the steps must be 1, 2, ... without gaps or repeats.
fn metrics(run: &Path) -> BTreeMap<u64, serde_json::Value> {
    let Ok(text) = std::fs::read_to_string(run.join("metrics.jsonl")) else {
        return BTreeMap::new();
    };
    let mut out = BTreeMap::new();
    let lines: Vec<&str> = text.lines().collect();
    for (i, line) in lines.iter().enumerate() {
        let v: serde_json::Value = match serde_json::from_str(line) {
            Ok(v) => v,
            Err(e) if i + 1 == lines.len() && !text.ends_with('\n') => {
                eprintln!("torn last metrics line ({e}): {line}");
                continue;
            }
            Err(e) => panic!("metrics line {}: {e}: {line}", i + 1),
        };
        let keep: serde_json::Map<String, serde_json::Value> = [
            "step",
            "epoch",
            "loss",
            "loss_fsa",
            "loss_occ",
            "loss_depth",
            "grad_norm",
            "lr",
        ]
        .iter()
        .map(|k| (k.to_string(), v[*k].clone()))
        .collect();
        let step = v["step"].as_u64().expect("step");
        assert_eq!(step, out.len() as u64 + 1, "metrics.jsonl steps: {text}");
        out.insert(step, serde_json::Value::Object(keep));
    }
    out
}

/// The paths where `a` and `b` differ (compact messages for large JSON values).
fn json_diff(a: &serde_json::Value, b: &serde_json::Value, at: &str, out: &mut Vec<String>) {
    use serde_json::Value::Object;
    match (a, b) {
        (Object(x), Object(y)) => {
            for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                let null = serde_json::Value::Null;
                let (u, v) = (x.get(k).unwrap_or(&null), y.get(k).unwrap_or(&null));
                json_diff(u, v, &format!("{at}.{k}"), out);
            }
        }
        _ if a != b => out.push(format!("{at}: {a} vs {b}")),
        _ => {}
    }
}

/// Asserts `a == b`, naming only the differing paths.
fn assert_same_json(a: &serde_json::Value, b: &serde_json::Value, what: &str) {
    let mut d = Vec::new();
    json_diff(a, b, "", &mut d);
    assert!(
        d.is_empty(),
        "{what} differs from the uninterrupted run: {d:?}"
    );
}

/// A training config with the `resume` flag (set by every resumed start) removed.
fn without_resume(mut config: serde_json::Value) -> serde_json::Value {
    config
        .as_object_mut()
        .expect("config object")
        .remove("resume")
        .expect("resume");
    config
}

/// SplitMix64: the test's own seeded delays.
fn splitmix(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Polls `run` until `moment` (or, for the file moments, 3 s without seeing it), then kills
/// `child`. Returns whether the moment was met (false also when the process ended first).
fn kill_at(
    child: &mut Child,
    moment: Moment,
    run: &Path,
    resumed_from: u64,
    args: &[String],
) -> bool {
    let start = Instant::now();
    let ckpts = run.join("checkpoints");
    loop {
        if child.try_wait().expect("try_wait").is_some() {
            return false;
        }
        let met = match moment {
            Moment::After(d) => start.elapsed() >= d,
            Moment::DuringWrite => names(&ckpts).iter().any(|n| is_temp(n)),
            Moment::DuringCkptWrite => names(&ckpts)
                .iter()
                .any(|n| is_temp(n) && n.contains(".ckpt.tmp-")),
            Moment::SideFileAlone => {
                let all = names(&ckpts);
                all.iter().any(|n| {
                    step_of(n, "json")
                        .is_some_and(|st| !all.contains(&format!("step-{st:08}.ckpt")))
                })
            }
            Moment::AfterCommitWithIntruder => names(&ckpts)
                .iter()
                .any(|n| step_of(n, "ckpt").is_some_and(|st| st > resumed_from)),
        };
        if met || start.elapsed() > Duration::from_secs(3) {
            if matches!(moment, Moment::AfterCommitWithIntruder) && met {
                // a second process on the live run is refused, naming the holder
                let mut resume = args.to_vec();
                resume.push("--resume".into());
                let out = command(&resume).output().expect("second process runs");
                let err = String::from_utf8_lossy(&out.stderr);
                assert!(!out.status.success(), "a second process trained: {err}");
                assert!(
                    err.contains(&format!("another process (PID {})", child.id())),
                    "{err}"
                );
            }
            child.kill().expect("SIGKILL");
            return met;
        }
        std::thread::sleep(Duration::from_micros(300));
    }
}

fn newest(steps: &[u64]) -> u64 {
    steps.iter().copied().max().unwrap_or(0)
}

#[test]
fn killed_training_resumes_bit_identically() {
    let t0 = Instant::now();
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("kill_resume");
    let _ = std::fs::remove_dir_all(&root);
    let data = root.join("data");
    // one train scene of 9 keyframes: 3 windows per epoch, so checkpoints (every 2 steps and at
    // each epoch end) fall mid-epoch and at epoch ends
    run_ok(
        &[
            "synth",
            "--format",
            "nuscenes",
            "--scenes",
            "2",
            "--keyframes",
            "9",
            "--image-size",
            "64x36",
            "--out",
            s(&data),
        ]
        .map(String::from),
    );
    let reference = root.join("reference");
    let out = run_ok(&base_args(&data, &reference));
    assert!(
        String::from_utf8_lossy(&out.stdout)
            .contains(&format!("{MAX_STEPS} steps ({MAX_STEPS} this run")),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let reference_metrics = metrics(&reference);
    assert_eq!(reference_metrics.len() as u64, MAX_STEPS);
    let t_reference = t0.elapsed();

    let run = root.join("killed");
    let args = base_args(&data, &run);
    let mut rng = 0x5EED_u64;
    let mut delay = |lo: u64, hi: u64| Duration::from_millis(lo + splitmix(&mut rng) % (hi - lo));
    let moments = [
        Moment::After(Duration::ZERO),
        Moment::After(delay(50, 400)),
        Moment::DuringWrite,
        Moment::AfterCommitWithIntruder,
        Moment::After(delay(600, 2000)),
        Moment::SideFileAlone,
        Moment::DuringCkptWrite,
        Moment::After(delay(600, 2000)),
        Moment::AfterCommitWithIntruder,
        Moment::DuringCkptWrite,
        Moment::After(delay(100, 900)),
    ];
    let mut resumed_from = 0;
    let mut pids = Vec::new();
    let mut leftovers_seen = Vec::new();
    let mut met = 0;
    for (i, &moment) in moments.iter().enumerate() {
        let mut a = args.clone();
        if i > 0 {
            a.push("--resume".into());
        }
        let mut child = command(&a)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn");
        pids.push(child.id());
        let hit = kill_at(&mut child, moment, &run, resumed_from, &args);
        let status = child.wait().expect("wait");
        assert!(
            status.signal() == Some(9) || !hit,
            "cycle {i} ({moment:?}): {status:?}"
        );
        if status.success() {
            eprintln!("cycle {i} ({moment:?}): training finished before the kill");
            break;
        }
        met += usize::from(hit);
        let (steps, leftovers) = check_after_kill(&run);
        // the resumed run continues exactly: every recorded step equals the reference's
        for (step, line) in metrics(&run) {
            assert_eq!(
                line, reference_metrics[&step],
                "cycle {i}: metrics of step {step}"
            );
        }
        // the lock file survives SIGKILL holding a PID of ours; it must not block the next start
        if let Ok(text) = std::fs::read_to_string(run.join(".lock")) {
            let pid: u32 = text.trim().parse().expect("a PID in .lock");
            assert!(pids.contains(&pid), "cycle {i}: .lock holds {pid}");
        }
        eprintln!(
            "cycle {i}: {moment:?} met={hit} after {:.2?}: complete {steps:?}, leftovers {leftovers:?}",
            t0.elapsed()
        );
        leftovers_seen.extend(leftovers);
        resumed_from = newest(&steps);
    }
    assert!(met >= moments.len() - 2, "only {met} kill moments were met");
    assert!(
        run.join(".lock").is_file(),
        "no lock file was ever left behind"
    );
    assert!(resumed_from < MAX_STEPS, "the kills left nothing to resume");

    // the last start runs to the end, from the newest complete checkpoint
    let mut a = args.clone();
    a.push("--resume".into());
    let last = command(&a)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let last_pid = last.id();
    let out = last.wait_with_output().expect("wait");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains(&format!(
            "{MAX_STEPS} steps ({} this run",
            MAX_STEPS - resumed_from
        )),
        "resumed from step {resumed_from}? {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ckpt_dir = run.join("checkpoints");
    let final_names = names(&ckpt_dir);
    assert!(
        !names(&run).iter().chain(&final_names).any(|n| is_temp(n)),
        "temporaries left: {:?} {final_names:?}",
        names(&run)
    );
    assert_eq!(
        final_names,
        names(&reference.join("checkpoints")),
        "kept checkpoints"
    );
    let lock = std::fs::read_to_string(run.join(".lock")).expect(".lock");
    assert_eq!(
        lock.trim(),
        last_pid.to_string(),
        "the last start took the lock"
    );
    for n in final_names.iter().filter(|n| n.ends_with(".ckpt")) {
        let (a, b) = (
            read_ckpt(&ckpt_dir.join(n)),
            read_ckpt(&reference.join("checkpoints").join(n)),
        );
        assert_same_json(
            &a.header["tensors"],
            &b.header["tensors"],
            &format!("{n}: tensor list"),
        );
        assert_same_json(
            &without_elapsed(a.header["state"].clone()),
            &without_elapsed(b.header["state"].clone()),
            &format!("{n}: loop state"),
        );
        assert!(
            a.data == b.data,
            "{n}: tensor data differs from the uninterrupted run"
        );
        let side = |dir: &Path| -> serde_json::Value {
            let mut v: serde_json::Value = serde_json::from_slice(
                &std::fs::read(dir.join(n).with_extension("json")).expect("side file"),
            )
            .expect("side json");
            v["state"] = without_elapsed(v["state"].take());
            v["config"] = without_resume(v["config"].take());
            v
        };
        assert_same_json(
            &side(&ckpt_dir),
            &side(&reference.join("checkpoints")),
            &format!("{n}: side file"),
        );
    }
    let config = |dir: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.join("config.json")).expect("config.json"))
            .expect("config.json parses")
    };
    assert_eq!(config(&run)["resume"], serde_json::Value::Bool(true));
    assert_same_json(
        &without_resume(config(&run)),
        &without_resume(config(&reference)),
        "config.json",
    );
    let final_metrics = metrics(&run);
    assert_eq!(
        final_metrics.len(),
        reference_metrics.len(),
        "metrics.jsonl lines"
    );
    for (step, line) in &final_metrics {
        assert_same_json(
            line,
            &reference_metrics[step],
            &format!("metrics of step {step}"),
        );
    }
    // predict uses the newest checkpoint and writes what the uninterrupted run's gives
    let predict = |from: &Path, out: &Path| {
        run_ok(
            &[
                "predict",
                "--checkpoint",
                s(from),
                "--data",
                s(&data),
                "--out",
                s(out),
                "--pngs",
                "0",
            ]
            .map(String::from),
        );
    };
    let (pa, pb) = (root.join("pred-killed"), root.join("pred-reference"));
    predict(&run, &pa);
    predict(&reference, &pb);
    let npz: Vec<PathBuf> = names(&pa)
        .into_iter()
        .filter(|n| n.ends_with(".npz"))
        .map(|n| PathBuf::from(&n))
        .collect();
    assert!(!npz.is_empty(), "no predictions");
    assert_eq!(
        names(&pa)
            .into_iter()
            .filter(|n| n.ends_with(".npz"))
            .count(),
        names(&pb)
            .into_iter()
            .filter(|n| n.ends_with(".npz"))
            .count()
    );
    for n in &npz {
        assert!(
            std::fs::read(pa.join(n)).expect("npz") == std::fs::read(pb.join(n)).expect("npz"),
            "{}: prediction differs",
            n.display()
        );
    }
    eprintln!(
        "leftovers of killed writers seen (and removed by the next start): {leftovers_seen:?}"
    );
    eprintln!(
        "reference run {:.1?}, whole test {:.1?}",
        t_reference,
        t0.elapsed()
    );
    let _ = std::fs::remove_dir_all(&root);
}
