//! Parity of CustomResNet3D (`pre_process_net` and the BEV encoder) and LSSFPN3D (trilinear
//! align_corners=True upsampling). Regenerate:
//! `.venv/bin/python tools/parity/export_fixtures.py resnet3d_fpn3d`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/resnet3d_fpn3d/README.md).

use crate::common::{Io, assert_close, load_map, weights};
use burn::prelude::*;
use occ_model::import::sub_map;
use occ_model::import::voxel::{FPN3D_KEYS, RESNET3D_KEYS};
use occ_model::tolerance::ErrorBudget;
use occ_model::voxel::fpn3d::LssFpn3dConfig;
use occ_model::voxel::resnet3d::CustomResNet3dConfig;

#[test]
fn resnet3d_and_fpn3d_match_bevdet() {
    let d = Device::flex();
    let w = weights("resnet3d_fpn3d");
    let pre = load_map(
        CustomResNet3dConfig::pre_process(8).init(&d),
        &sub_map(&w, "pre_process_net."),
        RESNET3D_KEYS,
    );
    let enc = load_map(
        CustomResNet3dConfig::new(16, vec![8, 12, 16], vec![1, 2, 2], vec![1, 2, 2]).init(&d),
        &sub_map(&w, "img_bev_encoder_backbone."),
        RESNET3D_KEYS,
    );
    let neck = load_map(
        LssFpn3dConfig::new(36, 8).init(&d),
        &sub_map(&w, "img_bev_encoder_neck."),
        FPN3D_KEYS,
    );
    let io = Io::open("resnet3d_fpn3d");
    let pre_out = pre.forward(io.tensor("pre_in", &d)).stages.remove(0);
    assert_close(
        "pre_process_net",
        pre_out,
        io.tensor("pre_out", &d),
        &ErrorBudget::of_module(&pre),
    );
    let stages = enc.forward(io.tensor("enc_in", &d)).stages;
    for (i, s) in stages.iter().enumerate() {
        let key = format!("stage{i}");
        assert_close(
            &key,
            s.clone(),
            io.tensor(&key, &d),
            &ErrorBudget::of_module(&enc),
        );
    }
    let budget = ErrorBudget::of_module(&enc)
        .then(ErrorBudget::of_module(&neck))
        .reduction("trilinear upsampling", 8);
    assert_close(
        "lssfpn3d",
        neck.forward(stages),
        io.tensor("out", &d),
        &budget,
    );
}

/// LSSFPN3D on a 5x7x9 volume: the official x2 / x4 upsampling (6x8x10, 8x8x12) misses the finest
/// size and a second trilinear resize follows (official-spec.md §6.2's fallback).
#[test]
fn fpn3d_two_step_upsampling_on_odd_sizes_matches_bevdet() {
    let d = Device::flex();
    let w = weights("resnet3d_fpn3d");
    let enc = load_map(
        CustomResNet3dConfig::new(16, vec![8, 12, 16], vec![1, 2, 2], vec![1, 2, 2]).init(&d),
        &sub_map(&w, "img_bev_encoder_backbone."),
        RESNET3D_KEYS,
    );
    let neck = load_map(
        LssFpn3dConfig::new(36, 8).init(&d),
        &sub_map(&w, "img_bev_encoder_neck."),
        FPN3D_KEYS,
    );
    let io = Io::open("resnet3d_fpn3d");
    let stages = enc.forward(io.tensor("odd_enc_in", &d)).stages;
    assert_close(
        "lssfpn3d (odd sizes)",
        neck.forward(stages),
        io.tensor("odd_out", &d),
        &ErrorBudget::of_module(&enc)
            .then(ErrorBudget::of_module(&neck))
            .reduction("two trilinear resizes", 16),
    );
}
