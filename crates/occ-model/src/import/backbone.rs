//! `img_backbone.*` (mmcls EfficientNet, official-spec.md §12): the burn paths equal the official
//! keys once the `EffLayer` enum variant is dropped (`layers.{l}.Blocks.{b}` -> `layers.{l}.{b}`,
//! `layers.{0,6}.Conv.conv` -> `layers.{0,6}.conv`), which [`super::load_strict`] does for every
//! enum. No rewrite is needed.

use super::KeyRule;

/// Rules for `img_backbone.` (none: the layout is identical).
pub const EFFICIENTNET_KEYS: &[KeyRule] = &[];
