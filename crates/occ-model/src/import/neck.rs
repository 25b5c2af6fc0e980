//! `img_neck.*` (mmdet3d SECONDFPN, official-spec.md §12): each branch is an `nn.Sequential`
//! `[conv | deconv, BN, ReLU]`; burn names the conv `layer` (its `Down` / `Up` variant is dropped)
//! and the norm `bn`.

use super::KeyRule;

/// Rules for `img_neck.`.
pub const SECOND_FPN_KEYS: &[KeyRule] = &[
    // deblocks.{i}.0.weight (Conv2d [out, in, k, k] / ConvTranspose2d [in, out, k, k], as burn)
    ("deblocks.*.0", "deblocks.$1.layer"),
    // deblocks.{i}.1.{weight, bias, running_mean, running_var}
    ("deblocks.*.1", "deblocks.$1.bn"),
];
