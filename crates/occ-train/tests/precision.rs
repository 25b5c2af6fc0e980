//! Reduced-precision inference (`occ_model::precision`) against float32, on the parity inputs:
//! the `training_tiny` fixture's model file, the `forecastocc_tiny` parity weights (official
//! keys) and its seeded batches, the eval forward. Here on flex, burn's CPU backend, with the
//! stock ops (what f16 / bf16 storage and per-op rounding cost, on any backend); on a GPU in
//! `backend_parity`, where the adapter's own half arithmetic runs.
//!
//! What is measured, per horizon's logits against the float32 forward on the same backend:
//! max |diff| / max |f32|, and the share of voxels whose arg-max class agrees. The bounds are
//! the measured errors with headroom (docs/gpu.md, "GPUs (wgpu)", gives the numbers): a mistake
//! such as a weight left in float32 next to f16 activations panics in burn, and one left
//! uncast to the narrow type would show as no error at all, which the lower bound catches.

use burn::module::Module;
use occ_model::{DeviceChoice, ForwardMode, Precision};
use occ_train::trainer::Stage;
use occ_train::trainer::collate;

use crate::common::host;
use crate::training_parity::{Fixture, rel_max};

/// How far a reduced-precision eval forward is from float32.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PrecisionError {
    /// max |diff| / max |f32| over every horizon's logits.
    pub(crate) rel: f64,
    /// Share of voxels (all horizons) with the same arg-max class.
    pub(crate) argmax_agreement: f64,
}

/// Arg-max over the last axis of `[.., classes]` values.
fn argmax(values: &[f32], classes: usize) -> Vec<usize> {
    values
        .chunks(classes)
        .map(|c| {
            c.iter()
                .enumerate()
                .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &v)| {
                    if v > bv { (i, v) } else { (bi, bv) }
                })
                .0
        })
        .collect()
}

/// The eval forward of the parity model on `reference` (float32) and on `device` in
/// `precision`, on the fixture's first batch.
pub(crate) fn precision_error(
    reference: DeviceChoice,
    device: DeviceChoice,
    precision: Precision,
) -> PrecisionError {
    let fx = Fixture::open();
    let run = |choice: DeviceChoice, p: Precision| {
        // a fresh trainer for each model: casting maps the running statistics in place
        let t = fx.trainer_on(Stage::Forecast, choice);
        let dev = choice.device().expect("device");
        let model = p.cast_model(t.model.valid());
        let input = collate(&t.model_cfg, &fx.batch(0), Stage::Forecast, &dev)
            .expect("collate")
            .input;
        let out = model.forward(&input, ForwardMode::Inference);
        let classes = out.future_logits.dims()[4];
        let logits = out.future_logits;
        assert_eq!(
            logits.dtype(),
            burn::tensor::DType::from(p.dtype()),
            "{p}: the logits are not in the model's precision"
        );
        (host(logits), classes)
    };
    let (full, classes) = run(reference, Precision::F32);
    let (reduced, _) = run(device, precision);
    assert!(full.iter().any(|v| *v != 0.0), "f32 logits are all zero");
    assert!(
        reduced.iter().all(|v| v.is_finite()),
        "{precision}: non-finite logits"
    );
    let (a, b) = (argmax(&full, classes), argmax(&reduced, classes));
    let same = a.iter().zip(&b).filter(|(x, y)| x == y).count();
    let e = PrecisionError {
        rel: rel_max(&reduced, &full),
        argmax_agreement: same as f64 / a.len() as f64,
    };
    eprintln!(
        "{precision} on {device} vs f32 on {reference}: logits max |diff| / max |f32| = {:.2e}, \
         arg-max agreement {:.4} % of {} voxels",
        e.rel,
        100.0 * e.argmax_agreement,
        a.len()
    );
    e
}

#[test]
fn f16_and_bf16_inference_stay_close_to_f32_on_the_cpu() {
    // (precision, largest relative logit error, smallest arg-max agreement, and the smallest
    // error that shows the narrow type really ran); measured on flex: f16 1.5e-3 and 99.74 %
    // (2 of 768 voxels), bf16 1.2e-2 and 99.48 % (4 voxels)
    for (p, max_rel, min_agree, min_rel) in [
        (Precision::F16, 1e-2, 0.99, 1e-5),
        (Precision::Bf16, 6e-2, 0.97, 1e-4),
    ] {
        let e = precision_error(DeviceChoice::Cpu, DeviceChoice::Cpu, p);
        assert!(e.rel <= max_rel, "{p}: rel {:.3e} > {max_rel:.0e}", e.rel);
        assert!(
            e.rel >= min_rel,
            "{p}: rel {:.3e}: did it run in {p}?",
            e.rel
        );
        assert!(
            e.argmax_agreement >= min_agree,
            "{p}: arg-max agreement {:.4} < {min_agree}",
            e.argmax_agreement
        );
    }
}
