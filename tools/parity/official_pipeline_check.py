"""`forecastocc predict` against an independent rebuild of the official test pipeline, from the
image files: the arg-max of both must agree on >= 99.95 % of the voxels at every horizon.

    TORCH=1 bash tools/setup_venv.sh                 # once: torch (CPU), nuscenes-devkit, opencv
    cargo build --release -p occ-cli                 # forecastocc
    .venv/bin/python tools/parity/official_pipeline_check.py [--work DIR] [--compat]
        [--geometry f32|f64] [--scenes 2] [--keyframes 10] [--rig realistic|level]
        [--weights calibrated|random] [--noise-windows 2]

Unlike fullsize_predict_check.py, which feeds the reference the tensors `predict` itself built,
nothing here comes from the Rust code but the predictions. The Python side rebuilds the
official test pipeline (official-spec.md §8) with the official tools:
- infos as mmdet3d's `create_data` writes them, from the tables through nuscenes-devkit: per
  camera the image path, `sensor2ego` and the `ego2global` of that camera's own sample_data,
  `cam_intrinsic`; infos sorted by timestamp (§8.1-8.2);
- the window rule of `NuScenesForecastOccDataset`: raw index r kept if r+2, r+4, r+6 exist in
  its scene; past frames max(i - k, 0) in the kept list, the current frame where the scene
  differs (§8.2);
- `PrepareImageInputs` at test: PIL open, `resize((704, 396))` with Pillow's default filter,
  `crop((0, 140, 704, 396))`, mmcv `imnormalize(to_rgb=True)` rebuilt with the cv2 calls it
  makes (cvtColor, subtract, multiply with the float64 mean and 1/std) on an image that is
  already RGB: the BGR quirk (§8.3); post_rot = 0.44 I, post_tran = (0, -140) in float32;
  intrins, post_rot, post_tran of the current frame copied to every frame;
- the transforms as `get_sensor_transforms` builds them: pyquaternion rotation matrices in a
  float32 `torch.Tensor`; `prepare_inputs`: `sensor2keyego = inv(keyego2global) @ ego2global
  @ sensor2ego` and `curr2adjsensor` in float64 with `torch.inverse`, cast to float32 (§1.5);
- the network: tools/parity/reference.py, whose geometry is the official float32 torch code
  (`get_lidar_coor`, `gen_grid`), on random official-layout weights (fullsize_check.py,
  seed 0) that `predict` reads from the same `.pth`.

What makes the check sensitive (a level ego with yaw-only cameras and random BatchNorm
statistics hid a wrong inverse that moved 0.3 % of the voxels):
- the rig (`--rig realistic`, default): `synth --rig realistic`, whose ego pitches and rolls
  and whose cameras are mounted up to 1 deg off, with sensor noise on the images; there a
  transpose in place of `torch.inverse` changes half of the float32 transform entries;
- the weights (`--weights calibrated`, default): random official-layout weights whose
  BatchNorm running statistics are those of the first val window with real past frames (one
  forward in training mode, momentum None, dropout off; at a scene start the stereo cost
  volume degenerates and its statistics would blow up every other window) and whose
  classifier bias is centred (the mean logit of each class over that window's voxels
  subtracted), so the logits are not dominated by one class and the arg-max turns on small
  differences; random statistics hid a JPEG decoder one grey level off Pillow's on 1 % of a
  noisy image's values, which the calibrated ones show as 17 % of the voxels;
- the margin: on `--noise-windows` windows the reference runs again on its images plus
  N(0, 1e-6) noise, and the report states that self-agreement beside ours, with the median
  top-2 margin of the voxels that disagree in each case.

Steps, one process at a time (the reference forward peaks at ~18 GiB, predict at ~3 GiB):
1. `forecastocc synth --image-size 1600x900 --rig R` (default 2 scenes x 10 keyframes: the
   val scene's windows include ones whose past frames are all real, not substituted).
2. the random weights as an mmcv `.pth` (fullsize_predict_check.py's `weights` phase), then
   with `--weights calibrated` the `calibrate` phase -> `forecastocc_calibrated.pth`.
3. `forecastocc predict --weights ... --preset official_nuscenes` (`--compat`: the official
   horizon lifting), and `--config` a copy of the preset with `geometry = "f64"` when asked.
4. this pipeline + the reference on every val window -> arg-max; agreement per horizon ->
   `result.json`.
"""

import argparse
import glob
import json
import os
import shutil
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, '..', '..'))
sys.path.insert(0, HERE)
from fullsize_predict_check import compare, load_reference, run, save_argmax  # noqa: E402

CAMS = ['CAM_FRONT_LEFT', 'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_BACK_LEFT', 'CAM_BACK', 'CAM_BACK_RIGHT']
MEAN = np.array([123.675, 116.28, 103.53], dtype=np.float32)
STD = np.array([58.395, 57.12, 57.375], dtype=np.float32)
FINAL_W, FINAL_H = 704, 256


# --------------------------------------------------------------------------------------------
# infos and windows (official-spec.md §8.1-8.2)


def build_infos(dataroot, split):
    """mmdet3d-style infos of the split's keyframes, sorted by timestamp."""
    from nuscenes.nuscenes import NuScenes
    from nuscenes.utils.splits import create_splits_scenes
    version = next(v for v in ('v1.0-trainval', 'v1.0-mini', 'v1.0-test')
                   if os.path.isdir(os.path.join(dataroot, v)))
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    key = {'v1.0-mini': 'mini_' + split}.get(version, split)
    names = set(create_splits_scenes()[key])
    infos = []
    for sample in nusc.sample:
        scene = nusc.get('scene', sample['scene_token'])
        if scene['name'] not in names:
            continue
        cams = {}
        for cam in CAMS:
            sd = nusc.get('sample_data', sample['data'][cam])
            cs = nusc.get('calibrated_sensor', sd['calibrated_sensor_token'])
            pose = nusc.get('ego_pose', sd['ego_pose_token'])
            cams[cam] = {'data_path': os.path.join(dataroot, sd['filename']),
                         'sensor2ego_translation': cs['translation'],
                         'sensor2ego_rotation': cs['rotation'],
                         'ego2global_translation': pose['translation'],
                         'ego2global_rotation': pose['rotation'],
                         'cam_intrinsic': np.array(cs['camera_intrinsic'])}
        infos.append({'token': sample['token'], 'timestamp': sample['timestamp'],
                      'scene_token': sample['scene_token'], 'cams': cams})
    return sorted(infos, key=lambda e: e['timestamp'])


def windows(infos):
    """(current, [adj t-1, t-2, t-3]) infos of every kept index."""
    kept = [r for r in range(len(infos))
            if r + 6 < len(infos) and all(infos[r + k]['scene_token'] == infos[r]['scene_token']
                                          for k in (2, 4, 6))]
    data = [infos[r] for r in kept]
    out = []
    for i, cur in enumerate(data):
        adj = []
        for k in (1, 2, 3):
            a = data[max(i - k, 0)]
            adj.append(a if a['scene_token'] == cur['scene_token'] else cur)
        out.append((cur, adj))
    return out


# --------------------------------------------------------------------------------------------
# images and transforms (official-spec.md §8.3, §1.5)


def mmcv_imnormalize(img_rgb):
    """mmcv `imnormalize(img, mean, std, to_rgb=True)`, the calls it makes."""
    import cv2
    img = img_rgb.copy().astype(np.float32)
    mean = np.float64(MEAN.reshape(1, -1))
    stdinv = 1 / np.float64(STD.reshape(1, -1))
    cv2.cvtColor(img, cv2.COLOR_BGR2RGB, img)  # the image is RGB already: now B, G, R
    cv2.subtract(img, mean, img)
    cv2.multiply(img, stdinv, img)
    return img


def load_image(path, resize_dims, crop):
    import torch
    from PIL import Image
    img = Image.open(path)
    img = img.resize(resize_dims)
    img = img.crop(crop)
    img = img.rotate(0)
    return torch.tensor(mmcv_imnormalize(np.array(img))).float().permute(2, 0, 1).contiguous()


def sensor_transforms(cam_info):
    import torch
    from pyquaternion import Quaternion

    def rigid(rotation, translation):
        m = torch.zeros((4, 4))
        m[3, 3] = 1
        m[:3, :3] = torch.Tensor(Quaternion(*rotation).rotation_matrix)
        m[:3, -1] = torch.Tensor(translation)
        return m
    return (rigid(cam_info['sensor2ego_rotation'], cam_info['sensor2ego_translation']),
            rigid(cam_info['ego2global_rotation'], cam_info['ego2global_translation']))


def window_inputs(cur, adj):
    """The reference's inputs: images (1, F, N, 3, 256, 704) frames [t, t-1, t-2, t-3] and the
    float32 geometry (F, N, ...)."""
    import torch
    from PIL import Image
    frames = [cur] + adj
    imgs, intrins, post_rots, post_trans = [], [], [], []
    for cam in CAMS:
        info = cur['cams'][cam]
        W, H = Image.open(info['data_path']).size
        resize = float(FINAL_W) / float(W)
        resize_dims = (int(W * resize), int(H * resize))
        crop_h = int(resize_dims[1]) - FINAL_H
        crop = (0, crop_h, FINAL_W, crop_h + FINAL_H)
        post_rot = torch.eye(2) * resize
        post_tran = torch.zeros(2) - torch.Tensor(crop[:2])
        pr3, pt3 = torch.eye(3), torch.zeros(3)
        pr3[:2, :2], pt3[:2] = post_rot, post_tran
        intrins.append(torch.Tensor(info['cam_intrinsic']))
        post_rots.append(pr3)
        post_trans.append(pt3)
        imgs.append([load_image(f['cams'][cam]['data_path'], resize_dims, crop) for f in frames])
    F_, N = len(frames), len(CAMS)
    images = torch.stack([torch.stack([imgs[n][f] for n in range(N)]) for f in range(F_)])[None]
    pairs = [[sensor_transforms(f['cams'][cam]) for cam in CAMS] for f in frames]
    s2e = torch.stack([torch.stack([p[0] for p in row]) for row in pairs])  # (F, N, 4, 4) f32
    e2g = torch.stack([torch.stack([p[1] for p in row]) for row in pairs])
    # prepare_inputs: key ego = frame 0, camera 0; float64, then float32
    keyego2global = e2g[0, 0]
    global2keyego = torch.inverse(keyego2global.double())
    s2k = (global2keyego @ e2g.double() @ s2e.double()).float()
    curr2adj = []
    for f in range(F_ - 1):
        # `torch.inverse(ego2globals_adj @ sensor2egos_adj) @ ego2globals_curr @
        # sensor2egos_curr`, evaluated left to right as Python does
        s2g_adj = e2g[f + 1].double() @ s2e[f + 1].double()
        curr2adj.append((torch.inverse(s2g_adj) @ e2g[f].double() @ s2e[f].double()).float())
    curr2adj.append(torch.eye(4).expand(N, 4, 4))
    def rep(xs):  # the current frame's calibration, copied to every frame
        return torch.stack([torch.stack(xs)] * F_)
    return (images, rep(intrins), rep(post_rots), rep(post_trans), s2k, torch.stack(curr2adj),
            torch.eye(3))


# --------------------------------------------------------------------------------------------
# phases


def load_weights(work, weights):
    """The reference with the `.pth` of `--weights` loaded, in eval mode."""
    import torch
    m = load_reference(work)
    if weights == 'calibrated':
        sd = torch.load(os.path.join(work, 'forecastocc_calibrated.pth'), map_location='cpu')
        m.load_state_dict(sd['state_dict'])
    return m.eval()


def phase_calibrate(work, data, compat):
    """BatchNorm running statistics from the first val window with real past frames
    (training-mode forward, momentum None: the statistics of that one batch; dropout kept off),
    then the classifier bias centred on that window's logits -> forecastocc_calibrated.pth."""
    import torch
    from torch import nn
    m = load_reference(work)
    # the first window whose past frames are all real: at a scene start the past is the current
    # frame repeated, the stereo cost volume degenerates, and statistics taken there would give
    # its BatchNorms near-zero variances that blow up every real window
    wins = windows(build_infos(data, 'val'))
    cur, adj = next(((c, a) for c, a in wins if all(x is not c for x in a)), wins[0])
    inputs = window_inputs(cur, adj)
    bns = [mod for mod in m.modules() if isinstance(mod, nn.modules.batchnorm._BatchNorm)]
    m.train()
    for mod in m.modules():
        if isinstance(mod, nn.Dropout):
            mod.eval()
    for bn in bns:
        bn.reset_running_stats()
        bn.momentum = None
    t0 = time.time()
    with torch.no_grad():
        m(*inputs, lift_all=not compat)
    m.eval()
    untouched = [bn for bn in bns if int(bn.num_batches_tracked) == 0]
    for bn in bns:
        bn.momentum = 0.1
        bn.num_batches_tracked.fill_(1000)
    with torch.no_grad():
        logits, _, _ = m(*inputs, lift_all=not compat)
        mean = logits[1:].reshape(-1, logits.shape[-1]).mean(0)
        before = np.bincount(logits[1:].argmax(-1).reshape(-1).numpy(), minlength=len(mean))
        m.predicter[2].bias.sub_(mean)
        after = np.bincount((logits[1:] - mean).argmax(-1).reshape(-1).numpy(), minlength=len(mean))
    sd = m.state_dict()
    ckpt = {'meta': {'note': 'random weights, BatchNorm statistics and classifier bias '
                             'calibrated on the first val window with real past frames (official_pipeline_check.py)'},
            'state_dict': sd, 'optimizer': {'state': {}, 'param_groups': []}}
    torch.save(ckpt, os.path.join(work, 'forecastocc_calibrated.pth'))
    info = {'calibrate_s': time.time() - t0, 'window': cur['token'],
            'batchnorms': len(bns), 'batchnorms_not_reached': len(untouched),
            'argmax_class_share_before': (before / before.sum()).round(4).tolist(),
            'argmax_class_share_after': (after / after.sum()).round(4).tolist()}
    with open(os.path.join(work, 'calibrate.json'), 'w') as f:
        json.dump(info, f, indent=1)
    print(json.dumps(info), flush=True)


def phase_forward(work, data, compat, weights, noise_windows):
    import torch
    from fullsize_check import peak_rss_gib
    m = load_weights(work, weights)
    out = os.path.join(work, 'official')
    noisy_out = os.path.join(work, 'official_noise')
    for d in (out, noisy_out):
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
    times = []
    g = torch.Generator().manual_seed(0)
    for i, (cur, adj) in enumerate(windows(build_infos(data, 'val'))):
        t0 = time.time()
        inputs = window_inputs(cur, adj)
        with torch.no_grad():
            logits, _, _ = m(*inputs, lift_all=not compat)
        times.append(time.time() - t0)
        substituted = [a is cur for a in adj]
        save_argmax(os.path.join(out, cur['token'] + '.npz'), logits,
                    past_substituted=np.array(substituted))
        print(f'official pipeline {cur["token"]}: {times[-1]:.0f} s, past substituted '
              f'{substituted}', flush=True)
        if i < noise_windows:
            noisy = (inputs[0] + 1e-6 * torch.randn(inputs[0].shape, generator=g),) + inputs[1:]
            with torch.no_grad():
                logits, _, _ = m(*noisy, lift_all=not compat)
            save_argmax(os.path.join(noisy_out, cur['token'] + '.npz'), logits)
    with open(os.path.join(work, 'official.json'), 'w') as f:
        json.dump({'forward_s': times, 'peak_rss_gib': peak_rss_gib(), 'compat': compat,
                   'weights': weights}, f)


def self_agreement(ref_dir, noisy_dir):
    """The reference against itself on 1e-6 input noise: agreement per horizon over the noisy
    windows, and the median top-2 margin of the voxels that moved."""
    same, total, margins = np.zeros(3), np.zeros(3), []
    for path in sorted(glob.glob(os.path.join(noisy_dir, '*.npz'))):
        a = np.load(os.path.join(ref_dir, os.path.basename(path)))
        b = np.load(path)
        eq = (a['argmax'] == b['argmax']).reshape(3, -1)
        same += eq.sum(1)
        total += eq.shape[1]
        margins.extend(a['margin'].reshape(3, -1)[~eq].tolist())
    return {'windows': len(glob.glob(os.path.join(noisy_dir, '*.npz'))),
            'agreement_per_horizon': (same / np.maximum(total, 1)).tolist(),
            'disagreeing_margin_median': float(np.median(margins)) if margins else None}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--work', default=os.path.join(ROOT, 'target-model', 'official_pipeline_check'))
    p.add_argument('--compat', action='store_true', help='official-compat lifting (spec §1.7)')
    p.add_argument('--geometry', choices=['f32', 'f64'], default='f32',
                   help="predict's img_view_transformer.geometry (default: the preset's f32)")
    p.add_argument('--scenes', type=int, default=2)
    p.add_argument('--keyframes', type=int, default=10)
    p.add_argument('--bin-dir', default=None, help='folder holding forecastocc '
                   '(default: $CARGO_TARGET_DIR/release or target/release)')
    p.add_argument('--rig', choices=['realistic', 'level'], default='realistic',
                   help="synth's --rig (default realistic: pitch, roll, mounting deviations)")
    p.add_argument('--weights', choices=['calibrated', 'random'], default='calibrated',
                   help='random official-layout weights, or those with BatchNorm statistics and '
                        'classifier bias calibrated on the first val window with real past frames (default)')
    p.add_argument('--noise-windows', type=int, default=2,
                   help='windows on which the reference also runs on 1e-6 input noise')
    p.add_argument('--phase', choices=['all', 'forward', 'calibrate'], default='all')
    p.add_argument('--reuse-reference', action='store_true',
                   help='keep the official-pipeline arg-max of an earlier run (same weights, data)')
    args = p.parse_args()
    work = args.work
    os.makedirs(work, exist_ok=True)
    data = os.path.join(work, 'data' if args.rig == 'level' else 'data_' + args.rig)
    if args.phase == 'forward':
        return phase_forward(work, data, args.compat, args.weights, args.noise_windows)
    if args.phase == 'calibrate':
        return phase_calibrate(work, data, args.compat)
    bins = args.bin_dir or os.path.join(os.environ.get('CARGO_TARGET_DIR', os.path.join(ROOT, 'target')),
                                        'release')
    fo = os.path.join(bins, 'forecastocc')
    res = {'geometry': args.geometry, 'compat': args.compat, 'rig': args.rig,
           'weights': args.weights}
    if not os.path.isdir(os.path.join(data, 'v1.0-mini')):
        run([fo, 'synth', '--format', 'nuscenes', '--scenes', str(args.scenes), '--keyframes',
             str(args.keyframes), '--image-size', '1600x900', '--rig', args.rig, '--out', data])
    if not os.path.isfile(os.path.join(work, 'forecastocc_random.pth')):
        run([sys.executable, os.path.join(HERE, 'fullsize_predict_check.py'), '--phase', 'weights',
             '--work', work])
    pth = os.path.join(work, 'forecastocc_random.pth')
    if args.weights == 'calibrated':
        pth = os.path.join(work, 'forecastocc_calibrated.pth')
        # calibrated on this data: redone whenever the reference is
        if not (args.reuse_reference and os.path.isfile(pth)):
            run([sys.executable, os.path.abspath(__file__), '--phase', 'calibrate', '--work', work,
                 '--rig', args.rig] + (['--compat'] if args.compat else []))
        with open(os.path.join(work, 'calibrate.json')) as f:
            res['calibrate'] = json.load(f)
    tag = args.geometry + ('_compat' if args.compat else '') + '_' + args.rig + '_' + args.weights
    pred = os.path.join(work, 'pred_' + tag)
    shutil.rmtree(pred, ignore_errors=True)
    arch = ['--preset', 'official_nuscenes']
    if args.geometry == 'f64':
        with open(os.path.join(ROOT, 'configs', 'official_nuscenes.toml')) as f:
            text = f.read()
        assert 'geometry = "f32"' in text
        cfg = os.path.join(work, 'official_nuscenes_f64.toml')
        with open(cfg, 'w') as f:
            f.write(text.replace('geometry = "f32"', 'geometry = "f64"'))
        arch = ['--config', cfg]
    cmd = ['/usr/bin/time', '-v', fo, 'predict', '--weights', pth,
           *arch, '--data', data, '--out', pred, '--pngs', '0'] + (['--compat'] if args.compat else [])
    res['predict_wall_s'], res['predict_peak_rss_gib'] = run(cmd, os.path.join(work, 'predict.log'))
    if not (args.reuse_reference and os.path.isfile(os.path.join(work, 'official.json'))):
        run([sys.executable, os.path.abspath(__file__), '--phase', 'forward', '--work', work,
             '--rig', args.rig, '--weights', args.weights, '--noise-windows',
             str(args.noise_windows)] + (['--compat'] if args.compat else []))
    with open(os.path.join(work, 'official.json')) as f:
        res['official'] = json.load(f)
    res['argmax_agreement'], res['argmax_agreement_per_horizon'], rows = compare(
        os.path.join(work, 'official'), pred)
    res['windows'] = rows
    res['reference_self_agreement'] = self_agreement(os.path.join(work, 'official'),
                                                     os.path.join(work, 'official_noise'))
    res['pass'] = bool(rows) and min(res['argmax_agreement_per_horizon']) >= 0.9995
    name = 'result_' + tag + '.json'
    with open(os.path.join(work, name), 'w') as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))
    sys.exit(0 if res['pass'] else 1)


if __name__ == '__main__':
    main()
