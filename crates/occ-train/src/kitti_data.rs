//! SemanticKITTI samples for training and `predict` (data-formats.md §3): monocular `image_2` input and
//! SSC voxel labels, in the forecasting window of [`occ_data::kitti::window`] (context
//! `[f, f-5, f-10, f-15]`, targets `f+10, f+20, f+30`).
//!
//! Spec: data-formats.md §3.1 (layout), §3.2 (voxel grid in the velodyne frame of each labelled
//! frame), §3.3 (SSC remap: invalid and unmapped voxels are 255 = ignore), §3.5 (calib.txt,
//! poses.txt: velodyne poses `inv(Tr) · P_i · Tr`); paper "Datasets" / "Implementation details"
//! (M = 1, 192x640 input, 256x256x32 grid at 0.2 m, 20 classes). The official code has no
//! SemanticKITTI configuration (official-spec.md §11 row 12), so the choices here follow the
//! nuScenes pipeline where the paper is silent:
//!
//! - **key ego** = the velodyne frame of the current frame `f` (the label grid's frame); each
//!   context image's `sensor2keyego` = `inv(V_f) · V_k · velo_from_cam2`, with the exact
//!   `image_2` position ([`KittiCalib::velo_from_cam`], baseline included);
//! - `curr2adj` of frame `k` = camera at `k` -> camera at the next older context frame, as the
//!   nuScenes stereo pairs;
//! - **one augmentation per sample** (the image size of the current frame;
//!   [`AugMode::choose`]) applied to every frame, as nuScenes uses one per camera;
//! - **labels**: the SSC target of each frame (`.label` through the SSC remap, `.invalid`
//!   voxels 255) on the model grid ([`resample_kitti_labels`], MonoScene's downsampling rule);
//!   the occupancy CE skips 255 (Occ3D labels are checked to be 0..17 when read, so only
//!   KITTI samples carry it);
//! - **LiDAR depth targets** from `velodyne/<FFFFFF>.bin` of the current frame (and of the
//!   targets in stage 2), projected into the augmented `image_2` with `K · inv(velo_from_cam2)`
//!   and kept in the model's depth-bin range, nearest point per pixel (official-spec.md §4.3 on
//!   nuScenes; `--no-depth` turns them off, and then no velodyne file is read).

pub use crate::grid_map::{EMPTY_FRACTION, model_to_kitti, resample_kitti_labels};
use std::collections::BTreeMap;
use std::path::Path;

use glam::DMat4;
use occ_core::VoxelGridSpec;
use occ_core::geometry::mat4_rows;
use occ_data::OccDataError;
use occ_data::camera_input::{
    AugMode, CameraInputConfig, decode_image, depth_map_in_range, image_dimensions,
    image_from_sensor,
};
use occ_data::kitti::velodyne::read_velodyne;
use occ_data::kitti::{
    KittiCalib, KittiLayout, KittiSample, KittiSplit, kitti_sequence_samples, read_poses,
};
use occ_model::{CameraGeometry, ForecastOccConfig, SampleGeometry};
use rayon::prelude::*;

use crate::data::{OfficialTransforms, Sample, SampleSource, SourceMode, camera_config};
use crate::{OccTrainError, Result};

/// Calibration and velodyne poses of one sequence.
#[derive(Debug, Clone)]
struct SequenceGeometry {
    /// `P2[0:3, 0:3]`.
    intrins: [[f64; 3]; 3],
    /// `image_2` in the velodyne frame.
    velo_from_cam2: DMat4,
    /// Velodyne pose of every frame in the velodyne frame of frame 0.
    velo_poses: Vec<DMat4>,
    /// `(width, height)` of the sequence's images (the most common among the frames its
    /// samples use), the size `P2` was calibrated for: KITTI sequences differ (1241x376,
    /// 1242x375, 1226x370), the images of one sequence do not.
    image_wh: (u32, u32),
}

/// Samples of a SemanticKITTI split for a one-camera model.
pub struct KittiSource {
    /// The dataset layout.
    pub layout: KittiLayout,
    /// Forecasting samples of the split (sequences ascending).
    pub samples: Vec<KittiSample>,
    sequences: BTreeMap<u32, SequenceGeometry>,
    /// Camera preprocessing (its `final_dim` is the model's image size).
    pub camera: CameraInputConfig,
    /// The model's voxel grid.
    pub grid: VoxelGridSpec,
    /// Context frames of the model (at most the window's 4).
    pub num_context: usize,
    /// Future images and labels (stage 2).
    pub with_future: bool,
    /// Random train-time augmentation (else the test transform).
    pub augment: bool,
    /// LiDAR depth targets from `velodyne/` ([`SourceMode::with_depth`]).
    pub with_depth: bool,
    /// Depths kept in the targets, `[min, max)` metres: the model's depth bins.
    pub depth_range_m: (f32, f32),
}

/// True when `root` is a SemanticKITTI root (`sequences/` here or in `dataset/`).
pub fn is_kitti_root(root: &Path) -> bool {
    KittiLayout::discover(root).is_ok()
}

impl KittiSource {
    /// The samples of `split` under the SemanticKITTI root `root` for `model_cfg`, which must
    /// take one camera and at most 4 context frames.
    ///
    /// # Errors
    /// No `sequences/` folder, unreadable `calib.txt` / `poses.txt` (named), a model with other
    /// than one camera or more than 4 context frames.
    pub fn open(
        model_cfg: &ForecastOccConfig,
        root: &Path,
        split: KittiSplit,
        mode: SourceMode,
    ) -> Result<Self> {
        if model_cfg.num_cams != 1 {
            return Err(OccTrainError::Config(format!(
                "SemanticKITTI is monocular (image_2): the model must take 1 camera, not {} \
                 (presets kitti_mono, kitti_mono_tiny)",
                model_cfg.num_cams
            )));
        }
        if model_cfg.head.num_classes != occ_core::classes::KITTI_NUM_CLASSES {
            return Err(OccTrainError::Config(format!(
                "SemanticKITTI has {} classes, the model predicts {}",
                occ_core::classes::KITTI_NUM_CLASSES,
                model_cfg.head.num_classes
            )));
        }
        if model_cfg.num_context() > 4 {
            return Err(OccTrainError::Config(format!(
                "the SemanticKITTI window has 4 context frames, the model takes {}",
                model_cfg.num_context()
            )));
        }
        let layout = KittiLayout::discover(root)?;
        let mut samples = Vec::new();
        let mut sequences = BTreeMap::new();
        for &seq in split.sequences() {
            if !layout.voxels_dir(seq).is_dir() {
                continue;
            }
            let found = kitti_sequence_samples(&layout, seq)?;
            if found.is_empty() {
                continue;
            }
            let calib_path = layout.calib_path(seq);
            let calib = KittiCalib::read(&calib_path)?;
            let bad = |reason: &str| OccDataError::invalid(&calib_path, reason);
            let intrins = calib.intrinsics(2).ok_or_else(|| bad("no P2"))?;
            let velo_from_cam2 = calib
                .velo_from_cam(2)
                .ok_or_else(|| bad("P2 has a singular intrinsic matrix"))?;
            let poses_path = layout.poses_path(seq);
            let velo_poses = calib.velodyne_poses(&read_poses(&poses_path)?);
            let needed = found
                .iter()
                .flat_map(|s| s.context_frames.iter().chain(&s.target_frames))
                .copied()
                .max()
                .unwrap_or(0) as usize;
            if velo_poses.len() <= needed {
                return Err(OccDataError::invalid(
                    &poses_path,
                    format!(
                        "{} poses, but frame {needed} has voxel labels",
                        velo_poses.len()
                    ),
                )
                .into());
            }
            let image_wh = {
                let frames: std::collections::BTreeSet<u32> = found
                    .iter()
                    .flat_map(|s| s.context_frames.iter().chain(&s.target_frames))
                    .copied()
                    .collect();
                let mut counts: std::collections::BTreeMap<(u32, u32), usize> =
                    std::collections::BTreeMap::new();
                for &f in &frames {
                    // a missing image is reported when a sample needs it
                    let path = layout.image_path(seq, f);
                    if path.is_file() {
                        *counts.entry(image_dimensions(&path)?).or_default() += 1;
                    }
                }
                counts
                    .into_iter()
                    .max_by_key(|&(_, n)| n)
                    .map_or((0, 0), |(wh, _)| wh)
            };
            sequences.insert(
                seq,
                SequenceGeometry {
                    intrins,
                    velo_from_cam2,
                    velo_poses,
                    image_wh,
                },
            );
            samples.extend(found);
        }
        let src_w = match samples.first() {
            Some(s) => image_dimensions(&layout.image_path(s.sequence, s.frame))?.0,
            None => 1241,
        };
        Ok(Self {
            layout,
            samples,
            sequences,
            camera: camera_config(model_cfg.img_view_transformer.image_size, src_w),
            grid: model_cfg.img_view_transformer.grid(),
            num_context: model_cfg.num_context(),
            with_future: mode.with_future,
            augment: mode.augment,
            with_depth: mode.with_depth,
            depth_range_m: {
                let [start, stop, _] = model_cfg.img_view_transformer.depth_bins_m;
                (start as f32, stop as f32)
            },
        })
    }

    /// The LiDAR depth map `[h, w]` of `frame` in the augmented image (`post`: its post
    /// rotation and translation).
    fn depth(
        &self,
        sequence: u32,
        frame: u32,
        post: &([[f32; 3]; 3], [f32; 3]),
        hw: [usize; 2],
    ) -> Result<Vec<f32>> {
        let seq = &self.sequences[&sequence];
        let points = read_velodyne(&self.layout.velodyne_path(sequence, frame))?;
        let m = image_from_sensor(&seq.intrins, &mat4_rows(&seq.velo_from_cam2.inverse()));
        Ok(depth_map_in_range(
            &points,
            &m,
            &post.0,
            &post.1,
            hw,
            self.depth_range_m,
        ))
    }

    /// The prediction key of sample `index` (`SS/FFFFFF`, [`occ_eval::predictions::kitti_key`]).
    ///
    /// # Panics
    /// If `index` is out of range.
    pub fn key(&self, index: usize) -> String {
        let s = &self.samples[index];
        occ_eval::predictions::kitti_key(s.sequence, s.frame)
    }

    /// Frame ids (`SS/FFFFFF`) of sample `index`'s context frames, current first.
    ///
    /// # Panics
    /// If `index` is out of range.
    pub fn context_keys(&self, index: usize) -> Vec<String> {
        let s = &self.samples[index];
        s.context_frames[..self.num_context]
            .iter()
            .map(|&f| occ_eval::predictions::kitti_key(s.sequence, f))
            .collect()
    }

    /// The geometry of sample `s` (context frames only).
    fn geometry(&self, s: &KittiSample, post: ([[f32; 3]; 3], [f32; 3])) -> SampleGeometry {
        let seq = &self.sequences[&s.sequence];
        // The official nuScenes transforms (no KITTI code was released): the velodyne pose of
        // a frame is its ego2global, velodyne -> camera 2 its sensor2ego.
        let pose = |f: u32| seq.velo_poses[f as usize];
        let transforms = OfficialTransforms::new(&pose(s.frame));
        let frames = &s.context_frames[..self.num_context];
        let identity = mat4_rows(&DMat4::IDENTITY);
        SampleGeometry {
            cams: frames
                .iter()
                .map(|&f| {
                    vec![CameraGeometry {
                        intrins: seq.intrins,
                        post_rot: post.0.map(|r| r.map(f64::from)),
                        post_tran: post.1.map(f64::from),
                        sensor2keyego: mat4_rows(
                            &transforms.sensor2keyego(&pose(f), &seq.velo_from_cam2),
                        ),
                    }]
                })
                .collect(),
            curr2adj: (0..frames.len())
                .map(|k| {
                    vec![match frames.get(k + 1) {
                        Some(&older) => mat4_rows(&OfficialTransforms::curr2adj(
                            (&pose(frames[k]), &seq.velo_from_cam2),
                            (&pose(older), &seq.velo_from_cam2),
                        )),
                        None => identity,
                    }]
                })
                .collect(),
            bda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        }
    }

    /// The SSC target of one labelled frame on the model grid.
    fn labels(&self, sequence: u32, frame: u32) -> Result<Vec<u8>> {
        let target = self.layout.read_ssc_target(sequence, frame)?;
        Ok(resample_kitti_labels(&target, &self.grid))
    }

    fn sample(&self, index: usize, aug_seed: u64) -> Result<Sample> {
        let s = self
            .samples
            .get(index)
            .ok_or_else(|| OccTrainError::Sample {
                index,
                reason: "index out of range".into(),
            })?;
        let mode = if self.augment {
            AugMode::Train { seed: aug_seed }
        } else {
            AugMode::Test
        };
        let current = self.layout.image_path(s.sequence, s.frame);
        let (w, h) = image_dimensions(&current)?;
        let expected = self.sequences[&s.sequence].image_wh;
        let wrong_size = |path: &std::path::Path, got: (u32, u32)| {
            OccDataError::invalid(
                path,
                format!(
                    "image is {}x{}, but sequence {:02}'s images are {}x{}, the size its \
                     calib.txt P2 belongs to (resizing it would use intrinsics meant for \
                     the other size)",
                    got.0, got.1, s.sequence, expected.0, expected.1
                ),
            )
        };
        if (w, h) != expected {
            return Err(wrong_size(&current, (w, h)).into());
        }
        let aug = mode.choose(&self.camera.aug, w, h);
        let (out_w, out_h) = aug.output_dims();
        if out_w == 0 || out_h == 0 {
            return Err(OccDataError::invalid(&current, "camera input crop has zero size").into());
        }
        let mut frames: Vec<u32> = s.context_frames[..self.num_context].to_vec();
        if self.with_future {
            frames.extend_from_slice(&s.target_frames);
        }
        let images = frames
            .par_iter()
            .map(|&f| {
                let path = self.layout.image_path(s.sequence, f);
                let img = decode_image(&path)?;
                if img.dimensions() != expected {
                    return Err(wrong_size(&path, img.dimensions()));
                }
                Ok(self.camera.norm.apply(&aug.apply(&img)))
            })
            .collect::<occ_data::Result<Vec<_>>>()?;
        let (context, future) = images.split_at(self.num_context);
        let mut labels = vec![self.labels(s.sequence, s.frame)?];
        if self.with_future {
            for &t in &s.target_frames {
                labels.push(self.labels(s.sequence, t)?);
            }
        }
        let post = aug.post_rot_tran();
        let depth = if self.with_depth {
            let used = if self.with_future { 4 } else { 1 };
            std::iter::once(s.frame)
                .chain(s.target_frames.iter().copied())
                .take(used)
                .collect::<Vec<_>>()
                .par_iter()
                .map(|&f| self.depth(s.sequence, f, &post, [out_h as usize, out_w as usize]))
                .collect::<Result<Vec<_>>>()?
        } else {
            Vec::new()
        };
        Ok(Sample {
            images: context.concat(),
            future_images: self.with_future.then(|| future.concat()),
            geometry: self.geometry(s, post),
            labels,
            depth,
            semantics: Vec::new(),
        })
    }
}

impl SampleSource for KittiSource {
    fn len(&self) -> usize {
        self.samples.len()
    }
    fn get(&self, index: usize, aug_seed: u64) -> Result<Sample> {
        self.sample(index, aug_seed)
    }
}
