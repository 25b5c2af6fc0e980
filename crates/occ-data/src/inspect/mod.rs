//! `forecastocc inspect DIR`: what a dataset folder holds, and every inconsistency found in it.
//!
//! [`inspect`] detects the format (data-formats.md §1.1, §3.1):
//! - **nuScenes** when `DIR/v1.0-mini/`, `DIR/v1.0-trainval/` or `DIR/v1.0-test/` exists; each
//!   version folder found is loaded with [`NuScenes::load`] and reported on its own, with the
//!   Occ3D-nuScenes ground truth expected at `DIR/gts/<scene>/<sample>/labels.npz` (§2.1);
//! - **SemanticKITTI** when `DIR/sequences/` or `DIR/dataset/sequences/` exists (§3.1).
//!
//! Structural problems that make a release unusable (a missing table, a dangling token) are
//! the loader's [`OccDataError`]s and propagate. Everything else — a missing or unreadable
//! file, a size that disagrees with its record, a scene too short for a forecasting window —
//! is collected as an [`Inconsistency`] naming the file or record, so one run lists them all.
//!
//! Counting rules:
//! - nuScenes windows are the official dataset's ([`build_windows`], official-spec.md §8.2);
//!   the Occ3D histogram covers the full volume of every readable `labels.npz`, and the mask
//!   fractions are the share of those voxels with `mask_lidar` / `mask_camera` set. Missing
//!   labels are not reported for `v1.0-test` (Occ3D publishes no test ground truth).
//! - SemanticKITTI frames are the `image_2/<FFFFFF>.png` files; labelled frames those with
//!   `voxels/<FFFFFF>.label`; samples the forecasting windows of [`kitti_samples`]. The SSC
//!   histogram partitions every voxel of every readable `.label`: a voxel set in `.invalid` is
//!   counted as *invalid*, otherwise its raw id goes through the official SSC remap and lands in
//!   a class or in *ignore* (255, which includes raw 1/52/99 and unknown ids).

mod display;
mod kitti;
mod nuscenes;
mod report;

use std::path::Path;

pub use report::{
    ChannelCounts, ClassCount, DatasetReport, ImageSizeCount, Inconsistency, InconsistencyKind,
    KittiReport, KittiSequenceReport, KittiSplitCounts, NuScenesReport, NuScenesSplitCounts,
    NuScenesVersionReport, Occ3dSummary, SceneSummary,
};

use kitti::inspect_kitti;
use nuscenes::inspect_nuscenes;

use crate::kitti::KittiLayout;
use crate::nuscenes::Version;
use crate::{OccDataError, Result};
#[cfg(doc)]
use crate::{kitti::kitti_samples, nuscenes::NuScenes, window::build_windows};

/// Inspects a dataset folder: a nuScenes dataroot (if any `v1.0-mini/`, `v1.0-trainval/` or
/// `v1.0-test/` folder exists; every one found is reported) or a SemanticKITTI root
/// (`sequences/` or `dataset/sequences/`). Reads every label file in parallel.
///
/// # Errors
/// [`OccDataError::Invalid`] naming `dir` when it is neither; for nuScenes, the loader's errors
/// ([`OccDataError::MissingTable`], [`OccDataError::DanglingToken`], malformed JSON, ...); for
/// SemanticKITTI, an [`OccDataError::Io`] when `sequences/` cannot be listed. Problems with
/// individual files are [`Inconsistency`]s in the report, not errors.
pub fn inspect(dir: &Path) -> Result<DatasetReport> {
    let versions: Vec<Version> = Version::ALL
        .into_iter()
        .filter(|v| dir.join(v.as_str()).is_dir())
        .collect();
    if !versions.is_empty() {
        return inspect_nuscenes(dir, &versions).map(DatasetReport::NuScenes);
    }
    if dir.join("sequences").is_dir() || dir.join("dataset").join("sequences").is_dir() {
        let layout = KittiLayout::discover(dir)?;
        return inspect_kitti(&layout).map(DatasetReport::SemanticKitti);
    }
    if std::fs::symlink_metadata(dir).is_ok() {
        // a file, or a link that does not resolve, says so
        crate::places::input_dir(dir, "the dataset folder")?;
    }
    let reason = if dir.is_dir() {
        "not a dataset folder: found no nuScenes version folder (v1.0-mini/, v1.0-trainval/, \
         v1.0-test/) and no SemanticKITTI sequences/ or dataset/sequences/ folder"
    } else {
        "no such folder (expected a nuScenes dataroot or a SemanticKITTI root)"
    };
    Err(OccDataError::invalid(dir, reason))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitti::{write_poses, write_times};
    use crate::npz::NpzCompression;
    use crate::nuscenes::testdata::{SceneSpec, tiny_tables};
    use crate::nuscenes::{NuScenesTables, write_lidar_points};
    use crate::occ3d::{Occ3dLabels, gt_path};
    use glam::DMat4;
    use image::RgbImage;
    use std::path::PathBuf;

    pub(super) const MINI: &str = "v1.0-mini";
    pub(super) const IMG_W: u32 = 16;
    pub(super) const IMG_H: u32 = 8;

    pub(super) fn kinds(report: &DatasetReport) -> Vec<InconsistencyKind> {
        report.inconsistencies().iter().map(|i| i.kind).collect()
    }

    pub(super) fn messages_of(report: &DatasetReport, kind: InconsistencyKind) -> Vec<String> {
        report
            .inconsistencies()
            .iter()
            .filter(|i| i.kind == kind)
            .map(|i| i.message.clone())
            .collect()
    }

    /// Labels with 1,000 driveable_surface and 10 car voxels, mask_lidar on the first 2,000
    /// voxels and mask_camera on the first 1,000.
    pub(super) fn labels() -> Occ3dLabels {
        let mut l = Occ3dLabels::free();
        l.semantics[..1000].fill(11);
        l.semantics[1000..1010].fill(4);
        l.mask_lidar[..2000].fill(1);
        l.mask_camera[..1000].fill(1);
        l
    }

    /// A complete mini release: scene-0061 (train, 8 keyframes), scene-0103 (val, 7) and
    /// scene-0553 (train, 5), every file present and consistent.
    pub(super) fn write_nuscenes(root: &Path) -> NuScenesTables {
        let mut tables = tiny_tables(&[
            SceneSpec {
                name: "scene-0061",
                num_samples: 8,
            },
            SceneSpec {
                name: "scene-0103",
                num_samples: 7,
            },
            SceneSpec {
                name: "scene-0553",
                num_samples: 5,
            },
        ]);
        for sd in &mut tables.sample_data {
            if sd.fileformat == "jpg" {
                (sd.width, sd.height) = (IMG_W, IMG_H);
            }
        }
        tables.write(root, MINI).expect("tables");
        for sd in &tables.sample_data {
            let path = root.join(&sd.filename);
            if sd.fileformat == "jpg" {
                std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
                RgbImage::new(IMG_W, IMG_H).save(&path).expect("jpeg");
            } else {
                write_lidar_points(&path, &[[1.0, 2.0, 3.0, 4.0, 5.0]; 3]).expect("lidar");
            }
        }
        let l = labels();
        for s in &tables.sample {
            let scene = tables
                .scene
                .iter()
                .find(|sc| sc.token == s.scene_token)
                .expect("scene");
            l.write(gt_path(root, &scene.name, &s.token), NpzCompression::Stored)
                .expect("labels");
        }
        tables
    }

    pub(super) fn image_path(root: &Path, tables: &NuScenesTables, token: &str) -> PathBuf {
        let sd = tables
            .sample_data
            .iter()
            .find(|sd| sd.token == token)
            .expect("sample_data");
        root.join(&sd.filename)
    }

    pub(super) fn write_images(layout: &KittiLayout, sequence: u32, frames: u32, size: (u32, u32)) {
        for f in 0..frames {
            let path = layout.image_path(sequence, f);
            std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
            RgbImage::new(size.0, size.1).save(&path).expect("png");
        }
    }

    pub(super) fn write_pose_files(
        layout: &KittiLayout,
        sequence: u32,
        poses: usize,
        times: usize,
    ) {
        write_poses(layout.poses_path(sequence), &vec![DMat4::IDENTITY; poses]).expect("poses");
        let t: Vec<f64> = (0..times).map(|i| i as f64 * 0.1).collect();
        write_times(layout.times_path(sequence), &t).expect("times");
    }

    // See: inspect read only image headers, so a truncated JPEG passed as consistent.
    #[test]
    fn inspect_decodes_every_image_and_reports_truncated_or_mislabelled_ones() {
        let dir = tempfile::tempdir().expect("tempdir");
        let root = dir.path();
        let tables = write_nuscenes(root);
        let truncated = image_path(root, &tables, "sd_CAM_FRONT_0_2");
        let bytes = std::fs::read(&truncated).expect("read");
        std::fs::write(&truncated, &bytes[..bytes.len() - 2]).expect("truncate");
        assert_eq!(
            image::image_dimensions(&truncated).expect("the header is intact"),
            (IMG_W, IMG_H)
        );
        let png = image_path(root, &tables, "sd_CAM_BACK_1_1");
        RgbImage::new(IMG_W, IMG_H)
            .save_with_format(&png, image::ImageFormat::Png)
            .expect("png");
        let report = inspect(root).expect("inspect");
        let bad = messages_of(&report, InconsistencyKind::UnreadableFile);
        assert_eq!(bad.len(), 2, "{bad:?}");
        let cut = bad
            .iter()
            .find(|m| m.contains("sd_CAM_FRONT_0_2"))
            .expect("truncated reported");
        assert!(cut.contains("truncated"), "{cut}");
        assert!(cut.contains(&truncated.display().to_string()), "{cut}");
        let mislabelled = bad
            .iter()
            .find(|m| m.contains("sd_CAM_BACK_1_1"))
            .expect("png reported");
        assert!(
            mislabelled.contains("says Jpeg but the content is Png"),
            "{mislabelled}"
        );

        // SemanticKITTI: a truncated image_2 PNG.
        let dir = tempfile::tempdir().expect("tempdir");
        let layout = KittiLayout::new(dir.path());
        write_images(&layout, 8, 6, (8, 4));
        write_pose_files(&layout, 8, 6, 6);
        let frame = layout.image_path(8, 3);
        let bytes = std::fs::read(&frame).expect("read");
        std::fs::write(&frame, &bytes[..bytes.len() - 16]).expect("truncate");
        let report = inspect(dir.path()).expect("inspect");
        let bad = messages_of(&report, InconsistencyKind::UnreadableFile);
        assert_eq!(bad.len(), 1, "{bad:?}");
        assert!(bad[0].contains(&frame.display().to_string()), "{bad:?}");
    }

    #[test]
    fn unknown_folder_is_an_invalid_error_naming_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::create_dir(dir.path().join("v1.0-other")).expect("mkdir");
        let err = inspect(dir.path()).expect_err("unknown");
        match &err {
            OccDataError::Invalid { path, reason } => {
                assert_eq!(path, dir.path());
                assert!(reason.contains("v1.0-mini/") && reason.contains("sequences/"));
            }
            other => panic!("wrong variant {other:?}"),
        }
        assert!(err.to_string().ends_with(&dir.path().display().to_string()));
        let missing = dir.path().join("nope");
        assert!(matches!(
            inspect(&missing),
            Err(OccDataError::Invalid { path, .. }) if path == missing
        ));
    }
}
