"""PyTorch twin of `forecastocc bench --train`: the demo preset's architecture
(configs/demo.toml) built from the official-layout reference (tools/parity/reference.py), trained
on the same shapes with the same recipe (official-spec.md §10, as tools/parity/export_fixtures.py
`train_tiny` runs it: AdamW with the forecaster at 10x, global-norm clip 5, EMA; stage 2 with the
image encoder frozen and its BatchNorm in eval mode; batch 1), timed per step after a warm-up,
with the cores used (process CPU time over wall time, `resource.getrusage`). Prints the table and,
with the Rust numbers, the ratio ours / PyTorch.

    .venv/bin/python tools/bench_train_pytorch.py --rust target/release/forecastocc
    .venv/bin/python tools/bench_train_pytorch.py --rust-json rust.json   # from bench --json

`--rust BIN` runs `BIN bench --train --json` first in the same call (both sides on the same
machine state; `--order torch-first` swaps them). The parameter count is checked against ours:
the Rust demo preset has 475,468 learnable parameters, of which 162 are its image semantic head
(a 1x1 conv from the 8 context channels to 18 classes, not official and not in the reference),
so the twin must have 475,306. That head and its loss are the only difference in the work done.

Inputs are random (uint8 images normalised as (u - 127.5) / 60, random labels, LiDAR-like sparse
depth maps) on a nuScenes-like 6-camera rig at the demo's 64x128 input, so the time per step is
that of real data up to the voxel-pooling point counts.
"""
import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), 'parity'))
import export_fixtures as X  # noqa: E402
import reference as R  # noqa: E402

RUST_DEMO_PARAMS = 475_468
RUST_SEMANTIC_HEAD_PARAMS = 8 * 18 + 18


def demo_model():
    """configs/demo.toml in the reference's modules."""
    image_hw, dbound = (64, 128), (1.0, 58.0, 3.0)
    backbone = R.EfficientNet(0.25, 0.3)
    with torch.no_grad():
        bb_out = [o.shape[1] for o in backbone(torch.zeros(1, 3, *image_hw))]
    neck_out = [4, 4, 8, 16]
    neck = R.SECONDFPN(bb_out, neck_out, [0.25, 0.5, 1, 2])
    fc = R.ForecastingModule(embed_dims=sum(neck_out), num_heads=4, mlp_ratio=2, num_cams=6,
                             scale_dims=neck_out, schedule=[0, 1, 2, 3])
    n_bins = int(round((dbound[1] - dbound[0]) / dbound[2]))
    dn = R.DepthNet(sum(neck_out), 16, 8, n_bins, aspp_mid=8, dilations=(1, 1, 2, 3))
    pre = R.CustomResNet3D(8, [1], [8], [1])
    enc = R.CustomResNet3D(16, [1, 1, 1], [8, 16, 32], [1, 2, 2])
    fpn = R.LSSFPN3D(8 + 16 + 32, 8)
    lower, interval = torch.tensor([-40.0, -40.0, -1.0]), torch.tensor([2.0, 2.0, 2.0])
    return R.ForecastOccRef(backbone, neck, fc, dn, pre, enc, fpn, 8, 8, 16, 18, image_hw, dbound,
                            lower, interval, (40, 40, 4))


def batches(n, gen):
    out = []
    for _ in range(n):
        depth = torch.rand(4, 6, 64, 128, generator=gen) * 50.0 + 1.0
        depth[torch.rand(4, 6, 64, 128, generator=gen) < 0.97] = 0.0
        out.append({
            'images': torch.randint(0, 256, (1, 4, 6, 3, 64, 128), generator=gen, dtype=torch.uint8),
            'future': torch.randint(0, 256, (1, 3, 6, 3, 64, 128), generator=gen, dtype=torch.uint8),
            'labels': torch.randint(0, 18, (4, 40, 40, 4), generator=gen, dtype=torch.uint8),
            'depth': depth})
    return out


def cpu_seconds():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def time_stage(m, stage, data, g32, warmup, steps):
    frozen = stage == 'forecast'
    for p in list(m.img_backbone.parameters()) + list(m.img_neck.parameters()):
        p.requires_grad_(not frozen)
    named = [(k, p) for k, p in m.named_parameters() if p.requires_grad]
    fh = [p for k, p in named if 'forecast_head' in k]
    rest = [p for k, p in named if 'forecast_head' not in k]
    lr = 1e-3 if stage == 'current' else 2e-4
    opt = torch.optim.AdamW([{'params': fh, 'lr': lr * 10.0}, {'params': rest, 'lr': lr}],
                            betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    ema = {k: v.detach().clone() for k, v in m.state_dict().items() if v.is_floating_point()}
    times, c0, t0 = [], None, None
    for it in range(warmup + steps):
        if it == warmup:
            c0, t0 = cpu_seconds(), time.perf_counter()
        t = time.perf_counter()
        m.train()
        if frozen:
            m.img_backbone.eval()
            m.img_neck.eval()
        opt.zero_grad()
        total, _ = X.tiny_losses(m, stage, data[it % len(data)], g32)
        total.backward()
        params = [p for p in m.parameters() if p.grad is not None]
        torch.nn.utils.clip_grad_norm_(params, 5.0)
        opt.step()
        d = 0.999 * (1 - math.exp(-(10560 + it + 1) / 2000))
        with torch.no_grad():
            for k, v in m.state_dict().items():
                if k in ema:
                    ema[k].mul_(d).add_(v.detach(), alpha=1 - d)
        if it >= warmup:
            times.append(time.perf_counter() - t)
    wall = time.perf_counter() - t0
    times.sort()
    n = len(times)
    median = times[n // 2] if n % 2 else 0.5 * (times[n // 2 - 1] + times[n // 2])
    return {'stage': 'stage1' if stage == 'current' else 'stage2', 'steps': n,
            'median_step_s': median, 'mean_step_s': sum(times) / n, 'min_step_s': times[0],
            'samples_per_s': 1.0 / median, 'cores_used': (cpu_seconds() - c0) / wall}


def run_rust(binary, warmup, steps):
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, 'rust.json')
        subprocess.run([binary, 'bench', '--train', '--warmup', str(warmup), '--steps', str(steps),
                        '--json', out], check=True, stdout=subprocess.DEVNULL)
        with open(out) as f:
            return json.load(f)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--warmup', type=int, default=5, help='untimed steps per stage (default 5)')
    ap.add_argument('--steps', type=int, default=20, help='timed steps per stage (default 20)')
    ap.add_argument('--threads', type=int, default=None, help='torch threads (default: all cores)')
    ap.add_argument('--rust', metavar='BIN', help='also run BIN bench --train in this call')
    ap.add_argument('--rust-json', metavar='FILE', help='or read its --json output')
    ap.add_argument('--order', choices=['rust-first', 'torch-first'], default='rust-first')
    ap.add_argument('--json-out', metavar='FILE', help='write both sides and the ratios here')
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    rust = None
    if args.rust_json:
        with open(args.rust_json) as f:
            rust = json.load(f)
    if args.rust and args.order == 'rust-first':
        rust = run_rust(args.rust, args.warmup, args.steps)

    X.seed(0)
    m = demo_model()
    m.img_view_transformer.depth_net.depth_conv[3].dropout.p = 0.0
    params = sum(p.numel() for p in m.parameters())
    want = RUST_DEMO_PARAMS - RUST_SEMANTIC_HEAD_PARAMS
    if params != want:
        raise SystemExit(f'the twin has {params} parameters, the Rust demo preset {want} '
                         f'(+{RUST_SEMANTIC_HEAD_PARAMS} in its image semantic head)')
    rig = X.nuscenes_like_rig(4, 6, 0.08, (0.0, 8.0))
    g32 = [rig[k].float() for k in ('intrins', 'post_rot', 'post_tran', 'sensor2keyego', 'curr2adj', 'bda')]
    data = batches(4, torch.Generator().manual_seed(1))
    torch_rows = [time_stage(m, s, data, g32, args.warmup, args.steps) for s in ('current', 'forecast')]

    if args.rust and args.order == 'torch-first':
        rust = run_rust(args.rust, args.warmup, args.steps)

    print(f'PyTorch {torch.__version__}, {torch.get_num_threads()} threads, {params} parameters '
          f'(Rust: {RUST_DEMO_PARAMS} with the {RUST_SEMANTIC_HEAD_PARAMS}-parameter semantic head)')
    print('| stage | side | median s/step | mean | min | samples/s | cores used | ours / PyTorch |')
    print('|---|---|---|---|---|---|---|---|')
    ratios = {}
    for row in torch_rows:
        ours = next((s for s in (rust or {}).get('stages', []) if s['stage'] == row['stage']), None)
        print(f"| {row['stage']} | PyTorch | {row['median_step_s']:.3f} | {row['mean_step_s']:.3f} | "
              f"{row['min_step_s']:.3f} | {row['samples_per_s']:.2f} | {row['cores_used']:.2f} | |")
        if ours:
            r = ours['median_step_s'] / row['median_step_s']
            ratios[row['stage']] = r
            cores = ours.get('cores_used')
            print(f"| {row['stage']} | Rust | {ours['median_step_s']:.3f} | {ours['mean_step_s']:.3f} | "
                  f"{ours['min_step_s']:.3f} | {ours['samples_per_s']:.2f} | "
                  f"{'-' if cores is None else f'{cores:.2f}'} | {r:.2f}x |")
    if args.json_out:
        with open(args.json_out, 'w') as f:
            json.dump({'pytorch': torch_rows, 'rust': rust, 'ratio_median': ratios,
                       'torch_threads': torch.get_num_threads(), 'parameters': params}, f, indent=1)


if __name__ == '__main__':
    main()
