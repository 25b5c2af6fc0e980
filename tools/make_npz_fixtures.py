#!/usr/bin/env python3
"""Writes the tiny .npy/.npz fixtures read by crates/occ-data/tests/npz_numpy_compat.rs.

Every value follows a formula that the Rust test recomputes, so no expected-values file is
needed. Run from the repository root:

    .venv/bin/python tools/make_npz_fixtures.py

Spec: shared/spec/data-formats.md §2.2 (labels.npz) and §4 (.npy/.npz internals).
"""

import pathlib
import struct
import sys
import zipfile

import numpy as np

OUT = pathlib.Path(__file__).resolve().parent.parent / "crates/occ-data/tests/fixtures/npz"


def small(shape, dtype, modulo):
    """C-order arange modulo `modulo`, cast to `dtype`."""
    n = int(np.prod(shape))
    return (np.arange(n) % modulo).reshape(shape).astype(dtype)


def occ3d_like():
    """A full-size (200, 200, 16) Occ3D labels triple that deflates to a few KB."""
    i, j, k = np.meshgrid(np.arange(200), np.arange(200), np.arange(16), indexing="ij")
    sem = np.full((200, 200, 16), 17, dtype=np.uint8)
    sem[k == 0] = 11
    sem[(i >= 10) & (i < 20) & (j >= 30) & (j < 40) & (k >= 1) & (k < 4)] = 4
    sem[(i == 199) & (j == 0)] = 0
    mask_lidar = (k < 8).astype(np.uint8)
    mask_camera = ((k < 8) & (i >= 100)).astype(np.uint8)
    return sem, mask_lidar, mask_camera


def main():
    OUT.mkdir(parents=True, exist_ok=True)

    # np.savez: ZIP_STORED. Keywords first, then the positional array as arr_0.
    np.savez(
        OUT / "stored.npz",
        small((3, 4, 2), np.float32, 7) * np.float32(0.5),
        semantics=small((4, 3, 2), np.uint8, 18),
        mask=small((4, 3, 2), np.uint8, 3) == 1,
    )

    # np.savez_compressed: ZIP_DEFLATED.
    np.savez_compressed(
        OUT / "compressed.npz",
        semantics=small((4, 3, 2), np.uint8, 18),
        mask=small((4, 3, 2), np.uint8, 3) == 1,
        depth=small((5,), np.float32, 5) * np.float32(-1.25),
        raw=small((2, 3), np.uint16, 6) * np.uint16(10000),
    )

    # Every supported dtype, keyword names = dtype names.
    np.savez(
        OUT / "dtypes.npz",
        int8=small((6,), np.int8, 256) - np.int8(3),
        int16=small((3,), np.int16, 5) - np.int16(2),
        int32=small((2, 2), np.int32, 9) * np.int32(-100000),
        int64=small((3,), np.int64, 7) * np.int64(-(2**40)),
        uint32=small((3,), np.uint32, 5) * np.uint32(1_000_000_000),
        uint64=small((2,), np.uint64, 2) * np.uint64(2**63),
        float64=small((4,), np.float64, 4) / np.float64(3.0),
    )

    # The submission format of the Occ3D challenge: one positional array.
    np.savez_compressed(OUT / "submission_arr_0.npz", small((4, 3, 2), np.uint8, 18))

    # Full-size Occ3D-style labels: uint8 masks as in the real file, and a bool-mask resave.
    sem, mask_lidar, mask_camera = occ3d_like()
    np.savez_compressed(
        OUT / "occ3d_labels.npz", semantics=sem, mask_lidar=mask_lidar, mask_camera=mask_camera
    )
    np.savez_compressed(
        OUT / "occ3d_labels_bool_masks.npz",
        semantics=sem,
        mask_lidar=mask_lidar.astype(bool),
        mask_camera=mask_camera.astype(bool),
    )

    # Lone .npy files.
    np.save(OUT / "float32.npy", small((2, 3), np.float32, 6) * np.float32(0.25) - np.float32(1))
    np.save(OUT / "uint16.npy", small((7,), np.uint16, 7) * np.uint16(9000))
    np.save(OUT / "bool.npy", small((2, 5), np.uint8, 2) == 0)
    np.save(OUT / "scalar_f8.npy", np.float64(3.5))
    np.save(OUT / "big_endian_u2.npy", (small((2, 3), np.uint16, 6) * np.uint16(300)).astype(">u2"))
    np.save(OUT / "big_endian_f8.npy", (small((3,), np.float64, 3) - 1.5).astype(">f8"))
    fortran = np.asfortranarray(small((2, 3, 4), np.int32, 24))
    assert fortran.flags.f_contiguous and not fortran.flags.c_contiguous
    np.save(OUT / "fortran_i4.npy", fortran)
    for major in (2, 3):
        with open(OUT / f"v{major}_header_i2.npy", "wb") as f:
            np.lib.format.write_array(f, small((3, 2), np.int16, 6) - 3, version=(major, 0))

    # Record what the container looks like (Zip64 local headers, data-formats.md §4.2).
    with open(OUT / "stored.npz", "rb") as f:
        local = f.read(30)
    _, version_needed, _, method, _, _, _, csize, usize_ = struct.unpack("<IHHHHHIII", local[:26])
    print(f"stored.npz first local header: version needed {version_needed}, method {method}, "
          f"sizes 0x{csize:08x}/0x{usize_:08x}")
    with zipfile.ZipFile(OUT / "compressed.npz") as z:
        print("compressed.npz methods:", [i.compress_type for i in z.infolist()])

    (OUT / "README.md").write_text(
        "Written by `tools/make_npz_fixtures.py` with numpy "
        f"{np.__version__} on Python {sys.version.split()[0]} "
        "(`.venv/bin/python tools/make_npz_fixtures.py`); values are formulas recomputed by "
        "`crates/occ-data/tests/npz_numpy_compat.rs`.\n"
    )
    total = sum(p.stat().st_size for p in OUT.iterdir())
    print(f"wrote {len(list(OUT.iterdir()))} files, {total} bytes, into {OUT}")


if __name__ == "__main__":
    main()
