//! SemanticKITTI folder layout and official split (data-formats.md §3.1, §3.3, §5.3).
//!
//! ```text
//! <root>/sequences/<SS>/            SS = 00..21
//!     calib.txt poses.txt times.txt
//!     image_2/<FFFFFF>.png
//!     voxels/<FFFFFF>.{bin,label,invalid,occluded}
//!     predictions/<FFFFFF>.label     (written for the official evaluator)
//! ```
//! `<root>` is the folder that contains `sequences/` (semantic-kitti-api's `--dataset`);
//! [`KittiLayout::discover`] also accepts the `<kitti_root>/dataset/sequences` form of
//! MonoScene/VoxFormer.

use std::path::{Path, PathBuf};

use crate::{OccDataError, Result};

/// One of the four per-frame voxel files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum VoxelFile {
    /// `.bin`: voxelised input scan (bit-packed).
    Bin,
    /// `.label`: raw u16 ids.
    Label,
    /// `.invalid`: never-observed voxels (bit-packed).
    Invalid,
    /// `.occluded`: voxels occluded from the first view point (bit-packed).
    Occluded,
}

impl VoxelFile {
    /// All four kinds.
    pub const ALL: [VoxelFile; 4] = [
        VoxelFile::Bin,
        VoxelFile::Label,
        VoxelFile::Invalid,
        VoxelFile::Occluded,
    ];

    /// The file extension without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            VoxelFile::Bin => "bin",
            VoxelFile::Label => "label",
            VoxelFile::Invalid => "invalid",
            VoxelFile::Occluded => "occluded",
        }
    }

    /// `<FFFFFF>.<ext>`.
    pub fn file_name(self, frame: u32) -> String {
        format!("{}.{}", frame_name(frame), self.extension())
    }
}

/// The six-digit frame name (`000005`).
pub fn frame_name(frame: u32) -> String {
    format!("{frame:06}")
}

/// The two-digit sequence name (`08`).
pub fn sequence_name(sequence: u32) -> String {
    format!("{sequence:02}")
}

/// The official SemanticKITTI split (`semantic-kitti.yaml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum KittiSplit {
    /// Sequences 00-07, 09, 10.
    Train,
    /// Sequence 08.
    Val,
    /// Sequences 11-21 (only `.bin` voxels, no labels).
    Test,
}

impl KittiSplit {
    /// The sequences of the split, ascending.
    pub fn sequences(self) -> &'static [u32] {
        match self {
            KittiSplit::Train => &[0, 1, 2, 3, 4, 5, 6, 7, 9, 10],
            KittiSplit::Val => &[8],
            KittiSplit::Test => &[11, 12, 13, 14, 15, 16, 17, 18, 19, 20, 21],
        }
    }

    /// The split of a sequence, or `None` beyond 21.
    pub fn of_sequence(sequence: u32) -> Option<Self> {
        [KittiSplit::Train, KittiSplit::Val, KittiSplit::Test]
            .into_iter()
            .find(|s| s.sequences().contains(&sequence))
    }
}

/// Paths inside a SemanticKITTI root (the folder containing `sequences/`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KittiLayout {
    root: PathBuf,
}

impl KittiLayout {
    /// A layout rooted at `root` (the folder that contains `sequences/`). Nothing is checked.
    pub fn new(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// Finds `sequences/` in `root` or in `root/dataset`.
    pub fn discover(root: impl AsRef<Path>) -> Result<Self> {
        let root = root.as_ref();
        for candidate in [root.to_path_buf(), root.join("dataset")] {
            if candidate.join("sequences").is_dir() {
                return Ok(Self::new(candidate));
            }
        }
        Err(OccDataError::invalid(
            root,
            "no `sequences/` folder here or in `dataset/` (SemanticKITTI root expected)",
        ))
    }

    /// The root (the folder containing `sequences/`).
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `<root>/sequences/<SS>`.
    pub fn sequence_dir(&self, sequence: u32) -> PathBuf {
        self.root.join("sequences").join(sequence_name(sequence))
    }

    /// `<root>/sequences/<SS>/voxels`.
    pub fn voxels_dir(&self, sequence: u32) -> PathBuf {
        self.sequence_dir(sequence).join("voxels")
    }

    /// `<root>/sequences/<SS>/voxels/<FFFFFF>.<ext>`.
    pub fn voxel_path(&self, sequence: u32, frame: u32, file: VoxelFile) -> PathBuf {
        self.voxels_dir(sequence).join(file.file_name(frame))
    }

    /// `<root>/sequences/<SS>/image_2/<FFFFFF>.png`.
    pub fn image_path(&self, sequence: u32, frame: u32) -> PathBuf {
        self.sequence_dir(sequence)
            .join("image_2")
            .join(format!("{}.png", frame_name(frame)))
    }

    /// `<root>/sequences/<SS>/velodyne/<FFFFFF>.bin`.
    pub fn velodyne_path(&self, sequence: u32, frame: u32) -> PathBuf {
        self.sequence_dir(sequence)
            .join("velodyne")
            .join(format!("{}.bin", frame_name(frame)))
    }

    /// `<root>/sequences/<SS>/predictions/<FFFFFF>.label`.
    pub fn prediction_path(&self, sequence: u32, frame: u32) -> PathBuf {
        self.sequence_dir(sequence)
            .join("predictions")
            .join(VoxelFile::Label.file_name(frame))
    }

    /// `<root>/sequences/<SS>/calib.txt`.
    pub fn calib_path(&self, sequence: u32) -> PathBuf {
        self.sequence_dir(sequence).join("calib.txt")
    }

    /// `<root>/sequences/<SS>/poses.txt`.
    pub fn poses_path(&self, sequence: u32) -> PathBuf {
        self.sequence_dir(sequence).join("poses.txt")
    }

    /// `<root>/sequences/<SS>/times.txt`.
    pub fn times_path(&self, sequence: u32) -> PathBuf {
        self.sequence_dir(sequence).join("times.txt")
    }

    /// The frames that have a `voxels/<FFFFFF>.<ext>` file, ascending. Names that are not six
    /// digits plus the extension are ignored; a missing `voxels/` folder is an I/O error.
    pub fn frames_with(&self, sequence: u32, file: VoxelFile) -> Result<Vec<u32>> {
        let dir = self.voxels_dir(sequence);
        let entries = std::fs::read_dir(&dir).map_err(|e| OccDataError::io(&dir, e))?;
        let mut frames = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| OccDataError::io(&dir, e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(stem) = name
                .strip_suffix(file.extension())
                .and_then(|s| s.strip_suffix('.'))
            else {
                continue;
            };
            if stem.len() == 6
                && stem.bytes().all(|b| b.is_ascii_digit())
                && let Ok(frame) = stem.parse::<u32>()
            {
                frames.push(frame);
            }
        }
        frames.sort_unstable();
        Ok(frames)
    }

    /// The SSC target of a labelled frame: `.label` through the SSC remap with `.invalid`
    /// voxels set to 255 ([`crate::kitti::ssc_target`]); a missing `.invalid` masks nothing.
    ///
    /// # Errors
    /// A missing or malformed `.label` / `.invalid`, or a raw id outside `learning_map`
    /// ([`crate::kitti::read_ssc_label`]), naming the file.
    pub fn read_ssc_target(&self, sequence: u32, frame: u32) -> Result<Vec<u8>> {
        let raw = crate::kitti::read_ssc_label(self.voxel_path(sequence, frame, VoxelFile::Label))?;
        let invalid_path = self.voxel_path(sequence, frame, VoxelFile::Invalid);
        Ok(if invalid_path.is_file() {
            crate::kitti::ssc_target(&raw, &crate::kitti::read_bits(&invalid_path)?)
        } else {
            crate::kitti::ssc_classes(&raw)
        })
    }

    /// The labelled frames of a sequence (those with `voxels/<FFFFFF>.label`), ascending.
    pub fn labelled_frames(&self, sequence: u32) -> Result<Vec<u32>> {
        self.frames_with(sequence, VoxelFile::Label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_is_official() {
        assert_eq!(KittiSplit::of_sequence(8), Some(KittiSplit::Val));
        assert_eq!(KittiSplit::of_sequence(9), Some(KittiSplit::Train));
        assert_eq!(KittiSplit::of_sequence(11), Some(KittiSplit::Test));
        assert_eq!(KittiSplit::of_sequence(22), None);
        let total: usize = [KittiSplit::Train, KittiSplit::Val, KittiSplit::Test]
            .iter()
            .map(|s| s.sequences().len())
            .sum();
        assert_eq!(total, 22);
    }

    #[test]
    fn paths() {
        let l = KittiLayout::new("/k");
        assert_eq!(
            l.voxel_path(8, 5, VoxelFile::Invalid),
            Path::new("/k/sequences/08/voxels/000005.invalid")
        );
        assert_eq!(
            l.image_path(0, 123),
            Path::new("/k/sequences/00/image_2/000123.png")
        );
        assert_eq!(
            l.prediction_path(8, 0),
            Path::new("/k/sequences/08/predictions/000000.label")
        );
        assert_eq!(l.calib_path(21), Path::new("/k/sequences/21/calib.txt"));
        assert_eq!(l.poses_path(3), Path::new("/k/sequences/03/poses.txt"));
        assert_eq!(l.times_path(3), Path::new("/k/sequences/03/times.txt"));
    }

    #[test]
    fn lists_labelled_frames_and_discovers_the_root() {
        let dir = tempfile::tempdir().expect("tempdir");
        let l = KittiLayout::new(dir.path().join("dataset"));
        let voxels = l.voxels_dir(8);
        std::fs::create_dir_all(&voxels).expect("mkdir");
        for name in [
            "000010.label",
            "000000.label",
            "000005.bin",
            "00005.label",
            "abcdef.label",
            "000015.label.tmp",
            "000020.invalid",
        ] {
            std::fs::write(voxels.join(name), b"").expect("touch");
        }
        assert_eq!(l.labelled_frames(8).expect("list"), vec![0, 10]);
        assert_eq!(l.frames_with(8, VoxelFile::Bin).expect("list"), vec![5]);
        assert!(matches!(l.labelled_frames(9), Err(OccDataError::Io { .. })));
        assert_eq!(KittiLayout::discover(dir.path()).expect("discover"), l);
        assert_eq!(KittiLayout::discover(l.root()).expect("discover"), l);
        assert!(KittiLayout::discover(l.sequence_dir(8)).is_err());
    }
}
