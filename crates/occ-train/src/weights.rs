//! One loader for model weights, for every command that runs a model (`predict`, `stream`,
//! `bench`, `train --init-from`). The file is recognised by its **content**, not its extension:
//!
//! - our training checkpoint (`step-*.ckpt` + its `.json`, magic `OCCCKPT1`), or a run folder
//!   (its newest complete checkpoint): the model config comes from the checkpoint's side file;
//! - a burnpack file (magic `BURN`, [`occ_model::import::pth::save_bpk`], what `forecastocc
//!   import` writes): the architecture must be named (`--preset` / `--config`);
//! - a PyTorch `torch.save` file (zip archive, or a legacy pickle): imported in memory with the
//!   strict key check of `forecastocc import` (official-spec.md §12: mmcv container, EMA hook
//!   file or bare state dict); the architecture must be named as for burnpack.
//!
//! Weights that do not fit the architecture fail with the first mismatched tensors and their
//! shapes ([`MAX_LISTED`] per list, then a count).

use std::io::Read as _;
use std::path::{Path, PathBuf};

use burn::prelude::*;
use occ_model::backbone::efficientnet::EfficientNet;
use occ_model::import::ImportError;
use occ_model::import::pth::{CheckpointError, load_bpk, read_pth};
use occ_model::{ForecastOcc, ForecastOccConfig};

use crate::trainer::config::{DataConfig, TrainConfig};
use crate::trainer::trained::load_trained;
use crate::{OccTrainError, Result};

/// Entries of each mismatch list named in an error before the rest is counted.
pub const MAX_LISTED: usize = 8;

/// What a weights file is, judged by its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WeightsFormat {
    /// Our training checkpoint (or a run folder holding them).
    Checkpoint,
    /// A burnpack record (`forecastocc import` output).
    Burnpack,
    /// A PyTorch `torch.save` file.
    Pth,
}

impl WeightsFormat {
    /// Short name for messages and `predict.json`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Checkpoint => "training checkpoint",
            Self::Burnpack => "burnpack",
            Self::Pth => "PyTorch checkpoint",
        }
    }
}

/// The architecture that a burnpack or PyTorch file is loaded into: a preset name or a TOML
/// model file.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Architecture {
    /// A preset ([`occ_model::PRESET_NAMES`]).
    Preset(String),
    /// A TOML model file.
    ModelFile(PathBuf),
}

impl Architecture {
    /// The model config.
    ///
    /// # Errors
    /// [`OccTrainError::Config`] for an unknown preset or a model file that does not parse
    /// (naming the file and line).
    pub fn resolve(&self) -> Result<ForecastOccConfig> {
        match self {
            Self::Preset(name) => ForecastOccConfig::preset(name).ok_or_else(|| {
                OccTrainError::Config(format!(
                    "unknown preset {name:?} (known: {})",
                    occ_model::PRESET_NAMES.join(", ")
                ))
            }),
            Self::ModelFile(path) => ForecastOccConfig::from_toml_file(path)
                .map_err(|e| OccTrainError::Config(e.to_string())),
        }
    }
}

impl std::fmt::Display for Architecture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Preset(name) => write!(f, "preset {name}"),
            Self::ModelFile(path) => write!(f, "model file {}", path.display()),
        }
    }
}

const BURNPACK_MAGIC: u32 = 0x4255_524E;
const CKPT_MAGIC: &[u8; 8] = b"OCCCKPT1";

fn weights_error(path: &Path, reason: impl Into<String>) -> OccTrainError {
    OccTrainError::Weights {
        reason: reason.into(),
        path: path.to_path_buf(),
    }
}

/// The format of the weights at `path` (a folder is a run folder of training checkpoints).
///
/// # Errors
/// [`OccTrainError::Io`] for an unreadable path, [`OccTrainError::Weights`] for content that
/// is none of the formats (naming its first bytes).
pub fn sniff(path: &Path) -> Result<WeightsFormat> {
    if path.is_dir() {
        return Ok(WeightsFormat::Checkpoint);
    }
    let mut head = [0u8; 8];
    let mut file = std::fs::File::open(path).map_err(|e| OccTrainError::io(path, e))?;
    let mut n = 0;
    while n < head.len() {
        match file.read(&mut head[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(OccTrainError::io(path, e)),
        }
    }
    let head = &head[..n];
    let magic = |bytes: &[u8]| bytes.get(..4).map(|b| [b[0], b[1], b[2], b[3]]);
    Ok(match head {
        h if h == CKPT_MAGIC => WeightsFormat::Checkpoint,
        h if magic(h).is_some_and(|m| {
            u32::from_le_bytes(m) == BURNPACK_MAGIC || u32::from_be_bytes(m) == BURNPACK_MAGIC
        }) =>
        {
            WeightsFormat::Burnpack
        }
        // torch.save's zip archive, or the legacy format's pickle (protocol 2..=5)
        [b'P', b'K', 3, 4, ..] | [0x80, 2..=5, ..] => WeightsFormat::Pth,
        _ => {
            let shown: Vec<String> = head.iter().map(|b| format!("{b:02x}")).collect();
            return Err(weights_error(
                path,
                format!(
                    "not a weights file: it starts with [{}]; expected a training checkpoint \
                     (OCCCKPT1), a burnpack file (BURN, from `forecastocc import`) or a PyTorch \
                     file (a zip archive or a pickle)",
                    shown.join(" ")
                ),
            ));
        }
    })
}

/// Weights loaded into a model.
pub struct LoadedWeights {
    /// The model, on the requested device.
    pub model: ForecastOcc,
    /// Its architecture.
    pub model_config: ForecastOccConfig,
    /// Dataset settings: a training checkpoint's own, else the defaults (all cameras of the
    /// model in the official order).
    pub data: DataConfig,
    /// The format read.
    pub format: WeightsFormat,
    /// The file read (the newest complete checkpoint when a run folder was given).
    pub path: PathBuf,
    /// Whether EMA weights were loaded (a training checkpoint's EMA, or a PyTorch EMA hook
    /// file).
    pub used_ema: bool,
    /// A training checkpoint's training config.
    pub train_config: Option<TrainConfig>,
}

/// Loads the weights at `path` (any [`WeightsFormat`], see the module docs) onto `device`.
/// `architecture` is required for burnpack and PyTorch files; for a training checkpoint it
/// may be given only if it equals the checkpoint's own config. `use_ema` picks a training
/// checkpoint's EMA weights when it has them.
///
/// # Errors
/// Unreadable files, unknown content, a missing or conflicting architecture, weights that do
/// not fit it (the first mismatched tensors and their shapes), a backbone-only file.
pub fn load_weights(
    path: &Path,
    architecture: Option<&ForecastOccConfig>,
    use_ema: bool,
    device: &Device,
) -> Result<LoadedWeights> {
    let format = sniff(path)?;
    if format == WeightsFormat::Checkpoint {
        let t = load_trained(path, use_ema, device)?;
        let model_config = t.config.model_config()?;
        // whether the image encoder trains is a training setting, not the architecture
        let same = |a: &ForecastOccConfig| {
            let mut a = a.clone();
            a.freeze_image_encoder = model_config.freeze_image_encoder;
            format!("{a:?}") == format!("{model_config:?}")
        };
        if let Some(arch) = architecture
            && !same(arch)
        {
            return Err(weights_error(
                &t.checkpoint,
                "a training checkpoint carries its own model config (from its .json), and the \
                 --preset / --config given is a different one; leave them out for a checkpoint",
            ));
        }
        return Ok(LoadedWeights {
            model: t.model,
            model_config,
            data: t.config.data.clone(),
            format,
            path: t.checkpoint,
            used_ema: t.used_ema,
            train_config: Some(t.config),
        });
    }
    let Some(model_config) = architecture.cloned() else {
        return Err(weights_error(
            path,
            format!(
                "a {} holds weights without their architecture: name it with --preset \
                 (e.g. official_nuscenes) or --config MODEL.toml (Python: preset= / config=)",
                format.name()
            ),
        ));
    };
    let model: ForecastOcc = model_config.init(device);
    let (model, used_ema) = match format {
        WeightsFormat::Burnpack => match load_bpk(model, path) {
            Ok(m) => (m, false),
            Err(e) => return Err(burnpack_error(path, &model_config, device, e)),
        },
        WeightsFormat::Pth => {
            let ckpt = read_pth(path).map_err(|e| weights_error(path, e.to_string()))?;
            let used_ema = ckpt.container.is_ema();
            match occ_model::import::load_official(model, &ckpt.tensors) {
                Ok((m, _)) => (m, used_ema),
                Err(e) => {
                    return Err(weights_error(
                        path,
                        format!(
                            "the PyTorch checkpoint ({}, {} tensors) does not fit the \
                             architecture: {}",
                            ckpt.container,
                            ckpt.tensors.len(),
                            short_import_error(&e)
                        ),
                    ));
                }
            }
        }
        WeightsFormat::Checkpoint => unreachable!("handled above"),
    };
    Ok(LoadedWeights {
        model,
        model_config,
        data: DataConfig::default(),
        format,
        path: path.to_path_buf(),
        used_ema,
        train_config: None,
    })
}

/// Image-backbone weights into `backbone` (its device and configuration): timm's
/// `tf_efficientnet_b3` ImageNet `.pth` (official-spec.md §2.1, mapped onto the mmcls names
/// with the strict check of `import --kind timm-effnet-b3`), or the backbone-only burnpack
/// that import writes.
///
/// # Errors
/// Unknown content, a training checkpoint (use `init_from`), weights that do not fit.
pub fn load_image_backbone(path: &Path, backbone: EfficientNet) -> Result<EfficientNet> {
    match sniff(path)? {
        WeightsFormat::Burnpack => load_bpk(backbone, path).map_err(|e| {
            weights_error(
                path,
                format!(
                    "the burnpack does not fit the model's image backbone (a whole-model file \
                     goes to --init-from): {}",
                    clip(&e.to_string())
                ),
            )
        }),
        WeightsFormat::Pth => {
            let ckpt = read_pth(path).map_err(|e| weights_error(path, e.to_string()))?;
            occ_model::import::pth::import_timm_effnet_b3(backbone, &ckpt)
                .map(|(b, _)| b)
                .map_err(|e| match e {
                    CheckpointError::Mismatch { source, .. } => weights_error(
                        path,
                        format!(
                            "the image-backbone weights do not fit the model's EfficientNet: {}",
                            short_import_error(&source)
                        ),
                    ),
                    other => weights_error(path, other.to_string()),
                })
        }
        WeightsFormat::Checkpoint => Err(weights_error(
            path,
            "a training checkpoint holds a whole model: start from it with --init-from",
        )),
    }
}

/// [`load_weights`] onto the CPU (burn flex) device, for inference.
///
/// # Errors
/// As [`load_weights`].
pub fn load_weights_cpu(
    path: &Path,
    architecture: Option<&ForecastOccConfig>,
    use_ema: bool,
) -> Result<LoadedWeights> {
    load_weights(path, architecture, use_ema, &Device::flex())
}

/// A burnpack that does not load into the whole model: say so briefly, and say when it is an
/// image-backbone file (`import --kind timm-effnet-b3`).
fn burnpack_error(
    path: &Path,
    cfg: &ForecastOccConfig,
    device: &Device,
    e: CheckpointError,
) -> OccTrainError {
    let backbone: EfficientNet = cfg.img_backbone.init(device);
    if load_bpk(backbone, path).is_ok() {
        return weights_error(
            path,
            "this burnpack holds an image backbone alone (written by `forecastocc import --kind \
             timm-effnet-b3`), not a whole model; start stage-1 training from it instead",
        );
    }
    let text = e.to_string();
    let lines: Vec<String> = text.lines().map(clip).collect();
    let mut shown: Vec<String> = lines.iter().take(3 * MAX_LISTED).cloned().collect();
    if lines.len() > shown.len() {
        shown.push(format!("... and {} more lines", lines.len() - shown.len()));
    }
    weights_error(
        path,
        format!(
            "the burnpack does not fit the architecture: {}",
            shown.join("\n")
        ),
    )
}

/// At most 400 characters of `text` (burn-store's messages can list every tensor on one line).
fn clip(text: &str) -> String {
    const MAX: usize = 400;
    match text.char_indices().nth(MAX) {
        Some((cut, _)) => format!(
            "{} ... ({} more characters)",
            &text[..cut],
            text.len() - cut
        ),
        None => text.to_string(),
    }
}

/// [`ImportError`] with at most [`MAX_LISTED`] entries per list, mis-shaped tensors first.
pub fn short_import_error(e: &ImportError) -> String {
    let mut out = format!(
        "{} mis-shaped, {} missing, {} unused, {} malformed",
        e.shape_mismatch.len(),
        e.missing.len(),
        e.unused.len(),
        e.malformed.len()
    );
    for (title, list) in [
        ("mis-shaped", &e.shape_mismatch),
        ("missing", &e.missing),
        ("unused", &e.unused),
        ("malformed", &e.malformed),
    ] {
        for item in list.iter().take(MAX_LISTED) {
            out.push_str(&format!("\n  {title}: {item}"));
        }
        if list.len() > MAX_LISTED {
            out.push_str(&format!(
                "\n  ... and {} more {title}",
                list.len() - MAX_LISTED
            ));
        }
    }
    out
}

/// The sha256 of a file (hex), read in 1 MiB blocks: how `predict` names the weights it used.
///
/// # Errors
/// An I/O error naming the file.
pub fn sha256_file(path: &Path) -> Result<String> {
    use occ_data::OccDataError;
    use sha2::Digest as _;
    let mut file = std::fs::File::open(path).map_err(|e| OccDataError::io(path, e))?;
    let mut hasher = sha2::Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = file.read(&mut buf).map_err(|e| OccDataError::io(path, e))?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(format!("{:x}", hasher.finalize()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, bytes).expect("write");
        p
    }

    #[test]
    fn sha256_of_a_file_is_the_standard_digest() {
        let dir = tempfile::tempdir().expect("tempdir");
        // FIPS 180-2 test vector, and a file longer than one read block
        let abc = write(dir.path(), "abc", b"abc");
        assert_eq!(
            sha256_file(&abc).expect("hash"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        let long = write(dir.path(), "long", &vec![b'a'; 1_000_000]);
        assert_eq!(
            sha256_file(&long).expect("hash"),
            "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0"
        );
        let err = sha256_file(&dir.path().join("missing")).expect_err("missing");
        assert!(err.to_string().contains("missing"), "{err}");
    }

    #[test]
    fn formats_are_told_apart_by_content_not_extension() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path();
        let cases: [(&str, &[u8], WeightsFormat); 5] = [
            ("a.pth", b"OCCCKPT1rest", WeightsFormat::Checkpoint),
            ("b.ckpt", b"NRUB\x01\x00", WeightsFormat::Burnpack),
            ("c.bpk", b"PK\x03\x04zip", WeightsFormat::Pth),
            ("d.bin", &[0x80, 2, b'}', b'q'], WeightsFormat::Pth),
            ("e.tar", b"BURN\x01\x00", WeightsFormat::Burnpack),
        ];
        for (name, bytes, want) in cases {
            assert_eq!(sniff(&write(d, name, bytes)).expect(name), want, "{name}");
        }
        assert_eq!(sniff(d).expect("dir"), WeightsFormat::Checkpoint);
    }

    #[test]
    fn unknown_empty_and_missing_files_are_named_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let text = write(dir.path(), "weights.txt", b"hello world");
        let e = sniff(&text).expect_err("text").to_string();
        assert!(
            e.contains("not a weights file") && e.contains("68 65 6c 6c"),
            "{e}"
        );
        assert!(e.contains("weights.txt"), "{e}");
        let empty = write(dir.path(), "empty.pth", b"");
        let e = sniff(&empty).expect_err("empty").to_string();
        assert!(
            e.contains("starts with []") && e.contains("empty.pth"),
            "{e}"
        );
        let e = sniff(&dir.path().join("nope.pth"))
            .expect_err("missing")
            .to_string();
        assert!(e.contains("nope.pth"), "{e}");
    }

    #[test]
    fn architecture_less_files_need_a_preset() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = write(dir.path(), "w.bpk", b"NRUB\x01\x00\x00\x00");
        let e = load_weights(&p, None, true, &Device::flex())
            .err()
            .expect("no architecture")
            .to_string();
        assert!(e.contains("--preset") && e.contains("burnpack"), "{e}");
    }

    #[test]
    fn long_import_errors_are_shortened() {
        let e = ImportError {
            missing: (0..20).map(|i| format!("m{i}")).collect(),
            unused: vec!["u".into()],
            shape_mismatch: vec!["a.weight: expected [2, 3] vs found [3, 2]".into()],
            malformed: vec![],
        };
        let s = short_import_error(&e);
        assert!(
            s.starts_with("1 mis-shaped, 20 missing, 1 unused, 0 malformed"),
            "{s}"
        );
        assert!(s.contains("mis-shaped: a.weight: expected [2, 3]"), "{s}");
        assert!(
            s.contains("missing: m7") && !s.contains("missing: m8"),
            "{s}"
        );
        assert!(s.contains("... and 12 more missing"), "{s}");
    }
}
