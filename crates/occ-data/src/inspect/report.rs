//! The report [`inspect`] returns: per nuScenes version or SemanticKITTI root, the counts,
//! class histograms and every [`Inconsistency`] found (serialised as `--json` prints it).

use std::path::PathBuf;

use serde::Serialize;

#[cfg(doc)]
use super::inspect;
#[cfg(doc)]
use crate::kitti::kitti_samples;

/// What [`inspect`] found.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "format", rename_all = "snake_case")]
pub enum DatasetReport {
    /// A nuScenes dataroot (with Occ3D-nuScenes ground truth, if any).
    NuScenes(NuScenesReport),
    /// A SemanticKITTI root.
    SemanticKitti(KittiReport),
}

impl DatasetReport {
    /// Every inconsistency of the report (all nuScenes versions together).
    pub fn inconsistencies(&self) -> Vec<&Inconsistency> {
        match self {
            DatasetReport::NuScenes(r) => {
                r.versions.iter().flat_map(|v| &v.inconsistencies).collect()
            }
            DatasetReport::SemanticKitti(r) => r.inconsistencies.iter().collect(),
        }
    }
}

/// The kind of an [`Inconsistency`] (the text summary groups by kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum InconsistencyKind {
    /// A camera/LiDAR file, an `image_2/` or `voxels/` folder, `poses.txt` or `times.txt` is
    /// missing.
    MissingFile,
    /// A file exists but cannot be read, decoded or parsed: a truncated or corrupt image
    /// (every image is decoded in full), an image whose extension and content disagree, a
    /// malformed text file (the error text is included).
    UnreadableFile,
    /// An image whose size differs from its record, or from the rest of its sequence.
    ImageSize,
    /// A LIDAR_TOP file whose size is not a multiple of 20 bytes.
    LidarSize,
    /// A LIDAR_TOP file holding a NaN or infinite value.
    LidarValues,
    /// A keyframe without its Occ3D `labels.npz`.
    MissingLabels,
    /// A `labels.npz` that does not read as Occ3D ground truth.
    BadLabels,
    /// A `labels.npz` whose `mask_camera` is set where `mask_lidar` is not.
    MaskCameraOutsideLidar,
    /// A scene with fewer keyframes than one forecasting window needs.
    ShortScene,
    /// Keyframe timestamps that do not increase along a scene.
    Timestamps,
    /// A scene whose sample chain or `nbr_samples` disagrees with its samples.
    SceneRecord,
    /// `poses.txt` / `times.txt` with a line count other than the number of images.
    FrameCount,
    /// A labelled frame lacking one of `.bin`, `.label`, `.invalid`, `.occluded`.
    MissingVoxelFile,
    /// A `voxels/` file whose size is not that of the 256x256x32 grid (bit-packed, or two
    /// bytes per voxel for `.label`).
    VoxelFileSize,
    /// A `.label` holding raw ids that `learning_map` does not know.
    UnknownRawId,
}

impl InconsistencyKind {
    /// A short human-readable name.
    pub fn label(self) -> &'static str {
        match self {
            InconsistencyKind::MissingFile => "missing file",
            InconsistencyKind::UnreadableFile => "unreadable file",
            InconsistencyKind::ImageSize => "image size",
            InconsistencyKind::LidarSize => "LiDAR file size",
            InconsistencyKind::LidarValues => "non-finite LiDAR values",
            InconsistencyKind::MissingLabels => "missing labels.npz",
            InconsistencyKind::BadLabels => "unreadable labels.npz",
            InconsistencyKind::MaskCameraOutsideLidar => "mask_camera not within mask_lidar",
            InconsistencyKind::ShortScene => "scene too short for a window",
            InconsistencyKind::Timestamps => "non-increasing timestamps",
            InconsistencyKind::SceneRecord => "scene record",
            InconsistencyKind::FrameCount => "poses/times line count",
            InconsistencyKind::MissingVoxelFile => "missing voxel file",
            InconsistencyKind::VoxelFileSize => "voxel file size",
            InconsistencyKind::UnknownRawId => "raw id not in learning_map",
        }
    }
}

/// One problem found in the data, with a message naming the file (last) or record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Inconsistency {
    /// What kind of problem.
    pub kind: InconsistencyKind,
    /// Human-readable description.
    pub message: String,
}

impl Inconsistency {
    pub(super) fn new(kind: InconsistencyKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

/// Voxels of one class in a histogram.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassCount {
    /// Class id.
    pub id: u8,
    /// Class name.
    pub name: &'static str,
    /// Number of voxels.
    pub voxels: u64,
    /// Share of all voxels counted, in percent.
    pub percent: f64,
}

pub(super) fn histogram(counts: &[u64], names: &[&'static str], total: u64) -> Vec<ClassCount> {
    counts
        .iter()
        .zip(names)
        .enumerate()
        .map(|(id, (&voxels, &name))| ClassCount {
            id: u8::try_from(id).unwrap_or(u8::MAX),
            name,
            voxels,
            percent: percent(voxels, total),
        })
        .collect()
}

pub(super) fn percent(part: u64, total: u64) -> f64 {
    if total == 0 {
        0.0
    } else {
        100.0 * part as f64 / total as f64
    }
}

/// A nuScenes dataroot: one report per version folder found.
#[derive(Debug, Clone, Serialize)]
pub struct NuScenesReport {
    /// The dataroot (parent of the version folders).
    #[serde(with = "occ_core::path_serde")]
    pub dataroot: PathBuf,
    /// One report per version folder, in the order trainval, mini, test.
    pub versions: Vec<NuScenesVersionReport>,
}

/// One nuScenes release (`<dataroot>/<version>/`) and its Occ3D ground truth.
#[derive(Debug, Clone, Serialize)]
pub struct NuScenesVersionReport {
    /// `v1.0-mini`, `v1.0-trainval` or `v1.0-test`.
    pub version: String,
    /// Scenes in file order.
    pub scenes: Vec<SceneSummary>,
    /// Scenes, keyframes and official windows per split (train, val, test).
    pub splits: Vec<NuScenesSplitCounts>,
    /// Keyframe samples in all.
    pub keyframes: usize,
    /// Official forecasting windows in all splits.
    pub windows: usize,
    /// sample_data records in all.
    pub sample_data: usize,
    /// sample_data records per channel, sorted by channel name.
    pub channels: Vec<ChannelCounts>,
    /// LiDAR files present with a valid size.
    pub lidar_files: usize,
    /// Points in those files (size / 20 bytes).
    pub lidar_points: u64,
    /// The Occ3D-nuScenes ground truth of the keyframes.
    pub occ3d: Occ3dSummary,
    /// Everything inconsistent, in discovery order.
    pub inconsistencies: Vec<Inconsistency>,
}

/// One scene of a release.
#[derive(Debug, Clone, Serialize)]
pub struct SceneSummary {
    /// Scene name (decides the split).
    pub name: String,
    /// Scene token.
    pub token: String,
    /// `train`, `val` or `test` (mmdet3d converter rule).
    pub split: &'static str,
    /// Keyframe samples of the scene.
    pub keyframes: usize,
}

/// Counts of one nuScenes split.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct NuScenesSplitCounts {
    /// `train`, `val` or `test`.
    pub split: &'static str,
    /// Scenes in the split.
    pub scenes: usize,
    /// Keyframe samples in the split.
    pub keyframes: usize,
    /// Official forecasting windows of the split.
    pub windows: usize,
}

/// sample_data records of one channel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelCounts {
    /// Channel, e.g. `CAM_FRONT`.
    pub channel: String,
    /// Keyframe files.
    pub keyframes: usize,
    /// Non-keyframe files (sweeps).
    pub sweeps: usize,
}

/// The Occ3D `labels.npz` of a release's keyframes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Occ3dSummary {
    /// Keyframes whose `labels.npz` exists.
    pub found: usize,
    /// Keyframes without one.
    pub missing: usize,
    /// Files that exist but do not read as Occ3D ground truth.
    pub unreadable: usize,
    /// Voxels of the readable files (`200·200·16` each).
    pub voxels: u64,
    /// Semantic classes 0..=17 over those voxels.
    pub histogram: Vec<ClassCount>,
    /// Voxels with `mask_lidar` set.
    pub mask_lidar_voxels: u64,
    /// Voxels with `mask_camera` set.
    pub mask_camera_voxels: u64,
    /// Share of voxels with `mask_lidar` set (0..1).
    pub mask_lidar_fraction: f64,
    /// Share of voxels with `mask_camera` set (0..1).
    pub mask_camera_fraction: f64,
    /// Voxels with `mask_camera` set but `mask_lidar` not (0 in real data).
    pub camera_outside_lidar_voxels: u64,
}

/// A SemanticKITTI root.
#[derive(Debug, Clone, Serialize)]
pub struct KittiReport {
    /// The folder containing `sequences/`.
    #[serde(with = "occ_core::path_serde")]
    pub root: PathBuf,
    /// Sequences found, ascending.
    pub sequences: Vec<KittiSequenceReport>,
    /// Counts per official split (train, val, test; plus `none` for sequences beyond 21).
    pub splits: Vec<KittiSplitCounts>,
    /// Labelled frames whose `.label` could be read (the histogram's frames).
    pub histogram_frames: usize,
    /// Voxels of those frames (`256·256·32` each).
    pub voxels: u64,
    /// SSC classes 0..=19 over the valid voxels (see the module doc).
    pub histogram: Vec<ClassCount>,
    /// Valid voxels whose raw id maps to ignore (255).
    pub ignore_voxels: u64,
    /// Share of all voxels that are ignore, in percent.
    pub ignore_percent: f64,
    /// Voxels set in `.invalid`.
    pub invalid_voxels: u64,
    /// Share of all voxels that are invalid, in percent.
    pub invalid_percent: f64,
    /// Everything inconsistent, in discovery order.
    pub inconsistencies: Vec<Inconsistency>,
}

/// One sequence.
#[derive(Debug, Clone, Serialize)]
pub struct KittiSequenceReport {
    /// Sequence number.
    pub sequence: u32,
    /// Folder name, e.g. `08`.
    pub name: String,
    /// `train`, `val`, `test`, or `none` beyond 21.
    pub split: &'static str,
    /// `image_2/<FFFFFF>.png` files.
    pub frames: usize,
    /// Frames with `voxels/<FFFFFF>.label`.
    pub labelled_frames: usize,
    /// Forecasting samples ([`kitti_samples`]).
    pub samples: usize,
    /// Poses in `poses.txt` (`None` when missing or unreadable).
    pub poses: Option<usize>,
    /// Times in `times.txt` (`None` when missing or unreadable).
    pub times: Option<usize>,
    /// Readable `velodyne/<FFFFFF>.bin` scans of the labelled frames (`None`: no `velodyne/`
    /// folder; training then needs `--no-depth`).
    pub velodyne_scans: Option<usize>,
    /// Distinct image sizes with their image counts, ascending by size.
    pub image_sizes: Vec<ImageSizeCount>,
}

/// Images of one size.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ImageSizeCount {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Number of images of that size.
    pub images: usize,
}

/// Counts of one SemanticKITTI split.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct KittiSplitCounts {
    /// `train`, `val`, `test` or `none`.
    pub split: &'static str,
    /// Sequences found in the split.
    pub sequences: usize,
    /// Image frames.
    pub frames: usize,
    /// Labelled frames.
    pub labelled_frames: usize,
    /// Forecasting samples.
    pub samples: usize,
}
