//! Occupancy metrics in the three conventions of the field, each exactly as its official code
//! computes it. Confusions are accumulated over a whole dataset (dataset-level IoU), rows = GT,
//! columns = prediction.
//!
//! - **ForecastOcc** (official-spec.md §9, data-formats.md §2.6): full volume, no mask, 18
//!   classes; `IoU_c = diag / (row + col − diag + 1e-6)`; mIoU = plain mean over classes 0..=16
//!   (absent classes count as 0); geometric IoU/precision/recall of occupied (≠ 17) vs free.
//! - **Occ3D** (data-formats.md §2.5): only voxels with `mask_camera != 0`;
//!   `IoU_c = diag / (row + col − diag)` with 0/0 = NaN; mIoU = nanmean over classes 0..=16.
//! - **SemanticKITTI SSC** (data-formats.md §3.4): voxels with GT ≠ 255 and `invalid == 0`;
//!   `IoU_c = tp / (tp + fp + fn + 1e-15)`; mIoU = mean over classes 1..=19; completion
//!   precision/recall/IoU of occupied (1..=19) vs empty (0).

use occ_core::classes::{KITTI_IGNORE, KITTI_NUM_CLASSES, OCC3D_FREE, OCC3D_NUM_CLASSES};
use serde::Serialize;

/// A prediction or GT value outside the class range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MetricError {
    /// Prediction and GT do not have the same number of voxels.
    #[error("prediction has {pred} voxels, ground truth {gt}")]
    LengthMismatch {
        /// Prediction length.
        pred: usize,
        /// GT length.
        gt: usize,
    },
    /// A predicted class outside `0..num_classes`.
    #[error("predicted class {value} at voxel {index} is outside 0..{num_classes}")]
    PredictionOutOfRange {
        /// The value.
        value: u8,
        /// Linear voxel index.
        index: usize,
        /// Number of classes.
        num_classes: usize,
    },
}

/// A square confusion matrix, rows = GT class, columns = predicted class.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Confusion {
    /// Number of classes.
    pub num_classes: usize,
    /// Row-major counts, `counts[gt * n + pred]`.
    pub counts: Vec<u64>,
}

impl Confusion {
    /// An all-zero matrix.
    pub fn new(num_classes: usize) -> Self {
        Self {
            num_classes,
            counts: vec![0; num_classes * num_classes],
        }
    }

    /// Count for (GT `gt`, prediction `pred`).
    pub fn get(&self, gt: usize, pred: usize) -> u64 {
        self.counts[gt * self.num_classes + pred]
    }

    /// Adds another confusion of the same size.
    ///
    /// # Panics
    /// If the sizes differ (a programmer error).
    pub fn merge(&mut self, other: &Confusion) {
        assert_eq!(
            self.num_classes, other.num_classes,
            "Confusion::merge: sizes differ"
        );
        for (a, b) in self.counts.iter_mut().zip(&other.counts) {
            *a += b;
        }
    }

    /// Accumulates the voxels where `keep(index, gt)` holds and `gt < num_classes`.
    ///
    /// # Errors
    /// Length mismatch, or a kept voxel whose prediction is out of range.
    pub fn add_where(
        &mut self,
        gt: &[u8],
        pred: &[u8],
        keep: impl Fn(usize, u8) -> bool,
    ) -> Result<(), MetricError> {
        if gt.len() != pred.len() {
            return Err(MetricError::LengthMismatch {
                pred: pred.len(),
                gt: gt.len(),
            });
        }
        let n = self.num_classes;
        for (index, (&g, &p)) in gt.iter().zip(pred).enumerate() {
            if usize::from(g) >= n || !keep(index, g) {
                continue;
            }
            if usize::from(p) >= n {
                return Err(MetricError::PredictionOutOfRange {
                    value: p,
                    index,
                    num_classes: n,
                });
            }
            self.counts[usize::from(g) * n + usize::from(p)] += 1;
        }
        Ok(())
    }

    fn row_sum(&self, c: usize) -> u64 {
        (0..self.num_classes).map(|p| self.get(c, p)).sum()
    }

    fn col_sum(&self, c: usize) -> u64 {
        (0..self.num_classes).map(|g| self.get(g, c)).sum()
    }

    /// Sum over GT classes in `gts` and predicted classes in `preds`.
    fn block_sum(&self, gts: std::ops::Range<usize>, preds: std::ops::Range<usize>) -> u64 {
        gts.flat_map(|g| preds.clone().map(move |p| (g, p)))
            .map(|(g, p)| self.get(g, p))
            .sum()
    }
}

/// Scores in one convention, all in percent.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scores {
    /// Per-class IoU (NaN where the Occ3D convention leaves a class undefined).
    pub class_iou: Vec<f64>,
    /// Mean IoU over the convention's classes.
    pub miou: f64,
    /// Geometric (occupied vs free/empty) IoU; NaN for Occ3D, whose code computes none.
    pub iou: f64,
    /// Geometric precision.
    pub precision: f64,
    /// Geometric recall.
    pub recall: f64,
}

fn ratio(num: u64, den: u64) -> f64 {
    if den == 0 {
        0.0
    } else {
        100.0 * num as f64 / den as f64
    }
}

/// Accumulates one ForecastOcc-convention sample (full volume).
///
/// # Errors
/// Length mismatch or a prediction outside `0..18` (the official code raises ValueError).
pub fn add_forecastocc(c: &mut Confusion, gt: &[u8], pred: &[u8]) -> Result<(), MetricError> {
    c.add_where(gt, pred, |_, _| true)
}

/// ForecastOcc scores of an 18-class confusion.
pub fn forecastocc_scores(c: &Confusion) -> Scores {
    let free = usize::from(OCC3D_FREE);
    let class_iou: Vec<f64> = (0..c.num_classes)
        .map(|k| {
            let tp = c.get(k, k) as f64;
            100.0 * tp / ((c.row_sum(k) + c.col_sum(k)) as f64 - tp + 1e-6)
        })
        .collect();
    let miou = class_iou[..free].iter().sum::<f64>() / free as f64;
    occupied_vs_free(c, class_iou, miou)
}

/// Geometric scores of an 18-class confusion: occupied (0..=16, semantic confusions among them
/// still count as TP) vs free (17).
fn occupied_vs_free(c: &Confusion, class_iou: Vec<f64>, miou: f64) -> Scores {
    let free = usize::from(OCC3D_FREE);
    let tp = c.block_sum(0..free, 0..free);
    let fp = c.block_sum(free..free + 1, 0..free);
    let fn_ = c.block_sum(0..free, free..free + 1);
    Scores {
        class_iou,
        miou,
        iou: ratio(tp, tp + fp + fn_),
        precision: ratio(tp, tp + fp),
        recall: ratio(tp, tp + fn_),
    }
}

/// Accumulates one Occ3D-convention sample: only voxels with `mask_camera != 0`.
///
/// # Errors
/// Length mismatch (also of the mask) or a kept prediction outside `0..18`.
pub fn add_occ3d(
    c: &mut Confusion,
    gt: &[u8],
    pred: &[u8],
    mask_camera: &[u8],
) -> Result<(), MetricError> {
    if mask_camera.len() != gt.len() {
        return Err(MetricError::LengthMismatch {
            pred: mask_camera.len(),
            gt: gt.len(),
        });
    }
    c.add_where(gt, pred, |i, _| mask_camera[i] != 0)
}

/// Occ3D scores: NaN for classes with an empty union, mIoU = nanmean over 0..=16.
/// The geometric fields are computed as occupied-vs-free on the masked voxels (the usual
/// definition of later papers; the official Occ3D code has no geometric IoU).
pub fn occ3d_scores(c: &Confusion) -> Scores {
    let free = usize::from(OCC3D_FREE);
    let class_iou: Vec<f64> = (0..c.num_classes)
        .map(|k| {
            let tp = c.get(k, k);
            let union = c.row_sum(k) + c.col_sum(k) - tp;
            if union == 0 {
                f64::NAN
            } else {
                100.0 * tp as f64 / union as f64
            }
        })
        .collect();
    let defined: Vec<f64> = class_iou[..free]
        .iter()
        .copied()
        .filter(|v| !v.is_nan())
        .collect();
    let miou = if defined.is_empty() {
        f64::NAN
    } else {
        defined.iter().sum::<f64>() / defined.len() as f64
    };
    occupied_vs_free(c, class_iou, miou)
}

/// Accumulates one SemanticKITTI SSC frame. `gt` and `pred` are SSC classes (`0..20`, GT may be
/// 255 = ignore), `invalid` the unpacked `.invalid` bits.
///
/// # Errors
/// Length mismatch or a kept prediction outside `0..20`.
pub fn add_ssc(
    c: &mut Confusion,
    gt: &[u8],
    pred: &[u8],
    invalid: &[u8],
) -> Result<(), MetricError> {
    if invalid.len() != gt.len() {
        return Err(MetricError::LengthMismatch {
            pred: invalid.len(),
            gt: gt.len(),
        });
    }
    c.add_where(gt, pred, |i, g| g != KITTI_IGNORE && invalid[i] == 0)
}

/// SSC scores: mIoU over classes 1..=19, completion IoU of occupied vs empty.
pub fn ssc_scores(c: &Confusion) -> Scores {
    let class_iou: Vec<f64> = (0..c.num_classes)
        .map(|k| {
            let tp = c.get(k, k) as f64;
            let fp = c.col_sum(k) as f64 - tp;
            let fn_ = c.row_sum(k) as f64 - tp;
            100.0 * tp / (tp + fp + fn_ + 1e-15)
        })
        .collect();
    let miou = class_iou[1..].iter().sum::<f64>() / (KITTI_NUM_CLASSES - 1) as f64;
    let n = c.num_classes;
    let tp = c.block_sum(1..n, 1..n);
    let total: u64 = c.counts.iter().sum();
    Scores {
        class_iou,
        miou,
        iou: ratio(tp, total - c.get(0, 0)),
        precision: ratio(tp, c.block_sum(0..n, 1..n)),
        recall: ratio(tp, c.block_sum(1..n, 0..n)),
    }
}

/// An empty confusion for the Occ3D / ForecastOcc class set.
pub fn occ3d_confusion() -> Confusion {
    Confusion::new(OCC3D_NUM_CLASSES)
}

/// An empty confusion for the SemanticKITTI class set.
pub fn ssc_confusion() -> Confusion {
    Confusion::new(KITTI_NUM_CLASSES)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FREE: u8 = OCC3D_FREE;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-6
    }

    /// 6 voxels, worked by hand:
    /// gt   = [car, car, road, free, free, road]
    /// pred = [car, road, road, car, free, free]
    fn sample() -> (Vec<u8>, Vec<u8>) {
        (
            vec![4, 4, 11, FREE, FREE, 11],
            vec![4, 11, 11, 4, FREE, FREE],
        )
    }

    #[test]
    fn forecastocc_convention_by_hand() {
        let (gt, pred) = sample();
        let mut c = occ3d_confusion();
        add_forecastocc(&mut c, &gt, &pred).expect("valid");
        let s = forecastocc_scores(&c);
        // car: tp 1, row 2, col 2 -> 1/3. road: tp 1, row 2, col 2 -> 1/3.
        assert!((s.class_iou[4] - 100.0 / 3.0).abs() < 1e-4);
        assert!((s.class_iou[11] - 100.0 / 3.0).abs() < 1e-4);
        // 15 absent classes count as 0 in the mean over 17.
        assert!((s.miou - (200.0 / 3.0) / 17.0).abs() < 1e-4);
        // Occupied: TP = gt occ & pred occ = 3 (car-car, car-road, road-road); FP = 1; FN = 1.
        assert!(close(s.iou, 60.0) && close(s.precision, 75.0) && close(s.recall, 75.0));
    }

    #[test]
    fn forecastocc_rejects_out_of_range_predictions() {
        let mut c = occ3d_confusion();
        let err = add_forecastocc(&mut c, &[4, 4], &[4, 18]).unwrap_err();
        assert_eq!(
            err,
            MetricError::PredictionOutOfRange {
                value: 18,
                index: 1,
                num_classes: 18
            }
        );
    }

    #[test]
    fn occ3d_convention_masks_and_uses_nanmean() {
        let (gt, pred) = sample();
        // Hide the car/road confusion (voxel 1) and the FP car (voxel 3).
        let mask = [1, 0, 1, 0, 1, 1];
        let mut c = occ3d_confusion();
        add_occ3d(&mut c, &gt, &pred, &mask).expect("valid");
        let s = occ3d_scores(&c);
        assert!(close(s.class_iou[4], 100.0));
        // road: tp 1, row 2 (voxels 2,5), col 1 -> 1/2.
        assert!(close(s.class_iou[11], 50.0));
        assert!(s.class_iou[0].is_nan(), "absent class is NaN, not 0");
        assert!(
            close(s.miou, 75.0),
            "nanmean over the two defined classes: {}",
            s.miou
        );
    }

    #[test]
    fn ssc_convention_ignores_invalid_and_255() {
        // gt:   [car, empty, road, 255, car]; pred: [car, car, road, car, empty]
        let gt = [1, 0, 9, KITTI_IGNORE, 1];
        let pred = [1, 1, 9, 1, 0];
        let invalid = [0, 0, 0, 0, 1];
        let mut c = ssc_confusion();
        add_ssc(&mut c, &gt, &pred, &invalid).expect("valid");
        let s = ssc_scores(&c);
        // car: tp 1, fp 1 (voxel 1) -> 50; road: 100; others 0; mean over 19.
        assert!((s.class_iou[1] - 50.0).abs() < 1e-9 && (s.class_iou[9] - 100.0).abs() < 1e-9);
        assert!((s.miou - 150.0 / 19.0).abs() < 1e-9);
        // Completion over kept voxels 0..=2: TP 2, total 3, conf[0,0] = 0 -> 2/3.
        assert!((s.iou - 200.0 / 3.0).abs() < 1e-9);
        assert!((s.precision - 200.0 / 3.0).abs() < 1e-9 && (s.recall - 100.0).abs() < 1e-9);
    }

    #[test]
    fn merging_equals_accumulating_together() {
        let (gt, pred) = sample();
        let mut a = occ3d_confusion();
        add_forecastocc(&mut a, &gt, &pred).expect("valid");
        add_forecastocc(&mut a, &gt[..3], &pred[..3]).expect("valid");
        let mut b = occ3d_confusion();
        add_forecastocc(&mut b, &gt, &pred).expect("valid");
        let mut b2 = occ3d_confusion();
        add_forecastocc(&mut b2, &gt[..3], &pred[..3]).expect("valid");
        b.merge(&b2);
        assert_eq!(a, b);
    }
}
