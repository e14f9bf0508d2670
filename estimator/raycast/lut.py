"""The free-sub-cell × θ lookup table, built with the marcher and cached on disk.

The idea: docs/estimator-models.md §3.3.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast.base import RayCaster
from estimator.raycast.march import _march, _safe_radius

__all__ = ["LutRayCaster", "default_cache_dir"]

_LUT_VERSION = 2


def default_cache_dir() -> Path:
    """Where LUTs are cached: $TB3_BRIDGE_CACHE, else ~/.cache/tb3-bridge/raycast (never the repo)."""
    env = os.environ.get("TB3_BRIDGE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tb3-bridge" / "raycast"


class LutRayCaster(RayCaster):
    """Lookup table z*(free sub-cell, θ bin), read at the sub-cell centre, corrected along the ray.

    Each free cell is split into s × s sub-cells. For a ray from p in sub-cell c (centre p_c)
    at heading φ, with d = (cos φ, sin φ):
        z*(p, φ) ≈ T[c, round(φ / Δθ)] − (p − p_c)·d
    i.e. the table ray is slid to start where p's ray starts; what remains is the offset
    across the ray (≤ √2/2 sub-cell) and the θ bin (≤ Δθ/2). Table: uint16 (K·s² + 1, B) for
    K free (non-blocked) cells and B θ bins (a power of two). subdivisions=None picks s = 2
    when that fits max_bytes with theta_bins bins, else s = 1 with theta_bins halved until it fits.
    """

    method = "lut"

    def __init__(
        self,
        grid: OccupancyGrid,
        max_range: float,
        *,
        unknown_is_obstacle: bool = True,
        theta_bins: int = 512,
        subdivisions: int | None = None,
        max_bytes: int = 64 * 2**20,
        cache_dir: Path | str | None = None,
        use_cache: bool = True,
    ):
        super().__init__(grid, max_range, unknown_is_obstacle=unknown_is_obstacle)
        if theta_bins < 4 or theta_bins & (theta_bins - 1):
            raise ValueError(f"theta_bins must be a power of two ≥ 4, got {theta_bins}")
        rows, cols = np.nonzero(~self._blocked[1:-1, 1:-1])
        k = rows.size
        hp, wp = self._blocked.shape
        index_bytes = lambda sub: hp * wp * sub * sub * 4  # noqa: E731
        table_bytes = lambda sub, bins: (k * sub * sub + 1) * bins * 2  # noqa: E731
        if subdivisions is None:
            subdivisions = 2 if table_bytes(2, theta_bins) + index_bytes(2) <= max_bytes else 1
        if subdivisions < 1:
            raise ValueError(f"subdivisions must be ≥ 1, got {subdivisions}")
        s = subdivisions
        while theta_bins > 4 and table_bytes(s, theta_bins) + index_bytes(s) > max_bytes:
            theta_bins //= 2
        self.theta_bins = theta_bins
        self.subdivisions = s
        # Sub-cells of the free cells in row-major order of (cell, sub-row, sub-column).
        di, dj = np.meshgrid(np.arange(s), np.arange(s))
        self._sub_u = ((cols[:, None] + 1) * s + di.ravel()[None, :]).ravel()
        self._sub_v = ((rows[:, None] + 1) * s + dj.ravel()[None, :]).ravel()
        n_rows = self._sub_u.size
        # Table row of every padded sub-cell; blocked sub-cells point at the last row, all zeros.
        index: np.ndarray = np.full((hp * s, wp * s), n_rows, dtype=np.int32)
        index[self._sub_v, self._sub_u] = np.arange(n_rows, dtype=np.int32)
        self._index = index
        self._index_flat = index.ravel()
        # Table ranges run two cells past max_range so the along-ray correction sees the far end.
        self._table_max = self.max_range + 2.0 * grid.resolution
        self._quantum = self._table_max / 65535.0
        t0 = time.perf_counter()
        self.cache_path: Path | None = None
        self._table = self._load_or_build(cache_dir, use_cache)
        self.build_time_s = time.perf_counter() - t0
        self._flat = self._table.ravel()
        self.nbytes = int(self._table.nbytes + index.nbytes)

    def _cache_file(self, cache_dir: Path | str | None) -> Path:
        d = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        name = (
            f"lut-v{_LUT_VERSION}-{self.grid.digest[:20]}-b{self.theta_bins}-s{self.subdivisions}"
            f"-r{self.max_range:.4f}-u{int(self.unknown_is_obstacle)}.npy"
        )
        return d / name

    def _load_or_build(self, cache_dir: Any, use_cache: bool) -> np.ndarray:
        shape = (self._sub_u.size + 1, self.theta_bins)
        path = self._cache_file(cache_dir) if use_cache else None
        if path is not None and path.is_file():
            try:
                table = np.load(path, allow_pickle=False)
                if table.shape == shape and table.dtype == np.uint16:
                    self.cache_path = path
                    return table
            except (OSError, ValueError):
                pass  # a corrupt or foreign cache file is rebuilt and replaced
        table = self._build()
        if path is not None:
            self._save(path, table)
        return table

    def _build(self) -> np.ndarray:
        """Cast every (free sub-cell centre, θ bin centre) ray with the exact marcher, bin by bin."""
        safe = _safe_radius(self._blocked)
        b, s = self.theta_bins, self.subdivisions
        table = np.zeros((self._sub_u.size + 1, b), dtype=np.uint16)
        max_t = self._table_max / self.grid.resolution
        u = (self._sub_u + 0.5) / s
        v = (self._sub_v + 0.5) / s
        for k in range(b):
            t = (
                _march(self._blocked, safe, u, v, k * (2.0 * math.pi / b), max_t)
                * self.grid.resolution
            )
            table[:-1, k] = np.rint(t / self._quantum).astype(np.uint16)
        return table

    def _save(self, path: Path, table: np.ndarray) -> None:
        tmp = None
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
            with os.fdopen(fd, "wb") as fh:
                np.save(fh, table, allow_pickle=False)
            os.replace(tmp, path)
            self.cache_path = path
        except OSError:
            # no writable cache: the table still works and is rebuilt next time
            if tmp is not None and os.path.exists(tmp):
                os.unlink(tmp)

    def _cell(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Table row of each padded-grid point (u, v in cells) and its offset (m) from the sub-cell centre."""
        s = self.subdivisions
        hs, ws = self._index.shape
        # a non-finite pose lands off the grid (range 0) instead of indexing garbage
        su = np.nan_to_num(u * s, nan=-1.0, posinf=-1.0, neginf=-1.0)
        sv = np.nan_to_num(v * s, nan=-1.0, posinf=-1.0, neginf=-1.0)
        fi = np.floor(su)
        fj = np.floor(sv)
        ii = np.clip(fi, 0, ws - 1).astype(np.int64)
        jj = np.clip(fj, 0, hs - 1).astype(np.int64)
        row = self._index_flat.take(jj * ws + ii).astype(np.int64)
        last = self._table.shape[0] - 1
        blocked = (row == last) | (fi != ii) | (fj != jj)
        row[blocked] = last
        sub = self.grid.resolution / s
        ou = np.where(blocked, 0.0, (su - fi - 0.5) * sub)
        ov = np.where(blocked, 0.0, (sv - fj - 0.5) * sub)
        return row, ou, ov

    def _cast_grid(self, u: np.ndarray, v: np.ndarray, phi: np.ndarray) -> np.ndarray:
        row, ou, ov = self._cell(u, v)
        b = self.theta_bins
        k = np.rint(phi * (b / (2.0 * math.pi))).astype(np.int64) & (b - 1)
        z = self._flat.take(row * b + k) * self._quantum
        z -= ou * np.cos(phi) + ov * np.sin(phi)
        return np.clip(z, 0.0, self.max_range, out=z)

    def cast_poses(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """z* for every pose × beam, (M, 3) × (B,) → (M, B); per-pose work done once per pose."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        block = max(1, (1 << 17) // max(1, angles.size))  # keep temporaries in the CPU cache
        if poses.shape[0] <= block:
            return self._cast_poses_block(poses, angles)
        out = np.empty((poses.shape[0], angles.size))
        for start in range(0, poses.shape[0], block):
            out[start : start + block] = self._cast_poses_block(
                poses[start : start + block], angles
            )
        return out

    def _cast_poses_block(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        u, v = self.grid.world_to_grid(poses[:, 0], poses[:, 1])
        row, ou, ov = self._cell(u + 1.0, v + 1.0)
        two_pi = 2.0 * math.pi
        phi = np.mod(poses[:, 2] - self.grid.origin[2], two_pi)
        b = self.theta_bins
        scale = b / two_pi
        # Bin k = round((φ + α)/Δθ) mod b. φ ∈ [0, 2π) and the angles are shifted up by whole
        # turns, so every sum is positive and truncation is the floor (one pass fewer than rint).
        turns = np.ceil(max(0.0, -float(angles.min(initial=0.0))) / two_pi) + 1.0
        k = ((phi * scale)[:, None] + (angles * scale + (turns * b + 0.5))[None, :]).astype(
            np.int64
        )
        k &= b - 1
        k += (row * b)[:, None]
        z = np.multiply(self._flat.take(k), self._quantum)
        # (p − p_c)·d with d = (cos(φ+α), sin(φ+α)) = A cos α + C sin α, A and C per pose:
        # a rank-2 product, one pass.
        c, s = np.cos(phi), np.sin(phi)
        along = np.column_stack([ou * c + ov * s, ov * c - ou * s])
        z -= along @ np.vstack([np.cos(angles), np.sin(angles)])
        return np.clip(z, 0.0, self.max_range, out=z)
