//! Where PDCast (reconstructed)'s forward spends its time at the official size (6 cameras,
//! 16x44 maps, width 256): `cargo run --release -p occ-model --example pdcast_profile`.
use std::time::Instant;

use burn::prelude::*;
use burn::tensor::Distribution;
use occ_model::forecast::PdcastConfig;

fn main() {
    let d = Device::flex();
    let m = PdcastConfig::new().init(&d);
    let past = Tensor::<5>::random([1, 18, 256, 16, 44], Distribution::Default, &d);
    let cur = Tensor::<5>::random([1, 6, 256, 16, 44], Distribution::Default, &d);
    for _ in 0..2 {
        let t = Instant::now();
        let out = m.forward(past.clone(), cur.clone());
        let _ = out.futures.into_data();
        eprintln!("forward {:.2} s", t.elapsed().as_secs_f64());
    }
    // pieces: a [6*21*... ] batched matmul and a LayerNorm of the token size
    let q = Tensor::<4>::random([126, 8, 49, 32], Distribution::Default, &d);
    let k = Tensor::<4>::random([126, 8, 32, 49], Distribution::Default, &d);
    let t = Instant::now();
    for _ in 0..18 {
        let _ = q.clone().matmul(k.clone()).into_data();
    }
    eprintln!(
        "18 x QK^T (126 x 8 x 49x32x49): {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let s = Tensor::<4>::random([126, 8, 49, 49], Distribution::Default, &d);
    let t = Instant::now();
    for _ in 0..18 {
        let _ = burn::tensor::activation::softmax(s.clone(), 3).into_data();
    }
    eprintln!("18 x softmax: {:.2} s", t.elapsed().as_secs_f64());
    let x = Tensor::<3>::random([6, 704, 256], Distribution::Default, &d);
    let lin = burn::nn::LinearConfig::new(256, 1024).init(&d);
    let t = Instant::now();
    for _ in 0..18 {
        let _ = lin.forward(x.clone()).into_data();
    }
    eprintln!(
        "18 x fc1 (4224 x 256 x 1024): {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let y = Tensor::<3>::random([6, 704, 1024], Distribution::Default, &d);
    let t = Instant::now();
    for _ in 0..18 {
        let _ = burn::tensor::activation::gelu(y.clone()).into_data();
    }
    eprintln!(
        "18 x gelu (4224 x 1024): {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let ln = burn::nn::LayerNormConfig::new(256).init(&d);
    let t = Instant::now();
    for _ in 0..36 {
        let _ = ln.forward(x.clone()).into_data();
    }
    eprintln!(
        "36 x layernorm (4224 x 256): {:.2} s",
        t.elapsed().as_secs_f64()
    );
    let w = Tensor::<6>::random([6, 3, 7, 7, 7, 256], Distribution::Default, &d);
    let t = Instant::now();
    for _ in 0..36 {
        let _ = w
            .clone()
            .permute([0, 1, 3, 2, 4, 5])
            .reshape([126, 49, 256])
            .into_data();
    }
    eprintln!("36 x window permute: {:.2} s", t.elapsed().as_secs_f64());
}
