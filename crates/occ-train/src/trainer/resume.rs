//! The resume checks of a run folder (the loop of official-spec.md §10): which settings may
//! differ from the stored run ([`RESUMABLE_FIELDS`]), which keep their stored values
//! ([`START_ONLY_FIELDS`]), the field-by-field comparison ([`resume_mismatches`]) and the
//! stored config of a run folder.

use std::path::{Path, PathBuf};

use crate::checkpoint::{CONFIG_FILE, read_side_file};
use crate::trainer::config::TrainConfig;
use crate::{OccTrainError, Result};

/// Settings that may differ from the stored run on resume (budget and bookkeeping); the given
/// values are used and recorded.
pub const RESUMABLE_FIELDS: [&str; 10] = [
    "device",
    "epochs",
    "max_steps",
    "time_budget_s",
    "checkpoint_every",
    "keep_checkpoints",
    "workers",
    "prefetch",
    "resume",
    "overwrite",
];

/// Settings used only by a fresh start (the model and EMA count come from the checkpoint on
/// resume): on resume from a checkpoint the stored values are kept (a different given value is
/// ignored with a warning), so `config.json` says what the run did.
pub const START_ONLY_FIELDS: [&str; 4] = [
    "init_from",
    "init_from_ema",
    "init_image_encoder",
    "ema_init_updates",
];

/// Settings that together define the model; compared through the resolved model config.
const MODEL_FIELDS: [&str; 5] = [
    "preset",
    "model_toml",
    "forecaster",
    "naive_proj_dims",
    "train_image_encoder",
];

/// A JSON value for a mismatch message (long ones shortened).
fn show_value(key: &str, v: &serde_json::Value) -> String {
    if key == "model_toml"
        && let Some(t) = v.as_str()
    {
        return format!("<model TOML, {} lines>", t.lines().count());
    }
    let text = v.to_string();
    if text.chars().count() > 80 {
        format!("{}...", text.chars().take(77).collect::<String>())
    } else {
        text
    }
}

/// `key: stored X, given Y` for every leaf that differs (objects recursively, `a.b` keys).
fn json_differences(
    prefix: &str,
    stored: &serde_json::Value,
    given: &serde_json::Value,
    out: &mut Vec<String>,
) {
    use serde_json::Value;
    match (stored, given) {
        (Value::Object(a), Value::Object(b)) => {
            let keys: std::collections::BTreeSet<&String> = a.keys().chain(b.keys()).collect();
            for k in keys {
                let null = Value::Null;
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                json_differences(
                    &key,
                    a.get(k).unwrap_or(&null),
                    b.get(k).unwrap_or(&null),
                    out,
                );
            }
        }
        _ if stored != given => out.push(format!(
            "{prefix}: stored {}, given {}",
            show_value(prefix, stored),
            show_value(prefix, given)
        )),
        _ => {}
    }
}

/// The disagreements of `given` with the `stored` config of a run being resumed (see
/// [`TrainConfig::resume`]), one `field: stored X, given Y` entry each. `checkpoint_seed` is the
/// seed in the checkpoint being restored.
///
/// # Errors
/// JSON serialization errors (naming `stored_path`).
pub fn resume_mismatches(
    stored: &TrainConfig,
    given: &TrainConfig,
    checkpoint_seed: Option<u64>,
    stored_path: &Path,
) -> Result<Vec<String>> {
    let json = |c: &TrainConfig| {
        serde_json::to_value(c).map_err(|e| OccTrainError::Json {
            path: stored_path.to_path_buf(),
            source: e,
        })
    };
    let (a, b) = (json(stored)?, json(given)?);
    let mut out = Vec::new();
    let null = serde_json::Value::Null;
    for key in a.as_object().into_iter().flat_map(|o| o.keys()) {
        let skip = RESUMABLE_FIELDS.contains(&key.as_str())
            || START_ONLY_FIELDS.contains(&key.as_str())
            || MODEL_FIELDS.contains(&key.as_str())
            || (key == "data_root" && (stored.data_root.is_none() || given.data_root.is_none()));
        if !skip {
            json_differences(key, &a[key], b.get(key).unwrap_or(&null), &mut out);
        }
    }
    // the model: equal when both resolve to the same model config (e.g. a preset name next to
    // an identical model file is fine); otherwise name the settings that differ
    let resolved = |c: &TrainConfig| {
        c.model_config()
            .ok()
            .and_then(|m| serde_json::to_value(m).ok())
    };
    // (under one stage: a different stage is reported as such, not as a different model)
    let given_in_stored_stage = TrainConfig {
        stage: stored.stage,
        ..given.clone()
    };
    let (ma, mb) = (resolved(stored), resolved(&given_in_stored_stage));
    if ma.is_none() || ma != mb {
        let before = out.len();
        for key in MODEL_FIELDS {
            json_differences(key, &a[key], &b[key], &mut out);
        }
        if out.len() == before {
            out.push(match ma {
                None => "model: the stored settings no longer resolve to a model".to_string(),
                Some(_) => "model: the stored settings resolve to a different model now".into(),
            });
        }
    }
    if let Some(seed) = checkpoint_seed
        && seed != given.seed
        && !out.iter().any(|m| m.starts_with("seed:"))
    {
        out.push(format!(
            "seed: stored {seed} (in the checkpoint), given {}",
            given.seed
        ));
    }
    Ok(out)
}

/// The stored config of a run folder: `config.json`, else the side file of `checkpoint`.
pub(crate) fn stored_config(
    run_dir: &Path,
    checkpoint: Option<&Path>,
) -> Result<Option<(PathBuf, TrainConfig)>> {
    let path = run_dir.join(CONFIG_FILE);
    if path.exists() {
        let text = std::fs::read(&path).map_err(|e| OccTrainError::io(&path, e))?;
        let cfg = serde_json::from_slice(&text).map_err(|e| OccTrainError::Json {
            path: path.clone(),
            source: e,
        })?;
        return Ok(Some((path, cfg)));
    }
    let Some(ckpt) = checkpoint else {
        return Ok(None);
    };
    let side = read_side_file(ckpt)?;
    let path = crate::checkpoint::side_path(ckpt);
    let cfg = serde_json::from_value(side.config).map_err(|e| OccTrainError::Json {
        path: path.clone(),
        source: e,
    })?;
    Ok(Some((path, cfg)))
}
