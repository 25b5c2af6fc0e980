//! Per-pixel semantic targets of the camera images: each LiDAR point takes the class of the
//! Occ3D voxel it falls in (official-spec.md §4.3's projection, the same nearest point per
//! pixel as the depth targets), so a pixel's label is the class of the surface its depth
//! target hits. Not part of the official recipe: an auxiliary image-level signal for a model
//! trained from random weights (the demo's, docs/demo-recipe.md "The demo's recipe"). Works on any
//! nuScenes + Occ3D set: the labels come from `labels.npz`, not from lidarseg.

use glam::DVec3;
use occ_core::VoxelGridSpec;
use occ_core::classes::OCC3D_FREE;

use super::NUM_CAMS;
use super::depth_targets::camera_nearest_points;
use super::window_inputs::WindowInputs;
use crate::Result;
use crate::nuscenes::{CAMS_FORECASTOCC, LIDAR_TOP, NuScenes, read_lidar_points};

/// Label of a pixel without a labelled point.
pub const NO_LABEL: u8 = 255;

/// The Occ3D class of a point in the ego frame of the labels: its voxel's class, or when that
/// voxel is free (a hit on a voxel face) the first occupied one of the voxel below, above,
/// and the four horizontal neighbours; [`NO_LABEL`] outside the grid or with all of them free.
pub fn point_class(semantics: &[u8], p_ego: DVec3) -> u8 {
    let grid = VoxelGridSpec::OCC3D;
    let Some([i, j, k]) = grid.index_floor(p_ego) else {
        return NO_LABEL;
    };
    let [nx, ny, nz] = grid.dims;
    let offsets: [[isize; 3]; 7] = [
        [0, 0, 0],
        [0, 0, -1],
        [0, 0, 1],
        [-1, 0, 0],
        [1, 0, 0],
        [0, -1, 0],
        [0, 1, 0],
    ];
    for [di, dj, dk] in offsets {
        let (Some(a), Some(b), Some(c)) = (
            i.checked_add_signed(di).filter(|&a| a < nx),
            j.checked_add_signed(dj).filter(|&b| b < ny),
            k.checked_add_signed(dk).filter(|&c| c < nz),
        ) else {
            continue;
        };
        match semantics.get(grid.linear_index([a, b, c])) {
            Some(&class) if class != OCC3D_FREE => return class,
            _ => {}
        }
    }
    NO_LABEL
}

/// Semantic targets of one keyframe for all cameras, `[N, h, w]` (camera order
/// [`CAMS_FORECASTOCC`], the augmented image of `inputs` frame 0 as [`super::depth_targets`]):
/// the [`point_class`] of the pixel's nearest LiDAR point, [`NO_LABEL`] where none lands.
/// `semantics` is the keyframe's Occ3D `semantics` array (`[200][200][16]`).
///
/// # Errors
/// A missing keyframe, an unreadable or wrongly sized `.pcd.bin`.
pub fn semantic_targets(
    nusc: &NuScenes,
    sample_token: &str,
    inputs: &WindowInputs,
    semantics: &[u8],
) -> Result<Vec<u8>> {
    let lidar = nusc.keyframe(sample_token, LIDAR_TOP)?;
    let points = read_lidar_points(nusc.file_path(&lidar.token)?)?;
    let ego_from_lidar = nusc.ego_from_sensor(&lidar.token)?;
    let classes: Vec<u8> = points
        .iter()
        .map(|p| {
            let p = DVec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            point_class(semantics, ego_from_lidar.transform_point(p))
        })
        .collect();
    let mut out = Vec::with_capacity(NUM_CAMS * inputs.height * inputs.width);
    for cam in 0..CAMS_FORECASTOCC.len() {
        let hits = camera_nearest_points(nusc, sample_token, &lidar.token, cam, inputs, &points)?;
        out.extend(
            hits.into_iter()
                .map(|hit| hit.map_or(NO_LABEL, |(_, index)| classes[index])),
        );
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_takes_its_voxels_class_or_an_occupied_neighbours() {
        let grid = VoxelGridSpec::OCC3D;
        let mut sem = vec![OCC3D_FREE; grid.num_voxels()];
        // voxel (100, 100, 2) spans x, y in [0, 0.4) and z in [-0.2, 0.2)
        sem[grid.linear_index([100, 100, 2])] = 11; // driveable surface
        assert_eq!(point_class(&sem, DVec3::new(0.1, 0.1, 0.0)), 11);
        // the voxel above is free: the one below it is taken
        assert_eq!(point_class(&sem, DVec3::new(0.1, 0.1, 0.25)), 11);
        // beside it: the neighbour in -x
        assert_eq!(point_class(&sem, DVec3::new(0.5, 0.1, 0.0)), 11);
        // two voxels away: nothing
        assert_eq!(point_class(&sem, DVec3::new(0.9, 0.1, 0.0)), NO_LABEL);
        // outside the grid
        assert_eq!(point_class(&sem, DVec3::new(45.0, 0.0, 0.0)), NO_LABEL);
        // the voxel's own class wins over a neighbour's
        sem[grid.linear_index([100, 100, 3])] = 15; // manmade
        assert_eq!(point_class(&sem, DVec3::new(0.1, 0.1, 0.25)), 15);
    }
}
