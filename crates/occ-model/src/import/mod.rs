//! Strict import of official (PyTorch / mmcv) state dicts into the burn modules.
//!
//! The checkpoint is first read into a format-neutral [`TensorMap`] (official key -> shape + f32
//! data; the parity tests fill it from `.npz` fixtures, `forecastocc import` from the `.pth`
//! container). [`load_strict`] then
//! 1. rewrites every official key with a per-part table of [`KeyRule`]s (first match wins; see
//!    the tables in the submodules) and the generic PyTorch attention split: `in_proj_weight`
//!    `[3c, c]` / `in_proj_bias` `[3c]` -> `query` / `key` / `value` rows `0..c`, `c..2c`, `2c..3c`
//!    (burn-notes.md §4), `out_proj` -> `output`;
//! 2. walks the burn module and names each parameter the way PyTorch would: enum variants dropped
//!    (`layers.1.Blocks.0` -> `layers.1.0`, `deblocks.0.layer.Down` -> `deblocks.0.layer`), norm
//!    `gamma` / `beta` -> `weight` / `bias`;
//! 3. assigns the tensors, transposing `Linear` weights (PyTorch `[out, in]`, burn `[in, out]`) and
//!    accepting a PyTorch 0-d scalar for a burn `[1]` parameter (`scale_factor`);
//! 4. fails with the complete lists of missing, unused and mis-shaped tensors. Only
//!    `num_batches_tracked` entries may stay unused (burn's BatchNorm has no such buffer).
//!
//! [`pth`] reads `torch.save` files (mmcv / EMA containers, bare state dicts) into a
//! [`TensorMap`] and writes the imported model as a burnpack record; [`timm`] maps timm's
//! `tf_efficientnet_b3` ImageNet weights onto the backbone.
//!
//! Spec: official-spec.md §12 (key layout); STYLE.md §2.8 / sketch S3 (strictness).

pub mod backbone;
pub mod forecast;
pub mod head;
pub mod neck;
pub mod pth;
pub mod timm;
pub mod view;
pub mod voxel;

use std::collections::{BTreeMap, BTreeSet};

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;

/// Keys that may be left unused (BatchNorm step counters; burn has no such buffer).
pub const IGNORED_SUFFIXES: [&str; 1] = ["num_batches_tracked"];

/// One checkpoint tensor: row-major data and its PyTorch shape (`[]` for 0-d scalars).
#[derive(Debug, Clone, PartialEq)]
pub struct RawTensor {
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Row-major values (integer buffers such as `num_batches_tracked` cast to f32).
    pub data: Vec<f32>,
}

impl RawTensor {
    /// A tensor; panics when `data` does not fill `shape` (a programmer error).
    pub fn new(shape: Vec<usize>, data: Vec<f32>) -> Self {
        assert_eq!(
            shape.iter().product::<usize>(),
            data.len(),
            "RawTensor: {} values for shape {shape:?}",
            data.len()
        );
        Self { shape, data }
    }

    /// Rows `start..start + len` of the first axis.
    fn rows(&self, start: usize, len: usize) -> Self {
        let row: usize = self.shape[1..].iter().product();
        let mut shape = self.shape.clone();
        shape[0] = len;
        let data = if self.data.is_empty() {
            Vec::new()
        } else {
            self.data[start * row..(start + len) * row].to_vec()
        };
        Self { shape, data }
    }

    /// A shape without values, for [`check_layout`].
    pub fn shape_only(shape: Vec<usize>) -> Self {
        Self {
            shape,
            data: Vec::new(),
        }
    }
}

/// Official key -> tensor.
pub type TensorMap = BTreeMap<String, RawTensor>;

/// The entries of `map` under `prefix` (`"img_neck."`), with the prefix removed.
pub fn sub_map(map: &TensorMap, prefix: &str) -> TensorMap {
    map.iter()
        .filter_map(|(k, v)| k.strip_prefix(prefix).map(|s| (s.to_string(), v.clone())))
        .collect()
}

/// A key rewrite: dotted segments, `*` matches one segment, `$1`.. in `to` insert the captures.
/// Rules match a key's leading segments; the first matching rule of a table is applied.
pub type KeyRule = (&'static str, &'static str);

/// Why an import failed. Every list is complete.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImportError {
    /// Burn parameters without a checkpoint tensor (burn paths, PyTorch-style in parentheses).
    pub missing: Vec<String>,
    /// Official checkpoint keys that no parameter consumed.
    pub unused: Vec<String>,
    /// `official key: expected vs found` shape mismatches.
    pub shape_mismatch: Vec<String>,
    /// Official keys that a rule could not convert (e.g. an `in_proj_weight` not divisible by 3).
    pub malformed: Vec<String>,
}

impl std::fmt::Display for ImportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "checkpoint does not fit the model: {} missing, {} unused, {} mis-shaped, {} malformed",
            self.missing.len(),
            self.unused.len(),
            self.shape_mismatch.len(),
            self.malformed.len()
        )?;
        for (title, list) in [
            ("missing", &self.missing),
            ("unused", &self.unused),
            ("mis-shaped", &self.shape_mismatch),
            ("malformed", &self.malformed),
        ] {
            for item in list {
                writeln!(f, "  {title}: {item}")?;
            }
        }
        Ok(())
    }
}

impl std::error::Error for ImportError {}

/// What a successful import did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ImportReport {
    /// Parameters (incl. BN running statistics) assigned.
    pub applied: usize,
    /// Checkpoint entries ignored on purpose (`num_batches_tracked`).
    pub ignored: usize,
}

fn match_rule(key: &str, rule: &KeyRule) -> Option<String> {
    let segs: Vec<&str> = key.split('.').collect();
    let pat: Vec<&str> = rule.0.split('.').collect();
    if pat.len() > segs.len() {
        return None;
    }
    let mut caps = Vec::new();
    for (p, s) in pat.iter().zip(&segs) {
        if *p == "*" {
            caps.push(*s);
        } else if p != s {
            return None;
        }
    }
    let mut head = rule.1.to_string();
    // replace from the highest index so `$1` does not clobber `$10`
    for (i, c) in caps.iter().enumerate().rev() {
        head = head.replace(&format!("${}", i + 1), c);
    }
    let rest = &segs[pat.len()..];
    Some(if rest.is_empty() {
        head
    } else {
        format!("{head}.{}", rest.join("."))
    })
}

/// Applies the first matching rule of `rules` to `key` (unchanged when none matches).
pub fn rewrite_key(key: &str, rules: &[KeyRule]) -> String {
    rules
        .iter()
        .find_map(|r| match_rule(key, r))
        .unwrap_or_else(|| key.to_string())
}

/// A converted tensor and the official key it came from.
struct Source {
    tensor: RawTensor,
    official: String,
}

/// Official map -> PyTorch-style burn names (step 1 of the module docs).
fn convert(
    tensors: &TensorMap,
    rules: &[KeyRule],
    malformed: &mut Vec<String>,
    ignored: &mut usize,
) -> BTreeMap<String, Source> {
    let mut out = BTreeMap::new();
    for (key, t) in tensors {
        if IGNORED_SUFFIXES.iter().any(|s| key.ends_with(s)) {
            *ignored += 1;
            continue;
        }
        let k = rewrite_key(key, rules);
        let split = [("in_proj_weight", "weight"), ("in_proj_bias", "bias")]
            .iter()
            .find_map(|(packed, kind)| k.strip_suffix(packed).map(|base| (base, *kind)));
        if let Some((base, kind)) = split {
            if t.shape.is_empty() || t.shape[0] % 3 != 0 {
                malformed.push(format!("{key}: packed attention tensor {:?}", t.shape));
                continue;
            }
            let c = t.shape[0] / 3;
            for (i, name) in ["query", "key", "value"].iter().enumerate() {
                out.insert(
                    format!("{base}{name}.{kind}"),
                    Source {
                        tensor: t.rows(i * c, c),
                        official: key.clone(),
                    },
                );
            }
            continue;
        }
        let k = k.replace(".out_proj.", ".output.");
        out.insert(
            k,
            Source {
                tensor: t.clone(),
                official: key.clone(),
            },
        );
    }
    out
}

struct Assigner<'a> {
    sources: &'a BTreeMap<String, Source>,
    path: Vec<(String, String)>,
    used: BTreeSet<String>,
    missing: Vec<String>,
    shape_mismatch: Vec<String>,
    applied: usize,
}

/// PyTorch-style name of a parameter at `path` (`(field, container type)` pairs), and whether it
/// is a `Linear` weight (stored transposed in burn).
fn torch_key(path: &[(String, String)]) -> (String, bool) {
    {
        let mut segs = Vec::with_capacity(path.len());
        let last = path.len().saturating_sub(1);
        let mut linear_weight = false;
        for (i, (name, container)) in path.iter().enumerate() {
            if container.starts_with("Enum:") {
                continue;
            }
            let is_norm = matches!(
                container.as_str(),
                "Struct:BatchNorm" | "Struct:LayerNorm" | "Struct:GroupNorm"
            );
            let seg = match (i == last && is_norm, name.as_str()) {
                (true, "gamma") => "weight",
                (true, "beta") => "bias",
                _ => name.as_str(),
            };
            if i == last && container == "Struct:Linear" && name == "weight" {
                linear_weight = true;
            }
            segs.push(seg);
        }
        (segs.join("."), linear_weight)
    }
}

impl ModuleMapper for Assigner<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path
            .push((name.to_string(), container_type.to_string()));
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (key, linear_weight) = torch_key(&self.path);
        let burn_path: Vec<&str> = self.path.iter().map(|(n, _)| n.as_str()).collect();
        let burn_path = burn_path.join(".");
        let Some(src) = self.sources.get(&key) else {
            self.missing.push(format!("{burn_path} ({key})"));
            return param;
        };
        self.used.insert(key.clone());
        let old = param.val();
        let dims = old.dims();
        let t = &src.tensor;
        let data = if linear_weight && D == 2 && t.shape == [dims[1], dims[0]] {
            // PyTorch [out, in] -> burn [in, out]
            let (o, i) = (t.shape[0], t.shape[1]);
            let mut v = vec![0.0f32; o * i];
            for r in 0..o {
                for c in 0..i {
                    v[c * o + r] = t.data[r * i + c];
                }
            }
            v
        } else if !linear_weight
            && (t.shape.as_slice() == dims.as_slice() || (t.shape.is_empty() && dims == [1; D]))
        {
            t.data.clone()
        } else {
            let expected: Vec<usize> = if linear_weight {
                vec![dims[1], dims[0]]
            } else {
                dims.to_vec()
            };
            self.shape_mismatch.push(format!(
                "{}: model expects {expected:?} (burn {burn_path}), checkpoint has {:?}",
                src.official, t.shape
            ));
            return param;
        };
        let device = old.device();
        let require_grad = old.is_require_grad();
        let new = Tensor::<D>::from_data(TensorData::new(data, dims), &device)
            .set_require_grad(require_grad);
        self.applied += 1;
        param.map(|_| new)
    }
}

/// Loads `tensors` (official keys relative to the module, e.g. without `img_neck.`) into
/// `module`, rewriting keys with `rules`. Fails unless every parameter is filled and every
/// checkpoint tensor except `num_batches_tracked` is used.
pub fn load_strict<M: Module>(
    module: M,
    tensors: &TensorMap,
    rules: &[KeyRule],
) -> Result<(M, ImportReport), ImportError> {
    let mut malformed = Vec::new();
    let mut ignored = 0;
    let sources = convert(tensors, rules, &mut malformed, &mut ignored);
    let mut assigner = Assigner {
        sources: &sources,
        path: Vec::new(),
        used: BTreeSet::new(),
        missing: Vec::new(),
        shape_mismatch: Vec::new(),
        applied: 0,
    };
    let module = module.map(&mut assigner);
    let unused = unused_keys(&sources, &assigner.used);
    if assigner.missing.is_empty()
        && unused.is_empty()
        && assigner.shape_mismatch.is_empty()
        && malformed.is_empty()
    {
        Ok((
            module,
            ImportReport {
                applied: assigner.applied,
                ignored,
            },
        ))
    } else {
        Err(ImportError {
            missing: assigner.missing,
            unused,
            shape_mismatch: assigner.shape_mismatch,
            malformed,
        })
    }
}

struct LayoutChecker<'a> {
    sources: &'a BTreeMap<String, Source>,
    path: Vec<(String, String)>,
    used: BTreeSet<String>,
    missing: Vec<String>,
    shape_mismatch: Vec<String>,
    checked: usize,
}

impl ModuleVisitor for LayoutChecker<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path
            .push((name.to_string(), container_type.to_string()));
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let (key, linear_weight) = torch_key(&self.path);
        let burn_path: Vec<&str> = self.path.iter().map(|(n, _)| n.as_str()).collect();
        let burn_path = burn_path.join(".");
        let Some(src) = self.sources.get(&key) else {
            self.missing.push(format!("{burn_path} ({key})"));
            return;
        };
        self.used.insert(key);
        let shape = param.lazy_shape();
        let dims: Vec<usize> = shape.iter().copied().collect();
        let expected: Vec<usize> = if linear_weight && D == 2 {
            vec![dims[1], dims[0]]
        } else {
            dims.clone()
        };
        let t = &src.tensor.shape;
        if *t == expected || (t.is_empty() && dims == [1]) {
            self.checked += 1;
        } else {
            self.shape_mismatch.push(format!(
                "{}: model expects {expected:?} (burn {burn_path}), checkpoint has {t:?}",
                src.official
            ));
        }
    }
}

/// Checks, without touching any values (lazy parameters stay uninitialised), that a state dict
/// with these keys and shapes would import strictly into `module`: the same rules and error
/// lists as [`load_strict`]. Returns the number of parameters that would be assigned.
pub fn check_layout<M: Module>(
    module: &M,
    shapes: &BTreeMap<String, Vec<usize>>,
    rules: &[KeyRule],
) -> Result<usize, ImportError> {
    let tensors: TensorMap = shapes
        .iter()
        .map(|(k, s)| (k.clone(), RawTensor::shape_only(s.clone())))
        .collect();
    let mut malformed = Vec::new();
    let mut ignored = 0;
    let sources = convert(&tensors, rules, &mut malformed, &mut ignored);
    let mut checker = LayoutChecker {
        sources: &sources,
        path: Vec::new(),
        used: BTreeSet::new(),
        missing: Vec::new(),
        shape_mismatch: Vec::new(),
        checked: 0,
    };
    module.visit(&mut checker);
    let unused = unused_keys(&sources, &checker.used);
    if checker.missing.is_empty()
        && unused.is_empty()
        && checker.shape_mismatch.is_empty()
        && malformed.is_empty()
    {
        Ok(checker.checked)
    } else {
        Err(ImportError {
            missing: checker.missing,
            unused,
            shape_mismatch: checker.shape_mismatch,
            malformed,
        })
    }
}

fn unused_keys(sources: &BTreeMap<String, Source>, used: &BTreeSet<String>) -> Vec<String> {
    let mut unused: Vec<String> = sources
        .iter()
        .filter(|(k, _)| !used.contains(*k))
        .map(|(k, s)| {
            if *k == s.official {
                k.clone()
            } else {
                format!("{} (as {k})", s.official)
            }
        })
        .collect();
    unused.dedup();
    unused
}

/// Like [`check_layout`] for a whole official detector state dict (part prefixes).
pub fn check_official_layout<M: Module>(
    module: &M,
    shapes: &BTreeMap<String, Vec<usize>>,
) -> Result<usize, ImportError> {
    let tensors: TensorMap = shapes
        .iter()
        .map(|(k, s)| (k.clone(), RawTensor::shape_only(s.clone())))
        .collect();
    let rewritten: BTreeMap<String, Vec<usize>> = rewrite_official(&tensors)
        .into_iter()
        .map(|(k, t)| (k, t.shape))
        .collect();
    check_layout(module, &rewritten, &[])
}

/// One part of the composed model: official prefix and its rule table.
pub type Part = (&'static str, &'static [KeyRule]);

/// The official detector's parts (official-spec.md §12), in state-dict order.
pub const OFFICIAL_PARTS: [Part; 9] = [
    ("img_backbone.", backbone::EFFICIENTNET_KEYS),
    ("img_neck.", neck::SECOND_FPN_KEYS),
    ("forecast_head.", forecast::FORECASTING_MODULE_KEYS),
    ("img_view_transformer.", view::VIEW_TRANSFORMER_KEYS),
    ("pre_process_net.", voxel::RESNET3D_KEYS),
    ("img_bev_encoder_backbone.", voxel::RESNET3D_KEYS),
    ("img_bev_encoder_neck.", voxel::FPN3D_KEYS),
    ("final_conv.", head::FINAL_CONV_KEYS),
    ("predicter.", head::PREDICTER_KEYS),
];

/// Rewrites the official keys of a whole-detector state dict with the per-part tables (keys of
/// unknown prefixes are kept and will be reported as unused).
pub fn rewrite_official(tensors: &TensorMap) -> TensorMap {
    tensors
        .iter()
        .map(|(k, v)| {
            let key = OFFICIAL_PARTS
                .iter()
                .find_map(|(prefix, rules)| {
                    k.strip_prefix(prefix)
                        .map(|rest| format!("{prefix}{}", rewrite_key(rest, rules)))
                })
                .unwrap_or_else(|| k.clone());
            (key, v.clone())
        })
        .collect()
}

/// Loads a whole official detector state dict (keys with part prefixes, no `module.`) into the
/// composed model (or any module whose field names are the official prefixes).
pub fn load_official<M: Module>(
    module: M,
    tensors: &TensorMap,
) -> Result<(M, ImportReport), ImportError> {
    load_strict(module, &rewrite_official(tensors), &[])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rules_capture_and_keep_the_tail() {
        let rules: &[KeyRule] = &[("deblocks.*.0", "deblocks.$1.layer"), ("a.*.*", "b.$2.$1")];
        assert_eq!(
            rewrite_key("deblocks.3.0.weight", rules),
            "deblocks.3.layer.weight"
        );
        assert_eq!(rewrite_key("a.x.y.z", rules), "b.y.x.z");
        assert_eq!(rewrite_key("deblocks.3.1.bias", rules), "deblocks.3.1.bias");
    }

    #[test]
    fn missing_unused_and_shape_errors_are_listed() {
        use burn::nn::LinearConfig;
        let d = Device::flex();
        let lin = LinearConfig::new(3, 2).init(&d);
        let mut map = TensorMap::new();
        map.insert("weight".into(), RawTensor::new(vec![3, 2], vec![0.0; 6]));
        map.insert("extra".into(), RawTensor::new(vec![1], vec![0.0]));
        map.insert(
            "bn.num_batches_tracked".into(),
            RawTensor::new(vec![], vec![3.0]),
        );
        let err = load_strict(lin, &map, &[]).expect_err("must fail");
        assert_eq!(err.missing, vec!["bias (bias)".to_string()]);
        assert_eq!(err.unused, vec!["extra".to_string()]);
        assert_eq!(err.shape_mismatch.len(), 1, "{err}");
    }

    #[test]
    fn linear_weights_are_transposed() {
        use burn::nn::LinearConfig;
        let d = Device::flex();
        let lin = LinearConfig::new(3, 2).init(&d);
        let mut map = TensorMap::new();
        // torch [out=2, in=3]
        map.insert(
            "weight".into(),
            RawTensor::new(vec![2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
        );
        map.insert("bias".into(), RawTensor::new(vec![2], vec![0.5, -0.5]));
        let (lin, report) = load_strict(lin, &map, &[]).expect("loads");
        assert_eq!(report.applied, 2);
        let y = lin.forward(Tensor::<2>::from_data(
            TensorData::new(vec![1.0f32, 0.0, -1.0], [1, 3]),
            &d,
        ));
        let v: Vec<f32> = y.into_data().try_into_vec().expect("f32");
        assert_eq!(v, vec![1.0 - 3.0 + 0.5, 4.0 - 6.0 - 0.5]);
    }
}
