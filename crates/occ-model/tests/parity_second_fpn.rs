//! Parity of SECONDFPN against the mmdet3d reference (strided-conv and deconv branches, BN eps
//! 1e-3). Regenerate: `.venv/bin/python tools/parity/export_fixtures.py second_fpn`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/second_fpn/README.md).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::import::neck::SECOND_FPN_KEYS;
use occ_model::neck::second_fpn::SecondFpnConfig;
use occ_model::tolerance::ErrorBudget;

#[test]
fn second_fpn_matches_mmdet3d() {
    let d = Device::flex();
    let cfg = SecondFpnConfig::forecastocc(vec![8, 12, 20, 40], vec![4, 6, 8, 14]);
    let neck = load(cfg.init(&d), "second_fpn", SECOND_FPN_KEYS);
    let io = Io::open("second_fpn");
    let inputs = (0..4)
        .map(|i| io.tensor::<4>(&format!("in{i}"), &d))
        .collect();
    let budget = ErrorBudget::of_module(&neck).elementwise("upsampling and concatenation", 4);
    assert_close("out", neck.forward(inputs), io.tensor("out", &d), &budget);
}
