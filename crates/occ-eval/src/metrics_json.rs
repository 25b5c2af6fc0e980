//! `metrics.json`, the JSON form of an [`EvalResult`] (layout in the module docs of
//! [`crate::evaluate`]) with its metric card ([`crate::card`]). Kept apart from the evaluation
//! so that the card, which describes a result, and the evaluation, which makes one, do not
//! depend on each other.

use std::path::Path;

use occ_data::OccDataError;
use serde::Serialize;
use serde_json::{Map, Value, json};

use crate::card::card_json;
use crate::evaluate::{EvalResult, json_number};
use crate::predictions::HORIZON_LABELS;

impl EvalResult {
    /// The `metrics.json` document (see the module doc).
    pub fn to_json(&self) -> Value {
        let mut root = Map::new();
        let headline = self.official.as_ref().or(self.ssc.as_ref());
        if let Some(m) = headline {
            root.extend(m.flat_json());
        }
        if let Some(m) = &self.occ3d {
            root.insert("occ3d".into(), Value::Object(m.flat_json()));
        }
        let conventions: Map<String, Value> = self
            .metrics()
            .iter()
            .map(|m| {
                let section = if Some(m.metric) == headline.map(|h| h.metric) {
                    "top-level".to_string()
                } else {
                    m.metric.name().to_string()
                };
                (
                    section,
                    json!({ "name": m.metric.name(), "description": m.metric.description() }),
                )
            })
            .collect();
        root.insert(
            "meta".into(),
            json!({
                "dataset": self.dataset,
                "split": self.split,
                "samples": self.num_samples,
                "horizons": HORIZON_LABELS,
                "conventions": conventions,
            }),
        );
        let confusion: Map<String, Value> = self
            .metrics()
            .iter()
            .map(|m| {
                let per_h: Map<String, Value> = HORIZON_LABELS
                    .iter()
                    .zip(&m.horizons)
                    .map(|(label, h)| {
                        let n = h.confusion.num_classes;
                        let rows: Vec<&[u64]> = h.confusion.counts.chunks(n).collect();
                        (label.to_string(), json!(rows))
                    })
                    .collect();
                (m.metric.name().to_string(), Value::Object(per_h))
            })
            .collect();
        root.insert("confusion".into(), Value::Object(confusion));
        // each window's own headline scores, for tests of differences between methods
        if let Some(metric) = headline.map(|h| h.metric) {
            let windows: Vec<Value> = self
                .windows
                .iter()
                .filter_map(|w| {
                    let c = w.get(metric)?;
                    let scores = c.each_ref().map(|c| metric.scores(c));
                    Some(json!({
                        "key": w.key,
                        "miou": scores.each_ref().map(|s| json_number(s.miou)),
                        "iou": scores.each_ref().map(|s| json_number(s.iou)),
                    }))
                })
                .collect();
            if !windows.is_empty() {
                root.insert("windows".into(), Value::Array(windows));
            }
        }
        root.insert("card".into(), card_json(self));
        Value::Object(root)
    }

    /// Writes [`Self::to_json`] (pretty) to `path` atomically.
    ///
    /// # Errors
    /// I/O, naming the file.
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), OccDataError> {
        let path = path.as_ref();
        let mut text = serde_json::to_string_pretty(&self.to_json())
            .map_err(|e| OccDataError::io(path, std::io::Error::other(e)))?;
        text.push('\n');
        occ_data::atomic::write_atomic(path, text.as_bytes())
    }
}

impl Serialize for EvalResult {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.to_json().serialize(serializer)
    }
}
