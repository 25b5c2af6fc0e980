"""PyTorch-side performance baseline: the official-layout reference (tools/parity/reference.py)
timed per stage, with FLOPs per stage (torch.utils.flop_counter.FlopCounterMode) and peak RSS.

    .venv/bin/python tools/bench_pytorch.py                      # official_nuscenes, full size
    .venv/bin/python tools/bench_pytorch.py --small              # reduced config, < 30 s, < 2 GiB
    .venv/bin/python tools/bench_pytorch.py --forecaster pdcast  # PDCast (reconstructed) at
                                                                 # forecast_head (the Rust twin:
                                                                 # bench --preset pdcast_nuscenes)
    .venv/bin/python tools/bench_pytorch.py --skip-current-slot --json-out torch.json \\
        --rust rust.json                                         # + side-by-side with Rust

Configurations (network widths are always the official ones: EfficientNet-B3, SECONDFPN to 256 ch,
ForecastingModule 8 layers x 3 horizons, DepthNet 256/64/88 with stereo, CustomResNet3D
64 / 128->[64,128,256], LSSFPN3D 448->64, head 64->32->64->18; 4 context frames, batch 1, fp32,
eval mode, `torch.no_grad`):
- `official_nuscenes` (default): 6 cameras, 256x704, grid 200x200x16 at 0.4 m from (-40,-40,-1).
- `--small`: 2 cameras, 128x352, grid 50x50x8 at 1.6 m from (-40,-40,-1), same 88 depth bins.
  The Rust twin is `occ_model::flops::small_bench_config()` (crates/occ-model/src/flops.rs).

Stages (the names of the Rust `forecastocc bench` JSON; boundaries as in the Rust
`ForecastOcc::forward_inner`, crates/occ-model/src/forecastocc.rs):
`image_encoder` (backbone + neck, all context frames), `forecaster`, `stereo` (cost volumes of
frames t and t-1: grid + grid_sample + group costs + softmax), `depth_net` (DepthNet incl.
`cost_volumn_net` and the depth softmax, observed frames and forecasts), `pooling` (frustum ->
voxel geometry + scatter-add pooling), `pre_process` (`pre_process_net` on 2 + horizons volumes),
`encoder_3d_backbone`, `encoder_3d_neck`, `head` (`final_conv` + `predicter`).

Variants: `official` runs the 3D encoder / neck / head on 4 batch slots as the official code does
(current time + 3 horizons; the current slot is discarded at test time); `--skip-current-slot`
also runs the Rust inference layout (3 horizon slots only, and frame t-1, which feeds only the
current slot, is neither lifted nor pre-processed, as in Rust). Each timed variant runs in its own child process so its peak RSS
(VmHWM, what the Rust side reports) is its own.

FLOPs: FlopCounterMode counts convolutions (incl. transposed / grouped / dilated), mm / addmm /
bmm / baddbmm (linear layers, attention QK^T and AV, and the small 3x3 geometry matmuls of the
lift / stereo grid) at 2 FLOP per multiply-accumulate; no elementwise ops, norms, softmax,
grid_sample, interpolation or scatter. By default FLOPs are counted in a separate, untimed
forward (`--flops-in-timed-run` counts during the timed one; `--no-flops` skips them). The
reference is not meta-device capable (voxel pooling has data-dependent shapes), so the count
needs a real forward.
"""

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, 'parity'))

STAGES = ['image_encoder', 'forecaster', 'stereo', 'depth_net', 'pooling', 'pre_process',
          'encoder_3d_backbone', 'encoder_3d_neck', 'head']

CONFIGS = {
    'official_nuscenes': dict(n_cams=6, frames=4, image_hw=(256, 704), dbound=(1.0, 45.0, 0.5),
                              grid=(200, 200, 16), lower=(-40.0, -40.0, -1.0), voxel=0.4,
                              resize=0.44, crop=(0.0, 140.0)),
    'small': dict(n_cams=2, frames=4, image_hw=(128, 352), dbound=(1.0, 45.0, 0.5),
                  grid=(50, 50, 8), lower=(-40.0, -40.0, -1.0), voxel=1.6,
                  resize=0.22, crop=(0.0, 70.0)),
}

VARIANTS = {'official': 4, 'skip_current_slot': 3}  # 3D encoder batch slots (3 horizons)


# --------------------------------------------------------------------------------------------
# model, inputs


def build_model(cfg, seed, forecaster='transformer'):
    """The official-layout reference at `cfg`'s size, random weights (seed), BN stats randomised;
    `forecaster = 'pdcast'` puts PDCast (reconstructed) at `forecast_head`."""
    import torch
    from torch import nn
    import reference as R
    torch.manual_seed(seed)
    depth_bins = len(torch.arange(*cfg['dbound']))
    if forecaster == 'pdcast':
        class PerLayer(nn.Module):
            def __init__(self):
                super().__init__()
                self.inner = R.PdcastForecaster()

            def forward(self, past, curr):
                return [self.inner(past, curr)]
        fc = PerLayer()
    else:
        fc = R.ForecastingModule(num_cams=cfg['n_cams'])
    dn = R.DepthNet(256, 256, 64, depth_bins)
    pre = R.CustomResNet3D(64, [1], [64], [1])
    enc = R.CustomResNet3D(128, [1, 2, 4], [64, 128, 256], [1, 2, 2])
    fpn = R.LSSFPN3D(448, 64)
    m = R.ForecastOccRef(R.EfficientNet(1.2, 1.4),
                         R.SECONDFPN([32, 48, 136, 1536], [16, 24, 64, 152], [0.25, 0.5, 1, 2]),
                         fc, dn, pre, enc, fpn, 64, 32, 64, 18, cfg['image_hw'], cfg['dbound'],
                         torch.tensor(cfg['lower']), torch.tensor([cfg['voxel']] * 3), cfg['grid'])
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
                mod.running_mean.normal_(0.0, 0.1)
                mod.running_var.uniform_(0.5, 2.0)
    return m.eval()


def make_inputs(cfg, seed):
    """Random images and a nuScenes-like rig (fp32), as tools/parity/fullsize_check.py builds it,
    for `cfg['n_cams']` cameras (the first ones of the 6-camera ring)."""
    import torch
    from export_fixtures import nuscenes_like_rig
    torch.manual_seed(seed + 1)
    rig = nuscenes_like_rig(cfg['frames'], cfg['n_cams'], cfg['resize'], cfg['crop'])
    geo = {k: v.float() for k, v in rig.items()}
    imgs = torch.randn(1, cfg['frames'], cfg['n_cams'], 3, *cfg['image_hw'])
    return imgs, geo


# --------------------------------------------------------------------------------------------
# per-stage clock (+ optional FLOP counter)


class StageClock:
    """Attributes wall time (and FLOPs, when a FlopCounterMode is attached) to the current stage;
    `switch(name)` closes the running stage, `inside(name)` runs a nested stage and resumes."""

    def __init__(self, counter=None, sync=None):
        self.sync = sync or (lambda: None)
        self.seconds = {s: 0.0 for s in STAGES}
        self.flop = {s: 0 for s in STAGES}
        self.counter = counter
        self.current = None
        self.t0 = time.perf_counter()
        self.f0 = 0

    def switch(self, name):
        self.sync()  # a GPU's kernels are asynchronous: stage times need the queue drained
        now = time.perf_counter()
        fl = self.counter.get_total_flops() if self.counter is not None else 0
        if self.current is not None:
            self.seconds[self.current] += now - self.t0
            self.flop[self.current] += fl - self.f0
        self.current, self.t0, self.f0 = name, now, fl

    def inside(self, name, fn):
        def wrapped(*a, **kw):
            outer = self.current
            self.switch(name)
            try:
                return fn(*a, **kw)
            finally:
                self.switch(outer)
        return wrapped


def timed_forward(m, imgs, geo, clock, slots):
    """`ForecastOccRef.forward` (lift_all=True) step by step, in the Rust `forward_inner` order,
    with the stage clock switched at the Rust stage boundaries. `slots` = 4 (official: current
    slot + horizons through the 3D encoder) or 3 (horizons only, the Rust inference path)."""
    import torch
    import reference as R
    intrins, post_rots, post_trans = geo['intrins'], geo['post_rot'], geo['post_tran']
    s2k, curr2adj, bda = geo['sensor2keyego'], geo['curr2adj'], geo['bda']
    dn = m.img_view_transformer.depth_net
    D = dn.depth_channels
    orig_cv = dn.calculate_cost_volumn
    dn.calculate_cost_volumn = clock.inside('stereo', orig_cv)  # split out of depth_net
    try:
        # 1. image encoder on every context frame
        clock.switch('image_encoder')
        _, F_, N, _, H, W = imgs.shape
        stereo, neck = m.encode(imgs.reshape(F_ * N, 3, H, W))
        stereo = stereo.view(F_, N, *stereo.shape[1:])
        neck = neck.view(F_, N, *neck.shape[1:])
        # 2. forecaster, past frames oldest first
        clock.switch('forecaster')
        past = torch.cat([neck[f] for f in range(F_ - 1, 0, -1)], 0)[None]
        per_layer = m.forecast_head(past, neck[0][None])
        nh = per_layer[-1].shape[0]
        # frame t-1 feeds only the current-time slot: the Rust inference path skips it too
        with_prev = slots == nh + 1
        # 3. pooling geometry of frames t-1 and t (the Rust pool_index)
        clock.switch('pooling')
        fh, fw = neck.shape[-2:]
        frustum = R.make_frustum(m.image_hw, (fh, fw), m.dbound)
        cv_frustum = R.make_frustum(m.image_hw, stereo.shape[-2:], m.dbound)

        def coor(f):
            return R.get_lidar_coor(frustum, s2k[f:f + 1], intrins[f:f + 1], post_rots[f:f + 1],
                                    post_trans[f:f + 1], bda[None])

        def mlp(f):
            return R.get_mlp_input(s2k[0:1], intrins[f:f + 1], post_rots[f:f + 1],
                                   post_trans[f:f + 1], bda[None])

        coor_prev, coor_cur = (coor(1) if with_prev else None), coor(0)

        def depth(out):  # DepthNet output -> (softmax depth, context), as the Rust DepthNet
            ctx = out[:, D:]
            bn, c, h, w = ctx.shape
            return out[:, :D].softmax(1).view(bn // N, N, D, h, w), \
                ctx.view(bn // N, N, c, h, w).permute(0, 1, 3, 4, 2)

        def pool(d_c, c):
            return R.voxel_pooling_v2(c, d_c[0], d_c[1], m.lower, m.interval, m.grid_size)[0]

        # 4. depth of t-1 and t with their cost volumes
        clock.switch('depth_net')
        outs = []
        for f in ((1, 0) if with_prev else (0,)):
            metas = {'post_trans': post_trans[f:f + 1], 'post_rots': post_rots[f:f + 1],
                     'intrins': intrins[f:f + 1], 'k2s_sensor': curr2adj[f:f + 1],
                     'frustum': cv_frustum, 'cv_feat_list': [stereo[f + 1], stereo[f]]}
            outs.append(depth(dn(neck[f], mlp(f), metas)[0]))
        clock.switch('pooling')
        vol_prev = pool(outs[0], coor_prev) if with_prev else None
        vol_cur = pool(outs[-1], coor_cur)
        clock.switch('pre_process')
        bev_prev = m.pre_process_net(vol_prev)[0] if with_prev else None
        bev_cur = m.pre_process_net(vol_cur)[0]
        # 5. lift the forecasts with the current geometry and a zero cost volume
        clock.switch('depth_net')
        fut = per_layer[-1]
        fut_out = depth(dn(fut.reshape(nh * N, *fut.shape[2:]), mlp(0).repeat(nh, 1, 1),
                           {'cv_feat_list': [None]})[0])
        clock.switch('pooling')
        vol = pool(fut_out, coor_cur.repeat(nh, 1, 1, 1, 1, 1))
        clock.switch('pre_process')
        fut_bev = m.pre_process_net(vol)[0]
        # 6. fusion, 3D encoder, 3D neck, head
        clock.switch('encoder_3d_backbone')
        pairs = [torch.cat([bev_prev, bev_cur], 1)] if with_prev else []
        pairs += [torch.cat([bev_cur, fut_bev[h:h + 1]], 1) for h in range(nh)]
        feats = m.img_bev_encoder_backbone(torch.cat(pairs, 0))
        clock.switch('encoder_3d_neck')
        v = m.img_bev_encoder_neck(feats)
        clock.switch('head')
        logits = m.predicter(m.final_conv(v).permute(0, 4, 3, 2, 1))
        clock.switch(None)
    finally:
        dn.calculate_cost_volumn = orig_cv
    return logits


# --------------------------------------------------------------------------------------------
# measurement (child process per timed variant)


def vm_hwm_bytes():
    """Peak RSS: VmHWM from /proc/self/status, else ru_maxrss (KiB on Linux)."""
    try:
        with open('/proc/self/status') as f:
            for line in f:
                if line.startswith('VmHWM:'):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def worker(args):
    """One process: build, then the timed forward(s) of one variant (or the FLOP pass)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode
    torch.set_num_threads(args.threads)
    sync = None
    if args.device != 'cpu':
        # every factory call of the reference (arange, zeros, the parameters) lands there
        torch.set_default_device(args.device)
        sync = torch.cuda.synchronize
    cfg = CONFIGS[args.preset_key]
    m = build_model(cfg, args.seed, args.forecaster)
    imgs, geo = make_inputs(cfg, args.seed)
    rss_built = vm_hwm_bytes()
    res = {'variant': args.worker, 'rss_after_build_bytes': rss_built, 'device': args.device}
    if args.worker == 'flops':
        res['flop'] = {}
        for variant in args.flop_variants.split(','):
            counter = FlopCounterMode(display=False)
            clock = StageClock(counter)
            with torch.no_grad(), counter:
                timed_forward(m, imgs, geo, clock, VARIANTS[variant])
            res['flop'][variant] = clock.flop
        return res
    slots = VARIANTS[args.worker]
    runs = []
    for _ in range(args.runs):
        counter = FlopCounterMode(display=False) if args.flops_in_timed_run else None
        clock = StageClock(counter, sync)
        t0 = time.perf_counter()
        with torch.no_grad():
            if counter is not None:
                with counter:
                    logits = timed_forward(m, imgs, geo, clock, slots)
            else:
                logits = timed_forward(m, imgs, geo, clock, slots)
        if sync:
            sync()
        runs.append({'total_s': time.perf_counter() - t0, 'seconds': clock.seconds,
                     'flop': clock.flop if counter is not None else None})
    res['peak_rss_bytes'] = vm_hwm_bytes()
    if args.device != 'cpu':
        res['peak_gpu_bytes'] = torch.cuda.max_memory_allocated()
    res['ru_maxrss_bytes'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    res['runs'] = runs
    res['logits_shape'] = list(logits.shape)
    if args.verify:
        # the step-by-step forward is the reference forward: same logits
        with torch.no_grad():
            ref, _, _ = m(imgs, geo['intrins'], geo['post_rot'], geo['post_tran'],
                          geo['sensor2keyego'], geo['curr2adj'], geo['bda'], lift_all=True)
        ref = ref[4 - slots:]
        err = float((ref - logits).abs().max() / ref.abs().max())
        res['verify_max_rel_err'] = err
        # two f32 evaluations of one computation (other batching): within twice its budget
        from tolerance import between_two_paths, module_budget
        bound = between_two_paths(module_budget(m))
        res['verify_bound'] = bound
        assert err <= bound, f'timed forward differs from ForecastOccRef.forward: {err} > {bound}'
    return res


def spawn(args, role, extra=()):
    with tempfile.NamedTemporaryFile(suffix='.json', delete=False) as tmp:
        path = tmp.name
    cmd = [sys.executable, os.path.abspath(__file__), '--_worker', role, '--_out', path,
           '--threads', str(args.threads), '--seed', str(args.seed), '--runs', str(args.runs),
           '--device', args.device]
    cmd += ['--small'] if args.small else []
    cmd += ['--forecaster', args.forecaster]
    cmd += ['--flops-in-timed-run'] if args.flops_in_timed_run else []
    cmd += ['--verify'] if args.verify else []
    cmd += list(extra)
    print(f'[bench_pytorch] {role} ...', flush=True)
    t0 = time.time()
    subprocess.run(cmd, check=True)
    with open(path) as f:
        res = json.load(f)
    os.unlink(path)
    print(f'[bench_pytorch] {role} done in {time.time() - t0:.1f} s', flush=True)
    return res


# --------------------------------------------------------------------------------------------
# report


def fmt_s(x):
    return '-' if x is None else f'{x:.3f}'


def fmt_g(x):
    return '-' if x is None else f'{x / 1e9:.1f}'


def variant_record(name, res, flop):
    best = min(res['runs'], key=lambda r: r['total_s'])
    fl = best['flop'] if best['flop'] is not None else flop
    stages = [{'name': s, 'seconds': best['seconds'][s],
               'flop': None if fl is None else float(fl[s])} for s in STAGES]
    return {'variant': name, 'encoder_3d_slots': VARIANTS[name], 'total_s': best['total_s'],
            'total_flop': None if fl is None else float(sum(fl.values())),
            'peak_rss_bytes': res['peak_rss_bytes'], 'rss_after_build_bytes':
            res['rss_after_build_bytes'], 'stages': stages,
            'all_runs_total_s': [r['total_s'] for r in res['runs']],
            'peak_gpu_bytes': res.get('peak_gpu_bytes'),
            'verify_max_rel_err': res.get('verify_max_rel_err')}


def table(rec):
    lines = [f"### PyTorch {rec['variant']} ({rec['encoder_3d_slots']} 3D-encoder slots)", '',
             '| stage | seconds | share | GFLOP | GFLOP/s |', '|---|---:|---:|---:|---:|']
    for st in rec['stages']:
        rate = st['flop'] / st['seconds'] / 1e9 if st['flop'] and st['seconds'] > 0 else None
        lines.append(f"| {st['name']} | {st['seconds']:.3f} | {100 * st['seconds'] / rec['total_s']:.1f} % "
                     f"| {fmt_g(st['flop'])} | {'-' if rate is None else f'{rate:.1f}'} |")
    tf, ts = rec['total_flop'], rec['total_s']
    rate = '-' if tf is None else f'{tf / ts / 1e9:.1f}'
    lines.append(f"| **total** | **{ts:.3f}** | 100 % | {fmt_g(tf)} | {rate} |")
    lines.append(f"\npeak RSS {rec['peak_rss_bytes'] / 2 ** 30:.2f} GiB "
                 f"(after model build {rec['rss_after_build_bytes'] / 2 ** 30:.2f} GiB)")
    if rec.get('peak_gpu_bytes'):
        lines.append(f"peak GPU memory (torch.cuda.max_memory_allocated) "
                     f"{rec['peak_gpu_bytes'] / 2 ** 30:.2f} GiB")
    return '\n'.join(lines)


def side_by_side(rec, rust):
    rs = {s['name']: s for s in rust.get('stages', [])}
    lines = [f"### Rust ({rust.get('preset', '?')}) vs PyTorch {rec['variant']} "
             f"({rec['encoder_3d_slots']} 3D-encoder slots)", '',
             '| stage | PyTorch s | Rust s | Rust / PyTorch | PyTorch GFLOP | Rust GFLOP |',
             '|---|---:|---:|---:|---:|---:|']
    for st in rec['stages']:
        r = rs.pop(st['name'], None)
        rsec = None if r is None else r.get('seconds')
        ratio = f'{rsec / st["seconds"]:.2f}' if rsec is not None and st['seconds'] > 0 else '-'
        lines.append(f"| {st['name']} | {st['seconds']:.3f} | {fmt_s(rsec)} | {ratio} | "
                     f"{fmt_g(st['flop'])} | {fmt_g(None if r is None else r.get('flop'))} |")
    for name, r in rs.items():  # Rust stages with no PyTorch counterpart
        lines.append(f"| {name} (Rust only) | - | {fmt_s(r.get('seconds'))} | - | - | "
                     f"{fmt_g(r.get('flop'))} |")
    rt, ts = rust.get('total_s'), rec['total_s']
    ratio = '-' if rt is None else f'{rt / ts:.2f}'
    rflops = [s.get('flop') for s in rust.get('stages', [])]
    rflop = sum(rflops) if rflops and all(f is not None for f in rflops) else None
    lines.append(f"| **total** | **{ts:.3f}** | **{fmt_s(rt)}** | **{ratio}** | "
                 f"{fmt_g(rec['total_flop'])} | {fmt_g(rflop)} |")
    rp = rust.get('peak_rss_bytes')
    if rp:
        lines.append(f"\npeak RSS: PyTorch {rec['peak_rss_bytes'] / 2 ** 30:.2f} GiB, Rust "
                     f"{rp / 2 ** 30:.2f} GiB (Rust / PyTorch {rp / rec['peak_rss_bytes']:.2f})")
    return '\n'.join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--small', action='store_true', help='reduced configuration (see above)')
    p.add_argument('--threads', type=int, default=2, help='torch.set_num_threads (default 2)')
    p.add_argument('--forecaster', choices=['transformer', 'pdcast'], default='transformer',
                   help='forecast_head: the ForecastingModule (default) or PDCast (reconstructed)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--device', default='cpu',
                   help="torch device of the timed forwards: cpu (default) or cuda[:N]; with a GPU "
                        "every stage boundary synchronises, --runs > 1 leaves the warm-up out")
    p.add_argument('--runs', type=int, default=1, help='timed forwards per variant (best reported)')
    p.add_argument('--skip-current-slot', action='store_true',
                   help='also time the Rust inference layout (3 horizon slots in the 3D encoder)')
    p.add_argument('--no-flops', action='store_true', help='no FLOP counting')
    p.add_argument('--flops-in-timed-run', action='store_true',
                   help='count FLOPs during the timed forward instead of a separate pass')
    p.add_argument('--verify', action='store_true',
                   help='check the timed forward against ForecastOccRef.forward (on with --small)')
    p.add_argument('--no-verify', action='store_true', help='skip that check with --small')
    p.add_argument('--json-out', default=None, help='write the results as JSON')
    p.add_argument('--rust', default=None, help='JSON of `forecastocc bench --json` to compare')
    p.add_argument('--_worker', dest='worker', default=None, help=argparse.SUPPRESS)
    p.add_argument('--_out', dest='out', default=None, help=argparse.SUPPRESS)
    p.add_argument('--flop-variants', default='official', help=argparse.SUPPRESS)
    args = p.parse_args()
    args.preset_key = 'small' if args.small else 'official_nuscenes'
    if args.small and not args.no_verify:
        args.verify = True
    if args.flops_in_timed_run and args.no_flops:
        p.error('--no-flops and --flops-in-timed-run exclude each other')
    if args.worker:
        res = worker(args)
        with open(args.out, 'w') as f:
            json.dump(res, f)
        return

    import torch
    variants = ['official'] + (['skip_current_slot'] if args.skip_current_slot else [])
    timed = {v: spawn(args, v) for v in variants}
    flop = {v: None for v in variants}
    if not args.no_flops and not args.flops_in_timed_run:
        fr = spawn(args, 'flops', ['--flop-variants', ','.join(variants)])
        flop = fr['flop']
    recs = [variant_record(v, timed[v], flop[v]) for v in variants]
    cfg = CONFIGS[args.preset_key]
    out = {'preset': 'small' if args.small else 'official_nuscenes', 'config': cfg,
           'forecaster': args.forecaster,
           'threads': args.threads, 'device': args.device, 'dtype': 'float32', 'batch': 1,
           'torch': torch.__version__,
           'machine': platform.processor() or platform.machine(), 'cpu_count': os.cpu_count(),
           'flops_counted': 'none' if args.no_flops else
           ('timed run' if args.flops_in_timed_run else 'separate untimed forward'),
           # top level = the official (4-slot) run, in the Rust JSON's schema
           'total_s': recs[0]['total_s'], 'peak_rss_bytes': recs[0]['peak_rss_bytes'],
           'stages': recs[0]['stages'], 'variants': recs}
    print()
    print(f"## PyTorch {torch.__version__} reference, {out['preset']}, {args.threads} threads, fp32, "
          f"batch 1 (FLOPs: {out['flops_counted']})\n")
    for rec in recs:
        print(table(rec) + '\n')
    if args.rust:
        with open(args.rust) as f:
            rust = json.load(f)
        out['rust'] = rust
        for rec in reversed(recs):  # like-for-like (3 slots) first when timed
            print(side_by_side(rec, rust) + '\n')
    if args.json_out:
        with open(args.json_out, 'w') as f:
            json.dump(out, f, indent=1)
        print(f'wrote {args.json_out}')


if __name__ == '__main__':
    main()
