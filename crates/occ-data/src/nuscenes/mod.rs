//! nuScenes v1.0: the 13 JSON tables, a validated in-memory database, the official splits,
//! camera channel orders and the LIDAR_TOP `.pcd.bin` format (data-formats.md §1).

pub mod db;
pub mod splits;
pub mod tables;

#[cfg(test)]
pub(crate) mod testdata;

use std::io::Write;
use std::path::Path;

pub use db::{NuScenes, NuScenesTables, table_path};
pub use splits::{Split, Version, split_of};
pub use tables::*;

use crate::atomic::write_atomic_with;
use crate::{OccDataError, Result};

/// The six cameras in the model's order (ForecastOcc/BEVDet `data_config.cams`,
/// data-formats.md §1.1). Every per-camera tensor of the pipeline uses this order.
pub const CAMS_FORECASTOCC: [&str; 6] = [
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
];

/// The six cameras in the order of the mmdet3d/Occ3D info converters (data-formats.md §1.1).
pub const CAMS_MMDET3D: [&str; 6] = [
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
];

/// The top lidar channel.
pub const LIDAR_TOP: &str = "LIDAR_TOP";

/// Floats per LIDAR_TOP point: x, y, z (metres, LIDAR_TOP frame), intensity, ring index.
pub const LIDAR_POINT_DIM: usize = 5;

const LIDAR_POINT_BYTES: usize = LIDAR_POINT_DIM * 4;

/// The names of the [`LIDAR_POINT_DIM`] values of a point, for error messages.
const LIDAR_FIELDS: [&str; LIDAR_POINT_DIM] = ["x", "y", "z", "intensity", "ring"];

/// Reads a LIDAR_TOP `.pcd.bin`: headerless little-endian f32, 5 per point (data-formats.md
/// §1.5).
///
/// # Errors
/// [`OccDataError::Io`] when the file cannot be read, [`OccDataError::WrongSize`] when its
/// length is not a multiple of 20 bytes, [`OccDataError::Invalid`] naming the first point
/// (0-based index) that holds a NaN or infinite value.
pub fn read_lidar_points(path: impl AsRef<Path>) -> Result<Vec<[f32; LIDAR_POINT_DIM]>> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| OccDataError::io(path, e))?;
    if bytes.len() % LIDAR_POINT_BYTES != 0 {
        return Err(OccDataError::WrongSize {
            expected: format!("a multiple of {LIDAR_POINT_BYTES}"),
            got: bytes.len() as u64,
            path: path.to_path_buf(),
        });
    }
    let points: Vec<[f32; LIDAR_POINT_DIM]> = bytes
        .chunks_exact(LIDAR_POINT_BYTES)
        .map(|chunk| {
            let mut point = [0f32; LIDAR_POINT_DIM];
            for (value, b) in point.iter_mut().zip(chunk.chunks_exact(4)) {
                *value = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
            }
            point
        })
        .collect();
    if let Some((index, point)) = points
        .iter()
        .enumerate()
        .find(|(_, p)| p.iter().any(|v| !v.is_finite()))
    {
        let field = point
            .iter()
            .position(|v| !v.is_finite())
            .map_or("?", |f| LIDAR_FIELDS[f]);
        return Err(OccDataError::invalid(
            path,
            format!("LiDAR point {index} has a non-finite {field} ({point:?})"),
        ));
    }
    Ok(points)
}

/// Writes a LIDAR_TOP `.pcd.bin` atomically (parent folders are created).
///
/// # Errors
/// [`OccDataError::Io`] naming the file.
pub fn write_lidar_points(path: impl AsRef<Path>, points: &[[f32; LIDAR_POINT_DIM]]) -> Result<()> {
    write_atomic_with(path.as_ref(), |w| {
        for point in points {
            for value in point {
                w.write_all(&value.to_le_bytes())?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lidar_points_round_trip_and_bad_size() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("samples/LIDAR_TOP/a.pcd.bin");
        let points = vec![[1.0, -2.5, 3.25, 7.0, 31.0], [0.0, 0.0, 0.0, 0.0, 0.0]];
        write_lidar_points(&path, &points).expect("write");
        assert_eq!(std::fs::metadata(&path).expect("meta").len(), 40);
        assert_eq!(read_lidar_points(&path).expect("read"), points);
        std::fs::write(&path, [0u8; 42]).expect("truncate");
        let err = read_lidar_points(&path).expect_err("bad size");
        assert!(
            matches!(err, OccDataError::WrongSize { got: 42, .. }),
            "{err}"
        );
        assert!(err.to_string().ends_with("a.pcd.bin"), "{err}");
    }

    // See: NaN/inf points reached the depth targets unnoticed.
    #[test]
    fn non_finite_lidar_points_name_the_point_and_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("samples/LIDAR_TOP/b.pcd.bin");
        let mut points = vec![[1.0, 2.0, 3.0, 4.0, 5.0]; 4];
        points[2][1] = f32::NAN;
        write_lidar_points(&path, &points).expect("write");
        let err = read_lidar_points(&path).expect_err("nan");
        let msg = err.to_string();
        assert!(
            matches!(&err, OccDataError::Invalid { path: p, .. } if *p == path),
            "{msg}"
        );
        assert!(msg.contains("LiDAR point 2 has a non-finite y"), "{msg}");
        assert!(msg.ends_with("b.pcd.bin"), "{msg}");
        points[2][1] = 0.0;
        points[3][4] = f32::INFINITY;
        write_lidar_points(&path, &points).expect("write");
        let msg = read_lidar_points(&path).expect_err("inf").to_string();
        assert!(msg.contains("point 3 has a non-finite ring"), "{msg}");
    }

    #[test]
    fn camera_orders_are_permutations() {
        let mut a = CAMS_FORECASTOCC.to_vec();
        let mut b = CAMS_MMDET3D.to_vec();
        assert_ne!(a, b);
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b);
    }
}
