"""`forecastocc predict` against an independent rebuild of the official test pipeline, from the
image files: the arg-max of both must agree on >= 99.9 % of the voxels.

    TORCH=1 bash tools/setup_venv.sh                 # once: torch (CPU), nuscenes-devkit, opencv
    cargo build --release -p occ-cli                 # forecastocc
    .venv/bin/python tools/parity/official_pipeline_check.py [--work DIR] [--compat]
        [--geometry f32|f64] [--scenes 2] [--keyframes 10]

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

Steps, one process at a time (the reference forward peaks at ~18 GiB, predict at ~3 GiB):
1. `forecastocc synth --image-size 1600x900` (default 2 scenes x 10 keyframes: the val
   scene's windows include ones whose past frames are all real, not substituted).
2. the random weights as an mmcv `.pth` (fullsize_predict_check.py's `weights` phase).
3. `forecastocc predict --weights ... --preset official_nuscenes` (`--compat`: the official
   horizon lifting), and `--config` a copy of the preset with `geometry = "f64"` when asked.
4. this pipeline + the reference on every val window -> arg-max; agreement per horizon ->
   `result.json`.
"""

import argparse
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
        s2g_curr = e2g[f].double() @ s2e[f].double()
        s2g_adj = e2g[f + 1].double() @ s2e[f + 1].double()
        curr2adj.append((torch.inverse(s2g_adj) @ s2g_curr).float())
    curr2adj.append(torch.eye(4).expand(N, 4, 4))
    def rep(xs):  # the current frame's calibration, copied to every frame
        return torch.stack([torch.stack(xs)] * F_)
    return (images, rep(intrins), rep(post_rots), rep(post_trans), s2k, torch.stack(curr2adj),
            torch.eye(3))


# --------------------------------------------------------------------------------------------
# phases


def phase_forward(work, data, compat):
    import torch
    from fullsize_check import peak_rss_gib
    m = load_reference(work)
    out = os.path.join(work, 'official')
    os.makedirs(out, exist_ok=True)
    times = []
    for cur, adj in windows(build_infos(data, 'val')):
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
    with open(os.path.join(work, 'official.json'), 'w') as f:
        json.dump({'forward_s': times, 'peak_rss_gib': peak_rss_gib(), 'compat': compat}, f)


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
    p.add_argument('--phase', choices=['all', 'forward'], default='all')
    p.add_argument('--reuse-reference', action='store_true',
                   help='keep the official-pipeline arg-max of an earlier run (same weights, data)')
    args = p.parse_args()
    work = args.work
    os.makedirs(work, exist_ok=True)
    data = os.path.join(work, 'data')
    if args.phase == 'forward':
        return phase_forward(work, data, args.compat)
    bins = args.bin_dir or os.path.join(os.environ.get('CARGO_TARGET_DIR', os.path.join(ROOT, 'target')),
                                        'release')
    fo = os.path.join(bins, 'forecastocc')
    res = {'geometry': args.geometry, 'compat': args.compat}
    if not os.path.isdir(os.path.join(data, 'v1.0-mini')):
        run([fo, 'synth', '--format', 'nuscenes', '--scenes', str(args.scenes), '--keyframes',
             str(args.keyframes), '--image-size', '1600x900', '--out', data])
    if not os.path.isfile(os.path.join(work, 'forecastocc_random.pth')):
        run([sys.executable, os.path.join(HERE, 'fullsize_predict_check.py'), '--phase', 'weights',
             '--work', work])
    pred = os.path.join(work, 'pred_' + args.geometry + ('_compat' if args.compat else ''))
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
    cmd = ['/usr/bin/time', '-v', fo, 'predict', '--weights', os.path.join(work, 'forecastocc_random.pth'),
           *arch, '--data', data, '--out', pred, '--pngs', '0'] + (['--compat'] if args.compat else [])
    res['predict_wall_s'], res['predict_peak_rss_gib'] = run(cmd, os.path.join(work, 'predict.log'))
    if not (args.reuse_reference and os.path.isfile(os.path.join(work, 'official.json'))):
        run([sys.executable, os.path.abspath(__file__), '--phase', 'forward', '--work', work]
            + (['--compat'] if args.compat else []))
    with open(os.path.join(work, 'official.json')) as f:
        res['official'] = json.load(f)
    res['argmax_agreement'], res['argmax_agreement_per_horizon'], rows = compare(
        os.path.join(work, 'official'), pred)
    res['windows'] = rows
    res['pass'] = bool(rows) and res['argmax_agreement'] >= 0.999
    name = 'result_' + args.geometry + ('_compat' if args.compat else '') + '.json'
    with open(os.path.join(work, name), 'w') as f:
        json.dump(res, f, indent=1)
    print(json.dumps(res, indent=1))
    sys.exit(0 if res['pass'] else 1)


if __name__ == '__main__':
    main()
