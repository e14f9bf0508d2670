"""Ray marching (march.py's ``_march``) compiled with numba: one loop per ray.

The same steps in the same float64 arithmetic as the numpy version — the larger of the cell's
safe radius and the distance to leave the cell (+1e-6 cell), until a blocked cell or max_t —
so the ranges are equal (tests/test_pick_kernel.py). Used by MarchRayCaster when numba is
installed (``march.KERNEL_AVAILABLE``): a 50 m lidar on a building floor, where no table fits
the build limit, is marched at several times the numpy version's rate.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np

__all__ = ["march"]

_EXIT_EPS = 1e-6  # march.py's _EXIT_EPS


@numba.njit(cache=True, nogil=True, boundscheck=False)
def _march_c(
    blocked: Any, safe: Any, width: int, u: Any, v: Any, phi: Any, max_t: float, out: Any
) -> None:
    n_phi = phi.shape[0]
    for r in range(u.shape[0]):
        pu0, pv0 = u[r], v[r]
        fi0, fj0 = np.floor(pu0), np.floor(pv0)
        if not (0 <= fi0 < width and 0 <= fj0 < blocked.shape[0] // width):
            out[r] = 0.0
            continue
        if blocked[int(fj0) * width + int(fi0)]:
            out[r] = 0.0
            continue
        d = phi[r] if n_phi > 1 else phi[0]
        dx, dy = math.cos(d), math.sin(d)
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
                out[r] = min(t, max_t)
                break
            step = min((fi + off_x - pu) * inv_x, (fj + off_y - pv) * inv_y) + _EXIT_EPS
            t += max(step, np.float64(safe[cell]))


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
