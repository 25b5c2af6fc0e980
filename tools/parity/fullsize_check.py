"""Full-size check of `forecastocc import` and the Rust model against the PyTorch reference.

    TORCH=1 bash tools/setup_venv.sh         # once: torch (CPU), timm
    cargo build --release -p occ-cli                                 # forecastocc
    cargo build --release -p occ-model --example fullsize_check
    .venv/bin/python tools/parity/fullsize_check.py [--work DIR] [--compat] [--lift fp64|fp32]
    # binaries from $CARGO_TARGET_DIR/release (default target/release) or --bin-dir

Steps, one process at a time (PyTorch peaks at ~18 GiB, the Rust forward at ~8 GiB):
1. `reference` (a child process): the official-layout reference detector at full size
   (official_nuscenes: EfficientNet-B3, SECONDFPN, ForecastingModule 8 layers, DepthNet with the
   stereo cost volume, 3D encoder; 6 cameras, 4 frames, 256x704, grid 200x200x16, 18 classes)
   with random weights (seed 0; BN affine parameters and running statistics randomised, the
   3D part and head amplified as in `export_fixtures.py forecastocc_tiny` so logits vary over
   the grid); saved as an mmcv checkpoint `{'meta', 'state_dict', 'optimizer'}`
   (`forecastocc_random.pth`); a random 4-frame input and nuScenes-like geometry (6 cameras
   around the ego, 1600x900 intrinsics resized by 0.44 and cropped to 704x256, the ego moving
   between frames) written to `inputs.npz`; the reference +1/+2/+3 s logits to `ref_logits.npy`.
2. `forecastocc import --from forecastocc_random.pth --out model.bpk` (strict, prints the summary).
3. `fullsize_check` example: the imported model on `inputs.npz` -> `rust_logits.npy`.
4. Compare: max relative error (max |a - b| / max |b|), mean abs error, argmax agreement per
   horizon and overall; it passes at argmax agreement >= 99.99 % and a max relative logit
   error within twice the model's f32 error budget (tools/parity/tolerance.py).

Lifting precision: the Rust model lifts frustum points in the official fp32 arithmetic
(official-spec.md §5.5; `img_view_transformer.geometry = "f32"`, the presets' default), as
the reference does with `--lift fp32` (default). `--lift fp64` makes the reference lift in
f64 instead, for a Rust model configured with `geometry = "f64"`; the script also reports how
many frustum points land in a different voxel with the fp32 lift.
"""

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, '..', '..'))
sys.path.insert(0, HERE)

N_CAMS, FRAMES, IMAGE_HW, DBOUND = 6, 4, (256, 704), (1.0, 45.0, 0.5)
GRID, LOWER, VOXEL = (200, 200, 16), (-40.0, -40.0, -1.0), 0.4


def peak_rss_gib():
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20


def build_reference():
    import reference as R
    from export_fixtures import GAIN_3D, GAIN_CTX, GAIN_HEAD
    import torch
    from torch import nn
    fc = R.ForecastingModule()
    dn = R.DepthNet(256, 256, 64, 88)
    pre = R.CustomResNet3D(64, [1], [64], [1])
    enc = R.CustomResNet3D(128, [1, 2, 4], [64, 128, 256], [1, 2, 2])
    fpn = R.LSSFPN3D(448, 64)
    m = R.ForecastOccRef(R.EfficientNet(1.2, 1.4),
                         R.SECONDFPN([32, 48, 136, 1536], [16, 24, 64, 152], [0.25, 0.5, 1, 2]),
                         fc, dn, pre, enc, fpn, 64, 32, 64, 18, IMAGE_HW, DBOUND,
                         torch.tensor(LOWER), torch.tensor([VOXEL] * 3), GRID)
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, nn.modules.batchnorm._BatchNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
                mod.running_mean.normal_(0.0, 0.1)
                mod.running_var.uniform_(0.5, 2.0)
                mod.num_batches_tracked.fill_(1000)
            if isinstance(mod, nn.LayerNorm):
                mod.weight.uniform_(0.5, 1.5)
                mod.bias.normal_(0.0, 0.2)
        for p in fc.scale_factor:
            p.uniform_(0.5, 1.5)
        dn.context_conv.weight.mul_(GAIN_CTX)
        for mod in list(pre.modules()) + list(enc.modules()) + list(fpn.modules()):
            if isinstance(mod, nn.Conv3d):
                mod.weight.mul_(GAIN_3D)
        m.final_conv.conv.weight.mul_(GAIN_3D)
        for lin in (m.predicter[0], m.predicter[2]):
            lin.weight.mul_(GAIN_HEAD)
    return m.eval()


def geometry():
    """nuScenes-like rig: float64 arrays whose values are exactly representable in fp32."""
    from export_fixtures import nuscenes_like_rig
    g = nuscenes_like_rig(FRAMES, N_CAMS, 0.44, (0.0, 140.0))
    # round to fp32 so that the fp32 reference and the f64 Rust side see the same numbers
    return {k: v.float().double() for k, v in g.items()}


def phase_reference(work, compat, lift):
    import reference as R
    import torch
    torch.set_num_threads(os.cpu_count() or 2)
    torch.manual_seed(0)
    np.random.seed(0)
    t0 = time.time()
    m = build_reference()
    sd = m.state_dict()
    n_learn = sum(p.numel() for p in m.parameters())
    assert len(sd) == 1317 and n_learn == 60_289_723, (len(sd), n_learn)
    ckpt = {'meta': {'epoch': 24, 'mmcv_version': '1.5.0', 'note': 'random weights, fullsize_check'},
            'state_dict': sd, 'optimizer': {'state': {}, 'param_groups': []}}
    torch.save(ckpt, os.path.join(work, 'forecastocc_random.pth'))
    g = geometry()
    imgs = torch.randn(1, FRAMES, N_CAMS, 3, *IMAGE_HW)
    np.savez(os.path.join(work, 'inputs.npz'), images=imgs.numpy(),
             **{k: v.numpy() for k, v in g.items()})
    print(f'reference: built + saved in {time.time() - t0:.0f} s', flush=True)

    # fp32 vs fp64 lift: frustum points landing in another voxel
    lower, interval = torch.tensor(LOWER, dtype=torch.float64), torch.tensor([VOXEL] * 3, dtype=torch.float64)
    fh, fw = IMAGE_HW[0] // 16, IMAGE_HW[1] // 16
    fr32 = R.make_frustum(IMAGE_HW, (fh, fw), DBOUND)
    g32 = {k: v.float() for k, v in g.items()}
    a = R.get_lidar_coor(fr32, g32['sensor2keyego'][:1], g32['intrins'][:1], g32['post_rot'][:1],
                         g32['post_tran'][:1], g32['bda'][None])
    b = lift64(R.get_lidar_coor)(fr32, g['sensor2keyego'][:1], g['intrins'][:1], g['post_rot'][:1],
                                 g['post_tran'][:1], g['bda'][None])
    ia = ((a.double() - lower) / interval).long()
    ib = ((b - lower) / interval).long()
    moved = int((ia != ib).any(-1).sum())
    print(f'lift: {moved} of {ia[..., 0].numel()} frustum points (frame t) change voxel fp32 vs fp64',
          flush=True)

    if lift == 'fp64':
        R.get_lidar_coor = lift64(R.get_lidar_coor)
    t0 = time.time()
    with torch.no_grad():
        logits, _, _ = m(imgs, *[g32[k] for k in ('intrins', 'post_rot', 'post_tran', 'sensor2keyego',
                                                   'curr2adj', 'bda')], lift_all=not compat)
    print(f'reference forward {time.time() - t0:.0f} s, logits {tuple(logits.shape)}, '
          f'peak RSS {peak_rss_gib():.1f} GiB', flush=True)
    np.save(os.path.join(work, 'ref_logits.npy'), logits[1:].contiguous().numpy())
    with open(os.path.join(work, 'reference.json'), 'w') as f:
        json.dump({'lift_points_moved_fp32_vs_fp64': moved, 'lift': lift, 'compat': compat,
                   'reference_peak_rss_gib': peak_rss_gib(), 'max_rel_err_bound': logit_bound(m)}, f)


def logit_bound(m):
    """Twice the model's f32 error budget, the Rust rule (occ_model::tolerance::model_budget):
    every weight tensor, attention over all key tokens (4 frames x 6 cameras x 16 x 44) and voxel
    pooling over all frustum points of a sample (6 cameras x 88 depth bins x 16 x 44)."""
    from tolerance import U, between_two_paths, gamma, module_budget
    fh, fw = IMAGE_HW[0] // 16, IMAGE_HW[1] // 16
    return between_two_paths(module_budget(m) + gamma(FRAMES * N_CAMS * fh * fw)
                             + gamma(N_CAMS * 88 * fh * fw) + 2 * U)


def lift64(get_lidar_coor):
    """`get_lidar_coor` in float64 with a float64 frustum rebuilt from the fp32 one's extent."""
    import torch

    def f(frustum, s2e, intrins, post_rots, post_trans, bda):
        d, h, w, _ = frustum.shape
        wi, hi = float(frustum[0, 0, -1, 0]) + 1, float(frustum[0, -1, 0, 1]) + 1
        dd = frustum[:, 0, 0, 2].double().view(-1, 1, 1).expand(d, h, w)
        x = torch.linspace(0, wi - 1, w, dtype=torch.float64).view(1, 1, w).expand(d, h, w)
        y = torch.linspace(0, hi - 1, h, dtype=torch.float64).view(1, h, 1).expand(d, h, w)
        fr = torch.stack((x, y, dd), -1)
        return get_lidar_coor(fr, s2e.double(), intrins.double(), post_rots.double(),
                              post_trans.double(), bda.double())
    return f


def run(cmd, **kw):
    print('$ ' + ' '.join(cmd), flush=True)
    t0 = time.time()
    subprocess.run(cmd, check=True, **kw)
    print(f'  ({time.time() - t0:.0f} s)', flush=True)


def compare(work, budget):
    ref = np.load(os.path.join(work, 'ref_logits.npy'))
    got = np.load(os.path.join(work, 'rust_logits.npy'))
    assert ref.shape == got.shape, (ref.shape, got.shape)
    out = {'shape': list(ref.shape)}
    diff = np.abs(got.astype(np.float64) - ref.astype(np.float64))
    out['max_rel_err'] = float(diff.max() / np.abs(ref).max())
    out['mean_abs_err'] = float(diff.mean())
    out['max_abs_err'] = float(diff.max())
    out['max_abs_ref'] = float(np.abs(ref).max())
    out['logit_std_over_voxels'] = float(ref.reshape(ref.shape[0], -1, ref.shape[-1]).std(1).mean())
    a, b = ref.argmax(-1), got.argmax(-1)
    out['argmax_agreement'] = float((a == b).mean())
    out['argmax_agreement_per_horizon'] = [float((a[h] == b[h]).mean()) for h in range(ref.shape[0])]
    out['argmax_disagreeing_voxels'] = int((a != b).sum())
    top2 = np.sort(ref, -1)[..., -2:]
    out['ref_top2_margin_below_1e-3'] = float((top2[..., 1] - top2[..., 0] < 1e-3).mean())
    out['ref_classes_present'] = int(len(np.unique(a)))
    # the logit bound: two f32 evaluations of the model differ by at most twice its error budget
    # (tools/parity/tolerance.py, the rule of crates/occ-model/src/tolerance.rs), on any CPU
    out['max_rel_err_bound'] = budget
    out['pass'] = out['argmax_agreement'] >= 0.9999 and out['max_rel_err'] <= budget
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--work', default=os.path.join(ROOT, 'target-model', 'fullsize_check'))
    p.add_argument('--compat', action='store_true', help='official-compat lifting (spec §1.7)')
    p.add_argument('--lift', choices=['fp64', 'fp32'], default='fp32')
    p.add_argument('--bin-dir', default=None,
                   help='folder holding forecastocc and examples/fullsize_check '
                        '(default: $CARGO_TARGET_DIR/release or target/release)')
    p.add_argument('--phase', choices=['all', 'reference', 'rust', 'compare'], default='all')
    args = p.parse_args()
    os.makedirs(args.work, exist_ok=True)
    bins = args.bin_dir or os.path.join(os.environ.get('CARGO_TARGET_DIR', os.path.join(ROOT, 'target')),
                                        'release')
    if args.phase == 'reference':
        phase_reference(args.work, args.compat, args.lift)
        return
    if args.phase == 'all':
        cmd = [sys.executable, os.path.abspath(__file__), '--phase', 'reference', '--work', args.work,
               '--lift', args.lift] + (['--compat'] if args.compat else [])
        run(cmd)
    if args.phase in ('all', 'rust'):
        bpk = os.path.join(args.work, 'model.bpk')
        preset = 'official_compat' if args.compat else 'official_nuscenes'
        run(['/usr/bin/time', '-v', os.path.join(bins, 'forecastocc'), 'import', '--from',
             os.path.join(args.work, 'forecastocc_random.pth'), '--out', bpk, '--preset', preset])
        run(['/usr/bin/time', '-v', os.path.join(bins, 'examples', 'fullsize_check'), bpk,
             os.path.join(args.work, 'inputs.npz'), os.path.join(args.work, 'rust_logits.npy'), preset])
    ref_info = os.path.join(args.work, 'reference.json')
    with open(ref_info) as f:
        ref = json.load(f)
    res = compare(args.work, ref['max_rel_err_bound'])
    res.update(ref)
    with open(os.path.join(args.work, 'result.json'), 'w') as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))
    sys.exit(0 if res['pass'] else 1)


if __name__ == '__main__':
    main()
