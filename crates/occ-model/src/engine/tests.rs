//! The compiled CPU engine against the stock forward: the whole model in both lifting and
//! forward modes, the current-occupancy forward, the DepthNet's folded convolutions, and the
//! choice of engine per device and mode.

use burn::module::Param;
use burn::nn::BatchNorm;
use burn::nn::attention::MultiHeadAttention;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::Distribution;
use std::cell::RefCell;

use super::{CpuForecastOcc, Engine, KernelMode, fold_depth_net};
use crate::common::Act;
use crate::kernels::conv2d::FoldedConv2d;
use crate::kernels::fold::values_f32;
use crate::kernels::tests::{assert_agree, randomized, seeded_randomized, seeded_uniform};
use crate::ops::{Ops, Stock};
use crate::tolerance::ErrorBudget;
use crate::view::depth_net::{DepthNet, DepthNetConfig, MLP_INPUT_DIM};

/// A stereo DepthNet at reduced widths: 12 input channels, 6 depth bins, dilations 1, 2, 3.
fn small_depth_net() -> DepthNetConfig {
    DepthNetConfig::new()
        .with_in_channels(12)
        .with_mid_channels(16)
        .with_context_channels(8)
        .with_depth_channels(6)
        .with_aspp_mid_channels(8)
        .with_aspp_dilations(vec![1, 2, 3])
}

/// An engine with only the DepthNet's convolutions folded.
fn depth_net_engine(net: &DepthNet) -> CpuForecastOcc {
    CpuForecastOcc {
        winograd: true,
        backbone: None,
        depth_convs: fold_depth_net(net),
        occ3d: None,
    }
}

/// Stock ops that record which convolutions they were handed.
#[derive(Default)]
struct Recording(RefCell<Vec<burn::module::ParamId>>);

impl Ops for Recording {
    fn conv2d(
        &self,
        conv: &Conv2d,
        bn: Option<&BatchNorm>,
        act: Act,
        x: Tensor<4>,
        residual: Option<Tensor<4>>,
    ) -> Tensor<4> {
        self.0.borrow_mut().push(conv.weight.id);
        Stock.conv2d(conv, bn, act, x, residual)
    }

    fn attend(
        &self,
        attn: &MultiHeadAttention,
        q: Tensor<3>,
        k: Tensor<3>,
        v: Tensor<3>,
    ) -> Tensor<3> {
        Stock.attend(attn, q, k, v)
    }
}

#[test]
fn the_engine_folds_every_convolution_the_depth_net_runs() {
    // the fold list mirrors the forward: a convolution it missed would silently run stock
    let d = Device::flex();
    for stereo in [true, false] {
        let net = small_depth_net().with_stereo(stereo).init(&d);
        let rec = Recording::default();
        let cv = stereo.then(|| Tensor::<4>::zeros([2, 6, 20, 36], &d));
        net.forward_with(
            &rec,
            Tensor::zeros([2, 12, 5, 9], &d),
            Tensor::zeros([2, MLP_INPUT_DIM], &d),
            cv,
        );
        let called = rec.0.into_inner();
        let folded = fold_depth_net(&net);
        assert_eq!(called.len(), folded.len(), "stereo {stereo}");
        for id in &called {
            assert!(
                folded.contains_key(id),
                "stereo {stereo}: conv {id} not folded"
            );
        }
    }
}

#[test]
fn the_engine_is_compiled_for_inference_on_flex_only() {
    use crate::ForecastOccConfig;
    let cfg = ForecastOccConfig::tiny();
    let model = cfg.init(&Device::flex());
    let fast = Engine::new(model.clone(), KernelMode::Fast);
    assert_eq!(fast.kernels(), KernelMode::Fast);
    let (backbone, convs, occ3d) = fast.cpu().expect("compiled").coverage();
    assert!(backbone && occ3d && convs > 0);
    assert_eq!(
        Engine::new(model.clone(), KernelMode::Direct).kernels(),
        KernelMode::Direct
    );
    assert_eq!(Engine::stock(model).kernels(), KernelMode::Stock);
    let training = cfg.init(&Device::flex().autodiff());
    assert!(training.compile_cpu(true).is_none(), "autodiff runs stock");
    assert_eq!(
        Engine::new(training, KernelMode::Fast).kernels(),
        KernelMode::Stock
    );
    for m in KernelMode::ALL {
        assert_eq!(m.name().parse::<KernelMode>(), Ok(m));
    }
    assert!("winograd".parse::<KernelMode>().is_err());
}

#[test]
fn the_engine_runs_the_current_occupancy_forward_like_the_stock_one() {
    use crate::tolerance::relative_deviation;
    use crate::{ForecastOccConfig, synthetic_input};
    let d = Device::flex();
    let cfg = ForecastOccConfig::tiny();
    let model = seeded_randomized(cfg.init(&d), 3);
    let input = synthetic_input(&cfg, 2, false, &d);
    let stock = model.forward_current(&input);
    let engine = Engine::new(model.clone(), KernelMode::Fast).forward_current(&input);
    let budget = crate::tolerance::model_budget(&model, &cfg);
    let logits = relative_deviation(engine.logits, stock.logits);
    let depth = relative_deviation(engine.depth, stock.depth);
    eprintln!("current forward, engine vs stock: logits {logits:.2e}, depth {depth:.2e}");
    assert!(
        logits <= budget.between_two_f32_paths(),
        "logits {logits:.3e}"
    );
    assert!(depth <= budget.between_two_f32_paths(), "depth {depth:.3e}");
    assert!(logits > 0.0, "the engine ran its own kernels");
}

#[test]
fn the_engine_runs_the_depth_net_within_the_rounding_budget() {
    // stereo DepthNet at reduced widths: reduce conv, BasicBlocks (downsample and identity),
    // dilated ASPP branches, cost-volume convs, context and output 1x1 convs
    let d = Device::flex();
    let mut net = randomized(small_depth_net().init(&d));
    // random weights grow the activations ~3x per conv (1.4e3 before the last one): scale the
    // last conv so that the depth logits are O(1) and the softmax does not amplify the rounding
    let out = &mut net.depth_conv.out_conv;
    out.weight = Param::from_tensor(out.weight.val().mul_scalar(1e-3));
    out.bias = out
        .bias
        .take()
        .map(|b| Param::from_tensor(b.val().mul_scalar(1e-3)));
    let dc = &net.depth_conv;
    let cvn = net.cost_volumn_net.as_ref().expect("stereo");
    for (conv, bn) in [
        (&net.reduce_conv.conv, net.reduce_conv.bn.as_ref()),
        (&net.context_conv, None),
        (&cvn.conv1, Some(&cvn.bn1)),
        (&dc.blocks[0].conv1, Some(&dc.blocks[0].bn1)),
        (&dc.aspp.aspp3.atrous_conv, Some(&dc.aspp.aspp3.bn)),
        (&dc.out_conv, None),
    ] {
        assert!(FoldedConv2d::fold_parts(conv, bn, Act::Relu).is_some());
    }
    let x = Tensor::<4>::random([3, 12, 5, 9], Distribution::Uniform(-1.0, 1.0), &d);
    let mlp = Tensor::<2>::random([3, MLP_INPUT_DIM], Distribution::Uniform(-1.0, 1.0), &d);
    let cv = Tensor::<4>::random([3, 6, 20, 36], Distribution::Uniform(0.0, 1.0), &d);
    let engine = depth_net_engine(&net);
    assert_eq!(engine.depth_convs.len(), 18, "every conv folds");
    let stock = net.forward(x.clone(), mlp.clone(), Some(cv.clone()));
    let fast = net.forward_with(&engine, x, mlp, Some(cv));
    let budget = ErrorBudget::of_module(&net).reduction("depth softmax", 6);
    assert_agree("depth", fast.depth, stock.depth, &budget);
    assert_agree("context", fast.context, stock.context, &budget);
}

#[test]
fn the_engine_matches_the_stock_forward_in_every_mode() {
    use crate::tolerance::{relative_deviation, to_f64};
    use crate::{ForecastOccConfig, ForwardMode, synthetic_input};
    let d = Device::flex();
    let cfg = ForecastOccConfig::tiny();
    // a fixed model and input, so that every run checks the same numbers
    let mut input = synthetic_input(&cfg, 2, false, &d);
    let dims = input.images.dims();
    let pixels = seeded_uniform(&mut 7, dims.iter().product(), -2.0, 2.0);
    input.images = Tensor::from_data(TensorData::new(pixels, dims), &d);
    let mut model = seeded_randomized(cfg.init(&d), 11);
    // the exact reference: the stock forward in f64 (a fresh copy: burn shares running stats
    // between clones)
    let mut model64 = to_f64(seeded_randomized(cfg.init(&d), 11));
    let mut input64 = input.clone();
    input64.images = input64.images.cast(burn::tensor::FloatDType::F64);
    let budget = crate::tolerance::model_budget(&model, &cfg);
    let own = budget.relative();
    let between = budget.between_two_f32_paths();
    let f32_of = |t: Tensor<5>| t.cast(burn::tensor::FloatDType::F32);
    let cases = [
        (true, ForwardMode::Inference, KernelMode::Fast),
        (true, ForwardMode::Train, KernelMode::Fast),
        (false, ForwardMode::Inference, KernelMode::Fast),
        (false, ForwardMode::Train, KernelMode::Direct),
    ];
    for (lift_all, mode, kernels) in cases {
        model.lift_all_horizons = lift_all;
        model64.lift_all_horizons = lift_all;
        {
            let stock = model.forward(&input, mode);
            let fused = Engine::new(model.clone(), kernels).forward(&input, mode);
            let exact = model64.forward(&input64, mode);
            let nh = stock.num_horizons;
            for h in 0..nh {
                let reference = exact.horizon_logits(h);
                let tag = format!("lift_all {lift_all} {mode:?} {kernels} +{h}");
                // each path's own error against the exact result, and their difference
                let es = relative_deviation(stock.horizon_logits(h), reference.clone());
                let ef = relative_deviation(fused.horizon_logits(h), reference.clone());
                let sf = relative_deviation(fused.horizon_logits(h), stock.horizon_logits(h));
                eprintln!(
                    "{tag}: stock {es:.2e}, fused {ef:.2e}, fused-stock {sf:.2e} ({})",
                    budget.describe()
                );
                assert!(es <= own, "{tag}: stock path error {es:.3e} > {own:.3e}");
                assert!(ef <= own, "{tag}: fused path error {ef:.3e} > {own:.3e}");
                assert!(
                    sf <= between,
                    "{tag}: fused vs stock {sf:.3e} > {between:.3e}"
                );
                // the mutation check: each horizon is its own slot, and feeding another
                // horizon's volume (a real mistake) would break the own-error bound above. In
                // compat mode +2 s is lifted like +1 s (official-spec §1.7), so those two agree.
                for other in (0..nh).filter(|&o| o != h) {
                    let cross = relative_deviation(
                        fused.horizon_logits(h),
                        f32_of(exact.horizon_logits(other)),
                    );
                    if lift_all || h == 0 || other == 0 {
                        assert!(
                            cross > 2.0 * own,
                            "{tag} vs +{other}: {cross:.3e} in budget"
                        );
                    } else {
                        assert!(cross <= own, "{tag} vs +{other}: compat horizons differ");
                    }
                }
            }
            assert_eq!(fused.current_logits.is_some(), mode == ForwardMode::Train);
            if let (Some(a), Some(b), Some(x)) = (
                fused.current_logits,
                stock.current_logits,
                exact.current_logits,
            ) {
                assert!(relative_deviation(a, x.clone()) <= own, "current, fused");
                assert!(relative_deviation(b, x) <= own, "current, stock");
            }
        }
    }
}

#[test]
fn every_simd_level_gives_the_same_bits() {
    // the kernels' element-wise loops (Winograd transforms, stereo cost volume, attention
    // softmax, Softplus) at every pulp level this CPU runs: the compiler vectorises them but
    // may not reorder them, so the whole forward is bit-identical. Capping is process-wide, and
    // other tests running meanwhile get the same bits at any level, which is what this checks.
    use crate::kernels::{SimdLevel, cap_simd_level};
    use crate::{ForecastOccConfig, ForwardMode, synthetic_input};
    let d = Device::flex();
    let cfg = ForecastOccConfig::tiny();
    let input = synthetic_input(&cfg, 1, false, &d);
    let engine = Engine::new(seeded_randomized(cfg.init(&d), 5), KernelMode::Fast);
    let levels = SimdLevel::available();
    let outputs: Vec<Vec<f32>> = levels
        .iter()
        .map(|&level| {
            cap_simd_level(Some(level));
            let out = engine.forward(&input, ForwardMode::Inference);
            values_f32(out.future_logits)
        })
        .collect();
    cap_simd_level(None);
    eprintln!("SIMD levels run: {levels:?}");
    assert!(
        levels.len() >= 2 || !cfg!(target_arch = "x86_64"),
        "{levels:?}"
    );
    for (level, out) in levels.iter().zip(&outputs).skip(1) {
        assert!(out == &outputs[0], "{level:?} differs from scalar");
    }
}
