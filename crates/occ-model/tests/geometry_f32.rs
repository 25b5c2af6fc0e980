//! The official float32 geometry, bit for bit: frusta, lift, voxel index and stereo sampling grid
//! of [`GeometryPrecision::F32`] against the values PyTorch computed with the official code's
//! operations (fixture `geometry_f32`, `tools/parity/export_fixtures.py geometry_f32`: three
//! cameras at 256x704, one with a training augmentation).
//!
//! Spec: official-spec.md §1.5 (geometry cast to float32), §5.2 (frusta), §5.4 (`gen_grid`),
//! §5.5 (lift, truncating voxel index).

use crate::common::Io;
use occ_core::VoxelGridSpec;
use occ_model::view::stereo::stereo_grid_values;
use occ_model::view::{CameraGeometry, DepthBins, Frustum, GeometryPrecision, IDENTITY3};

const BINS: DepthBins = DepthBins {
    start_m: 1.0,
    stop_m: 45.0,
    step_m: 0.5,
};

fn cams(io: &Io) -> Vec<CameraGeometry> {
    let intrins = io.mat3s("intrins");
    let post_rot = io.mat3s("post_rot");
    let post_tran = io.vec3s("post_tran");
    let s2k = io.mat4s("sensor2keyego");
    (0..intrins.len())
        .map(|i| CameraGeometry {
            intrins: intrins[i],
            post_rot: post_rot[i],
            post_tran: post_tran[i],
            sensor2keyego: s2k[i],
        })
        .collect()
}

fn f32s(io: &Io, key: &str) -> Vec<f32> {
    io.raw(key).to_f32_vec().expect("f32")
}

/// Indices where `got != expected` bit for bit (both as f32).
fn mismatches(got: &[f32], expected: &[f32]) -> Vec<usize> {
    assert_eq!(got.len(), expected.len());
    (0..got.len())
        .filter(|&i| got[i].to_bits() != expected[i].to_bits())
        .collect()
}

#[test]
fn frusta_are_torch_linspace_and_arange() {
    let io = Io::open("geometry_f32");
    for (feat, us, vs) in [([16, 44], "us16", "vs16"), ([64, 176], "us4", "vs4")] {
        let f = Frustum::new([256, 704], feat, BINS, GeometryPrecision::F32);
        let narrow = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        assert!(
            mismatches(&narrow(&f.us), &f32s(&io, us)).is_empty(),
            "{us}"
        );
        assert!(
            mismatches(&narrow(&f.vs), &f32s(&io, vs)).is_empty(),
            "{vs}"
        );
        assert!(mismatches(&narrow(&f.depths), &f32s(&io, "depths")).is_empty());
    }
}

#[test]
fn lift_and_voxel_index_match_pytorch_bit_for_bit() {
    let io = Io::open("geometry_f32");
    let cams = cams(&io);
    let frustum = Frustum::new([256, 704], [16, 44], BINS, GeometryPrecision::F32);
    let lifted: Vec<f32> = cams
        .iter()
        .flat_map(|c| frustum.lift(c, &IDENTITY3))
        .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let index = io.raw("lift_index").to_i64_vec().expect("i64");
    let got: Vec<f32> = index
        .iter()
        .flat_map(|&i| {
            let b = i as usize * 3;
            [lifted[b], lifted[b + 1], lifted[b + 2]]
        })
        .collect();
    let bad = mismatches(&got, &f32s(&io, "lift"));
    assert!(
        bad.is_empty(),
        "{} of {} lifted coordinates differ from PyTorch's",
        bad.len(),
        got.len()
    );

    let grid = VoxelGridSpec::OCC3D;
    // the fixture's linear index, -1 outside
    let linear = |v: Option<[usize; 3]>| v.map_or(-1, |[x, y, z]| ((z * 200 + y) * 200 + x) as i32);
    let voxels: Vec<i32> = cams
        .iter()
        .flat_map(|c| frustum.voxels(c, &IDENTITY3, &grid))
        .map(linear)
        .collect();
    let expected = io.raw("voxel").to_i32_vec().expect("i32");
    let differ = voxels.iter().zip(&expected).filter(|(a, b)| a != b).count();
    assert_eq!(
        differ,
        0,
        "{differ} of {} voxel indices differ",
        voxels.len()
    );

    // For the record (`-- --nocapture`): how many points the f64 geometry puts elsewhere.
    let f64_frustum = Frustum::new([256, 704], [16, 44], BINS, GeometryPrecision::F64);
    let moved = cams
        .iter()
        .flat_map(|c| f64_frustum.voxels(c, &IDENTITY3, &grid))
        .map(linear)
        .zip(&expected)
        .filter(|(a, b)| a != *b)
        .count();
    println!(
        "geometry_f32: {moved} of {} frustum points land in another voxel with F64",
        voxels.len()
    );
}

#[test]
fn stereo_grid_matches_pytorch_bit_for_bit() {
    let io = Io::open("geometry_f32");
    let cams = cams(&io);
    let curr2adj = io.mat4s("curr2adj");
    let frustum = Frustum::new([256, 704], [64, 176], BINS, GeometryPrecision::F32);
    let grid = stereo_grid_values(&frustum, &cams, &curr2adj, [256, 704]);
    let index = io.raw("grid_index").to_i64_vec().expect("i64");
    let got: Vec<f32> = index
        .iter()
        .flat_map(|&i| [grid[i as usize * 2], grid[i as usize * 2 + 1]])
        .collect();
    let expected = f32s(&io, "grid");
    let behind = expected.iter().filter(|&&v| v == -2.0).count();
    assert!(
        behind > 0,
        "the fixture exercises points behind the older camera"
    );
    let bad = mismatches(&got, &expected);
    assert!(
        bad.is_empty(),
        "{} of {} grid values differ from PyTorch's; first at stored point {}: {} vs {}",
        bad.len(),
        got.len(),
        bad[0] / 2,
        got[bad[0]],
        expected[bad[0]]
    );
}
