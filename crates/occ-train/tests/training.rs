//! Learning smoke, resume exactness and stage-1 -> stage-2 initialisation on the tiny preset
//! (CPU, deterministic). STYLE.md §2.7 tier 4.

use std::sync::Arc;
use std::time::Instant;

use occ_model::ForecastOccConfig;
use occ_train::checkpoint::latest_checkpoint;
use occ_train::data::{InMemorySource, SampleSource};
use occ_train::trainer::{NoProgress, checkpoint_dir, train_with_source};
use occ_train::{Stage, TrainConfig};

/// burn's device RNG is process-global (`Device::seed` "may be applied globally"): the training
/// tests reseed it every step, so they must not interleave.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

fn source(num: u64) -> Arc<dyn SampleSource> {
    let cfg = ForecastOccConfig::tiny();
    Arc::new(InMemorySource {
        samples: (0..num)
            .map(|k| crate::common::tiny_sample(&cfg, k))
            .collect(),
    })
}

fn base(stage: Stage) -> TrainConfig {
    TrainConfig {
        preset: "tiny".into(),
        stage,
        epochs: 100,
        lr: 1e-3,
        forecast_lr_mult: 10.0,
        warmup_iters: 0,
        workers: 0,
        checkpoint_every: 0,
        keep_checkpoints: 0,
        seed: 3,
        ..TrainConfig::default()
    }
}

#[test]
fn tiny_loss_falls_on_one_repeated_batch() {
    let _guard = serial();
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = TrainConfig {
        max_steps: Some(12),
        ema: false,
        ..base(Stage::Forecast)
    };
    let t = Instant::now();
    let s = train_with_source(&cfg, source(1), dir.path(), &NoProgress).expect("train");
    eprintln!(
        "stage 2 tiny: {} steps in {:.2}s ({:.3} s/step), loss {:?} -> {:?}",
        s.steps,
        t.elapsed().as_secs_f64(),
        s.mean_step_s,
        s.first_loss,
        s.final_loss
    );
    let (first, last) = (s.first_loss.expect("first"), s.final_loss.expect("last"));
    assert!(last < 0.8 * first, "{first} -> {last}");
    assert!(dir.path().join("loss.svg").is_file());
    let lines = std::fs::read_to_string(dir.path().join("metrics.jsonl")).expect("metrics");
    assert_eq!(lines.lines().count(), 12);
    // stage 2 records the RMS of its alignment targets (a frozen encoder: the same every step)
    let rms: Vec<f64> = lines
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json line");
            v["fsa_target_rms"].as_f64().expect("fsa_target_rms")
        })
        .collect();
    assert!(rms[0] > 0.0 && rms[0].is_finite(), "{rms:?}");
    assert!(
        rms.iter().all(|&r| (r - rms[0]).abs() <= 1e-6 * rms[0]),
        "{rms:?}"
    );
}

#[test]
fn resume_equals_an_uninterrupted_run() {
    let _guard = serial();
    let src = source(3);
    let cfg = |steps: u64, resume: bool| TrainConfig {
        max_steps: Some(steps),
        resume,
        workers: 2,
        ..base(Stage::Forecast)
    };
    let a = tempfile::tempdir().expect("tempdir");
    let b = tempfile::tempdir().expect("tempdir");
    train_with_source(&cfg(4, false), Arc::clone(&src), a.path(), &NoProgress).expect("run a");
    // "killed" after 2 steps, mid-epoch (3 batches per epoch), then resumed to step 4
    let s = train_with_source(&cfg(2, false), Arc::clone(&src), b.path(), &NoProgress).expect("b1");
    assert_eq!(s.steps, 2);
    let s = train_with_source(&cfg(4, true), Arc::clone(&src), b.path(), &NoProgress).expect("b2");
    assert!(s.resumed_from.is_some());
    assert_eq!((s.steps, s.steps_this_run), (4, 2));
    let (_, ca) = latest_checkpoint(&checkpoint_dir(a.path()))
        .expect("a")
        .expect("a ckpt");
    let (_, cb) = latest_checkpoint(&checkpoint_dir(b.path()))
        .expect("b")
        .expect("b ckpt");
    assert_eq!(ca.state.step, 4);
    assert_eq!(ca.state.epoch, 1);
    assert_eq!(ca.state.batch_in_epoch, 1);
    let mut sa = ca.state.clone();
    let mut sb = cb.state.clone();
    sa.elapsed_s = 0.0;
    sb.elapsed_s = 0.0;
    assert_eq!(sa, sb);
    assert!(ca.model == cb.model, "model state differs after resume");
    assert!(ca.optim == cb.optim, "optimizer state differs after resume");
    assert!(ca.ema == cb.ema, "EMA differs after resume");
    let ma = std::fs::read_to_string(a.path().join("metrics.jsonl")).expect("a");
    let mb = std::fs::read_to_string(b.path().join("metrics.jsonl")).expect("b");
    let strip = |s: &str| -> Vec<(u64, f64)> {
        s.lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).expect("json");
                (
                    v["step"].as_u64().expect("step"),
                    v["loss"].as_f64().expect("loss"),
                )
            })
            .collect()
    };
    assert_eq!(strip(&ma), strip(&mb));
}

#[test]
fn stage_two_starts_from_stage_one_except_the_forecaster() {
    let _guard = serial();
    let src = source(1);
    let one = tempfile::tempdir().expect("tempdir");
    let s1 = TrainConfig {
        max_steps: Some(2),
        ema: false,
        ..base(Stage::Current)
    };
    let t = Instant::now();
    let r1 = train_with_source(&s1, Arc::clone(&src), one.path(), &NoProgress).expect("stage 1");
    eprintln!(
        "stage 1 tiny: {:.3} s/step ({:.2}s)",
        r1.mean_step_s,
        t.elapsed().as_secs_f64()
    );
    let ckpt1 = r1.checkpoint.expect("ckpt");
    let stage1 = occ_train::checkpoint::load_checkpoint(&ckpt1).expect("load");
    // stage 1 never touches the forecaster: no optimizer state for it
    assert!(stage1.optim.keys().all(|k| !k.starts_with("forecast_head")));
    assert!(
        stage1
            .optim
            .keys()
            .any(|k| k.starts_with("img_view_transformer"))
    );
    // stage 1 trains the image encoder (train_image_encoder = None: trained in stage 1)
    let is_image_encoder = |k: &String| k.starts_with("img_backbone") || k.starts_with("img_neck");
    assert!(stage1.optim.keys().any(is_image_encoder));
    let two = tempfile::tempdir().expect("tempdir");
    let s2 = TrainConfig {
        max_steps: Some(0),
        epochs: 1,
        init_from: Some(ckpt1),
        seed: 4,
        ..base(Stage::Forecast)
    };
    let r2 = train_with_source(&s2, src, two.path(), &NoProgress).expect("stage 2");
    let stage2 =
        occ_train::checkpoint::load_checkpoint(&r2.checkpoint.expect("ckpt")).expect("load");
    for (k, v) in &stage2.model {
        if k.starts_with("forecast_head") {
            continue;
        }
        assert_eq!(Some(v), stage1.model.get(k), "{k}");
    }
    let fk = stage2
        .model
        .keys()
        .find(|k| k.starts_with("forecast_head"))
        .expect("forecaster");
    assert_ne!(
        stage2.model.get(fk),
        stage1.model.get(fk),
        "forecaster re-initialised"
    );

    // one stage-2 step: the frozen image encoder takes no optimizer state and keeps stage 1's
    // weights (BN running statistics included: eval mode), while the rest moves
    let three = tempfile::tempdir().expect("tempdir");
    let s3 = TrainConfig {
        max_steps: Some(1),
        epochs: 1,
        ..s2
    };
    let r3 = train_with_source(&s3, source(1), three.path(), &NoProgress).expect("stage 2 step");
    let stepped =
        occ_train::checkpoint::load_checkpoint(&r3.checkpoint.expect("ckpt")).expect("load");
    assert!(!stepped.optim.keys().any(is_image_encoder));
    let mut moved = 0;
    for (k, v) in &stepped.model {
        if is_image_encoder(k) {
            assert_eq!(Some(v), stage1.model.get(k), "{k}");
        } else if !k.starts_with("forecast_head") && stage1.model.get(k) != Some(v) {
            moved += 1;
        }
    }
    assert!(
        moved > 10,
        "only {moved} stage-1 entries moved in a stage-2 step"
    );
}

#[test]
fn class_weights_change_the_stage_one_loss_and_stay_deterministic() {
    use occ_train::class_weights::ClassWeighting;
    let _guard = serial();
    let run = |w: ClassWeighting| {
        let dir = tempfile::tempdir().expect("tempdir");
        let cfg = TrainConfig {
            max_steps: Some(2),
            class_weights: w,
            ..base(Stage::Current)
        };
        train_with_source(&cfg, source(2), dir.path(), &NoProgress).expect("train");
        std::fs::read_to_string(dir.path().join("metrics.jsonl"))
            .expect("metrics")
            .lines()
            .map(|l| {
                let v: serde_json::Value = serde_json::from_str(l).expect("json");
                v["loss_occ"].as_f64().expect("loss_occ")
            })
            .collect::<Vec<f64>>()
    };
    let plain = run(ClassWeighting::None);
    let weighted = run(ClassWeighting::InverseSqrt);
    assert_eq!(weighted, run(ClassWeighting::InverseSqrt));
    // the first step sees the same initial logits: a different loss is the weighting's
    assert!(
        (plain[0] - weighted[0]).abs() > 1e-4 * plain[0].abs(),
        "{plain:?} vs {weighted:?}"
    );
    assert!(weighted.iter().all(|l| l.is_finite() && *l > 0.0));
}

/// The tiny preset with the image semantic head (configs/tiny.toml + the top-level key).
fn tiny_with_semantic_head() -> String {
    let text = include_str!("../../../configs/tiny.toml");
    let table = text.find("\n[").expect("a table in tiny.toml");
    format!(
        "{}\nimage_semantic_head = true\n{}",
        &text[..table],
        &text[table..]
    )
}

#[test]
fn the_image_semantic_loss_trains_the_head_and_is_checked() {
    let _guard = serial();
    let cfg = ForecastOccConfig::tiny();
    let [hi, wi] = cfg.img_view_transformer.image_size;
    let pixels = cfg.num_cams * hi * wi;
    // per-pixel classes: road in the lower half of every image, manmade above, a few unlabelled
    let samples = (0..2)
        .map(|k| {
            let mut s = crate::common::tiny_sample(&cfg, k);
            s.semantics = (0..pixels)
                .map(|i| match (i % (hi * wi)) / wi {
                    r if r % 5 == 0 => 255,
                    r if r >= hi / 2 => 11,
                    _ => 15,
                })
                .collect();
            s
        })
        .collect();
    let source: Arc<dyn SampleSource> = Arc::new(InMemorySource { samples });
    let config = TrainConfig {
        model_toml: Some(tiny_with_semantic_head()),
        max_steps: Some(20),
        lr: 1e-2,
        image_semantic_weight: 1.0,
        ..base(Stage::Current)
    };
    let dir = tempfile::tempdir().expect("tempdir");
    train_with_source(&config, source.clone(), dir.path(), &NoProgress).expect("train");
    let losses: Vec<f64> = std::fs::read_to_string(dir.path().join("metrics.jsonl"))
        .expect("metrics")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json");
            v["loss_semantic"].as_f64().expect("loss_semantic")
        })
        .collect();
    assert_eq!(losses.len(), 20);
    // two patterns of two classes: the head learns them
    assert!(
        losses[19] < 0.5 * losses[0],
        "semantic loss did not fall: {losses:?}"
    );

    // without the head, and in stage 2, the weight is refused before anything is written
    for (bad, why) in [
        (
            TrainConfig {
                model_toml: None,
                ..config.clone()
            },
            "image_semantic_head",
        ),
        (
            TrainConfig {
                stage: Stage::Forecast,
                ..config.clone()
            },
            "stage-1",
        ),
    ] {
        let dir = tempfile::tempdir().expect("tempdir");
        let err = train_with_source(&bad, source.clone(), &dir.path().join("run"), &NoProgress)
            .expect_err("refused");
        assert!(err.to_string().contains(why), "{err}");
        assert!(!dir.path().join("run").exists());
    }
}

/// The first step's metrics line of a stage-2 run of `cfg` (before any update, so runs that
/// differ only in their loss switches see the same model and batch).
fn first_step(cfg: TrainConfig) -> serde_json::Value {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = TrainConfig {
        max_steps: Some(1),
        ema: false,
        ..cfg
    };
    train_with_source(&cfg, source(1), dir.path(), &NoProgress).expect("train");
    let lines = std::fs::read_to_string(dir.path().join("metrics.jsonl")).expect("metrics");
    serde_json::from_str(lines.lines().next().expect("a line")).expect("json")
}

#[test]
fn the_loss_ablation_switches_choose_what_is_trained_on() {
    let _guard = serial();
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    let both = first_step(base(Stage::Forecast));
    let reg_only = first_step(TrainConfig {
        fsa_cosine: false,
        ..base(Stage::Forecast)
    });
    let cos_only = first_step(TrainConfig {
        fsa_regression: false,
        ..base(Stage::Forecast)
    });
    // the two terms add up to the official alignment loss
    let (b, r, c) = (
        f(&both, "loss_fsa"),
        f(&reg_only, "loss_fsa"),
        f(&cos_only, "loss_fsa"),
    );
    assert!(r > 0.0 && c > 0.0, "{r} {c}");
    assert!((r + c - b).abs() <= 1e-4 * b, "{r} + {c} != {b}");
    // task loss off: still logged, not in the total
    let no_task = first_step(TrainConfig {
        task_loss: false,
        ..base(Stage::Forecast)
    });
    assert!(f(&no_task, "loss_occ") > 0.0);
    let total = f(&no_task, "loss");
    let rest = f(&no_task, "loss_fsa") + f(&no_task, "loss_depth");
    assert!(
        (total - rest).abs() <= 1e-5 * total.max(1.0),
        "{total} vs {rest}"
    );
    assert!((f(&both, "loss") - total - f(&both, "loss_occ")).abs() <= 1e-4 * total.max(1.0));
    // switches that leave nothing to train are refused, naming the keys
    let dir = tempfile::tempdir().expect("tempdir");
    for (cfg, key) in [
        (
            TrainConfig {
                fsa_regression: false,
                fsa_cosine: false,
                ..base(Stage::Forecast)
            },
            "fsa_weight",
        ),
        (
            TrainConfig {
                task_loss: false,
                ..base(Stage::Current)
            },
            "task_loss",
        ),
        (
            TrainConfig {
                task_loss: false,
                fsa_weight: 0.0,
                ..base(Stage::Forecast)
            },
            "task_loss",
        ),
    ] {
        let err = train_with_source(&cfg, source(1), dir.path(), &NoProgress)
            .expect_err("refused")
            .to_string();
        assert!(err.contains(key), "{err}");
    }
}
