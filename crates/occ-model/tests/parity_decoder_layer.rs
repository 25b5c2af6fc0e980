//! Parity of one DETR decoder layer (cross-attn, norm, self-attn, norm, FFN, norm; post-norm)
//! against the mmcv layout reference built on `torch.nn.MultiheadAttention` (packed `in_proj`
//! split at import). Regenerate: `.venv/bin/python tools/parity/export_fixtures.py decoder_layer`
//! (after `TORCH=1 bash tools/setup_venv.sh`; fixtures/decoder_layer/README.md).

use crate::common::{Io, assert_close, load};
use burn::prelude::*;
use occ_model::forecast::decoder_layer::DetrDecoderLayerConfig;
use occ_model::import::forecast::DECODER_LAYER_KEYS;
use occ_model::tolerance::ErrorBudget;

#[test]
fn decoder_layer_matches_mmcv() {
    let d = Device::flex();
    let cfg = DetrDecoderLayerConfig::new()
        .with_embed_dims(32)
        .with_num_heads(4)
        .with_ffn_dims(64);
    let layer = load(cfg.init(&d), "decoder_layer", DECODER_LAYER_KEYS);
    let io = Io::open("decoder_layer");
    let keys = io.tensor::<3>("key_value", &d).dims()[1];
    let budget = ErrorBudget::of_module(&layer)
        .reduction("softmax over keys", keys)
        .reduction("context over keys", keys)
        .reduction("layer norms", 32);
    let out = layer.forward(
        io.tensor("query", &d),
        io.tensor("key_value", &d),
        io.tensor("query_pos", &d),
        io.tensor("key_pos", &d),
    );
    assert_close("out", out, io.tensor("out", &d), &budget);
}
