"""Exact Euclidean distance transform and ray marching on it (range_libc's RM).

RM: docs/estimator-models.md §3.1.
"""

from __future__ import annotations

import importlib.util
import time
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast.base import RayCaster, _start

__all__ = ["KERNEL_AVAILABLE", "MarchRayCaster", "distance_transform"]

KERNEL_AVAILABLE = importlib.util.find_spec("numba") is not None  # march_kernel.py

_EXIT_EPS = 1e-6  # cells: step just past a cell boundary when marching (see MarchRayCaster)


def _edt_1d_squared(f: np.ndarray) -> np.ndarray:
    """Lower envelope of parabolas (Felzenszwalb & Huttenlocher 2012) on every row of f at once.

    f: (L, n) float64 sampled function (0 at sites, inf elsewhere, or squared distances).
    Returns d (L, n): d[l, q] = min_p (q − p)² + f[l, p].
    """
    lines, n = f.shape
    rows = np.arange(lines)
    v = np.zeros((lines, n), dtype=np.int64)  # parabola apex positions in the envelope
    z = np.full((lines, n + 1), np.inf)  # boundaries between envelope parabolas
    k = np.full(lines, -1, dtype=np.int64)
    q2 = np.arange(n, dtype=np.float64) ** 2
    for q in range(n):
        fq = f[:, q]
        live = np.isfinite(fq)
        first = live & (k < 0)
        k[first] = 0
        v[first, 0] = q
        z[first, 0] = -np.inf
        z[first, 1] = np.inf
        todo = live & ~first
        while True:
            lr = rows[todo]
            if lr.size == 0:
                break
            vk = v[lr, k[lr]]
            s = ((fq[lr] + q2[q]) - (f[lr, vk] + q2[vk])) / (2.0 * (q - vk))
            pop = s <= z[lr, k[lr]]
            # Lines that need no more popping push parabola q; the rest pop and retry.
            push = lr[~pop]
            kp = k[push] + 1
            k[push] = kp
            v[push, kp] = q
            z[push, kp] = s[~pop]
            z[push, kp + 1] = np.inf
            k[lr[pop]] -= 1
            todo = np.zeros(lines, dtype=bool)
            todo[lr[pop]] = True
    d = np.full((lines, n), np.inf)
    has = k >= 0
    k = np.zeros(lines, dtype=np.int64)
    for q in range(n):
        while True:
            adv = has & (z[rows, k + 1] < q)
            if not adv.any():
                break
            k[adv] += 1
        vk = v[rows, k]
        d[has, q] = ((q - vk) ** 2 + f[rows, vk])[has]
    return d


def distance_transform(mask: np.ndarray) -> np.ndarray:
    """Exact Euclidean distance (in cells, centre to centre) from every cell to the nearest True cell.

    mask: (H, W) bool. Returns (H, W) float64; inf everywhere when mask has no True cell.
    Two 1-D passes of the parabola lower envelope (columns, then rows), as scipy.ndimage's
    distance_transform_edt(~mask) computes.
    """
    mask = np.asarray(mask, dtype=bool)
    f = np.where(mask, 0.0, np.inf)
    cols = _edt_1d_squared(f.T).T
    return np.sqrt(_edt_1d_squared(cols))


class MarchRayCaster(RayCaster):
    """Ray marching on a distance transform, with steps that never skip a blocked cell.

    Every point of cell c is at least r(c) cells from every blocked cell, r(c) being the gap
    between c's square and the nearest blocked square: the distance transform of the blocked
    mask dilated by one cell (a blocked cell at offset (di, dj) leaves a gap of
    √(max(|di|−1, 0)² + max(|dj|−1, 0)²), the centre distance to the nearest dilated cell).
    Each step is the larger of r(c) and the distance to leave the current cell (+1e-6 cell),
    so the first blocked cell entered is the traversal's.
    """

    method = "march"

    def __init__(self, grid: OccupancyGrid, max_range: float, *, unknown_is_obstacle: bool = True):
        super().__init__(grid, max_range, unknown_is_obstacle=unknown_is_obstacle)
        t0 = time.perf_counter()
        self._safe = _safe_radius(self._blocked)
        self.build_time_s = time.perf_counter() - t0
        self.nbytes += int(self._safe.nbytes)

    def _cast_grid(self, u: np.ndarray, v: np.ndarray, phi: np.ndarray) -> np.ndarray:
        max_t = self.max_range / self.grid.resolution
        if KERNEL_AVAILABLE:  # the same steps compiled (march_kernel.py)
            from estimator.raycast.march_kernel import march

            return march(self._blocked, self._safe, u, v, phi, max_t) * self.grid.resolution
        return _march(self._blocked, self._safe, u, v, phi, max_t) * self.grid.resolution


def _safe_radius(blocked: np.ndarray) -> np.ndarray:
    """(H, W) float32: gap in cells from each cell's square to the nearest blocked square."""
    grown = blocked.copy()
    grown[1:, :] |= blocked[:-1, :]
    grown[:-1, :] |= blocked[1:, :]
    rows = grown.copy()
    grown[:, 1:] |= rows[:, :-1]
    grown[:, :-1] |= rows[:, 1:]
    return distance_transform(grown).astype(np.float32)


def _march(
    blocked: np.ndarray, safe: np.ndarray, u: np.ndarray, v: np.ndarray, phi: Any, max_t: float
) -> np.ndarray:
    """Range in cells for rays in padded grid coordinates (see MarchRayCaster), clipped to max_t.

    phi: (N,) headings, or one heading for N parallel rays (cheaper: the LUT build).
    """
    out = np.zeros(u.shape)
    _, _, live = _start(blocked, u, v)
    idx = np.nonzero(live)[0]
    u, v = u[idx], v[idx]
    parallel = np.ndim(phi) == 0
    direction = np.asarray(phi, dtype=np.float64) if parallel else np.asarray(phi)[idx]
    dx, dy = np.cos(direction), np.sin(direction)
    # Distance to the next boundary along x: (floor(p) + 1 − p)/dx forward, (floor(p) − p)/dx
    # backward; a ray with dx = 0 takes the forward form times +inf, so it never exits in x.
    with np.errstate(divide="ignore"):
        inv_x = np.where(dx == 0, np.inf, 1.0 / dx)
        inv_y = np.where(dy == 0, np.inf, 1.0 / dy)
    off_x = (dx >= 0).astype(np.float64)
    off_y = (dy >= 0).astype(np.float64)
    per_ray = [dx, dy, inv_x, inv_y, off_x, off_y]
    width = blocked.shape[1]
    blocked_flat = blocked.ravel()
    safe_flat = safe.ravel()
    t = np.zeros(idx.size)
    while idx.size:
        dx, dy, inv_x, inv_y, off_x, off_y = per_ray
        pu = u + t * dx
        pv = v + t * dy
        fi = np.floor(pu)
        fj = np.floor(pv)
        cell = (fj * width + fi).astype(np.int64)
        done = blocked_flat.take(cell) | (t >= max_t)
        if done.any():
            out[idx[done]] = np.minimum(t[done], max_t)
            keep = ~done
            idx, u, v, t, cell, pu, pv, fi, fj = (
                a[keep] for a in (idx, u, v, t, cell, pu, pv, fi, fj)
            )
            if not parallel:
                per_ray = [a[keep] for a in per_ray]
                dx, dy, inv_x, inv_y, off_x, off_y = per_ray
        step = (fi + off_x - pu) * inv_x
        np.minimum(step, (fj + off_y - pv) * inv_y, out=step)
        step += _EXIT_EPS
        np.maximum(step, safe_flat.take(cell), out=step)
        t += step
    return out
