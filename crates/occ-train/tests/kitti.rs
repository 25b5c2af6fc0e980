//! SemanticKITTI end to end on a small written synthetic set (occ-synth, the real layout):
//! the sample geometry agrees with the synthetic rig and the ego motion, the ignored voxels
//! drop out of the CE, stage 1 and stage 2 train on `kitti_mono_tiny`, and `predict` writes
//! `DIR/<SS>/<FFFFFF>.npz` files that the SSC evaluation scores.

use std::path::Path;

use indicatif::ProgressBar;
use occ_core::classes::KITTI_IGNORE;
use occ_data::kitti::KittiSplit;
use occ_data::npz::NpzReader;
use occ_data::nuscenes::Split;
use occ_synth::{KittiRig, KittiSynthConfig, write_kitti};
use occ_train::data::{HostBatch, SampleSource, SourceMode};
use occ_train::kitti_data::KittiSource;
use occ_train::trainer::{NoProgress, collate};
use occ_train::{PredictOptions, Stage, TrainConfig, predict_with, train};

fn read_semantics(path: &Path) -> (Vec<usize>, Vec<u8>) {
    let mut npz = NpzReader::open(path).expect("open npz");
    let array = npz.read("semantics").expect("semantics");
    let shape = array.shape().to_vec();
    (shape, array.into_u8().expect("uint8"))
}

/// Sequences 00 (train) and 08 (val), frames 0..=35: samples at frames 0 and 5 each.
fn small_kitti_set() -> tempfile::TempDir {
    let data = tempfile::tempdir().expect("tempdir");
    let synth = KittiSynthConfig {
        seed: 4,
        num_sequences: 2,
        labelled_frames: 8,
        image_size: (248, 75),
        ..Default::default()
    };
    write_kitti(&synth, data.path(), &ProgressBar::hidden()).expect("synth");
    data
}

#[test]
fn kitti_geometry_training_predict_and_eval() {
    let data = small_kitti_set();
    let model_cfg = occ_model::ForecastOccConfig::preset("kitti_mono_tiny").expect("preset");

    // --- geometry of the val sample at frame 5: context [5, 0, 5, 5]
    let source = KittiSource::open(
        &model_cfg,
        data.path(),
        KittiSplit::Val,
        SourceMode::INFERENCE,
    )
    .expect("open");
    assert_eq!(source.len(), 2);
    assert_eq!(source.key(1), "08/000005");
    assert_eq!(
        source.context_keys(1),
        ["08/000005", "08/000000", "08/000005", "08/000005"]
    );
    let sample = source.get(1, 0).expect("sample");
    let g = &sample.geometry;
    // frame t: the camera in the key velodyne frame is the rig's image_2 (baseline included)
    let rig = KittiRig::sequence_00();
    let expected = (rig.cam0_from_velo().inverse() * rig.cam2_from_cam0().inverse()).matrix_rows();
    for (r, row) in expected.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            let got = g.cams[0][0].sensor2keyego[r][c];
            assert!((got - v).abs() < 1e-6, "[{r}][{c}] {got} vs {v}");
        }
    }
    // intrinsics: P2[0:3, 0:3] of calib.txt (the rig's K resized to the written 248 x 75);
    // post_rot: the test transform's resize to 128 px wide, the same for every frame
    let calib = occ_data::kitti::KittiCalib::read(source.layout.calib_path(8)).expect("calib.txt");
    let k = calib.intrinsics(2).expect("P2");
    let scale = 128.0 / 248.0;
    for cams in &g.cams {
        assert_eq!(cams[0].intrins, k);
        assert!(
            (cams[0].post_rot[0][0] - scale).abs() < 1e-6,
            "{:?}",
            cams[0].post_rot
        );
        assert!((cams[0].post_rot[1][1] - scale).abs() < 1e-6);
        assert_eq!(cams[0].post_rot, g.cams[0][0].post_rot);
    }
    assert!((k[0][0] - 718.856 * 248.0 / 1241.0).abs() < 1e-3, "{k:?}");
    // frame t-0.5 s: the car drives forward (velodyne +x), so that camera sits behind
    let x_now = g.cams[0][0].sensor2keyego[0][3];
    let x_before = g.cams[1][0].sensor2keyego[0][3];
    assert!(x_before < x_now - 0.5, "{x_before} vs {x_now}");
    // curr2adj of frame t: the current camera seen from the older one is ahead along its
    // optical axis (+z); frames 2 and 3 repeat t (no motion)
    assert!(g.curr2adj[0][0][2][3] > 0.5, "{:?}", g.curr2adj[0][0]);
    assert!(g.curr2adj[2][0][2][3].abs() < 1e-9);
    // the SSC labels are on the model grid with ignored voxels (outside the observed region)
    let grid = model_cfg.img_view_transformer.grid();
    assert_eq!(sample.labels.len(), 1);
    assert_eq!(sample.labels[0].len(), grid.num_voxels());
    let ignored = sample.labels[0]
        .iter()
        .filter(|&&c| c == KITTI_IGNORE)
        .count();
    assert!(
        sample.labels[0]
            .iter()
            .all(|&c| c < 20 || c == KITTI_IGNORE)
    );
    assert!(ignored > 0 && ignored < grid.num_voxels(), "{ignored}");
    // LiDAR depth targets from velodyne/ (the current frame; depth-bin range [2, 58) m)
    assert!(sample.depth.is_empty(), "inference reads no scans");
    let with_depth = KittiSource::open(
        &model_cfg,
        data.path(),
        KittiSplit::Val,
        SourceMode {
            with_depth: true,
            ..SourceMode::INFERENCE
        },
    )
    .expect("open");
    let depth = with_depth.get(1, 0).expect("sample").depth;
    let [h, w] = model_cfg.img_view_transformer.image_size;
    assert_eq!(depth.len(), 1);
    assert_eq!(depth[0].len(), h * w);
    let hits: Vec<f32> = depth[0].iter().copied().filter(|&d| d > 0.0).collect();
    assert!(
        hits.len() * 50 > h * w,
        "{} of {} pixels have depth",
        hits.len(),
        h * w
    );
    assert!(hits.iter().all(|&d| (2.0..58.0).contains(&d)), "range");
    // the lowest rows see the road a few metres ahead, the highest rows with returns see farther
    let row_mean = |r: usize| {
        let v: Vec<f32> = depth[0][r * w..(r + 1) * w]
            .iter()
            .copied()
            .filter(|&d| d > 0.0)
            .collect();
        (!v.is_empty()).then(|| v.iter().sum::<f32>() / v.len() as f32)
    };
    let rows: Vec<f32> = (0..h).filter_map(row_mean).collect();
    let (top, bottom) = (rows[0], rows[rows.len() - 1]);
    assert!(
        rows.len() > h / 4 && bottom < 10.0 && top > bottom,
        "{} rows with returns, top {top} m, bottom {bottom} m",
        rows.len()
    );
    // a truncated scan is an error naming the file
    let scan = with_depth.layout.velodyne_path(8, 5);
    let bytes = std::fs::read(&scan).expect("scan");
    std::fs::write(&scan, &bytes[..bytes.len() - 3]).expect("truncate");
    let err = format!("{}", with_depth.get(1, 0).expect_err("truncated scan"));
    assert!(err.contains("000005.bin"), "{err}");
    std::fs::write(&scan, &bytes).expect("restore");

    // collate weights them out of the CE
    let batch = HostBatch {
        indices: vec![1],
        samples: vec![sample.clone()],
    };
    let device = burn::prelude::Device::flex();
    let tensors = collate(&model_cfg, &batch, Stage::Current, &device).expect("collate");
    let (weights, count) = tensors.valid.expect("ignored voxels give weights");
    assert_eq!(count, grid.num_voxels() - ignored);
    let weights: Vec<f32> = weights
        .into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32");
    let classes: Vec<i64> = tensors
        .labels
        .into_data()
        .convert::<i64>()
        .try_to_vec::<i64>()
        .expect("i64");
    for ((&label, &w), &c) in sample.labels[0].iter().zip(&weights).zip(&classes) {
        if label == KITTI_IGNORE {
            assert_eq!((w, c), (0.0, 0), "an ignored voxel is weight 0, class 0");
        } else {
            assert_eq!((w, c), (1.0, i64::from(label)));
        }
    }

    // --- stage 1 and stage 2 on the KITTI root
    let run1 = tempfile::tempdir().expect("tempdir");
    let base = TrainConfig {
        preset: "kitti_mono_tiny".into(),
        max_steps: Some(2),
        lr: 1e-3,
        warmup_iters: 0,
        workers: 1,
        checkpoint_every: 0,
        ..TrainConfig::default()
    };
    let s1 = train(
        &TrainConfig {
            stage: Stage::Current,
            ..base.clone()
        },
        data.path(),
        run1.path(),
        &NoProgress,
    )
    .expect("stage 1 on KITTI");
    assert_eq!(s1.steps, 2);
    assert!(s1.final_loss.is_some_and(f32::is_finite));
    let run2 = tempfile::tempdir().expect("tempdir");
    let s2 = train(
        &TrainConfig {
            stage: Stage::Forecast,
            init_from: s1.checkpoint.clone(),
            ..base
        },
        data.path(),
        run2.path(),
        &NoProgress,
    )
    .expect("stage 2 on KITTI");
    assert!(s2.final_loss.is_some_and(f32::is_finite));
    let ckpt = s2.checkpoint.expect("checkpoint");

    // --- predict on val in the SemanticKITTI layout, with one picture, and score it
    let out = tempfile::tempdir().expect("tempdir");
    let opts = PredictOptions {
        pngs: 1,
        workers: 0,
        ..PredictOptions::default()
    };
    let summary = predict_with(
        &ckpt,
        data.path(),
        Split::Val,
        out.path(),
        &opts,
        &ProgressBar::hidden(),
    )
    .expect("predict on KITTI");
    assert_eq!(summary.files, 2);
    for frame in ["000000", "000005"] {
        let (shape, classes) = read_semantics(&out.path().join("08").join(format!("{frame}.npz")));
        assert_eq!(shape, vec![3, 256, 256, 32]);
        // the tiny grid (8 m x 16 m x 4 m) is mapped back: everything beyond 8 m ahead is empty
        let at = |x: usize, y: usize, z: usize| (x * 256 + y) * 32 + z;
        assert!((0..3).all(|h| classes[h * 256 * 256 * 32 + at(100, 128, 10)] == 0));
    }
    assert_eq!(
        summary.pngs,
        vec![out.path().join("png").join("08").join("000000.png")]
    );
    let picture = image::open(&summary.pngs[0]).expect("decodes");
    assert!(picture.width() >= 3 * 512);
    let result = occ_eval::evaluate::evaluate_kitti(data.path(), out.path(), KittiSplit::Val)
        .expect("the SSC evaluation reads the predictions");
    assert_eq!(result.num_samples, 2);
}

#[test]
fn an_image_of_another_size_than_its_sequence_is_refused() {
    let data = small_kitti_set();
    let model_cfg = occ_model::ForecastOccConfig::preset("kitti_mono_tiny").expect("preset");
    // the val sample at frame 5 has frame 0 in its context: make frame 0 larger
    let layout = occ_data::kitti::KittiLayout::new(data.path());
    let path = layout.image_path(8, 0);
    let img = image::open(&path).expect("open").to_rgb8();
    image::imageops::resize(&img, 250, 76, image::imageops::FilterType::Triangle)
        .save(&path)
        .expect("save");
    let source = KittiSource::open(
        &model_cfg,
        data.path(),
        KittiSplit::Val,
        SourceMode::INFERENCE,
    )
    .expect("open");
    let err = source.get(1, 0).expect_err("refused").to_string();
    assert!(err.contains("image is 250x76"), "{err}");
    assert!(
        err.contains("248x75") && err.contains("calib.txt P2"),
        "{err}"
    );
    assert!(err.contains("000000.png"), "{err}");
}
