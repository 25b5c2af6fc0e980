//! Tolerances for comparing two float evaluations of the same network, derived from the
//! computation instead of one machine's observed error.
//!
//! # The rule
//! An f32 dot product or sum of `n` terms, summed in *any* order (sequential, pairwise, blocked
//! by cache size, split over SIMD lanes of any width, with or without FMA), has an error of at
//! most `gamma(n) * sum |terms|`, `gamma(n) = n u / (1 - n u)` with the unit roundoff
//! `u = 2^-24` (Higham, *Accuracy and Stability of Numerical Algorithms*, 2nd ed., §3.1,
//! Lemma 3.1 and eq. 3.5). Which order a run takes depends on the CPU: gemm picks its
//! microkernel and its `kc` blocking at run time from the instruction set (AVX-512, FMA or
//! scalar) and the cache sizes, burn-flex's reductions split over 8 or 16 lanes. A tolerance
//! built from `gamma` therefore holds on every CPU, and one read off a single machine's error
//! does not.
//!
//! A network is a chain of such reductions. To first order the relative errors of the layers
//! on a path add up ([`ErrorBudget`]): each weight tensor contributes `gamma` of its reduction
//! length (a convolution's `c_in / groups * k^d`, a linear layer's `in`), each vector of
//! biases or BatchNorm parameters a few roundings, and the reductions without weights
//! (attention over keys, softmax denominators, voxel pooling) are added by name. Summing over
//! *every* weight tensor of a module, not only those on its longest path, makes the budget an
//! upper bound for any path through it.
//!
//! Errors are measured norm-wise: `max |a - b| / max |reference|` ([`relative_deviation`]). The
//! scale `max |reference|` stands for `sum |terms|`; for cancelling random terms the latter is
//! about `sqrt(n)` times larger, which the worst-case constant `n u` (the statistical error
//! grows like `sqrt(n) u`) absorbs. Two f32 evaluations that each meet the budget differ by at
//! most twice it ([`ErrorBudget::between_two_f32_paths`]).
//!
//! Winograd F(2x2x2, 3x3x3) replaces one reduction of `27 c_in` terms by a reduction of `c_in`
//! terms between transforms of 8 (input) and 27 (output) terms whose coefficients grow the error
//! by at most `3^3` (`|A^T| |G| |B^T|` per axis is 3 for F(2, 3)): `27 (gamma(c_in) + gamma(8) +
//! gamma(27))`, which is below the `gamma(27 c_in)` of the direct sum for `c_in >= 4`, so the
//! direct sum's budget covers both.
//!
//! The budget is loose (it is a worst case, and this machine's observed errors sit 10-100x
//! below it) but tight enough that a real mistake fails: a wrong tap, weight, slot or horizon
//! changes outputs by a sizeable fraction of their scale, orders of magnitude above it; the
//! kernel tests keep such mutation checks next to their tolerance checks.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

use crate::kernels::fold::values_f64;

/// The unit roundoff of f32 (`2^-24`).
pub const F32_UNIT_ROUNDOFF: f64 = f32::EPSILON as f64 / 2.0;

/// `gamma(n) = n u / (1 - n u)`: the relative error bound of an `n`-term f32 sum in any order.
pub fn gamma(n: usize) -> f64 {
    let nu = n as f64 * F32_UNIT_ROUNDOFF;
    assert!(
        nu < 0.5,
        "gamma({n}): reduction too long for a first-order bound"
    );
    nu / (1.0 - nu)
}

/// The first-order relative error budget of an f32 evaluation (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct ErrorBudget {
    relative: f64,
    /// What was added, for the failure message.
    terms: Vec<(String, f64)>,
}

impl ErrorBudget {
    /// An empty budget.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a reduction of `n` terms.
    pub fn reduction(mut self, what: &str, n: usize) -> Self {
        self.add(what, gamma(n.max(1)));
        self
    }

    /// Adds `ops` element-wise roundings (bias add, scale, activation).
    pub fn elementwise(mut self, what: &str, ops: usize) -> Self {
        self.add(what, ops as f64 * F32_UNIT_ROUNDOFF);
        self
    }

    /// Adds every weight tensor of `module`: `gamma` of its reduction length for tensors of
    /// rank >= 2 (convolutions `[out, in / groups, k..]`: `in / groups * k^d`; burn's linear
    /// weights `[in, out]`: `in`), two roundings per rank-1 tensor (biases, BatchNorm
    /// parameters and running statistics).
    pub fn of_module<M: Module>(module: &M) -> Self {
        let mut v = WeightVisitor {
            budget: Self::new(),
            path: Vec::new(),
        };
        module.visit(&mut v);
        v.budget
    }

    /// Adds another budget (a second module on the same path).
    pub fn then(mut self, other: ErrorBudget) -> Self {
        self.relative += other.relative;
        self.terms.extend(other.terms);
        self
    }

    /// The relative error bound of one f32 evaluation against the exact result.
    pub fn relative(&self) -> f64 {
        self.relative
    }

    /// The bound on the relative difference of two f32 evaluations (each within the budget).
    pub fn between_two_f32_paths(&self) -> f64 {
        2.0 * self.relative
    }

    fn add(&mut self, what: &str, e: f64) {
        self.relative += e;
        match self.terms.iter_mut().find(|(w, _)| w == what) {
            Some((_, acc)) => *acc += e,
            None => self.terms.push((what.to_string(), e)),
        }
    }

    /// The largest contributions, for messages.
    pub fn describe(&self) -> String {
        let mut terms = self.terms.clone();
        terms.sort_by(|a, b| b.1.total_cmp(&a.1));
        let top: Vec<String> = terms
            .iter()
            .take(4)
            .map(|(w, e)| format!("{w} {e:.2e}"))
            .collect();
        format!(
            "budget {:.3e} from {} terms (largest: {})",
            self.relative,
            self.terms.len(),
            top.join(", ")
        )
    }
}

struct WeightVisitor {
    budget: ErrorBudget,
    path: Vec<String>,
}

impl ModuleVisitor for WeightVisitor {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name.to_string());
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let dims = param.val().dims();
        let what = self.path.join(".");
        match D {
            0 | 1 => self.budget.add(&what, 2.0 * F32_UNIT_ROUNDOFF),
            // burn's Linear stores `[in, out]`
            2 => self.budget.add(&what, gamma(dims[0].max(1))),
            _ => self
                .budget
                .add(&what, gamma(dims[1..].iter().product::<usize>().max(1))),
        }
    }
}

/// The budget of a whole [`ForecastOcc`](crate::ForecastOcc) forward: every weight tensor, plus
/// the reductions without weights, bounded by their longest: attention over every key token of
/// every frame and camera, voxel pooling over every frustum point of a sample.
pub fn model_budget(model: &crate::ForecastOcc, cfg: &crate::ForecastOccConfig) -> ErrorBudget {
    let [fh, fw] = cfg.img_view_transformer.feature_size();
    let cams = cfg.num_cams;
    let depth_bins = cfg.img_view_transformer.depth_net.depth_channels;
    ErrorBudget::of_module(model)
        .reduction("attention keys", cfg.num_context() * cams * fh * fw)
        .reduction("voxel pooling", cams * depth_bins * fh * fw)
        .elementwise("image normalisation", 2)
}

/// Asserts that two f32 evaluations of one computation (`got`, and `reference`: the stock ops,
/// or PyTorch) differ by at most twice `budget`, norm-wise; prints and returns the relative
/// difference.
///
/// # Panics
/// When the shapes differ or the difference is over the bound (a test helper).
pub fn assert_two_f32_paths_agree<const D: usize>(
    label: &str,
    got: Tensor<D>,
    reference: Tensor<D>,
    budget: &ErrorBudget,
) -> f64 {
    assert_eq!(got.dims(), reference.dims(), "{label}: shape");
    let e = relative_deviation(got, reference);
    let bound = budget.between_two_f32_paths();
    eprintln!("{label}: rel diff {e:.2e}, bound {bound:.2e}");
    assert!(
        e <= bound,
        "{label}: rel diff {e:.3e} > {bound:.3e} ({})",
        budget.describe()
    );
    e
}

/// `max |got - reference| / max |reference|`, computed in f64 (the reference's scale floored
/// at the smallest normal f32, so an all-zero reference compares absolutely).
pub fn relative_deviation<const D: usize>(got: Tensor<D>, reference: Tensor<D>) -> f64 {
    assert_eq!(got.dims(), reference.dims(), "relative_deviation: shapes");
    let g = values_f64(got);
    let r = values_f64(reference);
    relative_deviation_of(&g, &r)
}

/// [`relative_deviation`] of two slices.
pub fn relative_deviation_of(got: &[f64], reference: &[f64]) -> f64 {
    assert_eq!(got.len(), reference.len(), "relative_deviation: lengths");
    let scale = reference
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(f32::MIN_POSITIVE as f64);
    let max_abs = got
        .iter()
        .zip(reference)
        .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
    if max_abs.is_nan() || got.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    max_abs / scale
}

/// The float parameters of a module cast to f64 (the exact reference of the kernel and parity
/// tests: the stock forward then runs in f64, since the model's host-built tensors follow the
/// activations' dtype, `common::in_dtype_of`).
///
/// Maps the module in place of its running statistics, which burn shares between clones: cast a
/// fresh copy (built from the same seed or weights), not a clone of a module still in use.
pub fn to_f64<M: Module>(module: M) -> M {
    crate::precision::cast_floats(module, burn::tensor::FloatDType::F64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_is_n_u_to_first_order() {
        assert_eq!(gamma(0), 0.0);
        let g = gamma(1000);
        assert!((g / (1000.0 * F32_UNIT_ROUNDOFF) - 1.0).abs() < 1e-4);
    }

    #[test]
    fn every_summation_order_of_a_long_sum_stays_inside_gamma() {
        // sequential, reversed, 8- and 16-lane and blocked orders of one sum: all inside the
        // bound, and the bound is not vacuous (the orders do differ)
        let n = 4096;
        let mut s = 12345u64;
        let x: Vec<f32> = (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.3
            })
            .collect();
        let exact: f64 = x.iter().map(|&v| v as f64).sum();
        let mag: f64 = x.iter().map(|&v| (v as f64).abs()).sum();
        let seq: f32 = x.iter().sum();
        let rev: f32 = x.iter().rev().sum();
        let lanes = |l: usize| -> f32 {
            let mut acc = vec![0.0f32; l];
            for (i, v) in x.iter().enumerate() {
                acc[i % l] += v;
            }
            acc.iter().sum()
        };
        let blocked: f32 = x.chunks(256).map(|c| c.iter().sum::<f32>()).sum();
        let sums = [seq, rev, lanes(8), lanes(16), blocked];
        for v in sums {
            assert!((v as f64 - exact).abs() <= gamma(n) * mag, "{v} vs {exact}");
        }
        assert!(
            sums.iter().any(|&v| v != seq),
            "orders should round differently"
        );
    }

    #[test]
    fn module_budget_counts_each_weight_tensor() {
        use burn::nn::LinearConfig;
        use burn::nn::conv::Conv2dConfig;
        let d = Device::flex();
        let conv = Conv2dConfig::new([4, 8], [3, 3]).init(&d);
        let b = ErrorBudget::of_module(&conv);
        let want = gamma(36) + 2.0 * F32_UNIT_ROUNDOFF;
        assert!((b.relative() - want).abs() < 1e-15, "{}", b.describe());
        let lin = LinearConfig::new(10, 3).init(&d);
        let b = ErrorBudget::of_module(&lin);
        assert!((b.relative() - gamma(10) - 2.0 * F32_UNIT_ROUNDOFF).abs() < 1e-15);
    }

    #[test]
    fn relative_deviation_is_normwise_and_flags_non_finite() {
        let r = [1.0, -4.0, 0.0];
        assert_eq!(relative_deviation_of(&[1.0, -4.0, 0.0], &r), 0.0);
        assert_eq!(relative_deviation_of(&[1.0, -4.0, 0.4], &r), 0.1);
        assert_eq!(
            relative_deviation_of(&[f64::NAN, -4.0, 0.0], &r),
            f64::INFINITY
        );
    }
}
