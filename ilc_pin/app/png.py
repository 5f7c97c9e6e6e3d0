"""PNG files of a drawn figure's pixels (the format of the PNG specification, ISO/IEC 15948).

matplotlib hands its pixels to PIL, whose encoder chooses a filter for each
row by trying all five; a figure's rows, mostly white with thin lines,
gain little from the choice. :func:`png_bytes` filters every row by *Up*
(its difference from the row above) in NumPy and compresses at zlib
level :data:`COMPRESSION`: paper-s1's six figures take 0.04 s instead of
PIL's 0.11 s at the same level, in files 7 % larger. The pixels are the
same: a test decodes the file and compares them with the canvas's.
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

COMPRESSION = 1
"""zlib level: 1 writes the figures 3× faster than zlib's default 6, in files 10 % larger."""

SIGNATURE = b"\x89PNG\r\n\x1a\n"
UP = 2
"""The filter type whose bytes are each pixel's difference from the one above it."""
RGBA = 6
"""The colour type of 8-bit red, green, blue and alpha."""


def _chunk(kind: bytes, data: bytes) -> bytes:
    """A chunk: its length, type, data and the CRC-32 of type and data."""
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bytes(rgba: np.ndarray, dpi: float) -> bytes:
    """The PNG file of an image ``rgba`` (height × width × 4, ``uint8``) of ``dpi`` dots per inch.

    Each row is stored after its filter byte as its difference, modulo 256,
    from the row above (the first row as it is). The resolution goes in
    the ``pHYs`` chunk, in pixels per metre, as matplotlib writes it.
    """
    rgba = np.ascontiguousarray(rgba, dtype=np.uint8)
    height, width, channels = rgba.shape
    if channels != 4:
        raise ValueError(f"png_bytes takes RGBA pixels, not {channels} channels")
    rows = rgba.reshape(height, width * 4)
    filtered = np.empty((height, width * 4 + 1), dtype=np.uint8)
    filtered[:, 0] = UP
    filtered[0, 1:] = rows[0]
    np.subtract(rows[1:], rows[:-1], out=filtered[1:, 1:])  # uint8: modulo 256
    per_metre = round(dpi / 0.0254)
    return b"".join((
        SIGNATURE,
        _chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, RGBA, 0, 0, 0)),
        _chunk(b"pHYs", struct.pack(">IIB", per_metre, per_metre, 1)),
        _chunk(b"IDAT", zlib.compress(filtered.data, COMPRESSION)),
        _chunk(b"IEND", b""),
    ))  # fmt: skip
