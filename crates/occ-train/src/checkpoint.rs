//! Atomic checkpoints (official-spec.md §10; burn-notes.md §4 for why not burn records): one binary file
//! `step-<step>.ckpt` per checkpoint holding the model, the AdamW moments and the EMA by
//! parameter path, plus the loop state (step, epoch, position in the epoch, RNG seed, EMA update
//! count, per-parameter optimizer steps), and `step-<step>.json` beside it with the same loop
//! state and the resolved training config. Both are written to a temporary sibling, fsynced and
//! renamed (occ-data `atomic`), so a killed run never leaves a half checkpoint under the final
//! name. The `.json` is renamed first and the `.ckpt` rename is the commit point: a checkpoint
//! exists only when its `.ckpt` has a `.json` beside it that parses and names the same step
//! ([`list_checkpoints`]; resume, `predict` and `init_from` all use this rule). A kill between
//! the two renames leaves a `.json` alone, which the next locked start removes
//! ([`remove_stale_files`]). [`latest_checkpoint`] picks the highest complete step whose file
//! reads back.
//!
//! Run folders ([`RunLock`]): a training process holds an advisory exclusive lock on
//! `<run>/.lock` (with its PID written in it) for the whole run, so a second process on the
//! same folder is refused; the lock dies with the process. While holding it, no other writer is
//! alive, so every `*.tmp-<pid>` temporary of a killed writer and every orphan checkpoint file
//! in the folder is garbage and is removed.
//!
//! Format (little endian): magic `OCCCKPT1`, `u64` header length, a JSON header
//! ([`CheckpointHeader`]), then the f32 data of every tensor in header order.
//!
//! RNG state: every random draw of the loop is derived from `(seed, step)` (dropout: the device
//! is reseeded each step) or `(seed, epoch, index)` (sample order, augmentation), so
//! `seed + step + epoch + cursor` *is* the RNG state.

use std::collections::BTreeMap;
use std::fs;
use std::io::{Read, Write};
use std::path::{Path, PathBuf};

use crate::state::{HostState, HostTensor};
use crate::{OccTrainError, Result};

const MAGIC: &[u8; 8] = b"OCCCKPT1";
/// Checkpoint file extension.
pub const CHECKPOINT_EXT: &str = "ckpt";
/// Extension of the side file beside every checkpoint (loop state + training config).
pub const SIDE_EXT: &str = "json";
/// Sub-folder of a run folder holding the checkpoints.
pub const CHECKPOINT_SUBDIR: &str = "checkpoints";

/// Folder of the checkpoints of a run.
pub fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join(CHECKPOINT_SUBDIR)
}
/// The run's resolved training config, in the run folder.
pub const CONFIG_FILE: &str = "config.json";
/// One JSON line per step, in the run folder.
pub const METRICS_FILE: &str = "metrics.jsonl";
/// The loss curves, in the run folder.
pub const LOSS_PLOT_FILE: &str = "loss.svg";
/// The advisory lock of a run folder (holds the PID of its holder).
pub const LOCK_FILE: &str = ".lock";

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

/// The side file `step-<step>.json` of a checkpoint.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SideFile {
    /// The loop state (the same as in the checkpoint's header).
    pub state: LoopState,
    /// The resolved training config (a serialized [`crate::TrainConfig`]).
    pub config: serde_json::Value,
}

/// Path of the side file of `checkpoint`.
pub fn side_path(checkpoint: &Path) -> PathBuf {
    checkpoint.with_extension(SIDE_EXT)
}

/// Reads the side file of `checkpoint`.
///
/// # Errors
/// I/O errors naming a missing checkpoint; [`OccTrainError::Checkpoint`] naming the checkpoint
/// when its side file is missing (the checkpoint is incomplete); I/O or JSON errors naming the
/// side file.
pub fn read_side_file(checkpoint: &Path) -> Result<SideFile> {
    if let Err(e) = fs::metadata(checkpoint) {
        return Err(OccTrainError::io(checkpoint, e));
    }
    let path = side_path(checkpoint);
    let text = match fs::read(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(OccTrainError::checkpoint(
                checkpoint,
                format!(
                    "incomplete checkpoint: its side file {} is missing (the writer was killed \
                     before the commit, or the file was removed)",
                    path.display()
                ),
            ));
        }
        Err(e) => return Err(OccTrainError::io(&path, e)),
    };
    serde_json::from_slice(&text).map_err(|source| OccTrainError::Json { path, source })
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

/// `step` of a file named `step-<step>.<ext>` with `ext` the given extension.
fn step_of(name: &str, ext: &str) -> Option<u64> {
    let stem = name.strip_suffix(ext)?.strip_suffix('.')?;
    let digits = stem.strip_prefix("step-")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Makes the renames in `dir` durable in their order (best effort; a no-op where folders
/// cannot be opened).
fn sync_dir(dir: &Path) {
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `ckpt` (and `config` + loop state as JSON beside it) atomically, the `.json` first and
/// the `.ckpt` last (the commit point); then removes all but `keep_last` checkpoints (0 = keep
/// all): the one just written and the newest others. Returns the checkpoint path.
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
    let side = SideFile {
        state: ckpt.state.clone(),
        config: config.clone(),
    };
    let json_path = side_path(&path);
    let text = serde_json::to_vec_pretty(&side).map_err(|e| OccTrainError::Json {
        path: json_path.clone(),
        source: e,
    })?;
    occ_data::atomic::write_atomic(&json_path, &text)?;
    sync_dir(dir);
    let had_checkpoint = path.exists();
    let written = occ_data::atomic::write_atomic_with(&path, |w| {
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
    });
    if let Err(e) = written {
        if !had_checkpoint {
            // no commit: the side file alone would be an orphan
            let _ = fs::remove_file(&json_path);
        }
        return Err(e.into());
    }
    sync_dir(dir);
    if keep_last > 0 {
        let others: Vec<(u64, PathBuf)> = list_checkpoints(dir)?
            .into_iter()
            .filter(|(s, _)| *s != ckpt.state.step)
            .collect();
        let n = others.len();
        for (_, old) in others.into_iter().take(n.saturating_sub(keep_last - 1)) {
            // the .ckpt first: once it is gone, the checkpoint no longer exists
            let _ = fs::remove_file(&old);
            let _ = fs::remove_file(side_path(&old));
        }
    }
    Ok(path)
}

/// Reads a checkpoint file and checks what the file alone can tell: every value finite (a
/// training run stops on a non-finite loss, so NaN or infinity means damage, and would make
/// `predict` write garbage), every AdamW moment and EMA average as long as the model tensor it
/// belongs to (else the first optimizer step or EMA update would panic on the shape), and the
/// step of its loop state equal to the side file's when one is beside it.
///
/// # Errors
/// I/O errors, or [`OccTrainError::Checkpoint`] for a wrong magic, a truncated file, an
/// inconsistent header, a non-finite value, a moment or average that does not fit its model
/// tensor, or a step that differs from the side file's.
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
        // Checked: a corrupt header may hold dims whose product overflows.
        let elements = rec
            .dims
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d));
        if elements != Some(rec.len) {
            return Err(bad(&format!("shape/length mismatch of {}", rec.name)));
        }
        let end = rec
            .len
            .checked_mul(4)
            .and_then(|n| pos.checked_add(n))
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| bad("truncated data"))?;
        let data: Vec<f32> = bytes[pos..end]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(bad(&format!(
                "tensor {} holds {} at element {i}: the checkpoint is damaged",
                rec.name, data[i]
            )));
        }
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
    check_partners(&ckpt).map_err(|r| bad(&r))?;
    // the side file is the commit record: a header naming another step is damage. (Only the
    // step: the loop saves twice at a step that ends an epoch, `epoch e, batch n` and then
    // `epoch e + 1, batch 0`, the same state; a kill between the second save's two renames
    // leaves one of each, which is fine to resume from.)
    if let Ok(text) = fs::read(side_path(path))
        && let Ok(side) = serde_json::from_slice::<SideFile>(&text)
        && side.state.step != ckpt.state.step
    {
        return Err(bad(&format!(
            "its loop state names step {} but the side file {} step {}",
            ckpt.state.step,
            side_path(path).display(),
            side.state.step
        )));
    }
    Ok(ckpt)
}

/// Every `optim/<p>.exp_avg[_sq]` and `ema/<p>` must hold as many values as `model/<p>` (when
/// the model tensor is there; whether it fits the model is checked where it is loaded).
fn check_partners(ckpt: &Checkpoint) -> std::result::Result<(), String> {
    let moments = ckpt.optim.iter().map(|(k, t)| {
        let param = k
            .strip_suffix(".exp_avg_sq")
            .or_else(|| k.strip_suffix(".exp_avg"))
            .unwrap_or(k);
        ("optim", k, param, t)
    });
    let averages = ckpt
        .ema
        .iter()
        .flatten()
        .map(|(k, t)| ("ema", k, k.as_str(), t));
    for (group, key, param, t) in moments.chain(averages) {
        if let Some(m) = ckpt.model.get(param)
            && m.data.len() != t.data.len()
        {
            return Err(format!(
                "tensor {group}/{key} holds {} values but model/{param} holds {}",
                t.data.len(),
                m.data.len()
            ));
        }
    }
    Ok(())
}

/// File names in `dir` (none if `dir` does not exist).
fn file_names(dir: &Path) -> Result<Vec<String>> {
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(OccTrainError::io(dir, e)),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| OccTrainError::io(dir, e))?;
        if let Some(name) = entry.file_name().to_str() {
            out.push(name.to_string());
        }
    }
    out.sort();
    Ok(out)
}

/// `(step, path)` of every complete checkpoint in `dir`, by step (none if `dir` does not
/// exist): a `step-<step>.ckpt` whose `step-<step>.json` exists, parses and names the same
/// step. Incomplete ones (a writer killed between the two renames) are skipped with a warning.
///
/// # Errors
/// I/O errors listing an existing folder.
pub fn list_checkpoints(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let mut out = Vec::new();
    for name in file_names(dir)? {
        let Some(step) = step_of(&name, CHECKPOINT_EXT) else {
            continue;
        };
        let path = dir.join(&name);
        match read_side_file(&path) {
            Ok(side) if side.state.step == step => out.push((step, path)),
            Ok(side) => log::warn!(
                "ignoring checkpoint {}: its side file names step {}",
                path.display(),
                side.state.step
            ),
            Err(e) => log::warn!("ignoring checkpoint: {e}"),
        }
    }
    out.sort();
    Ok(out)
}

/// The newest complete checkpoint of `dir` ([`list_checkpoints`]) that reads back (a damaged
/// newest one is skipped with a warning), or `None` when `dir` holds no complete checkpoint.
///
/// # Errors
/// I/O errors listing `dir`; the newest checkpoint's error when there are complete checkpoints
/// but none reads back (so that a resume never mistakes a run with damaged checkpoints for an
/// empty one and starts over, truncating its `metrics.jsonl`).
pub fn latest_checkpoint(dir: &Path) -> Result<Option<(PathBuf, Checkpoint)>> {
    let mut all = list_checkpoints(dir)?;
    let mut newest_error = None;
    while let Some((_, path)) = all.pop() {
        match load_checkpoint(&path) {
            Ok(c) => return Ok(Some((path, c))),
            Err(e) => {
                log::warn!("skipping unreadable checkpoint: {e}");
                newest_error.get_or_insert(e);
            }
        }
    }
    match newest_error {
        None => Ok(None),
        Some(e) => Err(e),
    }
}

// ------------------------------------------------------------------------------------------
// Run folders

/// The advisory exclusive lock on `<run>/.lock`, held for the whole run (released on drop, and
/// by the operating system when the process dies).
#[derive(Debug)]
pub struct RunLock {
    run_dir: PathBuf,
    file: fs::File,
    created_dir: bool,
    created_lock: bool,
}

impl RunLock {
    /// Creates `run_dir` if needed and locks it, writing this process's PID into the lock file.
    ///
    /// # Errors
    /// [`OccTrainError::RunLocked`] (with the holder's PID when readable) when another process
    /// holds the lock; I/O errors.
    pub fn acquire(run_dir: &Path) -> Result<Self> {
        let created_dir = !run_dir.exists();
        fs::create_dir_all(run_dir).map_err(|e| OccTrainError::io(run_dir, e))?;
        let path = run_dir.join(LOCK_FILE);
        let result = Self::lock_file(&path);
        let (mut file, created_lock) = match result {
            Ok(f) => f,
            Err(e) => {
                if created_dir && !matches!(e, OccTrainError::RunLocked { .. }) {
                    let _ = fs::remove_dir(run_dir);
                }
                return Err(e);
            }
        };
        let written = (|| {
            file.set_len(0)?;
            writeln!(file, "{}", std::process::id())?;
            file.flush()
        })();
        written.map_err(|e| OccTrainError::io(&path, e))?;
        Ok(Self {
            run_dir: run_dir.to_path_buf(),
            file,
            created_dir,
            created_lock,
        })
    }

    /// Opens and locks `path`; retries when the file was replaced between opening and locking
    /// (a holder removing it on its way out), so two processes never lock different files.
    fn lock_file(path: &Path) -> Result<(fs::File, bool)> {
        let run_dir = path.parent().unwrap_or(Path::new("."));
        for _ in 0..16 {
            let existed = path.exists();
            let file = fs::OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(path)
                .map_err(|e| OccTrainError::io(path, e))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    let pid = fs::read_to_string(path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    return Err(OccTrainError::RunLocked {
                        path: run_dir.to_path_buf(),
                        pid,
                    });
                }
                Err(fs::TryLockError::Error(e)) => return Err(OccTrainError::io(path, e)),
            }
            if same_file(&file, path) {
                return Ok((file, !existed));
            }
        }
        Err(OccTrainError::io(
            path,
            std::io::Error::other("the lock file keeps being replaced"),
        ))
    }

    /// The locked run folder.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// Releases the lock and removes what acquiring it created: the lock file (if it was new)
    /// and the run folder (if it was new and is now empty). For a run that failed before it
    /// wrote anything.
    pub fn release_and_remove(self) {
        if self.created_lock {
            let _ = fs::remove_file(self.run_dir.join(LOCK_FILE));
        }
        drop(self.file);
        if self.created_dir {
            let _ = fs::remove_dir(&self.run_dir);
        }
    }
}

/// Whether the open `file` is the file at `path` now.
#[cfg(unix)]
fn same_file(file: &fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt as _;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

/// Whether the open `file` is the file at `path` now (not checked off Unix).
#[cfg(not(unix))]
fn same_file(_file: &fs::File, path: &Path) -> bool {
    path.exists()
}

/// What of a previous run `run_dir` holds (`config.json`, `metrics.jsonl`, `loss.svg`, files of
/// checkpoints, complete or not), as a list for messages; `None` when nothing.
///
/// # Errors
/// I/O errors listing the folders.
pub fn describe_run(run_dir: &Path) -> Result<Option<String>> {
    let mut found: Vec<String> = [CONFIG_FILE, METRICS_FILE, LOSS_PLOT_FILE]
        .into_iter()
        .filter(|f| run_dir.join(f).exists())
        .map(str::to_string)
        .collect();
    let ckpt_files = file_names(&run_dir.join(CHECKPOINT_SUBDIR))?
        .iter()
        .filter(|n| step_of(n, CHECKPOINT_EXT).is_some() || step_of(n, SIDE_EXT).is_some())
        .count();
    if ckpt_files > 0 {
        found.push(format!(
            "{ckpt_files} checkpoint files in {CHECKPOINT_SUBDIR}/"
        ));
    }
    Ok((!found.is_empty()).then(|| found.join(", ")))
}

fn remove_listed(paths: Vec<PathBuf>) -> Result<Vec<PathBuf>> {
    let mut removed = Vec::new();
    for p in paths {
        match fs::remove_file(&p) {
            Ok(()) => removed.push(p),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(OccTrainError::io(&p, e)),
        }
    }
    Ok(removed)
}

/// Removes the garbage of killed writers from a run folder whose [`RunLock`] the caller holds
/// (so no other writer is alive): every `*.tmp-<pid>` in the folder and in its checkpoint
/// folder, every `step-<n>.ckpt` without its `step-<n>.json` and every `step-<n>.json` without its
/// `step-<n>.ckpt`. Returns what was removed (each is also logged).
///
/// # Errors
/// I/O errors.
pub fn remove_stale_files(lock: &RunLock) -> Result<Vec<PathBuf>> {
    let run_dir = lock.run_dir();
    let ckpt_dir = run_dir.join(CHECKPOINT_SUBDIR);
    let mut stale = Vec::new();
    for dir in [run_dir, ckpt_dir.as_path()] {
        for name in file_names(dir)? {
            if occ_data::atomic::is_temp_name(&name) {
                stale.push(dir.join(name));
            }
        }
    }
    let names = file_names(&ckpt_dir)?;
    for name in &names {
        let partner_ext = if step_of(name, CHECKPOINT_EXT).is_some() {
            SIDE_EXT
        } else if step_of(name, SIDE_EXT).is_some() {
            CHECKPOINT_EXT
        } else {
            continue;
        };
        let path = ckpt_dir.join(name);
        if !path.with_extension(partner_ext).exists() {
            stale.push(path);
        }
    }
    let removed = remove_listed(stale)?;
    for p in &removed {
        log::warn!("removed a killed writer's leftover: {}", p.display());
    }
    Ok(removed)
}

/// Removes the files a previous run wrote into `run_dir` (`--overwrite`): its checkpoints and
/// their side files, temporaries, `config.json`, `metrics.jsonl` and `loss.svg`; other files
/// are kept, and so is the lock file, which the caller holds (removing a held lock file would
/// let a third process lock a new one). Returns what was removed (each is also logged).
///
/// # Errors
/// I/O errors.
pub fn clear_run(lock: &RunLock) -> Result<Vec<PathBuf>> {
    let run_dir = lock.run_dir();
    let ckpt_dir = run_dir.join(CHECKPOINT_SUBDIR);
    let mut paths: Vec<PathBuf> = [CONFIG_FILE, METRICS_FILE, LOSS_PLOT_FILE]
        .into_iter()
        .map(|f| run_dir.join(f))
        .collect();
    for name in file_names(run_dir)? {
        if occ_data::atomic::is_temp_name(&name) {
            paths.push(run_dir.join(name));
        }
    }
    for name in file_names(&ckpt_dir)? {
        if step_of(&name, CHECKPOINT_EXT).is_some()
            || step_of(&name, SIDE_EXT).is_some()
            || occ_data::atomic::is_temp_name(&name)
        {
            paths.push(ckpt_dir.join(name));
        }
    }
    let removed = remove_listed(paths)?;
    if ckpt_dir.is_dir() && file_names(&ckpt_dir)?.is_empty() {
        fs::remove_dir(&ckpt_dir).map_err(|e| OccTrainError::io(&ckpt_dir, e))?;
    }
    for p in &removed {
        log::info!("--overwrite: removed {}", p.display());
    }
    Ok(removed)
}

#[cfg(test)]
mod tests {
    use occ_data::testing::fuzz;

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
    fn temporaries_and_checkpoint_names() {
        assert!(occ_data::atomic::is_temp_name(
            "step-00000002.ckpt.tmp-4242"
        ));
        assert!(occ_data::atomic::is_temp_name("config.json.tmp-1"));
        assert!(!occ_data::atomic::is_temp_name("notes.tmp-draft"));
        assert!(!occ_data::atomic::is_temp_name(".tmp-12"));
        assert!(!occ_data::atomic::is_temp_name("config.json.tmp-"));
        assert_eq!(step_of("step-00000012.ckpt", CHECKPOINT_EXT), Some(12));
        assert_eq!(step_of("step-00000012.json", SIDE_EXT), Some(12));
        assert_eq!(step_of("step-00000012.ckpt.tmp-3", CHECKPOINT_EXT), None);
        assert_eq!(step_of("step-.ckpt", CHECKPOINT_EXT), None);
        assert_eq!(step_of("best.ckpt", CHECKPOINT_EXT), None);
    }

    #[test]
    fn a_checkpoint_exists_only_with_its_side_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = serde_json::json!({"preset": "tiny"});
        let p = save_checkpoint(dir.path(), &sample(3), &cfg, 0).expect("save");
        assert_eq!(list_checkpoints(dir.path()).expect("list").len(), 1);
        // a side file naming another step does not count either
        let side = std::fs::read(side_path(&p)).expect("side");
        std::fs::copy(&p, checkpoint_path(dir.path(), 4)).expect("copy");
        std::fs::write(side_path(&checkpoint_path(dir.path(), 4)), side).expect("write");
        std::fs::copy(&p, checkpoint_path(dir.path(), 5)).expect("copy");
        let listed: Vec<u64> = list_checkpoints(dir.path())
            .expect("list")
            .into_iter()
            .map(|x| x.0)
            .collect();
        assert_eq!(listed, vec![3]);
        let err = read_side_file(&checkpoint_path(dir.path(), 5)).unwrap_err();
        assert!(err.to_string().contains("incomplete checkpoint"), "{err}");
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
        // a damaged newest file (with a valid side file) is skipped
        std::fs::write(checkpoint_path(dir.path(), 11), b"OCCCKPT1garbage").expect("write");
        let side = SideFile {
            state: sample(11).state,
            config: cfg.clone(),
        };
        let side = serde_json::to_vec(&side).expect("ser");
        std::fs::write(side_path(&checkpoint_path(dir.path(), 11)), side).expect("write");
        assert_eq!(list_checkpoints(dir.path()).expect("list").len(), 3);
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

    #[test]
    fn damaged_values_misfit_moments_and_a_disagreeing_side_file_are_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = serde_json::json!({"preset": "tiny"});
        let path = checkpoint_path(dir.path(), 3);
        let mut nan = sample(3);
        if let Some(ema) = nan.ema.as_mut() {
            ema.get_mut("a.weight").expect("ema entry").data[2] = f32::NAN;
        }
        save_checkpoint(dir.path(), &nan, &cfg, 0).expect("save");
        let err = load_checkpoint(&path).expect_err("NaN").to_string();
        assert!(
            err.contains("ema/a.weight holds NaN at element 2") && err.contains("step-00000003"),
            "{err}"
        );
        // a moment longer than its parameter: the first AdamW step would panic on the shape
        let mut long = sample(3);
        long.optim.insert(
            "a.weight.exp_avg_sq".into(),
            HostTensor {
                dims: vec![5],
                data: vec![0.0; 5],
            },
        );
        save_checkpoint(dir.path(), &long, &cfg, 0).expect("save");
        let err = load_checkpoint(&path).expect_err("misfit").to_string();
        assert!(
            err.contains("optim/a.weight.exp_avg_sq holds 5 values but model/a.weight holds 4"),
            "{err}"
        );
        let mut short = sample(3);
        if let Some(ema) = short.ema.as_mut() {
            ema.insert(
                "a.weight".into(),
                HostTensor {
                    dims: vec![1],
                    data: vec![0.5],
                },
            );
        }
        save_checkpoint(dir.path(), &short, &cfg, 0).expect("save");
        assert!(load_checkpoint(&path).is_err());
        // the side file is the commit record: a header naming another step is damage
        save_checkpoint(dir.path(), &sample(3), &cfg, 0).expect("save");
        assert_eq!(load_checkpoint(&path).expect("clean"), sample(3));
        let side_with = |state: LoopState| {
            let side = SideFile {
                state,
                config: cfg.clone(),
            };
            fs::write(side_path(&path), serde_json::to_vec(&side).expect("ser")).expect("write");
        };
        let mut other = sample(3).state;
        other.step = 9;
        side_with(other);
        let err = load_checkpoint(&path)
            .expect_err("disagreeing side")
            .to_string();
        assert!(err.contains("names step 3 but the side file"), "{err}");
        // the epoch-end save at an already saved step: `epoch + 1, batch 0` in the side file
        // beside the first save's `.ckpt` (a kill between the renames) is the same state
        let mut next_epoch = sample(3).state;
        next_epoch.epoch += 1;
        next_epoch.batch_in_epoch = 0;
        side_with(next_epoch);
        assert_eq!(load_checkpoint(&path).expect("same step"), sample(3));
        // the only complete checkpoint is damaged: an error, not "no checkpoint" (a resume
        // would start over)
        save_checkpoint(dir.path(), &nan, &cfg, 0).expect("save");
        let err = latest_checkpoint(dir.path()).expect_err("damaged");
        assert!(err.to_string().contains("holds NaN"), "{err}");
        fs::remove_file(&path).expect("rm");
        assert_eq!(latest_checkpoint(dir.path()).expect("none"), None);
    }

    /// The error text the fuzz loops check.
    fn err_text<T>(r: Result<T>) -> std::result::Result<(), String> {
        r.map(|_| ()).map_err(|e| occ_data::error_chain(&e))
    }

    #[test]
    fn fuzz_checkpoint_and_side_file_readers() {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = serde_json::json!({"preset": "tiny", "lr": 2e-4, "dims": [1, 2, 3]});
        let src = save_checkpoint(dir.path(), &sample(3), &cfg, 0).expect("save");
        let seed = fs::read(&src).expect("read");
        let side_seed = fs::read(side_path(&src)).expect("read side");
        let path = dir.path().join("fuzz.ckpt");
        let name = "fuzz.ckpt";
        fuzz("checkpoint", 0xC4E1, 300, &seed, true, Some(name), |b| {
            fs::write(&path, b).expect("write mutant");
            err_text(load_checkpoint(&path))
        });
        // The JSON header alone, re-framed with a consistent length, so that number mutations
        // (huge dims, `len`s, negative counts) reach the header checks.
        let hlen = u64::from_le_bytes(seed[8..16].try_into().expect("8 bytes")) as usize;
        let (header, data) = (&seed[16..16 + hlen], &seed[16 + hlen..]);
        fuzz(
            "checkpoint header",
            0xC4E2,
            300,
            header,
            true,
            Some(name),
            |h| {
                let mut b = MAGIC.to_vec();
                b.extend_from_slice(&(h.len() as u64).to_le_bytes());
                b.extend_from_slice(h);
                b.extend_from_slice(data);
                fs::write(&path, b).expect("write mutant");
                err_text(load_checkpoint(&path))
            },
        );
        fs::write(&path, &seed).expect("write");
        let side = side_path(&path);
        fuzz(
            "side file",
            0xC4E3,
            300,
            &side_seed,
            true,
            Some("fuzz.json"),
            |b| {
                fs::write(&side, b).expect("write mutant");
                err_text(read_side_file(&path))
            },
        );
    }
}
