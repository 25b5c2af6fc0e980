//! Paths in JSON records (`config.json`, `predict.json`, metric cards) that survive file names
//! which are not UTF-8. serde's own `PathBuf` support refuses them ("path contains invalid UTF-8
//! characters"), which made `train` fail on a dataset under such a folder.
//!
//! A UTF-8 path is written as a plain string, as before, so existing records read unchanged.
//! Any other is written as `{"unix_bytes": [..]}`, the raw bytes of the name (Unix), and reads
//! back to the same path. Use with `#[serde(with = "occ_core::path_serde")]`, or the
//! [`option`] and [`vec`] submodules.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Deserializer, Serialize, Serializer};

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum Repr<'a> {
    Text(Cow<'a, str>),
    Bytes { unix_bytes: Vec<u8> },
}

fn repr(path: &Path) -> Repr<'_> {
    match path.to_str() {
        Some(text) => Repr::Text(Cow::Borrowed(text)),
        None => Repr::Bytes {
            unix_bytes: bytes(path),
        },
    }
}

#[cfg(unix)]
fn bytes(path: &Path) -> Vec<u8> {
    use std::os::unix::ffi::OsStrExt as _;
    path.as_os_str().as_bytes().to_vec()
}

#[cfg(not(unix))]
fn bytes(path: &Path) -> Vec<u8> {
    path.to_string_lossy().into_owned().into_bytes()
}

fn from_repr(repr: Repr<'_>) -> PathBuf {
    match repr {
        Repr::Text(text) => PathBuf::from(text.into_owned()),
        Repr::Bytes { unix_bytes } => from_bytes(unix_bytes),
    }
}

#[cfg(unix)]
fn from_bytes(b: Vec<u8>) -> PathBuf {
    use std::os::unix::ffi::OsStringExt as _;
    PathBuf::from(std::ffi::OsString::from_vec(b))
}

#[cfg(not(unix))]
fn from_bytes(b: Vec<u8>) -> PathBuf {
    PathBuf::from(String::from_utf8_lossy(&b).into_owned())
}

/// Serializes a path (see the module docs).
///
/// # Errors
/// The serializer's.
pub fn serialize<S: Serializer>(path: &Path, s: S) -> Result<S::Ok, S::Error> {
    repr(path).serialize(s)
}

/// Deserializes a path written by [`serialize`] (or a plain string).
///
/// # Errors
/// Neither a string nor `{"unix_bytes": [..]}`.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<PathBuf, D::Error> {
    Repr::deserialize(d).map(from_repr)
}

/// `Option<PathBuf>` fields.
pub mod option {
    use super::*;

    /// Serializes an optional path (`null` for `None`).
    ///
    /// # Errors
    /// The serializer's.
    pub fn serialize<S: Serializer>(path: &Option<PathBuf>, s: S) -> Result<S::Ok, S::Error> {
        path.as_deref().map(repr).serialize(s)
    }

    /// Deserializes an optional path.
    ///
    /// # Errors
    /// As [`super::deserialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<PathBuf>, D::Error> {
        Option::<Repr<'de>>::deserialize(d).map(|r| r.map(from_repr))
    }
}

/// `Vec<PathBuf>` fields.
pub mod vec {
    use super::*;

    /// Serializes a list of paths.
    ///
    /// # Errors
    /// The serializer's.
    pub fn serialize<S: Serializer>(paths: &[PathBuf], s: S) -> Result<S::Ok, S::Error> {
        paths
            .iter()
            .map(|p| repr(p))
            .collect::<Vec<_>>()
            .serialize(s)
    }

    /// Deserializes a list of paths.
    ///
    /// # Errors
    /// As [`super::deserialize`].
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<PathBuf>, D::Error> {
        Vec::<Repr<'de>>::deserialize(d).map(|v| v.into_iter().map(from_repr).collect())
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::ffi::OsStrExt as _;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Record {
        #[serde(with = "crate::path_serde")]
        one: PathBuf,
        #[serde(with = "crate::path_serde::option")]
        maybe: Option<PathBuf>,
        #[serde(with = "crate::path_serde::vec")]
        many: Vec<PathBuf>,
    }

    #[test]
    fn paths_that_are_not_utf8_round_trip_and_utf8_ones_stay_strings() {
        let odd = PathBuf::from(std::ffi::OsStr::from_bytes(b"data/n\xffx"));
        let record = Record {
            one: "data/scenes".into(),
            maybe: Some(odd.clone()),
            many: vec![odd.clone(), "b".into()],
        };
        let text = serde_json::to_string(&record).expect("serializes");
        assert_eq!(
            text,
            r#"{"one":"data/scenes","maybe":{"unix_bytes":[100,97,116,97,47,110,255,120]},"many":[{"unix_bytes":[100,97,116,97,47,110,255,120]},"b"]}"#
        );
        assert_eq!(
            serde_json::from_str::<Record>(&text).expect("reads"),
            record
        );
        let none: Record =
            serde_json::from_str(r#"{"one":"x","maybe":null,"many":[]}"#).expect("plain");
        assert_eq!(none.maybe, None);
        assert!(serde_json::from_str::<Record>(r#"{"one":3,"maybe":null,"many":[]}"#).is_err());
    }
}
