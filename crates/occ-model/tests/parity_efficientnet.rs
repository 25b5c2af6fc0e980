//! Parity of the EfficientNet backbone against the mmcls layout reference (TF-SAME padding, BN eps
//! 1e-3, Swish, SE; cross-checked against timm `tf_efficientnet_b3` by the exporter).
//!
//! Regenerate: `TORCH=1 bash tools/setup_venv.sh`, then
//! `.venv/bin/python tools/parity/export_fixtures.py efficientnet efficientnet_full_depth`
//! (fixtures/efficientnet*/README.md: torch version, seed).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::backbone::efficientnet::EfficientNetConfig;
use occ_model::import::backbone::EFFICIENTNET_KEYS;
use occ_model::tolerance::ErrorBudget;

/// Stem, a no-expand block (layer 1), expand blocks with 3x3 and 5x5 stride-2 TF-SAME padding on
/// odd sizes (45x70 input), residual blocks, SE everywhere: every layer's output.
#[test]
fn efficientnet_stem_and_every_block_kind_match_mmcls() {
    let d = Device::flex();
    let cfg = EfficientNetConfig::new()
        .with_width_mult(0.1)
        .with_depth_mult(0.5)
        .with_out_indices((0..7).collect());
    let net = load(cfg.init(&d), "efficientnet", EFFICIENTNET_KEYS);
    let io = Io::open("efficientnet");
    let budget = ErrorBudget::of_module(&net);
    let feats = net.forward(io.tensor::<4>("input", &d)).features;
    assert_eq!(feats.len(), 7);
    for (i, f) in feats.into_iter().enumerate() {
        let key = format!("out{i}");
        assert_close(&key, f, io.tensor(&key, &d), &budget);
    }
}

/// The b3 block structure (depth 1.4, 26 blocks, 572 state-dict keys) at width 0.1 and 64x96.
#[test]
fn efficientnet_b3_depth_full_backbone_matches_mmcls() {
    let d = Device::flex();
    let cfg = EfficientNetConfig::new().with_width_mult(0.1);
    let net = load(cfg.init(&d), "efficientnet_full_depth", EFFICIENTNET_KEYS);
    let io = Io::open("efficientnet_full_depth");
    let budget = ErrorBudget::of_module(&net);
    let feats = net.forward(io.tensor::<4>("input", &d)).features;
    assert_eq!(feats.len(), 4);
    for (i, f) in feats.into_iter().enumerate() {
        let key = format!("out{i}");
        assert_close(&key, f, io.tensor(&key, &d), &budget);
    }
}
