"""The occupancy map as a PNG for the web page, and its placement in the map frame.

PNG (W3C Portable Network Graphics, 2nd ed.): the 8-byte signature, then chunks of
``length (4, big-endian) · type (4) · data · CRC-32 of type+data``; IHDR (width, height, bit
depth 8, colour type 2 = RGB), IDAT (zlib stream of rows, each row prefixed by filter byte 0),
IEND. The standard library's zlib is all it takes.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any

import numpy as np

__all__ = ["map_meta", "map_png", "map_rgb", "map_rgba"]

_FREE = (250, 250, 247)
_OCCUPIED = (38, 44, 56)
_UNKNOWN = (214, 218, 224)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data))
        + kind
        + data
        + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def map_rgb(data: np.ndarray) -> np.ndarray:
    """(H, W) int8 occupancy (-1 unknown, 0 free, 100 occupied; row 0 = lowest y) → (H, W, 3)
    uint8 colours in the same row order; values in between shade from free to occupied."""
    occ = np.asarray(data).astype(np.int16)
    t = np.clip(occ, 0, 100).astype(np.float64) / 100.0
    rgb = np.empty((*occ.shape, 3), dtype=np.uint8)
    for c in range(3):
        shade = _FREE[c] + (_OCCUPIED[c] - _FREE[c]) * t
        rgb[:, :, c] = np.where(occ < 0, _UNKNOWN[c], np.round(shade)).astype(np.uint8)
    return rgb


def map_rgba(data: np.ndarray) -> bytes:
    """The colours of :func:`map_rgb`, opaque RGBA bytes, row 0 = lowest y (foxglove.Grid)."""
    rgb = map_rgb(data)
    alpha = np.full((*rgb.shape[:2], 1), 255, dtype=np.uint8)
    return np.concatenate([rgb, alpha], axis=2).tobytes()


def map_png(data: np.ndarray) -> bytes:
    """The map as an RGB PNG, top row = highest y, as an image is drawn."""
    rgb = map_rgb(data)
    h, w = rgb.shape[:2]
    rows = np.flipud(rgb).reshape(h, w * 3)
    raw = np.concatenate([np.zeros((h, 1), dtype=np.uint8), rows], axis=1).tobytes()
    header = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(raw, 6))
        + _chunk(b"IEND", b"")
    )


def map_meta(grid: Any) -> dict[str, Any]:
    """Where the image lies: cell size (m), the outer corner of cell (0, 0) and the yaw."""
    data = np.asarray(grid.data)
    h, w = data.shape
    ox, oy, oyaw = (float(v) for v in grid.origin)
    rows, cols = np.nonzero(data >= 0)
    known = (  # the mapped part (cells not unknown), [col0, row0, col1, row1] (exclusive)
        [int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1]
        if rows.size
        else [0, 0, int(w), int(h)]
    )
    return {
        "known_cells": known,
        "width": int(w),
        "height": int(h),
        "resolution": float(grid.resolution),
        "origin": [ox, oy, oyaw],
        "source": str(getattr(grid, "source", "") or ""),
    }
