//! `final_conv.*` and `predicter.*` (official-spec.md §7, §12): `predicter` is
//! `Sequential(Linear, Softplus, Linear)`, burn keeps the two Linears as `predicter.{0,1}`.

use super::KeyRule;

/// Rules for `final_conv.` (identical: `conv.weight`, `conv.bias`).
pub const FINAL_CONV_KEYS: &[KeyRule] = &[];

/// Rules for `predicter.`.
pub const PREDICTER_KEYS: &[KeyRule] = &[("2", "1")];

/// Rules for a module holding both (`final_conv.*`, `predicter.*`), as the parity test does.
pub const HEAD_KEYS: &[KeyRule] = &[("predicter.2", "predicter.1")];
