//! The official nuScenes scene splits and the mmdet3d rule that assigns a scene to a split
//! (data-formats.md §1.6).
//!
//! The lists are data files, `crates/occ-data/data/splits/<split>.txt` (one scene name per line,
//! devkit order), exported from nuscenes-devkit 1.2.0 `nuscenes.utils.splits` by
//! `tools/export_nuscenes_splits.py` and embedded at compile time.

use std::fmt;
use std::str::FromStr;

use crate::{OccDataError, Result};

/// A dataset release folder (`<dataroot>/<version>/`). Only the three versions the mmdet3d-style
/// converters accept exist (data-formats.md §1.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Version {
    /// `v1.0-trainval`: 850 scenes (train 700 + val 150).
    Trainval,
    /// `v1.0-mini`: 10 scenes (mini_train 8 + mini_val 2).
    Mini,
    /// `v1.0-test`: 150 scenes without annotations.
    Test,
}

impl Version {
    /// Every accepted version.
    pub const ALL: [Version; 3] = [Version::Trainval, Version::Mini, Version::Test];

    /// The first of [`Self::ALL`] (trainval, mini, test) whose folder exists under `root`.
    pub fn find(root: &std::path::Path) -> Option<Version> {
        Self::ALL
            .into_iter()
            .find(|v| root.join(v.as_str()).is_dir())
    }

    /// The folder names of [`Self::ALL`], comma-separated (for messages).
    pub fn all_names() -> String {
        Self::ALL.map(Version::as_str).join(", ")
    }

    /// The folder name, e.g. `v1.0-trainval`.
    pub fn as_str(self) -> &'static str {
        match self {
            Version::Trainval => "v1.0-trainval",
            Version::Mini => "v1.0-mini",
            Version::Test => "v1.0-test",
        }
    }

    /// Parses a folder name; anything but the three official versions is an
    /// [`OccDataError::Invalid`] naming the accepted values (`path` is the string given).
    pub fn parse(version: &str) -> Result<Self> {
        Self::ALL
            .into_iter()
            .find(|v| v.as_str() == version)
            .ok_or_else(|| {
                OccDataError::invalid(
                    version,
                    "unsupported nuScenes version (expected v1.0-trainval, v1.0-mini or v1.0-test)",
                )
            })
    }
}

impl FromStr for Version {
    type Err = OccDataError;
    fn from_str(s: &str) -> Result<Self> {
        Self::parse(s)
    }
}

impl fmt::Display for Version {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The split a sample lands in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    /// Training set (`train` for trainval, `mini_train` for mini).
    Train,
    /// Validation set: every non-train scene of trainval/mini.
    Val,
    /// The test release.
    Test,
}

impl Split {
    /// Lower-case name (`train`, `val`, `test`).
    pub fn as_str(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

const TRAIN_TXT: &str = include_str!("../../data/splits/train.txt");
const VAL_TXT: &str = include_str!("../../data/splits/val.txt");
const TEST_TXT: &str = include_str!("../../data/splits/test.txt");
const MINI_TRAIN_TXT: &str = include_str!("../../data/splits/mini_train.txt");
const MINI_VAL_TXT: &str = include_str!("../../data/splits/mini_val.txt");

fn names(text: &'static str) -> impl Iterator<Item = &'static str> {
    text.lines().map(str::trim).filter(|l| !l.is_empty())
}

fn contains(text: &'static str, scene_name: &str) -> bool {
    names(text).any(|n| n == scene_name)
}

/// The 700 official train scene names (devkit order).
pub fn train() -> Vec<&'static str> {
    names(TRAIN_TXT).collect()
}

/// The 150 official val scene names.
pub fn val() -> Vec<&'static str> {
    names(VAL_TXT).collect()
}

/// The 150 official test scene names.
pub fn test() -> Vec<&'static str> {
    names(TEST_TXT).collect()
}

/// The 8 mini_train scene names.
pub fn mini_train() -> Vec<&'static str> {
    names(MINI_TRAIN_TXT).collect()
}

/// The 2 mini_val scene names.
pub fn mini_val() -> Vec<&'static str> {
    names(MINI_VAL_TXT).collect()
}

/// The split of a scene under the mmdet3d converter rule
/// (forecastocc `tools/data_converter/nuscenes_converter.py`, data-formats.md §1.6):
/// trainval -> [`Split::Train`] if the name is in the official train list, else [`Split::Val`]
/// (so unknown names land in val, as in `_fill_trainval_infos`); mini -> Train if in
/// mini_train, else Val; test -> always [`Split::Test`].
///
/// Note for synthetic data: mini_train holds two official *val* scenes (`scene-0553`,
/// `scene-0796`), so a trainval set reusing mini_train names puts those two into val.
pub fn split_of(version: Version, scene_name: &str) -> Split {
    match version {
        Version::Trainval if contains(TRAIN_TXT, scene_name) => Split::Train,
        Version::Mini if contains(MINI_TRAIN_TXT, scene_name) => Split::Train,
        Version::Trainval | Version::Mini => Split::Val,
        Version::Test => Split::Test,
    }
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;

    #[test]
    fn official_list_sizes_and_disjointness() {
        let (tr, va, te) = (train(), val(), test());
        assert_eq!((tr.len(), va.len(), te.len()), (700, 150, 150));
        assert_eq!(mini_train().len(), 8);
        assert_eq!(mini_val(), ["scene-0103", "scene-0916"]);
        let all: HashSet<_> = tr.iter().chain(&va).chain(&te).collect();
        assert_eq!(
            all.len(),
            1000,
            "train/val/test overlap or contain duplicates"
        );
        // The mini scenes come from trainval, but not split-preserving: mini_train holds two
        // official *val* scenes (scene-0553, scene-0796), so under v1.0-trainval they land in val.
        assert!(mini_val().iter().all(|s| va.contains(s)));
        let mini_train_in_val: Vec<_> = mini_train()
            .into_iter()
            .filter(|s| va.contains(s))
            .collect();
        assert_eq!(mini_train_in_val, ["scene-0553", "scene-0796"]);
        assert!(
            mini_train()
                .iter()
                .all(|s| tr.contains(s) || va.contains(s))
        );
    }

    #[test]
    fn mmdet3d_split_rule() {
        assert_eq!(split_of(Version::Trainval, "scene-0061"), Split::Train);
        assert_eq!(split_of(Version::Trainval, "scene-0103"), Split::Val);
        assert_eq!(split_of(Version::Trainval, "not-a-scene"), Split::Val);
        assert_eq!(split_of(Version::Mini, "scene-0061"), Split::Train);
        assert_eq!(split_of(Version::Mini, "scene-0001"), Split::Val);
        assert_eq!(split_of(Version::Test, "scene-0061"), Split::Test);
    }

    #[test]
    fn versions_parse_and_reject() {
        assert_eq!(Version::parse("v1.0-mini").expect("mini"), Version::Mini);
        let err = Version::parse("v1.0-trainval-meta")
            .expect_err("rejected")
            .to_string();
        assert!(
            err.contains("v1.0-trainval-meta") && err.contains("v1.0-mini"),
            "{err}"
        );
    }
}
