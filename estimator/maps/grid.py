"""Occupancy grids (location-based maps) and landmark lists (feature-based maps)."""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "FeatureMap", "MapError", "OccupancyGrid"]

FREE = 0
OCCUPIED = 100
UNKNOWN = -1


class MapError(ValueError):
    """A map file is missing, malformed, unreadable or absurdly large."""


@dataclass(frozen=True, eq=False)
class OccupancyGrid:
    """An occupancy grid map m = {m_xy}.

    data: (H, W) int8, -1 unknown, 0 free, 100 occupied; row 0 = lowest y.
    resolution: metres per cell.
    origin: (x, y, yaw) of the outer corner of cell (col 0, row 0) in the map frame,
        as map_server's ``origin``; the grid is rotated by yaw about that corner.
    """

    data: np.ndarray
    resolution: float
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    source: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        data = np.asarray(self.data)
        if data.ndim != 2 or data.shape[0] < 1 or data.shape[1] < 1:
            raise MapError(f"occupancy data must be a non-empty 2-D array, got shape {data.shape}")
        if data.dtype != np.int8:
            if data.size and (data.min() < -1 or data.max() > 100):
                raise MapError("occupancy values must lie in -1..100")
            data = data.astype(np.int8)
        data = data.copy() if data.flags.writeable else data
        data.setflags(write=False)
        if not (math.isfinite(self.resolution) and self.resolution > 0):
            raise MapError(f"resolution must be a positive number, got {self.resolution!r}")
        origin = tuple(float(v) for v in self.origin)
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            raise MapError(f"origin must be three finite numbers (x, y, yaw), got {self.origin!r}")
        object.__setattr__(self, "data", data)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "origin", origin)

    @property
    def width(self) -> int:
        """Number of columns (x direction)."""
        return int(self.data.shape[1])

    @property
    def height(self) -> int:
        """Number of rows (y direction)."""
        return int(self.data.shape[0])

    @cached_property
    def free_mask(self) -> np.ndarray:
        """(H, W) bool: cells known free (value 0), as nav2_amcl reads a map (§2.4 of
        docs/estimator-models.md)."""
        m = self.data == FREE
        m.setflags(write=False)
        return m

    @cached_property
    def occupied_mask(self) -> np.ndarray:
        """(H, W) bool: cells known occupied (value 100)."""
        m = self.data == OCCUPIED
        m.setflags(write=False)
        return m

    @cached_property
    def unknown_mask(self) -> np.ndarray:
        """(H, W) bool: every cell neither free nor occupied (-1, or 1..99 from scale mode)."""
        m = ~(self.free_mask | self.occupied_mask)
        m.setflags(write=False)
        return m

    @cached_property
    def digest(self) -> str:
        """SHA-256 hex of the cells, resolution and origin: a key for caches built from the map."""
        h = hashlib.sha256()
        h.update(struct.pack("<II", self.height, self.width))
        h.update(struct.pack("<dddd", self.resolution, *self.origin))
        h.update(np.ascontiguousarray(self.data).tobytes())
        return h.hexdigest()

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the grid in metres."""
        return self.width * self.resolution, self.height * self.resolution

    def _to_grid_frame(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) → continuous grid coordinates in cells (u along columns, v along rows)."""
        ox, oy, yaw = self.origin
        dx = np.asarray(x, dtype=np.float64) - ox
        dy = np.asarray(y, dtype=np.float64) - oy
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        return dx / self.resolution, dy / self.resolution

    def world_to_grid(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) in metres → continuous (col, row) in cells (cell (0,0) spans [0,1)²)."""
        return self._to_grid_frame(x, y)

    def world_to_cell(self, x: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
        """World (x, y) in metres → the (col, row) int64 cell containing it (may be off-map)."""
        u, v = self._to_grid_frame(x, y)
        return np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)

    def cell_to_world(self, col: Any, row: Any) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) cell indices → world (x, y) of the cell centres, float64 arrays."""
        u = (np.asarray(col, dtype=np.float64) + 0.5) * self.resolution
        v = (np.asarray(row, dtype=np.float64) + 0.5) * self.resolution
        ox, oy, yaw = self.origin
        if yaw != 0.0:
            c, s = math.cos(yaw), math.sin(yaw)
            u, v = c * u - s * v, s * u + c * v
        return u + ox, v + oy

    def in_bounds(self, col: Any, row: Any) -> np.ndarray:
        """Bool array: (col, row) lies on the grid."""
        col = np.asarray(col)
        row = np.asarray(row)
        return (col >= 0) & (col < self.width) & (row >= 0) & (row < self.height)

    def value_at(self, x: Any, y: Any, off_map: int = UNKNOWN) -> np.ndarray:
        """Cell values (int8) at world points; ``off_map`` for points outside the grid."""
        col, row = self.world_to_cell(x, y)
        inside = self.in_bounds(col, row)
        out = np.full(col.shape, off_map, dtype=np.int8)
        out[inside] = self.data[row[inside], col[inside]]
        return out

    def is_free(self, x: Any, y: Any) -> np.ndarray:
        """Bool array: the world point lies in a known-free cell (False off the map)."""
        return self.value_at(x, y) == FREE

    def free_cells(self) -> tuple[np.ndarray, np.ndarray]:
        """(col, row) int64 arrays of every free cell, in row-major order."""
        row, col = np.nonzero(self.free_mask)
        return col.astype(np.int64), row.astype(np.int64)

    def free_cell_centers(self) -> np.ndarray:
        """(K, 2) float64 world (x, y) of the centres of the free cells, row-major order."""
        col, row = self.free_cells()
        x, y = self.cell_to_world(col, row)
        return np.column_stack([x, y])

    def __repr__(self) -> str:
        return (
            f"OccupancyGrid({self.width}×{self.height} @ {self.resolution} m, origin={self.origin}, "
            f"free={int(self.free_mask.sum())}, occupied={int(self.occupied_mask.sum())}"
            + (f", source={self.source!r})" if self.source else ")")
        )


@dataclass(frozen=True, eq=False)
class FeatureMap:
    """A feature-based map m = {m_j}: landmark j at (m_j,x, m_j,y) with signature s_j.

    positions: (K, 2) float64 metres; signatures: (K,) float64.
    """

    positions: np.ndarray
    signatures: np.ndarray

    def __post_init__(self) -> None:
        pos = np.array(self.positions, dtype=np.float64).reshape(-1, 2)
        sig = np.array(self.signatures, dtype=np.float64).reshape(-1)
        if sig.shape[0] != pos.shape[0]:
            raise MapError(f"{pos.shape[0]} landmark positions but {sig.shape[0]} signatures")
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(sig))):
            raise MapError("landmark positions and signatures must be finite")
        pos.setflags(write=False)
        sig.setflags(write=False)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "signatures", sig)

    @classmethod
    def from_landmarks(cls, landmarks: Any) -> FeatureMap:
        """Build from an iterable of (x, y, signature) triples."""
        arr = np.array(list(landmarks), dtype=np.float64).reshape(-1, 3)
        return cls(arr[:, :2], arr[:, 2])

    def __len__(self) -> int:
        return int(self.positions.shape[0])
