//! `--device` (occ_model::device): a GPU kind in a binary built without the `gpu` feature is a
//! clear error naming the feature and the build command, on every command that takes it, and an
//! unknown kind is rejected by the argument parser with the list of kinds. `--precision f16` /
//! `bf16` on the CPU is refused with the reason (occ_model::precision).

use std::process::Command;

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_forecastocc"))
        .args(args)
        .output()
        .expect("runs");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[cfg(not(feature = "gpu"))]
#[test]
fn a_gpu_device_without_the_feature_names_the_build_command() {
    let data = tempfile::tempdir().expect("tempdir");
    let out = tempfile::tempdir().expect("tempdir");
    let data_s = data.path().to_str().expect("utf-8");
    let run_dir = out.path().join("run");
    let run_s = run_dir.to_str().expect("utf-8");
    let pred = out.path().join("pred");
    let pred_s = pred.to_str().expect("utf-8");
    for args in [
        vec!["bench", "--preset", "tiny", "--device", "gpu"],
        vec!["bench", "--preset", "tiny", "--device", "gpu-cpu"],
        vec![
            "train", "--preset", "tiny", "--data", data_s, "--run", run_s, "--device", "gpu:0",
        ],
        vec![
            "predict",
            "--weights",
            run_s,
            "--data",
            data_s,
            "--out",
            pred_s,
            "--device",
            "gpu",
        ],
    ] {
        let (ok, stderr) = run(&args);
        assert!(!ok, "{args:?} succeeded");
        assert!(
            stderr.contains("cargo feature `gpu`")
                && stderr.contains("cargo build --release -p occ-cli --features gpu"),
            "{args:?}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
    assert!(
        !run_dir.exists(),
        "a refused train left {}",
        run_dir.display()
    );
}

#[test]
fn an_unknown_device_is_rejected_with_the_kinds() {
    let (ok, stderr) = run(&["bench", "--preset", "tiny", "--device", "cuda"]);
    assert!(!ok);
    assert!(
        stderr.contains("expected cpu, gpu, gpu:N (N = 0, 1, ...) or gpu-cpu"),
        "{stderr}"
    );
}

#[test]
fn reduced_precision_on_the_cpu_and_an_unknown_precision_are_clear_errors() {
    for p in ["f16", "bf16"] {
        let (ok, stderr) = run(&["bench", "--preset", "tiny", "--precision", p]);
        assert!(!ok, "--precision {p} on the CPU succeeded");
        assert!(
            stderr.contains(&format!("--precision {p} on --device cpu"))
                && stderr.contains("the CPU engine computes in float32"),
            "{p}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{p}: {stderr}");
    }
    let (ok, stderr) = run(&["bench", "--preset", "tiny", "--precision", "f8"]);
    assert!(!ok);
    assert!(stderr.contains("expected f32, f16 or bf16"), "{stderr}");
}
