//! Training-step parity of the composed model against PyTorch (official-spec.md §4 losses,
//! §10 recipe, §1.6 no-grad frames): the `forecastocc_tiny` detector (its parity weights,
//! official key names) trained by [`Trainer`] on flex with burn's stock ops and autodiff, against
//! `ForecastOccRef.forward_train` / `forward_current_train` and `torch.optim.AdamW` in
//! tools/parity (`.venv/bin/python tools/parity/export_fixtures.py training_tiny`; fixture README
//! in crates/occ-model/tests/fixtures/training_tiny/). Stage 1 (current occupancy, the image
//! encoder trained) and stage 2 (ForecastOcc, the encoder frozen), on 4 seeded batches:
//! - every loss term at step 1;
//! - the gradient of every parameter at step 1, under its official key, and none for the
//!   frozen encoder (stage 2) or the unused forecaster (stage 1);
//! - stage 2: every state entry after one AdamW step (forecaster x10, clip 5, warmup) and the
//!   EMA after 3 steps;
//! - the loss and the gradient norm of each of 20 steps.
//!
//! Norms: a loss within 1e-5 relative at step 1 and 1e-3 relative over the trajectory; a
//! gradient or state tensor within 1e-4 of its own largest magnitude (max |a - b| / max |b|).
//! The ASPP dropout, the model's only random op, is off in the fixture's model file.

use std::collections::BTreeMap;

use occ_data::npz::{NpyArray, read_npz};

use crate::common::fixture_dir;
use occ_model::import::{RawTensor, TensorMap, load_official};
use occ_model::{DeviceChoice, SampleGeometry};
use occ_train::data::{HostBatch, Sample};
use occ_train::ema::Ema;
use occ_train::state::{HostState, HostTensor, host_state};
use occ_train::trainer::Trainer;
use occ_train::trainer::config::{Stage, TrainConfig};

const CASE: &str = "training_tiny";
const NUM_BATCHES: usize = 4;

fn as_f32(a: &NpyArray) -> Vec<f32> {
    if let Some(v) = a.to_f32_vec() {
        return v;
    }
    if let Some(v) = a.to_f64_vec() {
        return v.into_iter().map(|x| x as f32).collect();
    }
    if let Some(v) = a.to_i64_vec() {
        return v.into_iter().map(|x| x as f32).collect();
    }
    a.as_u8()
        .map(|v| v.iter().map(|&x| f32::from(x)).collect())
        .expect("a numeric array")
}

pub(crate) struct Fixture {
    io: BTreeMap<String, NpyArray>,
    /// The parity weights of `forecastocc_tiny` (official keys).
    pub(crate) weights: TensorMap,
}

impl Fixture {
    pub(crate) fn open() -> Self {
        let io = crate::common::fixture_arrays(CASE);
        let w_path = fixture_dir("forecastocc_tiny").join("weights.npz");
        let weights = read_npz(&w_path)
            .unwrap_or_else(|e| panic!("{}: {e}", w_path.display()))
            .into_iter()
            .map(|(k, a)| (k, RawTensor::new(a.shape().to_vec(), as_f32(&a))))
            .collect();
        Self { io, weights }
    }

    fn array(&self, key: &str) -> &NpyArray {
        self.io
            .get(key)
            .unwrap_or_else(|| panic!("{CASE}/io.npz has no {key}"))
    }

    fn f64s(&self, key: &str) -> Vec<f64> {
        crate::common::floats(self.array(key))
    }

    fn scalar(&self, key: &str) -> f64 {
        self.f64s(key)[0]
    }

    fn u8s(&self, key: &str) -> Vec<u8> {
        self.array(key).as_u8().expect("uint8").to_vec()
    }

    /// `(f, n, R, C)` f64 matrices, frame-major.
    fn mats<const R: usize, const C: usize>(&self, key: &str) -> Vec<[[f64; C]; R]> {
        self.f64s(key)
            .chunks_exact(R * C)
            .map(|m| std::array::from_fn(|r| std::array::from_fn(|c| m[r * C + c])))
            .collect()
    }

    fn geometry(&self) -> SampleGeometry {
        let tran: Vec<[f64; 3]> = self
            .f64s("post_tran")
            .chunks_exact(3)
            .map(|v| [v[0], v[1], v[2]])
            .collect();
        SampleGeometry::from_frame_major(
            2,
            &self.mats::<3, 3>("intrins"),
            &self.mats::<3, 3>("post_rot"),
            &tran,
            &self.mats::<4, 4>("sensor2keyego"),
            &self.mats::<4, 4>("curr2adj"),
            self.mats::<3, 3>("bda")[0],
        )
    }

    /// Batch `i`: images as the reference normalises them, `(u - 127.5) / 60`.
    pub(crate) fn batch(&self, i: usize) -> HostBatch {
        let norm = |key: &str| -> Vec<f32> {
            self.u8s(&format!("batch{i}.{key}"))
                .into_iter()
                .map(|u| (f32::from(u) - 127.5) / 60.0)
                .collect()
        };
        let labels = self.u8s(&format!("batch{i}.labels"));
        let depth = as_f32(self.array(&format!("batch{i}.depth")));
        let slot = |v: &[f32], n: usize| v.chunks_exact(v.len() / n).map(<[f32]>::to_vec).collect();
        HostBatch {
            indices: vec![i],
            samples: vec![Sample {
                images: norm("images"),
                future_images: Some(norm("future")),
                geometry: self.geometry(),
                labels: labels
                    .chunks_exact(labels.len() / 4)
                    .map(<[u8]>::to_vec)
                    .collect(),
                depth: slot(&depth, 4),
                semantics: Vec::new(),
            }],
        }
    }

    /// The recipe of the fixture: steps, lr, forecaster multiplier, warmup, ratio, EMA start.
    pub(crate) fn recipe(&self) -> (usize, f64, f64, u64, f64, u64) {
        let r = self.f64s("recipe");
        (r[0] as usize, r[1], r[2], r[3] as u64, r[4], r[5] as u64)
    }

    /// A trainer of `stage` on the fixture's model file, with the parity weights and a fresh
    /// optimizer and EMA, on the CPU.
    fn trainer(&self, stage: Stage) -> Trainer {
        self.trainer_on(stage, DeviceChoice::Cpu)
    }

    /// [`Self::trainer`] on `device`.
    pub(crate) fn trainer_on(&self, stage: Stage, device: DeviceChoice) -> Trainer {
        let (_, lr, mult, warmup, ratio, ema_init) = self.recipe();
        let toml = std::fs::read_to_string(fixture_dir(CASE).join("model.toml")).expect("toml");
        let config = TrainConfig {
            model_toml: Some(toml),
            stage,
            lr,
            forecast_lr_mult: mult,
            warmup_iters: warmup,
            warmup_ratio: ratio,
            lr_step_epochs: Vec::new(),
            clip_grad_norm: Some(5.0),
            ema: true,
            ema_init_updates: ema_init,
            device,
            ..TrainConfig::default()
        };
        let mut t = Trainer::new(&config).expect("trainer");
        let (model, _) = load_official(t.model.clone(), &self.weights)
            .unwrap_or_else(|e| panic!("strict import failed:\n{e}"));
        t.model = model;
        t.ema = Some(Ema::new(
            &t.model,
            config.ema_decay,
            config.ema_init_updates,
        ));
        t
    }

    /// A state dict under official keys on our paths: `value(key, weight)` gives each entry
    /// (the fixture's weights give the keys and shapes); the same strict import as the weights,
    /// so splits and transposes apply alike.
    fn on_our_paths(
        &self,
        trainer: &Trainer,
        value: impl Fn(&str, &RawTensor) -> RawTensor,
    ) -> HostState {
        let map: TensorMap = self
            .weights
            .iter()
            .map(|(k, w)| (k.clone(), value(k, w)))
            .collect();
        // a fresh model: a clone would share its BatchNorm running statistics with the trainer's
        let fresh = trainer.model_cfg.init(&trainer.device);
        let (model, _) =
            load_official(fresh, &map).unwrap_or_else(|e| panic!("strict import failed:\n{e}"));
        host_state(&model)
    }

    /// `{prefix}.{key}` of the fixture on our paths, every other key from `fill`.
    fn recorded(
        &self,
        trainer: &Trainer,
        prefix: &str,
        fill: impl Fn(&str, &RawTensor) -> RawTensor,
    ) -> HostState {
        self.on_our_paths(trainer, |k, w| {
            match self.io.get(&format!("{prefix}.{k}")) {
                Some(a) => RawTensor::new(a.shape().to_vec(), as_f32(a)),
                None => fill(k, w),
            }
        })
    }

    /// The reference's own float32 error of each step-1 gradient (`{stage}.err32.{key}`,
    /// against its float64 run), broadcast over the tensor; 0 where it has none.
    pub(crate) fn err32(&self, trainer: &Trainer, stage: &str) -> HostState {
        self.on_our_paths(trainer, |k, w| {
            let e = self
                .io
                .get(&format!("{stage}.err32.{k}"))
                .map_or(0.0, |a| as_f32(a)[0]);
            RawTensor::new(w.shape.clone(), vec![e; w.data.len()])
        })
    }
}

/// `max |a - b| / max |b|`.
pub(crate) fn rel_max(got: &[f32], expected: &[f32]) -> f64 {
    assert_eq!(got.len(), expected.len());
    let scale = expected.iter().fold(0f64, |m, v| m.max(f64::from(v.abs())));
    let worst = got
        .iter()
        .zip(expected)
        .fold(0f64, |m, (a, b)| m.max(f64::from((a - b).abs())));
    worst / scale.max(1e-30)
}

pub(crate) fn assert_rel(label: &str, got: f64, expected: f64, tol: f64) {
    let rel = (got - expected).abs() / expected.abs().max(1e-12);
    eprintln!("{label}: {got:.8} vs {expected:.8} (rel {rel:.2e})");
    assert!(
        rel <= tol,
        "{label}: {got} vs {expected} (rel {rel:.3e} > {tol:.0e})"
    );
}

/// Compares tensors by path: each within 1e-4 of its own largest magnitude, or within
/// `allowance(path)` (absolute) where that is larger. Prints the worst per module and returns
/// the paths that needed the allowance.
pub(crate) fn assert_tensors(
    label: &str,
    got: &HostState,
    expected: &HostState,
    skip: impl Fn(&str) -> bool,
    allowance: impl Fn(&str) -> f64,
) -> Vec<String> {
    // per module: the worst relative error within 1e-4, its tensor, and how many tensors
    // needed the allowance
    let mut worst: BTreeMap<String, (f64, String, usize)> = BTreeMap::new();
    let mut failures = Vec::new();
    let mut allowed = Vec::new();
    let mut compared = 0;
    for (path, e) in expected {
        if skip(path) {
            continue;
        }
        let g = got
            .get(path)
            .unwrap_or_else(|| panic!("{label}: no {path} on the Rust side"));
        let rel = rel_max(&g.data, &e.data);
        compared += 1;
        let module = path.split('.').next().unwrap_or(path).to_string();
        let w = worst.entry(module).or_insert((0.0, String::new(), 0));
        if rel <= 1e-4 {
            if rel > w.0 || w.1.is_empty() {
                (w.0, w.1) = (rel, path.clone());
            }
            continue;
        }
        w.2 += 1;
        let diff = g
            .data
            .iter()
            .zip(&e.data)
            .fold(0f64, |m, (a, b)| m.max(f64::from((a - b).abs())));
        let allow = allowance(path);
        if diff <= allow {
            allowed.push(format!(
                "{path} (|diff| {diff:.2e} <= {allow:.2e}, rel {rel:.2e})"
            ));
        } else {
            failures.push(format!(
                "{path}: rel {rel:.3e}, |diff| {diff:.3e} > allowance {allow:.3e}"
            ));
        }
    }
    for (module, (rel, path, n)) in &worst {
        eprintln!("{label}: {module:<26} worst rel {rel:.2e} ({path}); {n} within the allowance");
    }
    for a in &allowed {
        eprintln!("{label}: within the allowance: {a}");
    }
    assert!(compared > 0, "{label}: nothing compared");
    assert!(
        failures.is_empty(),
        "{label}: {} tensors off:\n{}",
        failures.len(),
        failures.join("\n")
    );
    allowed
        .into_iter()
        .map(|a| a.split(' ').next().unwrap_or_default().to_string())
        .collect()
}

/// Gradients by path on the host, flattened.
pub(crate) fn grads_to_host(grads: &BTreeMap<String, burn::Tensor<1>>) -> HostState {
    grads
        .iter()
        .map(|(p, g)| {
            let data = g
                .clone()
                .into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .expect("f32");
            (
                p.clone(),
                HostTensor {
                    dims: vec![data.len()],
                    data,
                },
            )
        })
        .collect()
}

fn nan_like(w: &RawTensor) -> RawTensor {
    RawTensor::new(w.shape.clone(), vec![f32::NAN; w.data.len()])
}

/// How far apart AdamW may move one state entry `path` after steps whose learning rates sum
/// to `lr_sum` (the forecaster's times `forecast_mult`): an AdamW step moves an element by at
/// most its learning rate (|m / sqrt(v)| <= 1), so where the gradient's sign is rounding noise
/// (`noisy`: the gradients that needed the float32 allowance) 2 learning rates, elsewhere 1e-3
/// of one (AdamW's eps matters where a gradient is near 1e-8).
pub(crate) fn update_allowance(
    path: &str,
    noisy: &[String],
    lr_sum: f64,
    forecast_mult: f64,
) -> f64 {
    let mult = if path.starts_with("forecast_head") {
        forecast_mult
    } else {
        1.0
    };
    let scale = if noisy.iter().any(|n| n == path) {
        2.001
    } else {
        1e-3
    };
    scale * lr_sum * mult
}

/// The learning rate of step `step` (0-based) of the fixture's recipe, times `mult`.
pub(crate) fn lr_at(fx: &Fixture, step: usize, mult: f64) -> f64 {
    let (_, lr, _, warmup, ratio, _) = fx.recipe();
    let it = step as f64;
    let w = warmup as f64;
    mult * if it < w {
        lr * (1.0 - (1.0 - it / w) * (1.0 - ratio))
    } else {
        lr
    }
}

fn check_stage(stage: Stage, name: &str) {
    let fx = Fixture::open();
    let (steps, _, mult, ..) = fx.recipe();
    let mut t = fx.trainer(stage);
    let batches: Vec<HostBatch> = (0..NUM_BATCHES).map(|i| fx.batch(i)).collect();

    // step 1: the losses and the gradients
    let (parts, grads) = t.gradients(&batches[0]).expect("step 1");
    let loss = |k: &str| fx.scalar(&format!("{name}.{k}"));
    assert_rel(
        &format!("{name} loss_occ"),
        f64::from(parts.loss_occ),
        loss("occ"),
        1e-5,
    );
    assert_rel(
        &format!("{name} loss_depth"),
        f64::from(parts.loss_depth),
        loss("depth"),
        1e-5,
    );
    assert!(
        loss("depth") > 0.0,
        "the fixture's depth maps give no depth target"
    );
    if stage == Stage::Forecast {
        assert_rel(
            &format!("{name} loss_fsa"),
            f64::from(parts.loss_fsa),
            loss("fsa"),
            1e-5,
        );
    }
    assert_rel(
        &format!("{name} loss"),
        f64::from(parts.loss),
        loss("loss"),
        1e-5,
    );

    // a parameter the reference gives no gradient comes back as NaN
    let expected: HostState = fx
        .recorded(&t, &format!("{name}.grad"), |k, w| {
            if k.ends_with("num_batches_tracked") {
                w.clone()
            } else {
                nan_like(w)
            }
        })
        .into_iter()
        .filter(|(p, _)| !occ_train::state::is_running_stat(p))
        .collect();
    let got = grads_to_host(&grads);
    let has_grad = |e: &HostTensor| !e.data.iter().all(|v| v.is_nan());
    for (p, e) in &expected {
        match (has_grad(e), got.contains_key(p)) {
            (false, true) => panic!("{name}: {p} has a gradient, the reference none"),
            (true, false) => panic!("{name}: {p} has no gradient, the reference has one"),
            _ => {}
        }
    }
    let frozen = |p: &str| p.starts_with("img_backbone") || p.starts_with("img_neck");
    match stage {
        Stage::Forecast => assert!(
            !got.keys().any(|p| frozen(p)),
            "stage 2: the frozen encoder has gradients"
        ),
        Stage::Current => {
            assert!(got.keys().any(|p| frozen(p)), "stage 1 trains the encoder");
            assert!(
                !got.keys().any(|p| p.starts_with("forecast_head")),
                "stage 1: no forecaster gradient"
            );
        }
    }
    // where a gradient is off by more than 1e-4 of its scale, allow 8x the reference's own
    // float32 error on it (the gradients that are zero in exact arithmetic: attention key
    // biases, conv biases before a train-mode BatchNorm, ...; and deep-encoder rounding)
    let err32 = fx.err32(&t, name);
    let noisy = assert_tensors(
        &format!("{name} gradient"),
        &got,
        &expected,
        |p| !got.contains_key(p),
        |p| 8.0 * err32.get(p).map_or(0.0, |e| f64::from(e.data[0])),
    );
    eprintln!(
        "{name}: {} of {} gradients within 1e-4 of their scale, {} within 8x the reference's float32 error",
        got.len() - noisy.len(),
        got.len(),
        noisy.len()
    );

    // the rest of step 1, then the trajectory; the state after an update within
    // [`update_allowance`] (2 learning rates where the gradient's sign is noise, else 1e-3)
    let sign_noise = |p: &str, lr_sum: f64| update_allowance(p, &noisy, lr_sum, mult);
    let norms = fx.f64s(&format!("{name}.grad_norms"));
    let losses = fx.f64s(&format!("{name}.losses"));
    let (norm, _) = t.apply_gradients(grads, 1);
    assert_rel(&format!("{name} step 1 grad norm"), norm, norms[0], 1e-4);
    if stage == Stage::Forecast {
        let after = fx.recorded(&t, &format!("{name}.step1"), |_, w| w.clone());
        let lr0 = lr_at(&fx, 0, 1.0);
        assert_tensors(
            &format!("{name} state after step 1"),
            &host_state(&t.model),
            &after,
            |_| false,
            |p| sign_noise(p, lr0),
        );
    }
    // every step within 1e-3 (loss) and 1e-2 (gradient norm) of the reference, or within 4x
    // the reference's own float32 drift (its distance from its float64 run) where that is
    // larger, for as long as the reference is reproducible itself: once its float32 and float64
    // runs part by more than 1e-4, the trajectory is chaotic (stage 1 from step 9, the trained
    // tiny encoder's train-mode BatchNorm over 2 images; docs/training-parity.md, "Training
    // parity with PyTorch") and the later steps are printed, not compared
    let losses64 = fx.f64s(&format!("{name}.losses64"));
    let norms64 = fx.f64s(&format!("{name}.grad_norms64"));
    let parts = |a: f64, b: f64, by: f64| (a - b).abs() > by * b.abs();
    let reproducible = (0..steps)
        .position(|i| parts(losses[i], losses64[i], 1e-4))
        .unwrap_or(steps);
    // in stage 1 the gradient norm turns chaotic first (its float32 and float64 runs part by
    // 6.8e-3 at step 5, the losses only at step 9), so it is compared while they agree to 1e-3;
    // stage 2's drift stays small enough to compare all 20 (within 4x of it)
    let norms_reproducible = match stage {
        Stage::Current => (0..steps)
            .position(|i| parts(norms[i], norms64[i], 1e-3))
            .unwrap_or(steps),
        Stage::Forecast => steps,
    };
    let within = |label: &str, step: usize, got: f64, r32: f64, r64: f64, base: f64| -> bool {
        let tol = (base * r32.abs()).max(4.0 * (r32 - r64).abs());
        let diff = (got - r32).abs();
        assert!(
            diff <= tol,
            "{name} step {}: {label} {got} vs {r32} (float64 {r64}): |diff| {diff:.3e} > {tol:.3e}",
            step + 1
        );
        diff <= base * r32.abs()
    };
    let mut strict = 0;
    for step in 1..steps {
        let (parts, norm, _) = t.train_step(&batches[step % NUM_BATCHES]).expect("step");
        let loss = f64::from(parts.loss);
        eprintln!(
            "{name} step {:>2}: loss {loss:.6} vs {:.6} (float64 {:.6}), grad norm {norm:.4} vs {:.4} (float64 {:.4})",
            step + 1,
            losses[step],
            losses64[step],
            norms[step],
            norms64[step]
        );
        // the gradient norm sums the rounding of every gradient and follows the sensitive
        // DepthNet gradients (see the module docs), so it gets 1e-2
        if step < reproducible {
            let a = within("loss", step, loss, losses[step], losses64[step], 1e-3);
            let b = step >= norms_reproducible
                || within("grad norm", step, norm, norms[step], norms64[step], 1e-2);
            strict += usize::from(a && b);
        }
        if step == 2 && stage == Stage::Forecast {
            let ema = t.ema.as_ref().expect("ema").to_host();
            let expected = fx.recorded(&t, &format!("{name}.ema3"), |_, w| w.clone());
            // the EMA mixes the (identical) initial state with weight prod(d), the parameters
            // of steps 1..3 with the rest
            let (.., ema_init) = fx.recipe();
            let kept: f64 = (1..=3)
                .map(|k| 0.999 * (1.0 - (-((ema_init + k) as f64) / 2000.0).exp()))
                .product();
            let lr3: f64 = (0..3).map(|s| lr_at(&fx, s, 1.0)).sum::<f64>() * (1.0 - kept);
            assert_tensors(
                &format!("{name} EMA after step 3"),
                &ema,
                &expected,
                |_| false,
                |p| sign_noise(p, lr3),
            );
        }
    }
    eprintln!(
        "{name}: losses of steps 1..{reproducible} compared (the reference reproducible to 1e-4), \
         gradient norms of steps 1..{}; {strict} of {} within 1e-3 (loss) and 1e-2 (grad norm)",
        norms_reproducible.min(reproducible),
        reproducible.saturating_sub(1)
    );
    match stage {
        // stage 2 is well conditioned: the whole trajectory, each step within 1e-3 / 1e-2
        Stage::Forecast => {
            assert_eq!(
                reproducible, steps,
                "{name}: the reference trajectory is reproducible"
            );
            assert_eq!(
                norms_reproducible, steps,
                "{name}: reproducible gradient norms"
            );
            assert_eq!(strict, steps - 1, "{name}: every step within 1e-3 / 1e-2");
        }
        Stage::Current => assert!(
            reproducible >= 5,
            "{name}: only {reproducible} steps compared"
        ),
    }
    // a trajectory that barely moves would not test the updates
    let moved = (losses[steps - 1] - losses[0]).abs() / losses[0].abs();
    assert!(
        moved > 0.05,
        "{name}: the reference losses move by only {moved:.3e}"
    );
}

#[test]
fn stage2_training_steps_match_pytorch() {
    check_stage(Stage::Forecast, "forecast");
}

#[test]
fn stage1_training_steps_match_pytorch() {
    check_stage(Stage::Current, "current");
}
