"""The synthetic world, written in the real formats (nuScenes v1.0 tables + samples + Occ3D
``gts/``): the same data the demo and the tests use."""

from ._native import write_nuscenes

__all__ = ["write_nuscenes"]
