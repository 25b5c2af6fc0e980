//! Parity of the ForecastingModule (scale / temporal / camera embeddings, sine positional
//! encoding, per-horizon decoder stacks, post-norm + future MLP + scale factor after every layer)
//! in both layer schedules: the official cyclic `l mod 4` and the paper's blocked one.
//! Regenerate: `.venv/bin/python tools/parity/export_fixtures.py forecasting_cyclic
//! forecasting_blocked` (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/forecasting_*/README.md).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::forecast::ForecastConfig;
use occ_model::import::forecast::FORECASTING_MODULE_KEYS;
use occ_model::tolerance::ErrorBudget;

fn check(case: &str, schedule: Vec<usize>) {
    let d = Device::flex();
    let n_layers = schedule.len();
    let cfg = ForecastConfig::new()
        .with_embed_dims(16)
        .with_num_heads(2)
        .with_mlp_ratio(2)
        .with_num_cams(2)
        .with_scale_dims(vec![2, 4, 4, 6])
        .with_context_schedule(schedule);
    let m = load(cfg.init(&d), case, FORECASTING_MODULE_KEYS);
    let io = Io::open(case);
    let past = io.tensor::<5>("past", &d);
    let [_, _, _, ph, pw] = past.dims();
    let budget = ErrorBudget::of_module(&m)
        .reduction(
            "attention over keys",
            2 * n_layers * ph * pw * past.dims()[1],
        )
        .reduction("layer norms", 16);
    let out = m.forward(past, io.tensor("current", &d));
    assert_eq!(out.per_layer.len(), n_layers);
    for (i, p) in out.per_layer.into_iter().enumerate() {
        let key = format!("layer{i}");
        assert_close(&format!("{case} {key}"), p, io.tensor(&key, &d), &budget);
    }
    let last = format!("layer{}", n_layers - 1);
    assert_close(
        &format!("{case} futures"),
        out.futures,
        io.tensor(&last, &d),
        &budget,
    );
}

#[test]
fn forecasting_module_official_cyclic_schedule_matches() {
    check("forecasting_cyclic", vec![0, 1, 2, 3, 0]);
}

#[test]
fn forecasting_module_paper_blocked_schedule_matches() {
    check(
        "forecasting_blocked",
        ForecastConfig::blocked_schedule(2, 4),
    );
}
