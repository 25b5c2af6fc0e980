//! `forecastocc bench`: argument parsing and output for [`occ_model::bench::run_bench`].

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum};
use occ_model::bench::{BenchOptions, run_bench};
use occ_model::{ForecastOccConfig, KernelMode};

/// Which convolution and attention implementation the CPU uses at inference (the engine that
/// `bench`, `predict` and `stream` build once, `occ_model::engine`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum KernelsArg {
    /// The compiled CPU engine (occ_model::kernels): 3D convolutions on channels-last volumes (stride-1 3x3x3 as
    /// Winograd F(2x2x2, 3x3x3), the others as implicit GEMM), 2D convolutions (image backbone,
    /// DepthNet) and attention as direct GEMMs, BatchNorm folded.
    Fast,
    /// The same kernels with every 3D convolution as the direct implicit GEMM (no Winograd).
    Direct,
    /// burn-flex's stock ops (im2col conv2d / conv3d, separate BatchNorm, stock attention).
    Stock,
}

impl KernelsArg {
    /// The engine's mode.
    pub fn mode(self) -> KernelMode {
        match self {
            Self::Fast => KernelMode::Fast,
            Self::Direct => KernelMode::Direct,
            Self::Stock => KernelMode::Stock,
        }
    }
}

/// The preset benchmarked when none is named.
const DEFAULT_PRESET: &str = "official_nuscenes";

/// Arguments of `forecastocc bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Model preset (official_nuscenes is the released model, 6 cameras x 4 frames at 256x704,
    /// grid 200x200x16; tiny runs in a second).
    #[arg(long, default_value = DEFAULT_PRESET, conflicts_with = "config")]
    pub preset: String,
    /// TOML model file instead of a preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Time these weights instead of random ones (a training checkpoint, which brings its own
    /// architecture, or a burnpack / PyTorch file in the --preset / --config architecture;
    /// see `predict --weights`).
    #[arg(long, value_name = "WEIGHTS")]
    pub weights: Option<PathBuf>,
    /// Also time a streaming forecast: one new frame arrives, the previous frames' image
    /// encodings come from the ring buffer.
    #[arg(long)]
    pub streaming: bool,
    /// Where to run (see `forecastocc train --help`).
    #[arg(long, default_value = "cpu", value_name = "DEVICE", long_help = crate::DEVICE_HELP)]
    pub device: occ_model::DeviceChoice,
    /// Float precision of the weights and the arithmetic: f32 (default), or f16 / bf16 on a GPU
    /// kind whose adapter has that arithmetic (see `forecastocc predict --help`).
    #[arg(long, default_value = "f32", value_name = "PRECISION")]
    pub precision: occ_model::Precision,
    /// CPU inference kernels or burn's stock ops.
    #[arg(long, value_enum, default_value_t = KernelsArg::Fast)]
    pub kernels: KernelsArg,
    /// Timed forwards (the fastest is reported, all totals kept in the JSON).
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
    /// Write the report as JSON here (what tools/bench_pytorch.py --rust reads).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Time training steps instead of an inference forward: stage 1 and stage 2 (ForecastOcc,
    /// initialised from that stage 1) of the demo's recipe, each `--warmup` steps and then
    /// `--steps` timed ones (forward, losses, backward, clip, AdamW, EMA, with the loader), on
    /// the demo preset unless --preset names another. Prints median / mean / min seconds per
    /// step, samples per second, the loader wait and the cores actually used.
    #[arg(long, conflicts_with_all = ["weights", "streaming", "config"])]
    pub train: bool,
    /// --train: untimed steps first.
    #[arg(long, default_value_t = 5, requires = "train")]
    pub warmup: u64,
    /// --train: timed steps per stage.
    #[arg(long, default_value_t = 20, requires = "train")]
    pub steps: u64,
    /// --train: time stage 1 only.
    #[arg(long, requires = "train")]
    pub stage1_only: bool,
    /// --train: the nuScenes-format dataset to train on; default: a synthetic one (2 scenes x
    /// 12 keyframes, the demo's camera size; 1600x900 for the official presets) written to a
    /// temporary folder and removed afterwards.
    #[arg(long, requires = "train")]
    pub data: Option<PathBuf>,
}

/// `bench --train`: the training benchmark ([`occ_train::bench_train`]).
fn bench_train(args: &BenchArgs) -> anyhow::Result<()> {
    use occ_train::demo::{DemoRunKind, demo_config};
    if args.steps == 0 {
        bail!("--steps must be at least 1");
    }
    let preset = if args.preset == DEFAULT_PRESET {
        occ_train::demo::DEMO_PRESET.to_string()
    } else {
        args.preset.clone()
    };
    let Some(model) = ForecastOccConfig::preset(&preset) else {
        bail!(
            "unknown preset {preset:?} (known: {})",
            occ_model::PRESET_NAMES.join(", ")
        );
    };
    let with_preset = |kind| {
        let mut c = demo_config(kind, 0, 0);
        c.preset = preset.clone();
        c.device = args.device;
        // the demo's auxiliary image loss needs its head; other presets train without it
        if !model.image_semantic_head {
            c.image_semantic_weight = 0.0;
        }
        c
    };
    let stage1 = with_preset(DemoRunKind::Stage1);
    let stage2 = with_preset(DemoRunKind::ForecastOcc);
    let work = std::env::temp_dir().join(format!("forecastocc-bench-train-{}", std::process::id()));
    let result = (|| {
        let data = match &args.data {
            Some(d) => d.clone(),
            None => {
                let d = work.join("data");
                eprintln!("bench: writing a synthetic dataset to {}", d.display());
                crate::commands::write_synth(&crate::commands::SynthArgs {
                    format: crate::commands::SynthFormat::Nuscenes,
                    scenes: 2,
                    out: d.clone(),
                    seed: 0,
                    image_size: preset.starts_with("official").then_some((1600, 900)),
                    keyframes: Some(12),
                    val_scenes: None,
                    rig: crate::commands::SynthRig::Level,
                })?;
                d
            }
        };
        let opts = occ_train::bench_train::TrainBenchOptions {
            warmup: args.warmup,
            steps: args.steps,
        };
        occ_train::bench_train::bench_train(
            &stage1,
            (!args.stage1_only).then_some(&stage2),
            &data,
            &work,
            opts,
            |line| eprintln!("bench: {line}"),
        )
        .context("timing training steps")
    })();
    let _ = std::fs::remove_dir_all(&work);
    let report = result?;
    print!("{}", report.table_markdown());
    write_json(args.json.as_deref(), &serde_json::to_vec_pretty(&report)?)
}

/// Runs `forecastocc bench`, prints the table and writes the JSON.
pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
    if args.train {
        return bench_train(args);
    }
    let (cfg, name) = match &args.config {
        Some(path) => (
            ForecastOccConfig::from_toml_file(path)
                .with_context(|| format!("reading model file {}", path.display()))?,
            path.display().to_string(),
        ),
        None => match ForecastOccConfig::preset(&args.preset) {
            Some(cfg) => (cfg, args.preset.clone()),
            None => bail!(
                "unknown preset {:?} (known: {})",
                args.preset,
                occ_model::PRESET_NAMES.join(", ")
            ),
        },
    };
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let opts = BenchOptions {
        name,
        kernels: args.kernels.mode(),
        repeat: args.repeat,
        streaming: args.streaming,
        device: args.device,
        precision: args.precision,
    };
    let report = match &args.weights {
        None => run_bench(&cfg, &opts, |line| eprintln!("bench: {line}"))?,
        Some(path) => {
            // a training checkpoint carries its own architecture: take it unless one is named
            let named = args.config.is_some() || args.preset != DEFAULT_PRESET;
            let is_ckpt = occ_train::weights::sniff(path)
                .with_context(|| format!("reading {}", path.display()))?
                == occ_train::WeightsFormat::Checkpoint;
            let arch = (named || !is_ckpt).then_some(&cfg);
            let loaded = occ_train::weights::load_weights_cpu(path, arch, true)
                .with_context(|| format!("loading weights {}", path.display()))?;
            let opts = BenchOptions {
                name: format!("{} ({})", opts.name, path.display()),
                ..opts
            };
            occ_model::bench::run_bench_model(&loaded.model_config, loaded.model, &opts, |line| {
                eprintln!("bench: {line}")
            })?
        }
    };
    print!("{}", report.table_markdown());
    write_json(args.json.as_deref(), &serde_json::to_vec_pretty(&report)?)
}

/// Writes the JSON `bytes` to `path` (atomically), when one is given.
fn write_json(path: Option<&std::path::Path>, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(path) = path {
        occ_data::atomic::write_atomic(path, bytes)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
