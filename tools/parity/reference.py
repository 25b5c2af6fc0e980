"""Faithful PyTorch re-implementations of the official ForecastOcc modules (mmcls / mmcv / mmdet /
mmdet3d / BEVDet code paths as described in shared/spec/official-spec.md), written without the
mm* stack, which does not install here. Module and parameter names are the official ones, so every
`state_dict()` key equals the official checkpoint key (spec §12) once the part prefix is added.

Only what the parity fixtures need is implemented; every class names the official class it mirrors.
"""

import math

import torch
import torch.nn.functional as F
from torch import nn


# --------------------------------------------------------------------------------------------
# mmcv building blocks


class Swish(nn.Module):
    """mmcv `Swish`: x * sigmoid(x)."""

    def forward(self, x):
        return x * torch.sigmoid(x)


class Conv2dAdaptivePadding(nn.Conv2d):
    """mmcv `Conv2dAdaptivePadding` (TF "SAME"): padding 0 in the conv, pad computed per input."""

    def __init__(self, in_channels, out_channels, kernel_size, stride=1, padding=0, dilation=1,
                 groups=1, bias=True):
        super().__init__(in_channels, out_channels, kernel_size, stride, 0, dilation, groups, bias)

    def forward(self, x):
        img_h, img_w = x.size()[-2:]
        kernel_h, kernel_w = self.weight.size()[-2:]
        stride_h, stride_w = self.stride
        output_h = math.ceil(img_h / stride_h)
        output_w = math.ceil(img_w / stride_w)
        pad_h = max((output_h - 1) * self.stride[0] + (kernel_h - 1) * self.dilation[0] + 1 - img_h, 0)
        pad_w = max((output_w - 1) * self.stride[1] + (kernel_w - 1) * self.dilation[1] + 1 - img_w, 0)
        if pad_h > 0 or pad_w > 0:
            x = F.pad(x, [pad_w // 2, pad_w - pad_w // 2, pad_h // 2, pad_h - pad_h // 2])
        return F.conv2d(x, self.weight, self.bias, self.stride, self.padding, self.dilation, self.groups)


class ConvModule(nn.Module):
    """mmcv `ConvModule` (conv -> optional `bn` -> optional act), bias iff no norm (bias='auto')."""

    def __init__(self, cin, cout, k, stride=1, padding=0, groups=1, conv='adaptive', dims=2,
                 norm_eps=None, act=None, bias=None):
        super().__init__()
        if bias is None:
            bias = norm_eps is None
        if conv == 'adaptive':
            self.conv = Conv2dAdaptivePadding(cin, cout, k, stride, 0, 1, groups, bias)
        elif dims == 2:
            self.conv = nn.Conv2d(cin, cout, k, stride, padding, groups=groups, bias=bias)
        else:
            self.conv = nn.Conv3d(cin, cout, k, stride, padding, groups=groups, bias=bias)
        if norm_eps is not None:
            self.bn = (nn.BatchNorm2d if dims == 2 else nn.BatchNorm3d)(cout, eps=norm_eps)
        else:
            self.bn = None
        self.act = act

    def forward(self, x):
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        if self.act is not None:
            x = self.act(x)
        return x


# --------------------------------------------------------------------------------------------
# mmcls EfficientNet (spec §2.1)


def make_divisible(value, divisor, min_value=None, min_ratio=0.9):
    """mmcls `make_divisible`."""
    if min_value is None:
        min_value = divisor
    new_value = max(min_value, int(value + divisor / 2) // divisor * divisor)
    if new_value < min_ratio * value:
        new_value += divisor
    return new_value


class SELayer(nn.Module):
    """mmcls `SELayer` (conv1/conv2 ConvModules without norm, Swish then Sigmoid)."""

    def __init__(self, channels, squeeze):
        super().__init__()
        self.global_avgpool = nn.AdaptiveAvgPool2d(1)
        self.conv1 = ConvModule(channels, squeeze, 1, conv='plain', act=Swish())
        self.conv2 = ConvModule(squeeze, channels, 1, conv='plain', act=nn.Sigmoid())

    def forward(self, x):
        out = self.global_avgpool(x)
        out = self.conv1(out)
        out = self.conv2(out)
        return x * out


class InvertedResidual(nn.Module):
    """mmcls `InvertedResidual` with SE, TF-SAME convs, BN eps 1e-3, Swish."""

    def __init__(self, cin, mid, cout, k, stride, squeeze, eps=1e-3):
        super().__init__()
        self.with_res_shortcut = stride == 1 and cin == cout
        self.with_expand_conv = mid != cin
        if self.with_expand_conv:
            self.expand_conv = ConvModule(cin, mid, 1, norm_eps=eps, act=Swish())
        self.depthwise_conv = ConvModule(mid, mid, k, stride, groups=mid, norm_eps=eps, act=Swish())
        self.se = SELayer(mid, squeeze)
        self.linear_conv = ConvModule(mid, cout, 1, norm_eps=eps, act=None)

    def forward(self, x):
        out = x
        if self.with_expand_conv:
            out = self.expand_conv(out)
        out = self.depthwise_conv(out)
        out = self.se(out)
        out = self.linear_conv(out)
        return x + out if self.with_res_shortcut else out


# B0 table rows (kernel, out, stride, expand, repeats); a row with stride 1 joins the previous layer.
B0_LAYERS = [
    [(3, 16, 1, 1, 1)],
    [(3, 24, 2, 6, 2)],
    [(5, 40, 2, 6, 2)],
    [(3, 80, 2, 6, 3), (5, 112, 1, 6, 3)],
    [(5, 192, 2, 6, 4), (3, 320, 1, 6, 1)],
]


def efficientnet_block_specs(width, depth):
    """(in, mid, out, k, stride, sq) per block per layer, as mmcls `model_scaling` derives them."""
    cin = make_divisible(32 * width, 8)
    layers = []
    for groups in B0_LAYERS:
        blocks = []
        for k, out, s, e, r in groups:
            out = make_divisible(out * width, 8)
            for i in range(max(1, math.ceil(r * depth))):
                mid = cin * e
                blocks.append((cin, mid, out, k, s if i == 0 else 1, max(1, mid // (e * 4))))
                cin = out
        layers.append(blocks)
    return make_divisible(32 * width, 8), layers, make_divisible(1280 * width, 8)


class EfficientNet(nn.Module):
    """mmcls `EfficientNet(arch='b3')` at any width/depth multiplier; `layers.{0..6}`."""

    def __init__(self, width=1.2, depth=1.4, out_indices=(2, 3, 4, 6), eps=1e-3, max_layer=6):
        super().__init__()
        stem, specs, head = efficientnet_block_specs(width, depth)
        self.out_indices = out_indices
        layers = [ConvModule(3, stem, 3, 2, norm_eps=eps, act=Swish())]
        for blocks in specs[: max(0, max_layer)]:
            layers.append(nn.Sequential(*[InvertedResidual(*b, eps=eps) for b in blocks]))
        if max_layer >= 6:
            layers.append(ConvModule(specs[-1][-1][2], head, 1, norm_eps=eps, act=Swish()))
        self.layers = nn.ModuleList(layers)

    def forward(self, x):
        outs = []
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i in self.out_indices:
                outs.append(x)
        return outs


# --------------------------------------------------------------------------------------------
# mmdet3d SECONDFPN (spec §2.2)


class SECONDFPN(nn.Module):
    def __init__(self, in_channels, out_channels, upsample_strides):
        super().__init__()
        deblocks = []
        for cin, cout, s in zip(in_channels, out_channels, upsample_strides):
            if s >= 1:
                s = int(s)
                layer = nn.ConvTranspose2d(cin, cout, s, stride=s, bias=False)
            else:
                s = int(round(1 / s))
                layer = nn.Conv2d(cin, cout, s, stride=s, bias=False)
            deblocks.append(nn.Sequential(layer, nn.BatchNorm2d(cout, eps=1e-3, momentum=0.01),
                                          nn.ReLU(inplace=True)))
        self.deblocks = nn.ModuleList(deblocks)

    def forward(self, x):
        return torch.cat([d(x[i]) for i, d in enumerate(self.deblocks)], dim=1)


# --------------------------------------------------------------------------------------------
# mmcv MultiheadAttention / FFN / DetrTransformerDecoderLayer (spec §3.4)


class MultiheadAttention(nn.Module):
    """mmcv `MultiheadAttention` wrapper: `attn` = torch MHA; residual = the un-pos'd query."""

    def __init__(self, embed_dims, num_heads):
        super().__init__()
        self.attn = nn.MultiheadAttention(embed_dims, num_heads, dropout=0.0)

    def forward(self, query, key, value, query_pos, key_pos):
        identity = query
        out = self.attn(query=query + query_pos, key=key + key_pos, value=value)[0]
        return identity + out


class FFN(nn.Module):
    """mmcv `FFN` (2 fcs): `layers = Sequential(Sequential(Linear, ReLU, Dropout), Linear, Dropout)`."""

    def __init__(self, embed_dims, ffn_dims):
        super().__init__()
        self.layers = nn.Sequential(
            nn.Sequential(nn.Linear(embed_dims, ffn_dims), nn.ReLU(inplace=True), nn.Dropout(0.0)),
            nn.Linear(ffn_dims, embed_dims), nn.Dropout(0.0))

    def forward(self, x):
        return x + self.layers(x)


class DetrTransformerDecoderLayer(nn.Module):
    """operation_order (cross_attn, norm, self_attn, norm, ffn, norm), post-norm."""

    def __init__(self, embed_dims, num_heads, ffn_dims):
        super().__init__()
        self.attentions = nn.ModuleList([MultiheadAttention(embed_dims, num_heads),
                                         MultiheadAttention(embed_dims, num_heads)])
        self.ffns = nn.ModuleList([FFN(embed_dims, ffn_dims)])
        self.norms = nn.ModuleList([nn.LayerNorm(embed_dims) for _ in range(3)])

    def forward(self, query, key, value, query_pos, key_pos):
        # sequence-first tensors (L, N, C), as mmcv
        query = self.attentions[0](query, key, value, query_pos, key_pos)
        query = self.norms[0](query)
        query = self.attentions[1](query, query, query, query_pos, query_pos)
        query = self.norms[1](query)
        query = self.ffns[0](query)
        return self.norms[2](query)


def sine_positional_encoding(mask, num_feats, temperature=10000, scale=2 * math.pi, eps=1e-6):
    """mmdet `SinePositionalEncoding(normalize=True, offset=0)`; mask (B, H, W) all False."""
    not_mask = (~mask).int()
    y_embed = not_mask.cumsum(1, dtype=torch.float32)
    x_embed = not_mask.cumsum(2, dtype=torch.float32)
    y_embed = y_embed / (y_embed[:, -1:, :] + eps) * scale
    x_embed = x_embed / (x_embed[:, :, -1:] + eps) * scale
    dim_t = torch.arange(num_feats, dtype=torch.float32)
    dim_t = temperature ** (2 * (dim_t // 2) / num_feats)
    pos_x = x_embed[:, :, :, None] / dim_t
    pos_y = y_embed[:, :, :, None] / dim_t
    b, h, w = mask.size()
    pos_x = torch.stack((pos_x[:, :, :, 0::2].sin(), pos_x[:, :, :, 1::2].cos()), dim=4).view(b, h, w, -1)
    pos_y = torch.stack((pos_y[:, :, :, 0::2].sin(), pos_y[:, :, :, 1::2].cos()), dim=4).view(b, h, w, -1)
    return torch.cat((pos_y, pos_x), dim=3).permute(0, 3, 1, 2)


class FutureStateSynthesizer(nn.Module):
    """mmcv `TransformerLayerSequence` of decoder layers + `post_norm`."""

    def __init__(self, num_layers, embed_dims, num_heads, ffn_dims):
        super().__init__()
        self.layers = nn.ModuleList([DetrTransformerDecoderLayer(embed_dims, num_heads, ffn_dims)
                                     for _ in range(num_layers)])
        self.post_norm = nn.LayerNorm(embed_dims)


class ForecastingModule(nn.Module):
    """ForecastOcc `ForecastingModule` (spec §3). `schedule[l]` = context frame of layer l; the
    official code uses l % num_context."""

    def __init__(self, embed_dims=256, num_heads=16, mlp_ratio=4, num_cams=6,
                 scale_dims=(16, 24, 64, 152), num_context=4, num_future_frames=3,
                 schedule=(0, 1, 2, 3, 0, 1, 2, 3)):
        super().__init__()
        c = embed_dims
        self.c, self.num_cams, self.num_context = c, num_cams, num_context
        self.scale_dims, self.schedule, self.nh = list(scale_dims), list(schedule), num_future_frames
        self.module_a = nn.ModuleList([
            FutureStateSynthesizer(len(schedule), c, num_heads, mlp_ratio * c)
            for _ in range(num_future_frames)])
        self.future_embed = nn.ModuleList([
            nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, c), nn.ReLU(), nn.Linear(c, c))
            for _ in range(num_future_frames)])
        self.temporal_embed = nn.ParameterList([nn.Parameter(torch.randn(num_context, c, 1, 1))
                                                for _ in range(num_future_frames)])
        self.cam_embed = nn.ParameterList([nn.Parameter(torch.randn(num_cams, c, 1, 1))
                                           for _ in range(num_future_frames)])
        self.scale_factor = nn.ParameterList([nn.Parameter(torch.tensor(1.0))
                                              for _ in range(num_future_frames)])
        self.scale_embed = nn.ParameterList([nn.Parameter(torch.randn(num_future_frames, d))
                                             for d in scale_dims])

    def forward(self, past, curr):
        b, n, c, h, w = curr.shape
        mask = torch.zeros(b * n, h, w, dtype=torch.bool)
        pos = sine_positional_encoding(mask, c // 2)  # (bn, c, h, w)
        pos = pos.flatten(2).permute(2, 0, 1)  # (hw, bn, c)
        query0 = curr.reshape(b * n, c, h * w).permute(2, 0, 1)
        per_layer = [[] for _ in self.schedule]
        for hz in range(self.nh):
            p, q = past.clone(), curr.clone()
            off = 0
            for s, d in enumerate(self.scale_dims):
                e = self.scale_embed[s][hz].view(1, 1, d, 1, 1)
                p[:, :, off:off + d] = p[:, :, off:off + d] + e
                q[:, :, off:off + d] = q[:, :, off:off + d] + e
                off += d
            ctx = torch.cat([p, q], dim=1)  # (b, t*n, c, h, w)
            emb = (self.temporal_embed[hz].view(self.num_context, 1, c, 1, 1)
                   + self.cam_embed[hz].view(1, n, c, 1, 1)).reshape(1, self.num_context * n, c, 1, 1)
            ctx = ctx + emb
            query = query0
            synth = self.module_a[hz]
            for li, layer in enumerate(synth.layers):
                fr = self.schedule[li]
                kv = ctx[:, fr * n:(fr + 1) * n].reshape(b * n, c, h * w).permute(2, 0, 1)
                query = layer(query, kv, kv, pos, pos)
                y = self.scale_factor[hz] * self.future_embed[hz](synth.post_norm(query))
                per_layer[li].append(y.permute(1, 2, 0).reshape(b, n, c, h, w))
        return [torch.cat(v, 0) for v in per_layer]


# --------------------------------------------------------------------------------------------
# BEVDet / BEVDepth / BEVStereo DepthNet (spec §5.3, §5.4)


# --- PDCast (reconstructed): shared/spec/pdcast-reconstructed.md §3.3, written from that spec ---


def pdcast_relative_index(w):
    """index[i, j] into the (2w-1)^2 bias table for tokens i, j of a w x w window (row-major)."""
    coords = torch.stack(torch.meshgrid(torch.arange(w), torch.arange(w), indexing='ij')).flatten(1)
    rel = coords[:, :, None] - coords[:, None, :] + (w - 1)  # [2, n, n], coord_i - coord_j
    return rel[0] * (2 * w - 1) + rel[1]


def pdcast_shift_mask(hp, wp, w, s):
    """[windows, n, n]: 0 within a region, -100 across (regions [0, p-w), [p-w, p-s), [p-s, p))."""
    label = torch.zeros(hp, wp, dtype=torch.long)
    cnt = 0
    for rs in (slice(0, hp - w), slice(hp - w, hp - s), slice(hp - s, hp)):
        for cs in (slice(0, wp - w), slice(wp - w, wp - s), slice(wp - s, wp)):
            label[rs, cs] = cnt
            cnt += 1
    win = label.view(hp // w, w, wp // w, w).permute(0, 2, 1, 3).reshape(-1, w * w)
    diff = win[:, :, None] != win[:, None, :]
    return torch.zeros(diff.shape).masked_fill(diff, -100.0)


class PdcastWindowAttention(nn.Module):
    def __init__(self, c, heads, w):
        super().__init__()
        self.heads, self.w = heads, w
        self.qkv = nn.Linear(c, 3 * c)
        self.proj = nn.Linear(c, c)
        self.relative_position_bias_table = nn.Parameter(torch.zeros((2 * w - 1) ** 2, heads))
        nn.init.trunc_normal_(self.relative_position_bias_table, std=0.02)

    def forward(self, x, mask):  # x [B, Hp, Wp, C]
        b, hp, wp, c = x.shape
        w, h = self.w, self.heads
        n, d = w * w, c // h
        win = x.view(b, hp // w, w, wp // w, w, c).permute(0, 1, 3, 2, 4, 5).reshape(-1, n, c)
        qkv = self.qkv(win).view(-1, n, 3, h, d).permute(2, 0, 3, 1, 4)
        q, k, v = qkv[0], qkv[1], qkv[2]
        attn = (q * d ** -0.5) @ k.transpose(-2, -1)
        bias = self.relative_position_bias_table[pdcast_relative_index(w).view(-1)]
        attn = attn + bias.view(n, n, h).permute(2, 0, 1)[None]
        if mask is not None:
            nw = mask.shape[0]
            attn = (attn.view(b, nw, h, n, n) + mask[None, :, None]).view(-1, h, n, n)
        out = (attn.softmax(-1) @ v).transpose(1, 2).reshape(-1, n, c)
        out = self.proj(out).view(b, hp // w, wp // w, w, w, c)
        return out.permute(0, 1, 3, 2, 4, 5).reshape(b, hp, wp, c)


class PdcastMlp(nn.Module):
    def __init__(self, c, hidden):
        super().__init__()
        self.fc1, self.fc2 = nn.Linear(c, hidden), nn.Linear(hidden, c)

    def forward(self, x):
        return self.fc2(F.gelu(self.fc1(x)))


class PdcastBlock(nn.Module):
    def __init__(self, c, heads, w, ratio, shifted):
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(c), nn.LayerNorm(c)
        self.attn = PdcastWindowAttention(c, heads, w)
        self.mlp = PdcastMlp(c, ratio * c)
        self.w, self.shifted = w, shifted

    def forward(self, x, hw):  # x [B, L, C]
        b, l, c = x.shape
        h, wd = hw
        w = self.w
        hp, wp = -(-h // w) * w, -(-wd // w) * w
        u = F.pad(self.norm1(x).view(b, h, wd, c), (0, 0, 0, wp - wd, 0, hp - h))
        s = w // 2 if (self.shifted and min(h, wd) > w) else 0
        mask = None
        if s:
            u = torch.roll(u, shifts=(-s, -s), dims=(1, 2))
            mask = pdcast_shift_mask(hp, wp, w, s)
        y = self.attn(u, mask)
        if s:
            y = torch.roll(y, shifts=(s, s), dims=(1, 2))
        x = x + y[:, :h, :wd].reshape(b, l, c)
        return x + self.mlp(self.norm2(x))


class PdcastStack(nn.Module):
    def __init__(self, c, heads, w, ratio, depth):
        super().__init__()
        self.blocks = nn.ModuleList(PdcastBlock(c, heads, w, ratio, i % 2 == 1) for i in range(depth))


class PdcastHead(nn.Module):
    def __init__(self, c, out):
        super().__init__()
        self.norm, self.proj = nn.LayerNorm(c), nn.Linear(c, out)


class PdcastForecaster(nn.Module):
    """`forecast_head` of the PDCast baseline: (past [B, 3M, C, H, W], curr [B, M, C, H, W]) ->
    [3B, M, C, H, W], horizon-major."""

    def __init__(self, embed_dims=256, width=256, heads=8, depth=6, window=7, ratio=4,
                 num_context=4, num_future=3):
        super().__init__()
        self.t = num_context
        self.merge_norm = nn.LayerNorm(num_context * embed_dims)
        self.merge = nn.Linear(num_context * embed_dims, width, bias=False)
        self.stacks = nn.ModuleList(PdcastStack(width, heads, window, ratio, depth)
                                    for _ in range(num_future))
        self.heads = nn.ModuleList(PdcastHead(width, embed_dims) for _ in range(num_future))

    def forward(self, past, curr):
        b, m, c, h, w = curr.shape
        frames = torch.cat([past.view(b, self.t - 1, m, c, h, w), curr[:, None]], 1)
        z = frames.permute(0, 2, 4, 5, 1, 3).reshape(b * m, h * w, self.t * c)
        z = self.merge(self.merge_norm(z))
        outs = []
        for stack, head in zip(self.stacks, self.heads):
            x = z
            for blk in stack.blocks:
                x = blk(x, (h, w))
            y = head.proj(head.norm(x))
            outs.append(y.view(b, m, h, w, c).permute(0, 1, 4, 2, 3))
        return torch.cat(outs, 0)


class Mlp(nn.Module):
    def __init__(self, cin, hidden, cout):
        super().__init__()
        self.fc1 = nn.Linear(cin, hidden)
        self.act = nn.ReLU()
        self.fc2 = nn.Linear(hidden, cout)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class SELayerBEV(nn.Module):
    """BEVDepth `SELayer` (conv_reduce, ReLU, conv_expand, sigmoid gate)."""

    def __init__(self, c):
        super().__init__()
        self.conv_reduce = nn.Conv2d(c, c, 1, bias=True)
        self.act1 = nn.ReLU()
        self.conv_expand = nn.Conv2d(c, c, 1, bias=True)
        self.gate = nn.Sigmoid()

    def forward(self, x, x_se):
        x_se = self.conv_expand(self.act1(self.conv_reduce(x_se)))
        return x * self.gate(x_se)


class BasicBlock(nn.Module):
    """mmdet `BasicBlock` (conv1/bn1/conv2/bn2/downsample)."""

    def __init__(self, cin, cout, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, 1, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class _ASPPModule(nn.Module):
    def __init__(self, cin, planes, k, padding, dilation):
        super().__init__()
        self.atrous_conv = nn.Conv2d(cin, planes, k, 1, padding, dilation, bias=False)
        self.bn = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU()

    def forward(self, x):
        return self.relu(self.bn(self.atrous_conv(x)))


class ASPP(nn.Module):
    def __init__(self, cin, mid, dilations=(1, 6, 12, 18)):
        super().__init__()
        self.aspp1 = _ASPPModule(cin, mid, 1, 0, dilations[0])
        self.aspp2 = _ASPPModule(cin, mid, 3, dilations[1], dilations[1])
        self.aspp3 = _ASPPModule(cin, mid, 3, dilations[2], dilations[2])
        self.aspp4 = _ASPPModule(cin, mid, 3, dilations[3], dilations[3])
        self.global_avg_pool = nn.Sequential(nn.AdaptiveAvgPool2d((1, 1)),
                                             nn.Conv2d(cin, mid, 1, stride=1, bias=False),
                                             nn.BatchNorm2d(mid), nn.ReLU())
        self.conv1 = nn.Conv2d(int(mid * 5), cin, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cin)
        self.relu = nn.ReLU()
        self.dropout = nn.Dropout(0.5)

    def forward(self, x):
        x1, x2, x3, x4 = self.aspp1(x), self.aspp2(x), self.aspp3(x), self.aspp4(x)
        x5 = self.global_avg_pool(x)
        x5 = F.interpolate(x5, size=x4.size()[2:], mode='bilinear', align_corners=True)
        x = torch.cat((x1, x2, x3, x4, x5), dim=1)
        return self.dropout(self.relu(self.bn1(self.conv1(x))))


class DepthNet(nn.Module):
    """BEVDet `DepthNet(stereo=True, use_dcn=False, use_aspp=True, bias=5.0)`."""

    def __init__(self, cin, mid, ctx, depth, aspp_mid=96, dilations=(1, 6, 12, 18), stereo=True,
                 bias=5.0):
        super().__init__()
        self.depth_channels, self.stereo, self.bias = depth, stereo, bias
        self.reduce_conv = nn.Sequential(nn.Conv2d(cin, mid, 3, 1, 1), nn.BatchNorm2d(mid),
                                         nn.ReLU(inplace=True))
        self.context_conv = nn.Conv2d(mid, ctx, 1, 1, 0)
        self.bn = nn.BatchNorm1d(27)
        self.depth_mlp = Mlp(27, mid, mid)
        self.depth_se = SELayerBEV(mid)
        self.context_mlp = Mlp(27, mid, mid)
        self.context_se = SELayerBEV(mid)
        dcin = mid
        if stereo:
            dcin += depth
            self.cost_volumn_net = nn.Sequential(
                nn.Conv2d(depth, depth, 3, 2, 1), nn.BatchNorm2d(depth),
                nn.Conv2d(depth, depth, 3, 2, 1), nn.BatchNorm2d(depth))
        self.depth_conv = nn.Sequential(
            BasicBlock(dcin, mid, downsample=nn.Conv2d(dcin, mid, 1, 1, 0)),
            BasicBlock(mid, mid), BasicBlock(mid, mid), ASPP(mid, aspp_mid, dilations),
            nn.Conv2d(mid, depth, 1, 1, 0))

    @staticmethod
    def gen_grid(metas, B, N, D, H, W, hi, wi):
        frustum = metas['frustum']
        points = frustum - metas['post_trans'].view(B, N, 1, 1, 1, 3)
        points = torch.inverse(metas['post_rots']).view(B, N, 1, 1, 1, 3, 3).matmul(points.unsqueeze(-1))
        points = torch.cat((points[..., :2, :] * points[..., 2:3, :], points[..., 2:3, :]), 5)
        rots = metas['k2s_sensor'][:, :, :3, :3].contiguous()
        trans = metas['k2s_sensor'][:, :, :3, 3].contiguous()
        combine = rots.matmul(torch.inverse(metas['intrins']))
        points = combine.view(B, N, 1, 1, 1, 3, 3).matmul(points)
        points += trans.view(B, N, 1, 1, 1, 3, 1)
        neg_mask = points[..., 2, 0] < 1e-3
        points = metas['intrins'].view(B, N, 1, 1, 1, 3, 3).matmul(points)
        points = points[..., :2, :] / points[..., 2:3, :]
        points = metas['post_rots'][..., :2, :2].view(B, N, 1, 1, 1, 2, 2).matmul(points).squeeze(-1)
        points += metas['post_trans'][..., :2].view(B, N, 1, 1, 1, 2)
        px = points[..., 0] / (wi - 1.0) * 2.0 - 1.0
        py = points[..., 1] / (hi - 1.0) * 2.0 - 1.0
        px[neg_mask] = -2
        py[neg_mask] = -2
        grid = torch.stack([px, py], dim=-1)
        return grid.view(B * N, D * H, W, 2)

    def calculate_cost_volumn(self, metas):
        prev, curr = metas['cv_feat_list']
        group_size = 4
        _, c, hf, wf = curr.shape
        hi, wi = hf * 4, wf * 4
        B, N, _ = metas['post_trans'].shape
        D, H, W, _ = metas['frustum'].shape
        grid = self.gen_grid(metas, B, N, D, H, W, hi, wi).to(curr.dtype)
        prev = prev.view(B * N, -1, H, W)
        curr = curr.view(B * N, -1, H, W)
        cost_volumn = 0
        for fid in range(curr.shape[1] // group_size):
            prev_curr = prev[:, fid * group_size:(fid + 1) * group_size, ...]
            wrap_prev = F.grid_sample(prev_curr, grid, align_corners=True, padding_mode='zeros')
            curr_tmp = curr[:, fid * group_size:(fid + 1) * group_size, ...]
            cv = curr_tmp.unsqueeze(2) - wrap_prev.view(B * N, -1, D, H, W)
            cost_volumn = cost_volumn + cv.abs().sum(dim=1)
        if not self.bias == 0:
            invalid = wrap_prev[:, 0, ...].view(B * N, D, H, W) == 0
            cost_volumn[invalid] = cost_volumn[invalid] + self.bias
        return (-cost_volumn).softmax(dim=1)

    def forward(self, x, mlp_input, stereo_metas=None):
        mlp_input = self.bn(mlp_input.reshape(-1, mlp_input.shape[-1]))
        x = self.reduce_conv(x)
        context_se = self.context_mlp(mlp_input)[..., None, None]
        context = self.context_conv(self.context_se(x, context_se))
        depth_se = self.depth_mlp(mlp_input)[..., None, None]
        depth = self.depth_se(x, depth_se)
        cost_volumn = None
        if stereo_metas is not None:
            if stereo_metas['cv_feat_list'][0] is None:
                bn, _, h, w = x.shape
                cost_volumn = torch.zeros((bn, self.depth_channels, h * 4, w * 4))
            else:
                with torch.no_grad():
                    cost_volumn = self.calculate_cost_volumn(stereo_metas)
            depth = torch.cat([depth, self.cost_volumn_net(cost_volumn)], dim=1)
        depth = self.depth_conv(depth)
        return torch.cat([depth, context], dim=1), cost_volumn


def make_frustum(image_hw, feat_hw, dbound):
    """BEVDet `create_frustum`: (D, H, W, 3) of (u, v, d); pixel coords from linspace."""
    hi, wi = image_hw
    h, w = feat_hw
    d = torch.arange(*dbound, dtype=torch.float).view(-1, 1, 1).expand(-1, h, w)
    n_d = d.shape[0]
    x = torch.linspace(0, wi - 1, w, dtype=torch.float).view(1, 1, w).expand(n_d, h, w)
    y = torch.linspace(0, hi - 1, h, dtype=torch.float).view(1, h, 1).expand(n_d, h, w)
    return torch.stack((x, y, d), -1)


def get_lidar_coor(frustum, sensor2ego, intrins, post_rots, post_trans, bda):
    """BEVDet `LSSViewTransformer.get_lidar_coor` -> (B, N, D, H, W, 3)."""
    B, N, _, _ = sensor2ego.shape
    points = frustum.to(sensor2ego) - post_trans.view(B, N, 1, 1, 1, 3)
    points = torch.inverse(post_rots).view(B, N, 1, 1, 1, 3, 3).matmul(points.unsqueeze(-1))
    points = torch.cat((points[..., :2, :] * points[..., 2:3, :], points[..., 2:3, :]), 5)
    combine = sensor2ego[:, :, :3, :3].matmul(torch.inverse(intrins))
    points = combine.view(B, N, 1, 1, 1, 3, 3).matmul(points).squeeze(-1)
    points += sensor2ego[:, :, :3, 3].view(B, N, 1, 1, 1, 3)
    points = bda.view(B, 1, 1, 1, 1, 3, 3).matmul(points.unsqueeze(-1)).squeeze(-1)
    return points


def voxel_pooling_v2(coor, depth, feat, lower, interval, grid_size):
    """BEVDet `voxel_pooling_prepare_v2` + `bev_pool_v2` in plain torch (scatter-add).

    coor (B, N, D, H, W, 3) geometry (its B may be smaller than depth's: the §1.7 quirk),
    depth (B', N, D, H, W), feat (B', N, H, W, C) -> (B', C, Z, Y, X)."""
    B, N, D, H, W, _ = coor.shape
    num_points = B * N * D * H * W
    ranks_depth = torch.arange(num_points, dtype=torch.long)
    ranks_feat = torch.arange(num_points // D, dtype=torch.long).reshape(B, N, 1, H, W)
    ranks_feat = ranks_feat.expand(B, N, D, H, W).flatten()
    c = ((coor - lower.to(coor)) / interval.to(coor))
    c = c.long().view(num_points, 3)  # .long() truncates toward zero (spec §5.5)
    batch_idx = torch.arange(B).reshape(B, 1).expand(B, num_points // B).reshape(num_points, 1)
    c = torch.cat((c, batch_idx), 1)
    gx, gy, gz = grid_size
    kept = ((c[:, 0] >= 0) & (c[:, 0] < gx) & (c[:, 1] >= 0) & (c[:, 1] < gy)
            & (c[:, 2] >= 0) & (c[:, 2] < gz))
    c, ranks_depth, ranks_feat = c[kept], ranks_depth[kept], ranks_feat[kept]
    ranks_bev = c[:, 3] * (gz * gy * gx) + c[:, 2] * (gy * gx) + c[:, 1] * gx + c[:, 0]
    Bp, C = depth.shape[0], feat.shape[-1]
    out = torch.zeros(Bp * gz * gy * gx, C, dtype=depth.dtype)
    vals = depth.reshape(-1)[ranks_depth].unsqueeze(1) * feat.reshape(-1, C)[ranks_feat]
    out.index_add_(0, ranks_bev, vals)
    return out.view(Bp, gz, gy, gx, C).permute(0, 4, 1, 2, 3).contiguous(), int(kept.sum())


# --------------------------------------------------------------------------------------------
# BEVDet CustomResNet3D / LSSFPN3D and the ForecastOcc head (spec §6, §7)


class BasicBlock3D(nn.Module):
    def __init__(self, cin, cout, stride=1, downsample=None):
        super().__init__()
        self.conv1 = ConvModule(cin, cout, 3, stride, 1, conv='plain', dims=3, norm_eps=1e-5,
                                act=nn.ReLU(inplace=True))
        self.conv2 = ConvModule(cout, cout, 3, 1, 1, conv='plain', dims=3, norm_eps=1e-5)
        self.downsample = downsample
        self.relu = nn.ReLU(inplace=True)

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        return self.relu(self.conv2(self.conv1(x)) + identity)


class CustomResNet3D(nn.Module):
    def __init__(self, numC_input, num_layer, num_channels, stride):
        super().__init__()
        layers, cin = [], numC_input
        for i in range(len(num_layer)):
            blocks = [BasicBlock3D(cin, num_channels[i], stride[i],
                                   ConvModule(cin, num_channels[i], 3, stride[i], 1, conv='plain',
                                              dims=3, norm_eps=1e-5))]
            cin = num_channels[i]
            blocks += [BasicBlock3D(cin, cin) for _ in range(num_layer[i] - 1)]
            layers.append(nn.Sequential(*blocks))
        self.layers = nn.Sequential(*layers)

    def forward(self, x):
        feats = []
        for layer in self.layers:
            x = layer(x)
            feats.append(x)
        return feats


class LSSFPN3D(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.up1 = nn.Upsample(scale_factor=2, mode='trilinear', align_corners=True)
        self.up2 = nn.Upsample(scale_factor=4, mode='trilinear', align_corners=True)
        self.conv = ConvModule(cin, cout, 1, 1, 0, conv='plain', dims=3, norm_eps=1e-5,
                               act=nn.ReLU(inplace=True))

    def forward(self, feats):
        x_8, x_16, x_32 = feats
        x_16 = self.up1(x_16)
        x_32 = self.up2(x_32)
        if x_16.shape[2:] != x_8.shape[2:]:
            x_16 = F.interpolate(x_16, x_8.shape[2:], mode='trilinear', align_corners=True)
        if x_32.shape[2:] != x_8.shape[2:]:
            x_32 = F.interpolate(x_32, x_8.shape[2:], mode='trilinear', align_corners=True)
        return self.conv(torch.cat([x_8, x_16, x_32], dim=1))


class OccHead(nn.Module):
    """`final_conv` (Conv3d + bias + ReLU, no norm) and `predicter` (Linear, Softplus, Linear)."""

    def __init__(self, cin=64, conv=32, hidden=64, classes=18):
        super().__init__()
        self.final_conv = ConvModule(cin, conv, 3, 1, 1, conv='plain', dims=3, bias=True,
                                     act=nn.ReLU(inplace=True))
        self.predicter = nn.Sequential(nn.Linear(conv, hidden), nn.Softplus(), nn.Linear(hidden, classes))

    def forward(self, x):
        x = self.final_conv(x).permute(0, 4, 3, 2, 1)
        return self.predicter(x)


# --------------------------------------------------------------------------------------------
# The composed detector at test time (spec §1.2-1.10), B = 1


def get_mlp_input(sensor2keyego, intrin, post_rot, post_tran, bda):
    """BEVDet `get_mlp_input` (27 values; sensor2keyego of the key frame)."""
    B, N, _, _ = intrin.shape
    bda = bda.view(B, 1, 3, 3).repeat(1, N, 1, 1)
    m = torch.stack([
        intrin[:, :, 0, 0], intrin[:, :, 1, 1], intrin[:, :, 0, 2], intrin[:, :, 1, 2],
        post_rot[:, :, 0, 0], post_rot[:, :, 0, 1], post_tran[:, :, 0],
        post_rot[:, :, 1, 0], post_rot[:, :, 1, 1], post_tran[:, :, 1],
        bda[:, :, 0, 0], bda[:, :, 0, 1], bda[:, :, 1, 0], bda[:, :, 1, 1], bda[:, :, 2, 2]], dim=-1)
    return torch.cat([m, sensor2keyego[:, :, :3, :].reshape(B, N, -1)], dim=-1)


class ViewTransformer(nn.Module):
    def __init__(self, depth_net):
        super().__init__()
        self.depth_net = depth_net


class ForecastOccRef(nn.Module):
    """ForecastOcc `simple_test` path: image encoder on 4 frames, stereo BEV of t-1 and t,
    ForecastingModule, lifting of the forecasts (official-compat: only +1 s splatted), pair fusion,
    3D encoder and head. Attribute names = official state-dict prefixes."""

    def __init__(self, backbone, neck, forecaster, depth_net, pre, enc, fpn, head_in, head_conv,
                 head_hidden, classes, image_hw, dbound, lower, interval, grid_size):
        super().__init__()
        self.img_backbone = backbone
        self.img_neck = neck
        self.forecast_head = forecaster
        self.img_view_transformer = ViewTransformer(depth_net)
        self.pre_process_net = pre
        self.img_bev_encoder_backbone = enc
        self.img_bev_encoder_neck = fpn
        self.final_conv = ConvModule(head_in, head_conv, 3, 1, 1, conv='plain', dims=3, bias=True,
                                     act=nn.ReLU(inplace=True))
        self.predicter = nn.Sequential(nn.Linear(head_conv, head_hidden), nn.Softplus(),
                                       nn.Linear(head_hidden, classes))
        self.image_hw, self.dbound = image_hw, dbound
        self.lower, self.interval, self.grid_size = lower, interval, grid_size

    def encode(self, imgs):
        feats = self.img_backbone(imgs)
        return feats[0], self.img_neck(feats)

    def lift(self, depth_out, n_depth, coor, n_cams):
        depth = depth_out[:, :n_depth].softmax(1)
        ctx = depth_out[:, n_depth:]
        bn, c, h, w = ctx.shape
        b = bn // n_cams
        vol, _ = voxel_pooling_v2(coor, depth.view(b, n_cams, n_depth, h, w),
                                  ctx.view(b, n_cams, c, h, w).permute(0, 1, 3, 4, 2),
                                  self.lower, self.interval, self.grid_size)
        return vol, depth

    def forward(self, imgs, intrins, post_rots, post_trans, s2k, curr2adj, bda, lift_all):
        """imgs (1, F, N, 3, H, W) frames [t, t-1, t-2, t-3]; geometry (F, N, ...) float32."""
        _, F_, N, _, H, W = imgs.shape
        stereo, neck = self.encode(imgs.reshape(F_ * N, 3, H, W))
        stereo = list(stereo.view(F_, N, *stereo.shape[1:]).unbind(0))
        neck = list(neck.view(F_, N, *neck.shape[1:]).unbind(0))
        geometry = (intrins, post_rots, post_trans, s2k, curr2adj, bda)
        return self._from_features(stereo, neck, geometry, lift_all)

    def forward_train(self, imgs, future_imgs, intrins, post_rots, post_trans, s2k, curr2adj, bda,
                      lift_all):
        """The official `forward_train` of stage 2 (official-spec.md §1.4-1.8), frozen encoder:
        frames t-1..t-3 and the future images encoded under no_grad, frame t-1 lifted under
        no_grad (its BN statistics still move), frame t and the forecasts with grad.
        future_imgs (1, 3, N, 3, H, W) = the frame-0 images of seqs 1..3. Returns logits
        [current, +1 s, +2 s, +3 s], depth [current cams; +1 s; +2 s; +3 s], the per-layer
        forecasts and the alignment targets (3, N, C, h, w)."""
        assert not any(p.requires_grad for p in self.img_backbone.parameters())
        _, F_, N, _, H, W = imgs.shape
        with torch.no_grad():
            past = [self.encode(imgs[0, f]) for f in range(1, F_)]
            targets = torch.stack([self.encode(future_imgs[0, h])[1]
                                   for h in range(future_imgs.shape[1])])
        cur = self.encode(imgs[0, 0])
        stereo = [cur[0]] + [e[0] for e in past]
        neck = [cur[1]] + [e[1] for e in past]
        geometry = (intrins, post_rots, post_trans, s2k, curr2adj, bda)
        logits, depth, per_layer = self._from_features(stereo, neck, geometry, lift_all)
        return logits, depth, per_layer, targets

    def forward_current_train(self, imgs, intrins, post_rots, post_trans, s2k, curr2adj, bda):
        """Stage 1 (current occupancy) as occ_model's `ForecastOcc::forward_current` trains it
        (the official stage-1 code is not released): frame t encoded with grad in a call of its
        own, t-1 and t-2 in one no_grad call (train-mode BN pools them), the stereo BEV of t-1
        (no_grad) and t fused and decoded. Returns logits (1, X, Y, Z, classes) and the depth of
        frame t."""
        _, F_, N, _, H, W = imgs.shape
        cur = self.encode(imgs[0, 0])
        with torch.no_grad():
            ps, pn = self.encode(imgs[0, 1:3].reshape(2 * N, 3, H, W))
        stereo = [cur[0], ps[:N], ps[N:]]
        neck = [cur[1], pn[:N], pn[N:]]
        geometry = (intrins, post_rots, post_trans, s2k, curr2adj, bda)
        observed = self._observer(stereo, neck, geometry)
        with torch.no_grad():
            bev_prev, _ = observed(1)
        bev_cur, depth_cur = observed(0)
        v = self.img_bev_encoder_neck(self.img_bev_encoder_backbone(torch.cat([bev_prev, bev_cur], 1)))
        return self.predicter(self.final_conv(v).permute(0, 4, 3, 2, 1)), depth_cur

    def _observer(self, stereo, neck, geometry):
        """`observed(f)`: the stereo DepthNet, lift and pre_process_net of context frame f."""
        intrins, post_rots, post_trans, s2k, curr2adj, bda = geometry
        N = neck[0].shape[0]
        dn = self.img_view_transformer.depth_net
        D = dn.depth_channels
        frustum = make_frustum(self.image_hw, neck[0].shape[-2:], self.dbound)
        cv_frustum = make_frustum(self.image_hw, stereo[0].shape[-2:], self.dbound)

        def observed(f):
            mlp = get_mlp_input(s2k[0:1], intrins[f:f + 1], post_rots[f:f + 1], post_trans[f:f + 1], bda[None])
            coor = get_lidar_coor(frustum, s2k[f:f + 1], intrins[f:f + 1], post_rots[f:f + 1],
                                  post_trans[f:f + 1], bda[None])
            metas = {'post_trans': post_trans[f:f + 1], 'post_rots': post_rots[f:f + 1],
                     'intrins': intrins[f:f + 1], 'k2s_sensor': curr2adj[f:f + 1],
                     'frustum': cv_frustum, 'cv_feat_list': [stereo[f + 1], stereo[f]]}
            out, _ = dn(neck[f], mlp, metas)
            vol, depth = self.lift(out, D, coor, N)
            return self.pre_process_net(vol)[0], depth
        return observed

    def _from_features(self, stereo, neck, geometry, lift_all):
        """Everything after the image encoder; stereo / neck: per-frame (N, C, h, w) lists,
        frames [t, t-1, t-2, t-3]. Frame t-1 is lifted under no_grad (§1.6)."""
        intrins, post_rots, post_trans, s2k, curr2adj, bda = geometry
        N = neck[0].shape[0]
        dn = self.img_view_transformer.depth_net
        D = dn.depth_channels
        frustum = make_frustum(self.image_hw, neck[0].shape[-2:], self.dbound)
        observed = self._observer(stereo, neck, geometry)
        with torch.no_grad():
            bev_prev, _ = observed(1)
        bev_cur, depth_cur = observed(0)
        past = torch.cat([neck[3], neck[2], neck[1]], 0)[None]
        per_layer = self.forecast_head(past, neck[0][None])
        fut = per_layer[-1]  # (3, N, C, h, w)
        nh = fut.shape[0]
        mlp0 = get_mlp_input(s2k[0:1], intrins[0:1], post_rots[0:1], post_trans[0:1], bda[None])
        out, _ = dn(fut.reshape(nh * N, *fut.shape[2:]), mlp0.repeat(nh, 1, 1),
                    {'cv_feat_list': [None]})
        c0 = get_lidar_coor(frustum, s2k[0:1], intrins[0:1], post_rots[0:1], post_trans[0:1], bda[None])
        vol, depth_fut = self.lift(out, D, c0.repeat(nh, 1, 1, 1, 1, 1) if lift_all else c0, N)
        fut_bev = self.pre_process_net(vol)[0]
        x = torch.cat([torch.cat([bev_prev, bev_cur], 1)]
                      + [torch.cat([bev_cur, fut_bev[h:h + 1]], 1) for h in range(nh)], 0)
        v = self.img_bev_encoder_neck(self.img_bev_encoder_backbone(x))
        logits = self.predicter(self.final_conv(v).permute(0, 4, 3, 2, 1))
        return logits, torch.cat([depth_cur, depth_fut], 0), per_layer
