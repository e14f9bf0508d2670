"""PGM (P5/P2, 8/16-bit) and 8-bit PNG decoding by hand: numpy and zlib only."""

from __future__ import annotations

import struct
import zlib

import numpy as np

from estimator.maps.grid import MapError

__all__ = ["MAX_MAP_CELLS", "decode_image"]

# A map bigger than this is refused before its pixels are read (1e8 cells = 100 MB as int8,
# a 500 m × 500 m building at 5 cm): it is far beyond any TurtleBot3 map.
MAX_MAP_CELLS = 100_000_000


def _check_size(width: int, height: int) -> None:
    if width <= 0 or height <= 0:
        raise MapError(f"image has no pixels ({width}×{height})")
    if width * height > MAX_MAP_CELLS:
        raise MapError(f"image {width}×{height} is too large (limit {MAX_MAP_CELLS} cells)")


def _decode_pnm(blob: bytes) -> tuple[np.ndarray, None]:
    """PGM P5 (binary, 8/16-bit big-endian) or P2 (ASCII) → (H, W) gray in [0, 1]."""
    magic = blob[:2]
    tokens: list[bytes] = []
    pos = 2
    # Header: magic, width, height, maxval, separated by whitespace and # comments.
    while len(tokens) < 3:
        while pos < len(blob) and blob[pos : pos + 1].isspace():
            pos += 1
        if pos < len(blob) and blob[pos : pos + 1] == b"#":
            end = blob.find(b"\n", pos)
            pos = len(blob) if end < 0 else end + 1
            continue
        start = pos
        while pos < len(blob) and not blob[pos : pos + 1].isspace() and blob[pos : pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise MapError("PGM header is truncated")
        tokens.append(blob[start:pos])
    try:
        width, height, maxval = (int(t) for t in tokens)
    except ValueError:
        raise MapError(f"PGM header is not numeric: {tokens!r}") from None
    _check_size(width, height)
    if not 0 < maxval < 65536:
        raise MapError(f"PGM maxval must be 1..65535, got {maxval}")
    n = width * height
    if magic == b"P5":
        pos += 1  # exactly one whitespace byte ends the header
        dtype = np.dtype(">u2") if maxval > 255 else np.dtype(np.uint8)
        need = n * dtype.itemsize
        if len(blob) - pos < need:
            raise MapError(f"PGM pixel data is truncated ({len(blob) - pos} of {need} bytes)")
        pixels = np.frombuffer(blob, dtype=dtype, count=n, offset=pos)
    else:
        try:
            values = np.array(blob[pos:].split(), dtype=np.int64)
        except ValueError:
            raise MapError("P2 PGM pixel data is not numeric") from None
        if values.size < n:
            raise MapError(f"PGM pixel data is truncated ({values.size} of {n} values)")
        pixels = values[:n]
    if pixels.max(initial=0) > maxval or pixels.min(initial=0) < 0:
        raise MapError("PGM pixel value outside 0..maxval")
    return pixels.reshape(height, width).astype(np.float64) / maxval, None


def _unfilter_png(raw: bytes, height: int, stride: int, bpp: int) -> np.ndarray:
    """Undo PNG per-row filters (None, Sub, Up, Average, Paeth) → (H, stride) uint8.

    None, Sub and Up are whole-row numpy operations; Average and Paeth depend on the byte just
    decoded to the left, so they run as a loop over plain Python ints (numpy scalars would be
    ten times slower: a 1000 × 1000 Paeth map is then well under a second)."""
    if len(raw) < height * (stride + 1):
        raise MapError("PNG image data is truncated")
    rows = np.frombuffer(raw, dtype=np.uint8, count=height * (stride + 1)).reshape(
        height, stride + 1
    )
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.uint8)
    for r in range(height):
        kind = int(rows[r, 0])
        line = rows[r, 1:]
        if kind == 0:
            cur = line
        elif kind == 1:  # Sub: a running sum in each of the bpp byte lanes
            cur = (
                (np.cumsum(line.reshape(-1, bpp), axis=0, dtype=np.int64) & 0xFF)
                .astype(np.uint8)
                .reshape(-1)
            )
        elif kind == 2:  # Up
            cur = line + prev  # uint8 arithmetic wraps modulo 256, as PNG's does
        elif kind in (3, 4):
            cur = np.frombuffer(
                _unfilter_left(kind, bytearray(line), prev.tobytes(), bpp), np.uint8
            )
        else:
            raise MapError(f"PNG row {r} has unknown filter type {kind}")
        out[r] = cur
        prev = out[r]
    return out


def _unfilter_left(kind: int, cur: bytearray, up: bytes, bpp: int) -> bytearray:
    """Average (3) or Paeth (4) on one row, in place (PNG specification, section 9)."""
    for i in range(len(cur)):
        a = cur[i - bpp] if i >= bpp else 0
        b = up[i]
        if kind == 3:
            pred = (a + b) >> 1
        else:
            c = up[i - bpp] if i >= bpp else 0
            p = a + b - c
            pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
            pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
        cur[i] = (cur[i] + pred) & 0xFF
    return cur


def _decode_png(blob: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """8-bit non-interlaced PNG (gray, gray+alpha, RGB, RGBA) → (gray in [0,1], alpha or None)."""
    pos, idat, header = 8, [], None
    while pos + 8 <= len(blob):
        (length,) = struct.unpack(">I", blob[pos : pos + 4])
        kind = blob[pos + 4 : pos + 8]
        chunk = blob[pos + 8 : pos + 8 + length]
        if len(chunk) != length:
            raise MapError("PNG chunk is truncated")
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", chunk[:13])
        elif kind == b"IDAT":
            idat.append(chunk)
        elif kind == b"IEND":
            break
        pos += 12 + length
    if header is None or not idat:
        raise MapError("PNG has no IHDR or IDAT chunk")
    width, height, depth, color, _, _, interlace = header
    _check_size(width, height)
    channels = {0: 1, 4: 2, 2: 3, 6: 4}.get(color)
    if depth != 8 or channels is None or interlace != 0:
        raise MapError(
            f"PNG must be 8-bit, non-interlaced gray/RGB(A) (depth {depth}, color {color})"
        )
    try:
        raw = zlib.decompressobj().decompress(b"".join(idat), height * (width * channels + 1) + 1)
    except zlib.error as exc:
        raise MapError(f"PNG image data does not decompress: {exc}") from exc
    pixels = _unfilter_png(raw, height, width * channels, channels).reshape(height, width, channels)
    pixels = pixels.astype(np.float64) / 255.0
    has_alpha = channels in (2, 4)
    color_part = pixels[..., : channels - 1] if has_alpha else pixels
    alpha = pixels[..., -1] if has_alpha else None
    return color_part.mean(axis=2), alpha


def decode_image(blob: bytes) -> tuple[np.ndarray, np.ndarray | None]:
    """Decode PGM or PNG bytes → (shade (H, W) float64 in [0, 1], alpha (H, W) or None); top row first.

    Any malformed input raises MapError.
    """
    try:
        if blob[:2] in (b"P5", b"P2"):
            return _decode_pnm(blob)
        if blob[:8] == b"\x89PNG\r\n\x1a\n":
            return _decode_png(blob)
    except MapError:
        raise
    except (ValueError, struct.error, IndexError, OverflowError, MemoryError) as exc:
        raise MapError(f"unreadable image: {exc}") from exc
    raise MapError("image is neither a PGM (P5/P2) nor a PNG file")
