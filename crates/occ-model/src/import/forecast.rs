//! `forecast_head.*` (ForecastingModule, official-spec.md §3.1, §12).
//!
//! - attention: `attentions.{0,1}.attn.in_proj_{weight,bias}` are split into
//!   `query` / `key` / `value` and `out_proj` becomes `output` by [`super::load_strict`] itself;
//! - mmcv FFN `ffns.0.layers.0.0` (inside `Sequential(Linear, ReLU, Dropout)`) -> `layers.0`;
//! - `future_embed.{h}.{0,2,4}` (`Sequential(Linear, ReLU, Linear, ReLU, Linear)`) ->
//!   `future_embed.{h}.{0,1,2}`;
//! - `scale_factor.{h}` is 0-d in PyTorch and `[1]` in burn (accepted by the loader).

use super::KeyRule;

/// Rules for one `DetrTransformerDecoderLayer` (keys relative to the layer).
pub const DECODER_LAYER_KEYS: &[KeyRule] = &[("ffns.*.layers.0.0", "ffns.$1.layers.0")];

/// Rules for `forecast_head.`.
pub const FORECASTING_MODULE_KEYS: &[KeyRule] = &[
    (
        "module_a.*.layers.*.ffns.*.layers.0.0",
        "module_a.$1.layers.$2.ffns.$3.layers.0",
    ),
    ("future_embed.*.2", "future_embed.$1.1"),
    ("future_embed.*.4", "future_embed.$1.2"),
];
