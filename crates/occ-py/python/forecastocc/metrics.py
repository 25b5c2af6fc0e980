"""The official metrics (data-formats.md §2.5, §2.6), as `forecastocc eval` computes them.

``convention="official"`` is ForecastOcc's: the full 200x200x16 volume, no mask, mIoU the plain
mean over classes 0..16 with absent classes counting 0. ``convention="occ3d"`` is Occ3D's:
``mask_camera`` voxels only, nanmean over the classes present. Both accumulate one confusion
over the whole dataset (use ``Evaluator`` for more than one sample); a mean of per-sample
scores is a different number.
"""

from ._native import Evaluator

__all__ = ["Evaluator", "evaluate"]


def evaluate(pred, gt, mask=None, convention="official"):
    """Scores one sample (or a stack already summed by the caller): ``pred`` and ``gt`` uint8
    ``(3, 200, 200, 16)`` or ``(200, 200, 16)``; returns a dict with the keys of metrics.json
    (``+1s_miou``, ``+1s_iou``, ``+1s_iou_car``, ... in %)."""
    ev = Evaluator(convention)
    ev.add(pred, gt, mask)
    return ev.result()
