//! Writes the model inputs that `forecastocc predict` builds for each window of a split, from
//! the image files (official-spec.md §8.3: resize, bottom crop, mmcv normalisation with the BGR
//! quirk; geometry of §1.4-1.5 in f64), as `OUT/<sample_token>.npz` in the layout of
//! `examples/fullsize_check.rs` (`images` f32 `[1, F, N, 3, H, W]`, `intrins`, `post_rot`
//! `[F, N, 3, 3]`, `post_tran` `[F, N, 3]`, `sensor2keyego`, `curr2adj` `[F, N, 4, 4]`,
//! `bda` `[3, 3]`, f64), so that `tools/parity/fullsize_predict_check.py` can run the PyTorch
//! reference on exactly what the Rust model saw. Not a test.
//!
//! `cargo run --release -p occ-train --example window_inputs_npz -- DATA OUT [H W] [split]`
//! (default 256 704 val: the official preset's input).

use std::path::Path;

use occ_data::camera_input::{AugMode, FrameSelection, load_window_inputs};
use occ_data::npz::{NpyArray, NpzCompression, write_npz};
use occ_data::nuscenes::{CAMS_FORECASTOCC, NuScenes, Split, Version};
use occ_data::window::build_windows;
use occ_train::data::{camera_config, sample_from_inputs};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [data, out, rest @ ..] = args.as_slice() else {
        return Err("usage: window_inputs_npz DATA OUT [H W] [train|val|test]".into());
    };
    let (h, w) = match rest {
        [h, w, ..] => (h.parse::<usize>()?, w.parse::<usize>()?),
        _ => (256, 704),
    };
    let split = match rest.get(2).map(String::as_str) {
        None | Some("val") => Split::Val,
        Some("train") => Split::Train,
        Some("test") => Split::Test,
        Some(other) => return Err(format!("unknown split {other}").into()),
    };
    let root = Path::new(data);
    let version = Version::find(root).ok_or("no v1.0-* folder")?;
    let nusc = NuScenes::load(root, version.as_str())?;
    let windows = build_windows(&nusc, split)?;
    std::fs::create_dir_all(out)?;
    const FRAMES: usize = 4;
    let cams: Vec<usize> = (0..6).collect();
    for window in &windows {
        let src_w = nusc.keyframe(&window.current, CAMS_FORECASTOCC[0])?.width;
        let camera = camera_config([h, w], src_w);
        let inputs =
            load_window_inputs(&nusc, window, FrameSelection::Test, AugMode::Test, &camera)?;
        let sample = sample_from_inputs(&inputs, &cams, FRAMES);
        let g = &sample.geometry;
        let n = cams.len();
        let per_cam = |f: &dyn Fn(&occ_model::view::CameraGeometry) -> Vec<f64>| -> Vec<f64> {
            g.cams.iter().flatten().flat_map(f).collect()
        };
        let flat3 = |m: &[[f64; 3]; 3]| m.iter().flatten().copied().collect::<Vec<f64>>();
        let flat4 = |m: &[[f64; 4]; 4]| m.iter().flatten().copied().collect::<Vec<f64>>();
        let arrays = [
            (
                "images",
                NpyArray::from_f32(vec![1, FRAMES, n, 3, h, w], &sample.images),
            ),
            (
                "intrins",
                NpyArray::from_f64(vec![FRAMES, n, 3, 3], &per_cam(&|c| flat3(&c.intrins))),
            ),
            (
                "post_rot",
                NpyArray::from_f64(vec![FRAMES, n, 3, 3], &per_cam(&|c| flat3(&c.post_rot))),
            ),
            (
                "post_tran",
                NpyArray::from_f64(vec![FRAMES, n, 3], &per_cam(&|c| c.post_tran.to_vec())),
            ),
            (
                "sensor2keyego",
                NpyArray::from_f64(
                    vec![FRAMES, n, 4, 4],
                    &per_cam(&|c| flat4(&c.sensor2keyego)),
                ),
            ),
            (
                "curr2adj",
                NpyArray::from_f64(
                    vec![FRAMES, n, 4, 4],
                    &g.curr2adj
                        .iter()
                        .flatten()
                        .flat_map(flat4)
                        .collect::<Vec<_>>(),
                ),
            ),
            ("bda", NpyArray::from_f64(vec![3, 3], &flat3(&g.bda))),
        ];
        let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
        let path = Path::new(out).join(format!("{}.npz", window.current));
        write_npz(&path, &refs, NpzCompression::Stored)?;
        println!("{}", path.display());
    }
    Ok(())
}
