//! Training losses (official-spec.md §4, §11 row 5).
//!
//! - Future State Alignment (§4.1), two variants: [`FsaVariant::Official`] = element-wise
//!   smooth-L1 (beta 1, mean over elements) + `1 - mean_cam cos` per horizon, averaged over
//!   horizons, on every decoder layer, each layer weighted 30; [`FsaVariant::Paper`] = Huber
//!   (delta 2) of `‖F - G‖₂` + the same cosine term (§11 row 5; the norm is taken over each
//!   camera's flattened feature map, the unit the cosine uses).
//! - Occupancy cross-entropy (§4.2): softmax CE over current + 3 horizons, mean over **all**
//!   voxels (free class included, no visibility mask).
//! - Depth BCE (§4.3): LiDAR depth -> per-patch minimum of the non-zero depths -> bin -> 88-dim
//!   one-hot; BCE summed over foreground patches x bins / max(1, #fg), weight 0.05, logs clamped
//!   at -100 (PyTorch `binary_cross_entropy`).
//! - Image semantic CE (not official, off by default): soft per-patch class targets from the
//!   LiDAR points' Occ3D classes on the DepthNet's context features ([`image_semantic_ce`]).

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

/// Weight of each decoder layer's alignment loss (official `loss_consistency` weight).
pub const FSA_LAYER_WEIGHT: f64 = 30.0;
/// Smooth-L1 beta of the official alignment loss.
pub const SMOOTH_L1_BETA: f64 = 1.0;
/// Huber delta of the paper's alignment loss.
pub const PAPER_HUBER_DELTA: f64 = 2.0;
/// `cosine_similarity` eps.
pub const COSINE_EPS: f64 = 1e-8;
/// Depth-loss weight (`loss_depth_weight`).
pub const DEPTH_LOSS_WEIGHT: f64 = 0.05;
/// Value that replaces empty depth pixels before the patch minimum.
pub const EMPTY_DEPTH: f32 = 1e5;
/// PyTorch's clamp of `log` inside `binary_cross_entropy`.
pub const BCE_LOG_CLAMP: f64 = -100.0;

/// Which Future-State-Alignment loss to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FsaVariant {
    /// Released code: smooth-L1 (beta 1) + cosine.
    #[default]
    Official,
    /// Paper: Huber (delta 2) on the L2 norm of the difference + cosine.
    Paper,
}

/// Element-wise smooth-L1 `0.5 d² / beta` if `|d| < beta` else `|d| - 0.5 beta`, averaged.
pub fn smooth_l1_mean<const D: usize>(pred: Tensor<D>, target: Tensor<D>, beta: f64) -> Tensor<1> {
    let d = (pred - target).abs();
    let quad = d.clone().powf_scalar(2.0).mul_scalar(0.5 / beta);
    let lin = d.clone().sub_scalar(0.5 * beta);
    lin.mask_where(d.lower_elem(beta), quad).mean()
}

/// Huber of non-negative values `x`: `0.5 x²` if `x <= delta` else `delta (x - 0.5 delta)`.
pub fn huber<const D: usize>(x: Tensor<D>, delta: f64) -> Tensor<D> {
    let quad = x.clone().powf_scalar(2.0).mul_scalar(0.5);
    let lin = x.clone().sub_scalar(0.5 * delta).mul_scalar(delta);
    lin.mask_where(x.lower_equal_elem(delta), quad)
}

/// Row-wise cosine similarity of `[k, m]` matrices, PyTorch 1.11 semantics:
/// `x·y / sqrt(max(‖x‖² ‖y‖², eps²))`. Returns `[k]`.
pub fn cosine_rows(x: Tensor<2>, y: Tensor<2>, eps: f64) -> Tensor<1> {
    let [k, _] = x.dims();
    let dot = (x.clone() * y.clone()).sum_dim(1);
    let n1 = x.powf_scalar(2.0).sum_dim(1);
    let n2 = y.powf_scalar(2.0).sum_dim(1);
    let denom = (n1 * n2).clamp_min(eps * eps).sqrt();
    (dot / denom).reshape([k])
}

/// Which terms of the alignment loss count (the paper's ablation of its components; the
/// official loss has both).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FsaTerms {
    /// The regression term: smooth-L1 ([`FsaVariant::Official`]) or Huber
    /// ([`FsaVariant::Paper`]).
    pub regression: bool,
    /// The cosine term `1 - cos`.
    pub cosine: bool,
}

impl FsaTerms {
    /// Both terms, as the official loss.
    pub const BOTH: Self = Self {
        regression: true,
        cosine: true,
    };
}

/// Alignment loss of one decoder layer, unweighted, both terms ([`fsa_layer_loss_terms`]).
///
/// # Shapes
/// - `pred`, `target`: `[items, n_cam, c, h, w]` (items = horizons x batch)
pub fn fsa_layer_loss(pred: Tensor<5>, target: Tensor<5>, variant: FsaVariant) -> Tensor<1> {
    fsa_layer_loss_terms(pred, target, variant, FsaTerms::BOTH)
}

/// Alignment loss of one decoder layer, unweighted, with the chosen `terms` (at least one).
///
/// # Shapes
/// - `pred`, `target`: `[items, n_cam, c, h, w]` (items = horizons x batch)
pub fn fsa_layer_loss_terms(
    pred: Tensor<5>,
    target: Tensor<5>,
    variant: FsaVariant,
    terms: FsaTerms,
) -> Tensor<1> {
    let [items, n, c, h, w] = pred.dims();
    let p = pred.reshape([items * n, c * h * w]);
    let t = target.reshape([items * n, c * h * w]);
    let cos_term = terms.cosine.then(|| {
        cosine_rows(p.clone(), t.clone(), COSINE_EPS)
            .mean()
            .neg()
            .add_scalar(1.0)
    });
    let reg = terms.regression.then(|| match variant {
        // mean over items of per-item element means = the overall element mean
        FsaVariant::Official => smooth_l1_mean(p.clone(), t.clone(), SMOOTH_L1_BETA),
        FsaVariant::Paper => {
            let norm = (p.clone() - t.clone()).powf_scalar(2.0).sum_dim(1).sqrt();
            huber(norm, PAPER_HUBER_DELTA).mean()
        }
    });
    match (reg, cos_term) {
        (Some(r), Some(c)) => r + c,
        (Some(r), None) => r,
        (None, Some(c)) => c,
        // validated away (TrainConfig); a zero keeps the graph well-formed
        (None, None) => (p - t).sum().mul_scalar(0.0),
    }
}

/// Deep-supervised alignment: `sum_l weight * fsa_layer_loss_terms(P_l, T)`.
pub fn fsa_loss(
    per_layer: &[Tensor<5>],
    target: &Tensor<5>,
    variant: FsaVariant,
    terms: FsaTerms,
    weight: f64,
) -> Option<Tensor<1>> {
    per_layer
        .iter()
        .map(|p| fsa_layer_loss_terms(p.clone(), target.clone(), variant, terms).mul_scalar(weight))
        .reduce(|a, b| a + b)
}

/// Softmax cross-entropy, mean over every row.
///
/// # Shapes
/// - `logits`: `[n, classes]`, `labels`: `[n]` class ids
pub fn cross_entropy_mean(logits: Tensor<2>, labels: Tensor<1, Int>) -> Tensor<1> {
    let [n, _] = logits.dims();
    let logp = log_softmax(logits, 1);
    logp.gather(1, labels.reshape([n, 1])).mean().neg()
}

/// Softmax cross-entropy averaged over the rows whose `valid` weight is 1 (PyTorch
/// `F.cross_entropy(ignore_index=...)` with `reduction='mean'`, as the SemanticKITTI SSC
/// models train: ignored rows add nothing and are not counted). `labels` of ignored rows must
/// still be valid class ids (e.g. 0); `count` = the number of valid rows (at least 1 is used).
///
/// # Shapes
/// - `logits`: `[n, classes]`, `labels`: `[n]`, `valid`: `[n]` (0 or 1)
pub fn cross_entropy_masked(
    logits: Tensor<2>,
    labels: Tensor<1, Int>,
    valid: Tensor<1>,
    count: usize,
) -> Tensor<1> {
    let [n, _] = logits.dims();
    let logp = log_softmax(logits, 1);
    let picked = logp.gather(1, labels.reshape([n, 1])).reshape([n]);
    (picked * valid).sum().div_scalar(count.max(1) as f64).neg()
}

/// [`occupancy_ce`] skipping ignored voxels: `valid` `[s, x, y, z]` is 1 where the label counts
/// ([`cross_entropy_masked`]).
pub fn occupancy_ce_masked(
    logits: Tensor<5>,
    labels: Tensor<4, Int>,
    valid: Tensor<4>,
    count: usize,
) -> Tensor<1> {
    let [s, x, y, z, k] = logits.dims();
    let n = s * x * y * z;
    cross_entropy_masked(
        logits.reshape([n, k]),
        labels.reshape([n]),
        valid.reshape([n]),
        count,
    )
}

/// Class-weighted occupancy CE: `sum_i w[y_i] v_i nll_i / sum_i w[y_i] v_i` over voxel logits
/// `[s, x, y, z, classes]`, labels `[s, x, y, z]`, class weights `[classes]` and optional 0/1
/// voxel weights `valid` (`v_i`, 1 without). PyTorch `F.cross_entropy(weight=w)` with
/// `reduction='mean'`, i.e. mmdet's CE with `class_weight` and the summed weights as
/// `avg_factor` (BEVDet's `class_balance`, see [`crate::class_weights`]).
pub fn occupancy_ce_weighted(
    logits: Tensor<5>,
    labels: Tensor<4, Int>,
    class_weights: Tensor<1>,
    valid: Option<Tensor<4>>,
) -> Tensor<1> {
    let [s, x, y, z, k] = logits.dims();
    let n = s * x * y * z;
    let labels = labels.reshape([n]);
    let logp = log_softmax(logits.reshape([n, k]), 1);
    let picked = logp.gather(1, labels.clone().reshape([n, 1])).reshape([n]);
    let mut w = class_weights.select(0, labels);
    if let Some(v) = valid {
        w = w * v.reshape([n]);
    }
    let denom = w.clone().sum().clamp_min(1e-12);
    (picked * w).sum().div(denom).neg()
}

/// Occupancy CE over voxel logits `[s, x, y, z, classes]` and labels `[s, x, y, z]`.
pub fn occupancy_ce(logits: Tensor<5>, labels: Tensor<4, Int>) -> Tensor<1> {
    let [s, x, y, z, k] = logits.dims();
    let n = s * x * y * z;
    cross_entropy_mean(logits.reshape([n, k]), labels.reshape([n]))
}

/// Depth-bin layout of the DepthNet (`[start, stop, step]` metres, `num_bins` channels).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthBinning {
    /// `dbound[0]` (official 1.0 m).
    pub start_m: f32,
    /// `dbound[2]` (official 0.5 m).
    pub step_m: f32,
    /// DepthNet channels `D` (official 88).
    pub num_bins: usize,
    /// Patch edge = feature stride (official 16).
    pub downsample: usize,
}

/// Downsampled one-hot depth targets of `m` maps `[m, H, W]` (row-major, 0 = no LiDAR):
/// returns `(one_hot [m, h, w, D], foreground [m, h, w])` as flat f32 vectors with
/// `h = H / ds`, `w = W / ds` (BEVDepth `get_downsampled_gt_depth`).
///
/// Per patch the minimum non-zero depth `d` (empty -> 1e5) gives `b = (d - (start - step)) / step`;
/// `b` is kept if `0 <= b < D + 1` (else 0), truncated to an integer class, one-hot with
/// `D + 1` classes and class 0 dropped, so channel `k` covers `[start + k step, start + (k+1) step)`.
///
/// # Panics
/// If `depth.len() != m * height * width` or the size is not a multiple of `downsample`.
pub fn depth_targets(
    depth: &[f32],
    m: usize,
    height: usize,
    width: usize,
    bins: DepthBinning,
) -> (Vec<f32>, Vec<f32>) {
    let ds = bins.downsample;
    assert_eq!(depth.len(), m * height * width, "depth_targets: size");
    assert!(
        height.is_multiple_of(ds) && width.is_multiple_of(ds),
        "depth_targets: {height}x{width} not a multiple of {ds}"
    );
    let (h, w) = (height / ds, width / ds);
    let nb = bins.num_bins;
    let mut one_hot = vec![0f32; m * h * w * nb];
    let mut fg = vec![0f32; m * h * w];
    for map in 0..m {
        for pi in 0..h {
            for pj in 0..w {
                let mut dmin = EMPTY_DEPTH;
                for y in pi * ds..(pi + 1) * ds {
                    let row = &depth[(map * height + y) * width..][..width];
                    for &d in &row[pj * ds..(pj + 1) * ds] {
                        let d = if d == 0.0 { EMPTY_DEPTH } else { d };
                        dmin = dmin.min(d);
                    }
                }
                let b = (dmin - (bins.start_m - bins.step_m)) / bins.step_m;
                let b = if (0.0..(nb + 1) as f32).contains(&b) {
                    b
                } else {
                    0.0
                };
                let class = b as usize; // truncation, as `.long()`
                if class >= 1 {
                    let cell = (map * h + pi) * w + pj;
                    one_hot[cell * nb + class - 1] = 1.0;
                    fg[cell] = 1.0;
                }
            }
        }
    }
    (one_hot, fg)
}

/// `max(ln x, -100)`, PyTorch `binary_cross_entropy`'s clamped log, with a finite gradient
/// everywhere. The value is computed off the tape (`x = 0`, a saturated softmax: `p = 0`, or
/// `1 - p = 0` when `p` rounds to 1, gives exactly -100). The gradient flows through
/// `ln(max(x, f32::MIN_POSITIVE))`: `1 / x` for normal `x`, 0 below the smallest normal f32.
/// (`ln(x).clamp_min(-100)` on the tape has the right value but a `0 x 1/0 = NaN` gradient at
/// `x = 0`, which the global-norm clip spreads to every weight: the demo's stage-2 NaN.)
fn clamped_log(x: Tensor<2>) -> Tensor<2> {
    let exact = x
        .clone()
        .detach()
        .clamp_min(0.0)
        .log()
        .clamp_min(BCE_LOG_CLAMP);
    let safe = x.clamp_min(f64::from(f32::MIN_POSITIVE)).log();
    // exact - safe is 0 for normal x, so the value there is ln x to the last bit
    safe.clone() + (exact - safe.detach())
}

/// Depth BCE (unweighted): `sum_fg BCE(pred, one_hot) / max(1, #fg)`.
///
/// # Shapes
/// - `pred`: `[m, D, h, w]` softmax probabilities; `one_hot`: `[m, h, w, D]`; `fg`: `[m, h, w]`
pub fn depth_bce(pred: Tensor<4>, one_hot: Tensor<4>, fg: Tensor<3>) -> Tensor<1> {
    let [m, d, h, w] = pred.dims();
    let p = pred.permute([0, 2, 3, 1]).reshape([m * h * w, d]);
    let y = one_hot.reshape([m * h * w, d]);
    let fg = fg.reshape([m * h * w, 1]);
    let num_fg = fg.clone().sum().clamp_min(1.0);
    let logp = clamped_log(p.clone());
    let log1mp = clamped_log(p.neg().add_scalar(1.0));
    let bce = (y.clone() * logp + y.neg().add_scalar(1.0) * log1mp).neg();
    (bce * fg).sum() / num_fg
}

/// Soft per-patch class targets of the image semantic loss (not official; the demo's
/// auxiliary signal, docs/demo-recipe.md "The demo's recipe"): each `downsample x downsample`
/// patch of a per-pixel label map (`NO_LABEL` = 255 where no LiDAR point lands) becomes the class
/// histogram of its labelled pixels, normalised to sum 1, and a foreground flag (1 when the
/// patch holds any labelled pixel). Returns `(targets [m, h, w, classes], fg [m, h, w])` with
/// `h = height / downsample`, `w = width / downsample`; labels `>= classes` count as unlabelled.
///
/// # Panics
/// If `labels` is not `m x height x width` or the size is not a multiple of `downsample`.
pub fn semantic_patch_targets(
    labels: &[u8],
    m: usize,
    [height, width]: [usize; 2],
    downsample: usize,
    classes: usize,
) -> (Vec<f32>, Vec<f32>) {
    let ds = downsample;
    assert_eq!(
        labels.len(),
        m * height * width,
        "semantic_patch_targets: size"
    );
    assert!(
        height.is_multiple_of(ds) && width.is_multiple_of(ds),
        "semantic_patch_targets: {height}x{width} not a multiple of {ds}"
    );
    let (h, w) = (height / ds, width / ds);
    let mut targets = vec![0f32; m * h * w * classes];
    let mut fg = vec![0f32; m * h * w];
    for map in 0..m {
        for pi in 0..h {
            for pj in 0..w {
                let cell = (map * h + pi) * w + pj;
                let hist = &mut targets[cell * classes..(cell + 1) * classes];
                let mut count = 0u32;
                for y in pi * ds..(pi + 1) * ds {
                    let row = &labels[(map * height + y) * width..][..width];
                    for &c in &row[pj * ds..(pj + 1) * ds] {
                        if usize::from(c) < classes {
                            hist[usize::from(c)] += 1.0;
                            count += 1;
                        }
                    }
                }
                if count > 0 {
                    let inv = 1.0 / count as f32;
                    hist.iter_mut().for_each(|v| *v *= inv);
                    fg[cell] = 1.0;
                }
            }
        }
    }
    (targets, fg)
}

/// Soft-target cross-entropy of the image semantic head over the foreground patches:
/// `sum_fg (-sum_c q_c log softmax(x)_c) / max(1, #fg)`.
///
/// # Shapes
/// - `logits`: `[m, C, h, w]`; `targets`: `[m, h, w, C]`; `fg`: `[m, h, w]`
pub fn image_semantic_ce(logits: Tensor<4>, targets: Tensor<4>, fg: Tensor<3>) -> Tensor<1> {
    let [m, c, h, w] = logits.dims();
    let logp = log_softmax(logits.permute([0, 2, 3, 1]).reshape([m * h * w, c]), 1);
    let q = targets.reshape([m * h * w, c]);
    let fg = fg.reshape([m * h * w, 1]);
    let num_fg = fg.clone().sum().clamp_min(1.0);
    let ce = (q * logp).sum_dim(1).neg();
    (ce * fg).sum() / num_fg
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dev() -> Device {
        Device::flex()
    }

    fn t1(v: &[f32]) -> Tensor<1> {
        Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), &dev())
    }

    fn scalar(t: Tensor<1>) -> f64 {
        f64::from(t.into_scalar::<f32>())
    }

    #[test]
    fn semantic_patch_targets_are_the_labelled_pixels_histogram() {
        // one 2x4 map, patches of 2: left patch {3, 3, 5, unlabelled}, right all unlabelled
        let labels = [3, 3, 255, 255, 5, 255, 255, 255];
        let (t, fg) = semantic_patch_targets(&labels, 1, [2, 4], 2, 6);
        assert_eq!(fg, vec![1.0, 0.0]);
        let third = 1.0 / 3.0;
        assert_eq!(&t[..6], &[0.0, 0.0, 0.0, 2.0 * third, 0.0, third]);
        assert!(t[6..].iter().all(|v| *v == 0.0));
    }

    #[test]
    fn image_semantic_ce_is_the_soft_cross_entropy_of_the_foreground() {
        // two patches of 2 classes; only the first is foreground
        let logits = Tensor::<4>::from_data(
            TensorData::new(vec![0.0f32, 1.0, 2.0, -1.0], [1, 2, 1, 2]),
            &dev(),
        );
        let q = Tensor::<4>::from_data(
            TensorData::new(vec![0.25f32, 0.75, 1.0, 0.0], [1, 1, 2, 2]),
            &dev(),
        );
        let fg = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 1, 2]), &dev());
        // patch 0 has logits (0, 2): log p = (-2 - ln(1 + e^-2), -ln(1 + e^-2))
        let l = (1.0f64 + (-2.0f64).exp()).ln();
        let want = 0.25 * (2.0 + l) + 0.75 * l;
        let got = scalar(image_semantic_ce(logits, q, fg));
        assert!((got - want).abs() < 1e-6, "{got} vs {want}");
    }

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() <= tol, "{a} vs {b}");
    }

    #[test]
    fn smooth_l1_by_hand() {
        // d = [0.5, -2, 1, 0] -> [0.125, 1.5, 0.5, 0] -> mean 0.53125
        let p = t1(&[1.5, -1.0, 3.0, 2.0]);
        let t = t1(&[1.0, 1.0, 2.0, 2.0]);
        close(scalar(smooth_l1_mean(p, t, 1.0)), 0.53125, 1e-7);
        // beta 2: |d|=0.5 -> 0.0625, 2 -> 1, 1 -> 0.25, 0 -> 0 ; mean 0.328125
        let p = t1(&[1.5, -1.0, 3.0, 2.0]);
        let t = t1(&[1.0, 1.0, 2.0, 2.0]);
        close(scalar(smooth_l1_mean(p, t, 2.0)), 0.328125, 1e-7);
    }

    #[test]
    fn huber_by_hand() {
        // delta 2: 1 -> 0.5, 2 -> 2 (both branches agree), 3 -> 2 (3 - 1) = 4, 0 -> 0
        let h = huber(t1(&[1.0, 2.0, 3.0, 0.0]), 2.0);
        let v = h.to_data().convert::<f32>();
        let v = v.as_slice::<f32>().expect("f32");
        assert_eq!(v, &[0.5, 2.0, 4.0, 0.0]);
    }

    #[test]
    fn cosine_by_hand_and_zero_vector() {
        let d = dev();
        let x = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 0.0, 3.0, 4.0, 0.0, 0.0], [3, 2]),
            &d,
        );
        let y = Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 1.0, -3.0, -4.0, 1.0, 0.0], [3, 2]),
            &d,
        );
        let c = cosine_rows(x, y, 1e-8).to_data().convert::<f32>();
        let c = c.as_slice::<f32>().expect("f32").to_vec();
        close(f64::from(c[0]), 1.0 / 2f64.sqrt(), 1e-6);
        close(f64::from(c[1]), -1.0, 1e-6);
        assert_eq!(c[2], 0.0, "zero vector: eps keeps it finite");
    }

    #[test]
    fn fsa_official_and_paper_by_hand() {
        let d = dev();
        // one item, 2 cameras, c*h*w = 2 each
        let p = Tensor::<5>::from_data(
            TensorData::new(vec![1.0f32, 0.0, 0.0, 2.0], [1, 2, 2, 1, 1]),
            &d,
        );
        let t = Tensor::<5>::from_data(
            TensorData::new(vec![1.0f32, 0.0, 0.0, -1.0], [1, 2, 2, 1, 1]),
            &d,
        );
        // smooth-L1: d = [0, 0, 0, 3] -> [0, 0, 0, 2.5] -> mean 0.625
        // cos: cam0 = 1, cam1 = -1 -> 1 - mean = 1
        close(
            scalar(fsa_layer_loss(p.clone(), t.clone(), FsaVariant::Official)),
            1.625,
            1e-6,
        );
        // paper: norms [0, 3] -> huber2 [0, 2 (3 - 1) = 4] -> mean 2, + cos 1
        close(
            scalar(fsa_layer_loss(p.clone(), t.clone(), FsaVariant::Paper)),
            3.0,
            1e-6,
        );
        let two = fsa_loss(
            &[p.clone(), p.clone()],
            &t,
            FsaVariant::Official,
            FsaTerms::BOTH,
            30.0,
        )
        .expect("layers");
        close(scalar(two), 2.0 * 30.0 * 1.625, 1e-4);
        // each term alone (the paper's ablation of the components)
        let only = |regression, cosine| {
            let terms = FsaTerms { regression, cosine };
            scalar(fsa_layer_loss_terms(
                p.clone(),
                t.clone(),
                FsaVariant::Official,
                terms,
            ))
        };
        close(only(true, false), 0.625, 1e-6);
        close(only(false, true), 1.0, 1e-6);
    }

    #[test]
    fn cross_entropy_by_hand() {
        let d = dev();
        // row 0: logits [0, ln 3] label 1 -> -ln(3/4) ; row 1: [0, 0] label 0 -> ln 2
        let logits = Tensor::<2>::from_data(
            TensorData::new(vec![0.0f32, 3f32.ln(), 0.0, 0.0], [2, 2]),
            &d,
        );
        let labels = Tensor::<1, Int>::from_data(TensorData::new(vec![1i64, 0], [2]), &d);
        let expected = ((4.0f64 / 3.0).ln() + 2f64.ln()) / 2.0;
        close(
            scalar(cross_entropy_mean(logits.clone(), labels.clone())),
            expected,
            1e-6,
        );
        // masked: row 1 ignored -> only -ln(3/4), divided by 1 valid row
        let valid = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 0.0], [2]), &d);
        close(
            scalar(cross_entropy_masked(
                logits.clone(),
                labels.clone(),
                valid,
                1,
            )),
            (4.0f64 / 3.0).ln(),
            1e-6,
        );
        // all valid: the plain mean
        let all = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 1.0], [2]), &d);
        close(
            scalar(cross_entropy_masked(logits, labels, all, 2)),
            expected,
            1e-6,
        );
    }

    #[test]
    fn weighted_cross_entropy_by_hand() {
        let d = dev();
        // voxels: [0, ln 3] label 1 (nll ln 4/3), [0, 0] label 0 (nll ln 2), [ln 3, 0] label 0
        // (nll ln 4/3); class weights [2, 1]
        let logits = Tensor::<5>::from_data(
            TensorData::new(
                vec![0.0f32, 3f32.ln(), 0.0, 0.0, 3f32.ln(), 0.0],
                [1, 3, 1, 1, 2],
            ),
            &d,
        );
        let labels =
            Tensor::<4, Int>::from_data(TensorData::new(vec![1i64, 0, 0], [1, 3, 1, 1]), &d);
        let w = Tensor::<1>::from_data(TensorData::new(vec![2.0f32, 1.0], [2]), &d);
        let (a, b) = ((4.0f64 / 3.0).ln(), 2f64.ln());
        close(
            scalar(occupancy_ce_weighted(
                logits.clone(),
                labels.clone(),
                w.clone(),
                None,
            )),
            (a + 2.0 * b + 2.0 * a) / 5.0,
            1e-6,
        );
        // the second voxel ignored
        let valid =
            Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 0.0, 1.0], [1, 3, 1, 1]), &d);
        close(
            scalar(occupancy_ce_weighted(
                logits.clone(),
                labels.clone(),
                w,
                Some(valid),
            )),
            (a + 2.0 * a) / 3.0,
            1e-6,
        );
        // equal weights: the plain mean
        let ones = Tensor::<1>::from_data(TensorData::new(vec![1.0f32, 1.0], [2]), &d);
        close(
            scalar(occupancy_ce_weighted(
                logits.clone(),
                labels.clone(),
                ones,
                None,
            )),
            scalar(occupancy_ce(logits, labels)),
            1e-6,
        );
    }

    #[test]
    fn depth_targets_patch_min_and_bin_edges() {
        let bins = DepthBinning {
            start_m: 1.0,
            step_m: 0.5,
            num_bins: 88,
            downsample: 2,
        };
        // one 2x8 map -> 4 patches of 2x2
        #[rustfmt::skip]
        let depth = vec![
            // p0: min non-zero 3.2 (zeros ignored); p1: 1.0 exactly; p2: 0.9 (< start); p3: empty
            0.0, 3.2,   1.0, 7.0,   0.9, 0.0,   0.0, 0.0,
            5.0, 0.0,   1.49, 2.0,  2.0, 1.0,   0.0, 0.0,
        ];
        let (oh, fg) = depth_targets(&depth, 1, 2, 8, bins);
        assert_eq!(fg, vec![1.0, 1.0, 0.0, 0.0]);
        // 3.2 -> b = (3.2 - 0.5) / 0.5 = 5.4 -> class 5 -> channel 4 ([3.0, 3.5))
        let hot =
            |cell: usize| -> Vec<usize> { (0..88).filter(|&k| oh[cell * 88 + k] == 1.0).collect() };
        assert_eq!(hot(0), vec![4]);
        // 1.0 -> b = 1 -> channel 0 ([1.0, 1.5))
        assert_eq!(hot(1), vec![0]);
        assert!(hot(2).is_empty() && hot(3).is_empty());
        // upper edge: 44.99 -> b = 88.98 -> class 88 -> channel 87; 45.0 -> b = 89 -> dropped
        let (oh, fg) = depth_targets(&[44.99, 0.0, 0.0, 0.0], 1, 2, 2, bins);
        assert_eq!(fg, vec![1.0]);
        assert_eq!(oh[87], 1.0);
        let (_, fg) = depth_targets(&[45.0, 0.0, 0.0, 0.0], 1, 2, 2, bins);
        assert_eq!(fg, vec![0.0]);
    }

    #[test]
    fn depth_bce_by_hand() {
        let d = dev();
        // m=1, D=2, 1x2 patches: patch 0 fg with target bin 1, pred [0.25, 0.75]; patch 1 bg
        let pred = Tensor::<4>::from_data(
            TensorData::new(vec![0.25f32, 0.5, 0.75, 0.5], [1, 2, 1, 2]),
            &d,
        );
        let one_hot = Tensor::<4>::from_data(
            TensorData::new(vec![0.0f32, 1.0, 1.0, 0.0], [1, 1, 2, 2]),
            &d,
        );
        let fg = Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 1, 2]), &d);
        // -(ln 0.75) - ln(0.75) = 2 ln(4/3), over 1 fg patch
        let expected = 2.0 * (4.0f64 / 3.0).ln();
        close(scalar(depth_bce(pred, one_hot, fg)), expected, 1e-6);
        // log clamp: p = 0 with target 1 costs exactly 100
        let pred = Tensor::<4>::from_data(TensorData::new(vec![0.0f32, 1.0], [1, 2, 1, 1]), &d);
        let one_hot = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 1, 1, 2]), &d);
        let fg = Tensor::<3>::from_data(TensorData::new(vec![1.0f32], [1, 1, 1]), &d);
        close(scalar(depth_bce(pred, one_hot, fg)), 200.0, 1e-3);
    }

    /// PyTorch `binary_cross_entropy` (sum over bins) on f32 probabilities, in f64:
    /// `-(y max(ln p, -100) + (1 - y) max(ln(1 - p), -100))`, with `1 - p` rounded to f32.
    fn torch_bce(p: f32, y: f32) -> f64 {
        let log = |x: f32| f64::from(x).ln().max(BCE_LOG_CLAMP);
        -(f64::from(y) * log(p) + f64::from(1.0 - y) * log(1.0 - p))
    }

    #[test]
    fn clamped_log_is_torch_value_with_a_finite_gradient() {
        let d = Device::flex().autodiff();
        let xs = vec![
            0.0f32,
            1e-45,
            1e-41,
            5e-39,
            f32::MIN_POSITIVE,
            1e-30,
            0.5,
            1.0,
        ];
        let n = xs.len();
        let x = Tensor::<2>::from_data(TensorData::new(xs, [1, n]), &d).require_grad();
        // what the tensor holds (a backend may flush subnormals)
        let held = x
            .clone()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        let y = clamped_log(x.clone());
        let got = y
            .clone()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        for (&xi, &yi) in held.iter().zip(&got) {
            let want = f64::from(xi).ln().max(BCE_LOG_CLAMP);
            assert!(
                (f64::from(yi) - want).abs() < 1e-4,
                "ln {xi:e}: {yi} vs {want}"
            );
        }
        assert_eq!(got[0], -100.0);
        let grads = y.sum().backward();
        let g = x.grad(&grads).expect("x gradient").into_data();
        let g = g.convert::<f32>().try_to_vec::<f32>().unwrap();
        for (&xi, &gi) in held.iter().zip(&g) {
            assert!(gi.is_finite(), "d ln / dx at {xi:e}: {gi}");
            if xi >= f32::MIN_POSITIVE {
                let want = 1.0 / f64::from(xi);
                assert!((f64::from(gi) - want).abs() <= 1e-5 * want, "{xi:e}: {gi}");
            } else {
                assert_eq!(gi, 0.0, "{xi:e}");
            }
        }
    }

    #[test]
    fn depth_bce_gradient_is_finite_on_a_saturated_softmax() {
        // patches (w): 0 = logits [-120, 0], a softmax that rounds to exactly [0, 1] in f32,
        // target bin 0 (ln 0 in both terms); 1 = [0, 0], target bin 1; 2 = [-95, 0] (p0 =
        // e^-95, subnormal or flushed to 0), target bin 0. The clamp must not turn the
        // backward into 0 x inf = NaN (the demo's stage-2 NaN) and the value must be PyTorch's.
        let d = Device::flex().autodiff();
        let logits = Tensor::<4>::from_data(
            TensorData::new(vec![-120.0f32, 0.0, -95.0, 0.0, 0.0, 0.0], [1, 2, 1, 3]),
            &d,
        )
        .require_grad();
        let pred = burn::tensor::activation::softmax(logits.clone(), 1);
        // [D][w]
        let p = pred
            .clone()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap();
        assert_eq!((p[0], p[3]), (0.0, 1.0), "saturated: {p:?}");
        // [w][D]
        let y = [1.0f32, 0.0, 0.0, 1.0, 1.0, 0.0];
        let one_hot = Tensor::<4>::from_data(TensorData::new(y.to_vec(), [1, 1, 3, 2]), &d);
        let fg = Tensor::<3>::from_data(TensorData::new(vec![1.0f32; 3], [1, 1, 3]), &d);
        let loss = depth_bce(pred, one_hot, fg);
        let value = loss
            .clone()
            .into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .unwrap()[0];
        let per_patch: Vec<f64> = (0..3)
            .map(|w| (0..2).map(|k| torch_bce(p[k * 3 + w], y[w * 2 + k])).sum())
            .collect();
        // by hand: 100 + 100, 2 ln 2, -max(ln e^-95, -100) + 100 (1 - p1 rounds to 0)
        close(per_patch[0], 200.0, 1e-9);
        close(per_patch[1], 2.0 * 2f64.ln(), 1e-6);
        assert!(per_patch[2] >= 195.0 - 1e-3, "{per_patch:?}");
        close(f64::from(value), per_patch.iter().sum::<f64>() / 3.0, 1e-3);
        let grads = loss.backward();
        let g = logits
            .grad(&grads)
            .expect("logits gradient")
            .into_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
        // the unsaturated patch still learns: its gradient pushes bin 1 up
        assert!(g[1] > 0.0 && g[4] < 0.0, "{g:?}");
    }
}
