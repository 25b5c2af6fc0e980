//! `forecastocc bench --train`: both stages run, each timed step is counted, the cores used are
//! measured (between 0 and the machine's cores), and the scratch folder is removed.

use std::path::Path;

use crate::{run_ok, s, synth_nuscenes};

#[test]
fn the_training_benchmark_times_both_stages_and_cleans_up() {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("bench_train");
    let _ = std::fs::remove_dir_all(&root);
    let data = root.join("data");
    let json = root.join("bench.json");
    synth_nuscenes(&data, 2, 9, "64x36");
    let out = run_ok(&[
        "bench",
        "--train",
        "--preset",
        "tiny",
        "--warmup",
        "1",
        "--steps",
        "3",
        "--data",
        s(&data),
        "--json",
        s(&json),
    ]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(
        table.contains("| stage1 | tiny |") && table.contains("| stage2 | tiny |"),
        "{table}"
    );
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&json).expect("json")).expect("parses");
    let cores = report["available_cores"].as_f64().expect("cores");
    for stage in report["stages"].as_array().expect("stages") {
        assert_eq!(stage["steps"].as_u64(), Some(3), "{stage}");
        let median = stage["median_step_s"].as_f64().expect("median");
        let min = stage["min_step_s"].as_f64().expect("min");
        assert!(min > 0.0 && min <= median, "{stage}");
        let used = stage["cores_used"].as_f64().expect("cores_used");
        assert!(used > 0.05 && used <= cores + 0.5, "{used} of {cores}");
        assert!(stage["parameters"].as_u64().expect("params") > 100_000);
    }
    let pid_dirs: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .expect("tmp")
        .flatten()
        .filter(|e| {
            e.file_name()
                .to_string_lossy()
                .starts_with("forecastocc-bench-train-")
        })
        .filter(|e| {
            !Path::new(&format!(
                "/proc/{}",
                pid_of(&e.file_name().to_string_lossy())
            ))
            .exists()
        })
        .collect();
    assert!(pid_dirs.is_empty(), "scratch folders left: {pid_dirs:?}");
}

/// The PID in a `forecastocc-bench-train-<pid>` name.
fn pid_of(name: &str) -> String {
    name.rsplit('-').next().unwrap_or("").to_owned()
}
