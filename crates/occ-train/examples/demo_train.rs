//! Runs the demo's training and predictions outside the CLI (release timing runs):
//!
//! `cargo run --release -p occ-train --example demo_train -- DATA RUN_ROOT STEP_SCALE`
//!
//! trains stage 1, ForecastOcc and Naive ([`occ_train::demo_training`]), then writes the val
//! predictions of ForecastOcc, Naive and copy-current under `RUN_ROOT/pred/` and prints the
//! summaries as JSON.

use std::path::PathBuf;

use indicatif::ProgressBar;
use occ_data::nuscenes::Split;
use occ_train::trainer::BarProgress;
use occ_train::{demo_training, predict, predict_copy_current};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [data, root, scale] = args.as_slice() else {
        return Err("usage: demo_train DATA RUN_ROOT STEP_SCALE".into());
    };
    let (data, root) = (PathBuf::from(data), PathBuf::from(root));
    let scale: f64 = scale.parse()?;
    let runs = demo_training(
        &data,
        &root,
        scale,
        0,
        occ_model::DeviceChoice::Cpu,
        &BarProgress::default(),
    )?;
    println!("{}", serde_json::to_string_pretty(&runs)?);
    let hidden = ProgressBar::hidden();
    let pred = root.join("pred");
    let fo = predict(
        &runs.forecastocc.checkpoint,
        &data,
        Split::Val,
        &pred.join("forecastocc"),
        &hidden,
    )?;
    let nv = predict(
        &runs.naive.checkpoint,
        &data,
        Split::Val,
        &pred.join("naive"),
        &hidden,
    )?;
    let cc = predict_copy_current(
        &runs.forecastocc.checkpoint,
        &data,
        Split::Val,
        &pred.join("copy_current"),
        &hidden,
    )?;
    for s in [fo, nv, cc] {
        println!("{}", serde_json::to_string_pretty(&s)?);
    }
    Ok(())
}
