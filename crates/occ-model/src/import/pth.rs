//! Reading PyTorch checkpoints (`torch.save` files) into a [`TensorMap`], importing them strictly
//! into the model, and writing the result as a burnpack (`.bpk`) record.
//!
//! Containers (official-spec.md §12): mmcv saves `{'meta', 'state_dict', 'optimizer'}`, the EMA
//! hook `{'epoch', 'state_dict', 'updates'}`; a bare state dict (e.g. timm's
//! `tf_efficientnet_b3` ImageNet file) is accepted too. Only `state_dict` is read; a leading
//! `module.` (DataParallel) on every key is removed. The file is parsed with burn-store's
//! `pytorch_reader` (burn feature `pytorch`); tensors of any float or integer dtype are read as
//! f32 (`num_batches_tracked` is int64 and is ignored by the strict import anyway).
//!
//! Output: [`save_bpk`] writes burn-store's burnpack format (`BurnpackStore`), whose writer goes
//! through a temporary sibling and an atomic rename, so a failed import never leaves a partial
//! file under the final name. Paths in the file are burn's (`bn.gamma`, enum variants kept);
//! [`load_bpk`] reads it back into a module of the same configuration.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::pytorch_reader::{PickleValue, PytorchReader};
use burn::store::{BurnpackStore, ModuleSnapshot, bridge};

use super::{
    IGNORED_SUFFIXES, ImportError, ImportReport, RawTensor, TensorMap, load_official, load_strict,
    timm,
};
use crate::backbone::efficientnet::EfficientNet;
use crate::common::{ParamCount, count_params};
use crate::forecastocc::ForecastOcc;

/// Why reading, importing or saving a checkpoint failed.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// The file is not a readable PyTorch checkpoint.
    #[error("cannot read PyTorch checkpoint: {message}: {path}")]
    Read {
        /// What the reader said.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// The file is a checkpoint, but not of the expected kind.
    #[error("{message}: {path}")]
    Container {
        /// What was expected and found.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// A tensor's bytes could not be read or converted.
    #[error("tensor {key:?}: {message}: {path}")]
    Tensor {
        /// Checkpoint key.
        key: String,
        /// What went wrong.
        message: String,
        /// The file.
        path: PathBuf,
    },
    /// The checkpoint does not fit the model (complete lists).
    #[error("{source}in {path}")]
    Mismatch {
        /// The lists of missing / unused / mis-shaped keys.
        #[source]
        source: ImportError,
        /// The file.
        path: PathBuf,
    },
    /// Writing or reading the burnpack file failed.
    #[error("burnpack: {message}: {path}")]
    Burnpack {
        /// What burn-store said.
        message: String,
        /// The file.
        path: PathBuf,
    },
}

/// The container a checkpoint's tensors came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Container {
    /// A bare state dict at the top level.
    StateDict,
    /// `{'state_dict', ...}`: the top-level keys, and the EMA hook's `epoch` / `updates` when
    /// present (an EMA file has `updates`).
    Wrapped {
        /// Top-level keys, sorted.
        top_keys: Vec<String>,
        /// `epoch` (EMA files; mmcv keeps it under `meta`).
        epoch: Option<i64>,
        /// `updates` (EMA files only).
        updates: Option<i64>,
    },
}

impl Container {
    /// Whether this is an EMA hook file (`updates` beside `state_dict`).
    pub fn is_ema(&self) -> bool {
        matches!(
            self,
            Container::Wrapped {
                updates: Some(_),
                ..
            }
        )
    }
}

impl std::fmt::Display for Container {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Container::StateDict => write!(f, "bare state dict"),
            Container::Wrapped {
                top_keys,
                epoch,
                updates,
            } => {
                write!(f, "{{{}}}", top_keys.join(", "))?;
                if let Some(e) = epoch {
                    write!(f, ", epoch {e}")?;
                }
                if let Some(u) = updates {
                    write!(f, ", EMA updates {u}")?;
                }
                Ok(())
            }
        }
    }
}

/// A checkpoint read into memory.
#[derive(Debug, Clone)]
pub struct PthCheckpoint {
    /// The file.
    pub path: PathBuf,
    /// Where the tensors came from.
    pub container: Container,
    /// State-dict key -> tensor (as f32), `module.` removed.
    pub tensors: TensorMap,
    /// Whether a `module.` prefix was removed from every key.
    pub stripped_module_prefix: bool,
}

fn read_error(path: &Path, e: impl std::fmt::Display) -> CheckpointError {
    CheckpointError::Read {
        message: e.to_string(),
        path: path.to_path_buf(),
    }
}

/// Reads the state dict of a `torch.save` file (see the module docs for the containers).
///
/// # Errors
/// [`CheckpointError::Read`] for an unreadable file or a root that is not a dict,
/// [`CheckpointError::Tensor`] for a tensor whose bytes cannot be read as numbers.
pub fn read_pth(path: &Path) -> Result<PthCheckpoint, CheckpointError> {
    let root = PytorchReader::read_pickle_data(path, None).map_err(|e| read_error(path, e))?;
    let PickleValue::Dict(top) = &root else {
        return Err(CheckpointError::Container {
            message: "the checkpoint's root is not a dict".into(),
            path: path.to_path_buf(),
        });
    };
    let wrapped = matches!(top.get("state_dict"), Some(PickleValue::Dict(_)));
    let container = if wrapped {
        let int = |k: &str| match top.get(k) {
            Some(PickleValue::Int(v)) => Some(*v),
            _ => None,
        };
        let mut top_keys: Vec<String> = top.keys().cloned().collect();
        top_keys.sort();
        Container::Wrapped {
            top_keys,
            epoch: int("epoch"),
            updates: int("updates"),
        }
    } else {
        Container::StateDict
    };
    let reader = if wrapped {
        PytorchReader::with_top_level_key(path, "state_dict")
    } else {
        PytorchReader::new(path)
    }
    .map_err(|e| read_error(path, e))?;
    let mut tensors = TensorMap::new();
    for (key, t) in reader.into_tensors() {
        let shape = t.shape().to_vec();
        let data = bridge::into_data(bridge::from_pytorch(t))
            .map_err(|e| e.to_string())
            .and_then(|d| d.try_into_vec_as::<f32>().map_err(|e| format!("{e:?}")))
            .map_err(|message| CheckpointError::Tensor {
                key: key.clone(),
                message,
                path: path.to_path_buf(),
            })?;
        tensors.insert(key, RawTensor::new(shape, data));
    }
    let stripped_module_prefix =
        !tensors.is_empty() && tensors.keys().all(|k| k.starts_with("module."));
    if stripped_module_prefix {
        tensors = tensors
            .into_iter()
            .map(|(k, v)| (k["module.".len()..].to_string(), v))
            .collect();
    }
    Ok(PthCheckpoint {
        path: path.to_path_buf(),
        container,
        tensors,
        stripped_module_prefix,
    })
}

/// What kind of checkpoint `forecastocc import` expects.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CheckpointKind {
    /// The official detector (`forecastocc.pth`, mmcv container or bare state dict).
    Official,
    /// The official detector from an EMA hook file (`{'epoch', 'state_dict', 'updates'}`).
    OfficialEma,
    /// timm `tf_efficientnet_b3` (ImageNet), mapped onto `img_backbone` only.
    TimmEffnetB3,
}

impl CheckpointKind {
    /// The CLI name.
    pub fn name(self) -> &'static str {
        match self {
            CheckpointKind::Official => "official",
            CheckpointKind::OfficialEma => "official-ema",
            CheckpointKind::TimmEffnetB3 => "timm-effnet-b3",
        }
    }
}

/// Per-prefix counts of a checkpoint (first key segment).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PrefixCount {
    /// First key segment (`img_backbone`, or `layers`, `blocks`... for a bare backbone).
    pub prefix: String,
    /// Keys (incl. `num_batches_tracked`).
    pub keys: usize,
    /// Values (elements) of those keys.
    pub values: usize,
}

/// What an import did; [`std::fmt::Display`] prints the CLI summary.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportSummary {
    /// The kind imported.
    pub kind: CheckpointKind,
    /// The container read.
    pub container: Container,
    /// Keys in the checkpoint's state dict.
    pub checkpoint_keys: usize,
    /// Parameters and BN statistics assigned, and entries ignored (`num_batches_tracked`).
    pub report: ImportReport,
    /// Keys dropped on purpose before the import (timm `classifier.*`).
    pub dropped: Vec<String>,
    /// Per-prefix counts of the checkpoint, in first-seen order of the official parts.
    pub per_prefix: Vec<PrefixCount>,
    /// Parameters of the imported module.
    pub params: ParamCount,
}

impl std::fmt::Display for ImportSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "kind: {}", self.kind.name())?;
        writeln!(f, "container: {}", self.container)?;
        writeln!(
            f,
            "checkpoint keys: {} ({} tensors applied, {} num_batches_tracked ignored, {} dropped)",
            self.checkpoint_keys,
            self.report.applied,
            self.report.ignored,
            self.dropped.len()
        )?;
        for d in &self.dropped {
            writeln!(f, "  dropped: {d}")?;
        }
        writeln!(
            f,
            "parameters: {} learnable + {} BN statistics",
            self.params.learnable, self.params.buffers
        )?;
        writeln!(f, "{:<28} {:>6} {:>12}", "prefix", "keys", "values")?;
        for p in &self.per_prefix {
            writeln!(f, "{:<28} {:>6} {:>12}", p.prefix, p.keys, p.values)?;
        }
        Ok(())
    }
}

/// Per-prefix key / value counts, prefixes in sorted order of the official parts first.
pub fn prefix_counts(tensors: &TensorMap) -> Vec<PrefixCount> {
    let mut by: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
    for (k, t) in tensors {
        let prefix = k.split('.').next().unwrap_or(k);
        let e = by.entry(prefix).or_default();
        e.0 += 1;
        e.1 += t.shape.iter().product::<usize>();
    }
    let order = |p: &str| {
        super::OFFICIAL_PARTS
            .iter()
            .position(|(pre, _)| pre.trim_end_matches('.') == p)
            .unwrap_or(usize::MAX)
    };
    let mut out: Vec<PrefixCount> = by
        .into_iter()
        .map(|(p, (keys, values))| PrefixCount {
            prefix: p.to_string(),
            keys,
            values,
        })
        .collect();
    out.sort_by_key(|p| (order(&p.prefix), p.prefix.clone()));
    out
}

fn mismatch(ckpt: &PthCheckpoint, source: ImportError) -> CheckpointError {
    CheckpointError::Mismatch {
        source,
        path: ckpt.path.clone(),
    }
}

/// Imports an official detector state dict into `model` (any module whose fields are the
/// official prefixes, normally [`ForecastOcc`]): every parameter filled, every key used (only
/// `num_batches_tracked` ignored). `kind` must be [`CheckpointKind::Official`] or
/// [`CheckpointKind::OfficialEma`] (the latter requires an EMA container).
///
/// # Errors
/// [`CheckpointError::Container`] for an EMA kind without an EMA container or the timm kind,
/// [`CheckpointError::Mismatch`] with the complete lists otherwise.
pub fn import_official<M: Module>(
    model: M,
    ckpt: &PthCheckpoint,
    kind: CheckpointKind,
) -> Result<(M, ImportSummary), CheckpointError> {
    match kind {
        CheckpointKind::Official => {}
        CheckpointKind::OfficialEma if ckpt.container.is_ema() => {}
        CheckpointKind::OfficialEma => {
            return Err(CheckpointError::Container {
                message: format!(
                    "--kind official-ema expects an EMA hook file {{'epoch', 'state_dict', \
                     'updates'}}, found {}",
                    ckpt.container
                ),
                path: ckpt.path.clone(),
            });
        }
        CheckpointKind::TimmEffnetB3 => {
            return Err(CheckpointError::Container {
                message: "import_official called with the timm kind".into(),
                path: ckpt.path.clone(),
            });
        }
    }
    let (model, report) = load_official(model, &ckpt.tensors).map_err(|e| mismatch(ckpt, e))?;
    let params = count_params(&model);
    Ok((
        model,
        ImportSummary {
            kind,
            container: ckpt.container.clone(),
            checkpoint_keys: ckpt.tensors.len(),
            report,
            dropped: Vec::new(),
            per_prefix: prefix_counts(&ckpt.tensors),
            params,
        },
    ))
}

/// Imports a timm `tf_efficientnet_b3` state dict into an EfficientNet-B3 backbone
/// ([`timm`] tables; `classifier.*` dropped). Strict like [`import_official`].
///
/// # Errors
/// [`CheckpointError::Mismatch`] with the complete lists (in mmcls names, timm names in
/// parentheses where they differ).
pub fn import_timm_effnet_b3(
    backbone: EfficientNet,
    ckpt: &PthCheckpoint,
) -> Result<(EfficientNet, ImportSummary), CheckpointError> {
    let (mapped, dropped) = timm::timm_b3_to_mmcls(&ckpt.tensors);
    let (backbone, report) = load_strict(backbone, &mapped, &[]).map_err(|mut e| {
        // name unused keys by their timm names (the rewrite is not invertible in general)
        let back: BTreeMap<String, &String> = ckpt
            .tensors
            .keys()
            .map(|k| (timm::timm_b3_key(k), k))
            .collect();
        for u in &mut e.unused {
            if let Some(orig) = back.get(u.as_str())
                && *orig != u
            {
                *u = format!("{orig} (as {u})");
            }
        }
        mismatch(ckpt, e)
    })?;
    let params = count_params(&backbone);
    Ok((
        backbone,
        ImportSummary {
            kind: CheckpointKind::TimmEffnetB3,
            container: ckpt.container.clone(),
            checkpoint_keys: ckpt.tensors.len(),
            report,
            dropped,
            per_prefix: prefix_counts(&ckpt.tensors),
            params,
        },
    ))
}

/// Whether `key` is one the strict import may leave unused.
pub fn is_ignored_key(key: &str) -> bool {
    IGNORED_SUFFIXES.iter().any(|s| key.ends_with(s))
}

/// Saves `module` as a burnpack file at exactly `path` (no extension added), replacing an
/// existing file atomically (temporary sibling + rename, burn-pack's writer).
///
/// # Errors
/// [`CheckpointError::Burnpack`] when the write fails.
pub fn save_bpk<M: Module>(module: &M, path: &Path) -> Result<(), CheckpointError> {
    let mut store = BurnpackStore::from_file(path)
        .auto_extension(false)
        .overwrite(true)
        .metadata("producer", "forecastocc import");
    module
        .save_into(&mut store)
        .map_err(|e| CheckpointError::Burnpack {
            message: e.to_string(),
            path: path.to_path_buf(),
        })
}

/// Loads a burnpack file written by [`save_bpk`] into `module` (same configuration), strictly:
/// every tensor of the module must be in the file and every tensor of the file used.
///
/// # Errors
/// [`CheckpointError::Burnpack`] for an unreadable file or any missing / unused / failed tensor.
pub fn load_bpk<M: Module>(mut module: M, path: &Path) -> Result<M, CheckpointError> {
    let mut store = BurnpackStore::from_file(path).auto_extension(false);
    let burnpack = |message: String| CheckpointError::Burnpack {
        message,
        path: path.to_path_buf(),
    };
    let result = module
        .load_from(&mut store)
        .map_err(|e| burnpack(e.to_string()))?;
    if !result.errors.is_empty() || !result.missing.is_empty() || !result.unused.is_empty() {
        return Err(burnpack(format!("does not fit the model:\n{result}")));
    }
    Ok(module)
}

/// `forecastocc import`: reads `from`, imports it as `kind` into the model of `model_config`
/// (the official detector, or only its `img_backbone` for the timm kind) and writes `out`
/// (burnpack; the whole [`ForecastOcc`], or the [`EfficientNet`] backbone alone for timm).
///
/// The import runs on the host (flex backend); the record is device independent.
///
/// # Errors
/// Any [`CheckpointError`]; nothing is written unless the import is complete.
pub fn import_to_bpk(
    from: &Path,
    out: &Path,
    kind: CheckpointKind,
    model_config: &crate::ForecastOccConfig,
) -> Result<ImportSummary, CheckpointError> {
    let device = &burn::prelude::Device::flex();
    let ckpt = read_pth(from)?;
    match kind {
        CheckpointKind::TimmEffnetB3 => {
            let backbone = model_config.img_backbone.init(device);
            let (backbone, summary) = import_timm_effnet_b3(backbone, &ckpt)?;
            save_bpk(&backbone, out)?;
            Ok(summary)
        }
        _ => {
            let model: ForecastOcc = model_config.init(device);
            let (model, summary) = import_official(model, &ckpt, kind)?;
            save_bpk(&model, out)?;
            Ok(summary)
        }
    }
}
