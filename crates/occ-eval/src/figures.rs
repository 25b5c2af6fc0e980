//! Sample figures: one keyframe's camera images beside its top-down occupancy, so a person can
//! check labels, masks and calibration by eye (the `render-gt` command and the demo report).
//!
//! nuScenes layout: the six cameras in two rows (front-left, front, front-right / back-left,
//! back, back-right, as the nuScenes devkit shows them) and, on the right, the Occ3D semantics
//! top-down over the full volume and restricted to `mask_camera` (the voxels the Occ3D metric
//! scores), with a legend. SemanticKITTI: `image_2` above the SSC labels with invalid voxels
//! hidden.

use std::path::Path;

use image::RgbImage;
use occ_core::VoxelGridSpec;
use occ_data::kitti::{KittiLayout, VoxelFile, VoxelFrame};
use occ_data::nuscenes::{CAMS_FORECASTOCC, NuScenes};
use occ_data::occ3d::{Occ3dLabels, gt_path};
use occ_data::{OccDataError, Result};

use crate::viz::{
    KITTI_CLASSES, OCC3D_CLASSES, classes_present, fit_width, grid_layout, legend, titled, top_down,
};

/// Width of one camera tile in a figure (pixels).
const CAMERA_TILE_WIDTH: u32 = 320;

fn open_rgb(path: &Path) -> Result<RgbImage> {
    image::open(path)
        .map(|img| img.to_rgb8())
        .map_err(|source| OccDataError::Image {
            path: path.to_owned(),
            source,
        })
}

/// The figure of one nuScenes keyframe with its Occ3D ground truth.
///
/// # Errors
/// Unknown sample token, missing or corrupt images or `labels.npz` (named in the error).
pub fn nuscenes_sample_figure(nusc: &NuScenes, sample_token: &str) -> Result<RgbImage> {
    let sample = nusc.sample(sample_token)?;
    let scene = nusc.scene(&sample.scene_token)?;
    let mut tiles = Vec::with_capacity(CAMS_FORECASTOCC.len());
    for channel in CAMS_FORECASTOCC {
        let sd = nusc.keyframe(sample_token, channel)?;
        let img = open_rgb(&nusc.file_path(&sd.token)?)?;
        tiles.push(titled(channel, &fit_width(&img, CAMERA_TILE_WIDTH)));
    }
    let cameras = grid_layout(&tiles, 3, 4);
    let labels_path = gt_path(nusc.dataroot(), &scene.name, sample_token);
    let labels = Occ3dLabels::read(&labels_path)?;
    let grid = VoxelGridSpec::OCC3D;
    let px = (cameras.height() / 200).clamp(1, 3);
    let full = titled(
        "Occ3D semantics",
        &top_down(&labels.semantics, None, &grid, &OCC3D_CLASSES, px),
    );
    let masked = titled(
        "mask_camera",
        &top_down(
            &labels.semantics,
            Some(&labels.mask_camera),
            &grid,
            &OCC3D_CLASSES,
            px,
        ),
    );
    let key = legend(&OCC3D_CLASSES, &classes_present(&labels.semantics));
    let body = grid_layout(&[cameras, full, masked, key], 4, 4);
    let title = format!(
        "{} | sample {} | t = {} us",
        scene.name, sample_token, sample.timestamp
    );
    Ok(titled(&title, &body))
}

/// The figure of one SemanticKITTI labelled frame.
///
/// # Errors
/// Missing or corrupt image or voxel files (named in the error).
pub fn kitti_frame_figure(layout: &KittiLayout, sequence: u32, frame: u32) -> Result<RgbImage> {
    let image = open_rgb(&layout.image_path(sequence, frame))?;
    let voxels = VoxelFrame::read(layout.voxels_dir(sequence), frame)?;
    let target = voxels.ssc_target().ok_or_else(|| {
        OccDataError::invalid(
            layout.voxel_path(sequence, frame, VoxelFile::Label),
            "no .label file for this frame",
        )
    })?;
    let grid = VoxelGridSpec::KITTI;
    let labels = titled(
        "SSC labels (invalid hidden)",
        &top_down(&target, None, &grid, &KITTI_CLASSES, 2),
    );
    let key = legend(&KITTI_CLASSES, &classes_present(&target));
    let camera = titled("image_2", &fit_width(&image, 2 * labels.width()));
    let body = grid_layout(&[camera], 1, 4);
    let lower = grid_layout(&[labels, key], 2, 4);
    let title = format!("sequence {sequence:02} | frame {frame:06}");
    Ok(titled(&title, &grid_layout(&[body, lower], 1, 0)))
}

/// Saves a figure as PNG, atomically.
///
/// # Errors
/// Encoding or I/O errors naming the file.
pub fn save_png(image: &RgbImage, path: &Path) -> Result<()> {
    occ_data::atomic::write_png(path, image)
}
