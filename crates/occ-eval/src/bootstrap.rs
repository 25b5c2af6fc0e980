//! Is a difference between two methods real? A paired bootstrap over windows of the difference
//! in mIoU and geometric IoU per horizon, for two results scored on the same windows.
//!
//! The metric is a dataset-level one (official-spec.md §9: the confusion is summed over the
//! windows, then scored), so each resample draws the windows with replacement, sums both
//! methods' per-window confusions with the same draw and scores the sums: the pairing keeps the
//! windows' difficulty out of the spread. The interval is the percentile one (2.5th and 97.5th
//! of the resampled differences). The draw is seeded (ChaCha8), so a report repeats exactly.

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::evaluate::{EvalResult, Metric};
use crate::metrics::Confusion;
use crate::predictions::NUM_HORIZONS;

/// Resamples by default.
pub const DEFAULT_RESAMPLES: usize = 2000;

/// Seed of the resampling by default.
pub const DEFAULT_SEED: u64 = 0;

/// A difference `A - B` (percentage points) and its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DiffInterval {
    /// On all the windows.
    pub observed: f64,
    /// 2.5th percentile of the resampled differences.
    pub lo: f64,
    /// 97.5th percentile.
    pub hi: f64,
}

impl DiffInterval {
    /// Whether the whole interval lies above zero.
    pub fn above_zero(&self) -> bool {
        self.lo > 0.0
    }
}

/// The paired bootstrap of `A - B` per horizon.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PairedBootstrap {
    /// The convention compared.
    pub metric: Metric,
    /// Windows resampled.
    pub windows: usize,
    /// Resamples drawn.
    pub resamples: usize,
    /// The seed of the draw.
    pub seed: u64,
    /// mIoU difference at +1, +2, +3 s.
    pub miou: [DiffInterval; NUM_HORIZONS],
    /// Geometric IoU difference (NaN in the Occ3D convention, which has none).
    pub iou: [DiffInterval; NUM_HORIZONS],
}

/// Why two results cannot be compared.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BootstrapError {
    /// A result without per-window confusions, or without the convention.
    #[error("result {which} has no per-window {metric} confusions")]
    Missing {
        /// `A` or `B`.
        which: &'static str,
        /// The convention's name.
        metric: &'static str,
    },
    /// The two results were scored on different windows.
    #[error("the results cover different windows ({a} and {b} windows; first difference: {first})")]
    DifferentWindows {
        /// Windows of A.
        a: usize,
        /// Windows of B.
        b: usize,
        /// The first key that differs.
        first: String,
    },
}

/// The paired bootstrap of `a - b` in `metric` over their common windows.
///
/// # Errors
/// A result without per-window confusions of `metric`, or results on different windows (the
/// same keys in the same order are required: both come from one split).
pub fn paired_bootstrap(
    a: &EvalResult,
    b: &EvalResult,
    metric: Metric,
    resamples: usize,
    seed: u64,
) -> Result<PairedBootstrap, BootstrapError> {
    let (wa, wb) = (windows(a, metric, "A")?, windows(b, metric, "B")?);
    if wa.is_empty() {
        return Err(BootstrapError::Missing {
            which: "A",
            metric: metric.name(),
        });
    }
    if let Some(first) = a
        .windows
        .iter()
        .zip(&b.windows)
        .find(|(x, y)| x.key != y.key)
        .map(|(x, _)| x.key.clone())
        .or_else(|| {
            (a.windows.len() != b.windows.len()).then(|| {
                let longer = if a.windows.len() > b.windows.len() {
                    a
                } else {
                    b
                };
                longer.windows[a.windows.len().min(b.windows.len())]
                    .key
                    .clone()
            })
        })
    {
        return Err(BootstrapError::DifferentWindows {
            a: a.windows.len(),
            b: b.windows.len(),
            first,
        });
    }
    let n = wa.len();
    let all = vec![1u64; n];
    let observed = differences(&wa, &wb, &all, metric);
    // one seeded draw per resample, so the result does not depend on the thread schedule
    let draws: Vec<[[f64; NUM_HORIZONS]; 2]> = (0..resamples)
        .into_par_iter()
        .map(|r| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (r as u64).wrapping_mul(0x9E37_79B9));
            let mut weights = vec![0u64; n];
            for _ in 0..n {
                weights[rng.random_range(0..n)] += 1;
            }
            differences(&wa, &wb, &weights, metric)
        })
        .collect();
    let interval = |k: usize, h: usize| {
        let mut v: Vec<f64> = draws
            .iter()
            .map(|d| d[k][h])
            .filter(|x| x.is_finite())
            .collect();
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            if v.is_empty() {
                f64::NAN
            } else {
                v[((q * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)]
            }
        };
        DiffInterval {
            observed: observed[k][h],
            lo: at(0.025),
            hi: at(0.975),
        }
    };
    Ok(PairedBootstrap {
        metric,
        windows: n,
        resamples,
        seed,
        miou: std::array::from_fn(|h| interval(0, h)),
        iou: std::array::from_fn(|h| interval(1, h)),
    })
}

/// Each window's confusions of `metric`.
fn windows<'a>(
    r: &'a EvalResult,
    metric: Metric,
    which: &'static str,
) -> Result<Vec<&'a [Confusion; NUM_HORIZONS]>, BootstrapError> {
    r.windows
        .iter()
        .map(|w| {
            w.get(metric).ok_or(BootstrapError::Missing {
                which,
                metric: metric.name(),
            })
        })
        .collect()
}

/// `[mIoU, IoU]` of A minus B per horizon with each window counted `weights[i]` times.
fn differences(
    a: &[&[Confusion; NUM_HORIZONS]],
    b: &[&[Confusion; NUM_HORIZONS]],
    weights: &[u64],
    metric: Metric,
) -> [[f64; NUM_HORIZONS]; 2] {
    let sum = |w: &[&[Confusion; NUM_HORIZONS]], h: usize| {
        let mut total = Confusion::new(w[0][h].num_classes);
        for (c, &k) in w.iter().zip(weights) {
            if k > 0 {
                for (t, x) in total.counts.iter_mut().zip(&c[h].counts) {
                    *t += k * x;
                }
            }
        }
        metric.scores(&total)
    };
    let per_h: [(f64, f64); NUM_HORIZONS] = std::array::from_fn(|h| {
        let (sa, sb) = (sum(a, h), sum(b, h));
        (sa.miou - sb.miou, sa.iou - sb.iou)
    });
    [per_h.map(|d| d.0), per_h.map(|d| d.1)]
}

/// A Markdown table of comparisons: one row per `(label, bootstrap)`, columns the mIoU and IoU
/// difference per horizon as `observed [lo, hi]`.
pub fn bootstrap_markdown(rows: &[(&str, &PairedBootstrap)]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    if let Some((_, first)) = rows.first() {
        let _ = writeln!(
            s,
            "_Paired bootstrap over {} windows ({} resamples, seed {}): difference in \
             percentage points with its 95 % interval; an interval above zero means A is \
             better on these windows beyond resampling noise_\n",
            first.windows, first.resamples, first.seed
        );
    }
    s.push_str("| A - B | mIoU 1s | mIoU 2s | mIoU 3s | IoU 1s | IoU 2s | IoU 3s |\n");
    s.push_str("|:--|--:|--:|--:|--:|--:|--:|\n");
    let cell = |d: &DiffInterval| {
        if d.observed.is_finite() {
            format!("{:+.2} [{:+.2}, {:+.2}]", d.observed, d.lo, d.hi)
        } else {
            "–".to_owned()
        }
    };
    for (label, b) in rows {
        let _ = write!(s, "| {} |", label.replace('|', "\\|"));
        for d in b.miou.iter().chain(&b.iou) {
            let _ = write!(s, " {} |", cell(d));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{DatasetKind, MetricResult, WindowConfusions};
    use crate::metrics::occ3d_confusion;

    /// A result of `n` windows where window `i` has `hits(i)` of 10 car voxels right (the rest
    /// predicted free).
    fn result(n: usize, hits: impl Fn(usize) -> u64) -> EvalResult {
        let windows: Vec<WindowConfusions> = (0..n)
            .map(|i| {
                let c: [Confusion; 3] = std::array::from_fn(|_| {
                    let mut c = occ3d_confusion();
                    c.counts[4 * 18 + 4] = hits(i);
                    c.counts[4 * 18 + 17] = 10 - hits(i);
                    c.counts[17 * 18 + 17] = 100;
                    c
                });
                WindowConfusions {
                    key: format!("w{i}"),
                    confusions: vec![(Metric::Official, c)],
                }
            })
            .collect();
        let total: [Confusion; 3] = std::array::from_fn(|h| {
            let mut t = occ3d_confusion();
            for w in &windows {
                t.merge(&w.confusions[0].1[h]);
            }
            t
        });
        EvalResult {
            dataset: DatasetKind::Nuscenes,
            split: "val".into(),
            num_samples: n,
            official: Some(MetricResult::from_confusions(Metric::Official, total)),
            occ3d: None,
            ssc: None,
            extra: Default::default(),
            current_frame: false,
            provenance: Default::default(),
            windows,
        }
    }

    #[test]
    fn a_method_better_on_every_window_has_an_interval_above_zero() {
        let a = result(40, |i| 6 + (i % 3) as u64);
        let b = result(40, |i| 4 + (i % 3) as u64);
        let r = paired_bootstrap(&a, &b, Metric::Official, 500, 0).expect("bootstrap");
        let observed_a = a.official.as_ref().expect("official").miou()[0];
        let observed_b = b.official.as_ref().expect("official").miou()[0];
        for d in &r.miou {
            assert!((d.observed - (observed_a - observed_b)).abs() < 1e-9);
            assert!(d.above_zero(), "{d:?}");
            assert!(d.lo <= d.observed && d.observed <= d.hi, "{d:?}");
        }
        // the reverse comparison is the mirror image
        let rev = paired_bootstrap(&b, &a, Metric::Official, 500, 0).expect("bootstrap");
        assert!(rev.miou[0].hi < 0.0);
        assert!((rev.miou[0].observed + r.miou[0].observed).abs() < 1e-12);
    }

    #[test]
    fn a_method_that_wins_and_loses_by_window_has_an_interval_around_zero() {
        let a = result(60, |i| if i % 2 == 0 { 8 } else { 2 });
        let b = result(60, |i| if i % 2 == 0 { 2 } else { 8 });
        let r = paired_bootstrap(&a, &b, Metric::Official, 1000, 3).expect("bootstrap");
        for d in &r.miou {
            assert!(d.observed.abs() < 1e-9);
            assert!(d.lo < 0.0 && d.hi > 0.0, "{d:?}");
        }
        // the same seed repeats exactly
        assert_eq!(
            r,
            paired_bootstrap(&a, &b, Metric::Official, 1000, 3).expect("bootstrap")
        );
        let md = bootstrap_markdown(&[("A - B", &r)]);
        assert!(
            md.contains("| A - B |") && md.contains("1000 resamples"),
            "{md}"
        );
    }

    #[test]
    fn different_windows_or_missing_confusions_are_errors() {
        let a = result(5, |_| 5);
        let mut b = result(5, |_| 5);
        b.windows[2].key = "other".into();
        assert!(matches!(
            paired_bootstrap(&a, &b, Metric::Official, 10, 0),
            Err(BootstrapError::DifferentWindows { first, .. }) if first == "w2"
        ));
        let short = result(4, |_| 5);
        assert!(matches!(
            paired_bootstrap(&a, &short, Metric::Official, 10, 0),
            Err(BootstrapError::DifferentWindows { first, .. }) if first == "w4"
        ));
        assert!(matches!(
            paired_bootstrap(&a, &a, Metric::Occ3d, 10, 0),
            Err(BootstrapError::Missing { which: "A", .. })
        ));
    }
}
