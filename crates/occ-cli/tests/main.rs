//! The integration tests of occ-cli, one target (one link) with a module per topic.

mod bench_train;
mod broken_pipe;
mod corruptions;
mod device;
mod disk_full;
mod eval_compare;
mod eval_record;
mod kill_resume;
mod odd_places;
mod preempt;
mod soak;
mod view;

/// Runs the `forecastocc` binary with `args`, asserts that it succeeded (showing its stderr
/// otherwise) and returns its stdout.
fn forecastocc_ok(args: &[&str]) -> String {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_forecastocc"))
        .args(args)
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}
