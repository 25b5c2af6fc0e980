//! One weights loader for `predict` (occ-train `weights`): the same model as a training
//! checkpoint and as a burnpack file gives byte-identical forecasts; architecture-less files
//! need a preset; weights of another model fail naming tensors; inference reads neither
//! `gts/` nor the LiDAR files; `compat` reproduces the official horizon lifting
//! (official-spec.md §1.7).

use std::path::{Path, PathBuf};

use burn::prelude::Device;
use indicatif::ProgressBar;
use occ_data::npz::NpzReader;
use occ_data::nuscenes::Split;
use occ_model::import::pth::save_bpk;
use occ_synth::{NuScenesSynthConfig, write_nuscenes};
use occ_train::trainer::NoProgress;
use occ_train::{
    Architecture, PredictOptions, PredictSummary, Stage, TrainConfig, WeightsFormat, load_trained,
    predict_with, train,
};

fn semantics(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".npz"))
        .collect();
    names.sort();
    names
        .into_iter()
        .map(|n| {
            let mut npz = NpzReader::open(dir.join(&n)).expect("open npz");
            let a = npz.read("semantics").expect("semantics");
            (n, a.into_u8().expect("uint8"))
        })
        .collect()
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read dir") {
        let e = e.expect("entry");
        let dst = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_tree(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).expect("copy");
        }
    }
}

fn run(weights: &Path, data: &Path, opts: &PredictOptions) -> (PredictSummary, tempfile::TempDir) {
    let out = tempfile::tempdir().expect("tempdir");
    let s = predict_with(
        weights,
        data,
        Split::Val,
        out.path(),
        opts,
        &ProgressBar::hidden(),
    )
    .expect("predict");
    (s, out)
}

fn err(weights: &Path, data: &Path, opts: &PredictOptions) -> String {
    let out = tempfile::tempdir().expect("tempdir");
    let e = predict_with(
        weights,
        data,
        Split::Val,
        &out.path().join("pred"),
        opts,
        &ProgressBar::hidden(),
    )
    .expect_err("must fail");
    assert!(
        !out.path().join("pred").exists(),
        "a failed predict leaves no folder"
    );
    e.to_string()
}

fn preset(name: &str) -> PredictOptions {
    PredictOptions {
        architecture: Some(Architecture::Preset(name.into())),
        ..PredictOptions::default()
    }
}

#[test]
fn every_weights_format_predicts_and_inference_needs_no_labels_or_lidar() {
    let data = tempfile::tempdir().expect("tempdir");
    let synth = NuScenesSynthConfig {
        seed: 3,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    };
    write_nuscenes(&synth, data.path(), &ProgressBar::hidden()).expect("synth");
    let runs = tempfile::tempdir().expect("tempdir");
    let cfg = TrainConfig {
        preset: "tiny".into(),
        stage: Stage::Current,
        max_steps: Some(1),
        lr: 1e-3,
        warmup_iters: 0,
        workers: 1,
        checkpoint_every: 0,
        ..TrainConfig::default()
    };
    let s = train(&cfg, data.path(), runs.path(), &NoProgress).expect("train");
    let ckpt = s.checkpoint.expect("checkpoint");
    let (a, out_a) = run(&ckpt, data.path(), &PredictOptions::default());
    assert_eq!(a.weights_format, WeightsFormat::Checkpoint);
    assert_eq!(a.lifting, "all");
    assert!(a.used_ema);
    let expected = semantics(out_a.path());
    assert_eq!(expected.len(), 2);

    // the same (EMA) weights as a burnpack file named `.pth`: found by content, same bytes out
    let t = load_trained(&ckpt, true, &Device::flex()).expect("load");
    let bpk: PathBuf = runs.path().join("tiny_weights.pth");
    save_bpk(&t.model, &bpk).expect("save bpk");
    let (b, out_b) = run(&bpk, data.path(), &preset("tiny"));
    assert_eq!(b.weights_format, WeightsFormat::Burnpack);
    assert_eq!(b.architecture, "preset tiny");
    assert_eq!(semantics(out_b.path()), expected, "burnpack vs checkpoint");

    // fine-tuning from a burnpack starts from every one of its weights, forecaster included
    let init = TrainConfig {
        stage: Stage::Forecast,
        init_from: Some(bpk.clone()),
        ..cfg.clone()
    };
    let trainer = occ_train::trainer::Trainer::new(&init).expect("init from burnpack");
    let values = |m: &occ_model::ForecastOcc| -> Vec<(String, Vec<f32>)> {
        occ_train::state::float_entries(m)
            .into_iter()
            .map(|e| {
                (
                    e.path,
                    e.value.into_data().try_to_vec::<f32>().expect("f32"),
                )
            })
            .collect()
    };
    let (started, source) = (values(&trainer.model), values(&t.model));
    assert_eq!(started.len(), source.len());
    assert!(started.iter().any(|(p, _)| p.starts_with("forecast_head")));
    assert_eq!(started, source, "init_from a burnpack: all weights");
    // and which parameters train (the frozen image encoder) is the fresh model's
    let grads = |m: &occ_model::ForecastOcc| -> Vec<(String, bool)> {
        occ_train::state::float_entries(m)
            .into_iter()
            .map(|e| (e.path, e.require_grad))
            .collect()
    };
    let fresh = occ_train::trainer::Trainer::new(&TrainConfig {
        init_from: None,
        ..init.clone()
    })
    .expect("fresh");
    assert_eq!(grads(&trainer.model), grads(&fresh.model));
    assert!(
        grads(&fresh.model).iter().any(|(_, g)| !g),
        "something is frozen"
    );
    let fine = tempfile::tempdir().expect("tempdir");
    let tuned = train(&init, data.path(), fine.path(), &NoProgress).expect("one stage-2 step");
    assert_eq!(tuned.steps, 1);
    assert!(tuned.first_loss.is_some_and(f32::is_finite));

    // stage 1 from image-backbone weights alone (what `import --kind timm-effnet-b3` writes)
    let bb = runs.path().join("backbone.bpk");
    save_bpk(&t.model.img_backbone, &bb).expect("save backbone");
    let with_bb = TrainConfig {
        init_image_encoder: Some(bb.clone()),
        ..cfg.clone()
    };
    let started = occ_train::trainer::Trainer::new(&with_bb).expect("init image encoder");
    let backbone = |m: &occ_model::ForecastOcc| -> Vec<(String, Vec<f32>)> {
        values(m)
            .into_iter()
            .filter(|(p, _)| p.starts_with("img_backbone"))
            .collect()
    };
    assert!(!backbone(&t.model).is_empty());
    assert_eq!(backbone(&started.model), backbone(&t.model));
    // a whole-model file is not an image backbone
    let e = occ_train::trainer::Trainer::new(&TrainConfig {
        init_image_encoder: Some(ckpt.clone()),
        ..cfg.clone()
    })
    .err()
    .expect("a checkpoint is refused")
    .to_string();
    assert!(e.contains("--init-from"), "{e}");
    let e = occ_train::trainer::Trainer::new(&TrainConfig {
        init_image_encoder: Some(bpk.clone()),
        ..cfg.clone()
    })
    .err()
    .expect("a whole-model burnpack is refused")
    .to_string();
    assert!(e.contains("does not fit the model's image backbone"), "{e}");
    assert!(e.len() < 1_000, "a short message: {e}");

    // camera-only inference: no gts/, no LIDAR_TOP files, the same forecasts
    let bare = tempfile::tempdir().expect("tempdir");
    copy_tree(data.path(), bare.path());
    std::fs::remove_dir_all(bare.path().join("gts")).expect("rm gts");
    std::fs::remove_dir_all(bare.path().join("samples/LIDAR_TOP")).expect("rm lidar");
    let pictured = PredictOptions {
        pngs: 1,
        ..PredictOptions::default()
    };
    let (c, out_c) = run(&ckpt, bare.path(), &pictured);
    assert_eq!(c.files, 2);
    assert_eq!(
        c.pngs.len(),
        1,
        "the picture shows no GT then, but is drawn"
    );
    assert_eq!(
        semantics(out_c.path()),
        expected,
        "without labels and LiDAR"
    );

    // official horizon lifting: +2 s and +3 s see the same (zero) volumes
    let compat = PredictOptions {
        compat: true,
        ..PredictOptions::default()
    };
    let (d, out_d) = run(&ckpt, data.path(), &compat);
    assert_eq!(d.lifting, "official_compat");
    let n = 200 * 200 * 16;
    for (name, sem) in semantics(out_d.path()) {
        assert_eq!(sem[n..2 * n], sem[2 * n..], "{name}: compat +2 s vs +3 s");
    }

    // errors that name the problem
    let e = err(&bpk, data.path(), &PredictOptions::default());
    assert!(
        e.contains("--preset") && e.contains("tiny_weights.pth"),
        "{e}"
    );
    let e = err(&bpk, data.path(), &preset("demo"));
    assert!(e.contains("does not fit the architecture"), "{e}");
    let e = err(&bpk, data.path(), &preset("no_such_preset"));
    assert!(
        e.contains("unknown preset") && e.contains("official_nuscenes"),
        "{e}"
    );
    let e = err(&ckpt, data.path(), &preset("demo"));
    assert!(e.contains("carries its own model config"), "{e}");
    // a PyTorch file of another model (a SECONDFPN neck + head only)
    let other = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../occ-model/tests/fixtures/import/mmcv_neck_head.pth");
    let e = err(&other, data.path(), &preset("tiny"));
    assert!(
        e.contains("PyTorch checkpoint") && e.contains("does not fit the architecture"),
        "{e}"
    );
    assert!(e.contains("missing: ") && e.contains("more missing"), "{e}");
    assert!(e.lines().count() < 60, "shortened, not every key: {e}");
}

#[test]
fn an_official_layout_pth_predicts_like_its_import_and_fine_tunes() {
    // the parity fixture's weights in an mmcv container (tools/parity/export_fixtures.py
    // tiny_pth) and its architecture as a model file
    let fixture =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../occ-model/tests/fixtures/forecastocc_tiny");
    let pth = fixture.join("official.pth");
    let toml = fixture.join("model.toml");
    let data = tempfile::tempdir().expect("tempdir");
    let synth = NuScenesSynthConfig {
        seed: 4,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    };
    write_nuscenes(&synth, data.path(), &ProgressBar::hidden()).expect("synth");
    let opts = PredictOptions {
        architecture: Some(Architecture::ModelFile(toml.clone())),
        ..PredictOptions::default()
    };
    let (a, out_a) = run(&pth, data.path(), &opts);
    assert_eq!(a.weights_format, WeightsFormat::Pth);
    assert!(a.architecture.contains("model.toml"), "{}", a.architecture);
    assert_eq!(a.files, 2);
    let from_pth = semantics(out_a.path());
    // the forecasts are not trivial: the fixture's weights are amplified to spread the logits
    let classes: std::collections::BTreeSet<u8> = from_pth
        .iter()
        .flat_map(|(_, s)| s.iter().copied())
        .collect();
    assert!(classes.len() > 2, "{classes:?}");
    // lifting every horizon (the default) makes +2 s and +3 s differ; compat makes them equal
    let n = 200 * 200 * 16;
    assert!(
        from_pth.iter().any(|(_, s)| s[n..2 * n] != s[2 * n..]),
        "default lifting: +2 s and +3 s differ somewhere"
    );
    let compat = PredictOptions {
        compat: true,
        ..opts.clone()
    };
    let (_, out_c) = run(&pth, data.path(), &compat);
    for (name, sem) in semantics(out_c.path()) {
        assert_eq!(sem[n..2 * n], sem[2 * n..], "{name}: compat +2 s vs +3 s");
    }

    // `forecastocc import` of the same file, then predict from the burnpack: the same bytes
    let cfg = occ_model::ForecastOccConfig::from_toml_file(&toml).expect("model file");
    let dir = tempfile::tempdir().expect("tempdir");
    let bpk = dir.path().join("official.bpk");
    occ_model::import::pth::import_to_bpk(
        &pth,
        &bpk,
        occ_model::import::pth::CheckpointKind::Official,
        &cfg,
    )
    .expect("import");
    let (_, out_b) = run(&bpk, data.path(), &opts);
    assert_eq!(
        semantics(out_b.path()),
        from_pth,
        ".pth in memory vs imported .bpk"
    );

    // fine-tuning from the official-layout file: one stage-2 step from every weight
    let tune = TrainConfig {
        model_toml: Some(std::fs::read_to_string(&toml).expect("read toml")),
        stage: Stage::Forecast,
        init_from: Some(pth.clone()),
        max_steps: Some(1),
        lr: 1e-4,
        warmup_iters: 0,
        workers: 1,
        checkpoint_every: 0,
        ..TrainConfig::default()
    };
    let run_dir = tempfile::tempdir().expect("tempdir");
    let s = train(&tune, data.path(), run_dir.path(), &NoProgress).expect("fine-tune");
    assert_eq!(s.steps, 1);
    assert!(s.first_loss.is_some_and(f32::is_finite));
}
