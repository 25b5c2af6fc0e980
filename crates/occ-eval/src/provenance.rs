//! What `forecastocc predict` recorded about a prediction folder (`PRED/predict.json`): the
//! method, the model and weights (with their sha256), the lifting mode and the speed. The
//! evaluation carries it ([`crate::evaluate::EvalResult::provenance`]) and the metric card
//! ([`crate::card`]) shows it.

use std::path::{Path, PathBuf};

use serde_json::Value;

/// What `predict` recorded about the predictions (`PRED/predict.json`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Provenance {
    /// The `predict.json` read, or `None` when the folder has none.
    pub record: Option<PathBuf>,
    /// The method (`forecastocc`, `copy-current`, ...).
    pub method: Option<String>,
    /// The architecture the weights were loaded into.
    pub architecture: Option<String>,
    /// The weights file.
    pub weights: Option<String>,
    /// Its format (`checkpoint`, `burnpack`, `pth`).
    pub weights_format: Option<String>,
    /// Its sha256 (hex).
    pub weights_sha256: Option<String>,
    /// Whether EMA weights were used.
    pub used_ema: Option<bool>,
    /// Horizon lifting: `all` or `official_compat`.
    pub lifting: Option<String>,
    /// End-to-end windows per second of the `predict` run.
    pub fps: Option<f64>,
}

impl Provenance {
    /// Reads `pred_dir/predict.json`. A folder without one gives an empty record; a file that
    /// is not JSON gives an empty record and a warning to show.
    pub fn read(pred_dir: &Path) -> (Self, Option<String>) {
        let path = pred_dir.join("predict.json");
        let Ok(text) = std::fs::read_to_string(&path) else {
            return (Self::default(), None);
        };
        let Ok(v) = serde_json::from_str::<Value>(&text) else {
            let warning = format!(
                "{} is not JSON; the metric card shows no model, FPS or lifting",
                path.display()
            );
            return (Self::default(), Some(warning));
        };
        let s = |key: &str| v[key].as_str().map(str::to_string);
        let prov = Self {
            record: Some(path),
            method: s("method"),
            architecture: s("architecture"),
            weights: s("checkpoint"),
            weights_format: s("weights_format"),
            weights_sha256: s("weights_sha256"),
            used_ema: v["used_ema"].as_bool(),
            lifting: s("lifting"),
            fps: v["end_to_end_fps"]
                .as_f64()
                .filter(|f| f.is_finite() && *f > 0.0),
        };
        (prov, None)
    }

    /// True for the official horizon-lifting behaviour (official-spec.md §1.7).
    pub fn official_compat(&self) -> bool {
        self.lifting.as_deref() == Some("official_compat")
    }
}
