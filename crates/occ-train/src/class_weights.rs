//! Class weights of the occupancy cross-entropy.
//!
//! The official ForecastOcc recipe uses none (official-spec.md §4: plain softmax CE over every
//! voxel), the default here. BEVDet's occupancy head, which the official code builds on, has a
//! `class_balance` switch: weights `1 / ln(count_c + 0.001)` from the training set's voxel
//! counts, and the CE normalised by the summed weights of the voxels (mmdet `avg_factor`).
//! [`ClassWeighting::InverseLog`] is that rule; [`ClassWeighting::InverseSqrt`] is the
//! stronger `count_c^-1/2` for small, short runs where 80 % free voxels would otherwise teach
//! the model little but "free" (the demo's case). Counts come from the current-frame labels of
//! every training sample on the model grid ([`class_histogram`]).

use rayon::prelude::*;

use crate::Result;
use crate::data::SampleSource;

/// How the occupancy CE weights the classes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassWeighting {
    /// Every voxel counts the same (official ForecastOcc).
    #[default]
    None,
    /// BEVDet's `class_balance`: `w_c = 1 / ln(count_c + 0.001)`.
    InverseLog,
    /// `w_c = count_c^-1/2`, scaled so that the mean weight over the training voxels is 1.
    InverseSqrt,
}

impl ClassWeighting {
    /// Lower-case name.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::InverseLog => "inverse_log",
            Self::InverseSqrt => "inverse_sqrt",
        }
    }
}

/// Voxel counts per class (`num_classes` entries) over the current-frame labels of every
/// sample of `source`; label values `>= num_classes` (the SemanticKITTI ignore, 255) are not
/// counted.
///
/// # Errors
/// The first sample whose labels cannot be read.
pub fn class_histogram(source: &dyn SampleSource, num_classes: usize) -> Result<Vec<u64>> {
    (0..source.len())
        .into_par_iter()
        .map(|i| {
            let mut counts = vec![0u64; num_classes];
            for &c in &source.current_labels(i)? {
                if let Some(n) = counts.get_mut(usize::from(c)) {
                    *n += 1;
                }
            }
            Ok(counts)
        })
        .try_reduce(
            || vec![0u64; num_classes],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                Ok(a)
            },
        )
}

/// The weights of `kind` for voxel counts `counts`; `None` for [`ClassWeighting::None`].
/// Classes that never occur get weight 0 (they have no voxel to weight).
pub fn class_weights(kind: ClassWeighting, counts: &[u64]) -> Option<Vec<f32>> {
    let raw: Vec<f64> = match kind {
        ClassWeighting::None => return None,
        ClassWeighting::InverseLog => counts
            .iter()
            .map(|&n| {
                // ln(n + 0.001) > 0 needs n >= 1; a class seen once would get ~1000
                if n >= 2 {
                    1.0 / (n as f64 + 0.001).ln()
                } else {
                    0.0
                }
            })
            .collect(),
        ClassWeighting::InverseSqrt => counts
            .iter()
            .map(|&n| if n > 0 { (n as f64).powf(-0.5) } else { 0.0 })
            .collect(),
    };
    let voxels: f64 = counts.iter().map(|&n| n as f64).sum();
    let weighted: f64 = counts.iter().zip(&raw).map(|(&n, w)| n as f64 * w).sum();
    let scale = if weighted > 0.0 {
        voxels / weighted
    } else {
        1.0
    };
    Some(raw.iter().map(|w| (w * scale) as f32).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_by_hand() {
        assert_eq!(class_weights(ClassWeighting::None, &[1, 2]), None);
        // inverse sqrt of 100 and 10000: 0.1 and 0.01, scaled to a voxel mean of 1
        let w = class_weights(ClassWeighting::InverseSqrt, &[100, 10_000, 0]).expect("weights");
        let scale = 10_100.0 / (100.0 * 0.1 + 10_000.0 * 0.01);
        assert!((f64::from(w[0]) - 0.1 * scale).abs() < 1e-6, "{w:?}");
        assert!((f64::from(w[1]) - 0.01 * scale).abs() < 1e-6, "{w:?}");
        assert_eq!(w[2], 0.0);
        let mean = (100.0 * f64::from(w[0]) + 10_000.0 * f64::from(w[1])) / 10_100.0;
        assert!((mean - 1.0).abs() < 1e-6, "{mean}");
        // BEVDet: 1 / ln(n + 0.001), same scaling; a single voxel gets no weight
        let w = class_weights(ClassWeighting::InverseLog, &[1000, 1_000_000, 1]).expect("w");
        let ratio = f64::from(w[0]) / f64::from(w[1]);
        assert!(
            (ratio - 1_000_000f64.ln() / 1000f64.ln()).abs() < 1e-4,
            "{ratio}"
        );
        assert_eq!(w[2], 0.0);
    }

    #[test]
    fn histogram_counts_the_current_labels_and_skips_ignored() {
        use crate::data::{InMemorySource, Sample};
        let sample = |labels: Vec<u8>| Sample {
            images: Vec::new(),
            future_images: None,
            geometry: occ_model::SampleGeometry {
                cams: vec![],
                curr2adj: vec![],
                bda: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            },
            labels: vec![labels, vec![1; 4]],
            depth: Vec::new(),
            semantics: Vec::new(),
        };
        let source = InMemorySource {
            samples: vec![sample(vec![0, 1, 1, 255]), sample(vec![2, 2, 2, 1])],
        };
        assert_eq!(class_histogram(&source, 3).expect("counts"), vec![1, 3, 3]);
    }
}
