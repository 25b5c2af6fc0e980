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
}

/// Runs `forecastocc bench`, prints the table and writes the JSON.
pub fn bench(args: &BenchArgs) -> anyhow::Result<()> {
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
    if let Some(path) = &args.json {
        let json = serde_json::to_vec_pretty(&report)?;
        occ_data::atomic::write_atomic(path, &json)
            .with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
