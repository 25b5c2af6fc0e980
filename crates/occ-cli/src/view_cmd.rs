//! `forecastocc view`: one self-contained 3D viewer page of a sample's forecasts
//! (occ-eval `viewer`).

use std::path::PathBuf;

use anyhow::{Context as _, bail};
use clap::Args;
use occ_eval::viewer::{ForecastSource, forecast_page};

/// Arguments of `forecastocc view`.
#[derive(Debug, Args)]
pub struct ViewArgs {
    /// Forecast files as `predict` writes them: `PRED/<sample_token>.npz` (Occ3D grid) or
    /// `PRED/<SS>/<FFFFFF>.npz` (SemanticKITTI grid). Several files (of one sample) become
    /// panels side by side, named by `--name` or else by their folder.
    #[arg(required = true, value_name = "PRED.npz")]
    pred: Vec<PathBuf>,
    /// Dataset root to take the ground truth from (nuScenes + Occ3D, or SemanticKITTI): it
    /// becomes the first panel (nuScenes: with a toggle for the voxels outside the camera mask;
    /// KITTI: invalid voxels are not drawn).
    #[arg(long, value_name = "D")]
    gt: Option<PathBuf>,
    /// The sample: current keyframe token (nuScenes) or `SS/FFFFFF` (SemanticKITTI). Default:
    /// from the first file's name, as `predict` names its files.
    #[arg(long, value_name = "T")]
    sample: Option<String>,
    /// Panel name per file, in order (default: the file's folder name).
    #[arg(long = "name", value_name = "NAME")]
    names: Vec<String>,
    /// The HTML file to write (one file: three.js and the grids are inside; it opens
    /// offline in any current browser).
    #[arg(long, default_value = "view.html")]
    out: PathBuf,
}

/// Runs `forecastocc view`.
///
/// # Errors
/// Unreadable forecasts or ground truth (named), or more names than files.
pub fn view(args: &ViewArgs) -> anyhow::Result<()> {
    occ_data::places::output_file(&args.out, "--out")?;
    if args.names.len() > args.pred.len() {
        bail!(
            "{} --name values for {} forecast files",
            args.names.len(),
            args.pred.len()
        );
    }
    let sources: Vec<ForecastSource> = args
        .pred
        .iter()
        .enumerate()
        .map(|(i, path)| ForecastSource {
            name: args
                .names
                .get(i)
                .cloned()
                .unwrap_or_else(|| folder_name(path)),
            path: path.clone(),
        })
        .collect();
    let page = forecast_page(&sources, args.gt.as_deref(), args.sample.as_deref())?;
    page.write(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    let size = std::fs::metadata(&args.out).map(|m| m.len()).unwrap_or(0);
    println!(
        "wrote {} ({} panels, {:.1} MB): open it in a browser; keys 1/2/3 change the horizon",
        args.out.display(),
        page.panels.len(),
        size as f64 / 1e6
    );
    Ok(())
}

/// The prediction folder's name (SemanticKITTI files sit one folder deeper, in `SS/`).
fn folder_name(path: &std::path::Path) -> String {
    let mut dir = path.parent();
    if let Some(d) = dir
        && d.file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| n.len() == 2 && n.bytes().all(|b| b.is_ascii_digit()))
    {
        dir = d.parent();
    }
    dir.and_then(|d| d.file_name())
        .and_then(|n| n.to_str())
        .unwrap_or("forecast")
        .to_owned()
}
