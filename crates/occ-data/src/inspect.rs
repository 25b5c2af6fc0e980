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

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::{self, Write as _};
use std::io::ErrorKind;
use std::path::{Path, PathBuf};

use occ_core::classes::{
    KITTI_CLASS_NAMES, KITTI_IGNORE, KITTI_LEARNING_MAP, KITTI_NUM_CLASSES, OCC3D_CLASS_NAMES,
    OCC3D_NUM_CLASSES, kitti_ssc_lut,
};
use rayon::prelude::*;
use serde::Serialize;

use crate::camera_input::decode_image;
use crate::error::error_chain;
use crate::kitti::{
    KITTI_NUM_VOXELS, KittiCalib, KittiLayout, KittiSplit, VoxelFile, frame_name, kitti_samples,
    read_bits, read_label, read_poses, read_times, sequence_name,
};
use crate::nuscenes::{NuScenes, Sample, SampleData, Scene, Split, Version, split_of};
use crate::occ3d::{OCC3D_NUM_VOXELS, Occ3dLabels, gt_path};
use crate::window::{FUTURE_OFFSETS, build_windows};
use crate::{OccDataError, Result};

/// Keyframes a scene needs for one official forecasting window (current + 6 ahead).
const MIN_WINDOW_KEYFRAMES: usize = FUTURE_OFFSETS[FUTURE_OFFSETS.len() - 1] + 1;
/// Bytes per LIDAR_TOP point (5 little-endian f32, data-formats.md §1.5).
const LIDAR_POINT_BYTES: u64 = 20;
/// Inconsistencies of one kind that the text summary lists before eliding the rest.
const MAX_LISTED_PER_KIND: usize = 20;
/// Scenes listed one by one in the text summary (a trainval release has 850).
const MAX_LISTED_SCENES: usize = 20;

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
            InconsistencyKind::MissingLabels => "missing labels.npz",
            InconsistencyKind::BadLabels => "unreadable labels.npz",
            InconsistencyKind::MaskCameraOutsideLidar => "mask_camera not within mask_lidar",
            InconsistencyKind::ShortScene => "scene too short for a window",
            InconsistencyKind::Timestamps => "non-increasing timestamps",
            InconsistencyKind::SceneRecord => "scene record",
            InconsistencyKind::FrameCount => "poses/times line count",
            InconsistencyKind::MissingVoxelFile => "missing voxel file",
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
    fn new(kind: InconsistencyKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            message: message.into(),
        }
    }
}

impl fmt::Display for Inconsistency {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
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

fn histogram(counts: &[u64], names: &[&'static str], total: u64) -> Vec<ClassCount> {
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

fn percent(part: u64, total: u64) -> f64 {
    if total == 0 {
        0.0
    } else {
        100.0 * part as f64 / total as f64
    }
}

// ---------------------------------------------------------------------------------------------
// nuScenes

/// A nuScenes dataroot: one report per version folder found.
#[derive(Debug, Clone, Serialize)]
pub struct NuScenesReport {
    /// The dataroot (parent of the version folders).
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

/// Inspects a nuScenes dataroot holding the given version folders.
fn inspect_nuscenes(dataroot: &Path, versions: &[Version]) -> Result<NuScenesReport> {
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
            windows: build_windows(&nusc, split)?.len(),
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

// ---------------------------------------------------------------------------------------------
// SemanticKITTI

/// A SemanticKITTI root.
#[derive(Debug, Clone, Serialize)]
pub struct KittiReport {
    /// The folder containing `sequences/`.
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

fn kitti_split_name(split: Option<KittiSplit>) -> &'static str {
    match split {
        Some(KittiSplit::Train) => "train",
        Some(KittiSplit::Val) => "val",
        Some(KittiSplit::Test) => "test",
        None => "none",
    }
}

/// The frames with a six-digit `<FFFFFF>.<ext>` file in `dir`, ascending.
fn list_frames(dir: &Path, ext: &str) -> std::io::Result<Vec<u32>> {
    let mut frames = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let name = entry?.file_name();
        let Some(stem) = name
            .to_str()
            .and_then(|n| n.strip_suffix(ext))
            .and_then(|n| n.strip_suffix('.'))
        else {
            continue;
        };
        if stem.len() == 6
            && stem.bytes().all(|b| b.is_ascii_digit())
            && let Ok(frame) = stem.parse()
        {
            frames.push(frame);
        }
    }
    frames.sort_unstable();
    Ok(frames)
}

fn list_sequences(layout: &KittiLayout) -> Result<Vec<u32>> {
    let dir = layout.root().join("sequences");
    let entries = std::fs::read_dir(&dir).map_err(|e| OccDataError::io(&dir, e))?;
    let mut sequences = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| OccDataError::io(&dir, e))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        match name.parse::<u32>() {
            Ok(sequence) if entry.path().is_dir() && sequence_name(sequence) == name => {
                sequences.push(sequence);
            }
            _ => log::debug!("skipping {}: not a sequence folder", entry.path().display()),
        }
    }
    sequences.sort_unstable();
    Ok(sequences)
}

/// A labelled frame whose `.label` (and `.invalid`, if present) the histogram reads.
#[derive(Debug, Clone, Copy)]
struct LabelJob {
    sequence: u32,
    frame: u32,
    has_invalid: bool,
}

#[derive(Default)]
struct FrameStats {
    classes: [u64; KITTI_NUM_CLASSES],
    ignore: u64,
    invalid: u64,
    unknown: BTreeMap<u16, u64>,
}

fn inspect_kitti(layout: &KittiLayout) -> Result<KittiReport> {
    let sequences = list_sequences(layout)?;
    log::info!(
        "inspecting {} SemanticKITTI sequences in {}",
        sequences.len(),
        layout.root().display()
    );
    let mut issues = Vec::new();
    let mut jobs = Vec::new();
    let reports: Vec<KittiSequenceReport> = sequences
        .iter()
        .map(|&s| inspect_sequence(layout, s, &mut issues, &mut jobs))
        .collect();

    let mut splits = Vec::new();
    for split in [
        Some(KittiSplit::Train),
        Some(KittiSplit::Val),
        Some(KittiSplit::Test),
        None,
    ] {
        let name = kitti_split_name(split);
        let of_split: Vec<_> = reports.iter().filter(|r| r.split == name).collect();
        if split.is_none() && of_split.is_empty() {
            continue;
        }
        splits.push(KittiSplitCounts {
            split: name,
            sequences: of_split.len(),
            frames: of_split.iter().map(|r| r.frames).sum(),
            labelled_frames: of_split.iter().map(|r| r.labelled_frames).sum(),
            samples: of_split.iter().map(|r| r.samples).sum(),
        });
    }

    log::info!("reading {} labelled frames", jobs.len());
    let lut = kitti_ssc_lut();
    let mut known = vec![false; usize::from(u16::MAX) + 1];
    for (raw, _) in KITTI_LEARNING_MAP {
        known[usize::from(raw)] = true;
    }
    let outcomes: Vec<_> = jobs
        .par_iter()
        .map(|job| frame_stats(layout, *job, &lut, &known))
        .collect();
    let mut total = FrameStats::default();
    let mut frames_read = 0usize;
    for (job, outcome) in jobs.iter().zip(outcomes) {
        let stats = match outcome {
            Ok(stats) => stats,
            Err(issue) => {
                issues.push(issue);
                continue;
            }
        };
        frames_read += 1;
        for (t, n) in total.classes.iter_mut().zip(stats.classes) {
            *t += n;
        }
        total.ignore += stats.ignore;
        total.invalid += stats.invalid;
        if !stats.unknown.is_empty() {
            let ids: Vec<String> = stats
                .unknown
                .iter()
                .map(|(raw, n)| format!("{raw} ({n} voxels)"))
                .collect();
            issues.push(Inconsistency::new(
                InconsistencyKind::UnknownRawId,
                format!(
                    "raw ids not in learning_map (read as ignore): {}: {}",
                    ids.join(", "),
                    layout
                        .voxel_path(job.sequence, job.frame, VoxelFile::Label)
                        .display()
                ),
            ));
        }
    }
    let voxels = frames_read as u64 * KITTI_NUM_VOXELS as u64;
    Ok(KittiReport {
        root: layout.root().to_path_buf(),
        sequences: reports,
        splits,
        histogram_frames: frames_read,
        voxels,
        histogram: histogram(&total.classes, &KITTI_CLASS_NAMES, voxels),
        ignore_voxels: total.ignore,
        ignore_percent: percent(total.ignore, voxels),
        invalid_voxels: total.invalid,
        invalid_percent: percent(total.invalid, voxels),
        inconsistencies: issues,
    })
}

fn frame_stats(
    layout: &KittiLayout,
    job: LabelJob,
    lut: &[u8],
    known: &[bool],
) -> std::result::Result<FrameStats, Inconsistency> {
    let unreadable = |e: OccDataError| {
        Inconsistency::new(
            InconsistencyKind::UnreadableFile,
            format!("unreadable voxel file: {}", error_chain(&e)),
        )
    };
    let raw = read_label(layout.voxel_path(job.sequence, job.frame, VoxelFile::Label))
        .map_err(unreadable)?;
    let invalid = if job.has_invalid {
        Some(
            read_bits(layout.voxel_path(job.sequence, job.frame, VoxelFile::Invalid))
                .map_err(unreadable)?,
        )
    } else {
        None
    };
    let mut stats = FrameStats::default();
    for (i, &r) in raw.iter().enumerate() {
        if !known.get(usize::from(r)).copied().unwrap_or(false) {
            *stats.unknown.entry(r).or_default() += 1;
        }
        if invalid.as_ref().and_then(|v| v.get(i)).copied() == Some(true) {
            stats.invalid += 1;
            continue;
        }
        let class = lut.get(usize::from(r)).copied().unwrap_or(KITTI_IGNORE);
        match stats.classes.get_mut(usize::from(class)) {
            Some(c) => *c += 1,
            None => stats.ignore += 1,
        }
    }
    Ok(stats)
}

/// Reads a per-frame text file and compares its entry count with the images of the sequence.
fn check_frame_file(
    what: &str,
    path: &Path,
    read: impl Fn(&Path) -> Result<usize>,
    images: Option<usize>,
    issues: &mut Vec<Inconsistency>,
) -> Option<usize> {
    if !path.is_file() {
        issues.push(Inconsistency::new(
            InconsistencyKind::MissingFile,
            format!("{what} is missing: {}", path.display()),
        ));
        return None;
    }
    match read(path) {
        Err(e) => {
            issues.push(Inconsistency::new(
                InconsistencyKind::UnreadableFile,
                format!("unreadable {what}: {}", error_chain(&e)),
            ));
            None
        }
        Ok(lines) => {
            if let Some(images) = images
                && images != lines
            {
                issues.push(Inconsistency::new(
                    InconsistencyKind::FrameCount,
                    format!(
                        "{what} has {lines} lines but image_2/ has {images} PNG images: {}",
                        path.display()
                    ),
                ));
            }
            Some(lines)
        }
    }
}

fn inspect_sequence(
    layout: &KittiLayout,
    sequence: u32,
    issues: &mut Vec<Inconsistency>,
    jobs: &mut Vec<LabelJob>,
) -> KittiSequenceReport {
    let name = sequence_name(sequence);
    let split = KittiSplit::of_sequence(sequence);
    let labelled_split = matches!(split, Some(KittiSplit::Train | KittiSplit::Val));
    log::info!("sequence {name} ({})", kitti_split_name(split));

    // image_2/: frames and sizes.
    let image_dir = layout.sequence_dir(sequence).join("image_2");
    let images = match list_frames(&image_dir, "png") {
        Ok(frames) => Some(frames),
        Err(e) => {
            let kind = if e.kind() == ErrorKind::NotFound {
                InconsistencyKind::MissingFile
            } else {
                InconsistencyKind::UnreadableFile
            };
            issues.push(Inconsistency::new(
                kind,
                format!(
                    "sequence {name} has no readable image_2/ folder ({e}): {}",
                    image_dir.display()
                ),
            ));
            None
        }
    };
    let frames = images.clone().unwrap_or_default();
    let dims: Vec<_> = frames
        .par_iter()
        .map(|&f| {
            let path = layout.image_path(sequence, f);
            // The whole image, not only its header (see check_camera_file).
            (f, decode_image(&path).map(|img| img.dimensions()))
        })
        .collect();
    let mut sizes: BTreeMap<(u32, u32), (usize, u32)> = BTreeMap::new();
    for (frame, dim) in dims {
        match dim {
            Ok(size) => sizes.entry(size).or_insert((0, frame)).0 += 1,
            Err(e) => issues.push(Inconsistency::new(
                InconsistencyKind::UnreadableFile,
                format!("image is unusable: {}", error_chain(&e)),
            )),
        }
    }
    if sizes.len() > 1 {
        let mut parts = Vec::new();
        for (&(w, h), &(n, first)) in &sizes {
            let mut part = format!("{w}x{h} ({n} images, first {})", frame_name(first));
            if n == 1 {
                part = format!("{w}x{h} (1 image, {})", frame_name(first));
            }
            parts.push(part);
        }
        issues.push(Inconsistency::new(
            InconsistencyKind::ImageSize,
            format!(
                "images of sequence {name} differ in size: {}: {}",
                parts.join(", "),
                image_dir.display()
            ),
        ));
    }
    let image_count = images.as_ref().map(Vec::len);

    // poses.txt, times.txt (their issues listed after the missing images they may point to).
    let mut frame_issues = Vec::new();
    let poses = check_frame_file(
        "poses.txt",
        &layout.poses_path(sequence),
        |p| read_poses(p).map(|v| v.len()),
        image_count,
        &mut frame_issues,
    );
    let times = check_frame_file(
        "times.txt",
        &layout.times_path(sequence),
        |p| read_times(p).map(|v| v.len()),
        image_count,
        &mut frame_issues,
    );
    // A frame that poses.txt / times.txt list but image_2/ lacks is named, not only counted.
    if let Some(images) = &images {
        let listed = poses.max(times).unwrap_or(0);
        let present: BTreeSet<u32> = images.iter().copied().collect();
        let missing: Vec<u32> = (0..listed as u32)
            .filter(|f| !present.contains(f))
            .collect();
        if let Some(&first) = missing.first() {
            let more = match missing.len() {
                1 => String::new(),
                n => format!(" (and {} more)", n - 1),
            };
            issues.push(Inconsistency::new(
                InconsistencyKind::MissingFile,
                format!(
                    "image of frame {} is missing{more}: {}",
                    frame_name(first),
                    layout.image_path(sequence, first).display()
                ),
            ));
        }
    }
    issues.append(&mut frame_issues);

    // calib.txt, when present: parsed (finite values, sane intrinsics, rigid Tr) as training
    // reads it. (Inspection does not need it, so a missing one is left to training to report.)
    let calib_path = layout.calib_path(sequence);
    if calib_path.is_file()
        && let Err(e) = KittiCalib::read(&calib_path)
    {
        issues.push(Inconsistency::new(
            InconsistencyKind::UnreadableFile,
            format!("unreadable calib.txt: {}", error_chain(&e)),
        ));
    }

    // voxels/.
    let voxels_dir = layout.voxels_dir(sequence);
    let mut with: BTreeMap<&'static str, BTreeSet<u32>> = BTreeMap::new();
    if voxels_dir.is_dir() {
        for file in VoxelFile::ALL {
            match layout.frames_with(sequence, file) {
                Ok(frames) => {
                    with.insert(file.extension(), frames.into_iter().collect());
                }
                Err(e) => issues.push(Inconsistency::new(
                    InconsistencyKind::UnreadableFile,
                    format!("cannot list voxels/: {}", error_chain(&e)),
                )),
            }
        }
    } else if labelled_split {
        issues.push(Inconsistency::new(
            InconsistencyKind::MissingFile,
            format!(
                "sequence {name} ({}) has no voxels/ folder: {}",
                kitti_split_name(split),
                voxels_dir.display()
            ),
        ));
    }
    let no_frames = BTreeSet::new();
    let frames_of = |file: VoxelFile| with.get(file.extension()).unwrap_or(&no_frames);
    let labelled: Vec<u32> = frames_of(VoxelFile::Label).iter().copied().collect();
    if labelled_split {
        let all: BTreeSet<u32> = with.values().flatten().copied().collect();
        for &frame in &all {
            for file in VoxelFile::ALL {
                if !frames_of(file).contains(&frame) {
                    issues.push(Inconsistency::new(
                        InconsistencyKind::MissingVoxelFile,
                        format!(
                            "labelled frame {} of sequence {name} lacks its .{} file: {}",
                            frame_name(frame),
                            file.extension(),
                            layout.voxel_path(sequence, frame, file).display()
                        ),
                    ));
                }
            }
        }
    }
    let invalid = frames_of(VoxelFile::Invalid);
    jobs.extend(labelled.iter().map(|&frame| LabelJob {
        sequence,
        frame,
        has_invalid: invalid.contains(&frame),
    }));

    KittiSequenceReport {
        sequence,
        name,
        split: kitti_split_name(split),
        frames: frames.len(),
        labelled_frames: labelled.len(),
        samples: kitti_samples(sequence, &labelled).len(),
        poses,
        times,
        image_sizes: sizes
            .iter()
            .map(|(&(width, height), &(images, _))| ImageSizeCount {
                width,
                height,
                images,
            })
            .collect(),
    }
}

// ---------------------------------------------------------------------------------------------
// Entry point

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
    let reason = if dir.is_dir() {
        "not a dataset folder: found no nuScenes version folder (v1.0-mini/, v1.0-trainval/, \
         v1.0-test/) and no SemanticKITTI sequences/ or dataset/sequences/ folder"
    } else {
        "no such folder (expected a nuScenes dataroot or a SemanticKITTI root)"
    };
    Err(OccDataError::invalid(dir, reason))
}

// ---------------------------------------------------------------------------------------------
// Text summary

/// `1234567` -> `1,234,567`.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::with_capacity(digits.len() + digits.len() / 3);
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn n(count: usize) -> String {
    thousands(count as u64)
}

/// Writes an aligned table; `align` holds one `l` (left) or `r` (right) per column.
fn table(
    f: &mut fmt::Formatter<'_>,
    align: &str,
    header: &[&str],
    rows: &[Vec<String>],
) -> fmt::Result {
    let mut widths: Vec<usize> = header.iter().map(|h| h.chars().count()).collect();
    for row in rows {
        for (w, cell) in widths.iter_mut().zip(row) {
            *w = (*w).max(cell.chars().count());
        }
    }
    let header: Vec<String> = header.iter().map(|h| (*h).to_owned()).collect();
    for row in std::iter::once(&header).chain(rows) {
        let mut line = String::from("    ");
        for (i, ((cell, &w), a)) in row.iter().zip(&widths).zip(align.chars()).enumerate() {
            let sep = if i == 0 { "" } else { "  " };
            if a == 'l' {
                let _ = write!(line, "{sep}{cell:<w$}");
            } else {
                let _ = write!(line, "{sep}{cell:>w$}");
            }
        }
        writeln!(f, "{}", line.trim_end())?;
    }
    Ok(())
}

fn histogram_table(
    f: &mut fmt::Formatter<'_>,
    classes: &[ClassCount],
    extra: &[(&str, u64, f64)],
) -> fmt::Result {
    let mut rows: Vec<Vec<String>> = classes
        .iter()
        .map(|c| {
            vec![
                c.id.to_string(),
                c.name.to_owned(),
                thousands(c.voxels),
                format!("{:.3}%", c.percent),
            ]
        })
        .collect();
    for &(name, voxels, pct) in extra {
        rows.push(vec![
            String::new(),
            name.to_owned(),
            thousands(voxels),
            format!("{pct:.3}%"),
        ]);
    }
    table(f, "rlrr", &["id", "class", "voxels", "share"], &rows)
}

fn inconsistency_list(
    f: &mut fmt::Formatter<'_>,
    title: &str,
    issues: &[Inconsistency],
) -> fmt::Result {
    if issues.is_empty() {
        return writeln!(f, "{title}: no inconsistencies found");
    }
    let plural = if issues.len() == 1 { "y" } else { "ies" };
    writeln!(f, "{title}: {} inconsistenc{plural}", n(issues.len()))?;
    let mut by_kind: BTreeMap<InconsistencyKind, Vec<&Inconsistency>> = BTreeMap::new();
    for issue in issues {
        by_kind.entry(issue.kind).or_default().push(issue);
    }
    for (kind, list) in by_kind {
        writeln!(f, "  {} ({}):", kind.label(), n(list.len()))?;
        for issue in list.iter().take(MAX_LISTED_PER_KIND) {
            writeln!(f, "    - {issue}")?;
        }
        if list.len() > MAX_LISTED_PER_KIND {
            writeln!(
                f,
                "    ... and {} more (see --json for all)",
                n(list.len() - MAX_LISTED_PER_KIND)
            )?;
        }
    }
    Ok(())
}

impl fmt::Display for DatasetReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DatasetReport::NuScenes(r) => r.fmt(f),
            DatasetReport::SemanticKitti(r) => r.fmt(f),
        }
    }
}

impl fmt::Display for NuScenesReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let names: Vec<&str> = self.versions.iter().map(|v| v.version.as_str()).collect();
        writeln!(
            f,
            "nuScenes dataroot {} ({})",
            self.dataroot.display(),
            names.join(", ")
        )?;
        for v in &self.versions {
            writeln!(f)?;
            v.fmt_summary(f)?;
        }
        for v in &self.versions {
            writeln!(f)?;
            inconsistency_list(f, &v.version, &v.inconsistencies)?;
        }
        Ok(())
    }
}

impl NuScenesVersionReport {
    fn fmt_summary(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}", self.version)?;
        writeln!(
            f,
            "  {} scenes, {} keyframes, {} official windows, {} sample_data",
            n(self.scenes.len()),
            n(self.keyframes),
            n(self.windows),
            n(self.sample_data)
        )?;
        let mut rows: Vec<Vec<String>> = self
            .splits
            .iter()
            .map(|s| {
                vec![
                    s.split.to_owned(),
                    n(s.scenes),
                    n(s.keyframes),
                    n(s.windows),
                ]
            })
            .collect();
        rows.push(vec![
            "total".to_owned(),
            n(self.scenes.len()),
            n(self.keyframes),
            n(self.windows),
        ]);
        table(
            f,
            "lrrr",
            &["split", "scenes", "keyframes", "windows"],
            &rows,
        )?;

        if self.scenes.len() <= MAX_LISTED_SCENES {
            writeln!(f, "  scenes:")?;
            let rows: Vec<Vec<String>> = self
                .scenes
                .iter()
                .map(|s| vec![s.name.clone(), s.split.to_owned(), n(s.keyframes)])
                .collect();
            table(f, "llr", &["scene", "split", "keyframes"], &rows)?;
        }

        writeln!(f, "  sample_data per channel:")?;
        let mut rows: Vec<Vec<String>> = self
            .channels
            .iter()
            .map(|c| vec![c.channel.clone(), n(c.keyframes), n(c.sweeps)])
            .collect();
        rows.push(vec![
            "total".to_owned(),
            n(self.channels.iter().map(|c| c.keyframes).sum()),
            n(self.channels.iter().map(|c| c.sweeps).sum()),
        ]);
        table(f, "lrr", &["channel", "keyframes", "sweeps"], &rows)?;
        writeln!(
            f,
            "  LiDAR: {} points in {} files",
            thousands(self.lidar_points),
            n(self.lidar_files)
        )?;

        let o = &self.occ3d;
        writeln!(
            f,
            "  Occ3D labels.npz: {} found ({} unreadable), {} missing",
            n(o.found),
            n(o.unreadable),
            n(o.missing)
        )?;
        if o.voxels > 0 {
            writeln!(
                f,
                "  semantics over {} readable files ({} voxels):",
                n(o.found - o.unreadable),
                thousands(o.voxels)
            )?;
            histogram_table(f, &o.histogram, &[])?;
            writeln!(
                f,
                "  mask_lidar set on {:.3}% of voxels, mask_camera on {:.3}% \
                 ({} camera voxels outside mask_lidar)",
                100.0 * o.mask_lidar_fraction,
                100.0 * o.mask_camera_fraction,
                thousands(o.camera_outside_lidar_voxels)
            )?;
        }
        Ok(())
    }
}

impl fmt::Display for KittiReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "SemanticKITTI root {}", self.root.display())?;
        writeln!(f, "  {} sequences", n(self.sequences.len()))?;
        let mut rows: Vec<Vec<String>> = self
            .splits
            .iter()
            .map(|s| {
                vec![
                    s.split.to_owned(),
                    n(s.sequences),
                    n(s.frames),
                    n(s.labelled_frames),
                    n(s.samples),
                ]
            })
            .collect();
        let sum = |g: fn(&KittiSplitCounts) -> usize| n(self.splits.iter().map(g).sum());
        rows.push(vec![
            "total".to_owned(),
            sum(|s| s.sequences),
            sum(|s| s.frames),
            sum(|s| s.labelled_frames),
            sum(|s| s.samples),
        ]);
        table(
            f,
            "lrrrr",
            &["split", "sequences", "frames", "labelled", "samples"],
            &rows,
        )?;

        writeln!(f, "  sequences:")?;
        let opt = |v: Option<usize>| v.map_or_else(|| "-".to_owned(), n);
        let rows: Vec<Vec<String>> = self
            .sequences
            .iter()
            .map(|s| {
                let sizes: Vec<String> = s
                    .image_sizes
                    .iter()
                    .map(|z| format!("{}x{} ({})", z.width, z.height, n(z.images)))
                    .collect();
                vec![
                    s.name.clone(),
                    s.split.to_owned(),
                    n(s.frames),
                    n(s.labelled_frames),
                    n(s.samples),
                    opt(s.poses),
                    opt(s.times),
                    if sizes.is_empty() {
                        "-".to_owned()
                    } else {
                        sizes.join(", ")
                    },
                ]
            })
            .collect();
        table(
            f,
            "llrrrrrl",
            &[
                "seq",
                "split",
                "frames",
                "labelled",
                "samples",
                "poses",
                "times",
                "image sizes",
            ],
            &rows,
        )?;

        if self.voxels > 0 {
            writeln!(
                f,
                "  SSC classes over {} labelled frames ({} voxels):",
                n(self.histogram_frames),
                thousands(self.voxels)
            )?;
            histogram_table(
                f,
                &self.histogram,
                &[
                    ("ignore (255)", self.ignore_voxels, self.ignore_percent),
                    ("invalid", self.invalid_voxels, self.invalid_percent),
                ],
            )?;
        }
        writeln!(f)?;
        inconsistency_list(f, "SemanticKITTI", &self.inconsistencies)
    }
}

// ---------------------------------------------------------------------------------------------

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kitti::{VoxelFrame, write_poses, write_times};
    use crate::npz::NpzCompression;
    use crate::nuscenes::testdata::{SceneSpec, tiny_tables};
    use crate::nuscenes::{NuScenesTables, write_lidar_points};
    use glam::DMat4;
    use image::RgbImage;

    const MINI: &str = "v1.0-mini";
    const IMG_W: u32 = 16;
    const IMG_H: u32 = 8;

    fn kinds(report: &DatasetReport) -> Vec<InconsistencyKind> {
        report.inconsistencies().iter().map(|i| i.kind).collect()
    }

    fn messages_of(report: &DatasetReport, kind: InconsistencyKind) -> Vec<String> {
        report
            .inconsistencies()
            .iter()
            .filter(|i| i.kind == kind)
            .map(|i| i.message.clone())
            .collect()
    }

    /// Labels with 1,000 driveable_surface and 10 car voxels, mask_lidar on the first 2,000
    /// voxels and mask_camera on the first 1,000.
    fn labels() -> Occ3dLabels {
        let mut l = Occ3dLabels::free();
        l.semantics[..1000].fill(11);
        l.semantics[1000..1010].fill(4);
        l.mask_lidar[..2000].fill(1);
        l.mask_camera[..1000].fill(1);
        l
    }

    /// A complete mini release: scene-0061 (train, 8 keyframes), scene-0103 (val, 7) and
    /// scene-0553 (train, 5), every file present and consistent.
    fn write_nuscenes(root: &Path) -> NuScenesTables {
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

    fn image_path(root: &Path, tables: &NuScenesTables, token: &str) -> PathBuf {
        let sd = tables
            .sample_data
            .iter()
            .find(|sd| sd.token == token)
            .expect("sample_data");
        root.join(&sd.filename)
    }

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
        assert_eq!((v.lidar_files, v.lidar_points), (19, 57));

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
        assert_eq!(report.inconsistencies().len(), 8, "{:?}", kinds(&report));

        let text = report.to_string();
        println!("{text}");
        assert!(text.contains("v1.0-mini: 8 inconsistencies"), "{text}");
        assert!(text.contains(&deleted.display().to_string()), "{text}");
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

    // -- SemanticKITTI --------------------------------------------------------------------

    fn write_images(layout: &KittiLayout, sequence: u32, frames: u32, size: (u32, u32)) {
        for f in 0..frames {
            let path = layout.image_path(sequence, f);
            std::fs::create_dir_all(path.parent().expect("parent")).expect("mkdir");
            RgbImage::new(size.0, size.1).save(&path).expect("png");
        }
    }

    fn write_pose_files(layout: &KittiLayout, sequence: u32, poses: usize, times: usize) {
        write_poses(layout.poses_path(sequence), &vec![DMat4::IDENTITY; poses]).expect("poses");
        let t: Vec<f64> = (0..times).map(|i| i as f64 * 0.1).collect();
        write_times(layout.times_path(sequence), &t).expect("times");
    }

    /// A labelled frame: raw 40 (road) on voxels 0..100, raw 1 (outlier -> ignore) on
    /// 100..110, `extra_raw` on 110..113, invalid on 200..250.
    fn voxel_frame(extra_raw: u16) -> VoxelFrame {
        let mut labels = vec![0u16; KITTI_NUM_VOXELS];
        labels[..100].fill(40);
        labels[100..110].fill(1);
        labels[110..113].fill(extra_raw);
        let mut invalid = vec![false; KITTI_NUM_VOXELS];
        invalid[200..250].fill(true);
        VoxelFrame {
            occupancy: vec![false; KITTI_NUM_VOXELS],
            labels: Some(labels),
            invalid: Some(invalid),
            occluded: Some(vec![false; KITTI_NUM_VOXELS]),
        }
    }

    #[test]
    fn inspect_kitti_counts_and_inconsistencies() {
        let dir = tempfile::tempdir().expect("tempdir");
        // The MonoScene form: <root>/dataset/sequences.
        let layout = KittiLayout::new(dir.path().join("dataset"));

        // 08 (val): 31 frames, labels every 5th up to 30 -> one sample (frame 0); consistent.
        write_images(&layout, 8, 31, (8, 4));
        write_pose_files(&layout, 8, 31, 31);
        for f in (0..=30).step_by(5) {
            voxel_frame(10)
                .write(layout.voxels_dir(8), f)
                .expect("voxels");
        }
        // 00 (train): 11 frames, one of another size, poses.txt one line short; frame 5 lacks
        // .invalid, frame 10 holds the unknown raw id 7.
        write_images(&layout, 0, 11, (8, 4));
        RgbImage::new(9, 4)
            .save(layout.image_path(0, 7))
            .expect("png");
        write_pose_files(&layout, 0, 10, 11);
        voxel_frame(10)
            .write(layout.voxels_dir(0), 0)
            .expect("voxels");
        voxel_frame(10)
            .write(layout.voxels_dir(0), 5)
            .expect("voxels");
        std::fs::remove_file(layout.voxel_path(0, 5, VoxelFile::Invalid)).expect("rm");
        voxel_frame(7)
            .write(layout.voxels_dir(0), 10)
            .expect("voxels");
        // 11 (test): images and .bin only, which is what the test split has.
        write_images(&layout, 11, 3, (8, 4));
        write_pose_files(&layout, 11, 3, 3);
        std::fs::create_dir_all(layout.voxels_dir(11)).expect("mkdir");
        crate::kitti::write_bits(
            layout.voxel_path(11, 0, VoxelFile::Bin),
            &vec![false; KITTI_NUM_VOXELS],
        )
        .expect("bin");
        // Not a sequence folder.
        std::fs::create_dir_all(layout.root().join("sequences/notes")).expect("mkdir");

        let report = inspect(dir.path()).expect("inspect");
        let DatasetReport::SemanticKitti(k) = &report else {
            panic!("not KITTI: {report:?}");
        };
        assert_eq!(k.root, layout.root());
        let seqs: Vec<_> = k
            .sequences
            .iter()
            .map(|s| {
                (
                    s.name.as_str(),
                    s.split,
                    s.frames,
                    s.labelled_frames,
                    s.samples,
                )
            })
            .collect();
        assert_eq!(
            seqs,
            [
                ("00", "train", 11, 3, 0),
                ("08", "val", 31, 7, 1),
                ("11", "test", 3, 0, 0)
            ]
        );
        let splits: Vec<_> = k
            .splits
            .iter()
            .map(|s| (s.split, s.sequences, s.frames, s.labelled_frames, s.samples))
            .collect();
        assert_eq!(
            splits,
            [
                ("train", 1, 11, 3, 0),
                ("val", 1, 31, 7, 1),
                ("test", 1, 3, 0, 0)
            ]
        );
        assert_eq!(
            (k.sequences[0].poses, k.sequences[0].times),
            (Some(10), Some(11))
        );

        // Histogram over 10 frames; frame 00/000005 has no .invalid so its 50 voxels are
        // plain empty voxels.
        assert_eq!(k.histogram_frames, 10);
        assert_eq!(k.voxels, 10 * KITTI_NUM_VOXELS as u64);
        assert_eq!(k.histogram[9].name, "road");
        assert_eq!(k.histogram[9].voxels, 1000);
        assert_eq!(k.histogram[1].voxels, 9 * 3, "raw 10 -> car");
        assert_eq!(k.ignore_voxels, 10 * 10 + 3, "raw 1 and unknown raw 7");
        assert_eq!(k.invalid_voxels, 9 * 50);
        let counted: u64 =
            k.histogram.iter().map(|c| c.voxels).sum::<u64>() + k.ignore_voxels + k.invalid_voxels;
        assert_eq!(counted, k.voxels);

        use InconsistencyKind::*;
        let lacking = messages_of(&report, MissingVoxelFile);
        let invalid_path = layout.voxel_path(0, 5, VoxelFile::Invalid);
        assert_eq!(
            lacking,
            [format!(
                "labelled frame 000005 of sequence 00 lacks its .invalid file: {}",
                invalid_path.display()
            )]
        );
        let unknown = messages_of(&report, UnknownRawId);
        assert_eq!(unknown.len(), 1);
        assert!(unknown[0].contains("7 (3 voxels)"), "{unknown:?}");
        assert!(unknown[0].ends_with("000010.label"), "{unknown:?}");
        let counts = messages_of(&report, FrameCount);
        assert_eq!(counts.len(), 1, "{counts:?}");
        assert!(counts[0].starts_with("poses.txt has 10 lines but image_2/ has 11"));
        let sizes = messages_of(&report, ImageSize);
        assert_eq!(sizes.len(), 1);
        assert!(sizes[0].contains("sequence 00") && sizes[0].contains("9x4 (1 image, 000007)"));
        assert_eq!(report.inconsistencies().len(), 4, "{:?}", kinds(&report));

        let text = report.to_string();
        println!("{text}");
        assert!(text.contains("SemanticKITTI: 4 inconsistencies"), "{text}");
        assert!(text.contains("ignore (255)"), "{text}");
        let json = serde_json::to_value(&report).expect("json");
        assert_eq!(json["format"], "semantic_kitti");
        assert_eq!(json["splits"][1]["samples"], 1);
    }

    #[test]
    fn a_consistent_kitti_sequence_has_no_inconsistencies() {
        let dir = tempfile::tempdir().expect("tempdir");
        let layout = KittiLayout::new(dir.path());
        write_images(&layout, 8, 6, (8, 4));
        write_pose_files(&layout, 8, 6, 6);
        voxel_frame(10)
            .write(layout.voxels_dir(8), 0)
            .expect("voxels");
        voxel_frame(10)
            .write(layout.voxels_dir(8), 5)
            .expect("voxels");
        let report = inspect(dir.path()).expect("inspect");
        assert!(report.inconsistencies().is_empty(), "{report}");
        assert!(
            report
                .to_string()
                .contains("SemanticKITTI: no inconsistencies found")
        );
    }

    #[test]
    fn thousands_separators() {
        assert_eq!(thousands(0), "0");
        assert_eq!(thousands(999), "999");
        assert_eq!(thousands(1000), "1,000");
        assert_eq!(thousands(12_345_678), "12,345,678");
    }
}
