//! Frustum coverage and class balance of a model preset on a nuScenes + Occ3D set: how many
//! lifted frustum points (official-spec.md §5.5) fall into the grid, how many voxels receive
//! none, and how the labels of the current frame split over classes.
//!
//! `cargo run --release -p occ-train --example coverage_probe -- DATA PRESET_OR_TOML [WINDOWS]`

use std::path::Path;

use occ_data::nuscenes::Split;
use occ_model::ForecastOccConfig;
use occ_train::data::{SampleSource, SourceMode, WindowSource};
use occ_train::trainer::DataConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (data, model) = match args.as_slice() {
        [d, m, ..] => (Path::new(d), m.as_str()),
        _ => return Err("usage: coverage_probe DATA PRESET_OR_TOML [WINDOWS]".into()),
    };
    let windows: usize = args.get(2).map_or(Ok(8), |s| s.parse())?;
    let cfg = if model.ends_with(".toml") {
        ForecastOccConfig::from_toml_file(Path::new(model))?
    } else {
        ForecastOccConfig::preset(model).ok_or("unknown preset")?
    };
    let vt = &cfg.img_view_transformer;
    let source = WindowSource::open(
        &cfg,
        &DataConfig::default(),
        data,
        Split::Val,
        SourceMode {
            with_labels: true,
            ..SourceMode::INFERENCE
        },
    )?;
    let view = vt.init(&burn::prelude::Device::flex());
    let grid = vt.grid();
    let nvox = grid.num_voxels();
    let frustum = view.frustum();
    println!(
        "{}: feature map {:?} per camera, {} depth bins, {} cameras -> {} frustum points; grid {:?} = {} voxels",
        model,
        vt.feature_size(),
        frustum.dims()[0],
        cfg.num_cams,
        frustum.num_points() * cfg.num_cams,
        grid.dims,
        nvox
    );
    let n = windows.min(source.len());
    let (mut kept, mut empty, mut occ_empty, mut occ_total) = (0usize, 0usize, 0usize, 0usize);
    let mut class_counts = [0u64; 18];
    for i in 0..n {
        let s = source.get(i, 0)?;
        let rig: &[_] = &s.geometry.cams[0];
        let idx = view.pool_index(&[rig], &[s.geometry.bda]);
        kept += idx.num_points();
        let mut per_voxel = vec![0u32; nvox];
        for &r in &idx.ranks_bev {
            per_voxel[r as usize] += 1;
        }
        // labels are [x][y][z]; ranks are z*Y*X + y*X + x
        let [gx, gy, gz] = grid.dims;
        for x in 0..gx {
            for y in 0..gy {
                for z in 0..gz {
                    let c = s.labels[0][(x * gy + y) * gz + z] as usize;
                    class_counts[c] += 1;
                    let hits = per_voxel[(z * gy + y) * gx + x];
                    if hits == 0 {
                        empty += 1;
                    }
                    if c != 17 {
                        occ_total += 1;
                        if hits == 0 {
                            occ_empty += 1;
                        }
                    }
                }
            }
        }
    }
    let total_pts = n * frustum.num_points() * cfg.num_cams;
    println!(
        "{n} windows: {:.1} % of frustum points inside the grid ({:.0} per window, {:.2} per voxel); \
         {:.1} % of voxels get no point; {:.1} % of occupied voxels get no point",
        100.0 * kept as f64 / total_pts as f64,
        kept as f64 / n as f64,
        kept as f64 / (n * nvox) as f64,
        100.0 * empty as f64 / (n * nvox) as f64,
        100.0 * occ_empty as f64 / occ_total.max(1) as f64
    );
    let total: u64 = class_counts.iter().sum();
    for (c, &k) in class_counts.iter().enumerate() {
        if k > 0 {
            println!(
                "  class {c:2} {:<20} {:6.2} %",
                occ_core::classes::OCC3D_CLASS_NAMES[c],
                100.0 * k as f64 / total as f64
            );
        }
    }
    Ok(())
}
