//! Reads every fixture written by numpy (`tools/make_npz_fixtures.py`, see
//! `tests/fixtures/npz/README.md`) and checks the values exactly against the script's formulas.
//! Also checks that our writer's `.npy` bytes equal numpy's for the same arrays.

use std::path::{Path, PathBuf};

use occ_data::OccDataError;
use occ_data::npz::{
    Dtype, NpyArray, NpzCompression, NpzReader, encode_npy, read_npy, read_npz, write_npz,
};
use occ_data::occ3d::{self, OCC3D_NUM_VOXELS, Occ3dLabels};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/npz")
        .join(name)
}

/// `np.arange(n) % modulo` as i64.
fn arange_mod(n: usize, modulo: i64) -> Vec<i64> {
    (0..n as i64).map(|v| v % modulo).collect()
}

/// The raw bytes of one member of a zip, read with the zip crate directly.
fn member_bytes(path: &Path, member: &str) -> Vec<u8> {
    use std::io::Read;
    let file = std::fs::File::open(path).expect("open");
    let mut zip = zip::ZipArchive::new(file).expect("zip");
    let mut out = Vec::new();
    zip.by_name(member)
        .expect("member")
        .read_to_end(&mut out)
        .expect("read");
    out
}

#[test]
fn stored_npz_with_zip64_local_headers() {
    let path = fixture("stored.npz");
    let bytes = std::fs::read(&path).expect("read");
    // numpy's force_zip64 local header: version needed 45, sizes 0xFFFFFFFF (§4.2).
    assert_eq!(u16::from_le_bytes([bytes[4], bytes[5]]), 45);
    assert_eq!(&bytes[18..26], &[0xFF; 8]);
    assert_eq!(u16::from_le_bytes([bytes[8], bytes[9]]), 0, "stored");

    let mut npz = NpzReader::open(&path).expect("open");
    // Keywords first, then the positional array.
    assert_eq!(npz.keys(), &["semantics", "mask", "arr_0"]);
    let sem = npz.read("semantics").expect("semantics");
    assert_eq!(sem.shape(), &[4, 3, 2]);
    let want: Vec<u8> = arange_mod(24, 18).iter().map(|&v| v as u8).collect();
    assert_eq!(sem.as_u8(), Some(want.as_slice()));

    let mask = npz.read("mask").expect("mask");
    assert_eq!(mask.dtype(), Dtype::Bool);
    let want: Vec<bool> = arange_mod(24, 3).iter().map(|&v| v == 1).collect();
    assert_eq!(mask.to_bool_vec(), Some(want));

    let arr0 = npz.read("arr_0").expect("arr_0");
    assert_eq!(arr0.shape(), &[3, 4, 2]);
    let want: Vec<f32> = arange_mod(24, 7).iter().map(|&v| v as f32 * 0.5).collect();
    assert_eq!(arr0.to_f32_vec(), Some(want));

    // Our encoder reproduces numpy's member bytes exactly.
    for (key, array) in [("semantics", &sem), ("mask", &mask), ("arr_0", &arr0)] {
        assert_eq!(
            encode_npy(array),
            member_bytes(&path, &format!("{key}.npy")),
            "{key}"
        );
    }
}

#[test]
fn compressed_npz() {
    let path = fixture("compressed.npz");
    let arrays = read_npz(&path).expect("read");
    let keys: Vec<&str> = arrays.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, ["semantics", "mask", "depth", "raw"]);
    let get = |k: &str| &arrays.iter().find(|(key, _)| key == k).expect(k).1;

    let want: Vec<u8> = arange_mod(24, 18).iter().map(|&v| v as u8).collect();
    assert_eq!(get("semantics").as_u8(), Some(want.as_slice()));
    let depth = get("depth");
    assert_eq!(depth.shape(), &[5]);
    assert_eq!(
        depth.to_f32_vec(),
        Some(vec![0.0, -1.25, -2.5, -3.75, -5.0])
    );
    let raw = get("raw");
    assert_eq!((raw.dtype(), raw.shape()), (Dtype::U16, &[2usize, 3][..]));
    assert_eq!(
        raw.to_u16_vec(),
        Some(vec![0, 10000, 20000, 30000, 40000, 50000])
    );
    for (key, array) in &arrays {
        assert_eq!(
            encode_npy(array),
            member_bytes(&path, &format!("{key}.npy")),
            "{key}"
        );
    }
}

#[test]
fn every_dtype() {
    let mut npz = NpzReader::open(fixture("dtypes.npz")).expect("open");
    let a = |npz: &mut NpzReader, k: &str| npz.read(k).expect(k);
    let int8: Vec<i8> = (0..6).map(|v: i8| v - 3).collect();
    assert_eq!(a(&mut npz, "int8").to_i8_vec(), Some(int8));
    assert_eq!(a(&mut npz, "int16").to_i16_vec(), Some(vec![-2, -1, 0]));
    let int32 = a(&mut npz, "int32");
    assert_eq!(int32.shape(), &[2, 2]);
    assert_eq!(
        int32.to_i32_vec(),
        Some(vec![0, -100_000, -200_000, -300_000])
    );
    let t40 = 1i64 << 40;
    assert_eq!(
        a(&mut npz, "int64").to_i64_vec(),
        Some(vec![0, -t40, -2 * t40])
    );
    assert_eq!(
        a(&mut npz, "uint32").to_u32_vec(),
        Some(vec![0, 1_000_000_000, 2_000_000_000])
    );
    assert_eq!(a(&mut npz, "uint64").to_u64_vec(), Some(vec![0, 1 << 63]));
    let f64s = a(&mut npz, "float64").to_f64_vec().expect("f64");
    assert_eq!(f64s, vec![0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]);
}

#[test]
fn submission_positional_array() {
    let mut npz = NpzReader::open(fixture("submission_arr_0.npz")).expect("open");
    assert_eq!(npz.keys(), &["arr_0"]);
    let a = npz.read("arr_0").expect("arr_0");
    let want: Vec<u8> = arange_mod(24, 18).iter().map(|&v| v as u8).collect();
    assert_eq!(a.into_u8(), Some(want));
}

/// The formula of `occ3d_like()` in the fixture script.
fn occ3d_expected() -> Occ3dLabels {
    let mut l = Occ3dLabels {
        semantics: vec![17; OCC3D_NUM_VOXELS],
        mask_lidar: vec![0; OCC3D_NUM_VOXELS],
        mask_camera: vec![0; OCC3D_NUM_VOXELS],
    };
    for i in 0..200 {
        for j in 0..200 {
            for k in 0..16 {
                let n = (i * 200 + j) * 16 + k;
                if k == 0 {
                    l.semantics[n] = 11;
                }
                if (10..20).contains(&i) && (30..40).contains(&j) && (1..4).contains(&k) {
                    l.semantics[n] = 4;
                }
                if i == 199 && j == 0 {
                    l.semantics[n] = 0;
                }
                l.mask_lidar[n] = u8::from(k < 8);
                l.mask_camera[n] = u8::from(k < 8 && i >= 100);
            }
        }
    }
    l
}

#[test]
fn occ3d_labels_from_numpy_uint8_and_bool_masks() {
    let want = occ3d_expected();
    for name in ["occ3d_labels.npz", "occ3d_labels_bool_masks.npz"] {
        let path = fixture(name);
        let got = Occ3dLabels::read(&path).expect(name);
        assert!(got == want, "{name} differs from the formula");
        assert_eq!(
            occ3d::read_semantics(&path).expect("semantics"),
            want.semantics
        );
    }
    let mut npz = NpzReader::open(fixture("occ3d_labels_bool_masks.npz")).expect("open");
    assert_eq!(npz.read("mask_camera").expect("mask").dtype(), Dtype::Bool);

    // Our writer's members are byte-identical to numpy's for the uint8 file.
    let dir = tempfile::tempdir().expect("tempdir");
    let ours = dir.path().join("labels.npz");
    want.write(&ours, NpzCompression::Deflated).expect("write");
    for key in ["semantics", "mask_lidar", "mask_camera"] {
        let member = format!("{key}.npy");
        assert_eq!(
            member_bytes(&ours, &member),
            member_bytes(&fixture("occ3d_labels.npz"), &member),
            "{key}"
        );
    }
}

#[test]
fn lone_npy_files() {
    let f32s = read_npy(fixture("float32.npy")).expect("float32");
    assert_eq!(f32s.shape(), &[2, 3]);
    assert_eq!(
        f32s.to_f32_vec(),
        Some(vec![-1.0, -0.75, -0.5, -0.25, 0.0, 0.25])
    );
    let u16s = read_npy(fixture("uint16.npy")).expect("uint16");
    let want: Vec<u16> = (0..7).map(|v| v * 9000).collect();
    assert_eq!(u16s.to_u16_vec(), Some(want));
    let bools = read_npy(fixture("bool.npy")).expect("bool");
    assert_eq!(
        bools.to_bool_vec(),
        Some((0..10).map(|v| v % 2 == 0).collect())
    );
    let scalar = read_npy(fixture("scalar_f8.npy")).expect("scalar");
    assert_eq!(scalar.shape(), &[] as &[usize]);
    assert_eq!(scalar.to_f64_vec(), Some(vec![3.5]));

    // Little-endian C-order files re-encode to numpy's exact bytes.
    for name in ["float32.npy", "uint16.npy", "bool.npy", "scalar_f8.npy"] {
        let a = read_npy(fixture(name)).expect(name);
        assert_eq!(
            encode_npy(&a),
            std::fs::read(fixture(name)).expect("read"),
            "{name}"
        );
    }
}

#[test]
fn big_endian_fortran_and_header_versions() {
    let be = read_npy(fixture("big_endian_u2.npy")).expect("be u2");
    assert_eq!(be.dtype(), Dtype::U16);
    assert_eq!(be.to_u16_vec(), Some(vec![0, 300, 600, 900, 1200, 1500]));
    let be = read_npy(fixture("big_endian_f8.npy")).expect("be f8");
    assert_eq!(be.to_f64_vec(), Some(vec![-1.5, -0.5, 0.5]));

    // np.asfortranarray(arange(24).reshape(2, 3, 4)): C-order values after our transpose.
    let f = read_npy(fixture("fortran_i4.npy")).expect("fortran");
    assert_eq!(f.shape(), &[2, 3, 4]);
    assert_eq!(f.to_i32_vec(), Some((0..24).collect()));

    for name in ["v2_header_i2.npy", "v3_header_i2.npy"] {
        let a = read_npy(fixture(name)).expect(name);
        assert_eq!(a.shape(), &[3, 2]);
        assert_eq!(a.to_i16_vec(), Some(vec![-3, -2, -1, 0, 1, 2]), "{name}");
    }
}

#[test]
fn truncated_numpy_npz_is_a_zip_error_and_short_member_an_npy_error() {
    let dir = tempfile::tempdir().expect("tempdir");
    let bytes = std::fs::read(fixture("occ3d_labels.npz")).expect("read");
    let path = dir.path().join("labels.npz");
    std::fs::write(&path, &bytes[..bytes.len() - 40]).expect("write");
    let err = Occ3dLabels::read(&path).expect_err("truncated");
    assert!(
        matches!(&err, OccDataError::Zip { path: p, .. } if p == &path),
        "{err:?}"
    );
    assert!(err.to_string().ends_with("labels.npz"), "{err}");

    // A well-formed zip whose member is one element short.
    let a = NpyArray::from_u8(vec![2, 2], vec![1, 2, 3, 4]);
    let mut image = encode_npy(&a);
    image.pop();
    let short = dir.path().join("short.npz");
    {
        use std::io::Write;
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&short).expect("create"));
        zip.start_file("semantics.npy", zip::write::SimpleFileOptions::default())
            .expect("start");
        zip.write_all(&image).expect("write");
        zip.finish().expect("finish");
    }
    let err = NpzReader::open(&short)
        .expect("open")
        .read("semantics")
        .expect_err("short");
    match err {
        OccDataError::Npy {
            member,
            reason,
            path,
        } => {
            assert_eq!(member, "semantics");
            assert!(reason.contains("truncated data"), "{reason}");
            assert_eq!(path, short);
        }
        other => panic!("wrong variant {other:?}"),
    }
}

#[test]
fn our_npz_round_trips_through_the_reader_like_numpy_fixtures() {
    // A rewrite of the numpy fixture with our writer reads back identical arrays.
    let dir = tempfile::tempdir().expect("tempdir");
    let arrays = read_npz(fixture("compressed.npz")).expect("read");
    let refs: Vec<(&str, &NpyArray)> = arrays.iter().map(|(k, a)| (k.as_str(), a)).collect();
    for c in [NpzCompression::Stored, NpzCompression::Deflated] {
        let path = dir.path().join("re.npz");
        write_npz(&path, &refs, c).expect("write");
        assert_eq!(read_npz(&path).expect("read"), arrays);
    }
}
