//! Synthetic samples for the tiny preset.

use burn::prelude::*;
use occ_model::{ForecastOccConfig, synthetic_input};
use occ_train::data::{Sample, splitmix64};

/// A deterministic sample: smooth pseudo-random images, labels = a ground slab (class 11 at
/// z = 0) with one car (class 4) and free above, depth maps with a few LiDAR hits.
pub fn tiny_sample(cfg: &ForecastOccConfig, k: u64) -> Sample {
    let geom = synthetic_input(cfg, 1, false, &Device::flex())
        .geometry
        .remove(0);
    let [hi, wi] = cfg.img_view_transformer.image_size;
    let n = cfg.num_cams;
    let f = cfg.num_context();
    let nh = cfg.num_horizons();
    let mut state = splitmix64(k + 1);
    let mut noise = |len: usize| -> Vec<f32> {
        (0..len)
            .map(|_| {
                state = splitmix64(state);
                (state >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
            })
            .collect()
    };
    let images = noise(f * n * 3 * hi * wi);
    let future_images = Some(noise(nh * n * 3 * hi * wi));
    let [gx, gy, gz] = cfg.img_view_transformer.grid_dims;
    let labels = (0..=nh)
        .map(|h| {
            let mut l = vec![17u8; gx * gy * gz];
            for x in 0..gx {
                for y in 0..gy {
                    l[(x * gy + y) * gz] = 11;
                    if (x + h + k as usize) % gx == 3 && y == 5 {
                        l[(x * gy + y) * gz + 1] = 4;
                    }
                }
            }
            l
        })
        .collect();
    let depth = (0..=nh)
        .map(|h| {
            let mut d = vec![0f32; n * hi * wi];
            for (i, v) in d.iter_mut().enumerate().step_by(37) {
                *v = 1.0 + ((i + h) % 7) as f32;
            }
            d
        })
        .collect();
    Sample {
        images,
        future_images,
        geometry: geom,
        labels,
        depth,
        semantics: Vec::new(),
    }
}

/// The folder of a PyTorch fixture: crates/occ-model/tests/fixtures/<case>/ (written by
/// tools/parity/export_fixtures.py).
pub fn fixture_dir(case: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../occ-model/tests/fixtures")
        .join(case)
}

/// The `io.npz` arrays of a PyTorch fixture ([`fixture_dir`]), by name.
pub fn fixture_arrays(case: &str) -> std::collections::BTreeMap<String, occ_data::npz::NpyArray> {
    let path = fixture_dir(case).join("io.npz");
    occ_data::npz::read_npz(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_iter()
        .collect()
}

/// The values of a float32 or float64 fixture array, as f64.
pub fn floats(a: &occ_data::npz::NpyArray) -> Vec<f64> {
    a.to_f64_vec()
        .or_else(|| {
            a.to_f32_vec()
                .map(|v| v.into_iter().map(f64::from).collect())
        })
        .expect("a float array")
}

/// A tensor's values on the host, flattened, as f32 (whatever its dtype).
pub fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32")
}
