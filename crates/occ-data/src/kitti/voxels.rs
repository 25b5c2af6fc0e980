//! SemanticKITTI SSC voxel files (data-formats.md §3.2, §3.3, §5.3).
//!
//! Every file covers the 256 x 256 x 32 grid of [`VoxelGridSpec::KITTI`] in C order
//! (`x·(256·32) + y·32 + z`, z fastest):
//! - `.bin`, `.invalid`, `.occluded`: one bit per voxel, 262,144 bytes; byte `n` holds voxels
//!   `8n..8n+7` **MSB first** (bit 7 = voxel `8n`);
//! - `.label`: one little-endian u16 raw SemanticKITTI id per voxel, 4,194,304 bytes.
//!
//! Raw ids are mapped to the 20 SSC classes with the official LUT
//! ([`occ_core::classes::kitti_ssc_class`]: raw 0 = empty, raw 1/52/99 = 255 ignore);
//! prediction files hold raw ids again ([`KITTI_LEARNING_MAP_INV`]). A raw id that is not a key
//! of `learning_map` (data-formats.md §3.3) is a corrupt or foreign label file: the readers that
//! feed the SSC remap ([`read_ssc_label`], [`VoxelFrame::read`], and through them training and
//! evaluation) fail naming the file and the id instead of mapping it to ignore. [`read_label`]
//! itself returns any id (the dataset inspector counts unknown ids).

use std::io::Read;
use std::path::Path;

use occ_core::classes::{
    KITTI_IGNORE, KITTI_LEARNING_MAP, KITTI_LEARNING_MAP_INV, KITTI_NUM_CLASSES, kitti_ssc_lut,
};
use occ_core::grid::VoxelGridSpec;

use super::layout::VoxelFile;
use crate::atomic::write_atomic;
use crate::{OccDataError, Result};

/// Number of voxels of every SemanticKITTI voxel file.
pub const KITTI_NUM_VOXELS: usize =
    VoxelGridSpec::KITTI.dims[0] * VoxelGridSpec::KITTI.dims[1] * VoxelGridSpec::KITTI.dims[2];
/// Size of a bit-packed file (`.bin`, `.invalid`, `.occluded`).
pub const PACKED_FILE_BYTES: usize = KITTI_NUM_VOXELS / 8;
/// Size of a `.label` file.
pub const LABEL_FILE_BYTES: usize = KITTI_NUM_VOXELS * 2;

/// Packs one flag per voxel into bytes, MSB first (`bits.len()` rounded up to whole bytes).
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    bits.chunks(8)
        .map(|chunk| {
            chunk
                .iter()
                .enumerate()
                .fold(0u8, |acc, (i, &b)| acc | (u8::from(b) << (7 - i)))
        })
        .collect()
}

/// Unpacks MSB-first bytes into one flag per bit (`8 * bytes.len()` flags).
pub fn unpack_bits(bytes: &[u8]) -> Vec<bool> {
    let mut out = Vec::with_capacity(bytes.len() * 8);
    for &byte in bytes {
        for i in (0..8).rev() {
            out.push(byte >> i & 1 == 1);
        }
    }
    out
}

/// Reads a whole file that must be exactly `expected` bytes long. The length is checked
/// before reading, and at most `expected + 1` bytes are ever read (a file that grows meanwhile
/// cannot make this allocate more).
fn read_sized(path: &Path, expected: usize) -> Result<Vec<u8>> {
    let io = |e| OccDataError::io(path, e);
    let wrong = |got: u64| OccDataError::WrongSize {
        expected: expected.to_string(),
        got,
        path: path.to_path_buf(),
    };
    let file = std::fs::File::open(path).map_err(io)?;
    let len = file.metadata().map_err(io)?.len();
    if len != expected as u64 {
        return Err(wrong(len));
    }
    let mut bytes = Vec::with_capacity(expected);
    file.take(expected as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() != expected {
        return Err(wrong(bytes.len() as u64));
    }
    Ok(bytes)
}

/// Fails with [`OccDataError::Invalid`] unless `len` is [`KITTI_NUM_VOXELS`] (writer side).
fn check_len(len: usize, path: &Path) -> Result<()> {
    if len == KITTI_NUM_VOXELS {
        return Ok(());
    }
    Err(OccDataError::invalid(
        path,
        format!("{len} voxels given, expected {KITTI_NUM_VOXELS}"),
    ))
}

/// Reads a bit-packed voxel file (`.bin`, `.invalid`, `.occluded`): one flag per voxel.
pub fn read_bits(path: impl AsRef<Path>) -> Result<Vec<bool>> {
    let path = path.as_ref();
    Ok(unpack_bits(&read_sized(path, PACKED_FILE_BYTES)?))
}

/// Writes a bit-packed voxel file atomically; `bits` must hold [`KITTI_NUM_VOXELS`] flags.
pub fn write_bits(path: impl AsRef<Path>, bits: &[bool]) -> Result<()> {
    let path = path.as_ref();
    check_len(bits.len(), path)?;
    write_atomic(path, &pack_bits(bits))
}

/// Reads a `.label` file: one raw SemanticKITTI id per voxel.
pub fn read_label(path: impl AsRef<Path>) -> Result<Vec<u16>> {
    let path = path.as_ref();
    let bytes = read_sized(path, LABEL_FILE_BYTES)?;
    Ok(bytes
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect())
}

/// Fails with [`OccDataError::Invalid`] naming `path`, the first unknown raw id (not a key of
/// `learning_map`, data-formats.md §3.3), its voxel, and how many voxels hold unknown ids.
pub fn check_raw_ids(raw: &[u16], path: impl AsRef<Path>) -> Result<()> {
    let mut known = [false; u16::MAX as usize + 1];
    for (r, _) in KITTI_LEARNING_MAP {
        known[usize::from(r)] = true;
    }
    let is_unknown = |r: &u16| !known[usize::from(*r)];
    let Some(index) = raw.iter().position(is_unknown) else {
        return Ok(());
    };
    let count = raw.iter().filter(|r| is_unknown(r)).count();
    let id = raw[index];
    let at = if raw.len() == KITTI_NUM_VOXELS {
        let [i, j, k] = VoxelGridSpec::KITTI.unravel(index);
        format!("voxel ({i}, {j}, {k})")
    } else {
        format!("index {index}")
    };
    Err(OccDataError::invalid(
        path.as_ref(),
        format!(
            "unknown raw SemanticKITTI label id {id} at {at} ({count} voxel(s) with ids outside \
             the learning_map)"
        ),
    ))
}

/// [`read_label`], then [`check_raw_ids`]: the raw ids of a ground-truth `.label` that is about
/// to be mapped to SSC classes.
pub fn read_ssc_label(path: impl AsRef<Path>) -> Result<Vec<u16>> {
    let path = path.as_ref();
    let raw = read_label(path)?;
    check_raw_ids(&raw, path)?;
    Ok(raw)
}

/// Writes a `.label` file of raw ids atomically; `raw` must hold [`KITTI_NUM_VOXELS`] ids.
pub fn write_label(path: impl AsRef<Path>, raw: &[u16]) -> Result<()> {
    let path = path.as_ref();
    check_len(raw.len(), path)?;
    let bytes: Vec<u8> = raw.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_atomic(path, &bytes)
}

/// Maps raw ids to SSC classes with the official LUT (0 empty, 1..=19, 255 ignore). Ids
/// outside the LUT also give 255 here, so read ground truth with [`read_ssc_label`], which
/// rejects them.
pub fn ssc_classes(raw: &[u16]) -> Vec<u8> {
    let lut = kitti_ssc_lut();
    raw.iter()
        .map(|&r| lut.get(usize::from(r)).copied().unwrap_or(KITTI_IGNORE))
        .collect()
}

/// The SSC training/evaluation target: [`ssc_classes`] with `.invalid` voxels set to 255, as
/// the official evaluator masks them and MonoScene/VoxFormer preprocess them.
pub fn ssc_target(raw: &[u16], invalid: &[bool]) -> Vec<u8> {
    let mut classes = ssc_classes(raw);
    for (c, &inv) in classes.iter_mut().zip(invalid) {
        if inv {
            *c = KITTI_IGNORE;
        }
    }
    classes
}

/// The raw id a prediction `.label` must hold for SSC class `class` (`None` for >= 20).
pub fn class_to_raw(class: u8) -> Option<u16> {
    KITTI_LEARNING_MAP_INV.get(usize::from(class)).copied()
}

/// Writes a prediction `.label` from SSC classes (0..=19, mapped back with `learning_map_inv`).
/// A class outside 0..=19 (e.g. 255) is an error naming the voxel, since the official evaluator
/// would crash on it (data-formats.md §3.4).
pub fn write_prediction(path: impl AsRef<Path>, classes: &[u8]) -> Result<()> {
    let path = path.as_ref();
    check_len(classes.len(), path)?;
    let mut raw = Vec::with_capacity(classes.len());
    for (index, &c) in classes.iter().enumerate() {
        let Some(r) = class_to_raw(c) else {
            let [i, j, k] = VoxelGridSpec::KITTI.unravel(index);
            return Err(OccDataError::invalid(
                path,
                format!(
                    "prediction class {c} at voxel ({i}, {j}, {k}) is not an SSC class \
                     0..{KITTI_NUM_CLASSES}"
                ),
            ));
        };
        raw.push(r);
    }
    write_label(path, &raw)
}

/// The voxel files of one frame, each [`KITTI_NUM_VOXELS`] long in C order (z fastest).
/// Test-split frames have only `.bin`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VoxelFrame {
    /// `.bin`: the voxelised single scan (network input occupancy).
    pub occupancy: Vec<bool>,
    /// `.label`: raw SemanticKITTI ids (ground truth).
    pub labels: Option<Vec<u16>>,
    /// `.invalid`: voxels never observed (excluded from evaluation).
    pub invalid: Option<Vec<bool>>,
    /// `.occluded`: voxels occluded from the first view point (unused by the evaluator).
    pub occluded: Option<Vec<bool>>,
}

impl VoxelFrame {
    /// Reads `<voxels_dir>/<FFFFFF>.bin` and whichever of `.label`, `.invalid`, `.occluded`
    /// exist. Every file present is size-checked, and `.label` holds only `learning_map` ids
    /// ([`read_ssc_label`]).
    pub fn read(voxels_dir: impl AsRef<Path>, frame: u32) -> Result<Self> {
        let dir = voxels_dir.as_ref();
        let path = |f: VoxelFile| dir.join(f.file_name(frame));
        let optional_bits = |f: VoxelFile| -> Result<Option<Vec<bool>>> {
            let p = path(f);
            if p.exists() {
                read_bits(&p).map(Some)
            } else {
                Ok(None)
            }
        };
        let labels = {
            let p = path(VoxelFile::Label);
            if p.exists() {
                Some(read_ssc_label(&p)?)
            } else {
                None
            }
        };
        Ok(Self {
            occupancy: read_bits(path(VoxelFile::Bin))?,
            labels,
            invalid: optional_bits(VoxelFile::Invalid)?,
            occluded: optional_bits(VoxelFile::Occluded)?,
        })
    }

    /// Writes `.bin` and each present optional file into `voxels_dir`, atomically per file.
    pub fn write(&self, voxels_dir: impl AsRef<Path>, frame: u32) -> Result<()> {
        let dir = voxels_dir.as_ref();
        write_bits(dir.join(VoxelFile::Bin.file_name(frame)), &self.occupancy)?;
        if let Some(labels) = &self.labels {
            write_label(dir.join(VoxelFile::Label.file_name(frame)), labels)?;
        }
        if let Some(invalid) = &self.invalid {
            write_bits(dir.join(VoxelFile::Invalid.file_name(frame)), invalid)?;
        }
        if let Some(occluded) = &self.occluded {
            write_bits(dir.join(VoxelFile::Occluded.file_name(frame)), occluded)?;
        }
        Ok(())
    }

    /// The SSC target of this frame ([`ssc_target`]), or `None` without `.label`. A missing
    /// `.invalid` masks nothing.
    pub fn ssc_target(&self) -> Option<Vec<u8>> {
        let labels = self.labels.as_ref()?;
        Some(match &self.invalid {
            Some(invalid) => ssc_target(labels, invalid),
            None => ssc_classes(labels),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packing_is_msb_first() {
        let mut bits = vec![false; 16];
        bits[0] = true; // bit 7 of byte 0
        bits[7] = true; // bit 0 of byte 0
        bits[9] = true; // bit 6 of byte 1
        assert_eq!(pack_bits(&bits), vec![0b1000_0001, 0b0100_0000]);
        assert_eq!(unpack_bits(&[0b1000_0001, 0b0100_0000]), bits);
        assert_eq!(
            unpack_bits(&[0xA5]),
            [true, false, true, false, false, true, false, true]
        );
        // A partial last byte is padded with zeros at the low end.
        assert_eq!(pack_bits(&[true, true, true]), vec![0b1110_0000]);
    }

    #[test]
    fn bit_file_round_trip_and_voxel_order() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("000000.invalid");
        let g = VoxelGridSpec::KITTI;
        let mut bits = vec![false; KITTI_NUM_VOXELS];
        bits[g.linear_index([0, 0, 0])] = true;
        bits[g.linear_index([0, 0, 9])] = true;
        bits[g.linear_index([255, 255, 31])] = true;
        write_bits(&path, &bits).expect("write");
        let bytes = std::fs::read(&path).expect("read");
        assert_eq!(bytes.len(), PACKED_FILE_BYTES);
        // z is the fastest axis: voxel (0,0,9) is bit 6 of byte 1.
        assert_eq!(bytes[0], 0x80);
        assert_eq!(bytes[1], 0x40);
        assert_eq!(bytes[PACKED_FILE_BYTES - 1], 0x01);
        assert_eq!(bytes.iter().map(|b| b.count_ones()).sum::<u32>(), 3);
        assert_eq!(read_bits(&path).expect("read"), bits);
    }

    #[test]
    fn label_round_trip_is_little_endian() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("000005.label");
        let mut raw = vec![0u16; KITTI_NUM_VOXELS];
        raw[0] = 0x0102;
        raw[KITTI_NUM_VOXELS - 1] = 259;
        write_label(&path, &raw).expect("write");
        let bytes = std::fs::read(&path).expect("read");
        assert_eq!(bytes.len(), LABEL_FILE_BYTES);
        assert_eq!(&bytes[..2], &[0x02, 0x01]);
        assert_eq!(read_label(&path).expect("read"), raw);
    }

    #[test]
    fn wrong_sizes_are_rejected_naming_the_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("000010.bin");
        std::fs::write(&path, vec![0u8; PACKED_FILE_BYTES - 1]).expect("write");
        match read_bits(&path).expect_err("short") {
            OccDataError::WrongSize {
                expected,
                got,
                path: p,
            } => {
                assert_eq!(expected, "262144");
                assert_eq!(got, 262_143);
                assert_eq!(p, path);
            }
            other => panic!("wrong variant {other:?}"),
        }
        let path = dir.path().join("000010.label");
        std::fs::write(&path, vec![0u8; PACKED_FILE_BYTES]).expect("write");
        let err = read_label(&path).expect_err("short");
        assert!(
            matches!(&err, OccDataError::WrongSize { got: 262_144, .. }),
            "{err:?}"
        );
        assert!(err.to_string().ends_with("000010.label"), "{err}");
        assert!(write_bits(dir.path().join("x.bin"), &[true; 8]).is_err());
    }

    #[test]
    fn ssc_remap_and_prediction_ids() {
        let raw = [0u16, 1, 10, 52, 99, 255, 259, 400];
        assert_eq!(ssc_classes(&raw), vec![0, 255, 1, 255, 255, 8, 5, 255]);
        let invalid = [false, false, true, false, false, false, false, false];
        assert_eq!(
            ssc_target(&raw, &invalid),
            vec![0, 255, 255, 255, 255, 8, 5, 255]
        );
        assert_eq!(class_to_raw(9), Some(40));
        assert_eq!(class_to_raw(20), None);

        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("predictions/000000.label");
        let mut classes = vec![0u8; KITTI_NUM_VOXELS];
        classes[1] = 19;
        write_prediction(&path, &classes).expect("write");
        let back = read_label(&path).expect("read");
        assert_eq!((back[0], back[1]), (0, 81));
        classes[33] = 255;
        let err = write_prediction(&path, &classes).expect_err("255");
        assert!(
            err.to_string().contains("class 255 at voxel (0, 1, 1)"),
            "{err}"
        );
    }

    #[test]
    fn unknown_raw_ids_are_an_error_naming_file_and_id() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("000010.label");
        // every learning_map key is accepted, outliers (1, 52, 99) and moving classes included
        let mut raw = vec![0u16; KITTI_NUM_VOXELS];
        for (n, (r, _)) in KITTI_LEARNING_MAP.iter().enumerate() {
            raw[n] = *r;
        }
        write_label(&path, &raw).expect("write");
        assert_eq!(read_ssc_label(&path).expect("known ids"), raw);
        // 300 fits the LUT's size (359) but is no key: not silently ignore
        raw[32 + 1] = 300;
        raw[500] = 7;
        write_label(&path, &raw).expect("write");
        for err in [
            read_ssc_label(&path).expect_err("unknown id"),
            VoxelFrame::read(dir.path(), 10).expect_err("unknown id"),
        ] {
            let msg = err.to_string();
            assert!(
                msg.contains("unknown raw SemanticKITTI label id 300 at voxel (0, 1, 1)")
                    && msg.contains("2 voxel(s)")
                    && msg.contains("000010.label"),
                "{msg}"
            );
        }
        // the plain reader still returns them (the inspector counts unknown ids)
        assert_eq!(read_label(&path).expect("raw")[33], 300);
    }

    #[test]
    fn frame_round_trip_with_and_without_labels() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut occupancy = vec![false; KITTI_NUM_VOXELS];
        occupancy[12345] = true;
        let mut labels = vec![0u16; KITTI_NUM_VOXELS];
        labels[12345] = 40;
        labels[7] = 10;
        let mut invalid = vec![false; KITTI_NUM_VOXELS];
        invalid[7] = true;
        let frame = VoxelFrame {
            occupancy: occupancy.clone(),
            labels: Some(labels),
            invalid: Some(invalid),
            occluded: Some(vec![false; KITTI_NUM_VOXELS]),
        };
        frame.write(dir.path(), 15).expect("write");
        let back = VoxelFrame::read(dir.path(), 15).expect("read");
        assert_eq!(back, frame);
        let target = back.ssc_target().expect("target");
        assert_eq!((target[12345], target[7], target[0]), (9, 255, 0));

        let test_frame = VoxelFrame {
            occupancy,
            labels: None,
            invalid: None,
            occluded: None,
        };
        test_frame.write(dir.path(), 20).expect("write");
        let back = VoxelFrame::read(dir.path(), 20).expect("read");
        assert_eq!(back, test_frame);
        assert_eq!(back.ssc_target(), None);
        assert!(VoxelFrame::read(dir.path(), 25).is_err());
    }
}
