//! Shared foundations of forecastocc: rigid-body geometry in the nuScenes conventions, the voxel
//! grids of Occ3D-nuScenes and SemanticKITTI, and the class tables of both datasets.
//!
//! Nothing here depends on burn, so every data, evaluation and tooling crate can use it and its
//! tests build in seconds. Spec: `shared/spec/data-formats.md` §0, §1.4, §2.2-2.3, §3.2-3.3 and
//! `shared/spec/official-spec.md` §5.1, §5.5.

pub mod classes;
pub mod geometry;
pub mod grid;
pub mod lu;
pub mod path_serde;

pub use geometry::{GeometryError, PinholeCamera, Pose};
pub use grid::VoxelGridSpec;
