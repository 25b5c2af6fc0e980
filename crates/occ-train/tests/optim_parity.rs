//! The optimizer recipe (official-spec.md §10) against PyTorch on a toy of two Linear layers,
//! one under `forecast_head`: `torch.optim.AdamW` with the forecaster group at 100x the base
//! learning rate, `clip_grad_norm_(5)`, mmcv's linear warmup, and MEGVIIEMAHook's EMA ramp,
//! over 20 steps on a fixed sequence of batches, with burn's autodiff computing the gradients.
//! The fixture comes from `.venv/bin/python tools/parity/export_fixtures.py optim`
//! (crates/occ-model/tests/fixtures/optim/README.md).
//!
//! Norms: the loss and the gradient norm of every step within 1e-4 relative (the bound
//! for the trajectory is 1e-3); parameters and EMA within 1e-4 of their largest magnitude.

use std::collections::BTreeMap;

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::tanh;
use occ_data::npz::NpyArray;
use occ_train::ema::Ema;
use occ_train::optim::{AdamW, AdamWConfig, LrSchedule, ParamGroupRule, clip_global_norm};
use occ_train::state::{HostState, gradients, host_state};

use crate::common::floats as values;

#[derive(Module, Debug)]
struct Toy {
    forecast_head: Linear,
    other: Linear,
}

fn arrays() -> BTreeMap<String, NpyArray> {
    crate::common::fixture_arrays("optim")
}

/// A PyTorch `[out, in]` Linear weight as burn's `[in, out]` rows.
fn transposed(a: &NpyArray) -> (Vec<f32>, [usize; 2]) {
    let [o, i] = [a.shape()[0], a.shape()[1]];
    let v = values(a);
    let t = (0..i * o).map(|k| v[(k % o) * i + k / o] as f32).collect();
    (t, [i, o])
}

/// The toy with the fixture's `prefix` parameters.
fn toy(io: &BTreeMap<String, NpyArray>, prefix: &str, device: &Device) -> Toy {
    let linear = |name: &str| {
        let (w, dims) = transposed(&io[&format!("{prefix}.{name}.weight")]);
        let b: Vec<f32> = values(&io[&format!("{prefix}.{name}.bias")])
            .into_iter()
            .map(|v| v as f32)
            .collect();
        let mut l = LinearConfig::new(dims[0], dims[1]).init(device);
        l.weight = Param::from_tensor(Tensor::from_data(TensorData::new(w, dims), device));
        l.bias = Some(Param::from_tensor(Tensor::from_data(
            TensorData::new(b.clone(), [b.len()]),
            device,
        )));
        l
    };
    Toy {
        forecast_head: linear("forecast_head"),
        other: linear("other"),
    }
}

/// Largest difference between two states, over the largest magnitude of `expected`.
fn state_rel(got: &HostState, expected: &HostState) -> f64 {
    let (mut worst, mut scale) = (0f64, 0f64);
    for (k, e) in expected {
        let g = &got[k];
        assert_eq!(g.dims, e.dims, "{k}");
        for (a, b) in g.data.iter().zip(&e.data) {
            worst = worst.max(f64::from(a - b).abs());
            scale = scale.max(f64::from(b.abs()));
        }
    }
    worst / scale
}

#[test]
fn adamw_groups_clip_warmup_and_ema_follow_pytorch_for_20_steps() {
    let io = arrays();
    let d = Device::flex().autodiff();
    let mut model = toy(&io, "init", &d);
    let mut opt = AdamW::new(AdamWConfig::OFFICIAL, vec![ParamGroupRule::forecast_head()]);
    let schedule = LrSchedule {
        base_lr: 1e-2,
        warmup_iters: 5,
        warmup_ratio: 0.001,
        step_epochs: Vec::new(),
        gamma: 0.1,
    };
    let mut ema = Ema::new(&model, 0.999, 10);
    // the comparisons below can fail: one step moves the parameters far beyond their bound
    let (init, after_one) = (
        host_state(&toy(&io, "init", &Device::flex())),
        host_state(&toy(&io, "step1", &Device::flex())),
    );
    assert!(state_rel(&init, &after_one) > 1e-3);
    let (xs, ys) = (&io["xs"], &io["ys"]);
    let (losses, norms) = (values(&io["losses"]), values(&io["grad_norms"]));
    let batch = |a: &NpyArray, k: usize| -> Tensor<2> {
        let [_, n, c] = [a.shape()[0], a.shape()[1], a.shape()[2]];
        let v: Vec<f32> = values(a)[k * n * c..(k + 1) * n * c]
            .iter()
            .map(|&x| x as f32)
            .collect();
        Tensor::from_data(TensorData::new(v, [n, c]), &d)
    };
    let (mut worst_loss, mut worst_norm) = (0f64, 0f64);
    for it in 0..20 {
        let lr = schedule.lr(it as u64, 0);
        let out = model
            .other
            .forward(tanh(model.forecast_head.forward(batch(xs, it))));
        let loss = (out - batch(ys, it)).powf_scalar(2.0).mean();
        let grads = loss.backward();
        let value = f64::from(loss.into_scalar::<f32>());
        let mut gmap = gradients(&model, &grads);
        assert_eq!(gmap.len(), 4);
        let norm = clip_global_norm(&mut gmap, 5.0);
        let (next, stats) = opt.step(model, &gmap, lr);
        assert_eq!(stats.updated, 4);
        model = next;
        ema.update(&model);
        let rel_loss = (value - losses[it]).abs() / losses[it];
        let rel_norm = (norm - norms[it]).abs() / norms[it];
        worst_loss = worst_loss.max(rel_loss);
        worst_norm = worst_norm.max(rel_norm);
        assert!(
            rel_loss <= 1e-4,
            "step {}: loss {value} vs {}",
            it + 1,
            losses[it]
        );
        assert!(
            rel_norm <= 1e-4,
            "step {}: grad norm {norm} vs {}",
            it + 1,
            norms[it]
        );
        let check = |prefix: &str, got: HostState| {
            let expected = host_state(&toy(&io, prefix, &Device::flex()));
            let rel = state_rel(&got, &expected);
            eprintln!("{prefix}: rel {rel:.2e}");
            assert!(rel <= 1e-4, "{prefix}: rel {rel:.3e}");
        };
        match it {
            0 => check("step1", host_state(&model)),
            2 => check("ema3", ema.to_host()),
            19 => check("step20", host_state(&model)),
            _ => {}
        }
    }
    eprintln!("20 steps: worst loss rel {worst_loss:.2e}, worst grad norm rel {worst_norm:.2e}");
    assert!(
        norms.iter().any(|&n| n > 5.0) && norms.iter().any(|&n| n < 5.0),
        "the clip acts on some steps only"
    );
}
