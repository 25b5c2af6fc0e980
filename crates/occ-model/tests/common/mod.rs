//! Shared helpers of the parity tests: fixture reading (`.npz` written by
//! `tools/parity/export_fixtures.py`), strict weight loading and the fp32 comparison.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::PathBuf;

use burn::module::Module;
use burn::prelude::*;
use occ_data::npz::{Dtype, NpyArray, read_npz};
use occ_model::import::{KeyRule, RawTensor, TensorMap, load_strict};
use occ_model::tolerance::ErrorBudget;

/// Directory of one fixture case.
pub fn fixture_dir(case: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(case)
}

/// The array as f32 values (f32, f64 and integer dtypes).
fn as_f32(a: &NpyArray) -> Vec<f32> {
    match a.dtype() {
        Dtype::F32 => a.to_f32_vec().expect("f32"),
        Dtype::F64 => a
            .to_f64_vec()
            .expect("f64")
            .iter()
            .map(|&v| v as f32)
            .collect(),
        Dtype::I64 => a
            .to_i64_vec()
            .expect("i64")
            .iter()
            .map(|&v| v as f32)
            .collect(),
        other => panic!("unsupported fixture dtype {other:?}"),
    }
}

/// `weights.npz` of a case as an official-key tensor map.
pub fn weights(case: &str) -> TensorMap {
    let path = fixture_dir(case).join("weights.npz");
    read_npz(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_iter()
        .map(|(k, a)| (k, RawTensor::new(a.shape().to_vec(), as_f32(&a))))
        .collect()
}

/// Loads `tensors` into `module` or panics with the complete mismatch report.
pub fn load_map<M: Module>(module: M, tensors: &TensorMap, rules: &[KeyRule]) -> M {
    match load_strict(module, tensors, rules) {
        Ok((m, report)) => {
            assert!(report.applied > 0, "nothing applied");
            m
        }
        Err(e) => panic!("strict import failed:\n{e}"),
    }
}

/// Loads a case's `weights.npz` into `module`.
pub fn load<M: Module>(module: M, case: &str, rules: &[KeyRule]) -> M {
    load_map(module, &weights(case), rules)
}

/// The `io.npz` arrays of a case.
pub struct Io {
    case: String,
    arrays: BTreeMap<String, NpyArray>,
}

impl Io {
    /// Opens `io.npz` of `case`.
    pub fn open(case: &str) -> Self {
        let path = fixture_dir(case).join("io.npz");
        let arrays = read_npz(&path)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
            .into_iter()
            .collect();
        Self {
            case: case.to_string(),
            arrays,
        }
    }

    /// An array as stored.
    pub fn raw(&self, key: &str) -> &NpyArray {
        self.arrays
            .get(key)
            .unwrap_or_else(|| panic!("{}/io.npz: no array {key:?}", self.case))
    }

    /// An array as a rank-`D` f32 tensor.
    pub fn tensor<const D: usize>(&self, key: &str, device: &Device) -> Tensor<D> {
        let a = self.raw(key);
        assert_eq!(a.shape().len(), D, "{key}: rank {:?}", a.shape());
        Tensor::from_data(TensorData::new(as_f32(a), a.shape().to_vec()), device)
    }

    /// An array as f64 values with its shape.
    pub fn f64s(&self, key: &str) -> (Vec<usize>, Vec<f64>) {
        let a = self.raw(key);
        let v = match a.dtype() {
            Dtype::F64 => a.to_f64_vec().expect("f64"),
            _ => as_f32(a).iter().map(|&v| v as f64).collect(),
        };
        (a.shape().to_vec(), v)
    }

    /// `[.., 3, 3]` matrices (row-major) in order.
    pub fn mat3s(&self, key: &str) -> Vec<[[f64; 3]; 3]> {
        let (_, v) = self.f64s(key);
        v.chunks_exact(9)
            .map(|c| std::array::from_fn(|r| std::array::from_fn(|k| c[r * 3 + k])))
            .collect()
    }

    /// `[.., 4, 4]` matrices (row-major) in order.
    pub fn mat4s(&self, key: &str) -> Vec<[[f64; 4]; 4]> {
        let (_, v) = self.f64s(key);
        v.chunks_exact(16)
            .map(|c| std::array::from_fn(|r| std::array::from_fn(|k| c[r * 4 + k])))
            .collect()
    }

    /// `[.., 3]` vectors in order.
    pub fn vec3s(&self, key: &str) -> Vec<[f64; 3]> {
        let (_, v) = self.f64s(key);
        v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
    }
}

/// Asserts parity with a PyTorch fixture: both are f32 evaluations of one computation, so they
/// differ by at most twice its error budget (`occ_model::tolerance`: the reduction lengths of
/// every weight tensor, norm-wise against `max |expected|`), whatever order either summed in.
/// Prints and returns the relative error.
pub fn assert_close<const D: usize>(
    name: &str,
    got: Tensor<D>,
    expected: Tensor<D>,
    budget: &ErrorBudget,
) -> f64 {
    occ_model::tolerance::assert_two_f32_paths_agree(name, got, expected, budget)
}
