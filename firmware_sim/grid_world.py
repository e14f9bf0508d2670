"""A world made of an occupancy grid (ROS map_server map) for the emulators.

The map format: docs/protocols/zenoh-ros2.md §5.

A ray stops where it enters the first occupied cell: an exact cell traversal (Amanatides &
Woo 1987), compiled (firmware_sim/lidar_kernels.py; the whole-array numpy version stays as
``GridWorld.raycast_numpy``, the reference). Distances are exact to the cell boundary.

This traversal is kept apart from the estimator's (estimator/raycast/traversal.py) on purpose:
the emulated lidar is the truth the estimator is tested against, so it must not share the
estimator's bugs.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from firmware_sim import lidar_kernels as kernels

if TYPE_CHECKING:
    from estimator.maps import OccupancyGrid

__all__ = ["GridWorld", "as_rays", "rays_f64", "times_f64"]


def as_rays(ox, oy, angles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray origins and angles (scalars or arrays) broadcast together → three (N,) float64."""
    a = np.atleast_1d(np.asarray(angles, dtype=np.float64))
    x, y, a = np.broadcast_arrays(
        np.asarray(ox, dtype=np.float64), np.asarray(oy, dtype=np.float64), a
    )
    return x.ravel(), y.ravel(), a.ravel()


def rays_f64(ox, oy, angles) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`as_rays` as the compiled kernels take them (lidar_kernels.f64_vector), skipped
    for three such arrays of one length already (what the lidars pass)."""
    if (
        isinstance(ox, np.ndarray)
        and isinstance(oy, np.ndarray)
        and isinstance(angles, np.ndarray)
        and ox.ndim == 1
        and ox.shape == oy.shape == angles.shape
    ):
        return kernels.f64_vector(ox), kernels.f64_vector(oy), kernels.f64_vector(angles)
    x, y, a = as_rays(ox, oy, angles)  # broadcast views: copied, not written through
    return np.array(x), np.array(y), np.array(a)


def times_f64(t: np.ndarray | float, n: int) -> np.ndarray:
    """One time per ray, (n,) float64 as the kernels take them."""
    if isinstance(t, np.ndarray) and t.shape == (n,):
        return kernels.f64_vector(t)
    return np.array(np.broadcast_to(np.asarray(t, dtype=np.float64), (n,)).ravel())


class GridWorld:
    """A world made of an occupancy grid: rays stop entering the first occupied cell.

    Cells with value ≥ ``occupied_threshold`` (100 = occupied in map_server's trinary mode)
    are obstacles; unknown cells (−1) are obstacles only with ``unknown_is_occupied``. A ray
    leaving the map sees nothing (inf). Distances are exact to the cell boundary.
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        name: str = "grid",
        spawn: tuple[float, float, float] = (0.0, 0.0, 0.0),
        occupied_threshold: int = 65,
        unknown_is_occupied: bool = False,
    ) -> None:
        self.grid = grid
        self.name = name
        self.spawn = spawn
        data = np.asarray(grid.data)
        occ = data >= occupied_threshold
        if unknown_is_occupied:
            occ |= data < 0
        self.occupied = occ  # (H, W) bool, row 0 = lowest y
        self._occ = np.ascontiguousarray(occ)  # what the compiled traversal reads
        self.resolution = float(grid.resolution)
        ox, oy, oyaw = (float(v) for v in grid.origin)
        self._origin = (ox, oy)
        self._cos, self._sin = math.cos(oyaw), math.sin(oyaw)
        self._yaw = oyaw

    def _to_grid(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World → grid frame in cell units (cell (c, r) spans [c, c+1) × [r, r+1))."""
        dx, dy = x - self._origin[0], y - self._origin[1]
        gx = (self._cos * dx + self._sin * dy) / self.resolution
        gy = (-self._sin * dx + self._cos * dy) / self.resolution
        return gx, gy

    def raycast(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """(N,) distance to the first occupied cell along each ray (``t`` is ignored), by the
        compiled traversal (firmware_sim/lidar_kernels.py)."""
        x, y, a = rays_f64(ox, oy, angles)
        gx, gy = self._to_grid(x, y)
        out = np.empty(x.shape[0])
        kernels.cast_grid(self._occ, gx, gy, a - self._yaw, max_range / self.resolution, out)
        out *= self.resolution
        return out

    def raycast_numpy(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """:meth:`raycast` by whole-array numpy passes (the reference the tests compare)."""
        x, y, a = as_rays(ox, oy, angles)
        gx, gy = self._to_grid(x, y)
        return (
            _grid_traverse(self.occupied, gx, gy, a - self._yaw, max_range / self.resolution)
            * self.resolution
        )

    def collides(self, x: float, y: float, radius: float, t: float | None = None) -> bool:
        """True when the disc overlaps any occupied cell."""
        gx, gy = self._to_grid(np.array([x]), np.array([y]))
        cx, cy, rc = float(gx[0]), float(gy[0]), radius / self.resolution
        h, w = self.occupied.shape
        c0, c1 = max(0, math.floor(cx - rc)), min(w - 1, math.floor(cx + rc))
        r0, r1 = max(0, math.floor(cy - rc)), min(h - 1, math.floor(cy + rc))
        if c0 > c1 or r0 > r1:
            return False
        rows, cols = np.nonzero(self.occupied[r0 : r1 + 1, c0 : c1 + 1])
        if rows.size == 0:
            return False
        cols, rows = cols + c0, rows + r0
        # nearest point of each occupied square to the disc centre
        nx = np.clip(cx, cols, cols + 1)
        ny = np.clip(cy, rows, rows + 1)
        return bool((np.hypot(nx - cx, ny - cy) <= rc).any())


_CHUNK = 512  # rays per block: the (N, 2K) crossing tables stay small


def _grid_traverse(occ: np.ndarray, gx, gy, a, max_cells: float) -> np.ndarray:
    """(N,) distance in cells to the first occupied cell, or inf; gx, gy in cell units."""
    out = np.empty(gx.shape[0])
    k = int(math.ceil(max_cells)) + 2  # boundaries of one kind a ray can cross within range
    for i in range(0, gx.shape[0], _CHUNK):
        sl = slice(i, i + _CHUNK)
        out[sl] = _traverse_block(occ, gx[sl], gy[sl], a[sl], max_cells, k)
    return out


def _traverse_block(occ: np.ndarray, gx, gy, a, max_cells: float, k: int) -> np.ndarray:
    """Amanatides–Woo without a Python loop per step.

    The distances at which a ray crosses vertical lines form an arithmetic sequence
    (first crossing + j/|dx|), likewise horizontal lines; merging the two sorted sequences
    gives the cells the ray enters in order, each at its entry distance.
    """
    h, w = occ.shape
    dx, dy = np.cos(a), np.sin(a)
    col0, row0 = np.floor(gx), np.floor(gy)
    j = np.arange(k)
    with np.errstate(divide="ignore", invalid="ignore"):  # axis-parallel rays: 0·inf
        inv_dx, inv_dy = 1.0 / np.abs(dx), 1.0 / np.abs(dy)
        first_x = np.where(dx >= 0, col0 + 1 - gx, gx - col0) * inv_dx
        first_y = np.where(dy >= 0, row0 + 1 - gy, gy - row0) * inv_dy
        tx = first_x[:, None] + j * inv_dx[:, None]
        ty = first_y[:, None] + j * inv_dy[:, None]
    cross = np.nan_to_num(np.concatenate([tx, ty], axis=1), nan=np.inf)
    order = np.argsort(cross, axis=1, kind="stable")
    dist = np.take_along_axis(cross, order, axis=1)
    is_row = order >= k
    step_c = np.where(dx >= 0, 1, -1)[:, None]
    step_r = np.where(dy >= 0, 1, -1)[:, None]
    cols = col0[:, None] + np.cumsum(np.where(is_row, 0, step_c), axis=1)
    rows = row0[:, None] + np.cumsum(np.where(is_row, step_r, 0), axis=1)
    # the start cell (distance 0), then every cell entered within range
    cols = np.concatenate([col0[:, None], cols], axis=1).astype(np.int64)
    rows = np.concatenate([row0[:, None], rows], axis=1).astype(np.int64)
    dist = np.concatenate([np.zeros((gx.shape[0], 1)), dist], axis=1)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h) & (dist <= max_cells)
    hit = np.zeros(cols.shape, dtype=bool)
    hit[inside] = occ[rows[inside], cols[inside]]
    first = np.argmax(hit, axis=1)
    ray = np.arange(len(gx))
    return np.where(hit[ray, first], dist[ray, first], np.inf)
