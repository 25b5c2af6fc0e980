//! The synthetic writers end to end: the files are byte-identical for the same seed, our own
//! readers load them with no inconsistency, the official windows exist, and the labels agree
//! with the cameras geometrically (data-formats.md §5).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::DVec3;
use indicatif::ProgressBar;
use occ_core::VoxelGridSpec;
use occ_core::classes::OCC3D_FREE;
use occ_data::nuscenes::{NuScenes, Split};
use occ_data::occ3d::{Occ3dLabels, gt_path};
use occ_synth::{KittiSynthConfig, NuScenesSynthConfig, write_kitti, write_nuscenes};

fn small_nuscenes(seed: u64) -> NuScenesSynthConfig {
    NuScenesSynthConfig {
        seed,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    }
}

/// Every file under `root` with its bytes, keyed by relative path.
fn tree(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_owned()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).expect("read_dir") {
            let path = entry.expect("entry").path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let rel = path.strip_prefix(root).expect("prefix").to_owned();
                out.insert(rel, std::fs::read(&path).expect("read"));
            }
        }
    }
    out
}

#[test]
fn nuscenes_set_is_deterministic_loads_cleanly_and_has_windows() {
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    let hidden = ProgressBar::hidden();
    let summary = write_nuscenes(&small_nuscenes(5), a.path(), &hidden).expect("write a");
    write_nuscenes(&small_nuscenes(5), b.path(), &hidden).expect("write b");
    let (ta, tb) = (tree(a.path()), tree(b.path()));
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (path, bytes) in &ta {
        assert!(
            bytes == &tb[path],
            "{} differs between two runs",
            path.display()
        );
    }
    assert_eq!(summary.files, ta.len(), "summary counts every file");
    // 13 tables, 2 x 8 x (6 JPEG + 1 LiDAR + 1 labels), and the map PNG(s).
    assert!(ta.len() > 13 + 2 * 8 * 8);
    let other = tempfile::tempdir().expect("tempdir");
    write_nuscenes(&small_nuscenes(6), other.path(), &hidden).expect("write other");
    let tc = tree(other.path());
    let differing = ta
        .iter()
        .filter(|(p, bytes)| tc.get(*p) != Some(bytes))
        .count();
    assert!(
        differing > ta.len() / 2,
        "another seed gives another dataset"
    );

    let report = occ_data::inspect::inspect(a.path()).expect("inspect");
    assert!(report.inconsistencies().is_empty(), "{report}");
    let nusc = NuScenes::load(a.path(), "v1.0-mini").expect("load");
    assert_eq!(nusc.scenes().len(), 2);
    let train = occ_data::window::build_windows(&nusc, Split::Train).expect("windows");
    let val = occ_data::window::build_windows(&nusc, Split::Val).expect("windows");
    // 8 keyframes per scene keep 8 - 6 = 2 windows each; one train and one val scene.
    assert_eq!((train.len(), val.len()), (2, 2));
}

/// The tilt of a `[w, x, y, z]` rotation's z axis from the vertical, in degrees.
fn tilt_deg(q: [f64; 4]) -> f64 {
    let pose = occ_core::Pose::from_nuscenes(q, [0.0; 3]);
    pose.transform_vector(DVec3::Z)
        .z
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

#[test]
fn a_realistic_rig_pitches_rolls_and_still_loads_cleanly() {
    let hidden = ProgressBar::hidden();
    let realistic = |seed| NuScenesSynthConfig {
        realistic_rig: true,
        ..small_nuscenes(seed)
    };
    let (a, b, level) = (
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
        tempfile::tempdir().expect("tempdir"),
    );
    write_nuscenes(&realistic(5), a.path(), &hidden).expect("write a");
    write_nuscenes(&realistic(5), b.path(), &hidden).expect("write b");
    write_nuscenes(&small_nuscenes(5), level.path(), &hidden).expect("write level");
    assert!(
        tree(a.path()) == tree(b.path()),
        "a realistic rig is deterministic too"
    );
    let report = occ_data::inspect::inspect(a.path()).expect("inspect");
    assert!(report.inconsistencies().is_empty(), "{report}");

    let real = NuScenes::load(a.path(), "v1.0-mini")
        .expect("load")
        .into_tables();
    let flat = NuScenes::load(level.path(), "v1.0-mini")
        .expect("load")
        .into_tables();
    // the level world's ego never tilts; the realistic one does, by up to 1.5°
    assert!(flat.ego_pose.iter().all(|e| tilt_deg(e.rotation) < 1e-9));
    let tilts: Vec<f64> = real.ego_pose.iter().map(|e| tilt_deg(e.rotation)).collect();
    let max = tilts.iter().copied().fold(0.0, f64::max);
    assert!(
        max > 0.2 && max <= 1.5 * 2f64.sqrt() + 1e-9,
        "ego tilt up to {max}°"
    );
    assert!(tilts.iter().filter(|&&t| t > 0.02).count() > tilts.len() / 2);
    // every camera sits off its nominal mounting by a fraction of a degree to about a degree
    let cams = |t: &occ_data::nuscenes::NuScenesTables| -> Vec<[f64; 4]> {
        t.calibrated_sensor
            .iter()
            .filter(|c| !c.camera_intrinsic.is_empty())
            .map(|c| c.rotation)
            .collect()
    };
    let (rc, fc) = (cams(&real), cams(&flat));
    assert_eq!(rc.len(), fc.len());
    for (r, f) in rc.iter().zip(&fc) {
        let (qr, qf) = (
            occ_core::Pose::from_nuscenes(*r, [0.0; 3]).rotation,
            occ_core::Pose::from_nuscenes(*f, [0.0; 3]).rotation,
        );
        let angle = qr.angle_between(qf).to_degrees();
        assert!(angle > 0.01 && angle < 1.8, "mounting deviation {angle}°");
    }
    // and the images carry sensor noise on top of the same scene
    let (ta, tl) = (tree(a.path()), tree(level.path()));
    let jpeg = ta
        .keys()
        .find(|p| p.extension().is_some_and(|e| e == "jpg"))
        .expect("a jpg");
    assert!(ta[jpeg] != tl[jpeg]);
}

#[test]
fn labelled_voxels_seen_by_a_camera_have_mask_camera_set() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_nuscenes(&small_nuscenes(11), dir.path(), &ProgressBar::hidden()).expect("write");
    let nusc = NuScenes::load(dir.path(), "v1.0-mini").expect("load");
    let grid = VoxelGridSpec::OCC3D;
    let sample = &nusc.samples()[3];
    let scene = nusc.scene(&sample.scene_token).expect("scene");
    let labels = Occ3dLabels::read(gt_path(dir.path(), &scene.name, &sample.token)).expect("gt");
    let (mut seen, mut masked) = (0usize, 0usize);
    for channel in ["CAM_FRONT", "CAM_BACK", "CAM_FRONT_LEFT"] {
        let sd = nusc.keyframe(&sample.token, channel).expect("keyframe");
        let cam = nusc.camera(&sd.token).expect("camera");
        let ego_from_cam = nusc.ego_from_sensor(&sd.token).expect("calib");
        // Pixels of the lower half of the image look at the ground and objects nearby.
        for v in (cam.height / 2..cam.height).step_by(4) {
            for u in (0..cam.width).step_by(4) {
                let dir = ego_from_cam
                    .transform_vector(cam.ray_in_cam(f64::from(u) + 0.5, f64::from(v) + 0.5))
                    .normalize();
                let origin = ego_from_cam.translation;
                // March to the first labelled voxel along the ray (0.05 m steps, 30 m).
                let first = (1..600).find_map(|step| {
                    let p: DVec3 = origin + dir * (f64::from(step) * 0.05);
                    let idx = grid.index_floor(p)?;
                    let i = grid.linear_index(idx);
                    (labels.semantics[i] != OCC3D_FREE).then_some(i)
                });
                if let Some(i) = first {
                    seen += 1;
                    masked += usize::from(labels.mask_camera[i] != 0);
                }
            }
        }
    }
    assert!(
        seen > 100,
        "only {seen} labelled voxels found along camera rays"
    );
    let fraction = masked as f64 / seen as f64;
    assert!(
        fraction > 0.8,
        "mask_camera set on {masked} of {seen} first-hit voxels"
    );
}

#[test]
fn kitti_set_has_every_voxel_file_and_loads_cleanly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = KittiSynthConfig {
        num_sequences: 2,
        labelled_frames: 7,
        image_size: (124, 38),
        ..Default::default()
    };
    let summary = write_kitti(&config, dir.path(), &ProgressBar::hidden()).expect("write");
    assert_eq!(summary.scenes.len(), 2);
    let report = occ_data::inspect::inspect(dir.path()).expect("inspect");
    assert!(report.inconsistencies().is_empty(), "{report}");
    let layout = occ_data::kitti::KittiLayout::discover(dir.path()).expect("layout");
    assert_eq!(
        layout.labelled_frames(8).expect("frames"),
        vec![0, 5, 10, 15, 20, 25, 30]
    );
    // 7 labelled frames: exactly one window (frame 0 with targets 10, 20, 30).
    let samples = occ_data::kitti::kitti_sequence_samples(&layout, 8).expect("samples");
    assert_eq!(samples.len(), 1);
    assert_eq!(samples[0].target_frames, [10, 20, 30]);
}
