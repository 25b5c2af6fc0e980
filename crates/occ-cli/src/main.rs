//! `forecastocc`: the command-line entry point. It holds no logic of its own: each subcommand
//! parses its arguments and calls one library function (STYLE.md §2.6, §2.8).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context as _, bail};
use clap::{Parser, Subcommand};

mod bench_cmd;
mod commands;
mod demo;
mod eval_cmd;
mod import_cmd;
mod train_cmd;
mod view_cmd;

/// Camera-only 3D semantic occupancy forecasting (ForecastOcc) in Rust.
///
/// Reads nuScenes + Occ3D-nuScenes and SemanticKITTI exactly as published, and ships a
/// synthetic driving world that writes datasets in those same formats. Start with
/// `forecastocc demo`.
#[derive(Debug, Parser)]
#[command(version, propagate_version = true)]
struct Args {
    #[command(subcommand)]
    command: Command,
    /// More log output (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The embedded default end to end: synthetic datasets, checks, pictures, a report.
    ///
    /// Writes a synthetic nuScenes + Occ3D set and a small SemanticKITTI set under
    /// `OUT/data`, inspects them, renders sample pictures, and writes `OUT/report/index.html`.
    /// Needs no arguments; re-running reuses the data unless `--fresh`.
    Demo(demo::DemoArgs),
    /// Time one inference forward of a model, per stage: wall time, FLOP estimate, GFLOP/s,
    /// peak memory; --streaming adds the forecast after one new frame with the older frames'
    /// image encodings buffered. Random weights, synthetic input, batch 1. Prints a table and
    /// writes JSON (--json) that tools/bench_pytorch.py --rust compares with PyTorch.
    Bench(bench_cmd::BenchArgs),
    /// Score forecast predictions (any method's) with the official metrics; print the table.
    ///
    /// Reads `PRED/<sample_token>.npz` (nuScenes) or `PRED/<SS>/<FFFFFF>.npz` (SemanticKITTI),
    /// key `semantics`, uint8 (3, X, Y, Z) for +1/+2/+3 s. Writes metrics.json (official key
    /// names; `occ3d` section) and the Markdown tables beside it. Missing or malformed files
    /// are errors naming the file.
    Eval(eval_cmd::EvalArgs),
    /// Write reference predictions that need no model (copy-current GT, future GT).
    Baseline(eval_cmd::BaselineArgs),
    /// Train ForecastOcc: stage 1 (current occupancy) or stage 2 (forecasting, --init-from a
    /// stage-1 checkpoint), with the official recipe (AdamW, forecaster lr x100, global-norm
    /// clip 5, warmup, EMA). Writes checkpoints, metrics.jsonl, loss.svg and config.json into
    /// --run; --resume continues a killed run exactly. SIGTERM or SIGINT checkpoints the step in
    /// progress and exits with status 75 (errors: 2), so a job script can requeue with --resume.
    Train(Box<train_cmd::TrainArgs>),
    /// Write a checkpoint's forecasts for every official window of a split (or one --sample):
    /// OUT/<sample_token>.npz with `semantics`, uint8 (3, 200, 200, 16) for +1/+2/+3 s, the
    /// layout `eval` reads; --copy-current writes the copy-current baseline instead. SIGTERM
    /// keeps the finished windows in OUT.partial and exits 75; --resume finishes them.
    Predict(train_cmd::PredictArgs),
    /// `predict` as a stream over each scene's keyframes: a ring buffer keeps the encoded images
    /// of the last frames, so each window encodes only its newest frame (same files as
    /// `predict`; prints how many frames the image encoder ran on).
    Stream(train_cmd::PredictArgs),
    /// Import PyTorch weights (official `forecastocc.pth`, an EMA file, or timm
    /// `tf_efficientnet_b3` ImageNet weights) into a burnpack record, strictly.
    ///
    /// Every official key must land on a model tensor and every tensor must be filled (only
    /// `num_batches_tracked` is ignored); otherwise the complete lists of missing, unused and
    /// mis-shaped tensors are printed and nothing is written. Prints keys applied, parameters
    /// and per-prefix counts.
    Import(import_cmd::ImportArgs),
    /// Write a synthetic dataset in the real formats (nuScenes v1.0 + Occ3D, or SemanticKITTI).
    ///
    /// The world is procedural: roads, sidewalks, buildings, vegetation, parked and moving
    /// vehicles, pedestrians and cyclists, with an ego car driving through it. Cameras and LiDAR
    /// are ray cast; Occ3D labels are voxelised with ray-cast lidar/camera masks. Same seed and
    /// options give byte-identical files.
    Synth(commands::SynthArgs),
    /// Show what a dataset holds and any inconsistency found.
    ///
    /// nuScenes (+ Occ3D): version, scenes and splits, keyframes, official forecasting windows
    /// per split, sample_data per channel, LiDAR points, class histogram and mask coverage.
    /// SemanticKITTI: sequences, frames, labelled frames, windows per split, SSC histogram.
    /// Then every inconsistency found (missing or corrupt files, wrong image sizes, masks...).
    Inspect {
        /// Dataset root (the folder holding `v1.0-*`, or `sequences/` / `dataset/sequences/`).
        dir: PathBuf,
        /// Print the full report as JSON instead of text.
        #[arg(long)]
        json: bool,
        /// Exit with status 2 (the status of every error) when an inconsistency is found.
        #[arg(long)]
        strict: bool,
    },
    /// Print the network's module tree: parameters per top-level module (named as the official
    /// state-dict prefixes), the total, and the input/output shapes of a preset.
    ///
    /// Presets: official_nuscenes (the released model), official_compat (the same with the
    /// official horizon-lifting quirk), paper_nuscenes, pdcast_nuscenes (the official model with
    /// the PDCast (reconstructed) forecaster), kitti_mono, tiny (CPU tests), kitti_mono_tiny,
    /// demo (CPU, the demo's: six cameras, the whole Occ3D volume at 2 m).
    ModelSummary {
        /// Preset name.
        #[arg(long, default_value = "official_nuscenes")]
        preset: String,
    },
    /// Write a 3D viewer of forecasts as one HTML file that opens offline: orbit, zoom, step
    /// through +1/+2/+3 s (slider or keys 1/2/3), toggle classes, with the ground truth of
    /// --gt beside the forecasts and an ego-car marker.
    ///
    /// `forecastocc view PRED/<token>.npz --gt D --out view.html`; several forecast files of one
    /// sample become panels side by side under one camera.
    View(view_cmd::ViewArgs),
    /// Render one sample's ground truth: camera images plus top-down occupancy, as a PNG.
    ///
    /// For nuScenes pass a sample token; for SemanticKITTI pass `SEQ/FRAME` (e.g. `08/000005`).
    RenderGt {
        /// Dataset root (the folder holding `v1.0-*`, or `sequences/`).
        dir: PathBuf,
        /// Sample token (nuScenes) or `SEQ/FRAME` (SemanticKITTI). Default: the first sample.
        #[arg(long)]
        sample: Option<String>,
        /// Output PNG.
        #[arg(long, default_value = "sample.png")]
        out: PathBuf,
    },
}

/// The long help of every `--device` option.
pub const DEVICE_HELP: &str = "Where the model runs: `cpu` (the default: burn's flex backend, \
with the CPU kernels at inference), `gpu` (burn's wgpu backend on the adapter wgpu prefers, a \
high-power GPU first; CUBECL_WGPU_DEFAULT_DEVICE overrides it), `gpu:N` (the N-th discrete GPU) \
or `gpu-cpu` (wgpu on a software adapter such as Mesa's lavapipe, Debian package \
mesa-vulkan-drivers). The GPU kinds run burn's stock ops and need a binary built with the cargo \
feature `gpu`: cargo build --release -p occ-cli --features gpu";

/// glibc's malloc setting that backs its large (mmap'd) blocks with transparent huge pages
/// (`madvise(MADV_HUGEPAGE)`, glibc >= 2.35; older versions ignore it).
const HUGEPAGE_TUNABLE: &str = "glibc.malloc.hugetlb=1";

/// On Linux with glibc, runs this program again with [`HUGEPAGE_TUNABLE`] set, unless
/// `GLIBC_TUNABLES` is already set (which includes the re-run itself) or
/// `FORECASTOCC_HUGEPAGES=0`. The tensors of a full-size forward are 80-330 MB blocks that
/// glibc maps fresh for each allocation; with 4 KiB pages the kernel spent ~13 % of a forward
/// zeroing pages on first touch (perf), and huge pages made `forecastocc bench` faster
/// (docs/choices.md). Returns only when no re-run happened.
fn rerun_with_huge_pages() {
    if !cfg!(all(target_os = "linux", target_env = "gnu"))
        || std::env::var_os("GLIBC_TUNABLES").is_some()
        || std::env::var("FORECASTOCC_HUGEPAGES").is_ok_and(|v| v.trim() == "0")
    {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt as _;
        let Ok(exe) = std::env::current_exe() else {
            return;
        };
        // `exec` only returns on failure; then this process simply goes on without huge pages
        let err = std::process::Command::new(exe)
            .args(std::env::args_os().skip(1))
            .env("GLIBC_TUNABLES", HUGEPAGE_TUNABLE)
            .exec();
        log::debug!("re-running with {HUGEPAGE_TUNABLE} failed: {err}");
    }
}

fn main() -> ExitCode {
    exit_quietly_on_broken_pipe();
    rerun_with_huge_pages();
    let args = Args::parse();
    let level = match args.verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or(level))
        .format_timestamp(None)
        .init();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) if is_broken_pipe(&err) => ExitCode::SUCCESS,
        Err(err) if is_interrupted(&err) => {
            eprintln!("stopped: {err:#}");
            ExitCode::from(occ_train::interrupt::EXIT_INTERRUPTED)
        }
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

/// A closed stdout or stderr (`forecastocc inspect D | head`) ends the program quietly with
/// status 0, as ripgrep does, instead of the panic `println!` raises on `EPIPE` (Rust ignores
/// `SIGPIPE`, and restoring it needs `unsafe`). Every other panic goes to the default hook.
fn exit_quietly_on_broken_pipe() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to std") && msg.contains("Broken pipe") {
            std::process::exit(0);
        }
        default(info);
    }));
}

/// True when `err` comes from writing to a closed pipe.
fn is_broken_pipe(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
    })
}

/// True when `err` is a command stopped by SIGTERM or SIGINT after saving its state
/// ([`occ_train::interrupt`]): exit status [`occ_train::interrupt::EXIT_INTERRUPTED`].
fn is_interrupted(err: &anyhow::Error) -> bool {
    err.chain().any(|e| {
        e.downcast_ref::<train_cmd::Interrupted>().is_some()
            || matches!(
                e.downcast_ref::<occ_train::OccTrainError>(),
                Some(occ_train::OccTrainError::Interrupted { .. })
            )
    })
}

fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Demo(args) => {
            let index = demo::demo(&args)?;
            println!("report: {}", index.display());
            Ok(())
        }
        Command::Synth(synth) => commands::synth(&synth),
        Command::Bench(args) => bench_cmd::bench(&args),
        Command::Eval(args) => eval_cmd::eval(&args),
        Command::Baseline(args) => eval_cmd::baseline(&args),
        Command::Train(args) => train_cmd::train(&args),
        Command::Predict(args) => train_cmd::predict(&args),
        Command::Stream(mut args) => {
            args.streaming = true;
            train_cmd::predict(&args)
        }
        Command::Import(args) => import_cmd::import(&args),
        Command::Inspect { dir, json, strict } => inspect(&dir, json, strict),
        Command::ModelSummary { preset } => {
            print!("{}", occ_model::summary::model_summary(&preset)?);
            Ok(())
        }
        Command::View(args) => view_cmd::view(&args),
        Command::RenderGt { dir, sample, out } => render_gt(&dir, sample.as_deref(), &out),
    }
}

/// Opens the first nuScenes version found under `dir` (trainval, mini, test).
pub(crate) fn open_nuscenes(dir: &Path) -> anyhow::Result<Option<occ_data::nuscenes::NuScenes>> {
    let Some(version) = occ_data::nuscenes::Version::find(dir) else {
        return Ok(None);
    };
    let version = version.as_str();
    let nusc = occ_data::nuscenes::NuScenes::load(dir, version)
        .with_context(|| format!("loading nuScenes {version} from {}", dir.display()))?;
    Ok(Some(nusc))
}

fn inspect(dir: &Path, json: bool, strict: bool) -> anyhow::Result<()> {
    let report =
        occ_data::inspect::inspect(dir).with_context(|| format!("inspecting {}", dir.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{report}");
    }
    let problems = report.inconsistencies().len();
    if strict && problems > 0 {
        // The report went to stdout; stderr names the first problem too.
        let first = &report.inconsistencies()[0];
        let noun = if problems == 1 {
            "inconsistency"
        } else {
            "inconsistencies"
        };
        bail!(
            "{problems} {noun} found in {} (first: {first})",
            dir.display()
        );
    }
    Ok(())
}

fn render_gt(dir: &Path, sample: Option<&str>, out: &Path) -> anyhow::Result<()> {
    occ_data::places::output_file(out, "--out")?;
    let figure = if let Some(nusc) = open_nuscenes(dir)? {
        let token = match sample {
            Some(t) => t.to_owned(),
            None => match nusc.samples().first() {
                Some(s) => s.token.clone(),
                None => bail!("the dataset has no samples: {}", dir.display()),
            },
        };
        occ_eval::figures::nuscenes_sample_figure(&nusc, &token)?
    } else {
        let layout = occ_data::kitti::KittiLayout::discover(dir).with_context(|| {
            format!(
                "{} holds neither v1.0-* nuScenes tables nor KITTI sequences",
                dir.display()
            )
        })?;
        let (sequence, frame) = match sample {
            Some(s) => {
                let (seq, frame) = s.split_once('/').with_context(|| {
                    format!("--sample {s:?}: expected SEQ/FRAME for SemanticKITTI, e.g. 08/000005")
                })?;
                let number = |part: &str, what: &str| {
                    part.parse::<u32>().with_context(|| {
                        format!(
                            "--sample {s:?}: the {what} {part:?} is not a number; expected \
                             SEQ/FRAME for SemanticKITTI, e.g. 08/000005"
                        )
                    })
                };
                (number(seq, "sequence")?, number(frame, "frame")?)
            }
            None => first_kitti_frame(&layout)?,
        };
        occ_eval::figures::kitti_frame_figure(&layout, sequence, frame)?
    };
    occ_eval::figures::save_png(&figure, out)?;
    println!(
        "wrote {} ({}x{})",
        out.display(),
        figure.width(),
        figure.height()
    );
    Ok(())
}

fn first_kitti_frame(layout: &occ_data::kitti::KittiLayout) -> anyhow::Result<(u32, u32)> {
    for sequence in 0..100 {
        if !layout.sequence_dir(sequence).is_dir() {
            continue;
        }
        if let Some(&frame) = layout.labelled_frames(sequence)?.first() {
            return Ok((sequence, frame));
        }
    }
    bail!("no labelled frame found under {}", layout.root().display())
}
