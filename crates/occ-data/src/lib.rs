//! Where data enters forecastocc: the real on-disk formats (nuScenes v1.0 tables, Occ3D-nuScenes
//! `labels.npz`, SemanticKITTI SSC voxel files, `.npy`/`.npz`), the sample windows the official
//! dataset builds and the camera-input preprocessing, each reader validating what it decodes
//! (the synthetic world that writes datasets in these formats is `occ-synth`). Spec:
//! `shared/spec/data-formats.md`, `shared/spec/official-spec.md` §8.

pub mod atomic;
pub mod camera_input;
pub mod error;
#[cfg(test)]
mod fuzz_tests;
pub mod inspect;
pub mod kitti;
pub mod npz;
pub mod nuscenes;
pub mod occ3d;
pub mod places;
#[doc(hidden)]
pub mod testing;
pub mod window;

pub use error::{OccDataError, Result, error_chain};
