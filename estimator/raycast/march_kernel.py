"""Ray marching (march.py's ``_march``) compiled with numba: one loop per ray.

The same steps in the same float64 arithmetic as the numpy version — the larger of the cell's
safe radius and the distance to leave the cell (+1e-6 cell), until a blocked cell or max_t —
so the ranges are equal (tests/test_pick_kernel.py). Used by MarchRayCaster when numba is
installed (``march.KERNEL_AVAILABLE``), and by the refined table query (pick_kernel.py) from
just before where a ray's two bracketing θ bins hit.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

__all__ = [
    "BLOCKED_CODE",
    "SAFE_STEPS_PER_CELL",
    "march",
    "march_ray",
    "march_ray_coded",
    "safe_codes",
]

# safe_codes: one byte per cell — BLOCKED_CODE for a blocked cell, else the safe radius in
# 1/SAFE_STEPS_PER_CELL cells, rounded down (so a step never goes further than the radius)
BLOCKED_CODE = 255
SAFE_STEPS_PER_CELL = 4.0

_EXIT_EPS = 1e-6  # march.py's _EXIT_EPS


@numba.njit(cache=True, nogil=True, boundscheck=False)
def march_ray(
    blocked: Any, safe: Any, width: int, pu0: float, pv0: float, dx: float, dy: float, max_t: float
) -> float:
    """Range in cells of one ray from padded-grid (pu0, pv0) with direction (dx, dy) (unit)."""
    fi0, fj0 = np.floor(pu0), np.floor(pv0)
    if not (0 <= fi0 < width and 0 <= fj0 < blocked.shape[0] // width):
        return 0.0
    if blocked[int(fj0) * width + int(fi0)]:
        return 0.0
    inv_x = math.inf if dx == 0 else 1.0 / dx
    inv_y = math.inf if dy == 0 else 1.0 / dy
    off_x = 1.0 if dx >= 0 else 0.0
    off_y = 1.0 if dy >= 0 else 0.0
    t = 0.0
    while True:
        pu = pu0 + t * dx
        pv = pv0 + t * dy
        fi = np.floor(pu)
        fj = np.floor(pv)
        cell = int(fj * width + fi)
        if blocked[cell] or t >= max_t:
            return min(t, max_t)
        step = min((fi + off_x - pu) * inv_x, (fj + off_y - pv) * inv_y) + _EXIT_EPS
        t += max(step, np.float64(safe[cell]))


@numba.njit(cache=True, nogil=True, boundscheck=False)
def march_ray_coded(
    codes: Any, width: int, pu0: float, pv0: float, dx: float, dy: float, max_t: float
) -> float:
    """march_ray on safe_codes: one byte read per step (the refined query marches from points
    all over the map, where the reads of two large arrays cost more than the arithmetic)."""
    if not (0 <= pu0 < width and 0 <= pv0 < codes.shape[0] // width):
        return 0.0  # off the grid (a rim of blocked cells surrounds every map)
    inv_x = math.inf if dx == 0 else 1.0 / dx
    inv_y = math.inf if dy == 0 else 1.0 / dy
    off_x = 1.0 if dx >= 0 else 0.0
    off_y = 1.0 if dy >= 0 else 0.0
    t = 0.0
    while True:
        pu = pu0 + t * dx
        pv = pv0 + t * dy
        fi = math.floor(pu)
        fj = math.floor(pv)
        code = codes[fj * width + fi]
        if code == BLOCKED_CODE or t >= max_t:
            return min(t, max_t)
        step = min((fi + off_x - pu) * inv_x, (fj + off_y - pv) * inv_y) + _EXIT_EPS
        t += max(step, code * (1.0 / SAFE_STEPS_PER_CELL))


def safe_codes(blocked: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """(H, W) uint8 for march_ray_coded from the blocked mask and march.py's safe radii."""
    steps = np.floor(
        np.minimum(safe, (BLOCKED_CODE - 1) / SAFE_STEPS_PER_CELL) * SAFE_STEPS_PER_CELL
    )
    return np.where(blocked, BLOCKED_CODE, steps).astype(np.uint8)


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _march_c(
    blocked: Any, safe: Any, width: int, u: Any, v: Any, phi: Any, max_t: float, out: Any
) -> None:
    n_phi = phi.shape[0]
    for r in range(u.shape[0]):
        d = phi[r] if n_phi > 1 else phi[0]
        out[r] = march_ray(blocked, safe, width, u[r], v[r], math.cos(d), math.sin(d), max_t)


def march(
    blocked: np.ndarray, safe: np.ndarray, u: np.ndarray, v: np.ndarray, phi: Any, max_t: float
) -> np.ndarray:
    """Range in cells (N,) for rays in padded grid coordinates, as march.py's _march."""
    u = np.ascontiguousarray(u, dtype=np.float64).ravel()
    v = np.ascontiguousarray(v, dtype=np.float64).ravel()
    phi = np.ascontiguousarray(np.atleast_1d(phi), dtype=np.float64).ravel()
    out = np.empty(u.size)
    _march_c(blocked.ravel(), safe.ravel(), blocked.shape[1], u, v, phi, float(max_t), out)
    return out
