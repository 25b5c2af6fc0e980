//! The forecast prediction layout that `predict` writes and `eval` reads (grids and class ranges from data-formats.md §0, §2.2, §3.3; horizons from official-spec.md §9):
//!
//! - nuScenes / Occ3D: `DIR/<sample_token>.npz` holding one array `semantics`, uint8, shape
//!   `(3, 200, 200, 16)` = +1 s, +2 s, +3 s, each in Occ3D `[x][y][z]` C order, classes
//!   `0..=17` (17 = free). `<sample_token>` is the window's *current* keyframe.
//! - SemanticKITTI: `DIR/<SS>/<FFFFFF>.npz`, same key, shape `(3, 256, 256, 32)`, SSC classes
//!   `0..=19` (0 = empty; 255 = ignore is not a prediction). `<FFFFFF>` is the current frame `f`
//!   of the window whose targets are `f+10, f+20, f+30`.
//!
//! Besides the `.npz` files a prediction folder may hold what `forecastocc predict` writes next
//! to them ([`is_side_file`]): `predict.json` and the pictures `png/**/*.png`. `eval` reports
//! every other file (see `crate::evaluate::ExtraFiles`).
//!
//! Files are written atomically and deflated (like `np.savez_compressed`), so
//! `np.load(path)["semantics"]` reads them. The reader validates dtype, shape and value range;
//! every error names the file.

use std::path::{Path, PathBuf};

use occ_core::VoxelGridSpec;
use occ_core::classes::{KITTI_NUM_CLASSES, OCC3D_NUM_CLASSES};
use occ_data::OccDataError;
use occ_data::kitti::{frame_name, sequence_name};
use occ_data::npz::{Dtype, NpyArray, NpzCompression, NpzReader, write_npz};

/// The one array key of a prediction file.
pub const PREDICTION_KEY: &str = "semantics";

/// Number of forecast horizons (+1 s, +2 s, +3 s).
pub const NUM_HORIZONS: usize = 3;

/// Horizon labels in file order.
pub const HORIZON_LABELS: [&str; NUM_HORIZONS] = ["+1s", "+2s", "+3s"];

/// Which grid and class set a prediction uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ForecastGrid {
    /// Occ3D-nuScenes: 200x200x16, classes 0..=17.
    Occ3d,
    /// SemanticKITTI SSC: 256x256x32, classes 0..=19.
    Kitti,
}

impl ForecastGrid {
    /// The voxel grid.
    pub fn spec(self) -> VoxelGridSpec {
        match self {
            ForecastGrid::Occ3d => VoxelGridSpec::OCC3D,
            ForecastGrid::Kitti => VoxelGridSpec::KITTI,
        }
    }

    /// Number of valid prediction classes (values `0..num_classes`).
    pub fn num_classes(self) -> usize {
        match self {
            ForecastGrid::Occ3d => OCC3D_NUM_CLASSES,
            ForecastGrid::Kitti => KITTI_NUM_CLASSES,
        }
    }

    /// Voxels of one horizon.
    pub fn num_voxels(self) -> usize {
        self.spec().num_voxels()
    }

    /// Shape of the stored array: `(3, X, Y, Z)`.
    pub fn file_shape(self) -> [usize; 4] {
        let [x, y, z] = self.spec().dims;
        [NUM_HORIZONS, x, y, z]
    }
}

/// The key of a SemanticKITTI prediction: `<SS>/<FFFFFF>` (e.g. `08/000005`).
pub fn kitti_key(sequence: u32, frame: u32) -> String {
    format!("{}/{}", sequence_name(sequence), frame_name(frame))
}

/// The file of prediction `key` (a sample token, or [`kitti_key`]): `DIR/<key>.npz`.
pub fn prediction_path(dir: impl AsRef<Path>, key: &str) -> PathBuf {
    dir.as_ref().join(format!("{key}.npz"))
}

/// Rejects keys that would leave `dir` or name no file.
fn check_key(dir: &Path, key: &str) -> Result<(), OccDataError> {
    let bad = key.is_empty()
        || key.starts_with('/')
        || key.contains('\\')
        || key
            .split('/')
            .any(|part| part.is_empty() || part == "." || part == "..");
    if bad {
        return Err(OccDataError::invalid(
            dir,
            format!("prediction key {key:?} is not a sample token or SEQ/FRAME"),
        ));
    }
    Ok(())
}

/// Fails naming the horizon and voxel of the first value outside `0..num_classes`.
fn check_range(data: &[u8], grid: ForecastGrid, path: &Path) -> Result<(), OccDataError> {
    let n = grid.num_classes();
    let voxels = grid.num_voxels();
    match data.iter().position(|&v| usize::from(v) >= n) {
        None => Ok(()),
        Some(index) => {
            let (h, rest) = (index / voxels, index % voxels);
            let [i, j, k] = grid.spec().unravel(rest);
            Err(OccDataError::invalid(
                path,
                format!(
                    "array `{PREDICTION_KEY}` has value {} at horizon {} voxel ({i}, {j}, {k}), \
                     expected classes 0..{n}",
                    data[index],
                    HORIZON_LABELS[h.min(NUM_HORIZONS - 1)]
                ),
            ))
        }
    }
}

/// Whether `rel` (a path relative to a prediction folder, `/`-separated) is one of the files
/// `forecastocc predict` writes beside the predictions: `predict.json` or `png/**/*.png`.
pub fn is_side_file(rel: &str) -> bool {
    rel == "predict.json" || (rel.starts_with("png/") && rel.ends_with(".png"))
}

/// The prediction key of `rel` (a path relative to a prediction folder, `/`-separated): `rel`
/// without its `.npz` extension, or `None` for any other extension.
pub fn key_of(rel: &str) -> Option<&str> {
    rel.strip_suffix(".npz").filter(|k| !k.is_empty())
}

/// Writes the three horizons of `key` to `DIR/<key>.npz` atomically (deflated), after checking
/// their lengths and classes. Returns the path written.
///
/// # Errors
/// A bad key, a horizon of the wrong length, a class outside the grid's range, or I/O (each
/// naming the file).
pub fn write_forecast(
    dir: impl AsRef<Path>,
    key: &str,
    horizons: &[Vec<u8>; NUM_HORIZONS],
    grid: ForecastGrid,
) -> Result<PathBuf, OccDataError> {
    let dir = dir.as_ref();
    check_key(dir, key)?;
    let path = prediction_path(dir, key);
    let voxels = grid.num_voxels();
    if let Some((h, v)) = horizons.iter().enumerate().find(|(_, v)| v.len() != voxels) {
        return Err(OccDataError::invalid(
            &path,
            format!(
                "horizon {} has {} voxels, expected {voxels} ({:?})",
                HORIZON_LABELS[h],
                v.len(),
                grid.spec().dims
            ),
        ));
    }
    let data: Vec<u8> = horizons.concat();
    check_range(&data, grid, &path)?;
    let array = NpyArray::from_u8(grid.file_shape().to_vec(), data);
    write_npz(&path, &[(PREDICTION_KEY, &array)], NpzCompression::Deflated)?;
    Ok(path)
}

/// Reads and validates `DIR/<key>.npz`: the array `semantics` exists, is uint8 of shape
/// `(3, X, Y, Z)` and holds only classes `0..num_classes`.
///
/// # Errors
/// [`OccDataError::Io`] (missing file: `NotFound`, naming it), `MissingArray`, `WrongDtype`,
/// `WrongShape` or `Invalid` (value out of range, naming horizon and voxel), all naming the file.
pub fn read_forecast(
    dir: impl AsRef<Path>,
    key: &str,
    grid: ForecastGrid,
) -> Result<[Vec<u8>; NUM_HORIZONS], OccDataError> {
    let dir = dir.as_ref();
    check_key(dir, key)?;
    read_forecast_file(&prediction_path(dir, key), grid)
}

/// [`read_forecast`] for an explicit file.
///
/// # Errors
/// As [`read_forecast`].
pub fn read_forecast_file(
    path: &Path,
    grid: ForecastGrid,
) -> Result<[Vec<u8>; NUM_HORIZONS], OccDataError> {
    let mut npz = NpzReader::open(path)?;
    let array = npz.read(PREDICTION_KEY)?;
    array.check_dtype(&[Dtype::U8], PREDICTION_KEY, path)?;
    array.check_shape(&grid.file_shape(), PREDICTION_KEY, path)?;
    horizons_of(array, grid, path)
}

/// The range-checked horizons of a `semantics` array already known to have `grid`'s shape.
fn horizons_of(
    array: NpyArray,
    grid: ForecastGrid,
    path: &Path,
) -> Result<[Vec<u8>; NUM_HORIZONS], OccDataError> {
    let data = array.into_bytes();
    check_range(&data, grid, path)?;
    let voxels = grid.num_voxels();
    Ok(std::array::from_fn(|h| {
        data[h * voxels..(h + 1) * voxels].to_vec()
    }))
}

/// [`read_forecast_file`] for a file of either grid, told apart by the array's shape.
///
/// # Errors
/// As [`read_forecast`]; a shape of neither grid is `Invalid`, naming both shapes.
pub fn read_forecast_any(
    path: &Path,
) -> Result<(ForecastGrid, [Vec<u8>; NUM_HORIZONS]), OccDataError> {
    let mut npz = NpzReader::open(path)?;
    let array = npz.read(PREDICTION_KEY)?;
    array.check_dtype(&[Dtype::U8], PREDICTION_KEY, path)?;
    let grid = if array.shape() == ForecastGrid::Kitti.file_shape() {
        ForecastGrid::Kitti
    } else if array.shape() == ForecastGrid::Occ3d.file_shape() {
        ForecastGrid::Occ3d
    } else {
        return Err(OccDataError::invalid(
            path,
            format!(
                "`{PREDICTION_KEY}` has shape {:?}; a forecast is {:?} (Occ3D-nuScenes) or {:?} \
                 (SemanticKITTI)",
                array.shape(),
                ForecastGrid::Occ3d.file_shape(),
                ForecastGrid::Kitti.file_shape()
            ),
        ));
    };
    Ok((grid, horizons_of(array, grid, path)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn horizons(grid: ForecastGrid) -> [Vec<u8>; 3] {
        let n = grid.num_voxels();
        let c = grid.num_classes();
        std::array::from_fn(|h| (0..n).map(|i| ((i + h) % c) as u8).collect())
    }

    #[test]
    fn round_trip_both_grids_and_layout() {
        let dir = tempfile::tempdir().expect("tempdir");
        for (grid, key) in [
            (ForecastGrid::Occ3d, "0123abcd".to_string()),
            (ForecastGrid::Kitti, kitti_key(8, 5)),
        ] {
            let h = horizons(grid);
            let path = write_forecast(dir.path(), &key, &h, grid).expect("write");
            assert_eq!(path, prediction_path(dir.path(), &key));
            assert_eq!(read_forecast(dir.path(), &key, grid).expect("read"), h);
            assert_eq!(
                read_forecast_any(&path).expect("either grid"),
                (grid, h.clone())
            );
            let mut npz = NpzReader::open(&path).expect("open");
            assert_eq!(npz.keys(), [PREDICTION_KEY]);
            let a = npz.read(PREDICTION_KEY).expect("array");
            assert_eq!(a.shape(), grid.file_shape());
        }
        assert!(dir.path().join("08/000005.npz").is_file());
    }

    #[test]
    fn writer_rejects_bad_keys_lengths_and_classes() {
        let dir = tempfile::tempdir().expect("tempdir");
        let grid = ForecastGrid::Occ3d;
        let mut h = horizons(grid);
        for key in ["", "../x", "a//b", "/abs"] {
            assert!(
                write_forecast(dir.path(), key, &h, grid).is_err(),
                "{key:?}"
            );
        }
        h[2][7] = 18;
        let err = write_forecast(dir.path(), "tok", &h, grid)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("value 18 at horizon +3s voxel (0, 0, 7)"),
            "{err}"
        );
        h[1].pop();
        let err = write_forecast(dir.path(), "tok", &h, grid)
            .unwrap_err()
            .to_string();
        assert!(err.contains("horizon +2s has 639999 voxels"), "{err}");
        assert!(!prediction_path(dir.path(), "tok").exists());
    }

    #[test]
    fn reader_names_the_file_and_problem() {
        let dir = tempfile::tempdir().expect("tempdir");
        let grid = ForecastGrid::Kitti;
        let err = read_forecast(dir.path(), "08/000000", grid)
            .unwrap_err()
            .to_string();
        assert!(err.contains("08/000000.npz"), "{err}");
        // KITTI class 19 is valid there but the Occ3D grid has a different shape.
        let path = prediction_path(dir.path(), "bad");
        let wrong = NpyArray::from_u8(vec![200, 200, 16], vec![0; 640_000]);
        write_npz(&path, &[(PREDICTION_KEY, &wrong)], NpzCompression::Stored).expect("w");
        let err = read_forecast(dir.path(), "bad", ForecastGrid::Occ3d)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`semantics`")
                && err.contains("[200, 200, 16]")
                && err.contains("bad.npz"),
            "{err}"
        );
        let other = NpyArray::from_u8(vec![3, 200, 200, 16], vec![0; 1_920_000]);
        write_npz(&path, &[("arr_0", &other)], NpzCompression::Stored).expect("w");
        let err = read_forecast(dir.path(), "bad", ForecastGrid::Occ3d)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("`semantics` is missing") && err.contains("arr_0"),
            "{err}"
        );
    }

    #[test]
    fn fuzz_prediction_reader() {
        let dir = tempfile::tempdir().expect("tempdir");
        let grid = ForecastGrid::Occ3d;
        let src = write_forecast(dir.path(), "seed", &horizons(grid), grid).expect("write");
        let seed = std::fs::read(&src).expect("read");
        let path = dir.path().join("fuzz.npz");
        occ_data::testing::fuzz(
            "prediction",
            0x9ED,
            200,
            &seed,
            false,
            Some("fuzz.npz"),
            |b| {
                std::fs::write(&path, b).expect("write mutant");
                read_forecast_file(&path, grid)
                    .map(|_| ())
                    .map_err(|e| occ_data::error_chain(&e))
            },
        );
    }
}
