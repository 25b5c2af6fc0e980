//! `pre_process_net.*`, `img_bev_encoder_backbone.*` (CustomResNet3D) and
//! `img_bev_encoder_neck.*` (LSSFPN3D), official-spec.md §6, §12: the burn layout is identical
//! (`layers.{stage}.{block}.{conv1,conv2,downsample}.{conv,bn}`, `conv.{conv,bn}`).

use super::KeyRule;

/// Rules for a CustomResNet3D (none).
pub const RESNET3D_KEYS: &[KeyRule] = &[];

/// Rules for LSSFPN3D (none).
pub const FPN3D_KEYS: &[KeyRule] = &[];
