//! `forecastocc demo`: the embedded default end to end on the synthetic world.
//!
//! Today the demo covers the data half of the pipeline: it writes a synthetic nuScenes +
//! Occ3D set and a small SemanticKITTI set in the real formats, checks them with the same
//! inspector users run on real data, and writes a report folder (pictures of samples: camera
//! images beside top-down occupancy, the dataset summaries, an `index.html`). Training and
//! evaluation of ForecastOcc and the baselines join it as they land.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context as _;
use clap::Args;
use occ_eval::report::{Block, Report};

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
}

/// Samples shown per nuScenes split in the report.
const FIGURES_PER_SPLIT: usize = 2;

/// Runs the demo and returns the path of `index.html`.
pub fn demo(args: &DemoArgs) -> anyhow::Result<PathBuf> {
    let start = Instant::now();
    let data = args.out.join("data");
    let report_dir = args.out.join("report");
    let nuscenes_root = data.join("nuscenes");
    let kitti_root = data.join("semantickitti");
    let mut report = Report::new("forecastocc demo: the synthetic world");
    report.push(Block::Text(format!(
        "Synthetic nuScenes v1.0 + Occ3D-nuScenes ({} scenes x {} keyframes) and SemanticKITTI \
         datasets written by `forecastocc synth` (seed {}), checked by `forecastocc inspect`, and \
         sample pictures from `forecastocc render-gt`. Data: {}",
        args.scenes,
        args.keyframes,
        args.seed,
        data.display()
    )));

    for (format, root, scenes, keyframes) in [
        (SynthFormat::Nuscenes, &nuscenes_root, args.scenes, args.keyframes),
        (SynthFormat::Kitti, &kitti_root, 2, 8),
    ] {
        if args.fresh || !root.is_dir() {
            if root.is_dir() {
                std::fs::remove_dir_all(root)
                    .with_context(|| format!("removing {}", root.display()))?;
            }
            let summary = write_synth(&SynthArgs {
                format,
                scenes,
                out: root.clone(),
                seed: args.seed,
                image_size: None,
                keyframes: Some(keyframes),
            })?;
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
    report.push(Block::Heading("nuScenes + Occ3D-nuScenes".into()));
    report.push(Block::Pre(summary.to_string()));
    let nusc = crate::open_nuscenes(&nuscenes_root)?
        .with_context(|| format!("no v1.0-* tables under {}", nuscenes_root.display()))?;
    for split in [occ_data::nuscenes::Split::Train, occ_data::nuscenes::Split::Val] {
        let windows = occ_data::window::build_windows(&nusc, split)?;
        let step = (windows.len() / FIGURES_PER_SPLIT).max(1);
        for window in windows.iter().step_by(step).take(FIGURES_PER_SPLIT) {
            let figure = occ_eval::figures::nuscenes_sample_figure(&nusc, &window.current)?;
            let name = format!("nuscenes_{}_{}.png", split.as_str(), &window.current[..8]);
            occ_eval::figures::save_png(&figure, &report_dir.join(&name))?;
            report.push(Block::Image {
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
    report.push(Block::Heading("SemanticKITTI".into()));
    report.push(Block::Pre(summary.to_string()));
    let layout = occ_data::kitti::KittiLayout::discover(&kitti_root)?;
    let figure = occ_eval::figures::kitti_frame_figure(&layout, 8, 10)?;
    occ_eval::figures::save_png(&figure, &report_dir.join("kitti_08_000010.png"))?;
    report.push(Block::Image {
        path: "kitti_08_000010.png".into(),
        caption: "sequence 08, frame 10: image_2 and the SSC labels (invalid voxels hidden)".into(),
    });

    report.push(Block::Text(format!("Made in {:.1} s.", start.elapsed().as_secs_f64())));
    report.write(&report_dir).with_context(|| format!("writing {}", report_dir.display()))?;
    Ok(report_dir.join("index.html"))
}
