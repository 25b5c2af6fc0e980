//! Writes a preset's randomly initialised weights as a burnpack file, for timing `predict` at
//! full size without the official checkpoint (`predict --weights OUT.bpk --preset PRESET`).
//!
//! `cargo run --release -p occ-train --example random_weights -- PRESET OUT.bpk [SEED]`

use std::path::Path;

use burn::prelude::Device;
use occ_model::ForecastOccConfig;
use occ_model::import::pth::save_bpk;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [preset, out, rest @ ..] = args.as_slice() else {
        return Err("usage: random_weights PRESET OUT.bpk [SEED]".into());
    };
    let seed: u64 = rest.first().map_or(Ok(0), |s| s.parse())?;
    let cfg = ForecastOccConfig::preset(preset).ok_or("unknown preset")?;
    let device = Device::flex();
    device.seed(seed);
    let model = cfg.init(&device);
    save_bpk(&model, Path::new(out))?;
    println!("wrote {out} ({preset}, seed {seed})");
    Ok(())
}
