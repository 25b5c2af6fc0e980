//! `forecastocc import`: a thin driver over `occ_model::import::pth::import_to_bpk` (key
//! layout: official-spec.md §12; remap tables: `occ_model::import::*`).

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use clap::{Args, ValueEnum};
use occ_model::ForecastOccConfig;
use occ_model::import::pth::{CheckpointKind, import_to_bpk};

/// What the checkpoint holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum KindArg {
    /// The official detector (`forecastocc.pth`: mmcv `{'meta','state_dict','optimizer'}`, an
    /// EMA file or a bare state dict).
    Official,
    /// The official detector from an EMA hook file (`{'epoch','state_dict','updates'}`).
    OfficialEma,
    /// timm `tf_efficientnet_b3` ImageNet weights, mapped onto `img_backbone` only (the
    /// classifier is dropped); writes the backbone alone.
    TimmEffnetB3,
}

impl From<KindArg> for CheckpointKind {
    fn from(k: KindArg) -> Self {
        match k {
            KindArg::Official => CheckpointKind::Official,
            KindArg::OfficialEma => CheckpointKind::OfficialEma,
            KindArg::TimmEffnetB3 => CheckpointKind::TimmEffnetB3,
        }
    }
}

/// Arguments of `forecastocc import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// PyTorch checkpoint (`torch.save` file).
    #[arg(long = "from")]
    pub from: PathBuf,
    /// Output burnpack record (written atomically; replaced if present).
    #[arg(long)]
    pub out: PathBuf,
    /// What the checkpoint holds.
    #[arg(long, value_enum, default_value_t = KindArg::Official)]
    pub kind: KindArg,
    /// Model preset the weights are for.
    #[arg(long, default_value = "official_nuscenes", conflicts_with = "config")]
    pub preset: String,
    /// TOML model file instead of a preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Runs `forecastocc import` and prints the summary.
pub fn import(args: &ImportArgs) -> anyhow::Result<()> {
    let cfg = match &args.config {
        Some(path) => ForecastOccConfig::from_toml_file(path)
            .with_context(|| format!("reading model file {}", path.display()))?,
        None => match ForecastOccConfig::preset(&args.preset) {
            Some(cfg) => cfg,
            None => bail!(
                "unknown preset {:?} (known: {})",
                args.preset,
                occ_model::PRESET_NAMES.join(", ")
            ),
        },
    };
    let summary = import_to_bpk(&args.from, &args.out, args.kind.into(), &cfg)
        .with_context(|| format!("importing {}", args.from.display()))?;
    print!("{summary}");
    println!("wrote {} (burnpack)", args.out.display());
    Ok(())
}
