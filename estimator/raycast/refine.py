"""The refined table query: marched exactly from just before where the two bracketing θ bins hit.

A table entry is the range at its bin's heading; read for a ray between two bin headings it
is off by the rounding of the heading, which grows with the range (a 50 m lidar's table on a
building floor fits 256 bins in the memory budget: 82 % of the rays within one cell). The
refined query (the kernels are in pick_kernel.py) reads the pick's range at both bins around
the ray's heading and marches the ray itself exactly on the distance transform
(march_kernel.py, the steps of MarchRayCaster) from REFINE_MARGIN cells before the nearer of
the two — a few steps where it meets the same wall, the whole way on where it passes an edge
the bin rays stopped at. When the cell there is blocked already the ray met something before
both bin rays did, and it is marched from its start. What it can miss: a thin obstacle that
lies between the two bin rays and touches neither (on the ACES building with a 50 m lidar,
about 0.7 % of the rays; docs/estimator-maps-sensors.md). LutRayCaster uses it with
``refine=True``.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from estimator.raycast.march import _safe_radius

__all__ = ["REFINE_AGREEMENT", "REFINE_MARGIN", "REFINE_VERSION", "Refiner"]

REFINE_VERSION = 3  # of the refined query's rules: a cached accuracy figure names it

# cells before the nearer bracketing bin's range where the exact march starts
REFINE_MARGIN = 2.0
# cells: the two bins' ranges "nearly agree" (their interpolation is checked, not marched)
REFINE_AGREEMENT = 6.0


def _write_npy(path: Path, array: np.ndarray) -> None:
    """np.save into a temporary file beside path, then rename it over path (no half files)."""
    tmp = path.with_name(f".{path.name}.{id(array)}.tmp")
    try:
        with open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


class Refiner:
    """What the refined query marches on, for one LutRayCaster: one byte per padded cell, the
    blocked mark or march.py's safe radius in quarter cells rounded down (safe_codes,
    march_kernel.py); the radii are cached on disk by the blocked mask's hash (0.5-1 s to
    compute on a building floor)."""

    def __init__(
        self,
        blocked: np.ndarray,
        resolution: float,
        max_range: float,
        theta_bins: int,
        cache_dir: Path,
        use_cache: bool,
    ) -> None:
        self.width = int(blocked.shape[1])
        self.resolution = float(resolution)
        self.max_t = float(max_range) / self.resolution
        self.bins = int(theta_bins)
        digest = hashlib.sha256(np.packbits(blocked).tobytes()).hexdigest()[:20]
        path = cache_dir / f"safe-v1-{digest}-{blocked.shape[0]}x{blocked.shape[1]}.npy"
        safe = self._load(path, blocked.shape) if use_cache else None
        if safe is None:
            safe = _safe_radius(blocked)
            if use_cache:
                try:
                    cache_dir.mkdir(parents=True, exist_ok=True)
                    _write_npy(path, safe)
                except OSError:
                    pass  # computed again next time
        from estimator.raycast.march_kernel import safe_codes

        self.codes = np.ascontiguousarray(safe_codes(blocked, safe)).ravel()
        self.nbytes = int(self.codes.nbytes)
        self.rays_marched = 0  # rays marched (not taken from the two bins)
        self.rays_marched_from_start = 0  # of those, marched from the start

    @staticmethod
    def _load(path: Path, shape: tuple[int, ...]) -> np.ndarray | None:
        if not path.is_file():
            return None
        try:
            safe = np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError):
            return None  # a corrupt entry is computed again and replaced
        return safe if safe.shape == shape and safe.dtype == np.float32 else None

    def __call__(
        self,
        query: Any,
        u: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        angles: np.ndarray,
        scale: float = 1.0,
        offset: float = 0.0,
        log_sum: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """Refined scale · z* + offset (M, B) float64 for padded-grid points u, v (M,) at
        headings phi (M,) + angles (B,); with ``log_sum`` = (flat log table, offsets (B,)
        int32) the beam model's sums (M,) instead. query: the caster's PickQuery."""
        from estimator.raycast import pick_kernel

        res = self.resolution
        ref = np.array(
            [
                self.width,
                self.max_t,
                REFINE_MARGIN,
                res * scale,
                offset,
                self.bins - 1,
                0.0,
                0.0,
                REFINE_AGREEMENT,
            ]
        )
        args = query._kernel_args(u, v, phi, angles, scale, offset)
        grids = (self.codes, ref)
        if log_sum is None:
            out = pick_kernel.ranges_refined(args, grids, np.empty((u.size, angles.size)))
        else:
            table, offsets = log_sum
            out = pick_kernel.log_sum_refined(args, grids, table, offsets, np.empty(u.size))
        self.rays_marched += int(ref[6])
        self.rays_marched_from_start += int(ref[7])
        return out

    def warm_up(self, query: Any) -> None:
        """Compile the refined kernels (or load them from numba's cache) on one pose."""
        one = np.array([1.5])
        self(query, one, one, np.zeros(1), np.zeros(2))
        table, offsets = np.zeros(8, np.float32), np.zeros(2, np.int32)
        self(query, one, one, np.zeros(1), np.zeros(2), 1.0, 0.5, (table, offsets))
        self.rays_marched = self.rays_marched_from_start = 0
