//! timm `tf_efficientnet_b3` (ImageNet initialisation) -> `img_backbone.*` (mmcls EfficientNet,
//! official-spec.md §2.1, §12).
//!
//! The two implementations compute the same network (TF-SAME padding, BN eps 1e-3, SE with
//! biased 1x1 convs; cross-checked numerically by `tools/parity/export_fixtures.py timm`), but
//! name it differently:
//! - timm has 7 block stages `blocks.0..6` of `[2, 3, 3, 5, 5, 6, 2]` blocks; mmcls merges them
//!   into 5 layers `layers.1..5`: timm stage 4 continues mmcls layer 4 (blocks 5..9) and timm
//!   stage 6 continues layer 5 (blocks 6..7). [`TIMM_B3_STAGE_KEYS`] renumbers (b3 depth only).
//! - inside a block timm names the convs by role (`conv_pw`, `conv_dw`, `conv_pwl`, `bn1..3`),
//!   mmcls by ConvModule (`expand_conv`, `depthwise_conv`, `linear_conv`, each `.conv` + `.bn`).
//!   The first stage is timm's `DepthwiseSeparableConv` (no expansion): there `conv_pw`/`bn2` is
//!   the projection (`linear_conv`) and `bn1` the depthwise BN. [`TIMM_BLOCK_KEYS`] renames.
//! - stem `conv_stem`/`bn1` -> `layers.0`, head `conv_head`/`bn2` -> `layers.6`; the ImageNet
//!   `classifier.*` has no counterpart and is dropped ([`TIMM_DROPPED_PREFIXES`]).

use super::{KeyRule, TensorMap, rewrite_key};

/// Pass 1: stem, head and block positions (timm `blocks.{stage}.{block}` -> mmcls
/// `layers.{layer}.{block}`), for the b3 depths `[2, 3, 3, 5, 5, 6, 2]`.
pub const TIMM_B3_STAGE_KEYS: &[KeyRule] = &[
    ("conv_stem", "layers.0.conv"),
    ("bn1", "layers.0.bn"),
    ("conv_head", "layers.6.conv"),
    ("bn2", "layers.6.bn"),
    // stage 0: DepthwiseSeparable blocks (mmcls layer 1, no expand_conv)
    ("blocks.0.*", "layers.1.$1"),
    ("blocks.1.*", "layers.2.$1"),
    ("blocks.2.*", "layers.3.$1"),
    ("blocks.3.*", "layers.4.$1"),
    // timm stage 4 (stride 1, 136 ch) continues mmcls layer 4 after its 5 blocks
    ("blocks.4.0", "layers.4.5"),
    ("blocks.4.1", "layers.4.6"),
    ("blocks.4.2", "layers.4.7"),
    ("blocks.4.3", "layers.4.8"),
    ("blocks.4.4", "layers.4.9"),
    ("blocks.5.*", "layers.5.$1"),
    // timm stage 6 (384 ch) continues mmcls layer 5 after its 6 blocks
    ("blocks.6.0", "layers.5.6"),
    ("blocks.6.1", "layers.5.7"),
];

/// Pass 2: names inside a block (applied to the pass-1 keys).
pub const TIMM_BLOCK_KEYS: &[KeyRule] = &[
    // layer 1 = timm DepthwiseSeparableConv: conv_dw, bn1, se, conv_pw, bn2
    ("layers.1.*.conv_dw", "layers.1.$1.depthwise_conv.conv"),
    ("layers.1.*.bn1", "layers.1.$1.depthwise_conv.bn"),
    ("layers.1.*.conv_pw", "layers.1.$1.linear_conv.conv"),
    ("layers.1.*.bn2", "layers.1.$1.linear_conv.bn"),
    // layers 2..5 = timm InvertedResidual: conv_pw, bn1, conv_dw, bn2, se, conv_pwl, bn3
    ("layers.*.*.conv_pw", "layers.$1.$2.expand_conv.conv"),
    ("layers.*.*.bn1", "layers.$1.$2.expand_conv.bn"),
    ("layers.*.*.conv_dw", "layers.$1.$2.depthwise_conv.conv"),
    ("layers.*.*.bn2", "layers.$1.$2.depthwise_conv.bn"),
    ("layers.*.*.conv_pwl", "layers.$1.$2.linear_conv.conv"),
    ("layers.*.*.bn3", "layers.$1.$2.linear_conv.bn"),
    // SqueezeExcite (both block kinds): conv_reduce / conv_expand (with bias)
    ("layers.*.*.se.conv_reduce", "layers.$1.$2.se.conv1.conv"),
    ("layers.*.*.se.conv_expand", "layers.$1.$2.se.conv2.conv"),
];

/// timm keys without an mmcls counterpart (the ImageNet classifier), dropped before the import.
pub const TIMM_DROPPED_PREFIXES: [&str; 1] = ["classifier."];

/// The mmcls key of a timm `tf_efficientnet_b3` key (relative to `img_backbone.`).
pub fn timm_b3_key(key: &str) -> String {
    rewrite_key(&rewrite_key(key, TIMM_B3_STAGE_KEYS), TIMM_BLOCK_KEYS)
}

/// Renames a timm `tf_efficientnet_b3` state dict to mmcls backbone keys (relative to
/// `img_backbone.`) and returns the dropped keys (`classifier.*`). Keys that no rule knows stay
/// as they are (the strict import then lists them as unused).
pub fn timm_b3_to_mmcls(tensors: &TensorMap) -> (TensorMap, Vec<String>) {
    let mut out = TensorMap::new();
    let mut dropped = Vec::new();
    for (k, v) in tensors {
        if TIMM_DROPPED_PREFIXES.iter().any(|p| k.starts_with(p)) {
            dropped.push(k.clone());
        } else {
            out.insert(timm_b3_key(k), v.clone());
        }
    }
    (out, dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_kinds_and_stage_offsets() {
        let cases = [
            ("conv_stem.weight", "layers.0.conv.weight"),
            ("bn1.running_var", "layers.0.bn.running_var"),
            ("bn2.weight", "layers.6.bn.weight"),
            ("conv_head.weight", "layers.6.conv.weight"),
            ("blocks.0.1.bn1.bias", "layers.1.1.depthwise_conv.bn.bias"),
            (
                "blocks.0.0.conv_pw.weight",
                "layers.1.0.linear_conv.conv.weight",
            ),
            ("blocks.1.2.bn1.weight", "layers.2.2.expand_conv.bn.weight"),
            (
                "blocks.4.3.conv_dw.weight",
                "layers.4.8.depthwise_conv.conv.weight",
            ),
            (
                "blocks.6.1.se.conv_expand.bias",
                "layers.5.7.se.conv2.conv.bias",
            ),
            (
                "blocks.5.0.bn3.num_batches_tracked",
                "layers.5.0.linear_conv.bn.num_batches_tracked",
            ),
        ];
        for (timm, mmcls) in cases {
            assert_eq!(timm_b3_key(timm), mmcls, "{timm}");
        }
    }
}
