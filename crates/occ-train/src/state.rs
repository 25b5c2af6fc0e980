//! Every float state entry of a module (parameters and BatchNorm running statistics) by its
//! dotted path, read into flat tensors or host vectors and written back by path.
//!
//! This is the common currency of the optimizer state, the EMA and the checkpoints: burn's own
//! records are keyed by `ParamId`, which a freshly built model does not share (burn-notes.md §3,
//! §4), so resume through `ParamId` would need the ids saved and restored too. Paths are stable.
//!
//! BatchNorm running statistics are `RunningState`s whose latest update can still be pending on
//! the training thread; reading goes through [`Module::valid`], which flushes it (burn-core
//! `RunningState::sync`), so checkpoints and the EMA see the current value.

use std::collections::{BTreeMap, HashMap};

use burn::module::{ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use burn::tensor::Gradients;

pub use occ_model::common::RUNNING_STAT_NAMES;

/// True for a BatchNorm running statistic.
pub fn is_running_stat(path: &str) -> bool {
    path.rsplit('.')
        .next()
        .is_some_and(|last| RUNNING_STAT_NAMES.contains(&last))
}

/// One float entry, flattened.
#[derive(Debug, Clone)]
pub struct FloatEntry {
    /// Dotted path (`img_view_transformer.depth_net....weight`).
    pub path: String,
    /// Original shape.
    pub dims: Vec<usize>,
    /// Flattened value (inner backend, no autodiff graph).
    pub value: Tensor<1>,
    /// Whether the live parameter takes gradients (always false for running statistics).
    pub require_grad: bool,
}

/// A flat host tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct HostTensor {
    /// Shape.
    pub dims: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// Host copy of a set of entries, ordered by path.
pub type HostState = BTreeMap<String, HostTensor>;

#[derive(Default)]
struct PathStack(Vec<String>);

impl PathStack {
    fn push(&mut self, name: &str) {
        self.0.push(name.to_string());
    }
    fn pop(&mut self) {
        self.0.pop();
    }
    fn joined(&self) -> String {
        self.0.join(".")
    }
}

struct EntryCollector {
    path: PathStack,
    out: Vec<FloatEntry>,
    require_grad: HashMap<String, bool>,
}

impl ModuleVisitor for EntryCollector {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let path = self.path.joined();
        let t = param.val();
        let dims = t.dims().to_vec();
        let n = dims.iter().product::<usize>();
        let require_grad = self.require_grad.get(&path).copied().unwrap_or(false);
        self.out.push(FloatEntry {
            path,
            dims,
            value: t.inner().reshape([n]),
            require_grad,
        });
    }
}

struct RequireGradCollector {
    path: PathStack,
    out: HashMap<String, bool>,
}

impl ModuleVisitor for RequireGradCollector {
    fn enter_module(&mut self, name: &str, _: &str) {
        self.path.push(name);
    }
    fn exit_module(&mut self, _: &str, _: &str) {
        self.path.pop();
    }
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let path = self.path.joined();
        let rg = !is_running_stat(&path) && param.val().is_require_grad();
        self.out.insert(path, rg);
    }
}

/// Every float entry of `module` in visit order, with pending BatchNorm updates flushed.
/// Visiting also materialises lazily initialised parameters (in a deterministic order).
pub fn float_entries<M: Module>(module: &M) -> Vec<FloatEntry> {
    let mut rg = RequireGradCollector {
        path: PathStack::default(),
        out: HashMap::new(),
    };
    module.visit(&mut rg);
    let synced = module.valid();
    let mut c = EntryCollector {
        path: PathStack::default(),
        out: Vec::new(),
        require_grad: rg.out,
    };
    synced.visit(&mut c);
    c.out
}

/// Reads entries to the host.
///
/// # Panics
/// Never for float tensors (the element type is f32 on every backend used here).
pub fn to_host(entries: &[FloatEntry]) -> HostState {
    entries
        .iter()
        .map(|e| {
            let data = e.value.to_data().convert::<f32>();
            let data = data.as_slice::<f32>().expect("converted to f32").to_vec();
            (
                e.path.clone(),
                HostTensor {
                    dims: e.dims.clone(),
                    data,
                },
            )
        })
        .collect()
}

/// Host copy of every float entry of `module`.
pub fn host_state<M: Module>(module: &M) -> HostState {
    to_host(&float_entries(module))
}

/// Flat gradients of the parameters of `module` that have one, by path.
pub fn gradients<M: Module>(module: &M, grads: &Gradients) -> BTreeMap<String, Tensor<1>> {
    struct V<'a> {
        path: PathStack,
        grads: &'a Gradients,
        out: BTreeMap<String, Tensor<1>>,
    }
    impl ModuleVisitor for V<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name);
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = param.val().grad(self.grads) {
                let n = g.dims().iter().product::<usize>();
                self.out.insert(self.path.joined(), g.reshape([n]));
            }
        }
    }
    let mut v = V {
        path: PathStack::default(),
        grads,
        out: BTreeMap::new(),
    };
    module.visit(&mut v);
    v.out
}

/// Replaces entries of `module` by path with flat values (reshaped to the entry's shape,
/// autodiff flag preserved). Entries not in `values` are kept. Returns the module and the paths
/// of `values` that matched nothing, plus paths whose element count differs (not applied).
pub fn load_flat<M: Module>(module: M, values: &HashMap<String, Tensor<1>>) -> (M, LoadReport) {
    struct L<'a> {
        path: PathStack,
        values: &'a HashMap<String, Tensor<1>>,
        applied: Vec<String>,
        mismatched: Vec<String>,
    }
    impl ModuleMapper for L<'_> {
        fn enter_module(&mut self, name: &str, _: &str) {
            self.path.push(name);
        }
        fn exit_module(&mut self, _: &str, _: &str) {
            self.path.pop();
        }
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let path = self.path.joined();
            let Some(v) = self.values.get(&path) else {
                return param;
            };
            let (id, t, mapper) = param.consume();
            let dims = t.dims();
            if v.dims()[0] != dims.iter().product::<usize>() {
                self.mismatched.push(path);
                return Param::from_mapped_value(id, t, mapper);
            }
            let req = t.is_require_grad();
            let device = t.device();
            // `from_inner` makes an autodiff tensor: only for autodiff parameters. A model built
            // for inference must stay off autodiff, or BatchNorm would take its training path
            // (batch statistics, running-stat updates) in every forward.
            let mut new: Tensor<D> = if device.is_autodiff() {
                Tensor::from_inner(v.clone().inner().to_device(&device).reshape(dims))
            } else {
                v.clone().to_device(&device).reshape(dims)
            };
            if req {
                new = new.require_grad();
            }
            self.applied.push(path);
            Param::from_mapped_value(id, new, mapper)
        }
    }
    // flush pending BatchNorm updates so that they cannot overwrite the loaded values later
    let _ = module.valid();
    let mut l = L {
        path: PathStack::default(),
        values,
        applied: Vec::new(),
        mismatched: Vec::new(),
    };
    let module = module.map(&mut l);
    let applied: std::collections::HashSet<&String> = l.applied.iter().collect();
    let unused = values
        .keys()
        .filter(|k| !applied.contains(k) && !l.mismatched.contains(k))
        .cloned()
        .collect();
    (
        module,
        LoadReport {
            applied: l.applied.len(),
            unused,
            mismatched: l.mismatched,
        },
    )
}

/// Outcome of [`load_flat`] / [`load_host`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Entries written.
    pub applied: usize,
    /// Given paths that the module does not have.
    pub unused: Vec<String>,
    /// Paths whose element count differs (left unchanged).
    pub mismatched: Vec<String>,
}

/// Uploads a host state (optionally filtered) to `device`.
pub fn upload(
    state: &HostState,
    device: &Device,
    keep: impl Fn(&str) -> bool,
) -> HashMap<String, Tensor<1>> {
    state
        .iter()
        .filter(|(k, _)| keep(k))
        .map(|(k, v)| {
            let t = Tensor::<1>::from_data(TensorData::new(v.data.clone(), [v.data.len()]), device);
            (k.clone(), t)
        })
        .collect()
}

/// [`load_flat`] from a host state, keeping only paths accepted by `keep`.
pub fn load_host<M: Module>(
    module: M,
    state: &HostState,
    device: &Device,
    keep: impl Fn(&str) -> bool,
) -> (M, LoadReport) {
    let values = upload(state, device, keep);
    load_flat(module, &values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};

    #[test]
    fn loading_onto_an_inference_device_keeps_the_module_off_autodiff() {
        let d = Device::flex();
        let toy = Toy {
            fc: LinearConfig::new(3, 2).init(&d),
            bn: BatchNormConfig::new(2).init(&d),
        };
        let host = host_state(&toy);
        let (toy, report) = load_host(toy, &host, &d, |_| true);
        assert_eq!(report.applied, 6);
        assert!(!toy.fc.weight.val().device().is_autodiff());
        // BatchNorm stays in inference mode: two forwards agree and the stats do not move
        let x = Tensor::<2>::from_data([[1.0f32, 2.0], [3.0, -4.0], [0.5, 7.0]], &d);
        let mean0 = toy.bn.running_mean.value().into_data();
        let a = toy.bn.forward(x.clone());
        let b = toy.bn.forward(x);
        assert!(!a.device().is_autodiff());
        assert_eq!(a.into_data(), b.into_data());
        assert_eq!(toy.bn.running_mean.value().into_data(), mean0);
    }

    #[derive(Module, Debug)]
    struct Toy {
        fc: Linear,
        bn: BatchNorm,
    }

    #[test]
    fn entries_cover_weights_and_running_stats_and_round_trip() {
        let d = Device::flex().autodiff();
        let toy = Toy {
            fc: LinearConfig::new(3, 2).init(&d),
            bn: BatchNormConfig::new(2).init(&d),
        };
        let host = host_state(&toy);
        let keys: Vec<&str> = host.keys().map(String::as_str).collect();
        assert_eq!(
            keys,
            [
                "bn.beta",
                "bn.gamma",
                "bn.running_mean",
                "bn.running_var",
                "fc.bias",
                "fc.weight"
            ]
        );
        let entries = float_entries(&toy);
        assert!(
            entries
                .iter()
                .all(|e| e.require_grad != is_running_stat(&e.path))
        );
        let mut changed = host.clone();
        for v in changed.values_mut() {
            v.data.iter_mut().for_each(|x| *x += 1.5);
        }
        let (toy, report) = load_host(toy, &changed, &d, |_| true);
        assert_eq!(report.applied, 6);
        assert_eq!(host_state(&toy), changed);
        // the autodiff flag survives
        assert!(toy.fc.weight.val().is_require_grad());
    }
}
