"""The pick's query (pick.py) as few numpy passes as it takes: float32 ranges, int32 indices.

For M poses × B beams the work is a chain of gathers over (M, B) arrays — the θ bin, the
candidate (pick table), the candidate's table row, the table entry, the candidate's slide
along the bin heading — and one rank-2 product for the pose's own offset along the ray.
What makes it about twice as fast as the first version (LutRayCaster._pick_block_reference,
which it equals to float32 rounding, tests/test_raycast_pick.py):
- every (M, B) index is int32 and every range float32 (half the bytes per pass);
- the candidates' table rows are built per pose (M, 9 · s²), never per ray;
- each pass writes into a preallocated buffer (no temporaries), and the θ-bin arithmetic
  is one fused add into float64 and one cast;
- the dead-pose fix-ups run only when a pose is dead.
"""

from __future__ import annotations

import importlib.util
import math
import threading
from typing import Any

import numpy as np

from estimator.raycast.pick import NEIGHBOURS, PICK_CLASSES

__all__ = ["KERNEL_AVAILABLE", "PickQuery"]

# the compiled kernels (pick_kernel.py) need numba; without it the numpy passes serve
KERNEL_AVAILABLE = importlib.util.find_spec("numba") is not None


class PickQuery:
    """z* (M, B) float32 for padded-grid points by the pick, from a LutRayCaster's arrays.

    table: (rows, B) entries (last row all zeros: blocked); quantum: metres per entry step;
    cell_row: (hp · wp,) first table row of each padded cell (−1: blocked); pick: flat
    pick_table(s, B); slide: (B, 9 · s²) metres of each candidate's sample along the bin
    heading from its query cell's corner; shape: (hp, wp) of the padded grid.
    """

    def __init__(
        self,
        table: np.ndarray,
        quantum: float,
        cell_row: np.ndarray,
        pick: np.ndarray,
        slide: np.ndarray,
        shape: tuple[int, int],
        subdivisions: int,
        resolution: float,
        max_range: float,
    ) -> None:
        self.bins = int(table.shape[1])
        if table.size >= 2**31:
            raise ValueError("the table has more than 2^31 entries: int32 indices overflow")
        self.flat = table.ravel()
        self.dead_row = (table.shape[0] - 1) * self.bins
        self.quantum = np.float32(quantum)
        self.cell_row = cell_row.astype(np.int32)
        self.pick = pick.ravel()
        self.slide64 = np.ascontiguousarray(slide, dtype=np.float64).ravel()
        self.hp, self.wp = shape
        self.s2 = subdivisions * subdivisions
        self.n_cand = len(NEIGHBOURS) * self.s2
        self.nb_offsets = np.array([dj * self.wp + di for di, dj in NEIGHBOURS], dtype=np.int64)
        self.sub_b = np.arange(self.s2, dtype=np.int32) * self.bins  # a candidate's sub-cell
        self.res = float(resolution)
        self.max_range = np.float32(max_range)
        self._local = threading.local()
        self._slides: dict[tuple[float, float, str], np.ndarray] = {}

    def _per_pose(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, ...]:
        """Per pose: live, pick-table base (int32), candidate rows × B (M, 9·s²) int32, fu, fv."""
        q, b = PICK_CLASSES, self.bins
        if not np.isfinite(u.sum() + v.sum()):  # a non-finite pose lands off the grid (range 0)
            u = np.nan_to_num(u, nan=-1.0, posinf=-1.0, neginf=-1.0)
            v = np.nan_to_num(v, nan=-1.0, posinf=-1.0, neginf=-1.0)
        fi, fj = np.floor(u), np.floor(v)
        inside = (fi >= 1) & (fi < self.wp - 1) & (fj >= 1) & (fj < self.hp - 1)
        cell = fj * self.wp + fi
        if not inside.all():
            cell[~inside] = self.wp + 1
        nb = self.cell_row.take(cell.astype(np.int64)[:, None] + self.nb_offsets[None, :])
        live = nb[:, 0] >= 0
        live &= inside
        # free-neighbour mask: bit n − 1 ↔ neighbour n (pick.py), one byte per pose
        mask = np.packbits(nb[:, 1:] >= 0, axis=1, bitorder="little")[:, 0].astype(np.int32)
        fu, fv = u - fi, v - fj
        cls = np.minimum((fv * q).astype(np.int32), q - 1)
        cls *= q
        cls += np.minimum((fu * q).astype(np.int32), q - 1)
        mask *= q * q
        mask += cls
        mask *= b
        rows = (nb * b)[:, :, None] + self.sub_b
        rows = rows.reshape(nb.shape[0], -1)
        if not live.all():
            rows[~live] = self.dead_row
        return live, mask, rows, fu, fv

    def _scratch(self, m: int, n_beams: int) -> tuple[np.ndarray, ...]:
        """Per-thread (M, B) buffers, reused while the shape stays: a fresh megabyte-sized
        temporary costs its page faults on every call (a caster may serve several threads)."""
        key = (m, n_beams)
        bufs = getattr(self._local, "bufs", None)
        if bufs is None or bufs[0] != key:
            shape = (m, n_beams)
            bufs = (
                key,
                np.empty(shape, np.int32),
                np.empty(shape, np.int32),
                np.empty(shape, np.int32),
                np.empty(shape, np.uint8),
                np.empty(shape, self.flat.dtype),
                np.empty(shape, np.float32),
            )
            self._local.bufs = bufs
        return bufs[1:]

    def __call__(
        self,
        u: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        angles: np.ndarray,
        scale: float = 1.0,
        offset: float = 0.0,
    ) -> np.ndarray:
        """z* (M, B) float32 (a new array) for padded-grid points u, v (M,) at headings
        phi (M,) + angles (B,), as ``scale · z* + offset`` (the beam model asks for its table's
        bins + ½, so that truncation gives the nearest bin); clipped to [0, max_range] first."""
        m, n_beams = u.size, angles.size
        b, n_cand = self.bins, self.n_cand
        live, base, rows, fu, fv = self._per_pose(u, v)
        k, idx, at, code, level, along = self._scratch(m, n_beams)
        phi = np.mod(phi, 2.0 * math.pi)
        bin_scale, beam_bins = self._beam_bins(angles)
        # the sum is cast to int32 as it is written
        np.add((phi * bin_scale)[:, None], beam_bins[None, :], out=k, casting="unsafe")
        k &= b - 1
        np.add(k, base[:, None], out=idx)
        self.pick.take(idx, out=code)  # the candidate per ray
        np.add(code, (np.arange(m, dtype=np.int32) * n_cand)[:, None], out=idx)
        rows.ravel().take(idx, out=at)
        at += k
        self.flat.take(at, out=level)
        np.multiply(k, n_cand, out=idx)
        idx += code
        z = self._slide_for(scale, offset).take(idx)
        np.multiply(level, self.quantum * np.float32(scale), out=along)
        z += along
        # (p − corner)·d with d = (cos(φ+α), sin(φ+α)) = A cos α + C sin α: a rank-2 product
        c, sn = np.cos(phi), np.sin(phi)
        fu_m, fv_m = fu * (self.res * scale), fv * (self.res * scale)
        a = np.column_stack([fu_m * c + fv_m * sn, fv_m * c - fu_m * sn]).astype(np.float32)
        d = np.vstack([np.cos(angles), np.sin(angles)]).astype(np.float32)
        np.matmul(a, d, out=along)
        z -= along
        np.clip(z, np.float32(offset), np.float32(self.max_range * scale + offset), out=z)
        if not live.all():
            z[~live] = np.float32(offset)
        return z

    def _beam_bins(self, angles: np.ndarray) -> tuple[float, np.ndarray]:
        """Bins per radian, and each beam's angle in bins plus whole turns and ½, for both the
        numpy passes and the kernels: bin k = ⌊φ · bins/2π + that⌋ mod bins is round((φ + α)/Δθ)
        mod bins, the turns keeping every sum positive so that truncation is the floor."""
        two_pi = 2.0 * math.pi
        bin_scale = self.bins / two_pi
        turns = math.ceil(max(0.0, -float(angles.min(initial=0.0))) / two_pi) + 1.0
        return bin_scale, angles * bin_scale + (turns * self.bins + 0.5)

    def _slide_for(self, scale: float, offset: float, dtype: Any = np.float32) -> np.ndarray:
        """The slide table as scale · slide + offset, computed once per (scale, offset, dtype)."""
        key = (float(scale), float(offset), np.dtype(dtype).str)
        table = self._slides.get(key)
        if table is None:
            table = (self.slide64 * scale + offset).astype(dtype)
            if len(self._slides) < 8:
                self._slides[key] = table
        return table

    def _kernel_args(
        self,
        u: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        angles: np.ndarray,
        scale: float,
        offset: float,
    ) -> tuple[Any, ...]:
        """The arguments of the compiled kernels (pick_kernel.py) but the outputs."""
        bin_scale, beam_bins = self._beam_bins(angles)
        geo = np.array(
            [self.wp, self.hp, self.s2, self.bins, self.res * scale, bin_scale, self.dead_row],
            float,
        )
        beams = np.zeros((5, max(2, angles.size)))  # rows 3-4 hold two numbers each
        beams[0, : angles.size] = beam_bins
        beams[1, : angles.size], beams[2, : angles.size] = np.cos(angles), np.sin(angles)
        beams[3, :2] = offset, float(self.max_range) * scale + offset
        beams[4, 0] = float(self.quantum) * scale
        return (
            np.ascontiguousarray(u, dtype=np.float64),
            np.ascontiguousarray(v, dtype=np.float64),
            np.ascontiguousarray(phi, dtype=np.float64),
            geo,
            self.cell_row,
            self.nb_offsets,
            self.pick,
            self.flat,
            self._slide_for(scale, offset, np.float64),
            beams,
        )

    def compiled(
        self,
        u: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        angles: np.ndarray,
        scale: float = 1.0,
        offset: float = 0.0,
    ) -> np.ndarray:
        """:meth:`__call__` by the compiled kernel, in float64 (needs pick_kernel.AVAILABLE)."""
        from estimator.raycast import pick_kernel

        out = np.empty((u.size, angles.size))
        return pick_kernel.ranges(self._kernel_args(u, v, phi, angles, scale, offset), out)

    def log_sum(
        self,
        u: np.ndarray,
        v: np.ndarray,
        phi: np.ndarray,
        angles: np.ndarray,
        scale: float,
        offset: float,
        log_table: np.ndarray,
        offsets: np.ndarray,
    ) -> np.ndarray:
        """(M,) float64 Σ_j log_table[offsets[j] + ⌊scale · z* + offset⌋]: the beam model's
        sum in one compiled pass when numba is there, else the numpy query and a gather."""
        if KERNEL_AVAILABLE:
            from estimator.raycast import pick_kernel

            out = np.empty(u.size)
            args = self._kernel_args(u, v, phi, angles, scale, offset)
            return pick_kernel.log_sum(args, log_table, offsets, out)
        j = self(u, v, phi, angles, scale, offset).astype(np.int32)
        j += offsets[None, :]
        return log_table.take(j).sum(axis=1, dtype=np.float64)

    def warm_up(self) -> None:
        """Compile the kernels for this table's entry type (or load them from numba's cache)
        on one pose, so the first scan does not wait for it."""
        if not KERNEL_AVAILABLE:
            return
        one = np.array([1.5])
        self.compiled(one, one, np.zeros(1), np.zeros(2))
        self.log_sum(one, one, np.zeros(1), np.zeros(2), 1.0, 0.5, np.zeros(8, np.float32),
                     np.zeros(2, np.int32))  # fmt: skip
