//! `predict` end to end on a small written synthetic nuScenes + Occ3D set: a 2-step stage-1 run
//! on the real data source (resize to the tiny preset's 64x128, depth targets), then one
//! prediction file per val window in the `eval` layout, for the forecasts and copy-current.

use std::path::Path;

use indicatif::ProgressBar;
use occ_core::classes::OCC3D_FREE;
use occ_data::npz::NpzReader;
use occ_data::nuscenes::{NuScenes, Split};
use occ_synth::{NuScenesSynthConfig, write_nuscenes};
use occ_train::trainer::NoProgress;
use occ_train::{PredictMethod, PredictOptions, Stage, TrainConfig, predict, predict_with, train};

fn read_semantics(path: &Path) -> (Vec<usize>, Vec<u8>) {
    let mut npz = NpzReader::open(path).expect("open npz");
    let array = npz.read("semantics").expect("semantics");
    let shape = array.shape().to_vec();
    (shape, array.into_u8().expect("uint8"))
}

#[test]
fn predict_writes_one_occ3d_file_per_val_window() {
    let data = tempfile::tempdir().expect("tempdir");
    let synth = NuScenesSynthConfig {
        seed: 1,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    };
    write_nuscenes(&synth, data.path(), &ProgressBar::hidden()).expect("synth");
    let nusc = NuScenes::load(data.path(), "v1.0-mini").expect("load");
    let val = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    // one train and one val scene, 8 - 6 = 2 windows each
    assert_eq!(val.len(), 2);

    let run = tempfile::tempdir().expect("tempdir");
    let cfg = TrainConfig {
        preset: "tiny".into(),
        stage: Stage::Current,
        max_steps: Some(2),
        lr: 1e-3,
        warmup_iters: 0,
        workers: 1,
        checkpoint_every: 0,
        data: occ_train::trainer::DataConfig {
            cams: Some(vec![1, 4]),
            ..Default::default()
        },
        ..TrainConfig::default()
    };
    let s = train(&cfg, data.path(), run.path(), &NoProgress).expect("train on real data");
    assert_eq!(s.steps, 2);
    assert!(s.first_loss.is_some_and(f32::is_finite));
    let ckpt = s.checkpoint.expect("checkpoint");

    let out = tempfile::tempdir().expect("tempdir");
    let summary = predict(
        &ckpt,
        data.path(),
        Split::Val,
        out.path(),
        &ProgressBar::hidden(),
    )
    .expect("predict");
    assert_eq!(summary.files, 2);
    assert!(summary.used_ema);
    assert!(summary.forward_fps > 0.0 && summary.end_to_end_fps > 0.0);
    assert_eq!(
        summary.weights_sha256,
        occ_train::weights::sha256_file(&summary.checkpoint).expect("hash")
    );
    assert_eq!(summary.weights_sha256.len(), 64);
    let mut names: Vec<String> = std::fs::read_dir(out.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let mut expected: Vec<String> = val.iter().map(|w| format!("{}.npz", w.current)).collect();
    expected.sort();
    assert_eq!(names, expected, "one file per val window, nothing else");
    for name in &names {
        let (shape, classes) = read_semantics(&out.path().join(name));
        assert_eq!(shape, vec![3, 200, 200, 16]);
        assert!(classes.iter().all(|&c| c <= OCC3D_FREE));
        // outside the tiny grid's 16 m x 16 m x 4 m block everything is free
        assert_eq!(classes[(10 * 200 + 10) * 16], OCC3D_FREE);
    }

    assert_eq!(summary.frames_encoded, 4 * val.len());

    // streaming: the same forecasts, each frame shared by the two windows encoded once (the
    // first val window repeats its scene's first keyframe for the missing past frames)
    let st = tempfile::tempdir().expect("tempdir");
    let stream = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        st.path(),
        &PredictOptions {
            streaming: true,
            ..PredictOptions::default()
        },
        &ProgressBar::hidden(),
    )
    .expect("streaming predict");
    let mut distinct: Vec<&str> = val.iter().flat_map(|w| w.frames()[..4].to_vec()).collect();
    distinct.sort_unstable();
    distinct.dedup();
    assert_eq!(stream.frames_encoded, distinct.len());
    assert!(stream.frames_encoded < summary.frames_encoded);
    for name in &names {
        let (_, a) = read_semantics(&out.path().join(name));
        let (_, b) = read_semantics(&st.path().join(name));
        // inference is deterministic and the image encoder batch-independent: identical files
        assert_eq!(a, b, "{name}: streamed forecasts differ");
    }

    // burn's stock ops instead of the CPU engine: recorded, and the same arg-max up to rounding
    assert_eq!(summary.kernels, "fast");
    let so = tempfile::tempdir().expect("tempdir");
    let stock = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        so.path(),
        &PredictOptions {
            kernels: occ_model::KernelMode::Stock,
            ..PredictOptions::default()
        },
        &ProgressBar::hidden(),
    )
    .expect("stock predict");
    assert_eq!(stock.kernels, "stock");
    let (mut same, mut total) = (0usize, 0usize);
    for name in &names {
        let (_, a) = read_semantics(&out.path().join(name));
        let (_, b) = read_semantics(&so.path().join(name));
        total += a.len();
        same += a.iter().zip(&b).filter(|(x, y)| x == y).count();
    }
    assert!(
        same as f64 >= 0.999 * total as f64,
        "{same} of {total} voxels agree"
    );

    // copy-current: same layout, one sample only, three identical horizons
    let cc = tempfile::tempdir().expect("tempdir");
    let opts = PredictOptions {
        method: PredictMethod::CopyCurrent,
        sample: Some(val[0].current.clone()),
        workers: 0,
        pngs: 4,
        ..PredictOptions::default()
    };
    let summary = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        cc.path(),
        &opts,
        &ProgressBar::hidden(),
    )
    .expect("copy-current");
    assert_eq!(summary.files, 1);
    // one picture (the one window), a PNG wide enough for three 400 px maps
    let png = cc
        .path()
        .join("png")
        .join(format!("{}.png", val[0].current));
    assert_eq!(summary.pngs, vec![png.clone()]);
    let picture = image::open(&png).expect("decodes as an image");
    assert!(picture.width() >= 1200, "{}", picture.width());
    let (shape, classes) = read_semantics(&cc.path().join(format!("{}.npz", val[0].current)));
    assert_eq!(shape, vec![3, 200, 200, 16]);
    let n = 200 * 200 * 16;
    assert_eq!(classes[..n], classes[n..2 * n]);
    assert_eq!(classes[..n], classes[2 * n..]);
    // an unknown sample is an error naming it
    let err = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        cc.path(),
        &PredictOptions {
            sample: Some("nope".into()),
            ..PredictOptions::default()
        },
        &ProgressBar::hidden(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("nope"), "{err}");

    // a run that fails midway (the second val window's camera images are gone) leaves nothing
    // behind: no output folder, no temporary sibling, and an existing folder untouched
    for (channel, sd) in nusc.sample_keyframes(&val[1].current).expect("keyframes") {
        if channel.starts_with("CAM_") {
            std::fs::remove_file(nusc.file_path(&sd.token).expect("path")).expect("remove");
        }
    }
    let fail_opts = PredictOptions {
        workers: 0,
        ..PredictOptions::default()
    };
    let fresh = run.path().join("failed-predictions");
    let err = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        &fresh,
        &fail_opts,
        &ProgressBar::hidden(),
    )
    .expect_err("a missing image fails");
    assert!(!fresh.exists(), "partial output left behind after: {err}");
    let leftovers: Vec<String> = std::fs::read_dir(run.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    let before: Vec<_> = std::fs::read_dir(cc.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        cc.path(),
        &fail_opts,
        &ProgressBar::hidden(),
    )
    .expect_err("a missing image fails");
    let after: Vec<_> = std::fs::read_dir(cc.path())
        .expect("dir")
        .map(|e| e.expect("entry").file_name())
        .collect();
    assert_eq!(before, after, "an existing output folder gained files");
    assert!(!cc.path().join(format!("{}.npz", val[1].current)).exists());
}
