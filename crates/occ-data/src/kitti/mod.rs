//! SemanticKITTI semantic scene completion data (data-formats.md §3, §5.3, §6).
//!
//! - [`voxels`]: the bit-packed `.bin/.invalid/.occluded` files (262,144 bytes, MSB first, z
//!   fastest) and `.label` raw-id files (4,194,304 bytes), [`VoxelFrame`], the official SSC remap
//!   and prediction files (§3.2-3.4).
//! - [`calib`]: `calib.txt` (P0..P3, Tr), `poses.txt` (camera-0 poses; velodyne poses are
//!   `inv(Tr) · P_i · Tr`) and `times.txt` (§3.5).
//! - [`layout`]: `sequences/<SS>/voxels/<FFFFFF>.*`, `image_2/<FFFFFF>.png`, `predictions/`, the
//!   listing of labelled frames, and the official split (train 00-07, 09, 10; val 08; test
//!   11-21) (§3.1, §3.3).
//! - [`velodyne`]: `velodyne/<FFFFFF>.bin` LiDAR scans (float32 x, y, z, reflectance; §3.1).
//! - [`window`]: the forecasting sample window below.
//!
//! # The KITTI sample window
//!
//! ForecastOcc is defined on nuScenes (official-spec.md §8.2): 2 Hz keyframes, three past
//! keyframes of context (0.5 s apart) and targets +1 s, +2 s, +3 s (keyframes +2, +4, +6).
//! SemanticKITTI is 10 Hz with voxel labels on every 5th frame, so the analogous window is:
//!
//! - a sample is anchored at a **labelled frame `f` that is a multiple of 5**;
//! - **context frames** `[f, f−5, f−10, f−15]` (current first, 0.5 s apart; their `image_2`
//!   images are the input). A context frame before the start of the sequence (`f − k < 0`) is
//!   **replaced by the current frame `f`**, mirroring the official dataset, which substitutes the
//!   current info when a past keyframe falls outside the scene;
//! - **targets** `[f+10, f+20, f+30]` (+1 s, +2 s, +3 s at 10 Hz), each the frame's own
//!   `.label` in its own velodyne frame (no warping, as for nuScenes);
//! - the sample is **kept only if all three targets have voxel labels in the same sequence**, so
//!   the last 30 frames of every sequence anchor no sample (as the last 6 keyframes of every
//!   nuScenes scene).
//!
//! Test sequences (11-21) have no `.label` files and therefore no samples.

pub mod calib;
pub mod layout;
pub mod velodyne;
pub mod voxels;
pub mod window;

pub use calib::{
    KittiCalib, Mat3x4, format_c_exp, mat3x4_from_mat4, mat4_from_3x4, parse_poses, parse_times,
    poses_to_text, read_poses, read_times, write_poses, write_times,
};
pub use layout::{KittiLayout, KittiSplit, VoxelFile, frame_name, sequence_name};
pub use voxels::{
    KITTI_NUM_VOXELS, LABEL_FILE_BYTES, PACKED_FILE_BYTES, VoxelFrame, check_raw_ids, class_to_raw,
    pack_bits, read_bits, read_label, read_ssc_label, ssc_classes, ssc_target, unpack_bits,
    write_bits, write_label, write_prediction,
};
pub use window::{
    KITTI_CONTEXT_OFFSETS, KITTI_KEYFRAME_STRIDE, KITTI_TARGET_OFFSETS, KittiSample, kitti_samples,
    kitti_sequence_samples,
};
