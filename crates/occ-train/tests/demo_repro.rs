//! The demo trains a fixed number of steps, so one seed gives the same runs: two
//! [`occ_train::demo_training`] calls at a small step scale on a synthetic nuScenes + Occ3D set
//! give bit-identical losses and byte-identical forecasts, and a re-run with the same scale
//! trains nothing (official-spec.md §10 recipe, scaled down in `occ_train::demo`).

use std::path::Path;

use indicatif::ProgressBar;
use occ_data::nuscenes::Split;
use occ_model::DeviceChoice;
use occ_synth::{NuScenesSynthConfig, write_nuscenes};
use occ_train::demo::{DEMO_STEPS, DemoRunKind, demo_steps};
use occ_train::trainer::NoProgress;
use occ_train::{demo_training, predict};

/// Loss columns of a `metrics.jsonl` (everything but the timings), as bits.
fn losses(path: &Path) -> Vec<Vec<u64>> {
    std::fs::read_to_string(path)
        .expect("metrics")
        .lines()
        .map(|l| {
            let v: serde_json::Value = serde_json::from_str(l).expect("json line");
            [
                "step",
                "loss",
                "loss_occ",
                "loss_depth",
                "loss_fsa",
                "grad_norm",
                "lr",
            ]
            .iter()
            .map(|k| v[*k].as_f64().expect(k).to_bits())
            .collect()
        })
        .collect()
}

#[test]
fn two_demo_runs_with_one_seed_are_bit_identical() {
    let data = tempfile::tempdir().expect("tempdir");
    let config = NuScenesSynthConfig {
        seed: 2,
        num_scenes: 2,
        keyframes_per_scene: 8,
        image_size: (96, 54),
        ..Default::default()
    };
    write_nuscenes(&config, data.path(), &ProgressBar::hidden()).expect("synth");
    // 2 steps of stage 1, 1 of each stage-2 run
    let scale = 2.0 / DEMO_STEPS[0] as f64;
    assert_eq!(demo_steps(DemoRunKind::Stage1, scale), 2);
    let roots = [
        tempfile::tempdir().expect("a"),
        tempfile::tempdir().expect("b"),
    ];
    let runs: Vec<_> = roots
        .iter()
        .map(|r| {
            demo_training(
                data.path(),
                r.path(),
                scale,
                9,
                DeviceChoice::Cpu,
                &NoProgress,
            )
            .expect("demo")
        })
        .collect();
    for kind in DemoRunKind::ALL {
        let [a, b] =
            [0, 1].map(|i| losses(&roots[i].path().join(kind.dir_name()).join("metrics.jsonl")));
        assert!(!a.is_empty(), "{kind:?} trained no step");
        assert_eq!(a, b, "{kind:?}: losses differ between two runs of one seed");
    }
    assert_eq!(runs[0].forecastocc.steps, runs[1].forecastocc.steps);
    let forecasts: Vec<Vec<(String, Vec<u8>)>> = (0..2)
        .map(|i| {
            let out = roots[i].path().join("pred");
            predict(
                &runs[i].forecastocc.checkpoint,
                data.path(),
                Split::Val,
                &out,
                &ProgressBar::hidden(),
            )
            .expect("predict");
            let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(&out)
                .expect("pred dir")
                .filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == "npz"))
                .map(|e| {
                    (
                        e.file_name().to_string_lossy().into_owned(),
                        std::fs::read(e.path()).expect("npz"),
                    )
                })
                .collect();
            files.sort();
            files
        })
        .collect();
    assert!(!forecasts[0].is_empty());
    assert!(
        forecasts[0] == forecasts[1],
        "forecasts differ between two runs of one seed"
    );
    // the same scale again: every run is done, nothing is trained
    let again = demo_training(
        data.path(),
        roots[0].path(),
        scale,
        9,
        DeviceChoice::Cpu,
        &NoProgress,
    )
    .expect("again");
    for run in again.runs() {
        assert_eq!(run.summary.steps_this_run, 0, "{:?}", run.kind);
    }
}
