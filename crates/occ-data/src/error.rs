//! The one error type of occ-data. Every variant that concerns a file names it (path last in the
//! message, STYLE.md §2.6), so a user can tell which file is broken and how.
//!
//! Variants that wrap a lower-level error (`Io`, `Json`, `Image`) return it as
//! [`std::error::Error::source`] and do not repeat it in their own message: the CLI prints the
//! whole chain (`{:#}`), so the cause appears exactly once (`I/O error: <path>: No such file or
//! directory`). Code that puts an error into a single line of text uses [`error_chain`].

use std::path::PathBuf;

/// Result alias for occ-data.
pub type Result<T, E = OccDataError> = std::result::Result<T, E>;

/// Everything that can go wrong while reading or writing a dataset.
#[derive(Debug, thiserror::Error)]
pub enum OccDataError {
    /// An operating-system I/O error on a file or folder.
    #[error("I/O error: {path}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file that does not parse or does not match the expected schema.
    #[error("malformed JSON: {path}")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// The parser's error (with line and column).
        #[source]
        source: serde_json::Error,
    },
    /// One of the 13 nuScenes tables is missing.
    #[error("nuScenes table `{table}` is missing: {path}")]
    MissingTable {
        /// The table name (e.g. `sample_data`).
        table: String,
        /// The path where the table was expected.
        path: PathBuf,
    },
    /// A record refers to a token that no record of the target table has.
    #[error("dangling token: {table}.{field} = {token:?} refers to no `{target}` record: {path}")]
    DanglingToken {
        /// The table holding the reference.
        table: String,
        /// The field holding the reference.
        field: String,
        /// The token that does not resolve.
        token: String,
        /// The table the token should be found in.
        target: String,
        /// The file of `table`.
        path: PathBuf,
    },
    /// A ZIP container (`.npz`) that cannot be opened or read.
    #[error("bad npz container ({reason}): {path}")]
    Zip {
        /// What is wrong.
        reason: String,
        /// The `.npz` file.
        path: PathBuf,
    },
    /// A malformed `.npy` array (bad magic, header, truncated data...).
    #[error("bad npy array `{member}` ({reason}): {path}")]
    Npy {
        /// The array name inside an `.npz`, or the file name of a lone `.npy`.
        member: String,
        /// What is wrong.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// A required array is absent from an `.npz`.
    #[error("array `{key}` is missing (present: {present:?}): {path}")]
    MissingArray {
        /// The missing key.
        key: String,
        /// The keys that are present.
        present: Vec<String>,
        /// The `.npz` file.
        path: PathBuf,
    },
    /// An array whose dtype is not the expected one.
    #[error("array `{key}` has dtype {got}, expected {expected}: {path}")]
    WrongDtype {
        /// The array name.
        key: String,
        /// The accepted dtype(s).
        expected: String,
        /// The dtype found.
        got: String,
        /// The file.
        path: PathBuf,
    },
    /// An array whose shape is not the expected one.
    #[error("array `{key}` has shape {got:?}, expected {expected:?}: {path}")]
    WrongShape {
        /// The array name.
        key: String,
        /// The expected shape.
        expected: Vec<usize>,
        /// The shape found.
        got: Vec<usize>,
        /// The file.
        path: PathBuf,
    },
    /// A raw binary file of the wrong length (KITTI voxels, LiDAR `.pcd.bin`).
    #[error("file has {got} bytes, expected {expected}: {path}")]
    WrongSize {
        /// The expected size description (e.g. `262144` or `a multiple of 20`).
        expected: String,
        /// The actual size in bytes.
        got: u64,
        /// The file.
        path: PathBuf,
    },
    /// An image that fails to decode or encode.
    #[error("image error: {path}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The codec's error.
        #[source]
        source: image::ImageError,
    },
    /// A text file (calib.txt, poses.txt, split list...) with a bad line.
    #[error("line {line}: {reason}: {path}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
        /// The file.
        path: PathBuf,
    },
    /// A table record whose value is unusable (a zero quaternion, a singular intrinsic matrix,
    /// a translation of 1e300 m...).
    #[error("{table} record {token:?}: `{field}` {reason}: {path}")]
    BadRecord {
        /// The table (e.g. `calibrated_sensor`).
        table: &'static str,
        /// The record's token.
        token: String,
        /// The field (e.g. `rotation`).
        field: &'static str,
        /// What is wrong.
        reason: String,
        /// The table's file.
        path: PathBuf,
    },
    /// A dataset that is well-formed file by file but inconsistent as a whole.
    #[error("{reason}: {path}")]
    Invalid {
        /// What is wrong.
        reason: String,
        /// The file or folder concerned.
        path: PathBuf,
    },
}

impl OccDataError {
    /// Shorthand for [`OccDataError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// Shorthand for [`OccDataError::Invalid`].
    pub fn invalid(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Invalid {
            path: path.into(),
            reason: reason.into(),
        }
    }
}

/// `err` and each of its causes, joined with `": "` (what anyhow's `{:#}` prints), for
/// messages that must carry the whole story in one string (inspect reports, logs).
pub fn error_chain(err: &(dyn std::error::Error + 'static)) -> String {
    let mut out = err.to_string();
    let mut cause = err.source();
    while let Some(c) = cause {
        out.push_str(": ");
        out.push_str(&c.to_string());
        cause = c.source();
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    // See: an error that embeds `{source}` and also returns it as `source()` prints the cause
    // twice under the CLI's `{:#}`.
    #[test]
    fn wrapped_causes_are_printed_once() {
        let err = OccDataError::io(
            "/d/a.jpg",
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file"),
        );
        assert_eq!(err.to_string(), "I/O error: /d/a.jpg");
        assert_eq!(error_chain(&err), "I/O error: /d/a.jpg: no such file");
        let json = serde_json::from_str::<u32>("x").expect_err("json");
        let cause = json.to_string();
        let err = OccDataError::Json {
            path: "/d/scene.json".into(),
            source: json,
        };
        let chain = error_chain(&err);
        assert_eq!(chain.matches(&cause).count(), 1, "{chain}");
        assert!(
            chain.starts_with("malformed JSON: /d/scene.json: "),
            "{chain}"
        );
    }
}
