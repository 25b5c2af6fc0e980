//! `forecastocc demo`: the embedded default end to end on the synthetic world.
//!
//! 1. Writes a synthetic nuScenes + Occ3D set and a small SemanticKITTI set in the real formats
//!    and checks them with the same inspector users run on real data.
//! 2. Trains a fixed number of steps (`--scale` multiplies them) on the train split (`demo`
//!    preset): the current-occupancy stage, then ForecastOcc initialised from it, and the Naive
//!    and PDCast (reconstructed) baselines from the same stage 1 (official-spec.md §10; step
//!    counts in `occ_train::demo`).
//! 3. Predicts the val windows with ForecastOcc, Naive, PDCast (reconstructed), copy-current (the
//!    ForecastOcc model's current-frame prediction repeated) and the copy-current-GT reference,
//!    scores all of them with the official ForecastOcc and the Occ3D conventions (occ-eval).
//! 4. Trains the monocular SemanticKITTI model (`kitti_mono_tiny`: stage 1, then ForecastOcc,
//!    depth supervised from `velodyne/`) and scores its forecasts, copy-current and the
//!    copy-current-GT reference on the val sequence with the SSC metric.
//! 5. Writes a report folder: the metrics tables, per-class IoU, loss curves, per-horizon
//!    side-by-side pictures (GT and every method) and an `index.html`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use clap::Args;
use occ_eval::report::{Block, Report, markdown_blocks};

use crate::commands::{SynthArgs, SynthFormat, write_synth};

/// Arguments of `forecastocc demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Output folder: `data/` (the synthetic datasets) and `report/` (index.html + pictures).
    #[arg(long, default_value = "forecastocc-demo")]
    pub out: PathBuf,
    /// Synthetic nuScenes scenes (up to 10 are a v1.0-mini with official scene names).
    #[arg(long, default_value_t = 10)]
    pub scenes: usize,
    /// Keyframes per scene (2 Hz).
    #[arg(long, default_value_t = 20)]
    pub keyframes: usize,
    /// Seed of the synthetic world.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Regenerate the datasets even if `data/` already holds them.
    #[arg(long)]
    pub fresh: bool,
    /// Multiplies the training steps of the six runs (at 1: stage 1 600, ForecastOcc 300,
    /// Naive 300 and PDCast (reconstructed) 300 optimizer steps on nuScenes,
    /// `occ_train::demo::DEMO_STEPS`; monocular stage 1 300 and ForecastOcc 200 on
    /// SemanticKITTI, `DEMO_KITTI_STEPS`). Steps, not seconds, so a seed gives the same results
    /// on any machine. Runs resume from their checkpoints when the demo is run again, so a
    /// larger scale continues them.
    #[arg(long, default_value_t = 1.0, value_parser = crate::train_cmd::finite_positive, allow_hyphen_values = true)]
    pub scale: f64,
    /// Only write and check the data; skip training and evaluation.
    #[arg(long)]
    pub data_only: bool,
    /// Where to train and predict: cpu (default), gpu, gpu:N or gpu-cpu.
    #[arg(long, default_value = "cpu", value_name = "DEVICE", long_help = crate::DEVICE_HELP)]
    pub device: occ_model::DeviceChoice,
}

/// Samples shown per nuScenes split in the report.
const FIGURES_PER_SPLIT: usize = 2;

/// Sequences and labelled frames (every 5th of the 10 Hz images) of the SemanticKITTI set:
/// sequence 00 (train) and 08 (val), 14 forecasting samples each (a sample needs labels 30
/// frames ahead).
const KITTI_SEQUENCES: usize = 2;
const KITTI_KEYFRAMES: usize = 20;

/// Runs the demo and returns the path of `index.html`.
pub fn demo(args: &DemoArgs) -> anyhow::Result<PathBuf> {
    let start = Instant::now();
    occ_data::places::output_dir(&args.out, "--out")?;
    let data = args.out.join("data");
    let report_dir = args.out.join("report");
    let nuscenes_root = data.join("nuscenes");
    let kitti_root = data.join("semantickitti");
    let mut report = Report::new("forecastocc demo: the synthetic world");
    // the dataset inventory goes below the results
    let mut inventory = vec![
        Block::Heading("The datasets".into()),
        Block::Text(format!(
            "Synthetic nuScenes v1.0 + Occ3D-nuScenes ({} scenes x {} keyframes) and \
             SemanticKITTI datasets written by `forecastocc synth` (seed {}), checked by \
             `forecastocc inspect`, and sample pictures from `forecastocc render-gt`. Data: {}",
            args.scenes,
            args.keyframes,
            args.seed,
            data.display()
        )),
    ];

    remove_staging_leftovers(&data)?;
    for (format, root, scenes, keyframes) in [
        (
            SynthFormat::Nuscenes,
            &nuscenes_root,
            args.scenes,
            args.keyframes,
        ),
        (
            SynthFormat::Kitti,
            &kitti_root,
            KITTI_SEQUENCES,
            KITTI_KEYFRAMES,
        ),
    ] {
        if args.fresh || !root.is_dir() {
            if root.is_dir() {
                std::fs::remove_dir_all(root)
                    .with_context(|| format!("removing {}", root.display()))?;
            }
            // written beside and renamed into place, so a killed demo leaves no partial set
            // that the next run would take for a finished one
            let staging = occ_data::atomic::temp_path(root);
            if staging.exists() {
                std::fs::remove_dir_all(&staging)
                    .with_context(|| format!("removing {}", staging.display()))?;
            }
            let summary = write_synth(&SynthArgs {
                format,
                scenes,
                out: staging.clone(),
                seed: args.seed,
                image_size: None,
                keyframes: Some(keyframes),
                val_scenes: None,
                rig: crate::commands::SynthRig::Level,
            });
            let summary = match summary {
                Ok(s) => s,
                Err(e) => {
                    let _ = std::fs::remove_dir_all(&staging);
                    return Err(e);
                }
            };
            std::fs::rename(&staging, root)
                .with_context(|| format!("moving {} into place", root.display()))?;
            println!(
                "wrote {} ({} files, {:.1} MB) in {:.1} s",
                summary.version,
                summary.files,
                summary.bytes as f64 / 1e6,
                summary.elapsed_secs
            );
        } else {
            println!("reusing {} (pass --fresh to regenerate)", root.display());
        }
    }

    // nuScenes: summary and pictures.
    let summary = occ_data::inspect::inspect(&nuscenes_root)
        .with_context(|| format!("inspecting {}", nuscenes_root.display()))?;
    inventory.push(Block::Heading("nuScenes + Occ3D-nuScenes".into()));
    inventory.push(Block::Pre(summary.to_string()));
    let nusc = crate::open_nuscenes(&nuscenes_root)?
        .with_context(|| format!("no v1.0-* tables under {}", nuscenes_root.display()))?;
    for split in [
        occ_data::nuscenes::Split::Train,
        occ_data::nuscenes::Split::Val,
    ] {
        let windows = occ_data::window::build_windows(&nusc, split)?;
        let step = (windows.len() / FIGURES_PER_SPLIT).max(1);
        for window in windows.iter().step_by(step).take(FIGURES_PER_SPLIT) {
            let figure = occ_eval::figures::nuscenes_sample_figure(&nusc, &window.current)?;
            let name = format!("nuscenes_{}_{}.png", split.as_str(), &window.current[..8]);
            occ_eval::figures::save_png(&figure, &report_dir.join(&name))?;
            inventory.push(Block::Image {
                path: name,
                caption: format!(
                    "{} ({split}), sample {}: six cameras, Occ3D semantics top-down (forward is \
                     up), and the voxels mask_camera keeps",
                    window.scene_name, window.current
                ),
            });
        }
    }

    // SemanticKITTI: summary and one picture.
    let summary = occ_data::inspect::inspect(&kitti_root)
        .with_context(|| format!("inspecting {}", kitti_root.display()))?;
    inventory.push(Block::Heading("SemanticKITTI".into()));
    inventory.push(Block::Pre(summary.to_string()));
    let layout = occ_data::kitti::KittiLayout::discover(&kitti_root)?;
    let figure = occ_eval::figures::kitti_frame_figure(&layout, 8, 10)?;
    occ_eval::figures::save_png(&figure, &report_dir.join("kitti_08_000010.png"))?;
    inventory.push(Block::Image {
        path: "kitti_08_000010.png".into(),
        caption: "sequence 08, frame 10: image_2 and the SSC labels (invalid voxels hidden)".into(),
    });

    if !args.data_only {
        train_and_evaluate(args, &nuscenes_root, &kitti_root, &report_dir, &mut report)?;
    }
    for block in inventory {
        report.push(block);
    }
    report.push(Block::Text(format!(
        "Made in {:.1} s.",
        start.elapsed().as_secs_f64()
    )));
    report
        .write(&report_dir)
        .with_context(|| format!("writing {}", report_dir.display()))?;
    Ok(report_dir.join("index.html"))
}

/// Removes the staging folders (`<name>.tmp-<pid>`) that a killed demo left in `data`.
fn remove_staging_leftovers(data: &Path) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(data) else {
        return Ok(()); // no data folder yet
    };
    for entry in entries {
        let entry = entry.with_context(|| format!("listing {}", data.display()))?;
        let name = entry.file_name();
        if occ_data::atomic::is_temp_name(&name.to_string_lossy()) {
            let path = entry.path();
            std::fs::remove_dir_all(&path)
                .with_context(|| format!("removing the leftover {}", path.display()))?;
            println!("removed {} (left by an interrupted demo)", path.display());
        }
    }
    Ok(())
}

/// Steps 2 and 3: train, predict, evaluate, and add the results to the report (result tables
/// and forecast pictures first, then the training runs).
fn train_and_evaluate(
    args: &DemoArgs,
    nuscenes_root: &Path,
    kitti_root: &Path,
    report_dir: &Path,
    report: &mut Report,
) -> anyhow::Result<()> {
    use occ_data::nuscenes::Split;
    use occ_eval::evaluate::{Convention, EvalResult, ExtraFilePolicy, Metric};
    use occ_train::demo::{DemoRunKind, demo_steps};

    let runs_root = args.out.join("runs");
    let preds_root = args.out.join("predictions");
    let steps = DemoRunKind::ALL.map(|k| demo_steps(k, args.scale));
    println!(
        "training {} + {} + {} + {} steps (stage 1, ForecastOcc, Naive, {}; seed {})",
        steps[0],
        steps[1],
        steps[2],
        steps[3],
        occ_model::forecast::PDCAST_NAME,
        args.seed
    );
    let progress = occ_train::trainer::BarProgress::default();
    let training = occ_train::demo_training(
        nuscenes_root,
        &runs_root,
        args.scale,
        args.seed,
        args.device,
        &progress,
    )
    .with_context(|| format!("training into {}", runs_root.display()))?;

    // Predictions of every method on the val windows.
    let hidden = indicatif::ProgressBar::hidden();
    let bar = crate::commands::progress_bar("predict");
    let forecast_ckpt = &training.forecastocc.checkpoint;
    let mut methods: Vec<(String, PathBuf, Option<f64>)> = Vec::new();
    for (name, folder, ckpt, copy) in [
        ("ForecastOcc", "forecastocc", forecast_ckpt, false),
        ("Naive", "naive", &training.naive.checkpoint, false),
        (
            occ_model::forecast::PDCAST_NAME,
            "pdcast",
            &training.pdcast.checkpoint,
            false,
        ),
        ("copy-current", "copy-current", forecast_ckpt, true),
    ] {
        let dir = preds_root.join(folder);
        let summary = predict_on(args, ckpt, nuscenes_root, &dir, copy, &bar)?;
        methods.push((name.to_owned(), dir, Some(summary.forward_fps)));
    }
    let gt_dir = preds_root.join("copy-current-gt");
    occ_eval::baselines::copy_current_gt(nuscenes_root, &gt_dir, Split::Val, &hidden)?;
    methods.push((
        occ_eval::baselines::COPY_CURRENT_GT_NAME.to_owned(),
        gt_dir,
        None,
    ));
    // stage 1 on the current frame: its copy-current predictions scored against the labels at t
    let stage1_dir = preds_root.join("stage1-current");
    predict_on(
        args,
        &training.stage1.checkpoint,
        nuscenes_root,
        &stage1_dir,
        true,
        &bar,
    )?;
    bar.finish_and_clear();

    let current = |dir: &Path| {
        occ_eval::evaluate::evaluate_nuscenes_current(
            nuscenes_root,
            dir,
            Split::Val,
            Convention::Both,
            ExtraFilePolicy::Warn,
            &hidden,
        )
        .with_context(|| format!("evaluating {} on the current frame", dir.display()))
    };
    let current_rows: Vec<(String, EvalResult)> = vec![
        ("stage 1".into(), current(&stage1_dir)?),
        (
            "ForecastOcc model, current frame".into(),
            current(&preds_root.join("copy-current"))?,
        ),
    ];
    let mut results: Vec<(String, EvalResult, Option<f64>)> = Vec::new();
    for (name, dir, fps) in &methods {
        let mut result =
            occ_eval::evaluate::evaluate_nuscenes(nuscenes_root, dir, Split::Val, Convention::Both)
                .with_context(|| format!("evaluating {}", dir.display()))?;
        result.provenance = occ_eval::card::Provenance::read(dir).0;
        result.write_json(dir.join("metrics.json"))?;
        results.push((name.clone(), result, *fps));
    }
    let table: Vec<(&str, &EvalResult, Option<f64>)> = results
        .iter()
        .map(|(n, r, f)| (n.as_str(), r, *f))
        .collect();
    let official = occ_eval::evaluate::table_markdown_metric(&table, Metric::Official);
    let comparisons = forecast_comparisons(&results)?;
    let comparison_rows: Vec<(&str, &occ_eval::bootstrap::PairedBootstrap)> =
        comparisons.iter().map(|(l, b)| (l.as_str(), b)).collect();
    let bootstrap_md = occ_eval::bootstrap::bootstrap_markdown(&comparison_rows);
    let occ3d = occ_eval::evaluate::table_markdown_metric(&table, Metric::Occ3d);
    let current_md = current_table_markdown(&current_rows);
    let per_class: Vec<(&str, &EvalResult)> = table.iter().map(|(n, r, _)| (*n, *r)).collect();
    let classes = occ_eval::evaluate::class_table_markdown(&per_class, Metric::Official);
    let current_classes: Vec<(&str, &EvalResult)> =
        current_rows.iter().map(|(n, r)| (n.as_str(), r)).collect();
    let current_class_md = first_horizon_only(&occ_eval::evaluate::class_table_markdown(
        &current_classes,
        Metric::Official,
    ));
    let kitti = kitti_train_and_evaluate(args, kitti_root, &runs_root, &preds_root, &progress)?;
    let kitti_table: Vec<(&str, &EvalResult, Option<f64>)> = kitti
        .results
        .iter()
        .map(|(n, r, f)| (n.as_str(), r, *f))
        .collect();
    let ssc = occ_eval::evaluate::table_markdown_metric(&kitti_table, Metric::Ssc);
    let kitti_per_class: Vec<(&str, &EvalResult)> =
        kitti_table.iter().map(|(n, r, _)| (*n, *r)).collect();
    let ssc_classes = occ_eval::evaluate::class_table_markdown(&kitti_per_class, Metric::Ssc);
    let markdown = format!(
        "{current_md}\n{official}\n{bootstrap_md}\n{occ3d}\n{current_class_md}\n{classes}\n\
         {ssc}\n{ssc_classes}"
    );
    occ_data::atomic::write_atomic(&report_dir.join("metrics.md"), markdown.as_bytes())?;
    write_metrics_json(
        report_dir,
        &training,
        &current_rows,
        &results,
        &comparisons,
        &kitti,
    )?;
    println!("{current_md}\n{official}\n{occ3d}\n{ssc}");

    report.push(Block::Heading(
        "Results (synthetic val split, official convention first)".into(),
    ));
    report.push(Block::Text(format!(
        "Trained here from scratch with seed {} for {} + {} + {} + {} optimizer steps (stage 1, \
         ForecastOcc, Naive, {}): a rerun on this machine repeats every number bit for bit, \
         while another CPU may round differently and land elsewhere within the seed spread. \
         The current-frame table scores each \
         model's prediction of the present against the labels at t (the stage-1 task); the \
         forecast tables score +1/+2/+3 s. FPS is the model forward alone on this machine's {} \
         (demo preset). The copy-current-GT row repeats the current frame's ground truth: an \
         oracle-input reference, not a method. Per-class tables open with each class's share \
         of the GT voxels.",
        args.seed,
        steps[0],
        steps[1],
        steps[2],
        steps[3],
        occ_model::forecast::PDCAST_NAME,
        device_label(args.device)
    )));
    report.blocks.extend(markdown_blocks(&format!(
        "{current_md}\n{official}\n{bootstrap_md}"
    )));

    // Side-by-side pictures of val windows: GT and each method per horizon.
    let nusc = crate::open_nuscenes(nuscenes_root)?
        .with_context(|| format!("no v1.0-* tables under {}", nuscenes_root.display()))?;
    let windows = occ_data::window::build_windows(&nusc, Split::Val)?;
    for window in windows.iter().step_by((windows.len() / 2).max(1)).take(2) {
        let name = format!("forecast_{}.png", &window.current[..8]);
        let figure = forecast_figure(&nusc, nuscenes_root, window, &methods)?;
        occ_eval::figures::save_png(&figure, &report_dir.join(&name))?;
        report.push(Block::Image {
            path: name,
            caption: format!(
                "{} sample {}: the six cameras at t, then rows = ground truth and each method, \
                 columns = +1 s, +2 s, +3 s (top-down, forward is up)",
                window.scene_name, window.current
            ),
        });
        let view = format!("view_{}.html", &window.current[..8]);
        let sources: Vec<occ_eval::viewer::ForecastSource> = methods
            .iter()
            .map(|(name, dir, _)| occ_eval::viewer::ForecastSource {
                name: name.clone(),
                path: occ_eval::predictions::prediction_path(dir, &window.current),
            })
            .collect();
        occ_eval::viewer::window_page(&sources, nuscenes_root, window)?
            .write(&report_dir.join(&view))?;
        report.push(Block::Embed {
            path: view,
            caption: format!(
                "{} sample {} in 3D: ground truth (camera-visible voxels) and each method; \
                 drag to orbit, keys 1/2/3 for +1/+2/+3 s, classes can be switched off",
                window.scene_name, window.current
            ),
        });
    }
    report.push(Block::Heading(
        "Per-class IoU and the Occ3D convention".into(),
    ));
    report.blocks.extend(markdown_blocks(&format!(
        "{current_class_md}\n{classes}\n{occ3d}"
    )));

    report.push(Block::Heading(
        "Monocular SemanticKITTI (SSC metric, val sequence 08)".into(),
    ));
    report.push(Block::Text(format!(
        "The kitti_mono_tiny model (one camera, 64x128 images, a 16x32x8 grid of 0.5 m voxels in \
         front of the car) trained here for {} + {} steps (stage 1, then ForecastOcc) on \
         sequence 00, depth supervised from the velodyne/ scans. Its forecasts, its current \
         frame repeated (copy-current) and the current ground truth repeated (an oracle-input \
         reference) are scored on the {} samples of sequence 08 at +1/+2/+3 s (frames f+10, \
         f+20, f+30), mapped to the 256x256x32 SSC grid.",
        kitti.training.stage1.steps, kitti.training.forecastocc.steps, kitti.samples
    )));
    report
        .blocks
        .extend(markdown_blocks(&format!("{ssc}\n{ssc_classes}")));

    report.push(Block::Heading(format!(
        "Training (demo preset: six cameras, 40x40x4 grid of 2 m voxels; kitti_mono_tiny; {})",
        device_label(args.device)
    )));
    let mut rows = Vec::new();
    for run in training.runs().into_iter().chain(kitti.training.runs()) {
        rows.push(vec![
            run.kind.label().to_owned(),
            run.steps.to_string(),
            run.first_loss.map_or("–".into(), |v| format!("{v:.3}")),
            run.final_loss.map_or("–".into(), |v| format!("{v:.3}")),
            run.mean_step_s.map_or("–".into(), |v| format!("{v:.3}")),
            format!("{:.0}", run.train_s),
        ]);
    }
    report.push(Block::Table {
        header: [
            "run",
            "steps",
            "first loss",
            "final loss (last 10)",
            "s/step",
            "train s (this call)",
        ]
        .map(String::from)
        .to_vec(),
        rows,
    });
    for run in training.runs().into_iter().chain(kitti.training.runs()) {
        let plot = run.run_dir.join("loss.svg");
        if plot.is_file() {
            let name = format!("loss_{}.svg", run.kind.dir_name());
            std::fs::create_dir_all(report_dir)
                .with_context(|| format!("creating {}", report_dir.display()))?;
            std::fs::copy(&plot, report_dir.join(&name))
                .with_context(|| format!("copying {}", plot.display()))?;
            report.push(Block::Image {
                path: name,
                caption: format!("{} loss", run.kind.label()),
            });
        }
    }
    Ok(())
}

/// The val-split forecasts (or, with `copy_current`, the current frame repeated) of
/// `checkpoint` on `data_root` into `dir`, on the demo's device.
fn predict_on(
    args: &DemoArgs,
    checkpoint: &Path,
    data_root: &Path,
    dir: &Path,
    copy_current: bool,
    bar: &indicatif::ProgressBar,
) -> anyhow::Result<occ_train::PredictSummary> {
    let opts = occ_train::predict::PredictOptions {
        method: if copy_current {
            occ_train::predict::PredictMethod::CopyCurrent
        } else {
            occ_train::predict::PredictMethod::Forecast
        },
        device: args.device,
        ..Default::default()
    };
    occ_train::predict_with(
        checkpoint,
        data_root,
        occ_data::nuscenes::Split::Val,
        dir,
        &opts,
        bar,
    )
    .with_context(|| format!("predicting with {}", checkpoint.display()))
}

/// What [`kitti_train_and_evaluate`] returns.
struct KittiOutcome {
    /// The two monocular runs.
    training: occ_train::DemoKittiTraining,
    /// ForecastOcc, copy-current and copy-current GT on the val sequence, SSC metric, with the
    /// model forward's windows/s where a model ran.
    results: Vec<(String, occ_eval::evaluate::EvalResult, Option<f64>)>,
    /// Forecasting samples of the val split.
    samples: usize,
}

/// Step 4: the monocular SemanticKITTI model, trained on the train sequences and scored with
/// the SSC metric on the val sequence beside copy-current and the copy-current-GT reference.
fn kitti_train_and_evaluate(
    args: &DemoArgs,
    kitti_root: &Path,
    runs_root: &Path,
    preds_root: &Path,
    progress: &occ_train::trainer::BarProgress,
) -> anyhow::Result<KittiOutcome> {
    use occ_data::kitti::KittiSplit;
    println!(
        "training {} + {} steps (monocular SemanticKITTI: stage 1, ForecastOcc)",
        occ_train::demo::demo_steps(occ_train::demo::DemoRunKind::KittiStage1, args.scale),
        occ_train::demo::demo_steps(occ_train::demo::DemoRunKind::KittiForecastOcc, args.scale),
    );
    let training = occ_train::demo_kitti_training(
        kitti_root,
        runs_root,
        args.scale,
        args.seed,
        args.device,
        progress,
    )
    .with_context(|| format!("training on {}", kitti_root.display()))?;
    let bar = crate::commands::progress_bar("predict");
    let ckpt = &training.forecastocc.checkpoint;
    let mut results = Vec::new();
    for (name, folder, copy) in [
        ("ForecastOcc (monocular)", "kitti-forecastocc", false),
        ("copy-current (monocular)", "kitti-copy-current", true),
    ] {
        let dir = preds_root.join(folder);
        let summary = predict_on(args, ckpt, kitti_root, &dir, copy, &bar)?;
        let mut result = occ_eval::evaluate::evaluate_kitti(kitti_root, &dir, KittiSplit::Val)
            .with_context(|| format!("evaluating {}", dir.display()))?;
        result.provenance = occ_eval::card::Provenance::read(&dir).0;
        result.write_json(dir.join("metrics.json"))?;
        results.push((name.to_owned(), result, Some(summary.forward_fps)));
    }
    bar.finish_and_clear();
    let gt_dir = preds_root.join("kitti-copy-current-gt");
    let samples = occ_eval::baselines::copy_current_gt_kitti(
        kitti_root,
        &gt_dir,
        KittiSplit::Val,
        &indicatif::ProgressBar::hidden(),
    )?;
    let gt = occ_eval::evaluate::evaluate_kitti(kitti_root, &gt_dir, KittiSplit::Val)
        .with_context(|| format!("evaluating {}", gt_dir.display()))?;
    results.push((
        format!("{} (monocular)", occ_eval::baselines::COPY_CURRENT_GT_NAME),
        gt,
        None,
    ));
    Ok(KittiOutcome {
        training,
        results,
        samples,
    })
}

/// What the report calls the device the demo ran on.
fn device_label(device: occ_model::DeviceChoice) -> String {
    match device {
        occ_model::DeviceChoice::Cpu => "CPU".to_owned(),
        gpu => format!("GPU, --device {gpu}"),
    }
}

/// The current-frame table: mIoU and IoU of each model's present-time prediction, both
/// conventions (every horizon of these results is the current frame; the first is shown).
fn current_table_markdown(rows: &[(String, occ_eval::evaluate::EvalResult)]) -> String {
    use occ_eval::evaluate::Metric;
    use std::fmt::Write as _;
    let mut s = String::from(
        "_Current frame (t): each model's prediction of the present vs the labels at t_\n\n\
         | Model | mIoU (official) | IoU (official) | mIoU (Occ3D) | IoU (Occ3D) |\n\
         |:--|--:|--:|--:|--:|\n",
    );
    for (name, r) in rows {
        let get = |m: Metric| r.get(m).map(|x| &x.horizons[0].scores);
        let cell = |v: Option<f64>| {
            v.filter(|x| x.is_finite())
                .map_or("–".into(), |x| format!("{x:.2}"))
        };
        let (o, c) = (get(Metric::Official), get(Metric::Occ3d));
        let _ = writeln!(
            s,
            "| {name} | {} | {} | {} | {} |",
            cell(o.map(|x| x.miou)),
            cell(o.map(|x| x.iou)),
            cell(c.map(|x| x.miou)),
            cell(c.map(|x| x.iou)),
        );
    }
    s
}

/// The first horizon's block of a per-class table (the current-frame results repeat it),
/// relabelled as the current frame.
fn first_horizon_only(table: &str) -> String {
    let mut blocks = table.split("Per-class IoU at ").filter(|b| !b.is_empty());
    blocks.next().map_or_else(String::new, |b| {
        let b = b.split_once(':').map_or(b, |(_, rest)| rest);
        format!("Per-class IoU on the current frame (official):{b}")
    })
}

/// `report/metrics.json`: every method's scores (official key names), the current-frame scores
/// and the step counts, without timings, so two runs with one seed give the same file.
fn write_metrics_json(
    report_dir: &Path,
    training: &occ_train::DemoTraining,
    current: &[(String, occ_eval::evaluate::EvalResult)],
    results: &[(String, occ_eval::evaluate::EvalResult, Option<f64>)],
    comparisons: &[(String, occ_eval::bootstrap::PairedBootstrap)],
    kitti: &KittiOutcome,
) -> anyhow::Result<()> {
    let mut methods = serde_json::Map::new();
    for (name, r, _) in results {
        methods.insert(name.clone(), r.to_json());
    }
    let mut current_frame = serde_json::Map::new();
    for (name, r) in current {
        current_frame.insert(name.clone(), r.to_json());
    }
    let steps: serde_json::Map<String, serde_json::Value> = training
        .runs()
        .into_iter()
        .chain(kitti.training.runs())
        .map(|r| (r.kind.dir_name().to_owned(), serde_json::json!(r.steps)))
        .collect();
    let mut monocular = serde_json::Map::new();
    for (name, r, _) in &kitti.results {
        monocular.insert(name.clone(), r.to_json());
    }
    let json = serde_json::json!({
        "steps": steps,
        "current_frame": current_frame,
        "forecast": methods,
        "forecast_comparisons": comparisons
            .iter()
            .map(|(label, b)| serde_json::json!({ "comparison": label, "paired_bootstrap": b }))
            .collect::<Vec<_>>(),
        "monocular_semantickitti": monocular,
    });
    let text = serde_json::to_vec_pretty(&json)?;
    std::fs::create_dir_all(report_dir)
        .with_context(|| format!("creating {}", report_dir.display()))?;
    occ_data::atomic::write_atomic(&report_dir.join("metrics.json"), &text)?;
    Ok(())
}

/// The paired bootstraps (official convention, over the val windows) of ForecastOcc minus
/// Naive and ForecastOcc minus copy-current.
fn forecast_comparisons(
    results: &[(String, occ_eval::evaluate::EvalResult, Option<f64>)],
) -> anyhow::Result<Vec<(String, occ_eval::bootstrap::PairedBootstrap)>> {
    let find = |name: &str| {
        results
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, r, _)| r)
            .with_context(|| format!("no {name} result"))
    };
    let forecastocc = find("ForecastOcc")?;
    ["Naive", "copy-current"]
        .into_iter()
        .map(|other| {
            let boot = occ_eval::bootstrap::paired_bootstrap(
                forecastocc,
                find(other)?,
                occ_eval::evaluate::Metric::Official,
                occ_eval::bootstrap::DEFAULT_RESAMPLES,
                occ_eval::bootstrap::DEFAULT_SEED,
            )?;
            Ok((format!("ForecastOcc - {other}"), boot))
        })
        .collect()
}

/// The report's forecast figure of one window: cameras, GT and every method per horizon
/// ([`occ_eval::figures::forecast_figure`]), read back from the methods' prediction folders.
fn forecast_figure(
    nusc: &occ_data::nuscenes::NuScenes,
    nuscenes_root: &Path,
    window: &occ_data::window::Window,
    methods: &[(String, PathBuf, Option<f64>)],
) -> anyhow::Result<image::RgbImage> {
    use occ_eval::predictions::{ForecastGrid, read_forecast};
    let forecasts = methods
        .iter()
        .map(|(_, dir, _)| read_forecast(dir, &window.current, ForecastGrid::Occ3d))
        .collect::<Result<Vec<_>, _>>()?;
    let rows: Vec<(&str, &[Vec<u8>; 3])> = methods
        .iter()
        .zip(&forecasts)
        .map(|((name, _, _), f)| (name.as_str(), f))
        .collect();
    Ok(occ_eval::figures::forecast_figure(
        nusc,
        nuscenes_root,
        window,
        &rows,
    )?)
}
