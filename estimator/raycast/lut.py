"""The free-sub-cell × θ lookup table, built exactly by sweeps (sweep.py) and cached on disk.

The idea: docs/estimator-models.md §3.3.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast.base import RayCaster, sample_rays
from estimator.raycast.pick import NEIGHBOURS, PICK_CLASSES, candidate_offsets, pick_table
from estimator.raycast.pick_query import KERNEL_AVAILABLE, PickQuery
from estimator.raycast.refine import REFINE_MARGIN, REFINE_VERSION, Refiner
from estimator.raycast.sweep import free_runs, range_steps, traversal_pattern
from estimator.raycast.traversal import ExactRayCaster

__all__ = ["ACCURACY_RAYS", "REFINE_MARGIN", "LutRayCaster", "default_cache_dir", "lut_bytes"]

_LUT_VERSION = 3
ACCURACY_RAYS = 4000  # the fixed-seed sample behind every table's accuracy figure
_ACCURACY_SEED = 20260  # any fixed number: the same rays on every machine


def default_cache_dir() -> Path:
    """Where LUTs are cached: $TB3_BRIDGE_CACHE, else ~/.cache/tb3-bridge/raycast (never the repo)."""
    env = os.environ.get("TB3_BRIDGE_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tb3-bridge" / "raycast"


def _write_atomic(path: Path, write: Any) -> None:
    """write(file) into a temporary file beside path, then rename it over path."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def entry_bits_for(grid: OccupancyGrid, max_range: float) -> int:
    """8 when a uint8 step of the table's range span is at most half a cell, else 16.

    A 3.5 m LDS-01 table at 5 cm spans 3.6 m: 14 mm steps, rounding by at most 7 mm, which
    left the share within one cell unchanged on the TurtleBot3 map (95.4 % either way).
    """
    span = max_range + 2.0 * grid.resolution
    return 8 if span / 255.0 <= grid.resolution / 2 else 16


def lut_bytes(
    free_cells: int,
    grid_shape: tuple[int, int],
    subdivisions: int,
    bins: int,
    entry_bits: int,
    pick: bool = False,
    refine: bool = False,
) -> int:
    """Memory of a table: (free cells · s² + 1) × bins entries plus its int32 sub-cell index;
    with ``pick``, the pick table (pick.py), the cells' row index and the slide table too;
    with ``refine``, the blocked mask and the float32 safe radii marching needs."""
    hp, wp = grid_shape[0] + 2, grid_shape[1] + 2
    s = subdivisions
    size = (free_cells * s * s + 1) * bins * (entry_bits // 8) + hp * wp * s * s * 4
    if pick:
        size += 256 * PICK_CLASSES**2 * bins + hp * wp * 8 + bins * len(NEIGHBOURS) * s * s * 8
    if refine:
        size += hp * wp * 5
    return size


class LutRayCaster(RayCaster):
    """Lookup table z*(free sub-cell, θ bin), read at the sub-cell centre, corrected along the ray.

    Each free cell is split into s × s sub-cells. For a ray from p in sub-cell c (centre p_c)
    at heading φ, with d = (cos φ, sin φ):
        z*(p, φ) ≈ T[c, round(φ / Δθ)] − (p − p_c)·d
    i.e. the table ray is slid to start where p's ray starts; what remains is the offset
    across the ray (≤ √2/2 sub-cell) and the θ bin (≤ Δθ/2). Table: uint8 or uint16
    (K·s² + 1, B) for K free (non-blocked) cells and B θ bins (a power of two); entry_bits 16
    (the default, as the table always was) or 8, None: 8 when its step is ≤ half a cell
    (entry_bits_for, what "auto" passes). subdivisions=None picks s = 2
    when that fits max_bytes with theta_bins bins, else s = 1 with theta_bins halved until it
    fits. The table is exact at sub-cell centres and bin headings (built by sweep.py, one
    traversal pattern per sub-cell position and bin for all cells at once).

    ``accuracy``: the share of ACCURACY_RAYS fixed-seed rays (random points of free cells,
    uniform headings) within one cell of the exact traversal, measured at build and cached
    with the table.

    ``refine`` (needs ``pick`` and numba): each ray reads the two θ bins around its heading
    and is marched exactly from REFINE_MARGIN cells before the nearer of their ranges
    (refine.py); ``rays_marched`` counts the rays marched from their start instead. It
    removes most of the θ bin's error, which grows with the range (a 50 m lidar's table has
    few bins).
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
        entry_bits: int | None = 16,
        pick: bool = False,
        refine: bool = False,
        cache_dir: Path | str | None = None,
        use_cache: bool = True,
    ):
        super().__init__(grid, max_range, unknown_is_obstacle=unknown_is_obstacle)
        if refine and not (pick and KERNEL_AVAILABLE):
            raise ValueError("refine needs pick=True and numba (the compiled kernels)")
        if theta_bins < 4 or theta_bins & (theta_bins - 1):
            raise ValueError(f"theta_bins must be a power of two ≥ 4, got {theta_bins}")
        bits = entry_bits_for(grid, self.max_range) if entry_bits is None else entry_bits
        if bits not in (8, 16):
            raise ValueError(f"entry_bits must be 8 or 16, got {entry_bits}")
        rows, cols = np.nonzero(~self._blocked[1:-1, 1:-1])
        k = rows.size
        size = lambda sub, bins: lut_bytes(k, grid.data.shape, sub, bins, bits, pick, refine)  # noqa: E731
        if subdivisions is None:
            subdivisions = 2 if size(2, theta_bins) <= max_bytes else 1
        if subdivisions < 1:
            raise ValueError(f"subdivisions must be ≥ 1, got {subdivisions}")
        s = subdivisions
        while theta_bins > 4 and size(s, theta_bins) > max_bytes:
            theta_bins //= 2
        self.theta_bins = theta_bins
        self.subdivisions = s
        self.entry_bits = bits
        self.pick = pick
        self.refine = refine
        self._dtype = np.uint8 if bits == 8 else np.uint16
        self._rows, self._cols = rows, cols
        # Sub-cells of the free cells in row-major order of (cell, sub-row, sub-column).
        di, dj = np.meshgrid(np.arange(s), np.arange(s))
        self._sub_u = ((cols[:, None] + 1) * s + di.ravel()[None, :]).ravel()
        self._sub_v = ((rows[:, None] + 1) * s + dj.ravel()[None, :]).ravel()
        n_rows = self._sub_u.size
        hp, wp = self._blocked.shape
        # Table row of every padded sub-cell; blocked sub-cells point at the last row, all zeros.
        index: np.ndarray = np.full((hp * s, wp * s), n_rows, dtype=np.int32)
        index[self._sub_v, self._sub_u] = np.arange(n_rows, dtype=np.int32)
        self._index = index
        self._index_flat = index.ravel()
        # Table ranges run two cells past max_range so the along-ray correction sees the far end.
        self._table_max = self.max_range + 2.0 * grid.resolution
        self._quantum = self._table_max / float(np.iinfo(self._dtype).max)
        t0 = time.perf_counter()
        if pick:
            self._setup_pick(rows, cols, cache_dir if use_cache else None, use_cache)
        self._refiner: Refiner | None = None
        if refine:
            self._refiner = Refiner(
                self._blocked,
                grid.resolution,
                self.max_range,
                theta_bins,
                Path(cache_dir) if cache_dir is not None else default_cache_dir(),
                use_cache,
            )
        self.cache_path: Path | None = None
        self.from_cache = False
        self._table, self.accuracy = self._load_or_build(cache_dir, use_cache)
        self.build_time_s = time.perf_counter() - t0
        self._use_table(self._table)
        self.nbytes = int(self._table.nbytes + index.nbytes)
        if pick:
            self.nbytes += self._pick_nbytes
        if self._refiner is not None:
            self.nbytes += self._refiner.nbytes

    @property
    def rays_marched(self) -> int:
        """Refined rays marched from their start: blocked where the march would start."""
        return self._refiner.rays_marched if self._refiner is not None else 0

    def parameters(self) -> dict[str, Any]:
        return {
            **super().parameters(),
            "subdivisions": self.subdivisions,
            "theta_bins": self.theta_bins,
            "entry_bits": self.entry_bits,
            "pick": self.pick,
            "refine": self.refine,
        }

    def _cache_file(self, cache_dir: Path | str | None) -> Path:
        d = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        name = (
            f"lut-v{_LUT_VERSION}-{self.grid.digest[:20]}-b{self.theta_bins}-s{self.subdivisions}"
            f"-e{self.entry_bits}-p{PICK_CLASSES if self.pick else 0}-r{self.max_range:.4f}-u{int(self.unknown_is_obstacle)}.npy"
        )
        return d / name

    def _accuracy_file(self, path: Path) -> Path:
        """The accuracy figure beside a cached table: NAME.json, NAME-f3.json when refined
        (f: refine.py's REFINE_VERSION)."""
        tag = f"-f{REFINE_VERSION}" if self.refine else ""
        return path.with_name(path.stem + tag + ".json")

    def _load_or_build(self, cache_dir: Any, use_cache: bool) -> tuple[np.ndarray, float]:
        shape = (self._sub_u.size + 1, self.theta_bins)
        path = self._cache_file(cache_dir) if use_cache else None
        if path is not None and path.is_file():
            try:
                table = np.load(path, allow_pickle=False)
                # the unrefined figure is written with the table: no .json, no trusted table
                json.loads(path.with_suffix(".json").read_text())["accuracy"]
                if table.shape == shape and table.dtype == self._dtype:
                    self.cache_path = path
                    self.from_cache = True
                    return table, self._cached_accuracy(path, table)
            except (OSError, ValueError, KeyError, TypeError, EOFError):
                pass  # a corrupt, foreign or half-written cache entry is rebuilt and replaced
        table = self._build()
        self._use_table(table)
        accuracy = self._measure_accuracy()
        if path is not None:
            self._save(path, table, accuracy)
        return table, accuracy

    def _cached_accuracy(self, path: Path, table: np.ndarray) -> float:
        """This query's figure for a cached table; measured and added when not there yet."""
        try:
            accuracy = float(json.loads(self._accuracy_file(path).read_text())["accuracy"])
            if 0 <= accuracy <= 1:
                return accuracy
        except (OSError, ValueError, KeyError, TypeError):
            pass  # measured below
        self._use_table(table)
        accuracy = self._measure_accuracy()
        info = json.dumps({"accuracy": accuracy, "parameters": self.parameters()}).encode()
        with contextlib.suppress(OSError):  # else measured again next time
            _write_atomic(self._accuracy_file(path), lambda fh: fh.write(info))
        return accuracy

    def _use_table(self, table: np.ndarray) -> None:
        self._table = table
        self._flat = table.ravel()
        if self.pick:
            self._query = PickQuery(
                table,
                self._quantum,
                self._cell_row,
                self._pick,
                self._slide,
                self._blocked.shape,
                self.subdivisions,
                self.grid.resolution,
                self.max_range,
            )
            self._query.warm_up()
            if self._refiner is not None:
                self._refiner.warm_up(self._query)

    def _build(self) -> np.ndarray:
        """T[sub-cell, bin] for every free sub-cell centre and bin heading, one sweep per pair."""
        b, s, res = self.theta_bins, self.subdivisions, self.grid.resolution
        max_t = self._table_max / res
        reach = math.ceil(max_t) + 2  # pad so every step of a pattern stays on the array
        runs = np.pad(free_runs(self._blocked), ((0, 0), (reach, reach), (reach, reach)))
        if 2 * max_t + 4 < 255:
            # a pattern has < 2·max_t steps: uint8 run lengths cannot overflow in range_steps,
            # and gather half the bytes (the build is bound by those gathers)
            runs = np.minimum(runs, 255).astype(np.uint8)
        width = runs.shape[2]
        cells = (self._rows + 1 + reach) * width + (self._cols + 1 + reach)
        n_sub = s * s
        table = np.zeros((cells.size * n_sub + 1, b), dtype=self._dtype)
        # bins are filled into a bin-major block and written as whole row chunks: writing the
        # row-major table one column (bin) at a time would touch every cache line per bin
        block = min(b, 64)
        chunk = np.empty((block, cells.size * n_sub), dtype=self._dtype)
        for k in range(b):
            theta = k * (2.0 * math.pi / b)
            for c in range(n_sub):
                pattern = traversal_pattern((c % s + 0.5) / s, (c // s + 0.5) / s, theta, max_t)
                steps = range_steps(runs, cells, width, pattern, theta)
                # step n (1-based) → its entry distance; N + 1 (nothing hit) → the table's end
                t = np.concatenate([[0.0], pattern[2], [max_t]]) * res
                levels = np.rint(t / self._quantum).astype(self._dtype)
                chunk[k % block, c::n_sub] = levels.take(steps)
            if k % block == block - 1:
                table[:-1, k - block + 1 : k + 1] = chunk.T
        return table

    def _measure_accuracy(self) -> float:
        """Share of the fixed-seed sample within one cell of the exact traversal."""
        x, y, th = sample_rays(self.grid, ACCURACY_RAYS, _ACCURACY_SEED)
        if x.size == 0:
            return 1.0
        exact = ExactRayCaster(
            self.grid, self.max_range, unknown_is_obstacle=self.unknown_is_obstacle
        ).cast(x, y, th)
        return float(np.mean(np.abs(self.cast(x, y, th) - exact) <= self.grid.resolution))

    def _save(self, path: Path, table: np.ndarray, accuracy: float) -> None:
        """table → NAME.npy, its accuracy figure → NAME.json (the .npy loads at disk speed)."""
        info = {
            "accuracy": accuracy,
            "accuracy_rays": ACCURACY_RAYS,
            "parameters": self.parameters(),
        }
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # the figure first: a table without its .json is rebuilt, never trusted
            _write_atomic(self._accuracy_file(path), lambda fh: fh.write(json.dumps(info).encode()))
            if self.refine:  # the table's own marker (the unrefined figure, measured later)
                marker = json.dumps({"accuracy": -1.0, "parameters": {}}).encode()
                if not path.with_suffix(".json").is_file():
                    _write_atomic(path.with_suffix(".json"), lambda fh: fh.write(marker))
            _write_atomic(path, lambda fh: np.save(fh, table, allow_pickle=False))
            self.cache_path = path
        except OSError:
            pass  # no writable cache: the table still works and is rebuilt next time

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

    def _refine(self, *args: Any) -> np.ndarray:
        assert self._refiner is not None
        return self._refiner(self._query, *args)

    def _cast_grid(self, u: np.ndarray, v: np.ndarray, phi: np.ndarray) -> np.ndarray:
        if self.refine:
            return self._refine(u, v, phi, np.zeros(1))[:, 0]
        if self.pick:
            if KERNEL_AVAILABLE:
                return self._query.compiled(u, v, phi, np.zeros(1))[:, 0]
            return self._query(u, v, phi, np.zeros(1))[:, 0].astype(np.float64)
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
            return self._cast_poses_block(poses, angles).astype(np.float64, copy=False)
        out = np.empty((poses.shape[0], angles.size))
        for start in range(0, poses.shape[0], block):
            out[start : start + block] = self._cast_poses_block(
                poses[start : start + block], angles
            )
        return out

    def cast_poses_scaled(
        self, poses: np.ndarray, angles: np.ndarray, scale: float, offset: float
    ) -> np.ndarray:
        """scale · z* + offset, (M, B) float32, for a block of poses (as cast_poses): the beam
        model's table bins + ½ straight from the pick's query, with no pass of its own."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        if not self.pick:
            z = self._cast_poses_block(poses, angles).astype(np.float32)
            z *= np.float32(scale)
            z += np.float32(offset)
            return z
        u, v = self.grid.world_to_grid(poses[:, 0], poses[:, 1])
        phi = poses[:, 2] - self.grid.origin[2]
        if self.refine:
            return self._refine(u + 1.0, v + 1.0, phi, angles, scale, offset).astype(np.float32)
        return self._query(u + 1.0, v + 1.0, phi, angles, scale, offset)

    def sum_table_poses(
        self,
        poses: np.ndarray,
        angles: np.ndarray,
        scale: float,
        offset: float,
        table: np.ndarray,
        offsets: np.ndarray,
    ) -> np.ndarray:
        """(M,) Σ_j table[offsets[j] + ⌊scale · z*(pose, angle j) + offset⌋] (float64), for
        a block of poses: the beam model's log-likelihood straight from the pick's query
        (compiled, pick_kernel.py, when numba is installed). table: flat float32;
        offsets: (B,) int32."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        if not self.pick:
            j = self.cast_poses_scaled(poses, angles, scale, offset).astype(np.int32)
            j += offsets[None, :]
            return table.take(j).sum(axis=1, dtype=np.float64)
        u, v = self.grid.world_to_grid(poses[:, 0], poses[:, 1])
        phi = poses[:, 2] - self.grid.origin[2]
        if self.refine:
            return self._refine(u + 1.0, v + 1.0, phi, angles, scale, offset, (table, offsets))
        return self._query.log_sum(u + 1.0, v + 1.0, phi, angles, scale, offset, table, offsets)

    def _cast_poses_block(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        u, v = self.grid.world_to_grid(poses[:, 0], poses[:, 1])
        if self.refine:
            return self._refine(u + 1.0, v + 1.0, poses[:, 2] - self.grid.origin[2], angles)
        if self.pick:
            phi = poses[:, 2] - self.grid.origin[2]
            if KERNEL_AVAILABLE:
                return self._query.compiled(u + 1.0, v + 1.0, phi, angles)
            return self._query(u + 1.0, v + 1.0, phi, angles)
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

    # -- the pick (pick.py): read the candidate sample closest across the ray ------------------

    def _setup_pick(
        self, rows: np.ndarray, cols: np.ndarray, cache_dir: Any, use_cache: bool
    ) -> None:
        s, b, res = self.subdivisions, self.theta_bins, self.grid.resolution
        hp, wp = self._blocked.shape
        cell_row = np.full((hp, wp), -1, dtype=np.int64)
        cell_row[rows + 1, cols + 1] = np.arange(rows.size) * (s * s)
        self._cell_row = cell_row.ravel()
        self._nb_offsets = np.array([dj * wp + di for di, dj in NEIGHBOURS], dtype=np.int64)
        self._pick = self._load_pick(cache_dir, use_cache).ravel()
        # slide of each candidate's sample along the bin heading, metres from the cell corner
        theta = np.arange(b) * (2.0 * math.pi / b)
        cand = candidate_offsets(s)
        self._slide = (
            np.outer(np.cos(theta), cand[:, 0]) + np.outer(np.sin(theta), cand[:, 1])
        ) * res
        self._slide_flat = self._slide.ravel()
        self._pick_nbytes = int(self._pick.nbytes + self._cell_row.nbytes + self._slide.nbytes)

    def _load_pick(self, cache_dir: Any, use_cache: bool) -> np.ndarray:
        """pick_table(s, B), kept beside the tables: it takes 0.5-2 s to compute, not 20 ms to load."""
        s, b = self.subdivisions, self.theta_bins
        shape = (256, PICK_CLASSES**2, b)
        d = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        path = d / f"pick-v1-s{s}-b{b}-q{PICK_CLASSES}.npy"
        if use_cache and path.is_file():
            try:
                table = np.load(path, allow_pickle=False)
                if table.shape == shape and table.dtype == np.uint8:
                    return table
            except (OSError, ValueError, EOFError):
                pass  # rebuilt below
        table = pick_table(s, b)
        if use_cache:
            try:
                d.mkdir(parents=True, exist_ok=True)
                _write_atomic(path, lambda fh: np.save(fh, table, allow_pickle=False))
            except OSError:
                pass  # computed again next time
        return table

    def _pick_block_reference(
        self, u: np.ndarray, v: np.ndarray, phi: np.ndarray, angles: np.ndarray
    ) -> np.ndarray:
        """z* (M, B) float64 for padded-grid points u, v (M,) at headings phi (M,) + angles (B,):
        the first, plainer version of the pick's query (pick_query.py is the fast one)."""
        s2 = self.subdivisions**2
        n_cand = len(NEIGHBOURS) * s2
        b, res, q = self.theta_bins, self.grid.resolution, PICK_CLASSES
        hp, wp = self._blocked.shape
        u = np.nan_to_num(u, nan=-1.0, posinf=-1.0, neginf=-1.0)
        v = np.nan_to_num(v, nan=-1.0, posinf=-1.0, neginf=-1.0)
        fi, fj = np.floor(u), np.floor(v)
        # a live start is a free cell, so never on the blocked rim: its neighbours are on the grid
        inside = (fi >= 1) & (fi < wp - 1) & (fj >= 1) & (fj < hp - 1)
        cell = np.where(inside, fj * wp + fi, wp + 1).astype(np.int64)
        nb = self._cell_row.take(cell[:, None] + self._nb_offsets[None, :])  # (M, 9)
        live = inside & (nb[:, 0] >= 0)
        mask = (nb[:, 1:] >= 0) @ (1 << np.arange(8))
        fu, fv = u - fi, v - fj
        cls = np.minimum((fv * q).astype(np.int64), q - 1) * q + np.minimum(
            (fu * q).astype(np.int64), q - 1
        )
        two_pi = 2.0 * math.pi
        phi = np.mod(phi, two_pi)
        scale = b / two_pi
        turns = np.ceil(max(0.0, -float(angles.min(initial=0.0))) / two_pi) + 1.0
        k = ((phi * scale)[:, None] + (angles * scale + (turns * b + 0.5))[None, :]).astype(
            np.int64
        )
        k &= b - 1
        code = self._pick.take(k + ((mask * (q * q) + cls) * b)[:, None])
        # table row × b of every candidate per pose; a dead pose reads the all-zero last row
        rows = (np.repeat(nb, s2, axis=1) + np.tile(np.arange(s2), len(NEIGHBOURS))) * b
        rows[~live] = (self._table.shape[0] - 1) * b
        at = rows.ravel().take(code + (np.arange(u.size) * n_cand)[:, None])
        z = np.multiply(self._flat.take(at + k), self._quantum)
        z += self._slide_flat.take(k * n_cand + code)
        c, sn = np.cos(phi), np.sin(phi)
        # (p − corner)·d with d = (cos(φ+α), sin(φ+α)): a rank-2 product, as in _cast_poses_block
        fu_m, fv_m = fu * res, fv * res
        z -= np.column_stack([fu_m * c + fv_m * sn, fv_m * c - fu_m * sn]) @ np.vstack(
            [np.cos(angles), np.sin(angles)]
        )
        np.clip(z, 0.0, self.max_range, out=z)
        z[~live] = 0.0
        return z
