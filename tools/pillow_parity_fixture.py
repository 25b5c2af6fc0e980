#!/usr/bin/env python3
"""Prints the Pillow reference values pinned in crates/occ-data/src/camera_input.rs
(`mod tests`, `pillow_*` tests): bicubic resize and NEAREST rotate of a deterministic RGB
pattern, as checksums.

    .venv/bin/python tools/pillow_parity_fixture.py

Pattern: pixel (x, y) channel c = (x*37 + y*91 + c*53 + (x*y) % 7) % 256.
Checksum: sum over the row-major RGB bytes b_i of (i + 1) * b_i, modulo 2**32.
"""
import PIL
from PIL import Image


def pattern(w, h):
    img = Image.new("RGB", (w, h))
    img.putdata([tuple((x * 37 + y * 91 + c * 53 + (x * y) % 7) % 256 for c in range(3))
                 for y in range(h) for x in range(w)])
    return img


def checksum(img):
    return sum((i + 1) * b for i, b in enumerate(img.tobytes())) % 2**32


def main():
    print("Pillow", PIL.__version__)
    src = pattern(23, 17)
    print("resize 23x17->10x7", checksum(src.resize((10, 7))), list(src.resize((10, 7)).tobytes()[:12]))
    print("resize 23x17->31x20", checksum(src.resize((31, 20))))
    print("resize 23x17->23x9", checksum(src.resize((23, 9))))
    big = pattern(1600, 900)
    print("resize 1600x900->704x396", checksum(big.resize((704, 396))))
    print("rotate 23x17 by 5.4", checksum(src.rotate(5.4)))
    print("rotate 23x17 by -3.7", checksum(src.rotate(-3.7)))
    print("crop 23x17 (-3,2,20,30)", checksum(src.crop((-3, 2, 20, 30))))


if __name__ == "__main__":
    main()
