//! One-shot measurement of one inference forward of `official_nuscenes` (batch 1, synthetic
//! input) on the flex CPU backend: wall time, per-stage split and peak RSS (`VmHWM`).
//!
//! Run: `cargo run --release -p occ-model --example forward_official [preset] [compat]`.
//! Spec: official-spec.md §1.9 (shapes). Not a test.

use std::time::Instant;

use burn::prelude::*;
use occ_model::bench::{materialize, peak_rss_bytes};
use occ_model::{ForecastOccConfig, ForwardMode, synthetic_input};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let preset = args.get(1).map_or("official_nuscenes", |s| s.as_str());
    let mut cfg =
        ForecastOccConfig::preset(preset).unwrap_or_else(|| panic!("unknown preset {preset}"));
    if args.get(2).is_some_and(|a| a == "compat") {
        cfg.lift_all_horizons = false;
    }
    let device = Device::flex();
    let t = Instant::now();
    let model = cfg.init(&device);
    materialize(&model);
    println!(
        "init {:.2} s, RSS peak {:?} KiB",
        t.elapsed().as_secs_f64(),
        peak_rss_bytes().map(|b| b / 1024)
    );
    let input = synthetic_input(&cfg, 1, false, &device);
    let t = Instant::now();
    let (out, times) = model.forward_timed(&input, ForwardMode::Inference);
    let occ = out.future_occupancy().into_data();
    let total = t.elapsed().as_secs_f64();
    println!(
        "preset {preset}, lift_all_horizons {}",
        cfg.lift_all_horizons
    );
    println!("future_occupancy shape {:?}", occ.shape());
    println!("forward total {total:.2} s");
    println!("{times:#?}");
    println!(
        "peak RSS (VmHWM) {:?} KiB",
        peak_rss_bytes().map(|b| b / 1024)
    );
}
