//! Parity of PDCast (reconstructed) against the PyTorch module written from the same spec
//! (tools/parity/reference.py `PdcastForecaster`, shared/spec/pdcast-reconstructed.md §3.3): the
//! temporal merge, a W-MSA and an SW-MSA block (cyclic shift, region mask, zero padding of a 5x7
//! map to 6x9, relative position bias) per horizon, and the output heads. The state-dict keys
//! are the burn module paths (no renaming table). Regenerate:
//! `.venv/bin/python tools/parity/export_fixtures.py pdcast` (fixtures/pdcast/README.md).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::forecast::PdcastConfig;
use occ_model::tolerance::ErrorBudget;

#[test]
fn pdcast_matches_the_pytorch_reconstruction() {
    let d = Device::flex();
    let cfg = PdcastConfig::new()
        .with_embed_dims(12)
        .with_width(16)
        .with_num_heads(2)
        .with_depth(2)
        .with_window(3)
        .with_mlp_ratio(2);
    let m = load(cfg.init(&d), "pdcast", &[]);
    assert!(m.stacks[0].blocks[1].shifted && !m.stacks[0].blocks[0].shifted);
    let io = Io::open("pdcast");
    let budget = ErrorBudget::of_module(&m)
        .reduction("softmax over a window", 9)
        .reduction("layer norms", 48);
    let out = m.forward(io.tensor("past", &d), io.tensor("current", &d));
    assert_eq!(out.per_layer.len(), 1);
    assert_close("forecasts", out.futures, io.tensor("out", &d), &budget);
}
