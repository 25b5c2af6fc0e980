//! Rust half of `tools/parity/fullsize_check.py`: loads a burnpack written by
//! `forecastocc import`, runs one inference forward on the inputs the script wrote, and saves the
//! +1/+2/+3 s logits for the script to compare with the PyTorch reference.
//!
//! Run: `cargo run --release -p occ-model --example fullsize_check -- MODEL.bpk INPUTS.npz
//! LOGITS.npy [preset]` (preset default `official_nuscenes`; `official_compat` for the §1.7
//! quirk). INPUTS.npz: `images` f32 `[1, F, N, 3, H, W]` (frames t, t-1, ...), `intrins`,
//! `post_rot` `[F, N, 3, 3]`, `post_tran` `[F, N, 3]`, `sensor2keyego`, `curr2adj`
//! `[F, N, 4, 4]`, `bda` `[3, 3]` (f64). LOGITS.npy: f32 `[3, X, Y, Z, classes]`.
//! Spec: official-spec.md §1.9 (shapes). Not a test.

use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use occ_data::npz::{Dtype, NpyArray, read_npz, write_npy};
use occ_model::bench::peak_rss_bytes;
use occ_model::import::pth::load_bpk;
use occ_model::{ForecastOccConfig, ForecastOccInput, ForwardMode, SampleGeometry};

fn f64s(a: &NpyArray) -> Vec<f64> {
    match a.dtype() {
        Dtype::F64 => a.to_f64_vec().expect("f64"),
        Dtype::F32 => a
            .to_f32_vec()
            .expect("f32")
            .into_iter()
            .map(f64::from)
            .collect(),
        other => panic!("geometry dtype {other:?}"),
    }
}

fn mats<const R: usize>(a: &NpyArray) -> Vec<[[f64; R]; R]> {
    f64s(a)
        .chunks_exact(R * R)
        .map(|c| std::array::from_fn(|r| std::array::from_fn(|k| c[r * R + k])))
        .collect()
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let [_, model_path, inputs_path, out_path, rest @ ..] = args.as_slice() else {
        eprintln!("usage: fullsize_check MODEL.bpk INPUTS.npz LOGITS.npy [preset]");
        std::process::exit(2);
    };
    let preset = rest.first().map_or("official_nuscenes", |s| s.as_str());
    let cfg =
        ForecastOccConfig::preset(preset).unwrap_or_else(|| panic!("unknown preset {preset}"));
    let d = Device::flex();
    let t = Instant::now();
    let model = load_bpk(cfg.init(&d), Path::new(model_path)).unwrap_or_else(|e| panic!("{e}"));
    println!("loaded {model_path} in {:.1} s", t.elapsed().as_secs_f64());

    let arrays: std::collections::BTreeMap<String, NpyArray> = read_npz(inputs_path)
        .unwrap_or_else(|e| panic!("{e}"))
        .into_iter()
        .collect();
    let get = |k: &str| {
        arrays
            .get(k)
            .unwrap_or_else(|| panic!("{inputs_path}: no array {k:?}"))
    };
    let images = get("images");
    let shape = images.shape().to_vec();
    assert_eq!(shape.len(), 6, "images [1, F, N, 3, H, W]");
    let (f, n) = (shape[1], shape[2]);
    let post_tran: Vec<[f64; 3]> = f64s(get("post_tran"))
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect();
    let geometry = SampleGeometry::from_frame_major(
        n,
        &mats::<3>(get("intrins")),
        &mats::<3>(get("post_rot")),
        &post_tran,
        &mats::<4>(get("sensor2keyego")),
        &mats::<4>(get("curr2adj")),
        mats::<3>(get("bda"))[0],
    );
    assert_eq!(geometry.cams.len(), f, "geometry frames match the images");
    let input = ForecastOccInput {
        images: Tensor::from_data(
            TensorData::new(images.to_f32_vec().expect("f32 images"), shape),
            &d,
        ),
        future_images: None,
        geometry: vec![geometry],
    };
    let t = Instant::now();
    let (out, times) = model.forward_timed(&input, ForwardMode::Inference);
    let logits = out.future_logits;
    let dims = logits.dims();
    let values: Vec<f32> = logits.into_data().try_into_vec().expect("f32 logits");
    println!(
        "preset {preset}: forward {:.1} s, logits {dims:?}",
        t.elapsed().as_secs_f64()
    );
    println!("{times:?}");
    write_npy(out_path, &NpyArray::from_f32(dims.to_vec(), &values))
        .unwrap_or_else(|e| panic!("{e}"));
    println!(
        "wrote {out_path}; peak RSS (VmHWM) {:?} KiB",
        peak_rss_bytes().map(|b| b / 1024)
    );
}
