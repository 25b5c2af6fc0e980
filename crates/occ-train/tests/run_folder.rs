//! Run-folder safety (a user trains for days): a fresh run never lands on an existing one, two
//! processes never share a folder, resume refuses disagreeing settings, killed writers' leftovers
//! and incomplete checkpoints are never used and are cleaned, and a failed run leaves nothing
//! behind. Tiny preset, stage 1, one sample, 1-2 steps per run.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use burn::prelude::*;
use occ_model::ForecastOccConfig;
use occ_train::checkpoint::{LOCK_FILE, checkpoint_path, latest_checkpoint, list_checkpoints};
use occ_train::data::{InMemorySource, SampleSource};
use occ_train::trainer::{NoProgress, checkpoint_dir, train_with_source};
use occ_train::{OccTrainError, Stage, TrainConfig, TrainSummary, load_trained};

/// burn's device RNG is process-global: training tests must not interleave.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn source() -> Arc<dyn SampleSource> {
    let cfg = ForecastOccConfig::tiny();
    Arc::new(InMemorySource {
        samples: vec![crate::common::tiny_sample(&cfg, 0)],
    })
}

/// A source whose only sample has no label grid: the first step fails.
fn bad_source() -> Arc<dyn SampleSource> {
    let cfg = ForecastOccConfig::tiny();
    let mut sample = crate::common::tiny_sample(&cfg, 0);
    sample.labels.clear();
    Arc::new(InMemorySource {
        samples: vec![sample],
    })
}

fn config(steps: u64) -> TrainConfig {
    TrainConfig {
        preset: "tiny".into(),
        stage: Stage::Current,
        epochs: 100,
        max_steps: Some(steps),
        lr: 1e-3,
        warmup_iters: 0,
        workers: 0,
        ema: false,
        checkpoint_every: 1,
        keep_checkpoints: 0,
        seed: 3,
        ..TrainConfig::default()
    }
}

fn run(cfg: &TrainConfig, dir: &Path) -> occ_train::Result<TrainSummary> {
    train_with_source(cfg, source(), dir, &NoProgress)
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = fs::read_dir(dir)
        .map(|d| {
            d.map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

fn metric_lines(dir: &Path) -> usize {
    fs::read_to_string(dir.join("metrics.jsonl"))
        .expect("metrics")
        .lines()
        .count()
}

fn steps(dir: &Path) -> Vec<u64> {
    list_checkpoints(&checkpoint_dir(dir))
        .expect("list")
        .into_iter()
        .map(|(s, _)| s)
        .collect()
}

fn stored(dir: &Path) -> TrainConfig {
    serde_json::from_str(&fs::read_to_string(dir.join("config.json")).expect("config.json"))
        .expect("parse config.json")
}

#[test]
fn fresh_train_into_an_existing_run_is_refused() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    run(&config(1), &dir).expect("first run");
    let before = fs::read(checkpoint_path(&checkpoint_dir(&dir), 1)).expect("ckpt");
    let err = run(&config(2), &dir).expect_err("a second fresh run must be refused");
    let msg = err.to_string();
    assert!(matches!(err, OccTrainError::RunExists { .. }), "{msg}");
    assert!(msg.contains(&dir.display().to_string()), "{msg}");
    assert!(
        msg.contains("--resume") && msg.contains("--overwrite"),
        "{msg}"
    );
    assert!(msg.contains("config.json"), "{msg}");
    // untouched
    assert_eq!(metric_lines(&dir), 1);
    assert_eq!(steps(&dir), vec![1]);
    assert_eq!(
        fs::read(checkpoint_path(&checkpoint_dir(&dir), 1)).expect("ckpt"),
        before
    );
    assert_eq!(stored(&dir).max_steps, Some(1));
}

#[test]
fn overwrite_replaces_the_previous_run_and_keeps_other_files() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    run(&config(2), &dir).expect("first run");
    assert_eq!(steps(&dir), vec![1, 2]);
    fs::write(dir.join("notes.txt"), "mine").expect("user file");
    fs::write(checkpoint_dir(&dir).join("README"), "mine too").expect("user file");
    let cfg = TrainConfig {
        seed: 5,
        max_steps: Some(1),
        overwrite: true,
        ..config(1)
    };
    let s = run(&cfg, &dir).expect("overwrite");
    assert_eq!((s.steps, s.resumed_from), (1, None));
    assert_eq!(steps(&dir), vec![1], "step 2 of the old run is gone");
    assert_eq!(metric_lines(&dir), 1);
    assert_eq!(stored(&dir).seed, 5);
    assert_eq!(
        fs::read_to_string(dir.join("notes.txt")).expect("kept"),
        "mine"
    );
    assert!(checkpoint_dir(&dir).join("README").is_file());
    // resume and overwrite together are a config error that touches nothing
    let both = TrainConfig {
        resume: true,
        overwrite: true,
        ..config(3)
    };
    let err = run(&both, &dir).expect_err("resume + overwrite");
    assert!(err.to_string().contains("exclude each other"), "{err}");
    assert_eq!(steps(&dir), vec![1]);
}

#[test]
fn a_second_process_is_refused_while_the_lock_is_held() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    run(&config(1), &dir).expect("first run");
    // the "first process": holds <run>/.lock with its PID in it
    let held = fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(dir.join(LOCK_FILE))
        .expect("open lock");
    held.try_lock().expect("the test takes the lock");
    fs::write(dir.join(LOCK_FILE), "424242\n").expect("pid");
    let resume = TrainConfig {
        resume: true,
        ..config(2)
    };
    let err = run(&resume, &dir).expect_err("resume while another process trains");
    let msg = err.to_string();
    assert!(
        matches!(
            err,
            OccTrainError::RunLocked {
                pid: Some(424242),
                ..
            }
        ),
        "{msg}"
    );
    assert!(msg.contains("another process (PID 424242)"), "{msg}");
    assert!(msg.contains(&dir.display().to_string()), "{msg}");
    let fresh = TrainConfig {
        overwrite: true,
        ..config(1)
    };
    let err = run(&fresh, &dir).expect_err("overwrite while another process trains");
    assert!(matches!(err, OccTrainError::RunLocked { .. }), "{err}");
    assert_eq!(steps(&dir), vec![1], "nothing touched");
    assert_eq!(metric_lines(&dir), 1);
    // a new folder is refused as well, and nothing is left in it
    let other = tmp.path().join("other");
    fs::create_dir(&other).expect("mkdir");
    let lock2 = fs::File::create(other.join(LOCK_FILE)).expect("lock file");
    lock2.try_lock().expect("lock");
    let err = run(&config(1), &other).expect_err("locked new folder");
    assert!(
        matches!(err, OccTrainError::RunLocked { pid: None, .. }),
        "{err}"
    );
    assert_eq!(names(&other), vec![LOCK_FILE.to_string()]);
    // the lock dies with its holder
    drop(held);
    let s = run(&resume, &dir).expect("resume after the holder is gone");
    assert_eq!((s.steps, s.steps_this_run), (2, 1));
    let pid: u32 = fs::read_to_string(dir.join(LOCK_FILE))
        .expect("lock file")
        .trim()
        .parse()
        .expect("pid");
    assert_eq!(pid, std::process::id());
}

#[test]
fn resume_with_a_different_seed_is_refused_naming_seed() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    run(&config(1), &dir).expect("first run");
    let bad = TrainConfig {
        resume: true,
        seed: 4,
        stage: Stage::Forecast,
        ..config(2)
    };
    let err = run(&bad, &dir).expect_err("different seed and stage");
    let msg = err.to_string();
    assert!(matches!(err, OccTrainError::ResumeMismatch { .. }), "{msg}");
    assert!(msg.contains("seed: stored 3, given 4"), "{msg}");
    assert!(
        msg.contains(r#"stage: stored "current", given "forecast""#),
        "{msg}"
    );
    assert!(msg.contains("config.json"), "{msg}");
    assert!(!msg.contains("max_steps"), "max_steps may change: {msg}");
    assert_eq!(steps(&dir), vec![1], "nothing trained");
    assert_eq!(stored(&dir).max_steps, Some(1), "config.json untouched");
    let other_model = TrainConfig {
        resume: true,
        preset: "demo".into(),
        ..config(2)
    };
    let err = run(&other_model, &dir).expect_err("different preset");
    assert!(
        err.to_string()
            .contains(r#"preset: stored "tiny", given "demo""#),
        "{err}"
    );
    // a longer budget is fine, recorded, and a different init_from is ignored (kept stored)
    let good = TrainConfig {
        resume: true,
        init_from: Some(PathBuf::from("/nonexistent/step-00000001.ckpt")),
        ..config(2)
    };
    let s = run(&good, &dir).expect("resume with more steps");
    assert_eq!((s.steps, s.steps_this_run), (2, 1));
    assert!(s.resumed_from.is_some());
    let cfg = stored(&dir);
    assert_eq!(cfg.max_steps, Some(2));
    assert_eq!(cfg.init_from, None);
    assert_eq!(metric_lines(&dir), 2);
}

#[test]
fn stale_temp_files_are_removed_at_the_next_start() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    fs::create_dir_all(checkpoint_dir(&dir)).expect("mkdir");
    let stale = [
        dir.join("config.json.tmp-999999"),
        dir.join("metrics.jsonl.tmp-1"),
        checkpoint_dir(&dir).join("step-00000007.ckpt.tmp-31337"),
        checkpoint_dir(&dir).join("step-00000007.json.tmp-31337"),
    ];
    for p in &stale {
        fs::write(p, b"half written").expect("write");
    }
    fs::write(dir.join("notes.tmp-draft"), b"not a temp").expect("write");
    let s = run(&config(1), &dir).expect("a folder with only temporaries is no run");
    assert_eq!(s.steps, 1);
    for p in &stale {
        assert!(!p.exists(), "{} left", p.display());
    }
    assert!(dir.join("notes.tmp-draft").is_file());
    assert_eq!(steps(&dir), vec![1]);
    // and on resume
    let leftover = checkpoint_dir(&dir).join("step-00000002.ckpt.tmp-4242");
    fs::write(&leftover, b"killed").expect("write");
    run(
        &TrainConfig {
            resume: true,
            ..config(1)
        },
        &dir,
    )
    .expect("resume");
    assert!(!leftover.exists());
}

#[test]
fn orphan_checkpoint_files_are_ignored_and_cleaned() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    run(&config(2), &dir).expect("first run");
    let ckpts = checkpoint_dir(&dir);
    let (one, two) = (checkpoint_path(&ckpts, 1), checkpoint_path(&ckpts, 2));
    // killed between the renames (old order: .ckpt first): step 2 has no side file
    fs::remove_file(two.with_extension("json")).expect("rm json");
    // killed between the renames (new order: .json first): step 3 has no .ckpt
    let json3 = checkpoint_path(&ckpts, 3).with_extension("json");
    fs::copy(one.with_extension("json"), &json3).expect("json only");
    assert_eq!(steps(&dir), vec![1]);
    let (latest, _) = latest_checkpoint(&ckpts).expect("ok").expect("some");
    assert_eq!(latest, one);
    // predict's loader: a run folder resolves to step 1; the orphan itself is refused
    let device = Device::flex();
    let loaded = load_trained(&dir, true, &device).expect("load the run folder");
    assert_eq!(loaded.checkpoint, one);
    assert_eq!(loaded.state.step, 1);
    let loaded = load_trained(&ckpts, true, &device).expect("load the checkpoint folder");
    assert_eq!(loaded.checkpoint, one);
    let err = load_trained(&two, true, &device)
        .err()
        .expect("an orphan .ckpt");
    assert!(err.to_string().contains("incomplete checkpoint"), "{err}");
    assert!(err.to_string().contains("step-00000002.ckpt"), "{err}");
    // resume uses the same rule, and the locked start cleans the orphans
    let s = run(
        &TrainConfig {
            resume: true,
            ..config(1)
        },
        &dir,
    )
    .expect("resume");
    assert_eq!(s.resumed_from.as_deref(), Some(one.as_path()));
    assert_eq!((s.steps, s.steps_this_run), (1, 0));
    assert_eq!(s.checkpoint.as_deref(), Some(one.as_path()));
    assert!(!two.exists(), "orphan .ckpt cleaned");
    assert!(!json3.exists(), "orphan .json cleaned");
    assert_eq!(
        names(&ckpts),
        vec!["step-00000001.ckpt", "step-00000001.json"]
    );
    // a folder with no complete checkpoint
    let empty = tmp.path().join("empty");
    fs::create_dir(&empty).expect("mkdir");
    let err = load_trained(&empty, true, &device)
        .err()
        .expect("no checkpoint");
    assert!(matches!(err, OccTrainError::NoCheckpoint { .. }), "{err}");
}

#[test]
fn pruning_keeps_the_reported_checkpoint() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("run");
    let cfg = TrainConfig {
        keep_checkpoints: 1,
        ..config(2)
    };
    let s = run(&cfg, &dir).expect("run");
    let reported = s.checkpoint.expect("checkpoint");
    assert!(reported.is_file() && reported.with_extension("json").is_file());
    assert_eq!(steps(&dir), vec![2]);
    assert_eq!(reported, checkpoint_path(&checkpoint_dir(&dir), 2));
}

#[test]
fn a_failed_train_leaves_no_run_folder() {
    let _guard = serial();
    let tmp = tempfile::tempdir().expect("tempdir");
    // a config error
    let dir = tmp.path().join("bad-preset");
    let cfg = TrainConfig {
        preset: "nope".into(),
        ..config(1)
    };
    let err = run(&cfg, &dir).expect_err("unknown preset");
    assert!(err.to_string().contains("unknown preset"), "{err}");
    assert!(!dir.exists(), "folder left behind");
    // an init_from that does not exist (found after the folder was locked)
    let dir = tmp.path().join("bad-init");
    let cfg = TrainConfig {
        stage: Stage::Forecast,
        init_from: Some(tmp.path().join("missing.ckpt")),
        ..config(1)
    };
    let err = run(&cfg, &dir).expect_err("missing init_from");
    assert!(err.to_string().contains("missing"), "{err}");
    assert!(!dir.exists(), "folder left behind");
    // a sample that fails the first step (after config.json and metrics.jsonl were opened)
    let dir = tmp.path().join("bad-sample");
    let err =
        train_with_source(&config(1), bad_source(), &dir, &NoProgress).expect_err("bad sample");
    assert!(err.to_string().contains("label grids"), "{err}");
    assert!(!dir.exists(), "folder left behind: {:?}", names(&dir));
    // a bad data path (train on a real root)
    let dir = tmp.path().join("bad-data");
    let err = occ_train::train(
        &config(1),
        &tmp.path().join("no-such-data"),
        &dir,
        &NoProgress,
    )
    .expect_err("bad data path");
    assert!(!err.to_string().is_empty());
    assert!(!dir.exists(), "folder left behind");
    // an existing empty folder stays empty
    let dir = tmp.path().join("empty");
    fs::create_dir(&dir).expect("mkdir");
    train_with_source(&config(1), bad_source(), &dir, &NoProgress).expect_err("bad sample");
    assert_eq!(names(&dir), Vec::<String>::new());
    // a failed resume never removes the previous run's files
    let dir = tmp.path().join("resumed");
    run(&config(1), &dir).expect("first run");
    let resume = TrainConfig {
        resume: true,
        ..config(2)
    };
    train_with_source(&resume, bad_source(), &dir, &NoProgress).expect_err("bad sample");
    assert_eq!(steps(&dir), vec![1]);
    assert_eq!(metric_lines(&dir), 1);
    assert!(dir.join("config.json").is_file());
}
