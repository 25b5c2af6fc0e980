//! Parity of the composed detector at tiny widths against the reference `ForecastOccRef`
//! (tools/parity/reference.py: the official `simple_test` path on reference modules): image
//! encoder on 4 frames, stereo BEV of t-1 and t, ForecastingModule, forecast lifting with a zero
//! cost volume, pair fusion, 3D encoder, head. Both lifting modes: official-compat (only +1 s is
//! splatted, +2 s / +3 s identical; official-spec.md §1.7) and the default (every horizon lifted),
//! in `Train` (with the current-time slot) and `Inference` (deduplicated) forward modes.
//! The whole state dict is imported with the official prefixes (`import::load_official`).
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py forecastocc_tiny`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/forecastocc_tiny/README.md).

use crate::common::{Io, assert_close, weights};
use burn::prelude::*;
use occ_model::backbone::efficientnet::EfficientNetConfig;
use occ_model::forecast::{ForecastConfig, ForecasterConfig};
use occ_model::head::OccHeadConfig;
use occ_model::import::load_official;
use occ_model::neck::second_fpn::SecondFpnConfig;
use occ_model::view::{DepthNetConfig, ViewTransformerConfig};
use occ_model::voxel::fpn3d::LssFpn3dConfig;
use occ_model::voxel::resnet3d::CustomResNet3dConfig;
use occ_model::{
    Engine, ForecastOcc, ForecastOccConfig, ForecastOccInput, ForwardMode, KernelMode,
    SampleGeometry,
};

const CASE: &str = "forecastocc_tiny";

fn config() -> ForecastOccConfig {
    let backbone = EfficientNetConfig::new()
        .with_width_mult(0.1)
        .with_depth_mult(0.3);
    let neck_out = vec![2, 2, 4, 8];
    let neck = SecondFpnConfig::forecastocc(backbone.out_channels(), neck_out.clone());
    let forecast = ForecastConfig::new()
        .with_embed_dims(16)
        .with_num_heads(2)
        .with_mlp_ratio(2)
        .with_num_cams(2)
        .with_scale_dims(neck_out)
        .with_context_schedule(ForecastConfig::cyclic_schedule(4, 4));
    let depth_net = DepthNetConfig::new()
        .with_in_channels(16)
        .with_mid_channels(16)
        .with_context_channels(8)
        .with_depth_channels(8)
        .with_aspp_mid_channels(8)
        .with_aspp_dilations(vec![1, 2, 3]);
    let view = ViewTransformerConfig::new(depth_net, [32, 64])
        .with_depth_bins_m([1.0, 9.0, 1.0])
        .with_grid_lower_m([-8.0, -8.0, -1.0])
        .with_voxel_size_m(2.0)
        .with_grid_dims([8, 8, 4]);
    ForecastOccConfig::new(
        backbone,
        neck,
        ForecasterConfig::Transformer(forecast),
        view,
        CustomResNet3dConfig::pre_process(8),
        CustomResNet3dConfig::new(16, vec![8, 8, 16], vec![1, 1, 1], vec![1, 2, 2]),
        LssFpn3dConfig::new(32, 8),
        OccHeadConfig::new()
            .with_in_channels(8)
            .with_conv_channels(8)
            .with_hidden_channels(16),
        2,
    )
}

fn input(io: &Io, d: &Device) -> ForecastOccInput {
    let geometry = SampleGeometry::from_frame_major(
        2,
        &io.mat3s("intrins"),
        &io.mat3s("post_rot"),
        &io.vec3s("post_tran"),
        &io.mat4s("sensor2keyego"),
        &io.mat4s("curr2adj"),
        io.mat3s("bda")[0],
    );
    ForecastOccInput {
        images: io.tensor("images", d),
        future_images: None,
        geometry: vec![geometry],
    }
}

/// The model on every engine ([`KernelMode`]: the CPU kernels with and without Winograd, and
/// burn's stock ops) against the reference.
fn check_mode(model: &ForecastOcc, io: &Io, input: &ForecastOccInput, key: &str, d: &Device) {
    for kernels in KernelMode::ALL {
        let engine = Engine::new(model.clone(), kernels);
        assert_eq!(engine.kernels(), kernels);
        check_engine(&engine, io, input, &format!("{key} [{kernels}]"), key, d);
    }
}

fn check_engine(
    model: &Engine,
    io: &Io,
    input: &ForecastOccInput,
    tag: &str,
    key: &str,
    d: &Device,
) {
    let expected = io.tensor::<5>(key, d); // [current, +1 s, +2 s, +3 s]
    let budget = occ_model::tolerance::model_budget(model.model(), &config());
    let train = model.forward(input, ForwardMode::Train);
    let current = train
        .current_logits
        .expect("train mode has the current slot");
    assert_close(
        &format!("{tag} current"),
        current,
        expected.clone().narrow(0, 0, 1),
        &budget,
    );
    assert_close(
        &format!("{tag} future (train)"),
        train.future_logits,
        expected.clone().narrow(0, 1, 3),
        &budget,
    );
    assert_close(
        &format!("{tag} depth"),
        train.depth,
        io.tensor("depth", d),
        &budget,
    );
    let last = train.forecast_per_layer.last().cloned().expect("layers");
    assert_close(
        &format!("{tag} forecast"),
        last,
        io.tensor("forecast_last", d),
        &budget,
    );
    // the stage-1 forward (no forecaster) is the current slot of the train forward
    let stage1 = model.forward_current(input);
    assert_close(
        &format!("{tag} current (forward_current)"),
        stage1.logits,
        expected.clone().narrow(0, 0, 1),
        &budget,
    );
    assert_close(
        &format!("{tag} depth (forward_current)"),
        stage1.depth,
        io.tensor::<4>("depth", d).narrow(0, 0, 2), // frame t's two cameras
        &budget,
    );
    let inference = model.forward(input, ForwardMode::Inference);
    assert_close(
        &format!("{tag} future (inference)"),
        inference.future_logits,
        expected.narrow(0, 1, 3),
        &budget,
    );
}

#[test]
fn composed_model_matches_reference_in_both_lifting_modes() {
    let d = Device::flex();
    let model = config().with_lift_all_horizons(false).init(&d);
    let (mut model, report) = load_official(model, &weights(CASE))
        .unwrap_or_else(|e| panic!("strict import failed:\n{e}"));
    assert!(
        report.ignored > 0,
        "num_batches_tracked entries are ignored"
    );
    let io = Io::open(CASE);
    let input = input(&io, &d);
    check_mode(&model, &io, &input, "logits_compat", &d);
    model.lift_all_horizons = true;
    check_mode(&model, &io, &input, "logits_default", &d);
}

#[test]
fn the_fixture_model_file_builds_this_config() {
    // occ-train's weights test loads fixtures/forecastocc_tiny/{official.pth, model.toml}
    let path = crate::common::fixture_dir(CASE).join("model.toml");
    let from_file = ForecastOccConfig::from_toml_file(&path).expect("model.toml");
    let (a, b) = (format!("{from_file:#?}"), format!("{:#?}", config()));
    if a != b {
        for (x, y) in a.lines().zip(b.lines()) {
            if x != y {
                panic!("model.toml differs from config(): file {x:?} vs code {y:?}");
            }
        }
        panic!("model.toml differs from config() in length");
    }
}
