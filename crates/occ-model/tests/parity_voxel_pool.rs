//! Parity of the frustum lift + BEVPool-v2 voxel pooling against the official code path in plain
//! torch (`get_lidar_coor`, `voxel_pooling_prepare_v2`, scatter-add). Pins two surprising
//! official behaviours (official-spec.md §5.5, §1.7): voxel indices truncate toward zero (`.long()`),
//! so points up to one voxel below a lower bound land in index 0 (the fixture holds 201 such
//! points), and the output batch comes from the features while the points come from the
//! geometry (geometry of 1 sample, features of 2 -> sample 1 stays zero).
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py voxel_pool`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/voxel_pool/README.md).

use crate::common::{Io, assert_close};
use burn::prelude::*;
use occ_model::tolerance::ErrorBudget;
use occ_model::view::{CameraGeometry, DepthNetConfig, ViewTransformerConfig, voxel_pool};

#[test]
fn voxel_pooling_matches_bevpool_v2_with_trunc_indices() {
    let d = Device::flex();
    let depth_net = DepthNetConfig::new()
        .with_in_channels(8)
        .with_mid_channels(8)
        .with_context_channels(5)
        .with_depth_channels(8)
        .with_aspp_mid_channels(4);
    let vt = ViewTransformerConfig::new(depth_net, [64, 128])
        .with_downsample(8)
        .with_depth_bins_m([1.0, 9.0, 1.0])
        .with_grid_lower_m([-6.0, -6.0, -1.5])
        .with_voxel_size_m(0.75)
        .with_grid_dims([16, 16, 4])
        .init(&d);
    let io = Io::open("voxel_pool");
    let (b, n) = (2, 2);
    let intrins = io.mat3s("intrins");
    let post_rot = io.mat3s("post_rot");
    let post_tran = io.vec3s("post_tran");
    let s2e = io.mat4s("sensor2keyego");
    let bdas = io.mat3s("bda");
    let cams: Vec<CameraGeometry> = (0..b * n)
        .map(|i| CameraGeometry {
            intrins: intrins[i],
            post_rot: post_rot[i],
            post_tran: post_tran[i],
            sensor2keyego: s2e[i],
        })
        .collect();
    let rigs: Vec<&[CameraGeometry]> = cams.chunks(n).collect();
    let depth = io.tensor::<4>("depth", &d);
    let context = io.tensor::<4>("context", &d);

    let index = vt.pool_index(&rigs, &bdas).to_device(&d);
    let out = voxel_pool(depth.clone(), context.clone(), &index, b);
    // a sum over the frustum points of each voxel: at most every point of a sample
    let [bn, nd, nh, nw] = depth.dims();
    let budget = ErrorBudget::new()
        .elementwise("depth x context", 1)
        .reduction("points per voxel", bn * nd * nh * nw);
    assert_close("pooled", out, io.tensor("out", &d), &budget);

    // official-compat quirk: geometry of sample 0 only, output batch 2
    let index0 = vt.pool_index(&rigs[..1], &bdas[..1]).to_device(&d);
    let out0 = voxel_pool(depth, context, &index0, b);
    assert_close(
        "pooled (geometry batch 1)",
        out0,
        io.tensor("out_geometry_batch1", &d),
        &budget,
    );
}
