//! KITTI `velodyne/<FFFFFF>.bin` scans: float32 little-endian `x, y, z, reflectance` per point,
//! in the velodyne frame of the scan (data-formats.md §3.1). Training reads them for the LiDAR
//! depth targets of the monocular model (official-spec.md §4.3 on nuScenes, projected into
//! `image_2` through `calib.txt` here).

use std::path::Path;

use crate::atomic::write_atomic;
use crate::{OccDataError, Result};

/// Bytes per point (four float32).
pub const POINT_BYTES: usize = 16;

/// Reads a scan: one `[x, y, z, reflectance]` per point.
///
/// # Errors
/// An unreadable file, a size that is not a multiple of 16 bytes, or a non-finite coordinate
/// (each names the file; the last also the point).
pub fn read_velodyne(path: &Path) -> Result<Vec<[f32; 4]>> {
    let bytes = std::fs::read(path).map_err(|e| OccDataError::io(path, e))?;
    if !bytes.len().is_multiple_of(POINT_BYTES) {
        return Err(OccDataError::invalid(
            path,
            format!(
                "velodyne scan of {} bytes is not a whole number of 16-byte points (x, y, z, \
                 reflectance as float32): truncated?",
                bytes.len()
            ),
        ));
    }
    let points: Vec<[f32; 4]> = bytes
        .chunks_exact(POINT_BYTES)
        .map(|p| {
            std::array::from_fn(|i| f32::from_le_bytes(p[4 * i..4 * i + 4].try_into().unwrap()))
        })
        .collect();
    if let Some(i) = points
        .iter()
        .position(|p| !p[..3].iter().all(|v| v.is_finite()))
    {
        return Err(OccDataError::invalid(
            path,
            format!(
                "point {i} has a non-finite coordinate {:?}",
                &points[i][..3]
            ),
        ));
    }
    Ok(points)
}

/// Writes a scan (atomically: a temporary sibling, then a rename).
///
/// # Errors
/// I/O errors, naming the file.
pub fn write_velodyne(path: &Path, points: &[[f32; 4]]) -> Result<()> {
    let mut bytes = Vec::with_capacity(points.len() * POINT_BYTES);
    for p in points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scans_round_trip_and_bad_files_name_themselves() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("000000.bin");
        let points = vec![[1.0, -2.0, 0.5, 0.25], [10.0, 3.0, -1.5, 1.0]];
        write_velodyne(&path, &points).expect("write");
        assert_eq!(std::fs::metadata(&path).unwrap().len(), 32);
        assert_eq!(read_velodyne(&path).expect("read"), points);
        std::fs::write(&path, [0u8; 20]).unwrap();
        let err = read_velodyne(&path).expect_err("truncated").to_string();
        assert!(
            err.contains("000000.bin") && err.contains("16-byte"),
            "{err}"
        );
        let mut nan = Vec::new();
        for v in [f32::NAN, 0.0, 0.0, 0.0] {
            nan.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&path, nan).unwrap();
        let err = read_velodyne(&path).expect_err("nan").to_string();
        assert!(
            err.contains("point 0") && err.contains("non-finite"),
            "{err}"
        );
    }
}
