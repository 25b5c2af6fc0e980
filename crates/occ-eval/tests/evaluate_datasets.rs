//! `evaluate_*` end to end on tiny synthetic datasets written in the real formats (occ-synth):
//! oracle predictions score 100, the copy-current-GT baseline scores below them, missing and
//! malformed prediction files are errors naming the file, and `metrics.json` carries the
//! official key names (official-spec.md §9, data-formats.md §2.5, §2.6, §3.4).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use indicatif::ProgressBar;
use occ_core::classes::{KITTI_IGNORE, OCC3D_FREE};
use occ_data::kitti::KittiSplit;
use occ_data::npz::{NpyArray, NpzCompression, write_npz};
use occ_data::nuscenes::Split;
use occ_data::occ3d::read_semantics;
use occ_eval::baselines::{copy_current_gt, copy_current_gt_kitti, future_gt_oracle};
use occ_eval::evaluate::{
    Convention, EvalError, EvalResult, Metric, class_table_markdown, evaluate_kitti,
    evaluate_nuscenes, kitti_split_samples, load_nuscenes, table_markdown,
};
use occ_eval::predictions::{ForecastGrid, kitti_key, prediction_path, write_forecast};
use occ_synth::{KittiSynthConfig, NuScenesSynthConfig, write_kitti, write_nuscenes};

/// A fixture folder under cargo's per-target temp dir, rebuilt once per test process.
fn fixture(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("occ-eval-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("mkdir");
    dir
}

/// 2 scenes x 8 keyframes (one train, one val scene): 2 val windows.
fn nuscenes() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = fixture("nuscenes");
        let config = NuScenesSynthConfig {
            seed: 3,
            num_scenes: 2,
            keyframes_per_scene: 8,
            image_size: (96, 54),
            ..Default::default()
        };
        write_nuscenes(&config, &dir, &ProgressBar::hidden()).expect("synth");
        dir
    })
}

fn oracle_dir() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = fixture("oracle-pred");
        let n =
            future_gt_oracle(nuscenes(), &dir, Split::Val, &ProgressBar::hidden()).expect("oracle");
        assert_eq!(n, 2);
        dir
    })
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn future_gt_scores_100_and_present_over_17() {
    let r =
        evaluate_nuscenes(nuscenes(), oracle_dir(), Split::Val, Convention::Both).expect("eval");
    assert_eq!(r.num_samples, 2);
    let nusc = load_nuscenes(nuscenes()).expect("load");
    let windows = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    let official = r.official.as_ref().expect("official");
    let occ3d = r.occ3d.as_ref().expect("occ3d");
    for h in 0..3 {
        // Classes 0..=16 present in this horizon's GT frames, counted independently.
        let mut present = BTreeSet::new();
        for w in &windows {
            let gt = read_semantics(nuscenes().join(&w.future_gt[h])).expect("gt");
            present.extend(gt.into_iter().filter(|&c| c != OCC3D_FREE));
        }
        assert!(!present.is_empty());
        let s = &official.horizons[h].scores;
        let expected = 100.0 * present.len() as f64 / 17.0;
        assert!(
            close(s.miou, expected, 1e-3),
            "h{h}: {} vs {expected}",
            s.miou
        );
        assert!(close(s.iou, 100.0, 1e-9) && close(s.precision, 100.0, 1e-9));
        assert!(close(s.recall, 100.0, 1e-9));
        let o = &occ3d.horizons[h].scores;
        assert!(close(o.miou, 100.0, 1e-9), "occ3d h{h}: {}", o.miou);
        assert!(close(o.iou, 100.0, 1e-9));
    }
}

#[test]
fn copy_current_gt_scores_below_the_oracle_at_3s() {
    let oracle =
        evaluate_nuscenes(nuscenes(), oracle_dir(), Split::Val, Convention::Both).expect("oracle");
    let dir = fixture("copy-gt-pred");
    assert_eq!(
        copy_current_gt(nuscenes(), &dir, Split::Val, &ProgressBar::hidden()).expect("copy"),
        2
    );
    let copy = evaluate_nuscenes(nuscenes(), &dir, Split::Val, Convention::Both).expect("eval");
    for m in [Metric::Official, Metric::Occ3d] {
        let (a, b) = (
            &copy.get(m).expect("copy").horizons[2].scores,
            &oracle.get(m).expect("oracle").horizons[2].scores,
        );
        assert!(a.miou < b.miou && a.iou < b.iou, "{m:?}: {a:?} vs {b:?}");
    }
    let rows = [
        ("future GT (oracle)", &oracle, None),
        ("copy-current GT (oracle input)", &copy, Some(1234.5)),
    ];
    let table = table_markdown(&rows);
    println!("{table}");
    println!(
        "{}",
        occ_eval::evaluate::table_markdown_metric(&rows, Metric::Occ3d)
    );
    println!(
        "{}",
        class_table_markdown(&[("copy-current GT", &copy)], Metric::Official)
    );
    assert_eq!(table.lines().count(), 6);
}

#[test]
fn copy_current_gt_is_perfect_on_the_current_frame_and_the_oracle_is_not() {
    use occ_eval::evaluate::{ExtraFilePolicy, evaluate_nuscenes_current};
    let current = |dir: &Path| {
        evaluate_nuscenes_current(
            nuscenes(),
            dir,
            Split::Val,
            Convention::Both,
            ExtraFilePolicy::Error,
            &ProgressBar::hidden(),
        )
        .expect("current-frame eval")
    };
    let dir = fixture("copy-gt-current");
    copy_current_gt(nuscenes(), &dir, Split::Val, &ProgressBar::hidden()).expect("copy");
    let r = current(&dir);
    assert_eq!(r.split, "val (current frame)");
    for m in [Metric::Official, Metric::Occ3d] {
        for h in &r.get(m).expect("metric").horizons {
            assert!(close(h.scores.iou, 100.0, 1e-9), "{m:?}: {:?}", h.scores);
        }
    }
    assert!(close(
        r.occ3d.as_ref().expect("occ3d").horizons[0].scores.miou,
        100.0,
        1e-9
    ));
    // the future GT differs from the current frame's, so it scores below 100 there
    let oracle = current(oracle_dir());
    let s = &oracle.occ3d.as_ref().expect("occ3d").horizons[2].scores;
    assert!(s.miou < 100.0 && s.iou < 100.0, "{s:?}");
    // the class table opens with the GT share of each class
    let table = class_table_markdown(&[("copy", &r)], Metric::Official);
    assert!(table.contains("| _GT voxels (%)_ |"), "{table}");
}

#[test]
fn missing_prediction_is_an_error_naming_the_file() {
    let dir = fixture("missing-pred");
    let nusc = load_nuscenes(nuscenes()).expect("load");
    let windows = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    let sem = read_semantics(nuscenes().join(&windows[0].current_gt)).expect("gt");
    write_forecast(
        &dir,
        &windows[0].current,
        &[sem.clone(), sem.clone(), sem],
        ForecastGrid::Occ3d,
    )
    .expect("write");
    let err = evaluate_nuscenes(nuscenes(), &dir, Split::Val, Convention::Official).unwrap_err();
    let missing = prediction_path(&dir, &windows[1].current);
    match &err {
        EvalError::MissingPrediction {
            path,
            missing: 1,
            total: 2,
            ..
        } => assert_eq!(path, &missing),
        other => panic!("unexpected error {other:?}"),
    }
    let text = err.to_string();
    assert!(text.contains(&missing.display().to_string()), "{text}");
}

#[test]
fn wrong_shape_prediction_is_an_error_naming_file_key_and_shape() {
    let dir = fixture("wrong-shape-pred");
    for entry in std::fs::read_dir(oracle_dir()).expect("ls") {
        let path = entry.expect("entry").path();
        std::fs::copy(&path, dir.join(path.file_name().expect("name"))).expect("copy");
    }
    let nusc = load_nuscenes(nuscenes()).expect("load");
    let windows = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    let bad = prediction_path(&dir, &windows[1].current);
    // A single-horizon array, as an Occ3D submission would have.
    let single = NpyArray::from_u8(vec![200, 200, 16], vec![OCC3D_FREE; 640_000]);
    write_npz(&bad, &[("semantics", &single)], NpzCompression::Deflated).expect("write");
    let err = evaluate_nuscenes(nuscenes(), &dir, Split::Val, Convention::Both)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`semantics`")
            && err.contains("[200, 200, 16]")
            && err.contains("[3, 200, 200, 16]")
            && err.contains(&bad.display().to_string()),
        "{err}"
    );
    // An out-of-range class names the horizon and voxel.
    let mut data = vec![OCC3D_FREE; 3 * 640_000];
    data[640_000 + 5] = 18;
    let array = NpyArray::from_u8(vec![3, 200, 200, 16], data);
    write_npz(&bad, &[("semantics", &array)], NpzCompression::Deflated).expect("write");
    let err = evaluate_nuscenes(nuscenes(), &dir, Split::Val, Convention::Official)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("value 18 at horizon +2s voxel (0, 0, 5)") && err.contains("npz"),
        "{err}"
    );
}

#[test]
fn metrics_json_has_the_official_key_names() {
    let r: EvalResult =
        evaluate_nuscenes(nuscenes(), oracle_dir(), Split::Val, Convention::Both).expect("eval");
    let dir = fixture("metrics-json");
    let path = dir.join("metrics.json");
    r.write_json(&path).expect("write");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    for h in ["+1s", "+2s", "+3s"] {
        for k in [
            "miou",
            "iou",
            "precision",
            "recall",
            "iou_others",
            "iou_car",
            "iou_vegetation",
        ] {
            let key = format!("{h}_{k}");
            assert!(v[&key].is_number(), "top-level {key}: {v}");
            assert!(
                v["occ3d"][&key].is_number() || v["occ3d"][&key].is_null(),
                "occ3d {key}"
            );
        }
    }
    assert!(v.get("+1s_iou_free").is_none(), "free is not an mIoU class");
    assert_eq!(v["meta"]["samples"], 2);
    assert_eq!(v["meta"]["split"], "val");
    // serde::Serialize gives the same document.
    assert_eq!(serde_json::to_value(&r).expect("serialize"), r.to_json());
}

#[test]
fn kitti_ssc_oracle_and_copy_current_gt() {
    let root = fixture("kitti");
    let config = KittiSynthConfig {
        seed: 2,
        num_sequences: 1,
        labelled_frames: 8,
        image_size: (124, 38),
        ..Default::default()
    };
    write_kitti(&config, &root, &ProgressBar::hidden()).expect("synth");
    let (layout, samples) = kitti_split_samples(&root, KittiSplit::Val).expect("samples");
    assert_eq!(samples.len(), 2, "frames 0 and 5 have targets up to +30");
    // Oracle: the future targets, ignore written as empty.
    let oracle = root.join("oracle");
    let mut present = [BTreeSet::new(), BTreeSet::new(), BTreeSet::new()];
    for s in &samples {
        let horizons: [Vec<u8>; 3] = std::array::from_fn(|h| {
            let frame = occ_data::kitti::VoxelFrame::read(
                layout.voxels_dir(s.sequence),
                s.target_frames[h],
            )
            .expect("frame");
            let target = frame.ssc_target().expect("labels");
            present[h].extend(
                target
                    .iter()
                    .copied()
                    .filter(|&c| c != 0 && c != KITTI_IGNORE),
            );
            target
                .into_iter()
                .map(|c| if c == KITTI_IGNORE { 0 } else { c })
                .collect()
        });
        write_forecast(
            &oracle,
            &kitti_key(s.sequence, s.frame),
            &horizons,
            ForecastGrid::Kitti,
        )
        .expect("write");
    }
    let r = evaluate_kitti(&root, &oracle, KittiSplit::Val).expect("eval");
    let ssc = r.ssc.as_ref().expect("ssc");
    for (h, (horizon, present)) in ssc.horizons.iter().zip(&present).enumerate() {
        let s = &horizon.scores;
        let expected = 100.0 * present.len() as f64 / 19.0;
        assert!(close(s.iou, 100.0, 1e-9), "h{h} completion {}", s.iou);
        assert!(
            close(s.miou, expected, 1e-9),
            "h{h} {} vs {expected}",
            s.miou
        );
    }
    let v = r.to_json();
    assert!(v["+1s_iou_car"].is_number() && v["+3s_miou"].is_number());
    assert!(v.get("+1s_iou_empty").is_none() && v.get("occ3d").is_none());

    let copy = root.join("copy");
    assert_eq!(
        copy_current_gt_kitti(&root, &copy, KittiSplit::Val, &ProgressBar::hidden()).expect("copy"),
        2
    );
    let c = evaluate_kitti(&root, &copy, KittiSplit::Val).expect("eval copy");
    let (a, b) = (
        &c.ssc.as_ref().expect("ssc").horizons[2].scores,
        &ssc.horizons[2].scores,
    );
    assert!(a.iou < b.iou && a.miou < b.miou, "{a:?} vs {b:?}");
    let table = table_markdown(&[("copy-current GT", &c, None), ("oracle", &r, None)]);
    assert!(table.contains("SemanticKITTI SSC"), "{table}");
    println!("{table}");
    // A missing frame names its SEQ/FRAME file.
    std::fs::remove_file(prediction_path(&copy, &kitti_key(8, 5))).expect("rm");
    let err = evaluate_kitti(&root, &copy, KittiSplit::Val)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("08/000005.npz") && err.contains("`08/000005`"),
        "{err}"
    );
}

#[test]
fn forecast_figure_shows_cameras_gt_row_and_one_row_per_method() {
    let nusc = load_nuscenes(nuscenes()).expect("load");
    let windows = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    let w = &windows[0];
    let future: [Vec<u8>; 3] =
        std::array::from_fn(|h| read_semantics(nuscenes().join(&w.future_gt[h])).expect("gt"));
    let free = [(); 3].map(|()| vec![OCC3D_FREE; 200 * 200 * 16]);
    let one = occ_eval::figures::forecast_figure(&nusc, nuscenes(), w, &[("oracle", &future)])
        .expect("figure");
    let two = occ_eval::figures::forecast_figure(
        &nusc,
        nuscenes(),
        w,
        &[("oracle", &future), ("free", &free)],
    )
    .expect("figure");
    // no labels under this root: no GT row
    let empty = tempfile::tempdir().expect("tempdir");
    let no_gt = occ_eval::figures::forecast_figure(&nusc, empty.path(), w, &[("oracle", &future)])
        .expect("figure");
    // a map row: 200 voxels x 2 px, its title bar (14 px) and the 4 px gap
    let row = 400 + 14 + 4;
    assert_eq!(two.height() - one.height(), row);
    assert_eq!(one.height() - no_gt.height(), row);
    assert!(one.width() >= 3 * 400, "{}", one.width());
    // the oracle row equals the GT row below their titles: the GT row is drawn from the
    // future labels. Layout: figure title (14), cameras (height c), then the maps with a 4 px
    // border; the one-row figure's maps block is 4 + 414 + 4 high.
    let cameras = no_gt.height() - 14 - (4 + 414 + 4);
    let gt_y = 14 + cameras + 4 + 14;
    let mut differing = 0;
    for dy in 0..400 {
        for x in 4..4 + 3 * 404 {
            if one.get_pixel(x, gt_y + dy) != one.get_pixel(x, gt_y + row + dy) {
                differing += 1;
            }
        }
    }
    assert_eq!(differing, 0);
    // and the all-free row differs from it
    let free_y = gt_y + 2 * row;
    let free_differs = (0..400)
        .flat_map(|dy| (4..4 + 3 * 404).map(move |x| (x, dy)))
        .any(|(x, dy)| two.get_pixel(x, gt_y + dy) != two.get_pixel(x, free_y + dy));
    assert!(free_differs);
}
