//! nuScenes + Occ3D-nuScenes checks of [`inspect`](super::inspect): scene records, every
//! sample_data file, official windows (official-spec.md §8.2) and the `labels.npz` ground truth
//! (data-formats.md §1, §2.1).

use std::collections::BTreeMap;
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

use occ_core::classes::{OCC3D_CLASS_NAMES, OCC3D_NUM_CLASSES};
use rayon::prelude::*;

use super::report::{
    ChannelCounts, Inconsistency, InconsistencyKind, NuScenesReport, NuScenesSplitCounts,
    NuScenesVersionReport, Occ3dSummary, SceneSummary, histogram, percent,
};
use crate::camera_input::decode_image;
use crate::error::error_chain;
use crate::nuscenes::{NuScenes, Sample, SampleData, Scene, Split, Version, split_of};
use crate::occ3d::{OCC3D_NUM_VOXELS, Occ3dLabels, gt_path};
use crate::window::{FUTURE_OFFSETS, build_windows_unchecked};
use crate::{OccDataError, Result};

/// Keyframes a scene needs for one official forecasting window (current + 6 ahead).
const MIN_WINDOW_KEYFRAMES: usize = FUTURE_OFFSETS[FUTURE_OFFSETS.len() - 1] + 1;
/// Bytes per LIDAR_TOP point (5 little-endian f32, data-formats.md §1.5).
const LIDAR_POINT_BYTES: u64 = 20;

/// Inspects a nuScenes dataroot holding the given version folders.
pub(super) fn inspect_nuscenes(dataroot: &Path, versions: &[Version]) -> Result<NuScenesReport> {
    let versions = versions
        .iter()
        .map(|&v| inspect_nuscenes_version(dataroot, v))
        .collect::<Result<Vec<_>>>()?;
    Ok(NuScenesReport {
        dataroot: dataroot.to_path_buf(),
        versions,
    })
}

fn inspect_nuscenes_version(dataroot: &Path, version: Version) -> Result<NuScenesVersionReport> {
    log::info!("loading nuScenes {version} from {}", dataroot.display());
    let nusc = NuScenes::load(dataroot, version.as_str())?;
    let mut issues = Vec::new();

    log::info!("checking {} scenes", nusc.scenes().len());
    let mut scenes = Vec::with_capacity(nusc.scenes().len());
    for scene in nusc.scenes() {
        let keyframes = nusc.scene_samples(&scene.token)?.len();
        check_scene(&nusc, scene, keyframes, &mut issues)?;
        scenes.push(SceneSummary {
            name: scene.name.clone(),
            token: scene.token.clone(),
            split: split_of(version, &scene.name).as_str(),
            keyframes,
        });
    }
    let mut splits = Vec::new();
    for split in [Split::Train, Split::Val, Split::Test] {
        let in_split = scenes.iter().filter(|s| s.split == split.as_str());
        splits.push(NuScenesSplitCounts {
            split: split.as_str(),
            scenes: in_split.clone().count(),
            keyframes: in_split.map(|s| s.keyframes).sum(),
            windows: build_windows_unchecked(&nusc, split)?.len(),
        });
    }

    log::info!(
        "checking {} sample_data files",
        nusc.tables().sample_data.len()
    );
    let files = check_sample_data(&nusc)?;
    let mut channels: BTreeMap<&str, ChannelCounts> = BTreeMap::new();
    let (mut lidar_files, mut lidar_points) = (0, 0);
    for file in &files {
        let counts = channels
            .entry(file.channel)
            .or_insert_with(|| ChannelCounts {
                channel: file.channel.to_owned(),
                keyframes: 0,
                sweeps: 0,
            });
        if file.key_frame {
            counts.keyframes += 1;
        } else {
            counts.sweeps += 1;
        }
        if let Some(points) = file.lidar_points {
            lidar_files += 1;
            lidar_points += points;
        }
        issues.extend(file.issue.clone());
    }

    log::info!("reading {} Occ3D labels.npz", nusc.samples().len());
    let occ3d = check_labels(&nusc, version, &mut issues)?;

    Ok(NuScenesVersionReport {
        version: version.as_str().to_owned(),
        keyframes: nusc.samples().len(),
        windows: splits.iter().map(|s| s.windows).sum(),
        sample_data: files.len(),
        scenes,
        splits,
        channels: channels.into_values().collect(),
        lidar_files,
        lidar_points,
        occ3d,
        inconsistencies: issues,
    })
}

/// Scene length, `nbr_samples`, and the `first_sample_token` → `next` chain: it must stay in
/// the scene, visit every sample once, end at `last_sample_token`, with increasing timestamps.
fn check_scene(
    nusc: &NuScenes,
    scene: &Scene,
    keyframes: usize,
    issues: &mut Vec<Inconsistency>,
) -> Result<()> {
    use InconsistencyKind::{SceneRecord, ShortScene, Timestamps};
    let name = format!("scene `{}` ({})", scene.name, scene.token);
    if keyframes < MIN_WINDOW_KEYFRAMES {
        issues.push(Inconsistency::new(
            ShortScene,
            format!(
                "{name} has {keyframes} keyframes, fewer than the {MIN_WINDOW_KEYFRAMES} one \
                 forecasting window needs: it yields no window"
            ),
        ));
    }
    if usize::try_from(scene.nbr_samples).ok() != Some(keyframes) {
        issues.push(Inconsistency::new(
            SceneRecord,
            format!(
                "{name} has nbr_samples = {} but {keyframes} samples refer to it",
                scene.nbr_samples
            ),
        ));
    }
    let mut token = scene.first_sample_token.as_str();
    let mut prev: Option<&Sample> = None;
    let mut visited = 0usize;
    loop {
        let sample = nusc.sample(token)?;
        if sample.scene_token != scene.token {
            issues.push(Inconsistency::new(
                SceneRecord,
                format!(
                    "{name}: sample {token:?} on its prev/next chain belongs to scene {:?}",
                    sample.scene_token
                ),
            ));
            return Ok(());
        }
        visited += 1;
        if visited > keyframes {
            issues.push(Inconsistency::new(
                SceneRecord,
                format!("{name}: the next chain from first_sample_token loops at sample {token:?}"),
            ));
            return Ok(());
        }
        if let Some(p) = prev
            && sample.timestamp <= p.timestamp
        {
            issues.push(Inconsistency::new(
                Timestamps,
                format!(
                    "{name}: sample {:?} has timestamp {} but follows sample {:?} at {}",
                    sample.token, sample.timestamp, p.token, p.timestamp
                ),
            ));
        }
        prev = Some(sample);
        if sample.next.is_empty() {
            break;
        }
        token = &sample.next;
    }
    if visited != keyframes {
        issues.push(Inconsistency::new(
            SceneRecord,
            format!(
                "{name}: the next chain from first_sample_token visits {visited} of its \
                 {keyframes} samples"
            ),
        ));
    }
    if let Some(last) = prev
        && last.token != scene.last_sample_token
    {
        issues.push(Inconsistency::new(
            SceneRecord,
            format!(
                "{name}: the next chain ends at sample {:?}, not at last_sample_token {:?}",
                last.token, scene.last_sample_token
            ),
        ));
    }
    Ok(())
}

/// What checking one sample_data file found.
struct FileCheck<'a> {
    channel: &'a str,
    key_frame: bool,
    /// Points of a present, well-sized LiDAR file.
    lidar_points: Option<u64>,
    issue: Option<Inconsistency>,
}

fn check_sample_data(nusc: &NuScenes) -> Result<Vec<FileCheck<'_>>> {
    nusc.tables()
        .sample_data
        .par_iter()
        .map(|sd| {
            let sensor = nusc.sensor_of(&sd.token)?;
            let path = nusc.dataroot().join(&sd.filename);
            let mut check = FileCheck {
                channel: &sensor.channel,
                key_frame: sd.is_key_frame,
                lidar_points: None,
                issue: None,
            };
            match sensor.modality.as_str() {
                "camera" => check.issue = check_camera_file(sd, &sensor.channel, &path),
                "lidar" => match check_lidar_file(sd, &sensor.channel, &path) {
                    Ok(points) => check.lidar_points = Some(points),
                    Err(issue) => check.issue = Some(issue),
                },
                _ => {}
            }
            Ok(check)
        })
        .collect()
}

/// The size of a file, or the inconsistency of it being missing or unreadable.
fn file_size(
    sd: &SampleData,
    channel: &str,
    path: &Path,
) -> std::result::Result<u64, Inconsistency> {
    std::fs::metadata(path).map(|m| m.len()).map_err(|e| {
        if e.kind() == ErrorKind::NotFound {
            Inconsistency::new(
                InconsistencyKind::MissingFile,
                format!(
                    "{channel} file of sample_data {:?} is missing: {}",
                    sd.token,
                    path.display()
                ),
            )
        } else {
            Inconsistency::new(
                InconsistencyKind::UnreadableFile,
                format!(
                    "{channel} file of sample_data {:?} cannot be read ({e}): {}",
                    sd.token,
                    path.display()
                ),
            )
        }
    })
}

/// Decodes the whole image (not only its header: a truncated JPEG has a valid header) with the
/// shared checks of [`decode_image`], then compares its size with the record.
fn check_camera_file(sd: &SampleData, channel: &str, path: &Path) -> Option<Inconsistency> {
    if let Err(issue) = file_size(sd, channel, path) {
        return Some(issue);
    }
    match decode_image(path) {
        Err(e) => Some(Inconsistency::new(
            InconsistencyKind::UnreadableFile,
            format!(
                "{channel} image of sample_data {:?} is unusable: {}",
                sd.token,
                error_chain(&e)
            ),
        )),
        Ok(img) if img.dimensions() != (sd.width, sd.height) => {
            let (w, h) = img.dimensions();
            Some(Inconsistency::new(
                InconsistencyKind::ImageSize,
                format!(
                    "{channel} image is {w}x{h} but sample_data {:?} says {}x{}: {}",
                    sd.token,
                    sd.width,
                    sd.height,
                    path.display()
                ),
            ))
        }
        Ok(_) => None,
    }
}

fn check_lidar_file(
    sd: &SampleData,
    channel: &str,
    path: &Path,
) -> std::result::Result<u64, Inconsistency> {
    let len = file_size(sd, channel, path)?;
    if !len.is_multiple_of(LIDAR_POINT_BYTES) {
        return Err(Inconsistency::new(
            InconsistencyKind::LidarSize,
            format!(
                "{channel} file of sample_data {:?} has {len} bytes, not a multiple of \
                 {LIDAR_POINT_BYTES} (5 float32 per point): {}",
                sd.token,
                path.display()
            ),
        ));
    }
    // every value must be finite: the depth targets project each point
    crate::nuscenes::read_lidar_points(path).map_err(|e| {
        Inconsistency::new(
            InconsistencyKind::LidarValues,
            format!(
                "{channel} file of sample_data {:?}: {}",
                sd.token,
                error_chain(&e)
            ),
        )
    })?;
    Ok(len / LIDAR_POINT_BYTES)
}

/// Per-file statistics of one readable `labels.npz`.
struct LabelStats {
    classes: [u64; OCC3D_NUM_CLASSES],
    lidar: u64,
    camera: u64,
    camera_outside_lidar: u64,
}

enum LabelOutcome {
    Missing(PathBuf),
    Bad(OccDataError),
    Read(PathBuf, LabelStats),
}

fn label_stats(labels: &Occ3dLabels) -> LabelStats {
    let mut stats = LabelStats {
        classes: [0; OCC3D_NUM_CLASSES],
        lidar: 0,
        camera: 0,
        camera_outside_lidar: 0,
    };
    for &class in &labels.semantics {
        // `Occ3dLabels::read` validated 0..=17.
        if let Some(c) = stats.classes.get_mut(usize::from(class)) {
            *c += 1;
        }
    }
    for (&lidar, &camera) in labels.mask_lidar.iter().zip(&labels.mask_camera) {
        let (lidar, camera) = (lidar != 0, camera != 0);
        stats.lidar += u64::from(lidar);
        stats.camera += u64::from(camera);
        stats.camera_outside_lidar += u64::from(camera && !lidar);
    }
    stats
}

fn check_labels(
    nusc: &NuScenes,
    version: Version,
    issues: &mut Vec<Inconsistency>,
) -> Result<Occ3dSummary> {
    let outcomes = nusc
        .samples()
        .par_iter()
        .map(|sample| {
            let scene = nusc.scene_of_sample(&sample.token)?;
            let path = gt_path(nusc.dataroot(), &scene.name, &sample.token);
            if !path.is_file() {
                return Ok(LabelOutcome::Missing(path));
            }
            Ok(match Occ3dLabels::read(&path) {
                Ok(labels) => LabelOutcome::Read(path, label_stats(&labels)),
                Err(e) => LabelOutcome::Bad(e),
            })
        })
        .collect::<Result<Vec<_>>>()?;

    let mut classes = [0u64; OCC3D_NUM_CLASSES];
    let (mut found, mut missing, mut unreadable) = (0, 0, 0);
    let (mut lidar, mut camera, mut outside) = (0, 0, 0);
    for outcome in outcomes {
        match outcome {
            LabelOutcome::Missing(path) => {
                missing += 1;
                if version != Version::Test {
                    issues.push(Inconsistency::new(
                        InconsistencyKind::MissingLabels,
                        format!("Occ3D ground truth is missing: {}", path.display()),
                    ));
                }
            }
            LabelOutcome::Bad(e) => {
                found += 1;
                unreadable += 1;
                issues.push(Inconsistency::new(
                    InconsistencyKind::BadLabels,
                    format!("unreadable Occ3D ground truth: {}", error_chain(&e)),
                ));
            }
            LabelOutcome::Read(path, stats) => {
                found += 1;
                for (total, n) in classes.iter_mut().zip(stats.classes) {
                    *total += n;
                }
                lidar += stats.lidar;
                camera += stats.camera;
                outside += stats.camera_outside_lidar;
                if stats.camera_outside_lidar > 0 {
                    issues.push(Inconsistency::new(
                        InconsistencyKind::MaskCameraOutsideLidar,
                        format!(
                            "{} voxels have mask_camera set but not mask_lidar: {}",
                            stats.camera_outside_lidar,
                            path.display()
                        ),
                    ));
                }
            }
        }
    }
    let read = (found - unreadable) as u64;
    let voxels = read * OCC3D_NUM_VOXELS as u64;
    Ok(Occ3dSummary {
        found,
        missing,
        unreadable,
        voxels,
        histogram: histogram(&classes, &OCC3D_CLASS_NAMES, voxels),
        mask_lidar_voxels: lidar,
        mask_camera_voxels: camera,
        mask_lidar_fraction: percent(lidar, voxels) / 100.0,
        mask_camera_fraction: percent(camera, voxels) / 100.0,
        camera_outside_lidar_voxels: outside,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::inspect::tests::{
        IMG_H, IMG_W, MINI, image_path, kinds, labels, messages_of, write_nuscenes,
    };
    use crate::inspect::{DatasetReport, inspect};
    use crate::npz::NpzCompression;
    use image::RgbImage;

    fn nuscenes_version(report: &DatasetReport) -> &NuScenesVersionReport {
        match report {
            DatasetReport::NuScenes(r) => {
                assert_eq!(r.versions.len(), 1);
                &r.versions[0]
            }
            other => panic!("not nuScenes: {other:?}"),
        }
    }

    #[test]
    fn inspect_nuscenes_counts_splits_windows_and_histogram() {
        let dir = tempfile::tempdir().expect("tempdir");
        write_nuscenes(dir.path());
        let report = inspect(dir.path()).expect("inspect");
        let v = nuscenes_version(&report);
        assert_eq!(v.version, MINI);
        let scenes: Vec<_> = v
            .scenes
            .iter()
            .map(|s| (s.name.as_str(), s.split, s.keyframes))
            .collect();
        assert_eq!(
            scenes,
            [
                ("scene-0061", "train", 8),
                ("scene-0103", "val", 7),
                ("scene-0553", "train", 5)
            ]
        );
        let splits: Vec<_> = v
            .splits
            .iter()
            .map(|s| (s.split, s.scenes, s.keyframes, s.windows))
            .collect();
        // Windows need r+6 in the scene: 8 -> 2, 7 -> 1, 5 -> 0.
        assert_eq!(
            splits,
            [("train", 2, 13, 2), ("val", 1, 7, 1), ("test", 0, 0, 0)]
        );
        assert_eq!((v.keyframes, v.windows, v.sample_data), (20, 3, 140));
        assert_eq!(v.channels.len(), 7);
        assert!(
            v.channels
                .iter()
                .all(|c| c.keyframes == 20 && c.sweeps == 0)
        );
        assert_eq!((v.lidar_files, v.lidar_points), (20, 60));

        let o = &v.occ3d;
        assert_eq!((o.found, o.missing, o.unreadable), (20, 0, 0));
        assert_eq!(o.voxels, 20 * OCC3D_NUM_VOXELS as u64);
        assert_eq!(o.histogram.len(), 18);
        assert_eq!(o.histogram[11].name, "driveable_surface");
        assert_eq!(o.histogram[11].voxels, 20_000);
        assert_eq!(o.histogram[4].voxels, 200);
        assert_eq!(
            o.histogram[17].voxels,
            20 * (OCC3D_NUM_VOXELS as u64 - 1010)
        );
        assert_eq!(o.histogram.iter().map(|c| c.voxels).sum::<u64>(), o.voxels);
        assert!((o.histogram[11].percent - 100.0 * 1000.0 / 640_000.0).abs() < 1e-9);
        assert_eq!(
            (o.mask_lidar_voxels, o.mask_camera_voxels),
            (40_000, 20_000)
        );
        assert!((o.mask_camera_fraction - 1000.0 / 640_000.0).abs() < 1e-12);
        assert_eq!(o.camera_outside_lidar_voxels, 0);

        // The only inconsistency of the clean set: scene-0553 is too short for a window.
        assert_eq!(kinds(&report), [InconsistencyKind::ShortScene]);
        assert!(report.inconsistencies()[0].message.contains("scene-0553"));

        let text = report.to_string();
        println!("{text}");
        assert!(text.contains("v1.0-mini"), "{text}");
        assert!(text.contains("driveable_surface"), "{text}");
        let json = serde_json::to_value(&report).expect("json");
        assert_eq!(json["format"], "nu_scenes");
        assert_eq!(json["versions"][0]["splits"][0]["windows"], 2);
        assert_eq!(
            json["versions"][0]["inconsistencies"][0]["kind"],
            "short_scene"
        );
    }

    #[test]
    fn inspect_nuscenes_reports_broken_files_and_records() {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path();
        let mut tables = write_nuscenes(root);

        // A deleted image, a resized image, a truncated LiDAR file.
        let deleted = image_path(root, &tables, "sd_CAM_BACK_0_3");
        std::fs::remove_file(&deleted).expect("rm");
        let resized = image_path(root, &tables, "sd_CAM_FRONT_1_2");
        RgbImage::new(IMG_W + 1, IMG_H)
            .save(&resized)
            .expect("jpeg");
        let lidar = image_path(root, &tables, "sd_LIDAR_TOP_1_0");
        std::fs::write(&lidar, [0u8; 42]).expect("truncate");
        // ... and one of the right size whose points are all NaN
        let nan_lidar = image_path(root, &tables, "sd_LIDAR_TOP_1_1");
        let nan_points: Vec<u8> = (0..15).flat_map(|_| f32::NAN.to_le_bytes()).collect();
        std::fs::write(&nan_lidar, nan_points).expect("nan");

        // mask_camera outside mask_lidar, a missing and a corrupt labels.npz.
        let mut bad_mask = labels();
        bad_mask.mask_camera[5000..5007].fill(1);
        let bad_mask_path = gt_path(root, "scene-0061", "s0_4");
        bad_mask
            .write(&bad_mask_path, NpzCompression::Deflated)
            .expect("labels");
        let missing_gt = gt_path(root, "scene-0103", "s1_6");
        std::fs::remove_file(&missing_gt).expect("rm");
        let corrupt_gt = gt_path(root, "scene-0103", "s1_5");
        std::fs::write(&corrupt_gt, b"not a zip").expect("corrupt");

        // A repeated timestamp in scene-0103.
        let t2 = tables.sample[8 + 2].timestamp;
        tables.sample[8 + 3].timestamp = t2;
        tables.write(root, MINI).expect("tables");

        let report = inspect(root).expect("inspect");
        let v = nuscenes_version(&report);
        use InconsistencyKind::*;
        let missing = messages_of(&report, MissingFile);
        assert_eq!(missing.len(), 1, "{missing:?}");
        assert!(missing[0].contains("sd_CAM_BACK_0_3"), "{missing:?}");
        assert!(missing[0].ends_with(&deleted.display().to_string()));
        let size = messages_of(&report, ImageSize);
        assert_eq!(size.len(), 1, "{size:?}");
        assert!(size[0].contains("17x8 but sample_data \"sd_CAM_FRONT_1_2\" says 16x8"));
        let lidar_msg = messages_of(&report, LidarSize);
        assert_eq!(lidar_msg.len(), 1);
        assert!(lidar_msg[0].contains("42 bytes"), "{lidar_msg:?}");
        let nan_msg = messages_of(&report, LidarValues);
        assert_eq!(nan_msg.len(), 1, "{nan_msg:?}");
        assert!(
            nan_msg[0].contains("LiDAR point 0 has a non-finite x")
                && nan_msg[0].contains(&nan_lidar.display().to_string()),
            "{nan_msg:?}"
        );
        assert_eq!((v.lidar_files, v.lidar_points), (18, 54));

        let masks = messages_of(&report, MaskCameraOutsideLidar);
        assert_eq!(masks.len(), 1);
        assert!(masks[0].starts_with("7 voxels"), "{masks:?}");
        assert!(masks[0].ends_with(&bad_mask_path.display().to_string()));
        assert_eq!(v.occ3d.camera_outside_lidar_voxels, 7);
        let gone = messages_of(&report, MissingLabels);
        assert_eq!(
            gone,
            [format!(
                "Occ3D ground truth is missing: {}",
                missing_gt.display()
            )]
        );
        let bad = messages_of(&report, BadLabels);
        assert_eq!(bad.len(), 1);
        assert!(bad[0].contains("bad npz container"), "{bad:?}");
        assert!(bad[0].ends_with(&corrupt_gt.display().to_string()));
        assert_eq!(
            (v.occ3d.found, v.occ3d.missing, v.occ3d.unreadable),
            (19, 1, 1)
        );
        assert_eq!(v.occ3d.voxels, 18 * OCC3D_NUM_VOXELS as u64);

        let ts = messages_of(&report, Timestamps);
        assert_eq!(ts.len(), 1, "{ts:?}");
        assert!(
            ts[0].contains("scene-0103") && ts[0].contains("\"s1_3\""),
            "{ts:?}"
        );
        assert_eq!(messages_of(&report, ShortScene).len(), 1);
        assert_eq!(report.inconsistencies().len(), 9, "{:?}", kinds(&report));

        let text = report.to_string();
        println!("{text}");
        assert!(text.contains("v1.0-mini: 9 inconsistencies"), "{text}");
        assert!(text.contains(&deleted.display().to_string()), "{text}");
    }

    #[test]
    fn nuscenes_structural_errors_propagate() {
        let dir = tempfile::tempdir().expect("tempdir");
        write_nuscenes(dir.path());
        std::fs::remove_file(dir.path().join(MINI).join("sample.json")).expect("rm");
        let err = inspect(dir.path()).expect_err("missing table");
        assert!(
            matches!(&err, OccDataError::MissingTable { table, .. } if table == "sample"),
            "{err:?}"
        );
    }
}
