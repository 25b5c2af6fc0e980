//! The synthetic world: the embedded default dataset of forecastocc. A procedural driving world
//! is ray cast into nuScenes-rig camera images and LiDAR sweeps, voxelised into Occ3D labels
//! with ray-cast visibility masks, and written in the real on-disk formats (data-formats.md §5).
//!
//! - [`world`]: generation from a [`WorldConfig`] and motion ([`World::global_from_ego`]).
//! - [`classes`]: [`WorldClass`] and its mappings to Occ3D and SemanticKITTI ids.
//! - [`raycast`]: primitives, the BEV acceleration grid and [`Snapshot::trace`].
//! - [`camera`]: [`render_camera`]; [`lidar`]: [`cast_lidar`];
//!   [`voxelize`](mod@voxelize): labels and visibility masks; [`rig`]: nuScenes and KITTI rigs.

pub mod camera;
pub mod classes;
pub mod lidar;
pub mod noise;
pub mod raycast;
pub mod rig;
pub mod road;
pub mod voxelize;
pub mod world;

pub use camera::render_camera;
pub use classes::WorldClass;
pub use lidar::{LidarSpec, cast_lidar};
pub use raycast::Snapshot;
pub use rig::{KittiRig, NuScenesRig};
pub use voxelize::{camera_observed_mask, lidar_observed_mask, voxelize};
pub use world::{World, WorldConfig};
pub mod tokens;
pub mod write_kitti;
pub mod write_nuscenes;

pub use write_kitti::{KittiSynthConfig, write_kitti};
pub use write_nuscenes::{NuScenesSynthConfig, SynthSummary, write_nuscenes};
