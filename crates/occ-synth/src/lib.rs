//! The synthetic world: the embedded default dataset of forecastocc. A procedural driving world
//! is ray cast into nuScenes-rig camera images and LiDAR sweeps, voxelised into Occ3D labels
//! with ray-cast visibility masks, and written in the real on-disk formats (data-formats.md §5).
