"""forecastocc: vision-based semantic occupancy forecasting, from Rust.

Five lines from a dataset to a forecast and its score::

    import forecastocc as fo
    model = fo.Model.load("runs/forecastocc")            # or official.pth, preset="official_nuscenes"
    ds = fo.NuScenes("data/nuscenes")
    occ = model.forecast(**ds.window_inputs(0, split="val", image_size=model.image_size))
    print(fo.metrics.evaluate(occ, fo.read_future_gt(ds, 0, split="val")))

Arrays are numpy; occupancy is uint8 ``(3, 200, 200, 16)`` (+1/+2/+3 s) in Occ3D ``[x, y, z]``
order with classes ``class_names()`` (17 = free). Errors are ``RuntimeError`` / ``ValueError``
carrying the Rust message, which names the file and the problem.
"""

from . import metrics, synth
from ._native import (
    CAMS,
    Model,
    NuScenes,
    class_names,
    presets,
    read_occ3d,
    read_semantickitti_voxels,
)

__all__ = [
    "CAMS",
    "Model",
    "NuScenes",
    "class_names",
    "metrics",
    "presets",
    "read_future_gt",
    "read_occ3d",
    "read_semantickitti_voxels",
    "synth",
]


def read_future_gt(dataset, index, split="val", key="semantics"):
    """The +1/+2/+3 s targets of window ``index`` of ``split``: uint8 ``(3, 200, 200, 16)``
    (``key="mask_camera"`` for the masks the occ3d convention needs)."""
    import os

    import numpy as np

    window = dataset.windows(split)[index]
    root = str(dataset.root)
    return np.stack([read_occ3d(os.path.join(root, p))[key] for p in window["future_gt"]])
