//! The official optimisation recipe (official-spec.md §10):
//!
//! - [`AdamW`] with PyTorch `torch.optim.AdamW` semantics (decoupled decay `w (1 - lr wd)`
//!   first, bias-corrected moments, `eps` added to `sqrt(v̂)`), every hyper-parameter explicit
//!   (burn's defaults differ: eps 1e-5, wd 1e-4; burn-notes.md §3);
//! - parameter groups by substring of the dotted path, as mmcv `paramwise_cfg.custom_keys`
//!   (`forecast_head` -> lr x100); parameters that take no gradient (the frozen image encoder)
//!   and BatchNorm statistics are never touched;
//! - [`clip_global_norm`]: `torch.nn.utils.clip_grad_norm_(max_norm)` over **all** gradients
//!   (burn's own clipping is per tensor, burn-notes.md §3);
//! - [`LrSchedule`]: mmcv step policy with linear warmup,
//!   `lr = regular · (1 − (1 − it/warmup)(1 − ratio))` for `it < warmup` (0-based iteration).
//!
//! State is keyed by parameter path, so it survives a rebuild of the model (checkpoints).

use std::collections::BTreeMap;

use burn::module::{ModuleMapper, Param};
use burn::prelude::*;

use crate::state::{HostState, HostTensor, is_running_stat};

/// AdamW hyper-parameters (official: betas 0.9 / 0.999, eps 1e-8, weight decay 0.01).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdamWConfig {
    /// `beta1`.
    pub beta1: f64,
    /// `beta2`.
    pub beta2: f64,
    /// `eps`.
    pub eps: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
}

impl AdamWConfig {
    /// The official values.
    pub const OFFICIAL: AdamWConfig = AdamWConfig {
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 0.01,
    };
}

impl Default for AdamWConfig {
    fn default() -> Self {
        Self::OFFICIAL
    }
}

/// A learning-rate multiplier for every parameter whose path contains `key`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamGroupRule {
    /// Substring of the dotted path (mmcv `custom_keys`).
    pub key: String,
    /// Multiplier of the base learning rate.
    pub lr_mult: f64,
}

impl ParamGroupRule {
    /// The official rule: `forecast_head` at 100x.
    pub fn forecast_head() -> Self {
        Self {
            key: "forecast_head".to_string(),
            lr_mult: 100.0,
        }
    }
}

/// Per-parameter AdamW state.
#[derive(Debug, Clone)]
pub struct MomentState {
    /// First moment (flat).
    pub m: Tensor<1>,
    /// Second moment (flat).
    pub v: Tensor<1>,
    /// Steps taken by this parameter.
    pub step: u64,
}

/// AdamW with path-keyed parameter groups and state.
#[derive(Debug, Clone)]
pub struct AdamW {
    /// Hyper-parameters.
    pub config: AdamWConfig,
    /// Groups; when several match, the longest key wins (mmcv sorts keys by length, longest
    /// first, and takes the first match).
    pub groups: Vec<ParamGroupRule>,
    /// State by path.
    pub state: BTreeMap<String, MomentState>,
}

/// Outcome of one [`AdamW::step`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStats {
    /// Parameters updated.
    pub updated: usize,
    /// Elements updated.
    pub elements: usize,
}

impl AdamW {
    /// A fresh optimizer.
    pub fn new(config: AdamWConfig, groups: Vec<ParamGroupRule>) -> Self {
        Self {
            config,
            groups,
            state: BTreeMap::new(),
        }
    }

    /// Learning-rate multiplier of `path`.
    pub fn lr_mult(&self, path: &str) -> f64 {
        self.groups
            .iter()
            .filter(|g| path.contains(&g.key))
            .max_by_key(|g| g.key.len())
            .map_or(1.0, |g| g.lr_mult)
    }

    /// Applies one update with base learning rate `lr` to every parameter of `model` that has
    /// a gradient in `grads` (flat, by path) and takes gradients.
    pub fn step<M: Module>(
        &mut self,
        model: M,
        grads: &BTreeMap<String, Tensor<1>>,
        lr: f64,
    ) -> (M, StepStats) {
        struct Mapper<'a> {
            opt: &'a mut AdamW,
            grads: &'a BTreeMap<String, Tensor<1>>,
            lr: f64,
            path: Vec<String>,
            stats: StepStats,
        }
        impl ModuleMapper for Mapper<'_> {
            fn enter_module(&mut self, name: &str, _: &str) {
                self.path.push(name.to_string());
            }
            fn exit_module(&mut self, _: &str, _: &str) {
                self.path.pop();
            }
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let path = self.path.join(".");
                let Some(g) = self.grads.get(&path) else {
                    return param;
                };
                if is_running_stat(&path) {
                    return param;
                }
                let (id, t, mapper) = param.consume();
                if !t.is_require_grad() {
                    return Param::from_mapped_value(id, t, mapper);
                }
                let dims = t.dims();
                let n = dims.iter().product::<usize>();
                let lr = self.lr * self.opt.lr_mult(&path);
                let c = self.opt.config;
                let g = g.clone();
                let st = self.opt.state.remove(&path).unwrap_or_else(|| MomentState {
                    m: g.zeros_like(),
                    v: g.zeros_like(),
                    step: 0,
                });
                // saturating: the count comes from a checkpoint file; beta^(2^31) is 0 already
                let step = st.step.saturating_add(1);
                let exponent = i32::try_from(step).unwrap_or(i32::MAX);
                let m = st.m.mul_scalar(c.beta1) + g.clone().mul_scalar(1.0 - c.beta1);
                let v = st.v.mul_scalar(c.beta2) + (g.clone() * g).mul_scalar(1.0 - c.beta2);
                let bc1 = 1.0 - c.beta1.powi(exponent);
                let bc2 = 1.0 - c.beta2.powi(exponent);
                let x = t.inner().reshape([n]).mul_scalar(1.0 - lr * c.weight_decay);
                let denom = v.clone().sqrt().div_scalar(bc2.sqrt()).add_scalar(c.eps);
                let x = x - (m.clone() / denom).mul_scalar(lr / bc1);
                self.opt.state.insert(path, MomentState { m, v, step });
                self.stats.updated += 1;
                self.stats.elements += n;
                let new = Tensor::<D>::from_inner(x.reshape(dims)).require_grad();
                Param::from_mapped_value(id, new, mapper)
            }
        }
        let mut mapper = Mapper {
            opt: self,
            grads,
            lr,
            path: Vec::new(),
            stats: StepStats::default(),
        };
        let model = model.map(&mut mapper);
        let stats = mapper.stats;
        (model, stats)
    }

    /// Host copy of the state: `<path>.exp_avg`, `<path>.exp_avg_sq` tensors and the step counts.
    pub fn to_host(&self) -> (HostState, BTreeMap<String, u64>) {
        let mut tensors = HostState::new();
        let mut steps = BTreeMap::new();
        let host = |t: &Tensor<1>| {
            let d = t.to_data().convert::<f32>();
            HostTensor {
                dims: vec![t.dims()[0]],
                data: d.as_slice::<f32>().map(<[f32]>::to_vec).unwrap_or_default(),
            }
        };
        for (k, s) in &self.state {
            tensors.insert(format!("{k}.exp_avg"), host(&s.m));
            tensors.insert(format!("{k}.exp_avg_sq"), host(&s.v));
            steps.insert(k.clone(), s.step);
        }
        (tensors, steps)
    }

    /// Restores the state written by [`Self::to_host`]; `None` if an entry is missing.
    pub fn load_host(
        &mut self,
        tensors: &HostState,
        steps: &BTreeMap<String, u64>,
        device: &Device,
    ) -> Option<()> {
        let up = |t: &HostTensor| {
            Tensor::<1>::from_data(TensorData::new(t.data.clone(), [t.data.len()]), device).inner()
        };
        let mut state = BTreeMap::new();
        for (k, &step) in steps {
            let m = up(tensors.get(&format!("{k}.exp_avg"))?);
            let v = up(tensors.get(&format!("{k}.exp_avg_sq"))?);
            state.insert(k.clone(), MomentState { m, v, step });
        }
        self.state = state;
        Some(())
    }
}

/// Global L2 norm of all gradients (`sqrt(sum_p ‖g_p‖²)`).
pub fn global_grad_norm(grads: &BTreeMap<String, Tensor<1>>) -> f64 {
    let sq = grads
        .values()
        .map(|g| g.clone().powf_scalar(2.0).sum())
        .reduce(|a, b| a + b);
    sq.map_or(0.0, |s| f64::from(s.into_scalar::<f32>()).sqrt())
}

/// `clip_grad_norm_`: if the global norm exceeds `max_norm`, scales every gradient by
/// `max_norm / (norm + 1e-6)`. Returns the norm before clipping.
pub fn clip_global_norm(grads: &mut BTreeMap<String, Tensor<1>>, max_norm: f64) -> f64 {
    let norm = global_grad_norm(grads);
    let coef = max_norm / (norm + 1e-6);
    if coef < 1.0 {
        for g in grads.values_mut() {
            *g = g.clone().mul_scalar(coef);
        }
    }
    norm
}

/// mmcv step policy with linear warmup (official: 200 iterations from ratio 0.001, step at
/// epoch 100 so no decay within 12 epochs).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LrSchedule {
    /// Base learning rate (official 1e-5).
    pub base_lr: f64,
    /// Warmup iterations (official 200).
    pub warmup_iters: u64,
    /// Warmup start ratio (official 0.001).
    pub warmup_ratio: f64,
    /// Epochs at which the lr is multiplied by `gamma` (official `[100]`).
    pub step_epochs: Vec<u64>,
    /// Step factor (mmcv default 0.1).
    pub gamma: f64,
}

impl LrSchedule {
    /// The official schedule for a base lr.
    pub fn official(base_lr: f64) -> Self {
        Self {
            base_lr,
            warmup_iters: 200,
            warmup_ratio: 0.001,
            step_epochs: vec![100],
            gamma: 0.1,
        }
    }

    /// Base learning rate at 0-based iteration `iter` in 0-based `epoch`.
    pub fn lr(&self, iter: u64, epoch: u64) -> f64 {
        let passed = self.step_epochs.iter().filter(|&&s| epoch >= s).count();
        let regular = self.base_lr * self.gamma.powi(passed as i32);
        if iter < self.warmup_iters {
            let k = (1.0 - iter as f64 / self.warmup_iters as f64) * (1.0 - self.warmup_ratio);
            regular * (1.0 - k)
        } else {
            regular
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::{gradients, host_state};
    use burn::nn::{Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Toy {
        forecast_head: Linear,
        other: Linear,
    }

    fn flat(t: Tensor<1>) -> Vec<f32> {
        t.to_data()
            .convert::<f32>()
            .as_slice::<f32>()
            .expect("f32")
            .to_vec()
    }

    fn grads_map(pairs: &[(&str, Vec<f32>)]) -> BTreeMap<String, Tensor<1>> {
        let d = Device::flex();
        pairs
            .iter()
            .map(|(k, v)| {
                (
                    k.to_string(),
                    Tensor::from_data(TensorData::new(v.clone(), [v.len()]), &d),
                )
            })
            .collect()
    }

    #[test]
    fn clipping_scales_every_gradient_by_max_over_norm() {
        // norms: [3, 4] -> 5, [12] -> 12; global 13
        let mut g = grads_map(&[("a", vec![3.0, 4.0]), ("b", vec![12.0])]);
        let norm = clip_global_norm(&mut g, 5.0);
        assert!((norm - 13.0).abs() < 1e-6);
        let f = (5.0 / (13.0 + 1e-6)) as f32;
        assert_eq!(flat(g["a"].clone()), vec![3.0 * f, 4.0 * f]);
        assert_eq!(flat(g["b"].clone()), vec![12.0 * f]);
        assert!((global_grad_norm(&g) - 5.0).abs() < 1e-5);
        // under the threshold nothing changes
        let mut g = grads_map(&[("a", vec![0.3, 0.4])]);
        clip_global_norm(&mut g, 5.0);
        assert_eq!(flat(g["a"].clone()), vec![0.3, 0.4]);
    }

    #[test]
    fn warmup_and_step_schedule() {
        let s = LrSchedule::official(1e-5);
        let rel = |a: f64, b: f64| ((a - b) / b).abs() < 1e-12;
        assert!(rel(s.lr(0, 0), 1e-8));
        assert!(rel(s.lr(100, 0), 1e-5 * (1.0 - 0.5 * 0.999)));
        assert!(rel(s.lr(199, 0), 1e-5 * (1.0 - 0.005 * 0.999)));
        assert!(rel(s.lr(200, 0), 1e-5));
        assert!(rel(s.lr(10_000, 11), 1e-5));
        assert!(rel(s.lr(10_000, 100), 1e-6));
    }

    #[test]
    fn adamw_matches_the_pytorch_formula() {
        // one scalar parameter, two steps, by hand in f64
        let d = Device::flex().autodiff();
        let toy = Toy {
            forecast_head: LinearConfig::new(1, 1).with_bias(false).init(&d),
            other: LinearConfig::new(1, 1).with_bias(false).init(&d),
        };
        let w0 = f64::from(host_state(&toy)["other.weight"].data[0]);
        let c = AdamWConfig::OFFICIAL;
        let mut opt = AdamW::new(c, vec![]);
        let (lr, gs) = (0.1, [0.5, -1.0]);
        let (mut w, mut m, mut v) = (w0, 0.0, 0.0);
        let mut toy = toy;
        for (i, g) in gs.iter().enumerate() {
            let t = (i + 1) as i32;
            w *= 1.0 - lr * c.weight_decay;
            m = c.beta1 * m + (1.0 - c.beta1) * g;
            v = c.beta2 * v + (1.0 - c.beta2) * g * g;
            let denom = v.sqrt() / (1.0 - c.beta2.powi(t)).sqrt() + c.eps;
            w -= lr / (1.0 - c.beta1.powi(t)) * m / denom;
            let grads = grads_map(&[("other.weight", vec![*g as f32])]);
            let (next, stats) = opt.step(toy, &grads, lr);
            assert_eq!(stats.updated, 1);
            toy = next;
        }
        let got = f64::from(host_state(&toy)["other.weight"].data[0]);
        assert!((got - w).abs() < 1e-6, "{got} vs {w}");
        assert_eq!(opt.state["other.weight"].step, 2);
        assert!(toy.other.weight.val().is_require_grad());
    }

    #[test]
    fn a_huge_step_count_from_a_checkpoint_neither_panics_nor_divides_by_zero() {
        let d = Device::flex().autodiff();
        let toy = Toy {
            forecast_head: LinearConfig::new(1, 1).with_bias(false).init(&d),
            other: LinearConfig::new(1, 1).with_bias(false).init(&d),
        };
        let mut opt = AdamW::new(AdamWConfig::OFFICIAL, vec![]);
        for step in [u64::MAX, 1 << 40] {
            let moments: HostState = [
                ("other.weight.exp_avg", 0.1f32),
                ("other.weight.exp_avg_sq", 0.01),
            ]
            .into_iter()
            .map(|(k, v)| {
                (
                    k.to_string(),
                    HostTensor {
                        dims: vec![1],
                        data: vec![v],
                    },
                )
            })
            .collect();
            let steps = [("other.weight".to_string(), step)].into();
            opt.load_host(&moments, &steps, &Device::flex())
                .expect("complete");
            let before = host_state(&toy)["other.weight"].data[0];
            let grads = grads_map(&[("other.weight", vec![0.5])]);
            let (next, _) = opt.step(toy.clone(), &grads, 0.1);
            let after = host_state(&next)["other.weight"].data[0];
            // bias corrections of 1: the plain Adam update, finite
            assert!(after.is_finite() && after != before, "{step}: {after}");
            assert_eq!(opt.state["other.weight"].step, step.saturating_add(1));
        }
    }

    #[test]
    fn forecast_head_group_moves_100x() {
        let d = Device::flex().autodiff();
        let base = LinearConfig::new(3, 2).init(&d);
        let toy = Toy {
            forecast_head: base.clone(),
            other: base,
        };
        let before = host_state(&toy);
        // identical inputs through identical layers -> identical gradients
        let x = Tensor::<2>::from_data(TensorData::new(vec![0.3f32, -1.0, 2.0], [1, 3]), &d);
        let loss = toy.forecast_head.forward(x.clone()).powf_scalar(2.0).sum()
            + toy.other.forward(x).powf_scalar(2.0).sum();
        let grads = gradients(&toy, &loss.backward());
        assert_eq!(grads.len(), 4);
        let cfg = AdamWConfig {
            weight_decay: 0.0,
            ..AdamWConfig::OFFICIAL
        };
        let mut opt = AdamW::new(cfg, vec![ParamGroupRule::forecast_head()]);
        assert_eq!(opt.lr_mult("forecast_head.weight"), 100.0);
        assert_eq!(opt.lr_mult("other.weight"), 1.0);
        let (toy, _) = opt.step(toy, &grads, 1e-4);
        let after = host_state(&toy);
        for p in ["weight", "bias"] {
            let delta = |k: &str| -> Vec<f64> {
                before[k]
                    .data
                    .iter()
                    .zip(&after[k].data)
                    .map(|(a, b)| f64::from(b - a))
                    .collect()
            };
            let dh = delta(&format!("forecast_head.{p}"));
            let dother = delta(&format!("other.{p}"));
            for (h, o) in dh.iter().zip(&dother) {
                // first Adam step: |Δ| = lr·|g|/(|g| + eps) ≈ lr; the deltas are read back as
                // differences of f32 weights of size ~0.5, so they carry ~1e-7 rounding
                assert!((o.abs() - 1e-4).abs() < 1e-6, "{o}");
                assert!((h.abs() - 1e-2).abs() < 1e-6, "{h}");
                assert!((h / o - 100.0).abs() < 0.1, "{h} / {o}");
                assert!(h.signum() == o.signum());
            }
        }
    }
}
