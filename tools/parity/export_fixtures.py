"""Exports the PyTorch parity fixtures read by crates/occ-model/tests/parity_*.rs.

    TORCH=1 bash tools/setup_venv.sh            # once: torch (CPU), timm, safetensors
    .venv/bin/python tools/parity/export_fixtures.py [case ...]   # default: every case

Per case: `crates/occ-model/tests/fixtures/<case>/weights.npz` (the module's `state_dict()`, keys
relative to the official part prefix, float32; `num_batches_tracked` kept as int64) and `io.npz`
(inputs and eval-mode outputs). BatchNorm affine parameters are randomised and running statistics
moved away from 0/1 by a few training-mode forwards before switching to eval. Seed 0 per case.
"""

import copy
import math
import os
import sys

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import reference as R  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
FIXTURES = os.path.join(ROOT, 'crates', 'occ-model', 'tests', 'fixtures')


def seed(s=0):
    torch.manual_seed(s)
    np.random.seed(s)


def prepare_bn(model, warm_inputs):
    """Random BN affine params, then training-mode forwards (momentum 0.5) to move the stats."""
    bns = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    saved = []
    with torch.no_grad():
        for m in bns:
            m.weight.uniform_(0.5, 1.5)
            m.bias.normal_(0.0, 0.2)
            saved.append(m.momentum)
            m.momentum = 0.5
    model.train()
    with torch.no_grad():
        for args in warm_inputs:
            model(*args)
    for m, mom in zip(bns, saved):
        m.momentum = mom
    model.eval()
    for m in bns:
        assert not torch.allclose(m.running_var, torch.ones_like(m.running_var))


def to_np(t):
    return t.detach().cpu().contiguous().numpy()


def keep_f64(a):
    """Geometry stays float64 (the model's inputs are f64), integers keep their type (uint8
    images and labels of the training fixture, indices); everything else is float32."""
    return a if a.dtype == np.float64 or np.issubdtype(a.dtype, np.integer) else a.astype(np.float32)


def save(case, state, io, note=''):
    d = os.path.join(FIXTURES, case)
    os.makedirs(d, exist_ok=True)
    w = {}
    for k, v in state.items():
        a = to_np(v)
        w[k] = a.astype(np.int64) if k.endswith('num_batches_tracked') else a.astype(np.float32)
    np.savez_compressed(os.path.join(d, 'weights.npz'), **w)
    np.savez_compressed(os.path.join(d, 'io.npz'),
                        **{k: keep_f64(to_np(v)) for k, v in io.items()})
    size = sum(os.path.getsize(os.path.join(d, f)) for f in ('weights.npz', 'io.npz'))
    with open(os.path.join(d, 'README.md'), 'w') as f:
        f.write(f'`{case}`: torch {torch.__version__}, seed 0, '
                f'`.venv/bin/python tools/parity/export_fixtures.py {case}`. {note}\n')
    print(f'{case}: {len(w)} tensors, {size / 1024:.0f} KiB')


def rand(*shape, scale=1.0, offset=0.0):
    return torch.randn(*shape) * scale + offset


# --------------------------------------------------------------------------------------------


def case_efficientnet():
    """Stem + every block kind (no-expand, expand, k3/k5 stride-2 TF-SAME on odd sizes, SE,
    residual) at width 0.1, depth 0.5; every layer output compared."""
    seed()
    m = R.EfficientNet(0.1, 0.5, out_indices=tuple(range(7)))
    prepare_bn(m, [(rand(2, 3, 45, 70, offset=0.3),) for _ in range(3)])
    x = rand(2, 3, 45, 70)
    with torch.no_grad():
        outs = m(x)
    io = {'input': x, **{f'out{i}': o for i, o in enumerate(outs)}}
    save('efficientnet', m.state_dict(), io, 'mmcls EfficientNet width 0.1 depth 0.5, every layer output, input 2x3x45x70.')


def case_efficientnet_full_depth():
    """The b3 block structure (depth 1.4: 26 blocks) at width 0.1 and a reduced 64x96 input."""
    seed()
    m = R.EfficientNet(0.1, 1.4)
    prepare_bn(m, [(rand(1, 3, 64, 96, offset=0.3),) for _ in range(3)])
    x = rand(1, 3, 64, 96)
    with torch.no_grad():
        outs = m(x)
    io = {'input': x, **{f'out{i}': o for i, o in enumerate(outs)}}
    save('efficientnet_full_depth', m.state_dict(), io,
         'mmcls EfficientNet width 0.1 depth 1.4 (b3 depth), out_indices (2,3,4,6), input 1x3x64x96.')


def check_reference_against_timm():
    """Second reference: timm `tf_efficientnet_b3` with the same weights (positional mapping)."""
    try:
        import timm
    except ImportError:
        print('timm not installed: cross-check skipped')
        return
    seed()
    ours = R.EfficientNet(1.2, 1.4, out_indices=(6,))
    t = timm.create_model('tf_efficientnet_b3', pretrained=False)
    prepare_bn(ours, [(rand(1, 3, 64, 96),)])
    src = [(k, v) for k, v in ours.state_dict().items()]
    dst = [(k, v) for k, v in t.state_dict().items() if not k.startswith('classifier')]
    assert len(src) == len(dst), (len(src), len(dst))
    new = {}
    for (ks, vs), (kd, vd) in zip(src, dst):
        assert vs.shape == vd.shape, (ks, kd, vs.shape, vd.shape)
        new[kd] = vs
    t.load_state_dict(new, strict=False)
    t.eval()
    x = rand(1, 3, 64, 96)
    with torch.no_grad():
        a = ours(x)[0]
        b = t.forward_features(x)
    err = ((a - b).abs().max() / b.abs().max()).item()
    from tolerance import between_two_paths, module_budget
    bound = between_two_paths(module_budget(t))
    print(f'timm tf_efficientnet_b3 vs reference EfficientNet-b3: max rel err {err:.2e} (bound {bound:.2e})')
    assert err <= bound


def case_second_fpn():
    seed()
    ins, outs = [8, 12, 20, 40], [4, 6, 8, 14]
    m = R.SECONDFPN(ins, outs, [0.25, 0.5, 1, 2])
    shapes = [(2, 8, 16, 24), (2, 12, 8, 12), (2, 20, 4, 6), (2, 40, 2, 3)]
    prepare_bn(m, [([rand(*s, offset=0.5) for s in shapes],) for _ in range(3)])
    xs = [rand(*s) for s in shapes]
    with torch.no_grad():
        y = m(xs)
    save('second_fpn', m.state_dict(), {**{f'in{i}': x for i, x in enumerate(xs)}, 'out': y},
         'SECONDFPN in [8,12,20,40] out [4,6,8,14] strides [1/4,1/2,1,2].')


def case_decoder_layer():
    seed()
    c, heads, ffn = 32, 4, 64
    m = R.DetrTransformerDecoderLayer(c, heads, ffn).eval()
    with torch.no_grad():
        for norm in m.norms:
            norm.weight.uniform_(0.5, 1.5)
            norm.bias.normal_(0, 0.2)
        for a in m.attentions:
            a.attn.in_proj_bias.normal_(0, 0.2)
            a.attn.out_proj.bias.normal_(0, 0.2)
    n, l, s = 3, 12, 10
    q, kv = rand(l, n, c), rand(s, n, c)
    qp, kp = rand(l, n, c), rand(s, n, c)
    with torch.no_grad():
        y = m(q, kv, kv, qp, kp)
    bf = lambda t: t.permute(1, 0, 2)  # noqa: E731  saved batch-first for the Rust layer
    save('decoder_layer', m.state_dict(),
         {'query': bf(q), 'key_value': bf(kv), 'query_pos': bf(qp), 'key_pos': bf(kp), 'out': bf(y)},
         'DetrTransformerDecoderLayer embed 32, 4 heads, ffn 64; io saved batch-first [n, l, c].')


def forecasting_case(name, schedule):
    seed()
    c, n = 16, 2
    m = R.ForecastingModule(embed_dims=c, num_heads=2, mlp_ratio=2, num_cams=n,
                            scale_dims=(2, 4, 4, 6), num_context=4, num_future_frames=3,
                            schedule=schedule).eval()
    with torch.no_grad():
        for p in m.scale_factor:
            p.uniform_(0.5, 1.5)
        for mod in m.modules():
            if isinstance(mod, nn.LayerNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0, 0.2)
    b, h, w = 1, 2, 3
    past, curr = rand(b, 3 * n, c, h, w), rand(b, n, c, h, w)
    with torch.no_grad():
        per_layer = m(past, curr)
    io = {'past': past, 'current': curr, **{f'layer{i}': y for i, y in enumerate(per_layer)}}
    save(name, m.state_dict(), io, f'ForecastingModule embed 16, 2 heads, 2 cams, schedule {list(schedule)}.')


def case_forecasting_cyclic():
    forecasting_case('forecasting_cyclic', [0, 1, 2, 3, 0])


def case_forecasting_blocked():
    forecasting_case('forecasting_blocked', [0, 0, 1, 1, 2, 2, 3, 3])


def case_pdcast():
    """PDCast (reconstructed) at small sizes: padding (5x7 -> 6x9), a W-MSA and an SW-MSA block,
    width != embed_dims, LayerNorm affine parameters randomised."""
    seed()
    c, n = 12, 2
    m = R.PdcastForecaster(embed_dims=c, width=16, heads=2, depth=2, window=3, ratio=2).eval()
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.LayerNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0, 0.2)
            if isinstance(mod, R.PdcastWindowAttention):
                mod.relative_position_bias_table.normal_(0, 0.5)
    b, h, w = 1, 5, 7
    past, curr = rand(b, 3 * n, c, h, w), rand(b, n, c, h, w)
    with torch.no_grad():
        out = m(past, curr)
    assert out.shape == (3 * b, n, c, h, w)
    save('pdcast', m.state_dict(), {'past': past, 'current': curr, 'out': out},
         'PdcastForecaster embed 12, width 16, 2 heads, 2 blocks (W, SW), window 3, ratio 2; '
         'maps 5x7 (padded to 6x9), 2 cams.')


def fsa_official_layer(pred, target):
    """One decoder layer's Future State Alignment, released variant (official-spec.md §4.1,
    unweighted): per horizon i, smooth-L1 (beta 1) + 1 - mean over cameras of the cosine
    similarity, averaged over the horizons. pred / target (horizons, cams, c, h, w)."""
    k = pred.shape[0]
    hub = torch.stack([F.smooth_l1_loss(pred[i], target[i], beta=1.0) for i in range(k)])
    cos = torch.stack([1 - F.cosine_similarity(pred[i].flatten(1), target[i].flatten(1), dim=1,
                                               eps=1e-8).mean() for i in range(k)])
    return (hub + cos).mean()


def depth_targets_ref(depth, ds, nb, start, step):
    """official-spec.md §4.3 targets: per ds x ds patch the minimum non-zero depth, bin
    (d - (start - step)) / step kept in [0, nb + 1), one-hot without class 0; depth (m, H, W).
    Returns the one-hot (m, H/ds, W/ds, nb) and the foreground mask."""
    nm, hh, ww = depth.shape
    d = torch.where(depth == 0, torch.full_like(depth, 1e5), depth)
    d = d.view(nm, hh // ds, ds, ww // ds, ds).permute(0, 1, 3, 2, 4).reshape(nm, hh // ds, ww // ds, -1)
    b = (d.min(-1).values - (start - step)) / step
    b = torch.where((b < nb + 1) & (b >= 0), b, torch.zeros_like(b))
    one_hot = F.one_hot(b.long(), num_classes=nb + 1)[..., 1:].to(depth.dtype)
    return one_hot, one_hot.max(-1).values > 0


def depth_bce_ref(prob, one_hot, fg):
    """The depth BCE (official-spec.md §4.3, unweighted): element-wise BCE of the softmax
    probabilities prob (m, D, h, w) over the foreground patches, summed, / max(1, #fg)."""
    p = prob.permute(0, 2, 3, 1)
    return F.binary_cross_entropy(p[fg], one_hot[fg], reduction='none').sum() / max(1.0, fg.sum().item())


def case_losses():
    """The three training losses of official-spec.md §4 on seeded tensors, with the gradients of
    each loss with respect to its input (autograd): FSA per layer in the released variant
    (smooth-L1 beta 1 + 1 - mean cosine, per horizon, averaged) and the paper's (Huber delta 2 of
    each camera map's L2 distance + the same cosine term), the occupancy CE (mean over every
    voxel), and the depth BCE on softmax probabilities (patch minimum, bins, foreground sum /
    #fg). Written for crates/occ-train/tests/loss_parity.rs."""
    seed()
    k, m, c, h, w = 3, 2, 8, 4, 5
    pred, target = rand(k, m, c, h, w), rand(k, m, c, h, w, scale=1.5)
    p1 = pred.clone().requires_grad_(True)
    fsa_official = fsa_official_layer(p1, target)
    fsa_official.backward()
    p2 = pred.clone().requires_grad_(True)
    norm = (p2 - target).flatten(2).norm(dim=2)  # [k, m]: each camera map's L2 distance
    delta = 2.0
    huber = torch.where(norm <= delta, 0.5 * norm ** 2, delta * (norm - 0.5 * delta))
    cos2 = torch.stack([1 - F.cosine_similarity(p2[i].flatten(1), target[i].flatten(1), dim=1,
                                                eps=1e-8).mean() for i in range(k)])
    fsa_paper = huber.mean() + cos2.mean()
    fsa_paper.backward()

    logits = rand(2, 4, 4, 2, 18, scale=2.0).requires_grad_(True)
    labels = torch.randint(0, 18, (2, 4, 4, 2))
    ce = F.cross_entropy(logits.reshape(-1, 18), labels.reshape(-1))
    ce.backward()

    nm, hh, ww, ds, nb, start, step = 2, 8, 16, 4, 12, 1.0, 0.5
    depth = torch.rand(nm, hh, ww) * 8.0 + 0.3
    depth[torch.rand(nm, hh, ww) < 0.6] = 0.0
    one_hot, fg = depth_targets_ref(depth, ds, nb, start, step)  # [nm, h, w, nb], [nm, h, w]
    depth_logits = rand(nm, nb, hh // ds, ww // ds, scale=2.0).requires_grad_(True)
    bce = depth_bce_ref(depth_logits.softmax(1), one_hot, fg)
    bce.backward()
    io = {
        'pred': pred, 'target': target,
        'fsa_official': fsa_official, 'fsa_official_grad': p1.grad,
        'fsa_paper': fsa_paper, 'fsa_paper_grad': p2.grad,
        'logits': logits, 'labels': labels.double(), 'ce': ce, 'ce_grad': logits.grad,
        'depth': depth, 'depth_one_hot': one_hot, 'depth_fg': fg.float(),
        'depth_logits': depth_logits, 'bce': bce, 'bce_grad': depth_logits.grad,
    }
    save('losses', {}, io, 'Losses of official-spec.md §4 on seeded tensors and their input '
         'gradients (FSA both variants, occupancy CE, depth BCE with 12 bins from 1 m at 0.5 m, '
         'patches of 4).')


def case_optim():
    """The optimizer recipe of official-spec.md §10 on a toy of two Linear layers, one under
    `forecast_head` (lr x 100): AdamW (betas 0.9/0.999, eps 1e-8, weight decay 0.01), global-norm
    clip 5, mmcv linear warmup (5 iterations from ratio 0.001, base lr 1e-2), and the EMA of
    MEGVIIEMAHook (d = 0.999 (1 - exp(-updates / 2000)), updates from 10, incremented before
    each update), over 20 steps on a fixed sequence of batches. Records every step's loss, the
    gradient norm before clipping, the parameters after steps 1 and 20 and the EMA after step 3.
    Written for crates/occ-train/tests/optim_parity.rs."""
    seed()
    fh, other = nn.Linear(3, 4), nn.Linear(4, 2)
    init = {'forecast_head.weight': fh.weight.detach().clone(), 'forecast_head.bias': fh.bias.detach().clone(),
            'other.weight': other.weight.detach().clone(), 'other.bias': other.bias.detach().clone()}
    base, warmup, ratio, mult = 1e-2, 5, 0.001, 100.0
    opt = torch.optim.AdamW([{'params': fh.parameters(), 'lr_mult': mult},
                             {'params': other.parameters(), 'lr_mult': 1.0}],
                            lr=base, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    named = lambda: {'forecast_head.weight': fh.weight, 'forecast_head.bias': fh.bias,  # noqa: E731
                     'other.weight': other.weight, 'other.bias': other.bias}
    ema = {k: v.detach().clone() for k, v in named().items()}
    updates = 10
    xs = torch.randn(20, 5, 3)
    ys = torch.randn(20, 5, 2) * 8.0
    losses, norms, io = [], [], {}
    for it in range(20):
        lr = base * (1 - (1 - it / warmup) * (1 - ratio)) if it < warmup else base
        for g in opt.param_groups:
            g['lr'] = lr * g['lr_mult']
        opt.zero_grad()
        loss = ((other(torch.tanh(fh(xs[it]))) - ys[it]) ** 2).mean()
        loss.backward()
        norms.append(float(torch.nn.utils.clip_grad_norm_(list(fh.parameters()) + list(other.parameters()), 5.0)))
        opt.step()
        losses.append(float(loss.detach()))
        updates += 1
        d = 0.999 * (1 - math.exp(-updates / 2000))
        with torch.no_grad():
            for k, v in named().items():
                ema[k] = ema[k] * d + v.detach() * (1 - d)
        if it == 0:
            io.update({f'step1.{k}': v.detach().clone() for k, v in named().items()})
        if it == 2:
            io.update({f'ema3.{k}': v.clone() for k, v in ema.items()})
    io.update({f'step20.{k}': v.detach().clone() for k, v in named().items()})
    io.update({f'init.{k}': v for k, v in init.items()})
    io.update({'xs': xs, 'ys': ys, 'losses': torch.tensor(losses, dtype=torch.float64),
               'grad_norms': torch.tensor(norms, dtype=torch.float64)})
    assert max(norms) > 5.0 > min(norms), norms  # the clip acts on some steps only
    save('optim', {}, io, 'AdamW groups (x100), clip 5, warmup, EMA on a two-Linear toy, 20 steps.')


def case_head():
    seed()
    m = R.OccHead(8, 6, 12, 18).eval()
    x = rand(2, 8, 4, 6, 5)
    with torch.no_grad():
        # scale so the Softplus threshold (20) branch is also hit
        m.predicter[0].bias[:3] += 25.0
        y = m(x)
    save('head', m.state_dict(), {'input': x, 'out': y},
         'final_conv Conv3d 8->6 (+bias, ReLU), predicter 6->12->18 (Softplus).')


def case_resnet3d_fpn3d():
    seed()
    pre = R.CustomResNet3D(8, [1], [8], [1])
    enc = R.CustomResNet3D(16, [1, 2, 2], [8, 12, 16], [1, 2, 2])
    neck = R.LSSFPN3D(36, 8)
    full = nn.ModuleDict({'pre_process_net': pre, 'img_bev_encoder_backbone': enc,
                          'img_bev_encoder_neck': neck})

    class Both(nn.Module):
        def __init__(self):
            super().__init__()
            self.m = full

        def forward(self, a, b):
            self.m['pre_process_net'](a)
            return self.m['img_bev_encoder_neck'](self.m['img_bev_encoder_backbone'](b))

    both = Both()
    prepare_bn(both, [(rand(2, 8, 4, 8, 12, offset=0.3), rand(2, 16, 4, 8, 12, offset=0.3))
                      for _ in range(3)])
    a, b = rand(2, 8, 4, 8, 12), rand(2, 16, 4, 8, 12)
    with torch.no_grad():
        pre_out = pre(a)[0]
        stages = enc(b)
        y = neck(stages)
        # odd sizes: LSSFPN3D's x2 / x4 upsampling misses the finest size and falls back to a
        # second trilinear resize (never hit by the official 16x200x200 grid)
        b_odd = rand(1, 16, 5, 7, 9)
        y_odd = neck(enc(b_odd))
    save('resnet3d_fpn3d', full.state_dict(),
         {'pre_in': a, 'pre_out': pre_out, 'enc_in': b, 'stage0': stages[0], 'stage1': stages[1],
          'stage2': stages[2], 'out': y, 'odd_enc_in': b_odd, 'odd_out': y_odd},
         'pre_process_net 8->8, encoder 16->[8,12,16] blocks [1,2,2] strides [1,2,2], LSSFPN3D 36->8.')


# --------------------------------------------------------------------------------------------
# geometry helpers


def yaw_pitch(yaw, pitch):
    """Camera (x right, y down, z forward) -> ego (x fwd, y left, z up), yawed and pitched."""
    base = torch.tensor([[0., 0., 1.], [-1., 0., 0.], [0., -1., 0.]], dtype=torch.float64)
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    rz = torch.tensor([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]], dtype=torch.float64)
    ry = torch.tensor([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]], dtype=torch.float64)
    return rz @ ry @ base


def camera(yaw, pitch, pos, f, c, scale, crop, rot_deg=0.0):
    s2e = torch.eye(4, dtype=torch.float64)
    s2e[:3, :3] = yaw_pitch(yaw, pitch)
    s2e[:3, 3] = torch.tensor(pos, dtype=torch.float64)
    k = torch.tensor([[f, 0, c[0]], [0, f, c[1]], [0, 0, 1]], dtype=torch.float64)
    th = math.radians(rot_deg)
    a = torch.tensor([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]], dtype=torch.float64)
    post_rot = torch.eye(3, dtype=torch.float64)
    post_rot[:2, :2] = a @ (torch.eye(2, dtype=torch.float64) * scale)
    post_tran = torch.zeros(3, dtype=torch.float64)
    post_tran[:2] = a @ (-torch.tensor(crop, dtype=torch.float64))
    return k, post_rot, post_tran, s2e


def nuscenes_like_rig(frames, n_cams, scale, crop):
    """The full-size checks' rig in float64: the first `n_cams` cameras of a nuScenes-like
    6-camera ring, an ego turning slightly and moving back over `frames` frames, and the
    `sensor2keyego` / `curr2adj` transforms built from them (tools/parity/fullsize_check.py,
    tools/bench_pytorch.py)."""
    yaws = [0.0, -0.96, 0.96, math.pi, -1.94, 1.94]
    cams = [camera(y + 0.01 * i, 0.02 * (i % 3 - 1), (1.5 * math.cos(y), 0.5 * math.sin(y), 1.6),
                   1260.0 + 7.0 * i, (800.0 + 3.0 * i, 450.0 - 2.0 * i), scale, crop)
            for i, y in enumerate(yaws[:n_cams])]
    s2k = torch.zeros(frames, n_cams, 4, 4, dtype=torch.float64)
    for f in range(frames):
        ego = torch.eye(4, dtype=torch.float64)
        yaw = 0.03 * f
        ego[:2, :2] = torch.tensor([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]],
                                   dtype=torch.float64)
        ego[0, 3], ego[1, 3] = -2.1 * f, 0.15 * f
        for i, cam in enumerate(cams):
            s2k[f, i] = ego @ cam[3]
    curr2adj = torch.zeros(frames, n_cams, 4, 4, dtype=torch.float64)
    for f in range(frames):
        for i in range(n_cams):
            curr2adj[f, i] = (torch.linalg.inv(s2k[f + 1, i]) @ s2k[f, i]
                              if f + 1 < frames else torch.eye(4, dtype=torch.float64))
    return {'intrins': torch.stack([c[0] for c in cams])[None].repeat(frames, 1, 1, 1),
            'post_rot': torch.stack([c[1] for c in cams])[None].repeat(frames, 1, 1, 1),
            'post_tran': torch.stack([c[2] for c in cams])[None].repeat(frames, 1, 1),
            'sensor2keyego': s2k, 'curr2adj': curr2adj, 'bda': torch.eye(3, dtype=torch.float64)}


def case_voxel_pool():
    seed()
    image_hw, feat_hw, dbound = (64, 128), (8, 16), (1.0, 9.0, 1.0)
    lower = torch.tensor([-6.0, -6.0, -1.5])
    interval = torch.tensor([0.75, 0.75, 0.75])
    grid_size = (16, 16, 4)
    frustum = R.make_frustum(image_hw, feat_hw, dbound)
    rigs = [
        [camera(0.05, 0.1, (0.3, 0.1, 0.6), 70.0, (66.0, 40.0), 0.95, (1.0, 4.0), 2.0),
         camera(math.pi - 0.1, 0.05, (-0.4, 0.0, 0.5), 60.0, (65.0, 35.0), 1.0, (0.0, 0.0))],
        [camera(0.6, 0.15, (0.2, 0.3, 0.7), 65.0, (64.0, 38.0), 0.9, (2.0, 1.0), -3.0),
         camera(-2.2, 0.0, (0.0, -0.2, 0.4), 75.0, (63.0, 33.0), 1.05, (3.0, 2.0))],
    ]
    bdas = [torch.eye(3, dtype=torch.float64), torch.diag(torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64))]
    B, N = 2, 2

    def stack(i, dt):
        return torch.stack([torch.stack([cam[i] for cam in rig]) for rig in rigs]).to(dt)

    def coor(dt):
        return R.get_lidar_coor(frustum.to(dt), stack(3, dt), stack(0, dt), stack(1, dt), stack(2, dt),
                                torch.stack(bdas).to(dt))

    c32, c64 = coor(torch.float32), coor(torch.float64)
    i32 = ((c32 - lower) / interval).long()
    i64 = ((c64 - lower.double()) / interval.double()).long()
    assert torch.equal(i32, i64), 'fp32/fp64 geometry disagree on a voxel index: change the rig'
    ratio = (c64 - lower.double()) / interval.double()
    quirk = ((ratio > -1) & (ratio < 0)).any(-1) & (i64 >= 0).all(-1) & \
        (i64 < torch.tensor(grid_size)).all(-1)
    n_quirk = int(quirk.sum())
    assert n_quirk > 0, 'no point exercises the trunc-toward-zero rule'
    D, H, W = frustum.shape[:3]
    C = 5
    depth = torch.softmax(rand(B, N, D, H, W), dim=2)
    ctx = rand(B, N, C, H, W)
    out, kept = R.voxel_pooling_v2(c32, depth, ctx.permute(0, 1, 3, 4, 2), lower, interval, grid_size)
    out_quirk, _ = R.voxel_pooling_v2(c32[:1], depth, ctx.permute(0, 1, 3, 4, 2), lower, interval, grid_size)
    assert out_quirk[1].abs().max() == 0
    io = {'depth': depth.reshape(B * N, D, H, W), 'context': ctx.reshape(B * N, C, H, W),
          'out': out, 'out_geometry_batch1': out_quirk,
          'intrins': stack(0, torch.float64), 'post_rot': stack(1, torch.float64),
          'post_tran': stack(2, torch.float64), 'sensor2keyego': stack(3, torch.float64),
          'bda': torch.stack(bdas)}
    save('voxel_pool', {}, io,
         f'BEVPool-v2 (plain torch scatter-add), 2 samples x 2 cams, frustum 8x8x16 on 64x128, '
         f'grid 16x16x4 @0.75 m; {kept} points kept, {n_quirk} only by the trunc rule.')
    print(f'voxel_pool: {kept} kept, {n_quirk} trunc-rule points')


def case_depth_net():
    seed()
    cin, mid, ctxc, dch = 16, 16, 8, 8
    m = R.DepthNet(cin, mid, ctxc, dch, aspp_mid=8, dilations=(1, 1, 2, 3))
    image_hw, dbound = (32, 64), (1.0, 9.0, 1.0)
    cv_frustum = R.make_frustum(image_hw, (8, 16), dbound)
    B, N = 1, 2
    cams = [camera(0.0, 0.05, (0.0, 0.0, 0.5), 60.0, (62.0, 30.0), 0.5, (0.0, 0.0)),
            camera(1.2, 0.0, (0.1, 0.2, 0.5), 55.0, (66.0, 34.0), 0.5, (1.0, 0.5), 3.0)]
    k2s = []
    for i in range(N):
        t = torch.eye(4, dtype=torch.float64)
        # camera 1 turns by ~83 deg between the frames: part of its frustum ends up behind the older
        # camera (p_z < 1e-3 -> grid (-2, -2)), exercising the invalid-warp path
        a = 0.03 if i == 0 else 1.45
        t[:3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]],
                                 dtype=torch.float64)
        t[:3, 3] = torch.tensor([0.15, -0.02, -0.4 + 0.1 * i], dtype=torch.float64)
        k2s.append(t)

    def st(i):
        return torch.stack([c[i] for c in cams]).unsqueeze(0).float()

    metas_base = {'post_trans': st(2), 'post_rots': st(1), 'intrins': st(0),
                  'k2s_sensor': torch.stack(k2s).unsqueeze(0).float(), 'frustum': cv_frustum}

    def inputs(offset=0.0):
        x = rand(B * N, cin, 2, 4, offset=offset)
        mlp = rand(B * N, 27, scale=0.5, offset=offset)
        prev = rand(B * N, 8, 8, 16).abs()
        curr = rand(B * N, 8, 8, 16).abs()
        return x, mlp, {**metas_base, 'cv_feat_list': [prev, curr]}

    # BN1d over the 27 camera values needs > 1 value per channel in train mode (B*N = 2 is fine)
    prepare_bn(m, [inputs(0.3) for _ in range(3)])
    x, mlp, metas = inputs()
    with torch.no_grad():
        out, cv = m(x, mlp, metas)
        out0, _ = m(x, mlp, {**metas, 'cv_feat_list': [None, None]})
    invalid_frac = float((cv == cv.max(dim=1, keepdim=True)[0]).float().mean())
    grid = R.DepthNet.gen_grid(metas, B, N, *cv_frustum.shape[:3], *image_hw)
    behind = float((grid[1] == -2).all(-1).float().mean())
    assert 0.05 < behind < 0.95, behind
    print(f'depth_net: camera 1 share of warps behind the older camera {behind:.2f}')
    io = {'x': x, 'mlp_input': mlp, 'prev': metas['cv_feat_list'][0], 'curr': metas['cv_feat_list'][1],
          'cost_volume': cv, 'depth': out[:, :dch].softmax(1), 'context': out[:, dch:],
          'depth_zero_cv': out0[:, :dch].softmax(1), 'context_zero_cv': out0[:, dch:],
          'intrins': st(0)[0].double(), 'post_rot': st(1)[0].double(), 'post_tran': st(2)[0].double(),
          'curr2adj': torch.stack(k2s)}
    save('depth_net', m.state_dict(), io,
         'BEVStereo DepthNet in 16 mid 16 ctx 8 depth 8, ASPP mid 8 dilations (1,1,2,3); stereo cost '
         'volume 2 groups of 4 ch on an 8x16 map (image 32x64); plus the zero-cost-volume path.')
    print(f'depth_net: cost volume share of max entries {invalid_frac:.2f}')


GAIN_CTX, GAIN_3D, GAIN_HEAD = 4.0, 2.5, 3.0


def tiny_detector():
    """The composed detector at tiny widths (backbone 0.1/0.3, neck [2,2,4,8], 4 cyclic decoder
    layers, 3D encoder [8,8,16]; 32x64 images, 8x8x4 grid at 2 m) with randomised BN / LayerNorm
    and amplified 3D weights, and its two-camera rig over 4 frames. Returns (model, rig) with
    rig = {'intrins', 'post_rot', 'post_tran', 'sensor2keyego', 'curr2adj', 'bda'} (float64),
    'g32' (the same in the order of `ForecastOccRef.forward`, float32)."""
    n_cams, image_hw, dbound = 2, (32, 64), (1.0, 9.0, 1.0)
    backbone = R.EfficientNet(0.1, 0.3)
    bb_out = [8, 8, 16, 128]
    neck_out = [2, 2, 4, 8]
    c = sum(neck_out)
    neck = R.SECONDFPN(bb_out, neck_out, [0.25, 0.5, 1, 2])
    fc = R.ForecastingModule(embed_dims=c, num_heads=2, mlp_ratio=2, num_cams=n_cams,
                             scale_dims=neck_out, schedule=[0, 1, 2, 3])
    dn = R.DepthNet(c, 16, 8, 8, aspp_mid=8, dilations=(1, 1, 2, 3))
    pre = R.CustomResNet3D(8, [1], [8], [1])
    enc = R.CustomResNet3D(16, [1, 1, 1], [8, 8, 16], [1, 2, 2])
    fpn = R.LSSFPN3D(32, 8)
    lower, interval, grid = torch.tensor([-8.0, -8.0, -1.0]), torch.tensor([2.0, 2.0, 2.0]), (8, 8, 4)
    m = R.ForecastOccRef(backbone, neck, fc, dn, pre, enc, fpn, 8, 8, 16, 18, image_hw, dbound,
                         lower, interval, grid)
    # geometry: two cameras (front, back), the ego moving +0.5 m along x per frame
    cams = [camera(0.013, 0.083, (0.317, 0.021, 0.613), 40.3, (66.2, 34.1), 0.5, (1.0, 1.0)),
            camera(math.pi + 0.107, 0.051, (-0.413, 0.109, 0.527), 36.1, (62.3, 30.2), 0.5, (0.0, 2.0), 2.0)]
    F_ = 4
    s2k = torch.zeros(F_, n_cams, 4, 4, dtype=torch.float64)
    for f in range(F_):
        for i, cam in enumerate(cams):
            ego = torch.eye(4, dtype=torch.float64)
            ego[0, 3] = -0.513 * f
            yaw = 0.02 * f
            ego[:2, :2] = torch.tensor([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]],
                                       dtype=torch.float64)
            s2k[f, i] = ego @ cam[3]
    curr2adj = torch.zeros(F_, n_cams, 4, 4, dtype=torch.float64)
    for f in range(F_):
        for i in range(n_cams):
            curr2adj[f, i] = torch.linalg.inv(s2k[f + 1, i]) @ s2k[f, i] if f + 1 < F_ else torch.eye(4)
    intr = torch.stack([cam[0] for cam in cams])[None].repeat(F_, 1, 1, 1)
    prot = torch.stack([cam[1] for cam in cams])[None].repeat(F_, 1, 1, 1)
    ptran = torch.stack([cam[2] for cam in cams])[None].repeat(F_, 1, 1)
    bda = torch.eye(3, dtype=torch.float64)
    g32 = [t.float() for t in (intr, prot, ptran, s2k, curr2adj, bda)]

    # fp32 vs fp64 lift must agree on every voxel index (the Rust side lifts in f64)
    frustum = R.make_frustum(image_hw, (2, 4), dbound)
    for f in (0, 1):
        a = R.get_lidar_coor(frustum, g32[3][f:f + 1], g32[0][f:f + 1], g32[1][f:f + 1], g32[2][f:f + 1], g32[5][None])
        b = R.get_lidar_coor(frustum.double(), s2k[f:f + 1], intr[f:f + 1], prot[f:f + 1], ptran[f:f + 1], bda[None])
        ia = ((a - lower) / interval).long()
        ib = ((b - lower.double()) / interval.double()).long()
        assert torch.equal(ia, ib), f'frame {f}: fp32/fp64 voxel index mismatch'

    # BN: random affine parameters and running statistics (a whole-model train-mode pass is not
    # needed: the per-module cases cover the stats update path)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
                mod.running_mean.normal_(0.0, 0.1)
                mod.running_var.uniform_(0.5, 2.0)
            if isinstance(mod, nn.LayerNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
        for p in fc.scale_factor:
            p.uniform_(0.5, 1.5)
        # default inits shrink the signal through the 3D part (logits nearly constant over the
        # grid, horizons nearly equal): amplify so that lifting / fusion errors are far above the
        # tolerance
        dn.context_conv.weight.mul_(GAIN_CTX)
        for mod in list(pre.modules()) + list(enc.modules()) + list(fpn.modules()):
            if isinstance(mod, nn.Conv3d):
                mod.weight.mul_(GAIN_3D)
        m.final_conv.conv.weight.mul_(GAIN_3D)
        for lin in (m.predicter[0], m.predicter[2]):
            lin.weight.mul_(GAIN_HEAD)
    rig = {'intrins': intr, 'post_rot': prot, 'post_tran': ptran, 'sensor2keyego': s2k,
           'curr2adj': curr2adj, 'bda': bda, 'g32': g32}
    return m, rig


def case_forecastocc_tiny():
    """The composed detector at tiny widths (`tiny_detector`), both lifting modes."""
    seed()
    m, rig = tiny_detector()
    g32 = rig['g32']
    F_, n_cams, image_hw = 4, 2, (32, 64)

    def imgs(offset=0.0):
        return rand(1, F_, n_cams, 3, *image_hw, offset=offset)

    m.eval()
    x = imgs()
    with torch.no_grad():
        logits_c, depth, per_layer = m(x, *g32, lift_all=False)
        logits_d, depth_d, _ = m(x, *g32, lift_all=True)
    spread = float(logits_c.reshape(4, -1, 18).std(1).mean())
    hdiff = float((logits_d[1] - logits_d[2]).abs().mean())
    print(f'forecastocc_tiny: logit std over voxels {spread:.3f}, mean |+1 s - +2 s| (default) {hdiff:.3f}')
    assert spread > 0.2 and hdiff > 0.01, (spread, hdiff)
    assert torch.equal(logits_c[2], logits_c[3]), 'official-compat: +2 s and +3 s must be identical'
    assert not torch.equal(logits_d[2], logits_d[3])
    assert torch.allclose(depth, depth_d)
    io = {'images': x, **{k: v for k, v in rig.items() if k != 'g32'}, 'logits_compat': logits_c, 'logits_default': logits_d,
          'depth': depth, 'forecast_last': per_layer[-1]}
    save('forecastocc_tiny', m.state_dict(), io,
         'Composed ForecastOcc at tiny widths (1 sample, 2 cams, 4 frames, 32x64 images, grid 8x8x4 @2 m); '
         'logits [current, +1 s, +2 s, +3 s] in official-compat and default lifting.')



def tiny_losses(m, stage, batch, g32, fsa_weight=30.0, depth_weight=0.05):
    """The training loss of official-spec.md §4 on one batch: FSA (released variant, every
    layer x 30; stage 2 only), the occupancy CE over every voxel of every slot, the depth BCE on
    softmax probabilities x 0.05. Returns (total, {'occ', 'depth', 'fsa'})."""
    dtype = torch.get_default_dtype()  # float32; a float64 cross-check sets float64
    imgs = (batch['images'].to(dtype) - 127.5) / 60.0
    if stage == 'forecast':
        fut = (batch['future'].to(dtype) - 127.5) / 60.0
        logits, depth, per_layer, targets = m.forward_train(imgs, fut, *g32, lift_all=True)
        fsa = sum(fsa_weight * fsa_official_layer(P, targets) for P in per_layer)
        labels, maps = batch['labels'], batch['depth']
    else:
        logits, depth = m.forward_current_train(imgs, *g32)
        fsa = torch.zeros(())
        labels, maps = batch['labels'][:1], batch['depth'][:1]
    occ = F.cross_entropy(logits.reshape(-1, logits.shape[-1]), labels.reshape(-1).long())
    dn = m.img_view_transformer.depth_net
    one_hot, fg = depth_targets_ref(maps.reshape(-1, *maps.shape[-2:]), 16, dn.depth_channels,
                                    m.dbound[0], m.dbound[2])
    dep = depth_weight * depth_bce_ref(depth, one_hot, fg)
    return occ + dep + fsa, {'occ': occ, 'depth': dep, 'fsa': fsa}


TRAIN_STEPS, TRAIN_LR, TRAIN_MULT, TRAIN_WARMUP, TRAIN_RATIO, TRAIN_EMA_INIT = 20, 2e-4, 10.0, 5, 0.001, 10560


def train_tiny(m, stage, batches, g32):
    """TRAIN_STEPS steps of the official recipe (official-spec.md §10) on the cycled batches:
    AdamW (0.9/0.999, eps 1e-8, decay 0.01) with `forecast_head` at TRAIN_MULT x, mmcv warmup,
    global-norm clip 5, MEGVIIEMAHook's EMA over every float state entry. Stage 2 freezes the
    image encoder (no grad, eval-mode BN). Returns the records of the fixture."""
    frozen = stage == 'forecast'
    for p in m.parameters():
        p.grad = None
    for p in list(m.img_backbone.parameters()) + list(m.img_neck.parameters()):
        p.requires_grad_(not frozen)
    named = [(k, p) for k, p in m.named_parameters() if p.requires_grad]
    fh = [p for k, p in named if 'forecast_head' in k]
    rest = [p for k, p in named if 'forecast_head' not in k]
    opt = torch.optim.AdamW([{'params': fh, 'lr_mult': TRAIN_MULT}, {'params': rest, 'lr_mult': 1.0}],
                            lr=TRAIN_LR, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    ema = {k: v.detach().clone() for k, v in m.state_dict().items() if v.is_floating_point()}
    updates = TRAIN_EMA_INIT
    rec, losses, norms = {}, [], []
    for it in range(TRAIN_STEPS):
        lr = TRAIN_LR * (1 - (1 - it / TRAIN_WARMUP) * (1 - TRAIN_RATIO)) if it < TRAIN_WARMUP else TRAIN_LR
        for g in opt.param_groups:
            g['lr'] = lr * g['lr_mult']
        m.train()
        if frozen:
            m.img_backbone.eval()
            m.img_neck.eval()
        opt.zero_grad()
        total, parts = tiny_losses(m, stage, batches[it % len(batches)], g32)
        total.backward()
        if it == 0:
            rec.update({f'{stage}.{k}': torch.tensor(float(torch.as_tensor(v).detach()), dtype=torch.float64)
                        for k, v in parts.items()})
            rec[f'{stage}.loss'] = torch.tensor(float(total.detach()), dtype=torch.float64)
            rec.update({f'{stage}.grad.{k}': p.grad.clone() for k, p in m.named_parameters()
                        if p.grad is not None})
        params = [p for p in m.parameters() if p.grad is not None]
        norms.append(float(torch.nn.utils.clip_grad_norm_(params, 5.0)))
        opt.step()
        losses.append(float(total.detach()))
        updates += 1
        d = 0.999 * (1 - math.exp(-updates / 2000))
        with torch.no_grad():
            for k, v in m.state_dict().items():
                if k in ema:
                    ema[k] = ema[k] * d + v.detach() * (1 - d)
        if it == 0 and frozen:
            rec.update({f'{stage}.step1.{k}': v.detach().clone() for k, v in m.state_dict().items()
                        if v.is_floating_point() and not k.startswith(('img_backbone', 'img_neck'))})
        if it == 2 and frozen:
            rec.update({f'{stage}.ema3.{k}': v.clone() for k, v in ema.items()
                        if not k.startswith(('img_backbone', 'img_neck'))})
    rec[f'{stage}.losses'] = torch.tensor(losses, dtype=torch.float64)
    rec[f'{stage}.grad_norms'] = torch.tensor(norms, dtype=torch.float64)
    return rec


def train_tiny_f64(m, stage, batches, rig):
    """`train_tiny` on a float64 copy of `m` (the rig and the depth maps in float64): the
    reference's records up to float64 rounding, for its own float32 error."""
    m64 = copy.deepcopy(m).double()
    m64.lower, m64.interval = m.lower.double(), m.interval.double()
    b64 = [{**b, 'depth': b['depth'].double()} for b in batches]
    dtype = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        return train_tiny(m64, stage, b64, [t.double() for t in rig['g32']])
    finally:
        torch.set_default_dtype(dtype)


def case_training_tiny():
    """Training-step parity of the `forecastocc_tiny` detector (its committed weights.npz; the
    ASPP dropout off, the only random op) for stage 1 (current occupancy, image encoder trained)
    and stage 2 (ForecastOcc, encoder frozen), on 4 seeded batches (uint8 images normalised as
    (u - 127.5) / 60, random labels, sparse LiDAR-like depth maps): every loss term and the
    gradient of every parameter at step 1, and the losses and gradient norms of TRAIN_STEPS steps
    of the recipe (`train_tiny`); for stage 2 also every non-encoder state entry after step 1 and
    the EMA after step 3. Written for crates/occ-train/tests/training_parity.rs."""
    seed()
    m, rig = tiny_detector()
    w = np.load(os.path.join(FIXTURES, 'forecastocc_tiny', 'weights.npz'))
    m.load_state_dict({k: torch.from_numpy(np.array(w[k])) for k in w.files})
    m.img_view_transformer.depth_net.depth_conv[3].dropout.p = 0.0
    init = copy.deepcopy(m.state_dict())
    g = torch.Generator().manual_seed(7)
    batches = []
    for i in range(4):
        # LiDAR-like: 3 % of the pixels hit, 0.5..10 m (patch minima in and out of the bins)
        depth = torch.rand(4, 2, 32, 64, generator=g) * 9.5 + 0.5
        depth[torch.rand(4, 2, 32, 64, generator=g) < 0.97] = 0.0
        batches.append({
            'images': torch.randint(0, 256, (1, 4, 2, 3, 32, 64), generator=g, dtype=torch.uint8),
            'future': torch.randint(0, 256, (1, 3, 2, 3, 32, 64), generator=g, dtype=torch.uint8),
            'labels': torch.randint(0, 18, (4, 8, 8, 4), generator=g, dtype=torch.uint8),
            'depth': depth})
    io = {k: v for k, v in rig.items() if k != 'g32'}
    for i, b in enumerate(batches):
        io.update({f'batch{i}.{k}': v for k, v in b.items()})
    for stage in ('current', 'forecast'):
        m.load_state_dict(init)
        io.update(train_tiny(m, stage, batches, rig['g32']))
        # the float32 rounding of the reference itself, against a float64 run of the same
        # steps: `{stage}.err32.{key}` = max |g32 - g64| of each step-1 gradient,
        # `{stage}.losses64` and `{stage}.grad_norms64` (the Rust test allows a multiple of these where they exceed its
        # tolerances)
        m.load_state_dict(init)
        r64 = train_tiny_f64(m, stage, batches, rig)
        for key in [k[len(f'{stage}.grad.'):] for k in r64 if k.startswith(f'{stage}.grad.')]:
            g32 = io[f'{stage}.grad.{key}'].double()
            io[f'{stage}.err32.{key}'] = (g32 - r64[f'{stage}.grad.{key}']).abs().max().reshape(1)
        io[f'{stage}.losses64'] = r64[f'{stage}.losses']
        io[f'{stage}.grad_norms64'] = r64[f'{stage}.grad_norms']
        drift = ((io[f'{stage}.losses'] - r64[f'{stage}.losses']).abs() / r64[f'{stage}.losses'].abs())
        print(f'training_tiny {stage}: float32 vs float64 loss drift, worst {float(drift.max()):.1e} '
              f'(first step above 1e-4: {int((drift > 1e-4).nonzero()[0]) + 1 if (drift > 1e-4).any() else None})')
        ls = io[f'{stage}.losses']
        print(f'training_tiny {stage}: loss {ls[0]:.4f} -> {ls[-1]:.4f}, grad norms '
              f'{float(io[stage + ".grad_norms"].min()):.2f}..{float(io[stage + ".grad_norms"].max()):.2f}')
    io['recipe'] = torch.tensor([TRAIN_STEPS, TRAIN_LR, TRAIN_MULT, TRAIN_WARMUP, TRAIN_RATIO, TRAIN_EMA_INIT],
                                dtype=torch.float64)
    save('training_tiny', {}, io,
         'Training steps of the forecastocc_tiny detector (its weights.npz; the architecture is the '
         'committed `model.toml` here: every horizon lifted, ASPP dropout off): stage 1 and stage 2, '
         'every loss term and parameter gradient at step 1, '
         f'{TRAIN_STEPS}-step loss and gradient-norm trajectories (lr {TRAIN_LR:g}, forecaster '
         f'x{TRAIN_MULT:g}, warmup {TRAIN_WARMUP}, clip 5, EMA from {TRAIN_EMA_INIT} updates), stage 2 '
         'state after step 1 and EMA after step 3, and the same steps in float64 (`err32.*`, '
         '`losses64`, `grad_norms64`: the reference\'s own float32 error).')


def case_official_keys():
    """Key names and shapes of the full-size official detector's state dict (no values): the
    reference modules at the official widths must give spec §12's 1317 keys / 60,289,723
    learnable parameters; the Rust side checks that every key lands on `official_nuscenes()`."""
    m = R.ForecastOccRef(R.EfficientNet(1.2, 1.4), R.SECONDFPN([32, 48, 136, 1536], [16, 24, 64, 152],
                                                               [0.25, 0.5, 1, 2]),
                         R.ForecastingModule(), R.DepthNet(256, 256, 64, 88),
                         R.CustomResNet3D(64, [1], [64], [1]),
                         R.CustomResNet3D(128, [1, 2, 4], [64, 128, 256], [1, 2, 2]),
                         R.LSSFPN3D(448, 64), 64, 32, 64, 18, (256, 704), (1.0, 45.0, 0.5),
                         None, None, None)
    sd = m.state_dict()
    learnable = sum(p.numel() for p in m.parameters())
    assert len(sd) == 1317, len(sd)
    assert learnable == 60_289_723, learnable
    d = os.path.join(FIXTURES, 'official_keys')
    os.makedirs(d, exist_ok=True)
    with open(os.path.join(d, 'keys.txt'), 'w') as f:
        for k, v in sd.items():
            f.write(f"{k} {','.join(str(x) for x in v.shape)}\n")
    with open(os.path.join(d, 'README.md'), 'w') as f:
        f.write(f'`official_keys`: torch {torch.__version__}, '
                '`.venv/bin/python tools/parity/export_fixtures.py official_keys`. '
                'One line per state-dict entry of the full-size reference detector: '
                '`key dim,dim,...` (0-d: empty). 1317 keys, 60,289,723 learnable parameters.\n')
    print(f'official_keys: {len(sd)} keys, {learnable} learnable')


def case_import():
    """`.pth` containers for crates/occ-model/tests/import_pth.rs, built from the committed
    `second_fpn` and `head` npz weights (so the import must reproduce those exactly): an mmcv
    checkpoint (`meta` with numpy / tuple / nested dict values, a small `optimizer`), an EMA hook
    file, a bare state dict with a DataParallel `module.` prefix, and two broken containers (one
    key removed, one extra key)."""
    from collections import OrderedDict

    def npz(case):
        z = np.load(os.path.join(FIXTURES, case, 'weights.npz'))
        return OrderedDict((k, torch.from_numpy(z[k].copy())) for k in z.files)

    neck, head = npz('second_fpn'), npz('head')
    full = OrderedDict([(f'img_neck.{k}', v) for k, v in neck.items()] + list(head.items()))
    meta = {'epoch': 24, 'iter': 84480, 'mmcv_version': '1.5.0', 'CLASSES': ('others', 'barrier'),
            'hook_msgs': {'last_ckpt': 'work_dirs/epoch_24.pth'}, 'lr': np.float64(2e-4),
            'grid': np.arange(3, dtype=np.float32)}
    optimizer = {'state': {0: {'step': torch.tensor(3.0), 'exp_avg': torch.zeros(4),
                               'exp_avg_sq': torch.zeros(4)}},
                 'param_groups': [{'lr': 2e-4, 'weight_decay': 1e-2, 'params': [0]}]}
    d = os.path.join(FIXTURES, 'import')
    os.makedirs(d, exist_ok=True)
    files = {
        'mmcv_neck_head.pth': {'meta': meta, 'state_dict': full, 'optimizer': optimizer},
        'ema_head.pth': {'epoch': 24, 'state_dict': head, 'updates': 10584},
        'bare_module_head.pth': OrderedDict((f'module.{k}', v) for k, v in head.items()),
        'missing_key_head.pth': {'meta': meta, 'state_dict': OrderedDict(
            (k, v) for k, v in head.items() if k != 'predicter.2.bias')},
        'extra_key_head.pth': {'meta': meta, 'state_dict': OrderedDict(
            list(head.items()) + [('predicter.4.weight', torch.ones(18, 18))])},
    }
    for name, obj in files.items():
        torch.save(obj, os.path.join(d, name))
    # timm tf_efficientnet_b3 key names next to the mmcls key each maps to (the positional
    # pairing that `check_reference_against_timm` verifies numerically), for the Rust remap table
    try:
        import timm
        t = timm.create_model('tf_efficientnet_b3', pretrained=False)
        ours = R.EfficientNet(1.2, 1.4, out_indices=(6,)).state_dict()
        src = list(t.state_dict().items())
        kept = [(k, v) for k, v in src if not k.startswith('classifier')]
        assert len(kept) == len(ours)
        with open(os.path.join(d, 'timm_tf_efficientnet_b3_keys.txt'), 'w') as f:
            for (k, v), (km, vm) in zip(kept, ours.items()):
                assert v.shape == vm.shape, (k, km)
                f.write(f"{k} {km} {','.join(str(x) for x in v.shape)}\n")
            for k, v in src:
                if k.startswith('classifier'):
                    f.write(f"{k} - {','.join(str(x) for x in v.shape)}\n")
        files['timm_tf_efficientnet_b3_keys.txt'] = None
    except ImportError:
        print('timm not installed: timm key list not written')
    sizes = {n: os.path.getsize(os.path.join(d, n)) for n in files}
    with open(os.path.join(d, 'README.md'), 'w') as f:
        f.write(f'`import`: torch {torch.__version__}, '
                '`.venv/bin/python tools/parity/export_fixtures.py import` (after the `second_fpn` '
                'and `head` cases). PyTorch containers of those cases\' npz weights: '
                '`mmcv_neck_head.pth` (`meta`/`state_dict`/`optimizer`, keys `img_neck.*`, '
                '`final_conv.*`, `predicter.*`), `ema_head.pth` (`epoch`/`state_dict`/`updates`), '
                '`bare_module_head.pth` (bare state dict, `module.` prefix), '
                '`missing_key_head.pth` (no `predicter.2.bias`), `extra_key_head.pth` '
                '(extra `predicter.4.weight`); `timm_tf_efficientnet_b3_keys.txt`: one line per '
                'timm `tf_efficientnet_b3` state-dict key, `timm_key mmcls_key shape` (mmcls key '
                '`-` for the dropped classifier).\n')
    print('import: ' + ', '.join(f'{n} {s / 1024:.1f} KiB' for n, s in sizes.items()))


def case_tiny_pth():
    """The `forecastocc_tiny` case's weights (its committed weights.npz, so that the numbers
    are exactly the parity fixture's) as an official mmcv checkpoint file: the whole-model
    `.pth` that `predict --weights` and `train --init-from` read (occ-train tests/weights.rs)."""
    d = os.path.join(FIXTURES, 'forecastocc_tiny')
    w = np.load(os.path.join(d, 'weights.npz'))
    state = {k: torch.from_numpy(np.array(w[k])) for k in w.files}
    path = os.path.join(d, 'official.pth')
    torch.save({'meta': {'note': 'forecastocc_tiny parity weights'}, 'state_dict': state,
                'optimizer': {}}, path)
    with open(os.path.join(d, 'README.md'), 'a') as f:
        f.write(f'`official.pth`: the same weights in an mmcv container (`meta`/`state_dict`/'
                f'`optimizer`, torch {torch.__version__}), '
                f'`.venv/bin/python tools/parity/export_fixtures.py tiny_pth`; its architecture '
                f'is `model.toml`.\n')
    print(f'tiny_pth: {len(state)} tensors, {os.path.getsize(path) / 1024:.0f} KiB')


def case_geometry_f32():
    """The official float32 geometry at full size, as PyTorch rounds it: the frusta
    (`linspace` / `arange`), `get_lidar_coor`, the voxel index `((p - lower) / 0.4).long()`
    and the stereo `gen_grid`, for three cameras of the nuScenes-like rig (two at the test
    resize 0.44 + crop, one with a training augmentation: scale 0.47, crop (21, 167), rotation
    3.7 deg), `sensor2keyego` / `curr2adj` built in float64 and cast to float32 as the official
    `prepare_inputs` does. Read by crates/occ-model/tests/geometry_f32.rs, which must reproduce
    every stored value bit for bit."""
    seed()
    image_hw, dbound = (256, 704), (1.0, 45.0, 0.5)
    rig = nuscenes_like_rig(2, 3, 0.44, (0.0, 140.0))
    aug = camera(0.97, 0.01, (1.2, 0.6, 1.6), 1267.0, (803.0, 447.0), 0.47, (21.0, 167.0), 3.7)
    intrins = rig['intrins'][0].clone()
    post_rot = rig['post_rot'][0].clone()
    post_tran = rig['post_tran'][0].clone()
    post_rot[2], post_tran[2], intrins[2] = aug[1], aug[2], aug[0]
    # the pipeline's calibration is float32 (torch.Tensor of the info values)
    intrins, post_rot, post_tran = (t.float().double() for t in (intrins, post_rot, post_tran))
    s2k64 = rig['sensor2keyego'][0]
    # a larger motion for the stereo warp than the rig's, so that points fall behind the
    # older camera (p_z < 1e-3) and outside its image
    move = torch.eye(4, dtype=torch.float64)
    move[:3, 3] = torch.tensor([0.4, -0.3, -3.0], dtype=torch.float64)
    c2a64 = torch.stack([move @ rig['curr2adj'][0, i] for i in range(3)])
    f32 = torch.float32
    intr32, pr32, pt32 = intrins.to(f32)[None], post_rot.to(f32)[None], post_tran.to(f32)[None]
    s2k32, c2a32 = s2k64.to(f32)[None], c2a64.to(f32)[None]
    bda32 = torch.eye(3, dtype=f32)[None]
    frustum = R.make_frustum(image_hw, (16, 44), dbound)
    cv_frustum = R.make_frustum(image_hw, (64, 176), dbound)
    coor = R.get_lidar_coor(frustum, s2k32, intr32, pr32, pt32, bda32)[0]  # (N, D, H, W, 3)
    lower = torch.Tensor([-40.0, -40.0, -1.0])
    interval = torch.Tensor([0.4, 0.4, 0.4])
    idx = ((coor - lower) / interval).long()
    inside = ((idx >= 0) & (idx < torch.tensor([200, 200, 16]))).all(-1)
    linear = torch.where(inside, (idx[..., 2] * 200 + idx[..., 1]) * 200 + idx[..., 0],
                         torch.full_like(idx[..., 0], -1))
    N, D, H, W = 3, cv_frustum.shape[0], 64, 176
    metas = {'frustum': cv_frustum, 'post_trans': pt32, 'post_rots': pr32, 'intrins': intr32,
             'k2s_sensor': c2a32}
    grid = R.DepthNet.gen_grid(metas, 1, N, D, H, W, 256, 704).reshape(-1, 2)
    neg = (grid == -2).all(-1)
    outside = (grid.abs() > 1.0 + 2.0 / 175).any(-1) & ~neg
    n_neg, n_out = int(neg.sum()), int(outside.sum())
    assert n_neg > 0 and n_out > 0, (n_neg, n_out)
    g = torch.Generator().manual_seed(0)
    pick = torch.randperm(grid.shape[0], generator=g)[:40000]
    pick = torch.cat([pick, torch.nonzero(neg)[:, 0][:2000]]).unique()
    lift_flat = coor.reshape(-1, 3)
    lift_pick = torch.randperm(lift_flat.shape[0], generator=g)[:20000].sort().values
    # how many of the 3 cameras' frustum points change voxel when the same inputs are lifted
    # in float64 (what GeometryPrecision::F64 computes)
    c64 = R.get_lidar_coor(frustum.double(), s2k64[None], intrins[None], post_rot[None],
                           post_tran[None], torch.eye(3, dtype=torch.float64)[None])[0]
    i64 = ((c64 - lower.double()) / interval.double()).long()
    moved = int((i64 != idx).any(-1).sum())
    io = {'intrins': intrins, 'post_rot': post_rot, 'post_tran': post_tran,
          'sensor2keyego': s2k64, 'curr2adj': c2a64,
          'us16': frustum[0, 0, :, 0], 'vs16': frustum[0, :, 0, 1],
          'us4': cv_frustum[0, 0, :, 0], 'vs4': cv_frustum[0, :, 0, 1], 'depths': frustum[:, 0, 0, 2],
          'lift_index': lift_pick.to(torch.int64), 'lift': lift_flat[lift_pick],
          'voxel': linear.reshape(-1).to(torch.int32),
          'grid_index': pick.to(torch.int64), 'grid': grid[pick]}
    save('geometry_f32', {}, io,
         f'Official float32 geometry at 256x704: 3 cameras, frustum 88x16x44 (lift, voxel '
         f'index of every point: {int(inside.sum())} inside) and 88x64x176 (stereo grid: '
         f'{grid.shape[0]} points, {len(pick)} stored, {n_neg} behind the older camera, {n_out} '
         f'outside its image). Lifted in float64 instead, {moved} points change voxel.')
    print(f'geometry_f32: {n_neg} neg, {n_out} outside, {moved} voxels moved fp32 vs fp64')


def case_prepare_inputs():
    """`sensor2keyego` and `curr2adjsensor` of the official `prepare_inputs` (official-spec.md
    §1.5) on a rig with pitch and roll: 4 frames x 6 cameras, each with its own ego pose (pitch
    and roll up to 1.5 deg, yaw anywhere, global translations of a few hundred metres as in
    real logs) and camera mounting (a nuScenes-like ring, each camera up to 1 deg off in every
    axis). The poses are stored as nuScenes records ([w, x, y, z] quaternions and translations,
    float64), then as `get_sensor_transforms` builds them (pyquaternion's `rotation_matrix` in a
    float32 `torch.Tensor`), and the transforms as `prepare_inputs` computes them: float64,
    `torch.inverse`, `global2keyego @ ego2globals @ sensor2egos` and
    `inverse(ego2globals_adj @ sensor2egos_adj) @ ego2globals_curr @ sensor2egos_curr`, cast to
    float32. Read by crates/occ-train/tests/geometry.rs, which must reproduce the float32
    transforms bit for bit; `rigid_differs` counts the entries a transpose inverse gets wrong."""
    from pyquaternion import Quaternion
    seed()
    rng = np.random.default_rng(0)
    frames, n_cams = 4, 6
    deg = math.pi / 180.0

    def quat(yaw, pitch, roll):
        q = (Quaternion(axis=[0, 0, 1], angle=yaw) * Quaternion(axis=[0, 1, 0], angle=pitch)
             * Quaternion(axis=[1, 0, 0], angle=roll))
        return np.array([q.w, q.x, q.y, q.z])

    base = Quaternion(matrix=np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    yaws = [0.96, 0.0, -0.96, 1.94, math.pi, -1.94]
    cam_q, cam_t = [], []
    for y in yaws:
        off = quat(*(rng.uniform(-1.0, 1.0, 3) * deg))
        q = Quaternion(quat(y, 0.0, 0.0)) * base * Quaternion(off)
        cam_q.append(np.array([q.w, q.x, q.y, q.z]))
        cam_t.append(np.array([1.5 * math.cos(y), 0.5 * math.sin(y), 1.55]) + rng.uniform(-0.01, 0.01, 3))
    ego_q = np.zeros((frames, n_cams, 4))
    ego_t = np.zeros((frames, n_cams, 3))
    start = rng.uniform(300.0, 1800.0, 2)
    for f in range(frames):
        for c in range(n_cams):
            t = -0.5 * f + 0.008 * c  # older frames first back; cameras trigger in turn
            yaw = 2.3 + 0.05 * t + rng.uniform(-0.002, 0.002)
            pitch, roll = rng.uniform(-1.5, 1.5, 2) * deg
            ego_q[f, c] = quat(yaw, pitch, roll)
            ego_t[f, c] = [start[0] + 8.0 * t * math.cos(2.3), start[1] + 8.0 * t * math.sin(2.3), 0.0]

    def transform(q, t):
        # get_sensor_transforms: torch.Tensor of pyquaternion's matrix, float32
        m = torch.zeros(4, 4)
        m[3, 3] = 1
        m[:3, :3] = torch.Tensor(Quaternion(*q).rotation_matrix)
        m[:3, -1] = torch.Tensor(t)
        return m

    sensor2egos = torch.stack([torch.stack([transform(cam_q[c], cam_t[c]) for c in range(n_cams)])
                               for _ in range(frames)])[None]  # (B, F, N, 4, 4)
    ego2globals = torch.stack([torch.stack([transform(ego_q[f, c], ego_t[f, c])
                                            for c in range(n_cams)]) for f in range(frames)])[None]
    # prepare_inputs (BEVDet4D / BEVStereo4D), B = 1
    keyego2global = ego2globals[:, 0, 0, ...].unsqueeze(1).unsqueeze(1)
    global2keyego = torch.inverse(keyego2global.double())
    sensor2keyegos = (global2keyego @ ego2globals.double() @ sensor2egos.double()).float()
    temporal = frames - 1
    curr = ego2globals[:, :temporal].double() @ sensor2egos[:, :temporal].double()
    adj_e, adj_s = ego2globals[:, 1:temporal + 1].double(), sensor2egos[:, 1:temporal + 1].double()
    curr2adj = (torch.inverse(adj_e @ adj_s) @ ego2globals[:, :temporal].double()
                @ sensor2egos[:, :temporal].double()).float()
    del curr

    # what a rigid (transpose) inverse would have given, to show the fixture can tell them apart
    def rigid_inv(m):
        r = m[..., :3, :3].transpose(-1, -2)
        out = torch.zeros_like(m)
        out[..., :3, :3] = r
        out[..., :3, 3] = -(r @ m[..., :3, 3:])[..., 0]
        out[..., 3, 3] = 1
        return out

    s2k_rigid = (rigid_inv(keyego2global.double()) @ ego2globals.double()
                 @ sensor2egos.double()).float()
    c2a_rigid = (rigid_inv(adj_e @ adj_s) @ ego2globals[:, :temporal].double()
                 @ sensor2egos[:, :temporal].double()).float()
    differs = int((s2k_rigid != sensor2keyegos).sum() + (c2a_rigid != curr2adj).sum())
    io = {'cam_rotation': torch.from_numpy(np.stack(cam_q)),
          'cam_translation': torch.from_numpy(np.stack(cam_t)),
          'ego_rotation': torch.from_numpy(ego_q), 'ego_translation': torch.from_numpy(ego_t),
          'sensor2egos': sensor2egos[0], 'ego2globals': ego2globals[0],
          'sensor2keyego': sensor2keyegos[0], 'curr2adj': curr2adj[0],
          'rigid_differs': torch.tensor([differs], dtype=torch.int64)}
    save('prepare_inputs', {}, io,
         f'prepare_inputs transforms on a rig with pitch and roll: {frames} frames x {n_cams} '
         f'cameras; a rigid (transpose) inverse gets {differs} of the '
         f'{sensor2keyegos.numel() + curr2adj.numel()} float32 entries wrong.')
    print(f'prepare_inputs: rigid inverse differs in {differs} entries')


CASES = {
    'efficientnet': case_efficientnet,
    'efficientnet_full_depth': case_efficientnet_full_depth,
    'second_fpn': case_second_fpn,
    'decoder_layer': case_decoder_layer,
    'pdcast': case_pdcast,
    'losses': case_losses,
    'optim': case_optim,
    'head': case_head,
    'resnet3d_fpn3d': case_resnet3d_fpn3d,
    'voxel_pool': case_voxel_pool,
    'depth_net': case_depth_net,
    'forecasting_cyclic': case_forecasting_cyclic,
    'forecasting_blocked': case_forecasting_blocked,
    'forecastocc_tiny': case_forecastocc_tiny,
    'training_tiny': case_training_tiny,
    'official_keys': case_official_keys,
    'import': case_import,
    'tiny_pth': case_tiny_pth,
    'geometry_f32': case_geometry_f32,
    'prepare_inputs': case_prepare_inputs,
}

if __name__ == '__main__':
    torch.set_num_threads(2)
    names = sys.argv[1:] or list(CASES)
    for name in names:
        if name == 'timm':
            check_reference_against_timm()
        else:
            CASES[name]()
