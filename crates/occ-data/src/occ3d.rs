//! Occ3D-nuScenes ground truth: `gts/<scene_name>/<sample_token>/labels.npz`
//! (data-formats.md §2.1-2.3, §5.2).
//!
//! Each file holds three uint8 arrays of shape (200, 200, 16), axis order `[x][y][z]`, C order,
//! in the ego frame of the keyframe ([`VoxelGridSpec::OCC3D`]):
//! - `semantics`: class ids 0..=17 ([`occ_core::classes::OCC3D_CLASS_NAMES`], 17 = free);
//! - `mask_lidar`, `mask_camera`: 0/1 visibility masks. The real files store them as uint8;
//!   readers also accept bool (`|b1`) resaves. Non-zero mask bytes are read as 1, which is what
//!   the official metric's `.astype(bool)` does.
//!
//! [`Occ3dLabels::write`] reproduces the real file: a `np.savez_compressed`-style archive
//! (deflate) with members `semantics.npy`, `mask_lidar.npy`, `mask_camera.npy` in that order,
//! each a v1.0 `|u1` array with numpy's 128-byte header.

use std::path::{Path, PathBuf};

use occ_core::classes::{OCC3D_FREE, OCC3D_NUM_CLASSES};
use occ_core::grid::VoxelGridSpec;

use crate::npz::{Dtype, NpyArray, NpzCompression, NpzReader, write_npz};
use crate::{OccDataError, Result};

/// Key of the semantic class array.
pub const SEMANTICS_KEY: &str = "semantics";
/// Key of the lidar visibility mask.
pub const MASK_LIDAR_KEY: &str = "mask_lidar";
/// Key of the camera visibility mask.
pub const MASK_CAMERA_KEY: &str = "mask_camera";
/// File name of every ground-truth file.
pub const LABELS_FILE_NAME: &str = "labels.npz";
/// Shape of every array: `[x, y, z]`.
pub const OCC3D_SHAPE: [usize; 3] = VoxelGridSpec::OCC3D.dims;
/// Number of voxels of every array.
pub const OCC3D_NUM_VOXELS: usize = OCC3D_SHAPE[0] * OCC3D_SHAPE[1] * OCC3D_SHAPE[2];

/// Path of the ground truth of one keyframe: `<root>/gts/<scene_name>/<sample_token>/labels.npz`.
pub fn gt_path(root: impl AsRef<Path>, scene_name: &str, sample_token: &str) -> PathBuf {
    root.as_ref()
        .join("gts")
        .join(scene_name)
        .join(sample_token)
        .join(LABELS_FILE_NAME)
}

/// One `labels.npz`: three C-order `[x][y][z]` arrays of [`OCC3D_NUM_VOXELS`] bytes each.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Occ3dLabels {
    /// Class per voxel, 0..=17 (17 = free).
    pub semantics: Vec<u8>,
    /// 1 where the voxel was observed by the accumulated lidar rays, else 0.
    pub mask_lidar: Vec<u8>,
    /// 1 where the voxel is observed in the current camera views, else 0.
    pub mask_camera: Vec<u8>,
}

impl Occ3dLabels {
    /// All voxels free, nothing observed.
    pub fn free() -> Self {
        Self {
            semantics: vec![OCC3D_FREE; OCC3D_NUM_VOXELS],
            mask_lidar: vec![0; OCC3D_NUM_VOXELS],
            mask_camera: vec![0; OCC3D_NUM_VOXELS],
        }
    }

    /// The class of voxel `(i, j, k)`, or `None` outside the grid.
    pub fn class_at(&self, [i, j, k]: [usize; 3]) -> Option<u8> {
        let [nx, ny, nz] = OCC3D_SHAPE;
        if i >= nx || j >= ny || k >= nz {
            return None;
        }
        self.semantics
            .get(VoxelGridSpec::OCC3D.linear_index([i, j, k]))
            .copied()
    }

    /// Reads and validates a `labels.npz`: all three arrays present, shape (200, 200, 16),
    /// `semantics` uint8 with values 0..=17, masks uint8 or bool.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let mut npz = NpzReader::open(path)?;
        let semantics = read_semantics_from(&mut npz)?;
        let mask_lidar = read_mask(&mut npz, MASK_LIDAR_KEY)?;
        let mask_camera = read_mask(&mut npz, MASK_CAMERA_KEY)?;
        Ok(Self {
            semantics,
            mask_lidar,
            mask_camera,
        })
    }

    /// Checks lengths and value ranges (semantics 0..=17, masks 0/1); the error names `path`.
    pub fn validate(&self, path: &Path) -> Result<()> {
        for (key, data, max) in [
            (SEMANTICS_KEY, &self.semantics, OCC3D_FREE),
            (MASK_LIDAR_KEY, &self.mask_lidar, 1),
            (MASK_CAMERA_KEY, &self.mask_camera, 1),
        ] {
            if data.len() != OCC3D_NUM_VOXELS {
                return Err(OccDataError::WrongShape {
                    key: key.to_string(),
                    expected: OCC3D_SHAPE.to_vec(),
                    got: vec![data.len()],
                    path: path.to_path_buf(),
                });
            }
            check_max(data, max, key, path)?;
        }
        Ok(())
    }

    /// Writes the file like the real Occ3D ground truth (see the module doc), atomically.
    /// Use [`NpzCompression::Deflated`] to match `np.savez_compressed`. The arrays are validated
    /// first, so an invalid label never reaches the disk.
    pub fn write(&self, path: impl AsRef<Path>, compression: NpzCompression) -> Result<()> {
        let path = path.as_ref();
        self.validate(path)?;
        let shape = OCC3D_SHAPE.to_vec();
        let semantics = NpyArray::from_u8(shape.clone(), self.semantics.clone());
        let mask_lidar = NpyArray::from_u8(shape.clone(), self.mask_lidar.clone());
        let mask_camera = NpyArray::from_u8(shape, self.mask_camera.clone());
        write_npz(
            path,
            &[
                (SEMANTICS_KEY, &semantics),
                (MASK_LIDAR_KEY, &mask_lidar),
                (MASK_CAMERA_KEY, &mask_camera),
            ],
            compression,
        )
    }
}

/// Reads only the validated `semantics` array of a `labels.npz` (the masks are not
/// decompressed). This is what the forecasting targets need (official-spec.md §8.2).
pub fn read_semantics(path: impl AsRef<Path>) -> Result<Vec<u8>> {
    let mut npz = NpzReader::open(path)?;
    read_semantics_from(&mut npz)
}

fn read_semantics_from(npz: &mut NpzReader) -> Result<Vec<u8>> {
    let array = npz.read(SEMANTICS_KEY)?;
    let path = npz.path();
    array.check_dtype(&[Dtype::U8], SEMANTICS_KEY, path)?;
    array.check_shape(&OCC3D_SHAPE, SEMANTICS_KEY, path)?;
    let data = array.into_bytes();
    check_max(&data, OCC3D_FREE, SEMANTICS_KEY, path)?;
    Ok(data)
}

fn read_mask(npz: &mut NpzReader, key: &str) -> Result<Vec<u8>> {
    let array = npz.read(key)?;
    let path = npz.path();
    array.check_dtype(&[Dtype::U8, Dtype::Bool], key, path)?;
    array.check_shape(&OCC3D_SHAPE, key, path)?;
    let mut data = array.into_bytes();
    for b in &mut data {
        *b = u8::from(*b != 0);
    }
    Ok(data)
}

/// Fails with [`OccDataError::Invalid`] naming the first voxel whose value exceeds `max`.
fn check_max(data: &[u8], max: u8, key: &str, path: &Path) -> Result<()> {
    match data.iter().position(|&v| v > max) {
        None => Ok(()),
        Some(index) => {
            let [i, j, k] = VoxelGridSpec::OCC3D.unravel(index);
            let what = if key == SEMANTICS_KEY {
                format!("class ids 0..={} ({OCC3D_NUM_CLASSES} classes)", OCC3D_FREE)
            } else {
                "0 or 1".to_string()
            };
            Err(OccDataError::invalid(
                path,
                format!(
                    "array `{key}` has value {} at voxel ({i}, {j}, {k}), expected {what}",
                    data[index]
                ),
            ))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Occ3dLabels {
        let mut l = Occ3dLabels::free();
        let g = VoxelGridSpec::OCC3D;
        for i in 0..200 {
            for j in 0..200 {
                l.semantics[g.linear_index([i, j, 0])] = 11;
                l.mask_lidar[g.linear_index([i, j, 0])] = 1;
                if i > 100 {
                    l.mask_camera[g.linear_index([i, j, 0])] = 1;
                }
            }
        }
        l.semantics[g.linear_index([3, 4, 5])] = 4;
        l.semantics[g.linear_index([199, 199, 15])] = 0;
        l
    }

    #[test]
    fn gt_path_layout() {
        let p = gt_path("/data/nuscenes", "scene-0061", "abc123");
        assert_eq!(
            p,
            Path::new("/data/nuscenes/gts/scene-0061/abc123/labels.npz")
        );
    }

    #[test]
    fn round_trip_both_compressions_and_real_file_layout() {
        let dir = tempfile::tempdir().expect("tempdir");
        let labels = sample();
        for c in [NpzCompression::Deflated, NpzCompression::Stored] {
            let path = gt_path(dir.path(), "scene-0001", "tok");
            labels.write(&path, c).expect("write");
            assert_eq!(Occ3dLabels::read(&path).expect("read"), labels);
            assert_eq!(read_semantics(&path).expect("semantics"), labels.semantics);
            assert_eq!(labels.class_at([3, 4, 5]), Some(4));
            assert_eq!(labels.class_at([200, 0, 0]), None);
            let npz = NpzReader::open(&path).expect("open");
            assert_eq!(
                npz.keys(),
                &[SEMANTICS_KEY, MASK_LIDAR_KEY, MASK_CAMERA_KEY]
            );
        }
    }

    #[test]
    fn semantics_value_18_is_rejected_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("labels.npz");
        let mut labels = sample();
        // Writing refuses it...
        labels.semantics[VoxelGridSpec::OCC3D.linear_index([1, 2, 3])] = 18;
        let err = labels.write(&path, NpzCompression::Stored).expect_err("18");
        assert!(
            err.to_string().contains("value 18 at voxel (1, 2, 3)"),
            "{err}"
        );
        assert!(!path.exists());
        // ...and reading a file that has it fails too.
        let shape = OCC3D_SHAPE.to_vec();
        let sem = NpyArray::from_u8(shape.clone(), labels.semantics.clone());
        let mask = NpyArray::from_u8(shape, labels.mask_lidar.clone());
        write_npz(
            &path,
            &[
                (SEMANTICS_KEY, &sem),
                (MASK_LIDAR_KEY, &mask),
                (MASK_CAMERA_KEY, &mask),
            ],
            NpzCompression::Stored,
        )
        .expect("raw write");
        for err in [
            Occ3dLabels::read(&path).expect_err("read"),
            read_semantics(&path).expect_err("semantics"),
        ] {
            assert!(
                matches!(&err, OccDataError::Invalid { path: p, .. } if p == &path),
                "{err:?}"
            );
            assert!(
                err.to_string().contains("`semantics` has value 18"),
                "{err}"
            );
        }
    }

    #[test]
    fn wrong_shape_dtype_and_missing_arrays_name_the_key() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("labels.npz");
        let good = NpyArray::from_u8(OCC3D_SHAPE.to_vec(), vec![17; OCC3D_NUM_VOXELS]);
        let mask = NpyArray::from_u8(OCC3D_SHAPE.to_vec(), vec![0; OCC3D_NUM_VOXELS]);
        let short = NpyArray::from_u8(vec![200, 200, 8], vec![0; 320_000]);
        let wide = NpyArray::from_u16(OCC3D_SHAPE.to_vec(), &vec![0; OCC3D_NUM_VOXELS]);

        write_npz(
            &path,
            &[
                (SEMANTICS_KEY, &good),
                (MASK_LIDAR_KEY, &short),
                (MASK_CAMERA_KEY, &mask),
            ],
            NpzCompression::Deflated,
        )
        .expect("write");
        match Occ3dLabels::read(&path).expect_err("shape") {
            OccDataError::WrongShape {
                key,
                expected,
                got,
                path: p,
            } => {
                assert_eq!(key, MASK_LIDAR_KEY);
                assert_eq!(expected, vec![200, 200, 16]);
                assert_eq!(got, vec![200, 200, 8]);
                assert_eq!(p, path);
            }
            other => panic!("wrong variant {other:?}"),
        }

        write_npz(
            &path,
            &[
                (SEMANTICS_KEY, &wide),
                (MASK_LIDAR_KEY, &mask),
                (MASK_CAMERA_KEY, &mask),
            ],
            NpzCompression::Deflated,
        )
        .expect("write");
        let err = read_semantics(&path).expect_err("dtype");
        assert!(matches!(&err, OccDataError::WrongDtype { key, .. } if key == SEMANTICS_KEY));
        assert!(err.to_string().contains("uint16"), "{err}");

        write_npz(&path, &[(SEMANTICS_KEY, &good)], NpzCompression::Deflated).expect("write");
        assert!(read_semantics(&path).is_ok());
        let err = Occ3dLabels::read(&path).expect_err("missing");
        assert!(matches!(&err, OccDataError::MissingArray { key, .. } if key == MASK_LIDAR_KEY));
    }

    #[test]
    fn bool_masks_are_accepted_and_normalised() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("labels.npz");
        let sem = NpyArray::from_u8(OCC3D_SHAPE.to_vec(), vec![17; OCC3D_NUM_VOXELS]);
        let mut bits = vec![false; OCC3D_NUM_VOXELS];
        bits[5] = true;
        let bool_mask = NpyArray::from_bool(OCC3D_SHAPE.to_vec(), &bits);
        let mut bytes = vec![0u8; OCC3D_NUM_VOXELS];
        bytes[7] = 255;
        let byte_mask = NpyArray::from_u8(OCC3D_SHAPE.to_vec(), bytes);
        write_npz(
            &path,
            &[
                (SEMANTICS_KEY, &sem),
                (MASK_LIDAR_KEY, &bool_mask),
                (MASK_CAMERA_KEY, &byte_mask),
            ],
            NpzCompression::Deflated,
        )
        .expect("write");
        let labels = Occ3dLabels::read(&path).expect("read");
        assert_eq!(
            labels
                .mask_lidar
                .iter()
                .map(|&b| usize::from(b))
                .sum::<usize>(),
            1
        );
        assert_eq!(labels.mask_lidar[5], 1);
        assert_eq!(labels.mask_camera[7], 1);
    }

    #[test]
    fn validate_rejects_wrong_lengths() {
        let mut labels = Occ3dLabels::free();
        labels.mask_camera.pop();
        let err = labels.validate(Path::new("x.npz")).expect_err("len");
        assert!(matches!(err, OccDataError::WrongShape { key, .. } if key == MASK_CAMERA_KEY));
    }
}
