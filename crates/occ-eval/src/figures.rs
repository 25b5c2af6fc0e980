//! Sample figures: one keyframe's camera images beside its top-down occupancy, so a person can
//! check labels, masks and calibration by eye (the `render-gt` command and the demo report).
//!
//! nuScenes layout: the six cameras in two rows (front-left, front, front-right / back-left,
//! back, back-right, as the nuScenes devkit shows them) and, on the right, the Occ3D semantics
//! top-down over the full volume and restricted to `mask_camera` (the voxels the Occ3D metric
//! scores), with a legend. SemanticKITTI: `image_2` above the SSC labels with invalid voxels
//! hidden.
//!
//! Forecast figures ([`forecast_figure`], written by `predict` and the demo report): the
//! current keyframe's six cameras above a table of top-down class maps, one row for the
//! ground truth (when the future labels exist) and one per method, one column per horizon.

use std::path::Path;

use image::RgbImage;
use occ_core::VoxelGridSpec;
use occ_core::classes::KITTI_IGNORE;
use occ_data::kitti::{KittiLayout, KittiSample, VoxelFile, VoxelFrame};
use occ_data::nuscenes::{CAMS_FORECASTOCC, NuScenes};
use occ_data::occ3d::{Occ3dLabels, gt_path, read_semantics};
use occ_data::window::Window;
use occ_data::{OccDataError, Result};

use crate::predictions::{HORIZON_LABELS, NUM_HORIZONS};

use crate::viz::{
    ClassTable, KITTI_CLASSES, OCC3D_CLASSES, classes_present, fit_width, grid_layout, legend,
    titled, top_down,
};

/// Width of one camera tile in a figure (pixels).
const CAMERA_TILE_WIDTH: u32 = 320;

/// A camera image through the same reader as the model's inputs (format, completeness and
/// colour-layout checks of `occ_data::camera_input::decode_image`), so a picture never shows
/// an image that training or `inspect` would refuse.
fn open_rgb(path: &Path) -> Result<RgbImage> {
    occ_data::camera_input::decode_image(path)
}

/// The figure of one nuScenes keyframe with its Occ3D ground truth.
///
/// # Errors
/// Unknown sample token, missing or corrupt images or `labels.npz` (named in the error).
pub fn nuscenes_sample_figure(nusc: &NuScenes, sample_token: &str) -> Result<RgbImage> {
    let sample = nusc.sample(sample_token)?;
    let scene = nusc.scene(&sample.scene_token)?;
    let cameras = camera_grid(nusc, sample_token, CAMERA_TILE_WIDTH)?;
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

/// The six cameras of a keyframe in the devkit's two rows, each `tile_width` wide.
fn camera_grid(nusc: &NuScenes, sample_token: &str, tile_width: u32) -> Result<RgbImage> {
    let mut tiles = Vec::with_capacity(CAMS_FORECASTOCC.len());
    for channel in CAMS_FORECASTOCC {
        let sd = nusc.keyframe(sample_token, channel)?;
        let img = open_rgb(&nusc.file_path(&sd.token)?)?;
        tiles.push(titled(channel, &fit_width(&img, tile_width)));
    }
    Ok(grid_layout(&tiles, 3, 4))
}

/// Pixels per voxel of the forecast figures' top-down maps.
const FORECAST_PX: u32 = 2;

/// One titled top-down map of a forecast figure (`"{name} +{h+1}s"`), marking the classes it
/// shows in `shown`.
fn horizon_tile(
    name: &str,
    h: usize,
    semantics: &[u8],
    mask: Option<&[u8]>,
    grid: &VoxelGridSpec,
    classes: &ClassTable,
    shown: &mut [bool],
) -> RgbImage {
    for (s, p) in shown.iter_mut().zip(classes_present(semantics)) {
        *s |= p;
    }
    titled(
        &format!("{name} {}", HORIZON_LABELS[h]),
        &top_down(semantics, mask, grid, classes, FORECAST_PX),
    )
}

/// The rows of `methods` (one tile per horizon, method after method).
fn method_tiles(
    methods: &[(&str, &[Vec<u8>; NUM_HORIZONS])],
    grid: &VoxelGridSpec,
    classes: &ClassTable,
    shown: &mut [bool],
) -> Vec<RgbImage> {
    methods
        .iter()
        .flat_map(|(name, horizons)| horizons.iter().enumerate().map(move |(h, p)| (name, h, p)))
        .map(|(name, h, pred)| horizon_tile(name, h, pred, None, grid, classes, shown))
        .collect()
}

/// The forecast figure of one window: the current keyframe's cameras, then rows of top-down
/// class maps (forward is up), one column per horizon: `GT` first when all three future
/// `labels.npz` exist under `occ_root` (the test split has none), then each of `methods`
/// (`(name, [+1 s, +2 s, +3 s])` on the Occ3D grid, `[x][y][z]` C order), and a legend of
/// the classes shown.
///
/// # Errors
/// Unknown sample, missing or corrupt images or labels (named in the error).
///
/// # Panics
/// If a method's horizon does not hold 200 x 200 x 16 values.
pub fn forecast_figure(
    nusc: &NuScenes,
    occ_root: &Path,
    window: &Window,
    methods: &[(&str, &[Vec<u8>; NUM_HORIZONS])],
) -> Result<RgbImage> {
    let grid = VoxelGridSpec::OCC3D;
    let mut tiles = Vec::new();
    let mut shown = vec![false; 256];
    let gt_paths = window.gt_paths(occ_root);
    if gt_paths[1..].iter().all(|p| p.is_file()) {
        for (h, path) in gt_paths[1..].iter().enumerate() {
            let gt = read_semantics(path)?;
            let tile = horizon_tile("GT", h, &gt, None, &grid, &OCC3D_CLASSES, &mut shown);
            tiles.push(tile);
        }
    }
    tiles.extend(method_tiles(methods, &grid, &OCC3D_CLASSES, &mut shown));
    let maps = grid_layout(&tiles, NUM_HORIZONS, 4);
    let key = legend(&OCC3D_CLASSES, &shown);
    let cameras = camera_grid(
        nusc,
        &window.current,
        (maps.width() / 3).saturating_sub(8).max(64),
    )?;
    let body = grid_layout(&[cameras, grid_layout(&[maps, key], 2, 0)], 1, 0);
    let title = format!(
        "{} | sample {} | cameras at t, maps at +1/+2/+3 s (forward is up)",
        window.scene_name, window.current
    );
    Ok(titled(&title, &body))
}

/// The forecast figure of one SemanticKITTI sample: the current `image_2`, then rows of
/// top-down class maps (forward is up), one column per horizon: `GT` (the targets' SSC labels,
/// invalid voxels hidden) when all three `.label` files exist, then each of `methods` (on the
/// 256x256x32 grid, `[x][y][z]` C order), and a legend.
///
/// # Errors
/// Missing or corrupt image or voxel files (named in the error).
///
/// # Panics
/// If a method's horizon does not hold 256 x 256 x 32 values.
pub fn kitti_forecast_figure(
    layout: &KittiLayout,
    sample: &KittiSample,
    methods: &[(&str, &[Vec<u8>; NUM_HORIZONS])],
) -> Result<RgbImage> {
    let grid = VoxelGridSpec::KITTI;
    let mut tiles = Vec::new();
    let mut shown = vec![false; 256];
    let seq = sample.sequence;
    let labelled = |f: u32| layout.voxel_path(seq, f, VoxelFile::Label).is_file();
    if sample.target_frames.iter().all(|&f| labelled(f)) {
        for (h, &f) in sample.target_frames.iter().enumerate() {
            let target = layout.read_ssc_target(seq, f)?;
            let observed: Vec<u8> = target
                .iter()
                .map(|&c| u8::from(c != KITTI_IGNORE))
                .collect();
            let tile = horizon_tile(
                "GT",
                h,
                &target,
                Some(&observed),
                &grid,
                &KITTI_CLASSES,
                &mut shown,
            );
            tiles.push(tile);
        }
    }
    tiles.extend(method_tiles(methods, &grid, &KITTI_CLASSES, &mut shown));
    let maps = grid_layout(&tiles, NUM_HORIZONS, 4);
    let key = legend(&KITTI_CLASSES, &shown);
    let image = open_rgb(&layout.image_path(seq, sample.frame))?;
    let camera = titled("image_2 at t", &fit_width(&image, maps.width().max(64)));
    let body = grid_layout(&[camera, grid_layout(&[maps, key], 2, 0)], 1, 0);
    let title = format!(
        "sequence {seq:02} | frame {:06} | maps at +1/+2/+3 s (forward is up)",
        sample.frame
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
