//! Criterion benches of the hot ops of an `official_nuscenes` forward, at reduced sizes so that
//! a run takes minutes (`cargo bench -p occ-model --bench hot_ops`):
//! - the 3D encoder's conv3d shape classes (3x3x3 stride 1, 3x3x3 stride 2, 1x1x1) through a
//!   BasicBlock-style `ConvModule3d` (conv + BN [+ ReLU]), stock burn-flex vs the CPU kernels
//!   (3x3x3 stride 1: Winograd F(2x2x2, 3x3x3) and the direct implicit GEMM);
//! - voxel pooling with a precomputed index (BEVPool-v2 semantics);
//! - one forecaster decoder layer (cross- and self-attention + FFN) at the official width;
//! - the EfficientNet-B3 image backbone on two 256x704 images, stock burn-flex vs the kernels.
//!
//! Spec: official-spec.md §1.9 (real shapes: encoder volumes [3, 128|64, 16, 200, 200]),
//! §3.4 (decoder layer), §5.5 (pooling).

use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_group, criterion_main};
use occ_core::VoxelGridSpec;
use occ_model::backbone::efficientnet::EfficientNetConfig;
use occ_model::common::{Act, ConvModule3d};
use occ_model::forecast::decoder_layer::DetrDecoderLayerConfig;
use occ_model::kernels::conv3d::{Epilogue, FoldedConv3d};
use occ_model::kernels::efficientnet::FoldedEfficientNet;
use occ_model::kernels::volume::{volumes_from_tensor, volumes_to_tensor};
use occ_model::ops::{Ops, Stock};
use occ_model::view::voxel_pool::{PoolIndexHost, voxel_pool};

fn conv3d(c: &mut Criterion) {
    let d = Device::flex();
    // [1, 64, 8, 100, 100]: an eighth of one full-resolution encoder volume
    let x = Tensor::<5>::random([1, 64, 8, 100, 100], Distribution::Default, &d);
    let mut g = c.benchmark_group("conv3d");
    g.sample_size(10);
    for (name, cin, cout, k, s) in [
        ("k3s1_64to64", 64, 64, 3, 1),
        ("k3s2_64to128", 64, 128, 3, 2),
        ("k1s1_64to64", 64, 64, 1, 1),
    ] {
        let m = ConvModule3d::new([cin, cout], k, s, false, Some(1e-5), Act::Relu, &d);
        g.bench_function(format!("{name}/stock"), |b| {
            b.iter(|| m.forward(x.clone()).into_data())
        });
        // inside the network the volume stays channels-last between convolutions; `kernels`
        // is the default mode (Winograd for 3x3x3 stride 1), `direct` the implicit GEMM; the
        // engine folds once, so the fold is outside the timed loop
        let vol = volumes_from_tensor(x.clone()).remove(0);
        for (variant, winograd) in [("kernels", true), ("direct", false)] {
            if variant == "direct" && (k != 3 || s != 1) {
                continue; // the same path as `kernels`
            }
            let f = FoldedConv3d::fold(&m, winograd).expect("foldable");
            g.bench_function(format!("{name}/{variant}"), |b| {
                b.iter(|| f.forward(&vol, Epilogue::act(f.relu)).data.len())
            });
        }
        // a lone convolution pays the layout conversions as well
        let f = FoldedConv3d::fold(&m, true).expect("foldable");
        g.bench_function(format!("{name}/kernels_with_layout"), |b| {
            b.iter(|| {
                let v = volumes_from_tensor(x.clone());
                let out = f.forward(&v[0], Epilogue::act(f.relu));
                volumes_to_tensor(&[out], &d).into_data()
            })
        });
    }
    g.finish();
}

fn pooling(c: &mut Criterion) {
    let d = Device::flex();
    // 6 cameras x 88 depth bins x 16 x 44 features, 64 channels, into the 200x200x16 grid:
    // one official frame; points spread over the grid with a fixed pattern
    let (n, nd, nh, nw, ch) = (6usize, 88usize, 16usize, 44usize, 64usize);
    let grid = VoxelGridSpec::OCC3D;
    let points: Vec<glam::DVec3> = (0..n * nd * nh * nw)
        .map(|i| {
            let t = i as f64;
            glam::DVec3::new(
                (t * 0.618_033).fract() * 80.0 - 40.0,
                (t * 0.414_213).fract() * 80.0 - 40.0,
                (t * 0.732_050).fract() * 6.4 - 1.0,
            )
        })
        .collect();
    let host = PoolIndexHost::from_points(&points, 1, n, [nd, nh, nw], &grid);
    let index = host.to_device(&d);
    let depth = Tensor::<4>::random([n, nd, nh, nw], Distribution::Default, &d);
    let context = Tensor::<4>::random([n, ch, nh, nw], Distribution::Default, &d);
    let mut g = c.benchmark_group("voxel_pool");
    g.sample_size(10);
    g.bench_function("official_frame", |b| {
        b.iter(|| voxel_pool(depth.clone(), context.clone(), &index, 1).into_data())
    });
    g.finish();
}

/// The CPU engine's attention ([`occ_model::kernels::attention`]) behind the model's seam.
struct FusedAttention;

impl Ops for FusedAttention {
    fn conv2d(
        &self,
        conv: &burn::nn::conv::Conv2d,
        bn: Option<&burn::nn::BatchNorm>,
        act: Act,
        x: Tensor<4>,
        residual: Option<Tensor<4>>,
    ) -> Tensor<4> {
        Stock.conv2d(conv, bn, act, x, residual)
    }

    fn attend(
        &self,
        attn: &burn::nn::attention::MultiHeadAttention,
        q: Tensor<3>,
        k: Tensor<3>,
        v: Tensor<3>,
    ) -> Tensor<3> {
        occ_model::kernels::attention::mha_forward(attn, q, k, v).expect("plain softmax")
    }
}

fn attention(c: &mut Criterion) {
    let d = Device::flex();
    // official width 256 (sum of the neck scales), 16 heads; 6 cameras x 16 x 44 query tokens
    // attending to the same number of context tokens
    let layer = DetrDecoderLayerConfig::new().init(&d);
    let (n, l, ch) = (6usize, 16 * 44, 256usize);
    let q = Tensor::<3>::random([n, l, ch], Distribution::Default, &d);
    let kv = Tensor::<3>::random([n, l, ch], Distribution::Default, &d);
    let pos = Tensor::<3>::random([1, l, ch], Distribution::Default, &d);
    let mut g = c.benchmark_group("attention");
    g.sample_size(10);
    for (name, fused) in [("stock", false), ("kernels", true)] {
        g.bench_function(format!("decoder_layer_official_width/{name}"), |b| {
            b.iter(|| {
                let (q, kv, p) = (q.clone(), kv.clone(), pos.clone());
                let out = if fused {
                    layer.forward_with(&FusedAttention, q, kv, p.clone(), p)
                } else {
                    layer.forward(q, kv, p.clone(), p)
                };
                out.into_data()
            })
        });
    }
    g.finish();
}

fn image_backbone(c: &mut Criterion) {
    let d = Device::flex();
    // two of the 24 images of one official forward (6 cameras x 4 frames), one per core
    let net = EfficientNetConfig::b3().init(&d);
    let x = Tensor::<4>::random([2, 3, 256, 704], Distribution::Default, &d);
    let mut g = c.benchmark_group("efficientnet_b3");
    g.sample_size(10);
    let folded = FoldedEfficientNet::fold(&net).expect("foldable");
    for (name, on) in [("stock", false), ("kernels", true)] {
        g.bench_function(format!("two_images_256x704/{name}"), |b| {
            b.iter(|| {
                let feats = if on {
                    folded.forward(x.clone())
                } else {
                    net.forward(x.clone()).features
                };
                feats
                    .into_iter()
                    .map(|f| f.into_data().num_elements())
                    .sum::<usize>()
            })
        });
    }
    g.finish();
}

criterion_group!(benches, conv3d, pooling, attention, image_backbone);
criterion_main!(benches);
