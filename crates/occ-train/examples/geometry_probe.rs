//! Does what the model sees agree with what it is asked to predict? For each LiDAR depth pixel
//! of the current frame (official-spec.md §4.3), lift `(u, v, depth)` with the model's own
//! frustum maths (§5.5) into the key-ego frame, look up the Occ3D label of that voxel, and
//! collect the image colour of that pixel per label. A consistent chain (images, calibration,
//! LiDAR, labels) puts most points in occupied voxels and gives each class its own colour; a
//! control pairs every camera's labels with the next camera's image.
//!
//! `cargo run --release -p occ-train --example geometry_probe -- DATA PRESET_OR_TOML [WINDOWS]`

use std::path::Path;

use occ_data::nuscenes::Split;
use occ_model::ForecastOccConfig;
use occ_model::view::{Frustum, GeometryPrecision};
use occ_train::data::{SampleSource, SourceMode, WindowSource};
use occ_train::trainer::DataConfig;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (data, model) = match args.as_slice() {
        [d, m, ..] => (Path::new(d), m.as_str()),
        _ => return Err("usage: geometry_probe DATA PRESET_OR_TOML [WINDOWS]".into()),
    };
    let windows: usize = args.get(2).map_or(Ok(4), |s| s.parse())?;
    let cfg = if model.ends_with(".toml") {
        ForecastOccConfig::from_toml_file(Path::new(model))?
    } else {
        ForecastOccConfig::preset(model).ok_or("unknown preset")?
    };
    let vt = &cfg.img_view_transformer;
    let mode = SourceMode {
        with_depth: true,
        with_labels: true,
        ..SourceMode::INFERENCE
    };
    let source = WindowSource::open(&cfg, &DataConfig::default(), data, Split::Val, mode)?;
    let grid = vt.grid();
    let [h, w] = vt.image_size;
    let n_cams = cfg.num_cams;
    let [_, gy, gz] = grid.dims;
    // [aligned, control] x class -> (count, sum of the 3 channels, sum of squares)
    let mut stats = vec![vec![(0u64, [0f64; 3], [0f64; 3]); 18]; 2];
    let (mut total, mut inside, mut occupied) = (0u64, 0u64, 0u64);
    for i in 0..windows.min(source.len()) {
        let s = source.get(i, 0)?;
        let depth = &s.depth[0];
        let plane = h * w;
        for cam in 0..n_cams {
            let geom = &s.geometry.cams[0][cam];
            for v in 0..h {
                for u in 0..w {
                    let d = depth[cam * plane + v * w + u];
                    if d <= 0.0 {
                        continue;
                    }
                    total += 1;
                    let f = Frustum {
                        us: vec![u as f64],
                        vs: vec![v as f64],
                        depths: vec![f64::from(d)],
                        precision: GeometryPrecision::F64,
                    };
                    let p = f.lift(geom, &s.geometry.bda)[0];
                    let Some([x, y, z]) = grid.index_floor(p) else {
                        continue;
                    };
                    inside += 1;
                    let label = s.labels[0][(x * gy + y) * gz + z] as usize;
                    if label != 17 {
                        occupied += 1;
                    }
                    for (k, img_cam) in [cam, (cam + 1) % n_cams].into_iter().enumerate() {
                        let base = img_cam * 3 * plane; // frame 0 = first n_cams images
                        let e = &mut stats[k][label];
                        e.0 += 1;
                        for c in 0..3 {
                            let val = f64::from(s.images[base + c * plane + v * w + u]);
                            e.1[c] += val;
                            e.2[c] += val * val;
                        }
                    }
                }
            }
        }
    }
    println!(
        "{total} LiDAR depth pixels: {:.1} % lift into the grid, {:.1} % of those into an occupied voxel",
        100.0 * inside as f64 / total.max(1) as f64,
        100.0 * occupied as f64 / inside.max(1) as f64
    );
    for (k, name) in [
        "aligned (own camera's image)",
        "control (next camera's image)",
    ]
    .iter()
    .enumerate()
    {
        println!("{name}: mean / sd of the normalised channels per label of the lifted voxel");
        let mut between = 0.0;
        let mut within = 0.0;
        let mut grand = [0f64; 3];
        let mut n_all = 0u64;
        for e in &stats[k] {
            n_all += e.0;
            for (g, s) in grand.iter_mut().zip(e.1) {
                *g += s;
            }
        }
        let grand = grand.map(|g| g / n_all.max(1) as f64);
        for (label, e) in stats[k].iter().enumerate() {
            if e.0 < 20 {
                continue;
            }
            let n = e.0 as f64;
            let mean = e.1.map(|s| s / n);
            let sd: Vec<f64> = (0..3)
                .map(|c| (e.2[c] / n - mean[c] * mean[c]).max(0.0).sqrt())
                .collect();
            for c in 0..3 {
                between += n * (mean[c] - grand[c]).powi(2);
                within += n * sd[c] * sd[c];
            }
            println!(
                "  {:<20} n={:7}  mean [{:6.2} {:6.2} {:6.2}]  sd [{:5.2} {:5.2} {:5.2}]",
                occ_core::classes::OCC3D_CLASS_NAMES[label],
                e.0,
                mean[0],
                mean[1],
                mean[2],
                sd[0],
                sd[1],
                sd[2]
            );
        }
        println!(
            "  colour variance explained by the label: {:.1} %",
            100.0 * between / (between + within).max(1e-12)
        );
    }
    Ok(())
}
