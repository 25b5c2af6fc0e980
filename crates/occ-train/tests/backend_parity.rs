//! Backend parity: burn's wgpu backend (the `gpu` feature; lavapipe's software Vulkan by
//! default, `OCC_TEST_DEVICE=gpu` for a real adapter) against flex, on the `training_tiny`
//! fixture that `training_parity` checks against PyTorch (its model file, the
//! `forecastocc_tiny` parity weights, its seeded batches; official-spec.md §1 forward, §4
//! losses, §10 recipe):
//! - the eval forward (every horizon's logits, and the current-frame head);
//! - one training step of each stage: every loss term, the gradient of every parameter, the
//!   gradient norm, and every state entry after the AdamW update.
//!
//! Norms as in `training_parity`: a loss within 1e-4 relative, a tensor within 1e-4 of its own
//! largest magnitude; a gradient that is rounding noise in exact arithmetic (a conv bias before
//! a train-mode BatchNorm, an attention key bias) within 8x the reference's own float32 error
//! on it (32x for the encoder stage 1 trains: [`encoder_margin`]), and its AdamW update then
//! within 2 learning rates. The ops the model is made of are also checked one by one (value and
//! gradients), which is how the one wgpu defect found so far was located: a reduction over a
//! size-1 dimension of a conv output (`occ_model::common::spatial_mean`).
//!
//! Run (a GPU build; docs/gpu.md, "GPUs (wgpu)"):
//! `CARGO_TARGET_DIR=target-gpu cargo test --release -p occ-train --features gpu --test integration backend_parity`

use burn::module::Module;
use occ_model::{DeviceChoice, ForwardMode};
use occ_train::state::host_state;
use occ_train::trainer::Stage;
use occ_train::trainer::collate;

use crate::common::host;
use crate::training_parity::{
    Fixture, assert_rel, assert_tensors, grads_to_host, lr_at, rel_max, update_allowance,
};

/// The GPU kind under test: `OCC_TEST_DEVICE`, else the software adapter.
fn gpu() -> DeviceChoice {
    std::env::var("OCC_TEST_DEVICE").map_or(DeviceChoice::GpuCpu, |s| {
        s.parse()
            .unwrap_or_else(|e| panic!("OCC_TEST_DEVICE={s}: {e}"))
    })
}

/// A tensor of `dims` holding [`values`] of `seed`, the same on every backend.
fn fixed<const D: usize>(
    dims: [usize; D],
    seed: u64,
    device: &burn::prelude::Device,
) -> burn::Tensor<D> {
    let n: usize = dims.iter().product();
    burn::Tensor::<D>::from_data(burn::tensor::TensorData::new(values(n, seed), dims), device)
}

fn assert_close(label: &str, got: &[f32], expected: &[f32]) {
    let rel = rel_max(got, expected);
    eprintln!("{label}: max |diff| / max |flex| = {rel:.2e}");
    assert!(rel <= 1e-4, "{label}: rel {rel:.3e} > 1e-4");
}

#[test]
fn the_eval_forward_matches_flex() {
    let fx = Fixture::open();
    let run = |choice: DeviceChoice| {
        // a fresh trainer only for its model (the parity weights) and config
        let t = fx.trainer_on(Stage::Forecast, choice);
        let device = choice.device().expect("device");
        let model = t.model.valid();
        let cfg = t.model_cfg.clone();
        let input = collate(&cfg, &fx.batch(0), Stage::Forecast, &device)
            .expect("collate")
            .input;
        let future = host(model.forward(&input, ForwardMode::Inference).future_logits);
        let current = host(model.forward_current(&input).logits);
        (future, current)
    };
    let (f_cpu, c_cpu) = run(DeviceChoice::Cpu);
    let (f_gpu, c_gpu) = run(gpu());
    assert!(f_cpu.iter().any(|v| *v != 0.0), "flex logits are all zero");
    assert_close("forecast logits", &f_gpu, &f_cpu);
    assert_close("current-frame logits", &c_gpu, &c_cpu);
}

/// How many times the reference's own float32 error a gradient may be off: 8, as against
/// PyTorch; 32 for the image encoder that stage 1 trains, whose train-mode BatchNorms at the
/// deepest stages normalise 4 values per channel (2 images of 1x2 maps). There the reference's
/// float32 and float64 runs already part by up to 1e-3 of a gradient's scale, and its stage-1
/// trajectory is chaotic from step 9 (`training_parity`); one such gradient,
/// `layers.5.Blocks.2.depthwise_conv.conv.weight`, is 23 times that error apart between wgpu
/// and flex while every op of the block agrees to 1e-7 in isolation
/// ([`depthwise_conv2d_gradients_match_flex`], [`training_mode_batch_norm_matches_flex`]).
fn encoder_margin(stage: Stage, path: &str) -> f64 {
    let encoder = path.starts_with("img_backbone") || path.starts_with("img_neck");
    if stage == Stage::Current && encoder {
        32.0
    } else {
        8.0
    }
}

fn check_step(stage: Stage, name: &str) {
    let fx = Fixture::open();
    let batch = fx.batch(0);
    let mut cpu = fx.trainer_on(stage, DeviceChoice::Cpu);
    let mut gpu = fx.trainer_on(stage, gpu());
    let (p_cpu, g_cpu) = cpu.gradients(&batch).expect("flex step");
    let (p_gpu, g_gpu) = gpu.gradients(&batch).expect("gpu step");
    for (term, a, b) in [
        ("loss_occ", p_gpu.loss_occ, p_cpu.loss_occ),
        ("loss_depth", p_gpu.loss_depth, p_cpu.loss_depth),
        ("loss_fsa", p_gpu.loss_fsa, p_cpu.loss_fsa),
        ("loss", p_gpu.loss, p_cpu.loss),
    ] {
        if term == "loss_fsa" && stage == Stage::Current {
            continue;
        }
        assert_rel(&format!("{name} {term}"), f64::from(a), f64::from(b), 1e-4);
    }
    let (h_cpu, h_gpu) = (grads_to_host(&g_cpu), grads_to_host(&g_gpu));
    assert_eq!(
        h_cpu.keys().collect::<Vec<_>>(),
        h_gpu.keys().collect::<Vec<_>>(),
        "{name}: the two backends give gradients to different parameters"
    );
    let err32 = fx.err32(&cpu, name);
    let noisy = assert_tensors(
        &format!("{name} gradient, wgpu vs flex"),
        &h_gpu,
        &h_cpu,
        |_| false,
        |p| encoder_margin(stage, p) * err32.get(p).map_or(0.0, |e| f64::from(e.data[0])),
    );
    eprintln!(
        "{name}: {} of {} gradients within 1e-4 of their scale, {} within the float32 allowance",
        h_cpu.len() - noisy.len(),
        h_cpu.len(),
        noisy.len()
    );
    let (n_cpu, _) = cpu.apply_gradients(g_cpu, 1);
    let (n_gpu, _) = gpu.apply_gradients(g_gpu, 1);
    assert_rel(&format!("{name} grad norm"), n_gpu, n_cpu, 1e-4);
    let lr0 = lr_at(&fx, 0, 1.0);
    let (_, _, mult, ..) = fx.recipe();
    assert_tensors(
        &format!("{name} state after the AdamW step, wgpu vs flex"),
        &host_state(&gpu.model),
        &host_state(&cpu.model),
        |_| false,
        |p| update_allowance(p, &noisy, lr0, mult),
    );
}

#[test]
fn a_stage_1_training_step_matches_flex() {
    check_step(Stage::Current, "current");
}

#[test]
fn a_stage_2_training_step_matches_flex() {
    check_step(Stage::Forecast, "forecast");
}

/// Deterministic values in [-1, 1) (an LCG), the same on every backend.
fn values(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect()
}

/// `f(x)` and the gradient of `sum(f(x) * g)` by `x`, for `x` and `g` of `dims` from fixed
/// values, on `choice` (autodiff).
fn value_and_grad<const D: usize>(
    choice: DeviceChoice,
    dims: [usize; D],
    f: impl Fn(burn::Tensor<D>) -> burn::Tensor<D>,
) -> (Vec<f32>, Vec<f32>) {
    let device = choice.device().expect("device").autodiff();
    let x = fixed(dims, 1, &device)
        .mul_scalar(3.0)
        .add_scalar(0.5)
        .require_grad();
    let y = f(x.clone());
    let g = fixed(y.dims(), 2, &device);
    let grads = (y.clone() * g).sum().backward();
    let dx = x.grad(&grads).expect("x gradient");
    (host(y), host(dx))
}

fn op_matches_flex<const D: usize>(
    name: &str,
    dims: [usize; D],
    f: impl Fn(burn::Tensor<D>) -> burn::Tensor<D> + Copy,
) {
    let (y_cpu, g_cpu) = value_and_grad(DeviceChoice::Cpu, dims, f);
    let (y_gpu, g_gpu) = value_and_grad(gpu(), dims, f);
    assert_close(&format!("{name} value"), &y_gpu, &y_cpu);
    assert_close(&format!("{name} input gradient"), &g_gpu, &g_cpu);
}

#[test]
fn training_mode_batch_norm_matches_flex() {
    for (i, c) in [8usize, 3].into_iter().enumerate() {
        op_matches_flex(&format!("batch_norm 3d #{i}"), [2, c, 3, 4, 5], move |x| {
            let bn = burn::nn::BatchNormConfig::new(c).init(&x.device());
            occ_model::common::batch_norm(&bn, x)
        });
    }
    op_matches_flex("batch_norm 2d", [4, 6, 2, 3], |x| {
        let bn = burn::nn::BatchNormConfig::new(6).init(&x.device());
        occ_model::common::batch_norm(&bn, x)
    });
}

#[test]
fn the_3d_upsampling_matches_flex() {
    op_matches_flex("trilinear (matmul form)", [1, 3, 2, 3, 4], |x| {
        occ_model::voxel::fpn3d::trilinear_matmul(x, [4, 6, 8], true)
    });
}

/// A convolution `f(x, w)` on both backends: its value and the gradients of `sum(f * g)` by
/// the input and by the weight, for fixed `x`, `w` (of `w_dims`) and `g`.
fn conv_matches_flex<const D: usize>(
    name: &str,
    dims: [usize; D],
    w_dims: [usize; D],
    f: impl Fn(burn::Tensor<D>, burn::Tensor<D>) -> burn::Tensor<D> + Copy,
) {
    let run = |choice: DeviceChoice| {
        let device = choice.device().expect("device").autodiff();
        let x = fixed(dims, 1, &device).require_grad();
        let w = fixed(w_dims, 3, &device).require_grad();
        let y = f(x.clone(), w.clone());
        let g = fixed(y.dims(), 2, &device);
        let grads = (y.clone() * g).sum().backward();
        (
            host(y),
            host(x.grad(&grads).expect("dx")),
            host(w.grad(&grads).expect("dw")),
        )
    };
    let (y0, dx0, dw0) = run(DeviceChoice::Cpu);
    let (y1, dx1, dw1) = run(gpu());
    assert_close(&format!("{name} value"), &y1, &y0);
    assert_close(&format!("{name} input gradient"), &dx1, &dx0);
    assert_close(&format!("{name} weight gradient"), &dw1, &dw0);
}

#[test]
fn conv3d_gradients_match_flex() {
    for (dims, co) in [
        ([1, 8, 6, 10, 12], 16),
        ([1, 8, 20, 20, 4], 8),
        ([2, 4, 5, 5, 3], 4),
    ] {
        conv_matches_flex(
            &format!("conv3d {dims:?}"),
            dims,
            [co, dims[1], 3, 3, 3],
            |x, w| {
                burn::tensor::module::conv3d(
                    x,
                    w,
                    None,
                    burn::tensor::ops::ConvOptions::new([1, 1, 1], [1, 1, 1], [1, 1, 1], 1),
                )
            },
        );
    }
}

#[test]
fn head_ops_match_flex() {
    op_matches_flex("softplus", [2, 3, 4, 5, 6], |x| {
        burn::tensor::activation::softplus_with_threshold(x.mul_scalar(10.0), 1.0, 20.0)
    });
    op_matches_flex("log_softmax", [2, 3, 4, 5, 18], |x| {
        burn::tensor::activation::log_softmax(x, 4)
    });
    // the occupancy CE through a gather of fixed labels, as a 2-D op
    op_matches_flex("cross entropy rows", [600, 18], |x| {
        let device = x.device();
        let labels: Vec<i64> = (0..600).map(|i| (i * 7 % 18) as i64).collect();
        let labels = burn::Tensor::<1, burn::tensor::Int>::from_data(
            burn::tensor::TensorData::new(labels, [600]),
            &device,
        );
        let l = occ_train::losses::cross_entropy_mean(x.clone(), labels);
        x.mul_scalar(0.0) + l.reshape([1, 1])
    });
}

#[test]
fn the_dispatched_3d_upsampling_matches_flex() {
    // flex takes the bilinear passes, wgpu the matrix form (fpn3d::trilinear)
    for (dims, size) in [
        ([2, 16, 2, 8, 8], [4, 16, 16]),
        ([2, 32, 1, 4, 4], [4, 16, 16]),
        ([1, 3, 2, 3, 4], [4, 6, 8]),
    ] {
        op_matches_flex(&format!("trilinear {dims:?} -> {size:?}"), dims, move |x| {
            occ_model::voxel::fpn3d::trilinear(x, size, true)
        });
    }
}

/// A module of the fixture's model (parity weights, train mode) on both backends: its output and
/// input gradient for the same random input.
fn module_matches_flex<const D: usize>(
    name: &str,
    dims: [usize; D],
    f: impl Fn(&occ_model::ForecastOcc, burn::Tensor<D>) -> burn::Tensor<D> + Copy,
) {
    let fx = Fixture::open();
    let cpu = fx.trainer_on(Stage::Forecast, DeviceChoice::Cpu);
    let gpu_t = fx.trainer_on(Stage::Forecast, gpu());
    let (y0, g0) = value_and_grad(DeviceChoice::Cpu, dims, |x| f(&cpu.model, x));
    let (y1, g1) = value_and_grad(gpu(), dims, |x| f(&gpu_t.model, x));
    assert_close(&format!("{name} value"), &y1, &y0);
    assert_close(&format!("{name} input gradient"), &g1, &g0);
}

#[test]
fn the_3d_modules_match_flex() {
    module_matches_flex("pre_process_net", [4, 8, 4, 8, 8], |m, x| {
        m.pre_process_net.forward(x).stages.pop().expect("a stage")
    });
    module_matches_flex("encoder backbone stage 0", [4, 16, 4, 8, 8], |m, x| {
        m.img_bev_encoder_backbone.forward(x).stages.swap_remove(0)
    });
    module_matches_flex("encode_volume", [4, 16, 4, 8, 8], |m, x| m.encode_volume(x));
}

#[test]
fn scatter_add_with_repeated_indices_matches_flex() {
    // voxel pooling (official-spec.md §5.6) adds many frustum points into one voxel
    use burn::tensor::{IndexingUpdateOp, Int, TensorData};
    let run = |choice: DeviceChoice| {
        let dev = choice.device().expect("device");
        let (rows, voxels, c) = (20_000usize, 64usize, 8usize);
        let idx: Vec<i64> = (0..rows).map(|i| ((i * 7919) % voxels) as i64).collect();
        let idx = burn::Tensor::<1, Int>::from_data(TensorData::new(idx, [rows]), &dev);
        let v = fixed([rows, c], 9, &dev).add_scalar(1.0);
        host(burn::Tensor::<2>::zeros([voxels, c], &dev).select_assign(
            0,
            idx,
            v,
            IndexingUpdateOp::Add,
        ))
    };
    let a = run(DeviceChoice::Cpu);
    let b = run(gpu());
    let b2 = run(gpu());
    assert_close("select_assign add", &b, &a);
    assert_close("select_assign add, second run", &b2, &a);
}

#[test]
fn transposed_conv2d_matches_flex() {
    // SECONDFPN's upsampling branches (official-spec.md §2.2): kernel = stride = 2
    for (dims, co, k) in [
        ([2usize, 8, 2, 4], 4usize, 2usize),
        ([3, 16, 1, 2], 8, 2),
        ([2, 4, 3, 5], 4, 4),
    ] {
        let ci = dims[1];
        op_matches_flex(&format!("conv_transpose2d {dims:?} k{k}"), dims, move |x| {
            let w = fixed([ci, co, k, k], 11, &x.device());
            burn::tensor::module::conv_transpose2d(
                x,
                w,
                None,
                burn::tensor::ops::ConvTransposeOptions::new([k, k], [0, 0], [0, 0], [1, 1], 1),
            )
        });
    }
}

/// EfficientNet's depthwise conv: `w` `[c, 1, k, k]`, stride `s`, "same" padding `k / 2`.
fn depthwise_conv(x: burn::Tensor<4>, w: burn::Tensor<4>, s: usize) -> burn::Tensor<4> {
    let [c, _, k, _] = w.dims();
    burn::tensor::module::conv2d(
        x,
        w,
        None,
        burn::tensor::ops::ConvOptions::new([s, s], [k / 2, k / 2], [1, 1], c),
    )
}

#[test]
fn global_pooling_of_a_conv_output_matches_flex() {
    // the SE / ASPP pooling (occ_model::common::spatial_mean) of a strided depthwise conv whose
    // output has one row, as at the deepest EfficientNet stage of a 32x64 image; burn's
    // `mean_dim(2)` over that size-1 row is wrong on wgpu (see spatial_mean)
    for (dims, k, s) in [
        ([8usize, 96, 2, 4], 5usize, 2usize),
        ([8, 96, 1, 2], 3, 1),
        ([2, 16, 4, 8], 3, 2),
    ] {
        let c = dims[1];
        op_matches_flex(
            &format!("conv {dims:?} k{k} s{s} -> spatial_mean"),
            dims,
            move |x| {
                let w = fixed([c, 1, k, k], 4, &x.device());
                occ_model::common::spatial_mean(depthwise_conv(x, w, s))
            },
        );
    }
}

#[test]
fn depthwise_conv2d_gradients_match_flex() {
    // EfficientNet's depthwise convs (official-spec.md §2.1), down to the 1x2 maps of a 32x64
    // image's deepest stage
    for (dims, k, s) in [
        ([8usize, 96, 1, 2], 3usize, 1usize),
        ([8, 96, 1, 2], 5, 1),
        ([8, 96, 2, 4], 5, 2),
        ([2, 16, 8, 16], 3, 1),
    ] {
        let c = dims[1];
        conv_matches_flex(
            &format!("depthwise {dims:?} k{k} s{s}"),
            dims,
            [c, 1, k, k],
            move |x, w| depthwise_conv(x, w, s),
        );
    }
}

#[test]
fn f16_inference_on_the_gpu_stays_close_to_f32_and_unsupported_types_are_refused() {
    use occ_model::Precision;
    let choice = gpu();
    let device = choice.device().expect("device");
    for p in [Precision::F16, Precision::Bf16] {
        let supported = device.supports_dtype(p.dtype());
        eprintln!("{choice}: {p} arithmetic supported: {supported}");
        match p.check_device(choice, &device) {
            Ok(()) => {
                assert!(supported);
                // f16 against flex's f32: the adapter's half arithmetic, and the backends'
                // own f32 difference (within 1e-4, the_eval_forward_matches_flex); measured
                // on lavapipe (Mesa 22.3.6): 3.1e-3 and 99.35 % (5 of 768 voxels)
                let e = crate::precision::precision_error(DeviceChoice::Cpu, choice, p);
                assert!(e.rel <= 1.5e-2, "{p}: rel {:.3e}", e.rel);
                assert!(e.rel >= 1e-5, "{p}: rel {:.3e}: did it run in {p}?", e.rel);
                assert!(
                    e.argmax_agreement >= 0.98,
                    "{p}: arg-max agreement {:.4}",
                    e.argmax_agreement
                );
            }
            Err(e) => {
                assert!(!supported, "{p} supported but refused: {e}");
                assert!(e.to_string().contains("no arithmetic"), "{e}");
            }
        }
    }
}
