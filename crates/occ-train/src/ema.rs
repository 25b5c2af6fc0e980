//! Exponential moving average of **every** float state entry (weights and BatchNorm running
//! statistics), as BEVDet's `MEGVIIEMAHook` / `ModelEMA` (official-spec.md §10): after each
//! iteration `updates += 1`, `d = decay · (1 − exp(−updates / 2000))`, `ema = d·ema + (1−d)·live`.
//! `init_updates` (official 10560 in the ForecastOcc config) is the starting count.
//!
//! The EMA is kept as flat tensors by path, not as a second module: burn's `RunningState`
//! shares its storage between clones, so a cloned module would alias the live BN statistics.
//! [`Ema::apply_to`] writes the averages into a (freshly built) model for evaluation.

use std::collections::{BTreeMap, HashMap};

use burn::prelude::*;

use crate::state::{HostState, LoadReport, float_entries, load_flat, to_host};

/// MEGVII EMA decay (official 0.999).
pub const EMA_DECAY: f64 = 0.999;
/// Ramp constant of the decay (2000 updates).
pub const EMA_RAMP_UPDATES: f64 = 2000.0;
/// `init_updates` of the official ForecastOcc config.
pub const OFFICIAL_INIT_UPDATES: u64 = 10_560;

/// The EMA state.
#[derive(Debug, Clone)]
pub struct Ema {
    /// Base decay.
    pub decay: f64,
    /// Updates counted so far (starts at `init_updates`).
    pub updates: u64,
    /// Averages by path (flat).
    pub state: BTreeMap<String, Tensor<1>>,
    /// Original shapes by path.
    pub dims: BTreeMap<String, Vec<usize>>,
}

impl Ema {
    /// Starts the average at the current state of `model`.
    pub fn new<M: Module>(model: &M, decay: f64, init_updates: u64) -> Self {
        let mut state = BTreeMap::new();
        let mut dims = BTreeMap::new();
        for e in float_entries(model) {
            dims.insert(e.path.clone(), e.dims);
            state.insert(e.path, e.value);
        }
        Self {
            decay,
            updates: init_updates,
            state,
            dims,
        }
    }

    /// `decay · (1 − exp(−updates / 2000))`.
    pub fn decay_at(&self, updates: u64) -> f64 {
        self.decay * (1.0 - (-(updates as f64) / EMA_RAMP_UPDATES).exp())
    }

    /// One EMA update from the live model; returns the decay used.
    pub fn update<M: Module>(&mut self, model: &M) -> f64 {
        self.updates += 1;
        let d = self.decay_at(self.updates);
        for e in float_entries(model) {
            let live = e.value;
            let next = match self.state.remove(&e.path) {
                Some(avg) => avg.mul_scalar(d) + live.mul_scalar(1.0 - d),
                None => {
                    self.dims.insert(e.path.clone(), e.dims);
                    live
                }
            };
            self.state.insert(e.path, next);
        }
        d
    }

    /// Writes the averages into `model` (use a freshly built model: see the module docs).
    pub fn apply_to<M: Module>(&self, model: M) -> (M, LoadReport) {
        let values: HashMap<String, Tensor<1>> = self
            .state
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        load_flat(model, &values)
    }

    /// Host copy of the averages.
    pub fn to_host(&self) -> HostState {
        let entries: Vec<crate::state::FloatEntry> = self
            .state
            .iter()
            .map(|(k, v)| crate::state::FloatEntry {
                path: k.clone(),
                dims: self
                    .dims
                    .get(k)
                    .cloned()
                    .unwrap_or_else(|| v.dims().to_vec()),
                value: v.clone(),
                require_grad: false,
            })
            .collect();
        to_host(&entries)
    }

    /// Restores from a host copy.
    pub fn from_host(decay: f64, updates: u64, host: &HostState, device: &Device) -> Self {
        let state = host
            .iter()
            .map(|(k, v)| {
                let t =
                    Tensor::<1>::from_data(TensorData::new(v.data.clone(), [v.data.len()]), device)
                        .inner();
                (k.clone(), t)
            })
            .collect();
        let dims = host
            .iter()
            .map(|(k, v)| (k.clone(), v.dims.clone()))
            .collect();
        Self {
            decay,
            updates,
            state,
            dims,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::host_state;
    use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};

    #[derive(Module, Debug)]
    struct Toy {
        fc: Linear,
        bn: BatchNorm,
    }

    #[test]
    fn decay_ramp_matches_megvii() {
        let d = Device::flex();
        let toy = Toy {
            fc: LinearConfig::new(2, 2).init(&d),
            bn: BatchNormConfig::new(2).init(&d),
        };
        let ema = Ema::new(&toy, EMA_DECAY, OFFICIAL_INIT_UPDATES);
        // official start: 0.999 (1 - exp(-10561 / 2000)) ≈ 0.9939
        let d0 = ema.decay_at(OFFICIAL_INIT_UPDATES + 1);
        assert!((d0 - 0.999 * (1.0 - (-10561.0f64 / 2000.0).exp())).abs() < 1e-15);
        assert!((d0 - 0.9939).abs() < 1e-4);
        assert!((ema.decay_at(1) - 0.999 * (1.0 - (-0.0005f64).exp())).abs() < 1e-15);
    }

    #[test]
    fn ema_tracks_weights_and_batchnorm_statistics() {
        let d = Device::flex().autodiff();
        let toy = Toy {
            fc: LinearConfig::new(2, 2).init(&d),
            bn: BatchNormConfig::new(2).init(&d),
        };
        let start = host_state(&toy);
        let mut ema = Ema::new(&toy, EMA_DECAY, 0);
        // a train-mode BN forward moves the running statistics
        let x = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0, 6.0], [2, 2]), &d);
        let _ = toy.bn.forward(x);
        // shift the weights by +1
        let shifted: HostState = start
            .iter()
            .map(|(k, v)| {
                let mut v = v.clone();
                if !crate::state::is_running_stat(k) {
                    v.data.iter_mut().for_each(|x| *x += 1.0);
                }
                (k.clone(), v)
            })
            .collect();
        let (toy, _) =
            crate::state::load_host(toy, &shifted, &d, |k| !crate::state::is_running_stat(k));
        let live = host_state(&toy);
        assert_ne!(live["bn.running_mean"], start["bn.running_mean"]);
        let dk = ema.update(&toy);
        assert_eq!(ema.updates, 1);
        let avg = ema.to_host();
        for (k, a) in &avg {
            for ((s, l), e) in start[k].data.iter().zip(&live[k].data).zip(&a.data) {
                let want = dk * f64::from(*s) + (1.0 - dk) * f64::from(*l);
                assert!((f64::from(*e) - want).abs() < 1e-6, "{k}: {e} vs {want}");
            }
        }
        // applying to a fresh module reproduces the averages, BN statistics included
        let fresh = Toy {
            fc: LinearConfig::new(2, 2).init(&d),
            bn: BatchNormConfig::new(2).init(&d),
        };
        let (fresh, report) = ema.apply_to(fresh);
        assert_eq!(report.applied, 6);
        assert_eq!(host_state(&fresh), avg);
    }
}
