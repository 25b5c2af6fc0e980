"""Writes the odd-image fixtures of crates/occ-data/tests/fixtures/images/ and pillow.json beside
them: for each file, the mode Pillow opens it in and either the RGB bytes Pillow gives
(`Image.open(f).convert('RGB')`, as a checksum) or `refuse` with the reason we refuse it for.
The Rust test `odd_images_decode_as_pillow_does_or_are_refused` (occ-data decode.rs) reads it.

    .venv/bin/python tools/parity/image_fixtures.py

Accepted, and decoded to Pillow's RGB:
- 8-bit grayscale JPEG and PNG (`L`), grayscale with alpha (`LA`), RGBA and palette PNGs: the
  RGB conversion is exact (grey replicated, alpha dropped, palette looked up);
- a progressive JPEG: the same coefficients as a baseline one, so the same pixels;
- a JPEG with EXIF orientation 6 (rotate 90): Pillow's `Image.open` ignores the tag (only
  `ImageOps.exif_transpose` applies it), so the stored pixels, at the stored size, are what
  the official pipeline sees.
Refused, with the reason:
- 16-bit PNGs (grey and RGB): Pillow reads 16-bit RGB by its high bytes and 16-bit grey as `I;16`,
  which `convert('RGB')` clips at 255: neither is a faithful 8-bit image;
- CMYK JPEG: Pillow converts CMYK with a naive formula, not a colour-managed one, and the
  official pipeline never sees one (nuScenes and KITTI cameras are RGB).
Checksum: sum over the row-major RGB bytes b_i of (i + 1) * b_i, modulo 2**32.
"""
import json
import os
import struct
import zlib

import numpy as np
from PIL import Image

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
OUT = os.path.join(ROOT, 'crates', 'occ-data', 'tests', 'fixtures', 'images')
W, H = 48, 32


def pattern(rng):
    y, x = np.mgrid[0:H, 0:W]
    base = np.stack([(x * 5 + y) % 256, (x + y * 7) % 256,
                     128 + 60 * np.sin(x / 5.0) * np.cos(y / 4.0)], -1)
    return np.clip(base + rng.normal(0, 2.5, base.shape), 0, 255).round().astype(np.uint8)


def png16(path, array):
    """A 16-bit PNG (grey if 2-D, RGB if 3-D), written by hand: Pillow writes no 16-bit RGB."""
    h, w = array.shape[:2]
    colour = 0 if array.ndim == 2 else 2
    raw = b''.join(b'\x00' + array[r].astype('>u2').tobytes() for r in range(h))

    def chunk(kind, data):
        return (struct.pack('>I', len(data)) + kind + data
                + struct.pack('>I', zlib.crc32(kind + data) & 0xFFFFFFFF))

    with open(path, 'wb') as f:
        f.write(b'\x89PNG\r\n\x1a\n')
        f.write(chunk(b'IHDR', struct.pack('>IIBBBBB', w, h, 16, colour, 0, 0, 0)))
        f.write(chunk(b'IDAT', zlib.compress(raw, 9)))
        f.write(chunk(b'IEND', b''))


def checksum(img):
    b = np.asarray(img.convert('RGB')).tobytes()
    return sum((i + 1) * v for i, v in enumerate(b)) % 2**32, list(b[:6])


def main():
    rng = np.random.default_rng(7)
    rgb = pattern(rng)
    grey = rgb[..., 0]
    os.makedirs(OUT, exist_ok=True)
    p = lambda name: os.path.join(OUT, name)
    Image.fromarray(grey, 'L').save(p('grey.jpg'), quality=90)
    Image.fromarray(grey, 'L').save(p('grey.png'))
    Image.fromarray(np.dstack([grey, rgb[..., 1]]), 'LA').save(p('grey_alpha.png'))
    Image.fromarray(np.dstack([rgb, rgb[..., :1]]), 'RGBA').save(p('rgba.png'))
    Image.fromarray(rgb).quantize(16).save(p('palette.png'))
    Image.fromarray(rgb).save(p('progressive.jpg'), quality=90, progressive=True)
    exif = Image.Exif()
    exif[0x0112] = 6  # Orientation: rotate 90 CW to view
    Image.fromarray(rgb).save(p('exif_rotated.jpg'), quality=90, exif=exif.tobytes())
    Image.fromarray(rgb).convert('CMYK').save(p('cmyk.jpg'), quality=90)
    # at the corruption table's camera size (crates/occ-cli/tests/corruptions.rs), so that the
    # colour layout, not the size, is what a loader refuses
    Image.fromarray(np.resize(rgb, (36, 64, 3))).convert('CMYK').save(p('cmyk_64x36.jpg'),
                                                                     quality=90)
    png16(p('grey16.png'), grey.astype(np.uint16) * 257 + 3)
    png16(p('rgb16.png'), rgb.astype(np.uint16) * 257 + 3)

    refuse = {
        'grey16.png': '16-bit',
        'rgb16.png': '16-bit',
        'cmyk.jpg': 'CMYK',
        'cmyk_64x36.jpg': 'CMYK',
    }
    manifest = {}
    for name in sorted(os.listdir(OUT)):
        if name == 'pillow.json':
            continue
        img = Image.open(p(name))
        entry = {'pillow_mode': img.mode, 'size': list(img.size)}
        if name in refuse:
            entry['refuse'] = refuse[name]
        else:
            entry['checksum'], entry['first'] = checksum(img)
        manifest[name] = entry
    with open(p('pillow.json'), 'w') as f:
        json.dump({'pillow': Image.__version__ if hasattr(Image, '__version__') else
                   __import__('PIL').__version__, 'files': manifest}, f, indent=1, sort_keys=True)
        f.write('\n')
    print(json.dumps(manifest, indent=1))


if __name__ == '__main__':
    main()
