//! The training losses (`occ_train::losses`, official-spec.md §4) and their backward passes
//! against PyTorch on seeded tensors: both Future-State-Alignment variants, the occupancy
//! cross-entropy, the depth targets and the depth BCE, each with the gradient of the loss with
//! respect to its input (burn autodiff vs autograd). The fixture comes from
//! `.venv/bin/python tools/parity/export_fixtures.py losses`
//! (crates/occ-model/tests/fixtures/losses/README.md).
//!
//! Norms: a loss value within 1e-5 relative; a gradient within 1e-4 of its largest magnitude
//! (max |a - b| / max |b|).

use std::collections::BTreeMap;

use burn::prelude::*;
use occ_data::npz::NpyArray;
use occ_train::losses::{
    DepthBinning, FsaVariant, depth_bce, depth_targets, fsa_layer_loss, occupancy_ce,
};

struct Io(BTreeMap<String, NpyArray>);

impl Io {
    fn open() -> Self {
        Self(crate::common::fixture_arrays("losses"))
    }

    fn values(&self, key: &str) -> (Vec<usize>, Vec<f32>) {
        let a = &self.0[key];
        let v = crate::common::floats(a)
            .into_iter()
            .map(|x| x as f32)
            .collect();
        (a.shape().to_vec(), v)
    }

    fn scalar(&self, key: &str) -> f64 {
        f64::from(self.values(key).1[0])
    }

    fn tensor<const D: usize>(&self, key: &str, device: &Device) -> Tensor<D> {
        let (shape, v) = self.values(key);
        Tensor::from_data(TensorData::new(v, shape), device)
    }
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("f32")
}

fn assert_loss(label: &str, got: Tensor<1>, expected: f64) {
    let got = f64::from(values(got)[0]);
    let rel = (got - expected).abs() / expected.abs().max(1e-12);
    eprintln!("{label}: {got:.8} vs {expected:.8} (rel {rel:.2e})");
    assert!(rel <= 1e-5, "{label}: {got} vs {expected} (rel {rel:.3e})");
}

fn assert_grad(label: &str, got: Vec<f32>, expected: &[f32]) {
    assert_eq!(got.len(), expected.len(), "{label}: size");
    let scale = expected.iter().fold(0f32, |m, v| m.max(v.abs()));
    let worst = got
        .iter()
        .zip(expected)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    let rel = worst / scale.max(1e-30);
    eprintln!("{label} gradient: max |diff| {worst:.2e} of max |g| {scale:.2e} (rel {rel:.2e})");
    assert!(scale > 0.0, "{label}: the reference gradient is zero");
    assert!(rel <= 1e-4, "{label} gradient: rel {rel:.3e}");
}

#[test]
fn losses_and_their_gradients_match_pytorch() {
    let io = Io::open();
    let d = Device::flex().autodiff();

    // FSA of one layer, both variants
    let target = io.tensor::<5>("target", &d);
    for (variant, key) in [
        (FsaVariant::Official, "fsa_official"),
        (FsaVariant::Paper, "fsa_paper"),
    ] {
        let pred = io.tensor::<5>("pred", &d).require_grad();
        let loss = fsa_layer_loss(pred.clone(), target.clone(), variant);
        let grads = loss.backward();
        let g = values(pred.grad(&grads).expect("grad"));
        assert_loss(key, loss, io.scalar(key));
        assert_grad(key, g, &io.values(&format!("{key}_grad")).1);
    }

    // occupancy CE over every voxel
    let logits = io.tensor::<5>("logits", &d).require_grad();
    let (shape, labels) = io.values("labels");
    let labels = Tensor::<4, Int>::from_data(
        TensorData::new(
            labels.iter().map(|&v| v as i64).collect::<Vec<_>>(),
            [shape[0], shape[1], shape[2], shape[3]],
        ),
        &d,
    );
    let loss = occupancy_ce(logits.clone(), labels);
    let grads = loss.backward();
    let g = values(logits.grad(&grads).expect("grad"));
    assert_loss("ce", loss, io.scalar("ce"));
    assert_grad("ce", g, &io.values("ce_grad").1);

    // depth targets (patch minimum, bins) and the BCE on softmax probabilities
    let (dshape, depth) = io.values("depth");
    let (m, h, w) = (dshape[0], dshape[1], dshape[2]);
    let bins = DepthBinning {
        start_m: 1.0,
        step_m: 0.5,
        num_bins: 12,
        downsample: 4,
    };
    let (one_hot, fg) = depth_targets(&depth, m, h, w, bins);
    assert_eq!(one_hot, io.values("depth_one_hot").1, "one-hot targets");
    assert_eq!(fg, io.values("depth_fg").1, "foreground patches");
    assert!(fg.contains(&1.0) && fg.contains(&0.0));
    let (hp, wp) = (h / 4, w / 4);
    let depth_logits = io.tensor::<4>("depth_logits", &d).require_grad();
    let prob = burn::tensor::activation::softmax(depth_logits.clone(), 1);
    let loss = depth_bce(
        prob,
        Tensor::from_data(TensorData::new(one_hot, [m, hp, wp, 12]), &d),
        Tensor::from_data(TensorData::new(fg, [m, hp, wp]), &d),
    );
    let grads = loss.backward();
    let g = values(depth_logits.grad(&grads).expect("grad"));
    assert_loss("bce", loss, io.scalar("bce"));
    assert_grad("bce", g, &io.values("bce_grad").1);
}
