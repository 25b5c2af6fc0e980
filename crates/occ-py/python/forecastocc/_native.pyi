"""Type stubs of the Rust extension module (crates/occ-py/src/lib.rs)."""

from os import PathLike
from pathlib import Path
from typing import Any, Optional, Union

import numpy as np
import numpy.typing as npt

_Path = Union[str, PathLike[str]]

CAMS: list[str]
"""The six cameras in the model's order (CAM_FRONT_LEFT, CAM_FRONT, ...)."""

class Model:
    """A ForecastOcc model with its weights, on the CPU."""

    @staticmethod
    def load(
        path: _Path,
        preset: Optional[str] = None,
        config: Optional[_Path] = None,
        device: str = "cpu",
        use_ema: bool = True,
    ) -> "Model":
        """Loads a training checkpoint / run folder, a burnpack file or a PyTorch .pth
        (recognised by content); burnpack and .pth need ``preset`` or ``config``. ``use_ema``
        picks a training checkpoint's EMA weights; a .pth holds one set of weights."""
    @property
    def image_size(self) -> tuple[int, int]:
        """Network input ``(h, w)``."""
    @property
    def num_context(self) -> int: ...
    @property
    def cams(self) -> list[int]:
        """Indices into ``CAMS`` of the cameras the model sees."""
    @property
    def used_ema(self) -> bool: ...
    @property
    def weights_format(self) -> str:
        """``checkpoint``, ``burnpack`` or ``pth``."""
    def forecast(
        self,
        imgs: npt.NDArray[np.float32],
        sensor2egos: npt.NDArray[np.float32],
        ego2globals: npt.NDArray[np.float32],
        intrins: npt.NDArray[np.float32],
        post_rots: npt.NDArray[np.float32],
        post_trans: npt.NDArray[np.float32],
        copy_current: bool = False,
        compat: bool = False,
    ) -> npt.NDArray[np.uint8]:
        """uint8 ``(3, 200, 200, 16)`` classes for +1/+2/+3 s. ``imgs`` camera-major
        ``(6*F, 3, h, w)`` normalised (official BGR quirk); ``sensor2egos``/``ego2globals``
        ``(F*6, 4, 4)``, ``intrins``/``post_rots`` ``(F*6, 3, 3)``, ``post_trans``
        ``(F*6, 3)`` frame-major; ``NuScenes.window_inputs`` returns exactly these."""

class NuScenes:
    """A nuScenes-layout dataset root."""

    def __init__(self, root: _Path, version: Optional[str] = None) -> None: ...
    @property
    def root(self) -> Path: ...
    def windows(self, split: str = "val") -> list[dict[str, Any]]:
        """The official forecasting windows: ``scene``, ``current``, ``past``, ``future``
        (sample tokens), ``current_gt``, ``future_gt`` (paths under ``gts/``)."""
    def window_inputs(
        self, index: int, split: str = "val", image_size: tuple[int, int] = (256, 704)
    ) -> dict[str, npt.NDArray[np.float32]]:
        """The official test-pipeline inputs of a window (the keywords of ``Model.forecast``)."""

class Evaluator:
    """Accumulates one convention's dataset-level confusion over samples."""

    def __init__(self, convention: str = "official") -> None: ...
    def add(
        self,
        pred: npt.NDArray[np.uint8],
        gt: npt.NDArray[np.uint8],
        mask: Optional[npt.NDArray[np.uint8]] = None,
    ) -> None: ...
    def result(self) -> dict[str, float]:
        """The keys of metrics.json (``+1s_miou``, ``+1s_iou_car``, ...) for the horizons the
        samples held, and ``samples``."""

def read_occ3d(path: _Path) -> dict[str, npt.NDArray[np.uint8]]:
    """``semantics``, ``mask_lidar``, ``mask_camera`` of an Occ3D labels.npz, (200, 200, 16)."""

def read_semantickitti_voxels(
    path: _Path, frame: Optional[int] = None
) -> dict[str, npt.NDArray[Any]]:
    """One SemanticKITTI voxel frame, (256, 256, 32) each: ``occupancy`` (uint8, the .bin input)
    and, where the files exist, ``labels`` (uint16 raw ids), ``invalid``, ``occluded`` (uint8)
    and ``ssc`` (uint8 classes 0..19, 255 = invalid; the evaluation target). ``path`` is a
    ``voxels/`` folder with ``frame``, or a frame file such as ``000005.bin``."""

def write_nuscenes(
    out: _Path,
    scenes: int = 2,
    keyframes: int = 12,
    seed: int = 0,
    image_size: tuple[int, int] = (400, 225),
) -> int: ...
def presets() -> list[str]: ...
def class_names() -> list[str]: ...
