//! Probes the Future-State-Alignment training of stage 2 (diagnostics, release runs):
//!
//! ```text
//! cargo run --release -p occ-train --example fsa_probe -- \
//!     TRAIN_CONFIG.json DATA SAMPLES STEPS [FORECAST_LR_MULT]
//! ```
//!
//! Starts from a run's `config.json` (its `init_from` stage-1 checkpoint), takes the first
//! `SAMPLES` train windows without augmentation and trains on them, cycling, for `STEPS` steps
//! (EMA off). Every 25 steps it prints, on the first window in eval mode:
//! - the unweighted alignment loss of every decoder layer (smooth-L1 + cosine term);
//! - the same loss of three reference forecasts that need no learning: the current frame's
//!   features repeated for every horizon ("copy"), all zeros, and the best forecast that
//!   ignores the input (per horizon and channel, the target's mean: "const");
//! - the targets' RMS and their spread over cameras and positions, next to the forecast's.
//!
//! An overfit of one window (`SAMPLES = 1`) tells whether the forecaster can fit its targets at
//! all; the copy reference tells whether a learnt forecast beats standing still.

use std::path::PathBuf;

use burn::prelude::*;
use occ_data::nuscenes::Split;
use occ_model::ForwardMode;
use occ_train::data::{HostBatch, SampleSource, SourceMode, WindowSource};
use occ_train::losses::fsa_layer_loss;
use occ_train::trainer::{Trainer, collate};
use occ_train::{Stage, TrainConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: fsa_probe TRAIN_CONFIG.json DATA SAMPLES STEPS [FORECAST_LR_MULT]";
    let (cfg_path, data, samples, steps): (PathBuf, PathBuf, usize, u64) = match args.as_slice() {
        [c, d, s, n] | [c, d, s, n, _] => (c.into(), d.into(), s.parse()?, n.parse()?),
        _ => return Err(usage.into()),
    };
    if samples == 0 {
        return Err("SAMPLES must be at least 1".into());
    }
    let mut config: TrainConfig = serde_json::from_str(&std::fs::read_to_string(&cfg_path)?)?;
    config.stage = Stage::Forecast;
    config.ema = false;
    config.resume = false;
    config.max_steps = Some(steps);
    config.time_budget_s = None;
    config.data.augment = false;
    if let Some(m) = args.get(4) {
        config.forecast_lr_mult = m.parse()?;
    }
    let model_cfg = config.model_config()?;
    let mode = SourceMode {
        with_future: true,
        augment: false,
        with_depth: config.data.depth,
        with_labels: true,
        with_semantics: false,
    };
    let source = WindowSource::open(&model_cfg, &config.data, &data, Split::Train, mode)?;
    let windows: Vec<_> = (0..samples.min(source.len()))
        .map(|i| source.get(i, 0))
        .collect::<Result<_, _>>()?;
    if windows.is_empty() {
        return Err("the train split has no windows".into());
    }
    let mut trainer = Trainer::new(&config)?;
    let probe = HostBatch {
        indices: vec![0],
        samples: vec![windows[0].clone()],
    };
    println!(
        "per probe: a line with the references and target statistics, then step, weighted \
         alignment loss, per-layer unweighted losses, copy and zeros references"
    );
    for step in 0..=steps {
        if step % 25 == 0 {
            report(&trainer, &probe, step)?;
        }
        if step == steps {
            break;
        }
        let k = (step as usize) % windows.len();
        let batch = HostBatch {
            indices: vec![k],
            samples: vec![windows[k].clone()],
        };
        let (parts, norm, _) = trainer.train_step(&batch)?;
        if step % 25 == 0 {
            println!(
                "  train step {step}: occ {:.4} fsa {:.3} grad_norm {norm:.2}",
                parts.loss_occ, parts.loss_fsa
            );
        }
    }
    Ok(())
}

fn report(
    trainer: &Trainer,
    probe: &HostBatch,
    step: u64,
) -> Result<(), Box<dyn std::error::Error>> {
    let model = trainer.model.clone().valid();
    let device = Device::flex();
    let inputs = collate(&trainer.model_cfg, probe, Stage::Forecast, &device)?;
    let out = model.forward(&inputs.input, ForwardMode::Train);
    let target = out.future_targets.clone().ok_or("no alignment targets")?;
    let variant = trainer.config.fsa_variant;
    let val = |t: Tensor<1>| t.into_scalar::<f32>();
    let layers: Vec<f32> = out
        .forecast_per_layer
        .iter()
        .map(|p| val(fsa_layer_loss(p.clone(), target.clone(), variant)))
        .collect();
    // the current frame's neck features, repeated for every horizon
    let nh = trainer.model_cfg.num_horizons();
    let [b, _, n, _, hi, wi] = inputs.input.images.dims();
    let cur = inputs
        .input
        .images
        .clone()
        .narrow(1, 0, 1)
        .reshape([b * n, 3, hi, wi]);
    let cur = model.encode_images(cur).neck;
    let [_, c, h, w] = cur.dims();
    let copy = cur.reshape([b, n, c, h, w]).repeat_dim(0, nh);
    let copy_l = val(fsa_layer_loss(copy.clone(), target.clone(), variant));
    let zero_l = val(fsa_layer_loss(copy.zeros_like(), target.clone(), variant));
    // best query-independent forecast: per (horizon, channel) mean over cameras and tokens
    let [items, _, _, _, _] = target.dims();
    let mean = target
        .clone()
        .swap_dims(1, 2)
        .reshape([items, c, n * h * w])
        .mean_dim(2)
        .reshape([items, 1, c, 1, 1])
        .expand([items, n, c, h, w]);
    let const_l = val(fsa_layer_loss(mean, target.clone(), variant));
    // spread over cameras and tokens of the last layer's forecast vs the target's
    let spread = |x: Tensor<5>| {
        let x = x.swap_dims(1, 2).reshape([items, c, n * h * w]);
        val(x.var(2).sqrt().mean())
    };
    let last = out.forecast_per_layer.last().cloned().ok_or("no layers")?;
    let (sp_pred, sp_tgt) = (spread(last), spread(target.clone()));
    let rms = val(target.clone().powf_scalar(2.0).mean().sqrt());
    println!(
        "       const {const_l:.4} | target rms {rms:.5} | spread over cameras and positions: \
         forecast {sp_pred:.4} target {sp_tgt:.4}"
    );
    let weighted: f32 = layers.iter().sum::<f32>() * trainer.config.fsa_weight as f32;
    let layers: Vec<String> = layers.iter().map(|v| format!("{v:.4}")).collect();
    println!(
        "{step:5}  fsa_weighted {weighted:.3} | {} | copy {copy_l:.4} zeros {zero_l:.4}",
        layers.join(" ")
    );
    Ok(())
}
