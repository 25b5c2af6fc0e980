"""Writes crates/occ-data/tests/fixtures/jpeg/noisy.jpg and prints what Pillow decodes it to, as
the checksum pinned in crates/occ-data/src/camera_input/decode.rs
(`a_noisy_jpeg_decodes_as_pillow_does`).

    .venv/bin/python tools/parity/jpeg_fixture.py

A 128x72 pattern with N(0, 2.5) noise (the realistic rig's sensor noise), saved by Pillow at
quality 90 with its default 4:2:0 chroma subsampling. Smooth images decode the same in most
decoders; on noisy ones the IDCT and chroma-upsampling rounding shows: zune-jpeg 0.5.15 differs
from Pillow's libjpeg-turbo on 27 % of the values (up to 7 grey levels), 0.5.19 on none.
Checksum: sum over the row-major RGB bytes b_i of (i + 1) * b_i, modulo 2**32.
"""
import os

import numpy as np
from PIL import Image

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
OUT = os.path.join(ROOT, 'crates', 'occ-data', 'tests', 'fixtures', 'jpeg', 'noisy.jpg')


def main():
    rng = np.random.default_rng(0)
    h, w = 72, 128
    y, x = np.mgrid[0:h, 0:w]
    base = np.stack([(x * 2 + y) % 256, (x + y * 3) % 256,
                     128 + 60 * np.sin(x / 7.0) * np.cos(y / 5.0)], -1)
    img = np.clip(base + rng.normal(0, 2.5, base.shape), 0, 255).round().astype(np.uint8)
    os.makedirs(os.path.dirname(OUT), exist_ok=True)
    Image.fromarray(img).save(OUT, quality=90)
    b = np.asarray(Image.open(OUT).convert('RGB')).tobytes()
    print('Pillow', Image.__version__ if hasattr(Image, '__version__') else '')
    print('checksum', sum((i + 1) * v for i, v in enumerate(b)) % 2**32, 'first', list(b[:12]))


if __name__ == '__main__':
    main()
