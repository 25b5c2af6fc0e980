//! Bounded, deterministic "fuzz" loops over every reader of this crate: a few hundred mutants
//! of a valid input each ([`crate::testing::fuzz`]), asserting that every call returns `Ok` or
//! an error naming the file, and never panics.

use std::path::{Path, PathBuf};

use image::{ImageFormat, Rgb, RgbImage};

use crate::camera_input::{decode_image, decode_image_sized, image_dimensions};
use crate::error_chain;
use crate::kitti::VoxelFile;
use crate::kitti::calib::{KittiCalib, read_poses, read_times};
use crate::kitti::voxels::{
    KITTI_NUM_VOXELS, VoxelFrame, pack_bits, read_bits, read_label, read_ssc_label,
};
use crate::npz::{NpyArray, NpzCompression, NpzReader, encode_npy, read_npy, write_npz};
use crate::nuscenes::testdata::{SceneSpec, tiny_tables};
use crate::nuscenes::{NuScenes, TABLE_NAMES, read_lidar_points, write_lidar_points};
use crate::occ3d::{Occ3dLabels, read_semantics};
use crate::testing::fuzz;
use crate::{OccDataError, Result};

/// The error text `fuzz` checks (with its sources).
fn text<T>(r: Result<T>) -> std::result::Result<(), String> {
    r.map(|_| ()).map_err(|e: OccDataError| error_chain(&e))
}

/// Writes `bytes` to `path` (the test's own temp file).
fn put(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).expect("write mutant");
}

/// The file name of `path`, which every error must contain.
fn name(path: &Path) -> String {
    path.file_name()
        .expect("file name")
        .to_string_lossy()
        .into_owned()
}

fn sample_arrays() -> Vec<(&'static str, NpyArray)> {
    vec![
        (
            "a",
            NpyArray::from_f32(
                vec![3, 4],
                &(0..12).map(|i| i as f32 * 0.5).collect::<Vec<_>>(),
            ),
        ),
        ("b", NpyArray::from_u8(vec![5], vec![1, 2, 3, 4, 5])),
        ("c", NpyArray::from_i64(vec![], &[-7])),
        ("d", NpyArray::from_bool(vec![2, 1], &[true, false])),
    ]
}

#[test]
fn fuzz_npy_reader() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.npy");
    for (i, (_, array)) in sample_arrays().iter().enumerate() {
        let seed = encode_npy(array);
        put(&path, &seed);
        read_npy(&path).expect("seed reads");
        fuzz(
            "read_npy",
            0x4E50 + i as u64,
            100,
            &seed,
            true,
            Some("x.npy"),
            |b| {
                put(&path, b);
                text(read_npy(&path))
            },
        );
        fuzz(
            "decode_npy",
            0x4E51 + i as u64,
            100,
            &seed,
            true,
            Some("x.npy"),
            |b| text(crate::npz::decode_npy(b.to_vec(), "m", &path)),
        );
    }
    // The header text alone, re-framed with a consistent length field, so shape and descr
    // mutations reach the header parser and the size checks.
    let array = NpyArray::from_u16(vec![2, 3], &[1, 2, 3, 4, 5, 6]);
    let full = encode_npy(&array);
    let header = full[10..full.len() - array.bytes().len()].to_vec();
    fuzz(
        "npy header",
        0x4E52,
        300,
        &header,
        true,
        Some("x.npy"),
        |h| {
            let Ok(len) = u16::try_from(h.len()) else {
                return Ok(());
            };
            let mut b = b"\x93NUMPY\x01\x00".to_vec();
            b.extend_from_slice(&len.to_le_bytes());
            b.extend_from_slice(h);
            b.extend_from_slice(array.bytes());
            put(&path, &b);
            text(read_npy(&path)).and(text(crate::npz::decode_npy(b, "m", &path)))
        },
    );
}

#[test]
fn fuzz_npz_reader() {
    let dir = tempfile::tempdir().expect("tempdir");
    let src = dir.path().join("src.npz");
    let path = dir.path().join("x.npz");
    let arrays = sample_arrays();
    let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
    for (i, compression) in [NpzCompression::Stored, NpzCompression::Deflated]
        .into_iter()
        .enumerate()
    {
        write_npz(&src, &refs, compression).expect("write");
        let seed = std::fs::read(&src).expect("read");
        fuzz(
            "npz",
            0x4E5A + i as u64,
            300,
            &seed,
            false,
            Some("x.npz"),
            |b| {
                put(&path, b);
                let mut npz = NpzReader::open(&path).map_err(|e| error_chain(&e))?;
                text(npz.read_all())
            },
        );
    }
}

#[test]
fn fuzz_occ3d_labels() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("labels.npz");
    let mut labels = Occ3dLabels::free();
    for (i, v) in labels.semantics.iter_mut().enumerate().step_by(97) {
        *v = (i % 18) as u8;
    }
    labels.mask_lidar[..5000].fill(1);
    labels
        .write(&path, NpzCompression::Deflated)
        .expect("write");
    let seed = std::fs::read(&path).expect("read");
    fuzz(
        "occ3d labels.npz",
        0x0CC3D,
        200,
        &seed,
        false,
        Some("labels.npz"),
        |b| {
            put(&path, b);
            let semantics = text(read_semantics(&path));
            let all = Occ3dLabels::read(&path).and_then(|l| l.validate(&path).map(|()| l));
            semantics.and(text(all))
        },
    );
}

/// A tiny valid release in `dir` (`v1.0-mini`).
fn write_tiny_release(dir: &Path) -> PathBuf {
    let tables = tiny_tables(&[SceneSpec {
        name: "scene-0061",
        num_samples: 3,
    }]);
    tables.write(dir, "v1.0-mini").expect("write tables");
    NuScenes::load(dir, "v1.0-mini").expect("seed loads");
    dir.join("v1.0-mini")
}

#[test]
fn fuzz_nuscenes_tables() {
    let dir = tempfile::tempdir().expect("tempdir");
    let version_dir = write_tiny_release(dir.path());
    for (t, table) in TABLE_NAMES.iter().enumerate() {
        let file = version_dir.join(format!("{table}.json"));
        let seed = std::fs::read(&file).expect("read table");
        // Dangling-token errors name the referring table's file, which may be another table:
        // only the version folder is required in every error.
        fuzz(
            table,
            0x4E55 + t as u64,
            60,
            &seed,
            true,
            Some("v1.0-mini"),
            |b| {
                put(&file, b);
                text(NuScenes::load(dir.path(), "v1.0-mini"))
            },
        );
        put(&file, &seed);
    }
}

#[test]
fn fuzz_lidar_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("x.pcd.bin");
    let points: Vec<[f32; 5]> = (0..40)
        .map(|i| {
            let f = i as f32;
            [f * 0.3, -f, 1.5, f * 2.0, (i % 32) as f32]
        })
        .collect();
    write_lidar_points(&path, &points).expect("write");
    let seed = std::fs::read(&path).expect("read");
    fuzz(
        "pcd.bin",
        0x11DA,
        300,
        &seed,
        false,
        Some("x.pcd.bin"),
        |b| {
            put(&path, b);
            text(read_lidar_points(&path))
        },
    );
}

const CALIB: &str = "\
P0: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 0.000000000000e+00 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P1: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 -3.798145000000e+02 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 0.000000000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 0.000000000000e+00
P2: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 4.688783000000e+01 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 1.178601000000e-01 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 6.203223000000e-03
P3: 7.070912000000e+02 0.000000000000e+00 6.018873000000e+02 -3.334597000000e+02 0.000000000000e+00 7.070912000000e+02 1.831104000000e+02 1.930130000000e+00 0.000000000000e+00 0.000000000000e+00 1.000000000000e+00 3.318498000000e-03
Tr: 0.000000000000e+00 -1.000000000000e+00 0.000000000000e+00 -1.000000000000e-02 0.000000000000e+00 0.000000000000e+00 -1.000000000000e+00 -7.000000000000e-02 1.000000000000e+00 0.000000000000e+00 0.000000000000e+00 -2.700000000000e-01
";

const POSES: &str = "\
1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
9.999978e-01 5.272628e-04 -2.066935e-03 -4.690294e-02 -5.296506e-04 9.999992e-01 -1.154865e-03 -2.839928e-02 2.066324e-03 1.155958e-03 9.999971e-01 8.586941e-01
9.999910e-01 1.048972e-03 -4.131348e-03 -9.374345e-02 -1.058514e-03 9.999968e-01 -2.308104e-03 -5.676064e-02 4.128913e-03 2.312456e-03 9.999887e-01 1.716275e+00
";

const TIMES: &str = "0.000000e+00\n1.036224e-01\n2.072447e-01\n3.108669e-01\n";

#[test]
fn fuzz_kitti_text_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let calib = dir.path().join("calib.txt");
    put(&calib, CALIB.as_bytes());
    KittiCalib::read(&calib).expect("seed calib");
    fuzz(
        "calib.txt",
        0xCA11B,
        200,
        CALIB.as_bytes(),
        true,
        Some("calib.txt"),
        |b| {
            put(&calib, b);
            text(KittiCalib::read(&calib))
        },
    );
    let poses = dir.path().join("poses.txt");
    put(&poses, POSES.as_bytes());
    read_poses(&poses).expect("seed poses");
    fuzz(
        "poses.txt",
        0x9053,
        200,
        POSES.as_bytes(),
        true,
        Some("poses.txt"),
        |b| {
            put(&poses, b);
            text(read_poses(&poses))
        },
    );
    let times = dir.path().join("times.txt");
    put(&times, TIMES.as_bytes());
    read_times(&times).expect("seed times");
    fuzz(
        "times.txt",
        0x7135,
        200,
        TIMES.as_bytes(),
        true,
        Some("times.txt"),
        |b| {
            put(&times, b);
            text(read_times(&times))
        },
    );
}

#[test]
fn fuzz_kitti_voxel_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bits: Vec<bool> = (0..KITTI_NUM_VOXELS).map(|i| i % 7 == 0).collect();
    let packed = pack_bits(&bits);
    let labels: Vec<u8> = (0..KITTI_NUM_VOXELS)
        .flat_map(|i| [0u16, 10, 40, 50, 70][i % 5].to_le_bytes())
        .collect();
    for file in [VoxelFile::Bin, VoxelFile::Invalid, VoxelFile::Occluded] {
        let path = dir.path().join(file.file_name(0));
        put(&path, &packed);
        read_bits(&path).expect("seed bits");
    }
    let label_path = dir.path().join(VoxelFile::Label.file_name(0));
    put(&label_path, &labels);
    read_ssc_label(&label_path).expect("seed label");
    VoxelFrame::read(dir.path(), 0).expect("seed frame");

    let bin_path = dir.path().join(VoxelFile::Bin.file_name(0));
    let bin_name = name(&bin_path);
    fuzz(
        "voxel .bin",
        0xB1,
        100,
        &packed,
        false,
        Some(&bin_name),
        |b| {
            put(&bin_path, b);
            text(read_bits(&bin_path))
        },
    );
    let label_name = name(&label_path);
    fuzz(
        "voxel .label",
        0x1AB,
        30,
        &labels,
        false,
        Some(&label_name),
        |b| {
            put(&label_path, b);
            text(read_label(&label_path)).and(text(read_ssc_label(&label_path)))
        },
    );
    put(&bin_path, &packed);
    put(&label_path, &labels);
    for (i, file) in [VoxelFile::Invalid, VoxelFile::Occluded]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(file.file_name(0));
        let file_name = name(&path);
        fuzz(
            "voxel frame",
            0xF0 + i as u64,
            25,
            &packed,
            false,
            Some(&file_name),
            |b| {
                put(&path, b);
                text(VoxelFrame::read(dir.path(), 0))
            },
        );
        put(&path, &packed);
    }
}

/// A small valid image in `format`.
fn image_bytes(format: ImageFormat) -> Vec<u8> {
    let img = RgbImage::from_fn(24, 16, |x, y| Rgb([(x * 10) as u8, (y * 15) as u8, 128]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, format).expect("encode");
    out.into_inner()
}

#[test]
fn fuzz_camera_image_decode() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (i, (format, file)) in [(ImageFormat::Png, "x.png"), (ImageFormat::Jpeg, "x.jpg")]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(file);
        let seed = image_bytes(format);
        put(&path, &seed);
        decode_image(&path).expect("seed decodes");
        fuzz(file, 0x1A6 + i as u64, 300, &seed, false, Some(file), |b| {
            put(&path, b);
            let dims = text(image_dimensions(&path));
            let sized = text(decode_image_sized(&path, (24, 16), "test record"));
            dims.and(sized).and(text(decode_image(&path)))
        });
    }
}

/// The odd images of `tests/fixtures/images` (progressive and EXIF JPEGs, grey, CMYK, palette,
/// 16-bit; tools/parity/image_fixtures.py) as seeds: other decoder paths than the RGB seeds
/// above (progressive scans, one and four components, PLTE, 16-bit rows).
#[test]
fn fuzz_odd_image_decode() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/images");
    let dir = tempfile::tempdir().expect("tempdir");
    let mut names: Vec<String> = std::fs::read_dir(&fixtures)
        .expect("fixtures")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".jpg") || n.ends_with(".png"))
        .collect();
    names.sort();
    assert!(names.len() >= 10, "{names:?}");
    for (i, file) in names.iter().enumerate() {
        let seed = std::fs::read(fixtures.join(file)).expect("fixture");
        let path = dir.path().join(file);
        fuzz(file, 0x0DD + i as u64, 120, &seed, false, Some(file), |b| {
            put(&path, b);
            let dims = text(image_dimensions(&path));
            let sized = text(decode_image_sized(&path, (48, 32), "test record"));
            dims.and(sized).and(text(decode_image(&path)))
        });
    }
}

/// The data reused by the fuzz tests of `occ-eval` and `occ-train` are built there; this only
/// checks that a mutated valid input is mostly rejected, i.e. the mutations reach the parsers.
#[test]
fn fuzz_mutants_are_mostly_rejected() {
    let s = fuzz(
        "times.txt (sanity)",
        1,
        100,
        TIMES.as_bytes(),
        true,
        None,
        |b| {
            crate::kitti::calib::parse_times(&String::from_utf8_lossy(b), Path::new("t"))
                .map(|_| ())
                .map_err(|e| e.to_string())
        },
    );
    assert!(s.err > 30, "{s:?}");
}
