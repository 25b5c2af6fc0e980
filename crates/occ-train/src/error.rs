//! The crate's error type (STYLE.md §2.6: one thiserror enum, paths last).

use std::path::PathBuf;

/// Errors of occ-train.
#[derive(Debug, thiserror::Error)]
pub enum OccTrainError {
    /// An operating-system I/O error on a file or folder.
    #[error("I/O error: {path}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// A JSON file that does not parse or does not match the schema.
    #[error("malformed JSON: {path}")]
    Json {
        /// The JSON file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: serde_json::Error,
    },
    /// A checkpoint that is truncated, inconsistent or does not fit the model.
    #[error("bad checkpoint: {reason}: {path}")]
    Checkpoint {
        /// What is wrong.
        reason: String,
        /// The checkpoint file.
        path: PathBuf,
    },
    /// A weights file that is of no known format, lacks its architecture or does not fit it.
    #[error("{reason}: {path}")]
    Weights {
        /// What is wrong.
        reason: String,
        /// The weights file.
        path: PathBuf,
    },
    /// A folder given as a checkpoint holds no complete checkpoint.
    #[error("no complete checkpoint (a step-*.ckpt with its step-*.json) in {path}")]
    NoCheckpoint {
        /// The run folder.
        path: PathBuf,
    },
    /// A fresh run into a folder that already holds a run (without `overwrite`).
    #[error(
        "the run folder already holds a run ({found}): continue it with --resume, or replace \
         it with --overwrite, or pick another --run folder: {path}"
    )]
    RunExists {
        /// The run folder.
        path: PathBuf,
        /// What was found (e.g. `config.json, 2 checkpoints`).
        found: String,
    },
    /// Another process holds the run folder's lock.
    #[error(
        "another process ({}) is training in this run folder (it holds .lock); wait for it to \
         finish or stop it: {path}",
        pid.map_or_else(|| "PID unknown".to_string(), |p| format!("PID {p}"))
    )]
    RunLocked {
        /// The run folder.
        path: PathBuf,
        /// The PID written in the lock file, if readable.
        pid: Option<u32>,
    },
    /// `resume` with settings that disagree with the run's stored config.
    #[error(
        "--resume with settings that disagree with the stored run ({}); resume with the stored \
         values or train into a new folder: {path}",
        fields.join("; ")
    )]
    ResumeMismatch {
        /// The stored config the settings were compared with.
        path: PathBuf,
        /// One `field: stored X, given Y` entry per disagreeing field.
        fields: Vec<String>,
    },
    /// An invalid training configuration.
    #[error("invalid training config: {0}")]
    Config(String),
    /// A `--device` this binary cannot run (occ_model::device).
    #[error(transparent)]
    Device(#[from] occ_model::DeviceError),
    /// A data-loading error from occ-data.
    #[error(transparent)]
    Data(#[from] occ_data::OccDataError),
    /// A sample that does not fit the model (shapes, cameras, classes).
    #[error("bad sample {index}: {reason}")]
    Sample {
        /// Index of the sample in the source.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A data-loader worker thread died.
    #[error("data loader worker failed: {0}")]
    Loader(String),
    /// Writing the loss-curve PNG failed.
    #[error("PNG encoding failed: {path}")]
    Image {
        /// The PNG file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
    /// Inference could not run as asked (unknown sample, empty split, unfitting model).
    #[error("predict: {0}")]
    Predict(String),
    /// `predict` stopped on SIGTERM or SIGINT ([`crate::interrupt`]): the finished windows are
    /// kept in `partial` for `--resume`.
    #[error(
        "stopped by {signal} after {done} of {total} windows; they are kept in {}: run the same \
         command with --resume to finish",
        partial.display()
    )]
    Interrupted {
        /// The signal.
        signal: &'static str,
        /// Windows written so far (this call and the ones it resumed).
        done: usize,
        /// Windows of the split.
        total: usize,
        /// The folder holding them.
        partial: PathBuf,
    },
    /// The loss became NaN or infinite.
    #[error("non-finite loss {value} at step {step}")]
    NonFinite {
        /// Optimizer step.
        step: u64,
        /// The loss value.
        value: f32,
    },
}

impl OccTrainError {
    /// An [`OccTrainError::Io`].
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Self::Io {
            path: path.into(),
            source,
        }
    }

    /// An [`OccTrainError::Checkpoint`].
    pub fn checkpoint(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Self::Checkpoint {
            reason: reason.into(),
            path: path.into(),
        }
    }
}

/// `Result` with [`OccTrainError`].
pub type Result<T> = std::result::Result<T, OccTrainError>;
