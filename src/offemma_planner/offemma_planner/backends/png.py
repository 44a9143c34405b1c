"""A lossless PNG writer for the model image, three times cheaper than OpenCV's here.

An HTTP backend sends every frame's visual prompt as a PNG (the label colours must reach the
model unchanged). For a 1267x791 overlay OpenCV's encoder took about 165 ms of CPU on a
2-core machine, 90 ms of it in zlib's deflate even at level 1; ISA-L's deflate (the `isal`
package) writes the same kind of zlib stream in about 30 ms. The image is filtered with
PNG's "Up" filter on every row (each byte minus the byte above it), one numpy subtraction for
the whole image, which compresses about as well as libpng's per-row choice. Decoders see
an ordinary 8-bit RGB PNG.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np
from isal import isal_zlib

SIGNATURE = b'\x89PNG\r\n\x1a\n'
FILTER_UP = 2
#: ISA-L's levels are 0-3; 1 gave the size of zlib's level 1 at a third of its time.
DEFAULT_LEVEL = 1


def _chunk(kind: bytes, data: bytes) -> bytes:
    """length, type, data, CRC-32 of type and data (PNG spec, section 5.3)."""
    crc = zlib.crc32(data, zlib.crc32(kind))
    return struct.pack('>I', len(data)) + kind + data + struct.pack('>I', crc)


def up_filtered(rgb: np.ndarray) -> np.ndarray:
    """The scanlines PNG deflates: each row led by its filter type byte (Up), then every
    byte minus the one above it, modulo 256 (the row above the first one counts as zeros)."""
    height = rgb.shape[0]
    rows = rgb.reshape(height, -1)
    filtered = np.empty((height, rows.shape[1] + 1), dtype=np.uint8)
    filtered[:, 0] = FILTER_UP
    filtered[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])  # uint8 wraps: modulo 256
    return filtered


def encode_png(rgb: np.ndarray, level: int = DEFAULT_LEVEL) -> bytes:
    """The PNG file of an HxWx3 uint8 RGB array (8 bits per sample, no interlacing)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0:
        raise ValueError(f'encode_png takes a non-empty HxWx3 uint8 RGB array, got '
                         f'{rgb.dtype} {rgb.shape}')
    height, width = rgb.shape[:2]
    header = struct.pack('>IIBBBBB', width, height, 8, 2, 0, 0, 0)  # 8-bit truecolour
    pixels = isal_zlib.compress(up_filtered(np.ascontiguousarray(rgb)).data, level)
    return SIGNATURE + _chunk(b'IHDR', header) + _chunk(b'IDAT', pixels) + _chunk(b'IEND', b'')


__all__ = ['encode_png', 'up_filtered']
