"""Helpers for the lidar codec and driver tests (LDS-01, LDS-02)."""

from __future__ import annotations

from typing import TypeVar

from drivers.serial_lidar import LidarCodec

P = TypeVar("P")


def decode_all(codec: LidarCodec[P], data: bytes, chunk: int | None = None) -> list[P]:
    """Feed ``data`` whole (or in ``chunk``-byte pieces) and collect every decoded unit."""
    out: list[P] = []
    step = chunk or max(len(data), 1)
    for i in range(0, len(data), step):
        codec.feed(data[i : i + step])
        out += list(codec)
    return out
