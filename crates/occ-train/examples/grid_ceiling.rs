//! The best score a model on a coarser grid can reach: every Occ3D `labels.npz` under `gts/` is
//! resampled onto a model grid the way training sees it ([`resample_labels`], official-spec.md
//! §9 targets), mapped back the way `predict` writes it ([`model_to_occ3d`]) and scored against
//! itself in the ForecastOcc convention (data-formats.md §2.6). A perfect model of that grid
//! scores exactly this.
//!
//! `cargo run --release -p occ-train --example grid_ceiling -- GTS_DIR VOXEL_M [LOWER_X LOWER_Y LOWER_Z DX DY DZ]`
//! (default: the grid that covers the Occ3D volume, `[-40, -40, -1]` with dims rounded up).

use std::path::Path;

use occ_core::grid::VoxelGridSpec;
use occ_eval::metrics::{Confusion, add_forecastocc, forecastocc_scores};
use occ_train::data::resample_labels;
use occ_train::predict::model_to_occ3d;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [gts, size, rest @ ..] = args.as_slice() else {
        return Err("usage: grid_ceiling GTS_DIR VOXEL_M [LX LY LZ DX DY DZ]".into());
    };
    let voxel: f64 = size.parse()?;
    let grid = if let [lx, ly, lz, dx, dy, dz] = rest {
        VoxelGridSpec {
            lower_m: [lx.parse()?, ly.parse()?, lz.parse()?],
            voxel_size_m: voxel,
            dims: [dx.parse()?, dy.parse()?, dz.parse()?],
        }
    } else {
        let span = [80.0f64, 80.0, 6.4];
        VoxelGridSpec {
            lower_m: [-40.0, -40.0, -1.0],
            voxel_size_m: voxel,
            dims: span.map(|s| (s / voxel - 1e-9).ceil() as usize),
        }
    };
    let mut conf = Confusion::new(18);
    let mut n = 0;
    for scene in std::fs::read_dir(gts)? {
        for sample in std::fs::read_dir(scene?.path())? {
            let path = sample?.path().join("labels.npz");
            if !Path::new(&path).exists() {
                continue;
            }
            let gt = occ_data::occ3d::read_semantics(&path)?;
            let back = model_to_occ3d(&resample_labels(&gt, &grid), &grid);
            add_forecastocc(&mut conf, &gt, &back)?;
            n += 1;
        }
    }
    let s = forecastocc_scores(&conf);
    let names = occ_core::classes::OCC3D_CLASS_NAMES;
    let classes: Vec<String> = s
        .class_iou
        .iter()
        .enumerate()
        .filter(|(_, v)| **v > 0.0)
        .map(|(c, v)| format!("{}={v:.1}", names[c]))
        .collect();
    println!(
        "{:?} voxels of {voxel} m from {:?}: {n} samples, ceiling mIoU {:.2} IoU {:.2} | {}",
        grid.dims,
        grid.lower_m,
        s.miou,
        s.iou,
        classes.join(" ")
    );
    Ok(())
}
