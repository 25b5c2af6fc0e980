//! `img_view_transformer.*` (BEVStereo DepthNet, official-spec.md §5.3, §12): the official
//! `nn.Sequential` indices become named fields.

use super::KeyRule;

/// Rules for `img_view_transformer.depth_net.` (keys relative to the DepthNet).
pub const DEPTH_NET_KEYS: &[KeyRule] = &[
    ("reduce_conv.0", "reduce_conv.conv"),
    ("reduce_conv.1", "reduce_conv.bn"),
    ("cost_volumn_net.0", "cost_volumn_net.conv1"),
    ("cost_volumn_net.1", "cost_volumn_net.bn1"),
    ("cost_volumn_net.2", "cost_volumn_net.conv2"),
    ("cost_volumn_net.3", "cost_volumn_net.bn2"),
    // ASPP image-pool branch: Sequential(AdaptiveAvgPool2d, Conv2d, BN, ReLU)
    (
        "depth_conv.3.global_avg_pool.1",
        "depth_conv.aspp.global_avg_pool.conv",
    ),
    (
        "depth_conv.3.global_avg_pool.2",
        "depth_conv.aspp.global_avg_pool.bn",
    ),
    ("depth_conv.3", "depth_conv.aspp"),
    ("depth_conv.4", "depth_conv.out_conv"),
    // the three BasicBlocks
    ("depth_conv.*", "depth_conv.blocks.$1"),
];

/// Rules for `img_view_transformer.` (the DepthNet is its only parameterised child).
pub const VIEW_TRANSFORMER_KEYS: &[KeyRule] = &[
    ("depth_net.reduce_conv.0", "depth_net.reduce_conv.conv"),
    ("depth_net.reduce_conv.1", "depth_net.reduce_conv.bn"),
    (
        "depth_net.cost_volumn_net.0",
        "depth_net.cost_volumn_net.conv1",
    ),
    (
        "depth_net.cost_volumn_net.1",
        "depth_net.cost_volumn_net.bn1",
    ),
    (
        "depth_net.cost_volumn_net.2",
        "depth_net.cost_volumn_net.conv2",
    ),
    (
        "depth_net.cost_volumn_net.3",
        "depth_net.cost_volumn_net.bn2",
    ),
    (
        "depth_net.depth_conv.3.global_avg_pool.1",
        "depth_net.depth_conv.aspp.global_avg_pool.conv",
    ),
    (
        "depth_net.depth_conv.3.global_avg_pool.2",
        "depth_net.depth_conv.aspp.global_avg_pool.bn",
    ),
    ("depth_net.depth_conv.3", "depth_net.depth_conv.aspp"),
    ("depth_net.depth_conv.4", "depth_net.depth_conv.out_conv"),
    ("depth_net.depth_conv.*", "depth_net.depth_conv.blocks.$1"),
];
