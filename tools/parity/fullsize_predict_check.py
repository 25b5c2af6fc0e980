"""The whole path at full size, from image files: random official-layout weights written as an
mmcv `.pth` by the PyTorch reference, a synthetic nuScenes + Occ3D set at 1600x900, then
`forecastocc predict --weights X.pth --preset official_nuscenes` and `forecastocc eval`, and the
reference run on exactly the inputs `predict` built for each window; the arg-max of both must
agree on >= 99.99 % of the voxels (as in fullsize_check.py).

    TORCH=1 bash tools/setup_venv.sh                 # once: torch (CPU), timm
    cargo build --release -p occ-cli                 # forecastocc
    cargo build --release -p occ-train --example window_inputs_npz
    .venv/bin/python tools/parity/fullsize_predict_check.py [--work DIR] [--lift fp64|fp32]

Steps, one process at a time (the reference forward peaks at ~18 GiB, predict at ~8 GiB):
1. `forecastocc synth --image-size 1600x900 --scenes 2 --keyframes 8` (2 val windows).
2. `weights` (a child process): `fullsize_check.build_reference()` (seed 0, 1317 keys) saved as
   `forecastocc_random.pth`.
3. `forecastocc predict --weights forecastocc_random.pth --preset official_nuscenes` under
   `/usr/bin/time -v` (peak RSS), then `forecastocc eval` (the metric card names the .pth and
   its sha256). `predict.json` gives windows/s end to end and of the model alone.
4. `examples/window_inputs_npz`: `predict`'s own inputs per window (official-spec.md §8.3
   preprocessing from the JPEGs, §1.4-1.5 geometry) -> `inputs/<token>.npz`.
5. `forward` (a child process): the reference on each `inputs/<token>.npz` -> arg-max.
6. Compare with `pred/<token>.npz`: agreement per horizon and overall -> `result.json`.

This checks the network and the file pipeline end to end against the reference; it does not
check the preprocessing against an independent implementation (both sides use predict's).
`--lift fp32` (default) keeps the official fp32 lift in the reference, which is what the Rust
model computes by default (official-spec.md §5.5, `geometry = "f32"`); `--lift fp64` lifts in
f64 in the reference, for comparing with `geometry = "f64"`.
"""

import argparse
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, '..', '..'))
sys.path.insert(0, HERE)


def run(cmd, log=None):
    print('$ ' + ' '.join(cmd), flush=True)
    t0 = time.time()
    out = subprocess.run(cmd, check=True, capture_output=True, text=True)
    if log:
        with open(log, 'w') as f:
            f.write(out.stdout + out.stderr)
    print(out.stdout[-2000:], end='', flush=True)
    wall = time.time() - t0
    print(f'  ({wall:.0f} s)', flush=True)
    rss = re.search(r'Maximum resident set size \(kbytes\): (\d+)', out.stderr)
    return wall, (int(rss.group(1)) / 2 ** 20 if rss else None)


def phase_weights(work):
    import torch
    from fullsize_check import build_reference
    torch.manual_seed(0)
    np.random.seed(0)
    m = build_reference()
    sd = m.state_dict()
    assert len(sd) == 1317, len(sd)
    ckpt = {'meta': {'epoch': 24, 'mmcv_version': '1.5.0', 'note': 'random weights, fullsize_predict_check'},
            'state_dict': sd, 'optimizer': {'state': {}, 'param_groups': []}}
    torch.save(ckpt, os.path.join(work, 'forecastocc_random.pth'))


def load_reference(work):
    """The full-size reference with the random weights of `work/forecastocc_random.pth`, eval."""
    import torch
    from fullsize_check import build_reference
    torch.set_num_threads(os.cpu_count() or 2)
    torch.manual_seed(0)
    m = build_reference()
    sd = torch.load(os.path.join(work, 'forecastocc_random.pth'), map_location='cpu')['state_dict']
    m.load_state_dict(sd)
    return m.eval()


def save_argmax(path, logits, **extra):
    """The +1/+2/+3 s arg-max of reference logits (4, X, Y, Z, C) and its top-2 margin."""
    fut = logits[1:].numpy()
    top2 = np.sort(fut, -1)[..., -2:]
    np.savez(path, argmax=fut.argmax(-1).astype(np.uint8),
             margin=(top2[..., 1] - top2[..., 0]).astype(np.float32), **extra)


def compare(ref_dir, pred_dir):
    """Arg-max agreement of `pred_dir/<token>.npz` (`semantics`) with every reference file of
    `ref_dir`: (agreement, per-horizon agreement, per-window rows)."""
    agree, total, per_h, rows = 0, 0, np.zeros(3), []
    for path in sorted(glob.glob(os.path.join(ref_dir, '*.npz'))):
        token = os.path.splitext(os.path.basename(path))[0]
        ref = np.load(path)
        a = ref['argmax']
        got = np.load(os.path.join(pred_dir, token + '.npz'))['semantics']
        assert got.shape == a.shape, (got.shape, a.shape)
        same = got == a
        h = same.reshape(3, -1).mean(1)
        per_h += h
        agree += int(same.sum())
        total += same.size
        rows.append({'token': token, 'agreement_per_horizon': h.tolist(),
                     'disagreeing_margin_median': float(np.median(ref['margin'][~same]))
                     if (~same).any() else None, 'classes_in_reference': int(len(np.unique(a))),
                     **{k: ref[k].tolist() for k in ref.files if k not in ('argmax', 'margin')}})
    return agree / max(total, 1), (per_h / max(len(rows), 1)).tolist(), rows


def phase_forward(work, lift, compat):
    import reference as R
    import torch
    from fullsize_check import lift64, peak_rss_gib
    m = load_reference(work)
    if lift == 'fp64':
        R.get_lidar_coor = lift64(R.get_lidar_coor)
    os.makedirs(os.path.join(work, 'ref'), exist_ok=True)
    times = []
    for path in sorted(glob.glob(os.path.join(work, 'inputs', '*.npz'))):
        z = np.load(path)
        imgs = torch.from_numpy(z['images'])
        g = [torch.from_numpy(z[k]).float() for k in
             ('intrins', 'post_rot', 'post_tran', 'sensor2keyego', 'curr2adj', 'bda')]
        t0 = time.time()
        with torch.no_grad():
            logits, _, _ = m(imgs, *g, lift_all=not compat)
        times.append(time.time() - t0)
        token = os.path.splitext(os.path.basename(path))[0]
        save_argmax(os.path.join(work, 'ref', token + '.npz'), logits)
        print(f'reference {token}: forward {times[-1]:.0f} s', flush=True)
    with open(os.path.join(work, 'reference.json'), 'w') as f:
        json.dump({'reference_forward_s': times, 'reference_peak_rss_gib': peak_rss_gib(),
                   'lift': lift, 'compat': compat}, f)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--work', default=os.path.join(ROOT, 'target-model', 'fullsize_predict_check'))
    p.add_argument('--lift', choices=['fp64', 'fp32'], default='fp32')
    p.add_argument('--compat', action='store_true', help='official-compat lifting (spec §1.7)')
    p.add_argument('--bin-dir', default=None, help='folder holding forecastocc and '
                   'examples/window_inputs_npz (default: $CARGO_TARGET_DIR/release or target/release)')
    p.add_argument('--phase', choices=['all', 'weights', 'forward'], default='all')
    p.add_argument('--reuse-reference', action='store_true',
                   help='keep the reference arg-max of an earlier run (same weights and inputs)')
    args = p.parse_args()
    work = args.work
    os.makedirs(work, exist_ok=True)
    if args.phase == 'weights':
        return phase_weights(work)
    if args.phase == 'forward':
        return phase_forward(work, args.lift, args.compat)
    bins = args.bin_dir or os.path.join(os.environ.get('CARGO_TARGET_DIR', os.path.join(ROOT, 'target')),
                                        'release')
    fo = os.path.join(bins, 'forecastocc')
    data, pred = os.path.join(work, 'data'), os.path.join(work, 'pred')
    res = {}
    if not os.path.isdir(os.path.join(data, 'v1.0-mini')):
        res['synth_s'], _ = run([fo, 'synth', '--format', 'nuscenes', '--scenes', '2', '--keyframes', '8',
                                 '--image-size', '1600x900', '--out', data])
    pth = os.path.join(work, 'forecastocc_random.pth')
    if not os.path.isfile(pth):
        run([sys.executable, os.path.abspath(__file__), '--phase', 'weights', '--work', work])
    preset = 'official_nuscenes'
    shutil.rmtree(pred, ignore_errors=True)
    cmd = ['/usr/bin/time', '-v', fo, 'predict', '--weights', pth, '--preset', preset, '--data', data,
           '--out', pred, '--pngs', '0'] + (['--compat'] if args.compat else [])
    res['predict_wall_s'], res['predict_peak_rss_gib'] = run(cmd, os.path.join(work, 'predict.log'))
    with open(os.path.join(pred, 'predict.json')) as f:
        record = json.load(f)
    for k in ('files', 'forward_s', 'forward_fps', 'load_wait_s', 'write_s', 'total_s', 'end_to_end_fps',
              'weights_sha256', 'lifting'):
        res['predict_' + k] = record.get(k)
    run([fo, 'eval', '--pred', pred, '--data', data, '--out', os.path.join(work, 'metrics.json')])
    run([os.path.join(bins, 'examples', 'window_inputs_npz'), data, os.path.join(work, 'inputs')])
    if not (args.reuse_reference and os.path.isfile(os.path.join(work, 'reference.json'))):
        run([sys.executable, os.path.abspath(__file__), '--phase', 'forward', '--work', work,
             '--lift', args.lift] + (['--compat'] if args.compat else []))
    with open(os.path.join(work, 'reference.json')) as f:
        res.update(json.load(f))
    res['argmax_agreement'], res['argmax_agreement_per_horizon'], windows = compare(
        os.path.join(work, 'ref'), pred)
    res['windows'] = windows
    res['pass'] = bool(windows) and res['argmax_agreement'] >= 0.9999
    with open(os.path.join(work, 'result.json'), 'w') as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))
    sys.exit(0 if res['pass'] else 1)


if __name__ == '__main__':
    main()
