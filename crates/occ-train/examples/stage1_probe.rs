//! Trains a stage-1 (current occupancy) model for a fixed number of steps and scores its
//! current-frame prediction on the val split (official-spec.md §9 metric, both conventions):
//! the experiment loop behind the demo preset.
//!
//! `cargo run --release -p occ-train --example stage1_probe -- DATA RUN PRESET_OR_TOML STEPS LR [TRAIN_JSON_OVERRIDES]`
//!
//! With `STAGE1_PROBE_TRAIN=1` it also scores the train split; with
//! `STAGE1_PROBE_HELDOUT=DIR` also the val split of another dataset, such as the held-out
//! benchmark (`forecastocc synth --scenes 20 --val-scenes 20 --seed S`); with
//! `STAGE1_PROBE_OWN_VAL=0` it skips DATA's own val split (a set written with `--val-scenes 0`
//! has none).
//!
//! `TRAIN_JSON_OVERRIDES` is a JSON object merged into the training config (e.g.
//! `{"class_weights":"inverse_log","warmup_iters":50}`).

use std::path::{Path, PathBuf};
use std::time::Instant;

use indicatif::ProgressBar;
use occ_data::nuscenes::Split;
use occ_eval::evaluate::{Convention, ExtraFilePolicy, Metric, evaluate_nuscenes_current};
use occ_train::trainer::{BarProgress, Stage, TrainConfig, train};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [data, run, model, steps, lr, rest @ ..] = args.as_slice() else {
        return Err("usage: stage1_probe DATA RUN PRESET_OR_TOML STEPS LR [JSON]".into());
    };
    let (data, run) = (PathBuf::from(data), PathBuf::from(run));
    let mut config = TrainConfig {
        stage: Stage::Current,
        epochs: 100_000,
        max_steps: Some(steps.parse()?),
        lr: lr.parse()?,
        warmup_iters: 20,
        lr_step_epochs: Vec::new(),
        checkpoint_every: 0,
        keep_checkpoints: 1,
        workers: 2,
        prefetch: 4,
        seed: 0,
        resume: true,
        ..TrainConfig::default()
    };
    if model.ends_with(".toml") {
        config.model_toml = Some(std::fs::read_to_string(model)?);
    } else {
        config.preset = model.clone();
    }
    if let Some(json) = rest.first() {
        let mut v = serde_json::to_value(&config)?;
        let patch: serde_json::Value = serde_json::from_str(json)?;
        for (k, x) in patch.as_object().ok_or("overrides must be a JSON object")? {
            v[k] = x.clone();
        }
        config = serde_json::from_value(v)?;
    }
    let t = Instant::now();
    let summary = train(&config, &data, &run, &BarProgress::default())?;
    let train_s = t.elapsed().as_secs_f64();
    let ckpt = summary.checkpoint.ok_or("no checkpoint")?;
    let hidden = ProgressBar::hidden();
    // predicts `split` of `dataset` into RUN/`folder` and prints its score as `name`
    let score = |dataset: &Path, split: Split, name: &str, folder: &str| {
        let pred = run.join(folder);
        let _ = std::fs::remove_dir_all(&pred);
        occ_train::predict_copy_current(&ckpt, dataset, split, &pred, &hidden)?;
        report(
            dataset,
            &pred,
            name,
            split,
            train_s,
            summary.steps,
            summary.mean_step_s,
        )
    };
    if std::env::var("STAGE1_PROBE_OWN_VAL").map_or(true, |v| v != "0") {
        score(&data, Split::Val, "val", "pred_current")?;
    }
    if let Some(heldout) = std::env::var_os("STAGE1_PROBE_HELDOUT") {
        score(
            &PathBuf::from(heldout),
            Split::Val,
            "heldout",
            "pred_current_heldout",
        )?;
    }
    if std::env::var_os("STAGE1_PROBE_TRAIN").is_some() {
        // the same score on the training windows: separates underfitting from overfitting
        score(&data, Split::Train, "train", "pred_current_train")?;
    }
    Ok(())
}

fn report(
    data: &Path,
    pred: &Path,
    name: &str,
    split: Split,
    train_s: f64,
    steps: u64,
    step_s: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    let r = evaluate_nuscenes_current(
        data,
        pred,
        split,
        Convention::Both,
        ExtraFilePolicy::Warn,
        &ProgressBar::hidden(),
    )?;
    let names = occ_core::classes::OCC3D_CLASS_NAMES;
    for metric in [Metric::Official, Metric::Occ3d] {
        let m = r.get(metric).ok_or("metric")?;
        let s = &m.horizons[0].scores;
        let classes: Vec<String> = s
            .class_iou
            .iter()
            .enumerate()
            .filter(|(_, v)| v.is_finite() && **v > 0.0)
            .map(|(c, v)| format!("{}={v:.1}", names[c]))
            .collect();
        println!(
            "RESULT {name} {}: mIoU {:.2} IoU {:.2} | {} | steps {steps} train {train_s:.0} s ({step_s:.3} s/step)",
            metric.name(),
            s.miou,
            s.iou,
            classes.join(" ")
        );
    }
    Ok(())
}
