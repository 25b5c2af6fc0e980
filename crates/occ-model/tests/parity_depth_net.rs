//! Parity of the BEVStereo DepthNet incl. the stereo cost volume (`gen_grid`, `F.grid_sample`
//! bilinear align_corners=True zero padding, grouped |curr - warped| sums, +5 where the last
//! group's first warped channel is 0, softmax(-cost)), the camera-aware SE gates with BN1d, the
//! cost-volume net, BasicBlocks, ASPP, and the zero-cost-volume path used for forecast lifting.
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py depth_net`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/depth_net/README.md).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::import::view::DEPTH_NET_KEYS;
use occ_model::tolerance::ErrorBudget;
use occ_model::view::{CameraGeometry, DepthNetConfig, IDENTITY4, ViewTransformerConfig};

#[test]
fn depth_net_with_stereo_cost_volume_matches_bevstereo() {
    let d = Device::flex();
    let depth_net = DepthNetConfig::new()
        .with_in_channels(16)
        .with_mid_channels(16)
        .with_context_channels(8)
        .with_depth_channels(8)
        .with_aspp_mid_channels(8)
        .with_aspp_dilations(vec![1, 2, 3]);
    let mut vt = ViewTransformerConfig::new(depth_net, [32, 64])
        .with_depth_bins_m([1.0, 9.0, 1.0])
        .init(&d);
    vt.depth_net = load(vt.depth_net, "depth_net", DEPTH_NET_KEYS);
    let io = Io::open("depth_net");
    let intrins = io.mat3s("intrins");
    let post_rot = io.mat3s("post_rot");
    let post_tran = io.vec3s("post_tran");
    let curr2adj = io.mat4s("curr2adj");
    let cams: Vec<CameraGeometry> = (0..2)
        .map(|i| CameraGeometry {
            intrins: intrins[i],
            post_rot: post_rot[i],
            post_tran: post_tran[i],
            sensor2keyego: IDENTITY4,
        })
        .collect();
    let budget = ErrorBudget::of_module(&vt.depth_net)
        .reduction("bilinear warp", 4)
        .reduction("cost over channels", 16)
        .reduction("depth softmax", 8);
    let cv = vt.cost_volume(
        io.tensor("curr", &d),
        io.tensor("prev", &d),
        &cams,
        &curr2adj,
    );
    assert_close(
        "cost volume",
        cv.clone(),
        io.tensor("cost_volume", &d),
        &budget,
    );
    let x = io.tensor::<4>("x", &d);
    let mlp = io.tensor::<2>("mlp_input", &d);
    let out = vt.depth(x.clone(), mlp.clone(), Some(cv));
    assert_close("depth", out.depth, io.tensor("depth", &d), &budget);
    assert_close("context", out.context, io.tensor("context", &d), &budget);

    let zero = Tensor::zeros([2, 8, 8, 16], &d);
    let out0 = vt.depth(x, mlp, Some(zero));
    assert_close(
        "depth (zero cost volume)",
        out0.depth,
        io.tensor("depth_zero_cv", &d),
        &budget,
    );
    assert_close(
        "context (zero cost volume)",
        out0.context,
        io.tensor("context_zero_cv", &d),
        &budget,
    );
}
