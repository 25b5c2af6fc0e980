//! Loading a trained model back: a checkpoint (or the newest complete one of a run folder)
//! under the training config stored beside it, with the EMA weights (official-spec.md §10) on
//! request.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use occ_model::ForecastOcc;

use crate::checkpoint::checkpoint_dir;
use crate::checkpoint::{Checkpoint, LoopState, list_checkpoints, load_checkpoint, read_side_file};
use crate::state::{float_entries, load_host};
use crate::trainer::config::TrainConfig;
use crate::{OccTrainError, Result};

/// Loads a trained model from a checkpoint (EMA weights if `use_ema` and present).
///
/// # Errors
/// As [`load_trained`].
pub fn load_trained_model(
    checkpoint: &Path,
    use_ema: bool,
    device: &Device,
) -> Result<(ForecastOcc, TrainConfig)> {
    let t = load_trained(checkpoint, use_ema, device)?;
    Ok((t.model, t.config))
}

/// A model loaded by [`load_trained`].
pub struct TrainedModel {
    /// The model (on the requested device).
    pub model: ForecastOcc,
    /// The training config stored beside the checkpoint (rebuilds the model config).
    pub config: TrainConfig,
    /// The loop state of the checkpoint.
    pub state: LoopState,
    /// Whether the EMA weights were loaded.
    pub used_ema: bool,
    /// The checkpoint file loaded (the newest complete one when a folder was given).
    pub checkpoint: PathBuf,
}

/// Loads a trained model from a checkpoint and the `config` of its side JSON: the EMA weights
/// if `use_ema` and the checkpoint has them, else the raw weights. `checkpoint` is a
/// `step-*.ckpt` file, or a run folder or its `checkpoints/` folder: then the newest complete
/// checkpoint that reads back, by the rule of resume
/// ([`latest_checkpoint`](crate::checkpoint::latest_checkpoint)): a `.ckpt` without its `.json`
/// (a killed writer) is never used.
///
/// # Errors
/// Unreadable checkpoint, missing side JSON (an incomplete checkpoint), a folder without a
/// complete checkpoint ([`OccTrainError::NoCheckpoint`]), or a checkpoint that does not fit its
/// config.
pub fn load_trained(checkpoint: &Path, use_ema: bool, device: &Device) -> Result<TrainedModel> {
    if !checkpoint.is_dir() {
        let side = read_side_file(checkpoint)?;
        let ckpt = load_checkpoint(checkpoint)?;
        return build_trained(checkpoint, side, ckpt, use_ema, device);
    }
    let dir = match checkpoint_dir(checkpoint) {
        d if d.is_dir() => d,
        _ => checkpoint.to_path_buf(),
    };
    let mut all = list_checkpoints(&dir)?;
    let mut newest_error = None;
    while let Some((_, path)) = all.pop() {
        let side = read_side_file(&path)?;
        match load_checkpoint(&path) {
            Ok(ckpt) => return build_trained(&path, side, ckpt, use_ema, device),
            Err(e) => {
                log::warn!("skipping unreadable checkpoint: {e}");
                newest_error.get_or_insert(e);
            }
        }
    }
    // complete checkpoints that all fail to read: the newest one's error says why
    Err(newest_error.unwrap_or(OccTrainError::NoCheckpoint { path: dir }))
}

/// The model of a read checkpoint under the config of its side file.
fn build_trained(
    checkpoint: &Path,
    side: crate::checkpoint::SideFile,
    ckpt: Checkpoint,
    use_ema: bool,
    device: &Device,
) -> Result<TrainedModel> {
    let side_path = crate::checkpoint::side_path(checkpoint);
    let config: TrainConfig =
        serde_json::from_value(side.config).map_err(|e| OccTrainError::Json {
            path: side_path,
            source: e,
        })?;
    let model = config.model_config()?.init(device);
    let (src, used_ema) = match (use_ema, &ckpt.ema) {
        (true, Some(e)) => (e, true),
        _ => (&ckpt.model, false),
    };
    let (model, report) = load_host(model, src, device, |_| true);
    let total = float_entries(&model).len();
    if report.applied != total || !report.unused.is_empty() || !report.mismatched.is_empty() {
        return Err(OccTrainError::checkpoint(
            checkpoint,
            format!(
                "does not fit its config: {} of {total} entries applied, mismatched {:?}, \
                 unknown {:?}",
                report.applied, report.mismatched, report.unused
            ),
        ));
    }
    Ok(TrainedModel {
        model,
        config,
        state: ckpt.state,
        used_ema,
        checkpoint: checkpoint.to_path_buf(),
    })
}
