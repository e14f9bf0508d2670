"""The ray caster interface and what every method shares: the blocked mask and ray start cells."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid

__all__ = ["RayCaster", "blocked_mask", "sample_rays"]


def blocked_mask(grid: OccupancyGrid, unknown_is_obstacle: bool = True) -> np.ndarray:
    """(H+2, W+2) bool: cells that stop a ray, with a one-cell blocked rim for 'off the map'."""
    inner = ~grid.free_mask if unknown_is_obstacle else grid.occupied_mask
    return np.pad(inner, 1, constant_values=True)


def sample_rays(
    grid: OccupancyGrid, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n rays from uniformly random points of uniformly random free cells, uniform headings.

    Returns x, y, theta: (n,) float64 world metres / radians ((0,) each on a map with no
    free cell). The sample behind every caster's ``accuracy`` figure, and the tests'.
    """
    rng = np.random.default_rng(seed)
    centres = grid.free_cell_centers()
    if len(centres) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    half = grid.resolution / 2
    p = centres[rng.integers(len(centres), size=n)] + rng.uniform(-half, half, (n, 2))
    return p[:, 0], p[:, 1], rng.uniform(-math.pi, math.pi, n)


class RayCaster:
    """Expected ranges z* on one grid for one max_range. Subclasses implement ``_cast_grid``.

    Attributes: grid, max_range (m), unknown_is_obstacle, method (str), nbytes (precomputed
    memory), build_time_s (build, or load from the disk cache), from_cache, accuracy (share of
    rays within one cell of the exact traversal: 1.0 for the exact methods, measured for tables).
    """

    method = "base"

    def __init__(self, grid: OccupancyGrid, max_range: float, *, unknown_is_obstacle: bool = True):
        if not (math.isfinite(max_range) and max_range > 0):
            raise ValueError(f"max_range must be a positive number, got {max_range!r}")
        self.grid = grid
        self.max_range = float(max_range)
        self.unknown_is_obstacle = unknown_is_obstacle
        self._blocked = blocked_mask(grid, unknown_is_obstacle)
        self.nbytes = int(self._blocked.nbytes)
        self.build_time_s = 0.0
        self.from_cache = False
        self.accuracy = 1.0  # the exact methods equal the traversal (tests/test_raycast.py)

    def parameters(self) -> dict[str, Any]:
        """What was chosen: max_range_m, unknown_is_obstacle, and each method's own settings."""
        return {"max_range_m": self.max_range, "unknown_is_obstacle": self.unknown_is_obstacle}

    def describe(self) -> dict[str, Any]:
        """Plain-data description for logs and status: method, parameters, memory_bytes,
        build_time_s, from_cache, accuracy_within_one_cell (share, 0..1)."""
        return {
            "method": self.method,
            "parameters": self.parameters(),
            "memory_bytes": self.nbytes,
            "build_time_s": round(self.build_time_s, 3),
            "from_cache": self.from_cache,
            "accuracy_within_one_cell": round(self.accuracy, 4),
        }

    def summary(self) -> str:
        """One line for a log: 'lut (s=2, 512 θ bins, 8-bit): 16.3 MB, loaded in 0.02 s, 95.4 % …'."""
        params = {k: v for k, v in self.parameters().items() if k not in ("max_range_m",)}
        extra = ", ".join(f"{k}={v}" for k, v in params.items())
        how = "loaded from cache" if self.from_cache else "built"
        return (
            f"{self.method} ({extra}): {self.nbytes / 1e6:.1f} MB, {how} in "
            f"{self.build_time_s:.2f} s, {100 * self.accuracy:.1f} % of rays within one cell "
            "of the exact traversal"
        )

    def cast(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """z* for rays from world (x, y) with heading theta: each (N,) → (N,) float64 metres."""
        xs, ys, ths = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (x, y, theta)))
        u, v = self.grid.world_to_grid(xs.ravel(), ys.ravel())
        phi = ths.ravel() - self.grid.origin[2]
        return self._cast_grid(u + 1.0, v + 1.0, phi).reshape(xs.shape)

    def cast_poses(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """z* for every pose × beam: poses (M, 3) [x, y, θ], angles (B,) relative to θ → (M, B)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        m, b = poses.shape[0], angles.shape[0]
        x = np.repeat(poses[:, 0], b)
        y = np.repeat(poses[:, 1], b)
        th = (poses[:, 2:3] + angles[None, :]).ravel()
        return self.cast(x, y, th).reshape(m, b)

    def _cast_grid(self, u: np.ndarray, v: np.ndarray, phi: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_range={self.max_range}, nbytes={self.nbytes}, "
            f"build_time_s={self.build_time_s:.3f})"
        )


def _start(blocked: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
    """Start cells of rays in padded grid coordinates; rays that start blocked or off-grid stop at 0."""
    hp, wp = blocked.shape
    i = np.floor(u).astype(np.int64)
    j = np.floor(v).astype(np.int64)
    inside = (i >= 0) & (i < wp) & (j >= 0) & (j < hp)
    live = inside.copy()
    live[inside] = ~blocked[j[inside], i[inside]]
    return i, j, live
