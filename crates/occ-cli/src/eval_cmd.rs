//! `forecastocc eval` and `forecastocc baseline`: thin drivers over `occ_eval::evaluate` and
//! `occ_eval::baselines` (metric: official-spec.md §9, data-formats.md
//! §2.5, §2.6, §3.4; prediction layout: `occ_eval::predictions`).

use std::path::{Path, PathBuf};

use anyhow::{Context as _, bail};
use clap::{Args, Subcommand, ValueEnum};
use occ_data::kitti::KittiSplit;
use occ_data::nuscenes::Split;
use occ_eval::card::{Provenance, card_text};
use occ_eval::evaluate::{
    Convention, DatasetKind, EvalResult, ExtraFilePolicy, class_table_markdown, detect_dataset,
    evaluate_kitti_with, evaluate_nuscenes_with, table_markdown_metric,
};

use crate::commands::progress_bar;

/// A dataset split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SplitArg {
    /// nuScenes train (mini_train for v1.0-mini); KITTI 00-07, 09, 10.
    Train,
    /// nuScenes val (mini_val); KITTI 08.
    Val,
    /// nuScenes test; KITTI 11-21 (no labels, so nothing to score).
    Test,
}

impl SplitArg {
    fn nuscenes(self) -> Split {
        match self {
            SplitArg::Train => Split::Train,
            SplitArg::Val => Split::Val,
            SplitArg::Test => Split::Test,
        }
    }

    fn kitti(self) -> KittiSplit {
        match self {
            SplitArg::Train => KittiSplit::Train,
            SplitArg::Val => KittiSplit::Val,
            SplitArg::Test => KittiSplit::Test,
        }
    }
}

/// Which nuScenes metric convention(s) to report.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ConventionArg {
    /// ForecastOcc's code: full volume, mIoU over classes 0..16 with absent classes as 0.
    Official,
    /// Occ3D: mask_camera voxels only, nanmean over present classes.
    Occ3d,
    /// Both, labelled (the ForecastOcc one at the top level of metrics.json).
    Both,
}

impl From<ConventionArg> for Convention {
    fn from(c: ConventionArg) -> Self {
        match c {
            ConventionArg::Official => Convention::Official,
            ConventionArg::Occ3d => Convention::Occ3d,
            ConventionArg::Both => Convention::Both,
        }
    }
}

/// Arguments of `forecastocc eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Prediction folder: `<sample_token>.npz` (nuScenes) or `<SS>/<FFFFFF>.npz` (KITTI), each
    /// holding `semantics`, uint8, shape (3, X, Y, Z) for +1/+2/+3 s.
    #[arg(long)]
    pub pred: PathBuf,
    /// Dataset root (the folder holding `v1.0-*` and `gts/`, or `sequences/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Split whose forecasting windows are scored.
    #[arg(long, value_enum, default_value_t = SplitArg::Val)]
    pub split: SplitArg,
    /// nuScenes metric convention(s); SemanticKITTI always uses the SSC metric.
    #[arg(long, value_enum, default_value_t = ConventionArg::Both)]
    pub convention: ConventionArg,
    /// Where metrics.json is written (atomically); the Markdown tables go beside it (.md).
    #[arg(long, default_value = "metrics.json")]
    pub out: PathBuf,
    /// Method name in the table (default: the prediction folder's name).
    #[arg(long)]
    pub name: Option<String>,
    /// Frames per second to show in the table's FPS column (default: the end-to-end windows/s
    /// that `predict` recorded in PRED/predict.json, if there is one).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Fail instead of warning when the prediction folder holds files that are not a
    /// prediction for a sample of the split: `.npz` files of samples outside the split and
    /// files with other names or extensions (predict's own `predict.json` and `png/*.png`
    /// are allowed). Without it they are listed in a warning on stderr and skipped.
    #[arg(long)]
    pub strict: bool,
    /// Score against the current frame's labels (t) instead of +1/+2/+3 s: for a stage-1
    /// model's `predict --copy-current` output, whose three horizons then all show its
    /// current-frame (Occ3D-task) score. nuScenes only.
    #[arg(long)]
    pub current_frame: bool,
    /// A second prediction folder (method B) to compare with: it is scored the same way, and a
    /// paired bootstrap over the windows gives, per horizon, the difference PRED - B in mIoU
    /// and geometric IoU with its 95 % interval (Markdown table and `comparison` in
    /// metrics.json). An interval above zero means PRED is better beyond resampling noise.
    #[arg(long, value_name = "B")]
    pub against: Option<PathBuf>,
    /// Method B's name in the comparison (default: its folder's name).
    #[arg(long, requires = "against")]
    pub against_name: Option<String>,
    /// Bootstrap resamples for --against.
    #[arg(long, default_value_t = occ_eval::bootstrap::DEFAULT_RESAMPLES, requires = "against")]
    pub resamples: usize,
}

/// The folder's name, for tables.
fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map_or_else(|| "method".into(), |n| n.to_string_lossy().into_owned())
}

/// Runs `forecastocc eval`: scores, prints the tables, writes metrics.json and the .md.
pub fn eval(args: &EvalArgs) -> anyhow::Result<()> {
    occ_data::places::output_file(&args.out, "--out")?;
    let policy = if args.strict {
        ExtraFilePolicy::Error
    } else {
        ExtraFilePolicy::Warn
    };
    let result = evaluate_against(
        &args.data,
        &args.pred,
        args.split,
        args.convention.into(),
        policy,
        args.current_frame,
    )?;
    if !result.extra.is_empty() {
        eprintln!(
            "warning: {}: {} (not evaluated; --strict makes this an error)",
            args.pred.display(),
            result.extra
        );
    }
    let (recorded, warning) = Provenance::read(&args.pred);
    if let Some(w) = warning {
        eprintln!("warning: {w}");
    }
    let mut name = args.name.clone().unwrap_or_else(|| folder_name(&args.pred));
    if recorded.official_compat() {
        // the released numbers' behaviour (official-spec.md §1.7), not our default
        name.push_str(" (official-compat lifting)");
    }
    let fps = args.fps.or(recorded.fps);
    let mut result = result;
    result.provenance = recorded;
    let mut markdown = format!("{}\n{}", markdown(&name, &result, fps), card_text(&result));
    let mut json = result.to_json();
    if let Some(b_dir) = &args.against {
        let b = evaluate_against(
            &args.data,
            b_dir,
            args.split,
            args.convention.into(),
            policy,
            args.current_frame,
        )?;
        let b_name = args
            .against_name
            .clone()
            .unwrap_or_else(|| folder_name(b_dir));
        let metric = result
            .headline()
            .map(|m| m.metric)
            .context("nothing was scored")?;
        let boot = occ_eval::bootstrap::paired_bootstrap(
            &result,
            &b,
            metric,
            args.resamples,
            occ_eval::bootstrap::DEFAULT_SEED,
        )
        .with_context(|| format!("comparing {} with {}", args.pred.display(), b_dir.display()))?;
        markdown.push('\n');
        markdown.push_str(&table_markdown_metric(
            &[(&name, &result, fps), (&b_name, &b, None)],
            metric,
        ));
        markdown.push('\n');
        let label = format!("{name} - {b_name}");
        markdown.push_str(&occ_eval::bootstrap::bootstrap_markdown(&[(&label, &boot)]));
        json["comparison"] = serde_json::json!({
            "a": name,
            "b": b_name,
            "b_pred": b_dir.display().to_string(),
            "paired_bootstrap": boot,
        });
    }
    // Files first, so a closed stdout (`| head`) cannot lose them.
    let mut text = serde_json::to_string_pretty(&json).context("metrics.json")?;
    text.push('\n');
    occ_data::atomic::write_atomic(&args.out, text.as_bytes())
        .with_context(|| format!("writing {}", args.out.display()))?;
    let md = args.out.with_extension("md");
    occ_data::atomic::write_atomic(&md, markdown.as_bytes())
        .with_context(|| format!("writing {}", md.display()))?;
    print!("{markdown}");
    println!(
        "{} samples of {} `{}`; wrote {} and {}",
        result.num_samples,
        match result.dataset {
            DatasetKind::Nuscenes => "nuScenes",
            DatasetKind::Kitti => "SemanticKITTI",
        },
        result.split,
        args.out.display(),
        md.display()
    );
    Ok(())
}

/// Scores `pred` against the dataset at `data`, whichever kind it is; files of `pred` that
/// are not a prediction of the split are handled by `extra`. With `current_frame`, against
/// the current frame's labels instead of the futures' (nuScenes only).
fn evaluate_against(
    data: &Path,
    pred: &Path,
    split: SplitArg,
    convention: Convention,
    extra: ExtraFilePolicy,
    current_frame: bool,
) -> anyhow::Result<EvalResult> {
    if !pred.is_dir() {
        bail!("prediction folder does not exist: {}", pred.display());
    }
    let bar = progress_bar("eval");
    let result = match detect_dataset(data) {
        Some(DatasetKind::Nuscenes) if current_frame => {
            occ_eval::evaluate::evaluate_nuscenes_current(
                data,
                pred,
                split.nuscenes(),
                convention,
                extra,
                &bar,
            )
        }
        Some(DatasetKind::Nuscenes) => {
            evaluate_nuscenes_with(data, pred, split.nuscenes(), convention, extra, &bar)
        }
        Some(DatasetKind::Kitti) if current_frame => {
            bar.finish_and_clear();
            bail!("--current-frame scores nuScenes + Occ3D sets, not SemanticKITTI")
        }
        Some(DatasetKind::Kitti) => evaluate_kitti_with(data, pred, split.kitti(), extra, &bar),
        None => bail!(
            "{} holds neither v1.0-* nuScenes tables nor SemanticKITTI sequences/",
            data.display()
        ),
    };
    bar.finish_and_clear();
    result.with_context(|| format!("evaluating {} on {}", pred.display(), data.display()))
}

/// The Table-I-shaped table of every convention present, then the per-class tables.
pub fn markdown(name: &str, result: &EvalResult, fps: Option<f64>) -> String {
    let rows = [(name, result, fps)];
    let mut out = String::new();
    for m in result.metrics() {
        out.push_str(&table_markdown_metric(&rows, m.metric));
        out.push('\n');
    }
    for m in result.metrics() {
        out.push_str(&class_table_markdown(&[(name, result)], m.metric));
    }
    out
}

/// Arguments of `forecastocc baseline`.
#[derive(Debug, Args)]
pub struct BaselineArgs {
    /// Which reference predictions to write.
    #[command(subcommand)]
    pub kind: BaselineKind,
}

/// Reference predictions that need no model.
#[derive(Debug, Subcommand)]
pub enum BaselineKind {
    /// "copy-current GT" (oracle input): the current frame's ground truth repeated for all
    /// three horizons. Not the copy-current baseline, which repeats a model's
    /// current-frame prediction.
    CopyGt(GtBaselineArgs),
    /// The future ground truth itself (nuScenes only): checks the evaluation plumbing (IoU 100).
    FutureGt(GtBaselineArgs),
}

/// Arguments of the GT baselines.
#[derive(Debug, Args)]
pub struct GtBaselineArgs {
    /// Dataset root (the folder holding `v1.0-*` and `gts/`, or `sequences/`).
    #[arg(long)]
    pub data: PathBuf,
    /// Output prediction folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Split whose forecasting windows get a prediction.
    #[arg(long, value_enum, default_value_t = SplitArg::Val)]
    pub split: SplitArg,
}

/// Runs `forecastocc baseline`.
pub fn baseline(args: &BaselineArgs) -> anyhow::Result<()> {
    let (a, future) = match &args.kind {
        BaselineKind::CopyGt(a) => (a, false),
        BaselineKind::FutureGt(a) => (a, true),
    };
    let bar = progress_bar("baseline");
    let written = match (detect_dataset(&a.data), future) {
        (Some(DatasetKind::Nuscenes), false) => {
            occ_eval::baselines::copy_current_gt(&a.data, &a.out, a.split.nuscenes(), &bar)
        }
        (Some(DatasetKind::Nuscenes), true) => {
            occ_eval::baselines::future_gt_oracle(&a.data, &a.out, a.split.nuscenes(), &bar)
        }
        (Some(DatasetKind::Kitti), false) => {
            occ_eval::baselines::copy_current_gt_kitti(&a.data, &a.out, a.split.kitti(), &bar)
        }
        (Some(DatasetKind::Kitti), true) => {
            bail!("future-gt is implemented for nuScenes only")
        }
        (None, _) => bail!(
            "{} holds neither v1.0-* nuScenes tables nor SemanticKITTI sequences/",
            a.data.display()
        ),
    };
    bar.finish_and_clear();
    let written = written.with_context(|| format!("writing predictions to {}", a.out.display()))?;
    println!("wrote {written} predictions to {}", a.out.display());
    Ok(())
}
