#!/usr/bin/env python3
"""Exports the official nuScenes scene splits (nuscenes-devkit `nuscenes.utils.splits`) to
`crates/occ-data/data/splits/<split>.txt`, one scene name per line, in the devkit's list order.

    .venv/bin/python tools/export_nuscenes_splits.py

The Rust crate embeds these files with `include_str!` (crates/occ-data/src/nuscenes/splits.rs);
rerun this script only if the devkit's lists ever change. Spec: data-formats.md §1.6.
"""
from pathlib import Path

from nuscenes.utils import splits

OUT = Path(__file__).resolve().parent.parent / "crates" / "occ-data" / "data" / "splits"
EXPECTED = {"train": 700, "val": 150, "test": 150, "mini_train": 8, "mini_val": 2}


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    for name, count in EXPECTED.items():
        scenes = list(getattr(splits, name))
        assert len(scenes) == count, f"{name}: {len(scenes)} scenes, expected {count}"
        assert len(set(scenes)) == count, f"{name}: duplicate scene names"
        (OUT / f"{name}.txt").write_text("".join(s + "\n" for s in scenes))
        print(f"{name}: {count} scenes -> {OUT / (name + '.txt')}")


if __name__ == "__main__":
    main()
