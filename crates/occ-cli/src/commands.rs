//! Argument structs and thin drivers of the longer subcommands.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};

/// Which on-disk format `synth` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SynthFormat {
    /// nuScenes v1.0 tables + samples/ + Occ3D-nuScenes gts/.
    Nuscenes,
    /// SemanticKITTI: sequences/SS/{image_2, voxels, calib.txt, poses.txt, times.txt}.
    Kitti,
}

/// The sensor rig `synth` writes (nuScenes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum SynthRig {
    /// A level ego and the nominal camera mounting (the demo's world).
    Level,
    /// As real cars have it: the ego pitches and rolls with its motion (up to 1.5°), each
    /// scene's cameras are mounted up to 1° and 1 cm off, and the images carry sensor noise.
    Realistic,
}

/// Arguments of `forecastocc synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Output format.
    #[arg(long, value_enum, default_value_t = SynthFormat::Nuscenes)]
    pub format: SynthFormat,
    /// Number of scenes (nuScenes) or sequences (KITTI). Up to 10 nuScenes scenes are written
    /// as v1.0-mini with the official mini scene names, more as v1.0-trainval. KITTI: the
    /// first N-1 official training sequences plus validation sequence 08 (at most 11).
    #[arg(long, default_value_t = 10)]
    pub scenes: usize,
    /// nuScenes: how many of the scenes are val scenes, written last (default: a fifth, at
    /// least one; 2 in v1.0-mini). `--val-scenes N --scenes N` writes a val-only set, such as
    /// a held-out benchmark under a seed that no training set uses.
    #[arg(long)]
    pub val_scenes: Option<usize>,
    /// nuScenes: the sensor rig.
    #[arg(long, value_enum, default_value_t = SynthRig::Level)]
    pub rig: SynthRig,
    /// Output folder (the dataset root).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed: same seed and options give byte-identical files.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Camera image size WxH. nuScenes default 400x225 (full size is 1600x900); KITTI default
    /// 621x188 (full size is 1241x376). Intrinsics are scaled to match.
    #[arg(long, value_parser = parse_size)]
    pub image_size: Option<(u32, u32)>,
    /// Keyframes per scene (2 Hz; nuScenes) or labelled frames per sequence (every 5th of 10 Hz;
    /// KITTI). At least 7 are needed for a +3 s forecasting window.
    #[arg(long)]
    pub keyframes: Option<usize>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, got {s:?}"))?;
    let w: u32 = w
        .trim()
        .parse()
        .map_err(|e| format!("bad width {w:?}: {e}"))?;
    let h: u32 = h
        .trim()
        .parse()
        .map_err(|e| format!("bad height {h:?}: {e}"))?;
    if w < 16 || h < 16 {
        return Err(format!("image size {w}x{h} is too small (at least 16x16)"));
    }
    Ok((w, h))
}

/// A progress bar in the project's style.
pub fn progress_bar(what: &str) -> ProgressBar {
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{what} {{msg:>12}} [{{bar:30}}] {{pos}}/{{len}} {{per_sec}} eta {{eta}}"
        ))
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar
}

/// Runs `synth`.
pub fn synth(args: &SynthArgs) -> anyhow::Result<()> {
    occ_data::places::output_dir(&args.out, "--out")?;
    let summary = write_synth(args)?;
    println!(
        "wrote {} ({} scenes, {} keyframes, {} files, {:.1} MB) to {} in {:.1} s",
        summary.version,
        summary.scenes.len(),
        summary.keyframes,
        summary.files,
        summary.bytes as f64 / 1e6,
        args.out.display(),
        summary.elapsed_secs
    );
    for (name, split) in &summary.scenes {
        println!("  {name}  {split}");
    }
    Ok(())
}

/// Writes the dataset `args` describes and returns the writer's summary.
pub fn write_synth(args: &SynthArgs) -> anyhow::Result<occ_synth::SynthSummary> {
    let bar = progress_bar("synth");
    let summary = match args.format {
        SynthFormat::Nuscenes => {
            let mut config = occ_synth::NuScenesSynthConfig {
                seed: args.seed,
                num_scenes: args.scenes,
                val_scenes: args.val_scenes,
                realistic_rig: args.rig == SynthRig::Realistic,
                ..Default::default()
            };
            if let Some(size) = args.image_size {
                config.image_size = size;
            }
            if let Some(k) = args.keyframes {
                config.keyframes_per_scene = k;
            }
            occ_synth::write_nuscenes(&config, &args.out, &bar)
        }
        SynthFormat::Kitti => {
            if args.val_scenes.is_some() {
                anyhow::bail!(
                    "--val-scenes is for --format nuscenes; a KITTI set's val sequence is always 08"
                );
            }
            if args.rig != SynthRig::Level {
                anyhow::bail!("--rig realistic is for --format nuscenes");
            }
            let mut config = occ_synth::KittiSynthConfig {
                seed: args.seed,
                num_sequences: args.scenes,
                ..Default::default()
            };
            if let Some(size) = args.image_size {
                config.image_size = size;
            }
            if let Some(k) = args.keyframes {
                config.labelled_frames = k;
            }
            occ_synth::write_kitti(&config, &args.out, &bar)
        }
    }
    .with_context(|| format!("writing a synthetic dataset to {}", args.out.display()))?;
    bar.finish_and_clear();
    Ok(summary)
}
