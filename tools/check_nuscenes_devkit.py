#!/usr/bin/env python3
"""Loads a (synthetic) nuScenes + Occ3D dataset with the official nuscenes-devkit and walks it.

    .venv/bin/python tools/check_nuscenes_devkit.py DATAROOT [--version v1.0-mini]

For every scene it follows first_sample_token -> next, and for every sample it reads each of the
six cameras and LIDAR_TOP through the devkit (`get_sample_data`, `LidarPointCloud.from_file`),
checks the image size against the sample_data record, and loads the Occ3D labels.npz with numpy
(uint8 (200,200,16) arrays, mask_camera a subset of mask_lidar). Exits non-zero on any problem.
"""
import argparse
import os
import sys

import numpy as np
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.splits import create_splits_scenes
from PIL import Image

CAMS = ["CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataroot")
    ap.add_argument("--version", default=None, help="default: the first v1.0-* folder found")
    args = ap.parse_args()
    version = args.version
    if version is None:
        found = [v for v in ("v1.0-trainval", "v1.0-mini", "v1.0-test") if os.path.isdir(os.path.join(args.dataroot, v))]
        if not found:
            print(f"no v1.0-* folder in {args.dataroot}", file=sys.stderr)
            return 1
        version = found[0]
    nusc = NuScenes(version=version, dataroot=args.dataroot, verbose=True)
    splits = create_splits_scenes()
    problems = []
    n_samples = n_images = n_points = n_labels = 0
    for scene in nusc.scene:
        split = [k for k, names in splits.items() if scene["name"] in names]
        token = scene["first_sample_token"]
        count = 0
        while token:
            sample = nusc.get("sample", token)
            count += 1
            n_samples += 1
            for cam in CAMS:
                path, _, K = nusc.get_sample_data(sample["data"][cam])
                sd = nusc.get("sample_data", sample["data"][cam])
                with Image.open(path) as im:
                    if im.size != (sd["width"], sd["height"]):
                        problems.append(f"{path}: size {im.size} != sample_data {(sd['width'], sd['height'])}")
                if K is None or np.asarray(K).shape != (3, 3):
                    problems.append(f"{cam} of {token}: no 3x3 intrinsic")
                n_images += 1
            lidar_path, _, _ = nusc.get_sample_data(sample["data"]["LIDAR_TOP"])
            pc = LidarPointCloud.from_file(lidar_path)
            n_points += pc.points.shape[1]
            labels = os.path.join(args.dataroot, "gts", scene["name"], token, "labels.npz")
            with np.load(labels) as z:
                for key in ("semantics", "mask_lidar", "mask_camera"):
                    a = z[key]
                    if a.shape != (200, 200, 16) or a.dtype != np.uint8:
                        problems.append(f"{labels}: {key} {a.dtype} {a.shape}")
                if z["semantics"].max() > 17:
                    problems.append(f"{labels}: semantics > 17")
                cam, lid = z["mask_camera"].astype(bool), z["mask_lidar"].astype(bool)
                if (cam & ~lid).any():
                    problems.append(f"{labels}: mask_camera not a subset of mask_lidar")
            n_labels += 1
            token = sample["next"]
        if count != scene["nbr_samples"]:
            problems.append(f"{scene['name']}: {count} samples, nbr_samples {scene['nbr_samples']}")
        print(f"{scene['name']}: {count} samples, official splits {split}")
    print(f"devkit {version}: {len(nusc.scene)} scenes, {n_samples} samples, {n_images} images, "
          f"{n_points} lidar points, {n_labels} labels.npz")
    for p in problems:
        print("PROBLEM:", p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
