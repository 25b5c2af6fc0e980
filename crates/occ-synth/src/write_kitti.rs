//! Writes a synthetic SemanticKITTI SSC dataset (data-formats.md §3, §5.3): per sequence the
//! front colour camera `image_2/*.png` at 10 Hz, `calib.txt`, `poses.txt`, `times.txt`, and the
//! voxel files `voxels/<frame>.{bin,label,invalid,occluded}` every 5th frame on the
//! 256x256x32 / 0.2 m grid in the velodyne frame of that frame.
//!
//! How the voxel files are made (the real ones come from jbehley/voxelizer over a sequence of
//! scans): `.label` = raw SemanticKITTI ids of the world voxelised in the velodyne frame;
//! `.bin` = the voxels that hold a return of the frame's own scan; `.occluded` = voxels not
//! traversed by that scan's rays; `.invalid` = voxels not traversed by the scans of this and
//! the next two labelled frames (0.5 s apart), i.e. never observed from any of those
//! positions. Sequences are named from the official split (train 00-07, 09, 10; val 08).

use std::path::Path;
use std::time::Instant;

use glam::DVec3;
use indicatif::ProgressBar;
use occ_core::{PinholeCamera, Pose, VoxelGridSpec};
use occ_data::kitti::velodyne::write_velodyne;
use occ_data::kitti::{KittiCalib, KittiLayout, VoxelFrame, write_poses, write_times};
use occ_data::{OccDataError, Result};

use crate::camera::render_camera;
use crate::lidar::{LidarSpec, cast_lidar};
use crate::rig::KittiRig;
use crate::rig::resize_intrinsics;
use crate::voxelize::{LidarScan, kitti_raw_labels, lidar_observed_mask, voxelize};
use crate::world::{World, WorldConfig};
use crate::write_nuscenes::{SynthSummary, WriteStats, scene_seed, write_png};

/// Frame period of a KITTI sequence (10 Hz), seconds.
const FRAME_PERIOD_SECS: f64 = 0.1;
/// Labelled frames are every 5th frame.
const LABEL_STRIDE: usize = 5;
/// Labelled frames whose scans make up the observed (not `.invalid`) region of a frame.
const INVALID_SCANS: usize = 3;
/// Official training sequences, in order, then the validation sequence.
const TRAIN_SEQUENCES: [u32; 10] = [0, 1, 2, 3, 4, 5, 6, 7, 9, 10];
/// The validation sequence.
const VAL_SEQUENCE: u32 = 8;

/// Options of a synthetic SemanticKITTI dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct KittiSynthConfig {
    /// Seed: same seed and options give byte-identical files.
    pub seed: u64,
    /// Number of sequences (1..=11): the first `n - 1` official training sequences plus the
    /// validation sequence 08 (just 08 when `n == 1`).
    pub num_sequences: usize,
    /// Labelled frames per sequence (frames 0, 5, 10, ...). At least 7 give a +3 s window.
    pub labelled_frames: usize,
    /// Written `image_2` size (width, height); intrinsics are scaled from 1241x376.
    pub image_size: (u32, u32),
    /// World options; the seed is replaced per sequence.
    pub world: WorldConfig,
}

impl Default for KittiSynthConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            num_sequences: 3,
            labelled_frames: 16,
            image_size: (621, 188),
            world: WorldConfig::default(),
        }
    }
}

/// The sequence numbers a synthetic set of `n` sequences uses, validation last.
pub fn plan_sequences(n: usize) -> Vec<u32> {
    if n <= 1 {
        return vec![VAL_SEQUENCE];
    }
    let mut seqs: Vec<u32> = TRAIN_SEQUENCES.iter().copied().take(n - 1).collect();
    seqs.push(VAL_SEQUENCE);
    seqs
}

/// Writes a synthetic SemanticKITTI dataset under `out/sequences/`.
///
/// # Errors
/// Invalid options or any I/O error (naming the file).
pub fn write_kitti(
    config: &KittiSynthConfig,
    out: &Path,
    progress: &ProgressBar,
) -> Result<SynthSummary> {
    let start = Instant::now();
    if config.num_sequences == 0 || config.num_sequences > TRAIN_SEQUENCES.len() + 1 {
        return Err(OccDataError::invalid(
            out,
            "num_sequences must be in 1..=11",
        ));
    }
    if config.labelled_frames < 1 {
        return Err(OccDataError::invalid(
            out,
            "labelled_frames must be at least 1",
        ));
    }
    let layout = KittiLayout::new(out);
    let rig = KittiRig::sequence_00();
    let (width, height) = config.image_size;
    let cam = resize_intrinsics(&rig.image_2, width, height);
    let calib = kitti_calib(&rig, &cam);
    let num_frames = (config.labelled_frames - 1) * LABEL_STRIDE + 1;
    let sequences = plan_sequences(config.num_sequences);
    let mut stats = WriteStats::default();
    let mut summary_scenes = Vec::new();
    progress.set_length((sequences.len() * num_frames) as u64);
    for (index, &seq) in sequences.iter().enumerate() {
        progress.set_message(format!("sequence {seq:02}"));
        let world_config = WorldConfig {
            seed: scene_seed(config.seed ^ 0x4b17_7100, index),
            duration_secs: num_frames as f64 * FRAME_PERIOD_SECS + 1.0,
            ..config.world.clone()
        };
        let world = World::generate(&world_config);
        let ego_from_velo = rig.ego_from_velo();
        let cam0_from_velo = rig.cam0_from_velo();
        let cam0_from_cam2 = rig.cam2_from_cam0().inverse();
        let global_from_velo = |t: f64| world.global_from_ego(t) * ego_from_velo;
        let global_from_cam0 = |t: f64| global_from_velo(t) * cam0_from_velo.inverse();
        let cam0_start_from_global = global_from_cam0(0.0).inverse();

        let calib_path = layout.calib_path(seq);
        calib.write(&calib_path)?;
        stats.add_file(&calib_path);
        let mut poses = Vec::with_capacity(num_frames);
        let mut times = Vec::with_capacity(num_frames);
        for frame in 0..num_frames {
            let t = frame as f64 * FRAME_PERIOD_SECS;
            times.push(t);
            poses.push((cam0_start_from_global * global_from_cam0(t)).matrix());
            let global_from_cam2 = global_from_cam0(t) * cam0_from_cam2;
            let image = render_camera(&world, t, &global_from_cam2, &cam);
            let path = layout.image_path(seq, frame as u32);
            write_png(&path, &image)?;
            stats.add_file(&path);
            progress.inc(1);
        }
        write_poses(layout.poses_path(seq), &poses)?;
        write_times(layout.times_path(seq), &times)?;
        stats.add_file(&layout.poses_path(seq));
        stats.add_file(&layout.times_path(seq));

        // Scans of every labelled frame (+ the ones after the last, for `.invalid`).
        let spec = LidarSpec::kitti_hdl64();
        let num_scans = config.labelled_frames + INVALID_SCANS - 1;
        let scans: Vec<(Pose, Vec<[f32; 5]>)> = (0..num_scans)
            .map(|n| {
                let t = (n * LABEL_STRIDE) as f64 * FRAME_PERIOD_SECS;
                let pose = global_from_velo(t);
                (pose, cast_lidar(&world, t, &pose, &spec))
            })
            .collect();
        // velodyne/<FFFFFF>.bin of every labelled frame (the frames the depth targets need;
        // real sequences have one per image): x, y, z in the scan's frame, the remission of
        // `LidarSpec::kitti_hdl64` (0..1) as reflectance
        for (n, (_, points)) in scans.iter().enumerate().take(config.labelled_frames) {
            let frame = (n * LABEL_STRIDE) as u32;
            let path = layout.velodyne_path(seq, frame);
            let scan: Vec<[f32; 4]> = points.iter().map(|p| [p[0], p[1], p[2], p[3]]).collect();
            write_velodyne(&path, &scan)?;
            stats.add_file(&path);
        }
        let grid = VoxelGridSpec::KITTI;
        for n in 0..config.labelled_frames {
            let frame = (n * LABEL_STRIDE) as u32;
            let t = f64::from(frame) * FRAME_PERIOD_SECS;
            let global_from_grid = global_from_velo(t);
            let labels = kitti_raw_labels(&voxelize(&world, t, &global_from_grid, &grid));
            let own = &scans[n];
            let seen_now = lidar_observed_mask(
                &grid,
                &global_from_grid,
                &[LidarScan {
                    global_from_lidar: own.0,
                    points: &own.1,
                }],
            );
            let window: Vec<LidarScan<'_>> = scans[n..n + INVALID_SCANS]
                .iter()
                .map(|(pose, points)| LidarScan {
                    global_from_lidar: *pose,
                    points,
                })
                .collect();
            let seen_ever = lidar_observed_mask(&grid, &global_from_grid, &window);
            let mut occupancy = vec![false; grid.num_voxels()];
            for p in &own.1 {
                let p = DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                if let Some(idx) = grid.index_floor(p) {
                    occupancy[grid.linear_index(idx)] = true;
                }
            }
            let voxels = VoxelFrame {
                occupancy,
                labels: Some(labels),
                invalid: Some(seen_ever.iter().map(|&v| v == 0).collect()),
                occluded: Some(seen_now.iter().map(|&v| v == 0).collect()),
            };
            voxels.write(layout.voxels_dir(seq), frame)?;
            stats.files += 4;
            stats.bytes += 3 * 262_144 + 4_194_304;
        }
        let split = if seq == VAL_SEQUENCE { "val" } else { "train" };
        summary_scenes.push((format!("{seq:02}"), split.to_owned()));
    }
    Ok(SynthSummary {
        version: "SemanticKITTI".into(),
        scenes: summary_scenes,
        keyframes: sequences.len() * config.labelled_frames,
        files: stats.files,
        bytes: stats.bytes,
        elapsed_secs: start.elapsed().as_secs_f64(),
    })
}

/// `calib.txt` for `image_2` intrinsics `cam`: each `P_i = K [I | t_i]` with the offsets
/// `t_i = K_real⁻¹ · P_i[:, 3]` of the real sequence-00 calibration, so that a reduced image
/// size keeps the camera geometry; `Tr` = velodyne -> camera 0 as in the real file.
fn kitti_calib(rig: &KittiRig, cam: &PinholeCamera) -> KittiCalib {
    let real = rig.image_2;
    let k = cam.matrix();
    let p = |proj: &[[f64; 4]; 3]| -> [f64; 12] {
        // t = K_real^-1 * column 3 (upper-triangular K with zero skew).
        let tz = proj[2][3];
        let ty = (proj[1][3] - real.cy * tz) / real.fy;
        let tx = (proj[0][3] - real.cx * tz) / real.fx;
        let t = [tx, ty, tz];
        std::array::from_fn(|n| {
            let (r, c) = (n / 4, n % 4);
            if c < 3 {
                k[r][c]
            } else {
                (0..3).map(|j| k[r][j] * t[j]).sum()
            }
        })
    };
    let tr = rig.tr_velo_to_cam0;
    KittiCalib {
        p: std::array::from_fn(|i| p(&rig.projections[i])),
        tr: std::array::from_fn(|n| tr[n / 4][n % 4]),
    }
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_follow_the_official_split() {
        assert_eq!(plan_sequences(1), vec![8]);
        assert_eq!(plan_sequences(3), vec![0, 1, 8]);
        assert_eq!(plan_sequences(11), vec![0, 1, 2, 3, 4, 5, 6, 7, 9, 10, 8]);
    }
}
