//! Parity of the occupancy head (`final_conv` Conv3d + bias + ReLU, permute to `[x, y, z]`,
//! `predicter` Linear-Softplus-Linear incl. the Softplus threshold branch).
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py head`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/head/README.md).

use crate::common::{Io, assert_close, load};
use burn::nn::Linear;
use burn::prelude::*;
use occ_model::common::ConvModule3d;
use occ_model::head::{OccHeadConfig, occ_head_forward};
use occ_model::import::head::HEAD_KEYS;
use occ_model::tolerance::ErrorBudget;

/// The two head fields of the detector, under their official names.
#[derive(Module, Debug)]
struct Head {
    final_conv: ConvModule3d,
    predicter: Vec<Linear>,
}

#[test]
fn head_matches_official() {
    let d = Device::flex();
    let cfg = OccHeadConfig::new()
        .with_in_channels(8)
        .with_conv_channels(6)
        .with_hidden_channels(12);
    let head = Head {
        final_conv: cfg.init_final_conv(&d),
        predicter: cfg.init_predicter(&d),
    };
    let head = load(head, "head", HEAD_KEYS);
    let io = Io::open("head");
    let out = occ_head_forward(&head.final_conv, &head.predicter, io.tensor("input", &d));
    assert_close(
        "logits",
        out,
        io.tensor("out", &d),
        &ErrorBudget::of_module(&head).elementwise("softplus", 4),
    );
}
