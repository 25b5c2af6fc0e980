//! Atomic checkpoints (issue 4; burn-notes.md §4 for why not burn records): one binary file
//! `step-<step>.ckpt` per checkpoint holding the model, the AdamW moments and the EMA by
//! parameter path, plus the loop state (step, epoch, position in the epoch, RNG seed, EMA update
//! count, per-parameter optimizer steps), and `step-<step>.json` beside it with the same loop
//! state and the resolved training config. Both are written to a temporary sibling, fsynced and
//! renamed (occ-data `atomic`), so a killed run never leaves a half checkpoint under the final
//! name. [`latest_checkpoint`] picks the highest step whose file reads back.
//!
//! Format (little endian): magic `OCCCKPT1`, `u64` header length, a JSON header
//! ([`CheckpointHeader`]), then the f32 data of every tensor in header order.
//!
//! RNG state: every random draw of the loop is derived from `(seed, step)` (dropout: the device
//! is reseeded each step) or `(seed, epoch, index)` (sample order, augmentation), so
//! `seed + step + epoch + cursor` *is* the RNG state.

use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::state::{HostState, HostTensor};
use crate::{OccTrainError, Result};

const MAGIC: &[u8; 8] = b"OCCCKPT1";
/// Checkpoint file extension.
pub const CHECKPOINT_EXT: &str = "ckpt";

/// Loop state stored in every checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopState {
    /// Optimizer steps done.
    pub step: u64,
    /// Current 0-based epoch.
    pub epoch: u64,
    /// Batches of `epoch` already consumed.
    pub batch_in_epoch: u64,
    /// Run seed (all RNG streams derive from it).
    pub seed: u64,
    /// EMA update count (`None` without EMA).
    pub ema_updates: Option<u64>,
    /// Per-parameter AdamW step counts.
    pub optim_steps: BTreeMap<String, u64>,
    /// Samples seen.
    pub samples_seen: u64,
    /// Training seconds spent before this checkpoint (across resumes).
    pub elapsed_s: f64,
}

/// One tensor record of the header.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorRecord {
    /// `model/<path>`, `optim/<path>.exp_avg[_sq]` or `ema/<path>`.
    pub name: String,
    /// Shape.
    pub dims: Vec<usize>,
    /// Element count.
    pub len: usize,
}

/// The JSON header.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointHeader {
    /// Loop state.
    pub state: LoopState,
    /// Tensors in data order.
    pub tensors: Vec<TensorRecord>,
}

/// A checkpoint in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Checkpoint {
    /// Loop state.
    pub state: LoopState,
    /// Model state (weights and BN statistics).
    pub model: HostState,
    /// AdamW moments.
    pub optim: HostState,
    /// EMA averages.
    pub ema: Option<HostState>,
}

/// Path of the checkpoint of `step` in `dir`.
pub fn checkpoint_path(dir: &Path, step: u64) -> PathBuf {
    dir.join(format!("step-{step:08}.{CHECKPOINT_EXT}"))
}

/// Writes `ckpt` (and `config` + loop state as JSON beside it) atomically; removes all but the
/// newest `keep_last` checkpoints (0 = keep all). Returns the checkpoint path.
///
/// # Errors
/// I/O errors naming the file.
pub fn save_checkpoint(
    dir: &Path,
    ckpt: &Checkpoint,
    config: &serde_json::Value,
    keep_last: usize,
) -> Result<PathBuf> {
    let path = checkpoint_path(dir, ckpt.state.step);
    let groups: [(&str, Option<&HostState>); 3] = [
        ("model", Some(&ckpt.model)),
        ("optim", Some(&ckpt.optim)),
        ("ema", ckpt.ema.as_ref()),
    ];
    let mut tensors = Vec::new();
    let mut blobs: Vec<&HostTensor> = Vec::new();
    for (prefix, group) in groups {
        for (k, t) in group.into_iter().flatten() {
            tensors.push(TensorRecord {
                name: format!("{prefix}/{k}"),
                dims: t.dims.clone(),
                len: t.data.len(),
            });
            blobs.push(t);
        }
    }
    let header = CheckpointHeader {
        state: ckpt.state.clone(),
        tensors,
    };
    let header_bytes = serde_json::to_vec(&header).map_err(|e| OccTrainError::Json {
        path: path.clone(),
        source: e,
    })?;
    occ_data::atomic::write_atomic_with(&path, |w| {
        w.write_all(MAGIC)?;
        w.write_all(&(header_bytes.len() as u64).to_le_bytes())?;
        w.write_all(&header_bytes)?;
        for t in &blobs {
            let mut buf = Vec::with_capacity(t.data.len() * 4);
            for v in &t.data {
                buf.extend_from_slice(&v.to_le_bytes());
            }
            w.write_all(&buf)?;
        }
        Ok(())
    })?;
    let side = serde_json::json!({ "state": ckpt.state, "config": config });
    let json_path = path.with_extension("json");
    let text = serde_json::to_vec_pretty(&side).map_err(|e| OccTrainError::Json {
        path: json_path.clone(),
        source: e,
    })?;
    occ_data::atomic::write_atomic(&json_path, &text)?;
    if keep_last > 0 {
        let mut all = list_checkpoints(dir)?;
        all.sort();
        let n = all.len();
        for (_, old) in all.into_iter().take(n.saturating_sub(keep_last)) {
            let _ = std::fs::remove_file(&old);
            let _ = std::fs::remove_file(old.with_extension("json"));
        }
    }
    Ok(path)
}

/// Reads a checkpoint file.
///
/// # Errors
/// I/O errors, or [`OccTrainError::Checkpoint`] for a wrong magic, a truncated file or an
/// inconsistent header.
pub fn load_checkpoint(path: &Path) -> Result<Checkpoint> {
    let mut f = std::fs::File::open(path).map_err(|e| OccTrainError::io(path, e))?;
    let mut bytes = Vec::new();
    f.read_to_end(&mut bytes)
        .map_err(|e| OccTrainError::io(path, e))?;
    let bad = |r: &str| OccTrainError::checkpoint(path, r);
    if bytes.len() < 16 || &bytes[..8] != MAGIC {
        return Err(bad("not an occ-train checkpoint (magic)"));
    }
    let mut len8 = [0u8; 8];
    len8.copy_from_slice(&bytes[8..16]);
    let hlen = usize::try_from(u64::from_le_bytes(len8)).map_err(|_| bad("header length"))?;
    let hend = 16usize
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("truncated header"))?;
    let header: CheckpointHeader =
        serde_json::from_slice(&bytes[16..hend]).map_err(|e| OccTrainError::Json {
            path: path.to_path_buf(),
            source: e,
        })?;
    let mut pos = hend;
    let mut ckpt = Checkpoint {
        state: header.state,
        model: HostState::new(),
        optim: HostState::new(),
        ema: None,
    };
    for rec in header.tensors {
        if rec.dims.iter().product::<usize>() != rec.len {
            return Err(bad(&format!("shape/length mismatch of {}", rec.name)));
        }
        let end = rec
            .len
            .checked_mul(4)
            .and_then(|n| pos.checked_add(n))
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad("truncated data"))?;
        let data = bytes[pos..end]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        pos = end;
        let t = HostTensor {
            dims: rec.dims,
            data,
        };
        let (group, key) = rec
            .name
            .split_once('/')
            .ok_or_else(|| bad(&format!("tensor name {}", rec.name)))?;
        match group {
            "model" => ckpt.model.insert(key.to_string(), t),
            "optim" => ckpt.optim.insert(key.to_string(), t),
            "ema" => ckpt
                .ema
                .get_or_insert_with(HostState::new)
                .insert(key.to_string(), t),
            _ => return Err(bad(&format!("tensor group {group}"))),
        };
    }
    if pos != bytes.len() {
        return Err(bad("trailing bytes"));
    }
    Ok(ckpt)
}

/// `(step, path)` of every checkpoint file in `dir` (none if `dir` does not exist).
///
/// # Errors
/// I/O errors listing an existing folder.
pub fn list_checkpoints(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(OccTrainError::io(dir, e)),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| OccTrainError::io(dir, e))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some(CHECKPOINT_EXT) {
            continue;
        }
        let step = path
            .file_stem()
            .and_then(|s| s.to_str())
            .and_then(|s| s.strip_prefix("step-"))
            .and_then(|s| s.parse::<u64>().ok());
        if let Some(step) = step {
            out.push((step, path));
        }
    }
    Ok(out)
}

/// The newest checkpoint of `dir` that reads back (a damaged newest one is skipped with a
/// warning), or `None`.
///
/// # Errors
/// I/O errors listing `dir`.
pub fn latest_checkpoint(dir: &Path) -> Result<Option<(PathBuf, Checkpoint)>> {
    let mut all = list_checkpoints(dir)?;
    all.sort();
    while let Some((_, path)) = all.pop() {
        match load_checkpoint(&path) {
            Ok(c) => return Ok(Some((path, c))),
            Err(e) => log::warn!("skipping unreadable checkpoint: {e}"),
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(step: u64) -> Checkpoint {
        let t = |v: Vec<f32>, dims: Vec<usize>| HostTensor { dims, data: v };
        Checkpoint {
            state: LoopState {
                step,
                epoch: 1,
                batch_in_epoch: 3,
                seed: 7,
                ema_updates: Some(12),
                optim_steps: [("a.weight".to_string(), step)].into(),
                samples_seen: 9,
                elapsed_s: 1.5,
            },
            model: [(
                "a.weight".to_string(),
                t(vec![1.0, -2.5, 3.25, 0.0], vec![2, 2]),
            )]
            .into(),
            optim: [("a.weight.exp_avg".to_string(), t(vec![0.1; 4], vec![4]))].into(),
            ema: Some(
                [(
                    "a.weight".to_string(),
                    t(vec![f32::MIN_POSITIVE; 4], vec![2, 2]),
                )]
                .into(),
            ),
        }
    }

    #[test]
    fn round_trip_latest_and_pruning() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = serde_json::json!({"preset": "tiny"});
        for step in [2, 10, 4] {
            save_checkpoint(dir.path(), &sample(step), &cfg, 2).expect("save");
        }
        let steps: Vec<u64> = {
            let mut v: Vec<u64> = list_checkpoints(dir.path())
                .expect("list")
                .into_iter()
                .map(|x| x.0)
                .collect();
            v.sort();
            v
        };
        assert_eq!(steps, vec![4, 10]);
        let (path, ckpt) = latest_checkpoint(dir.path()).expect("ok").expect("some");
        assert_eq!(path, checkpoint_path(dir.path(), 10));
        assert_eq!(ckpt, sample(10));
        let side = std::fs::read_to_string(path.with_extension("json")).expect("json");
        assert!(side.contains("\"preset\": \"tiny\""));
        // a damaged newest file is skipped
        std::fs::write(checkpoint_path(dir.path(), 11), b"OCCCKPT1garbage").expect("write");
        let (path, _) = latest_checkpoint(dir.path()).expect("ok").expect("some");
        assert_eq!(path, checkpoint_path(dir.path(), 10));
        let err = load_checkpoint(&checkpoint_path(dir.path(), 11)).unwrap_err();
        assert!(err.to_string().contains("step-00000011.ckpt"), "{err}");
        // no stray temporaries
        let names: Vec<String> = std::fs::read_dir(dir.path())
            .expect("dir")
            .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
            .collect();
        assert!(names.iter().all(|n| !n.contains(".tmp-")), "{names:?}");
    }
}
