"""The pick's query (pick.py) compiled: one loop over poses × beams, with numba.

It computes what PickQuery's numpy passes compute (pick_query.py): per pose its cell, the
free-neighbour mask, the position class, its candidates' table rows and its offset from the
cell's corner; per ray the θ bin, the candidate, the table entry, the candidate's slide
along the bin heading, the pose's own offset along the ray and the clip — in registers
instead of through a dozen (M, B) arrays in memory. ``log_sum`` also reads the beam model's
log-density table on the spot and adds each beam's term to its pose's sum, so the (M, B)
ranges never exist. Why numba earns its dependency: docs/estimator.md ("Performance").

This module imports numba: pick_query.py imports it only when numba is installed
(``KERNEL_AVAILABLE``) and a pick table is built; without numba the callers use the numpy
passes, which give the same ranges to float32 rounding (tests/test_pick_kernel.py). The
kernels compile on first use (10-20 s on the loaded 2-core machine) and are cached beside
this file (numba's ``cache=True``): later processes load them in about 2 s. LutRayCaster
warms them up when it builds or loads a pick table, before the first scan.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["log_sum", "log_sum_refined", "ranges", "ranges_refined"]

import numba

from estimator.raycast.march_kernel import BLOCKED_CODE, march_ray_coded

_Q = 8  # pick.PICK_CLASSES (position classes per cell side)


def _pose(
    m: int, u: Any, v: Any, phi: Any, geo: Any, cell_row: Any, nb_off: Any, rows: Any
) -> tuple[bool, int, float, float, float]:
    """Pose m: (live, pick-table base, bin of φ, a0, a1); fills rows (9·s²,) with the
    candidates' first entries (table row × bins). geo: (wp, hp, s², bins, res·scale,
    bins / 2π, dead entry)."""
    wp, hp, s2, b = int(geo[0]), int(geo[1]), int(geo[2]), int(geo[3])
    um, vm = u[m], v[m]
    if not (math.isfinite(um) and math.isfinite(vm)):
        return False, 0, 0.0, 0.0, 0.0
    fi, fj = math.floor(um), math.floor(vm)
    if fi < 1 or fi >= wp - 1 or fj < 1 or fj >= hp - 1:
        return False, 0, 0.0, 0.0, 0.0
    cell = int(fj) * wp + int(fi)
    if cell_row[cell] < 0:
        return False, 0, 0.0, 0.0, 0.0
    mask = 0
    for n in range(9):
        first = cell_row[cell + nb_off[n]]
        if n > 0 and first >= 0:
            mask |= 1 << (n - 1)
        for sub in range(s2):
            rows[n * s2 + sub] = (first + sub) * b
    fu, fv = um - fi, vm - fj
    cls = min(int(fv * _Q), _Q - 1) * _Q + min(int(fu * _Q), _Q - 1)
    p = phi[m] % (2.0 * math.pi)
    c, s = math.cos(p), math.sin(p)
    fu_m, fv_m = fu * geo[4], fv * geo[4]
    return True, (mask * _Q * _Q + cls) * b, p * geo[5], fu_m * c + fv_m * s, fv_m * c - fu_m * s


def _ray(k: int, a0: float, a1: float, j: int, rows: Any, tabs: Any, beams: Any) -> float:
    """The scaled range of one live ray at bin k: slide + entry · quantum − (p − corner)·d."""
    pick, flat, slide, n_cand = tabs[0], tabs[1], tabs[2], rows.shape[0]
    c = pick[tabs[3] + k]
    z = slide[k * n_cand + c] + flat[rows[c] + k] * beams[4, 0]
    return z - (a0 * beams[1, j] + a1 * beams[2, j])


def _ranges(
    u: Any, v: Any, phi: Any, geo: Any, cell_row: Any, nb_off: Any, pick: Any, flat: Any,
    slide: Any, beams: Any, out: Any,
) -> None:  # fmt: skip
    """out[m, j]: clip(scale · z* + offset) of pose m, beam j. beams: (5, B) rows — bin
    offset of each angle, cos, sin, then [lo, hi] and [quantum · scale, 0] in columns 0-1."""
    n_cand = 9 * int(geo[2])
    rows = np.empty(n_cand, dtype=np.int64)
    mask, lo, hi = int(geo[3]) - 1, beams[3, 0], beams[3, 1]
    for m in range(u.shape[0]):
        live, base, kp, a0, a1 = _pose(m, u, v, phi, geo, cell_row, nb_off, rows)
        if not live:
            out[m, :] = lo
            continue
        tabs = (pick, flat, slide, base)
        for j in range(out.shape[1]):
            k = int(kp + beams[0, j]) & mask
            out[m, j] = min(max(_ray(k, a0, a1, j, rows, tabs, beams), lo), hi)


def _log_sum(
    u: Any, v: Any, phi: Any, geo: Any, cell_row: Any, nb_off: Any, pick: Any, flat: Any,
    slide: Any, beams: Any, log_table: Any, offsets: Any, out: Any,
) -> None:  # fmt: skip
    """out[m] = Σ_j log_table[offsets[j] + ⌊range of _ranges⌋] (the bins + ½ are the range)."""
    n_cand = 9 * int(geo[2])
    rows = np.empty(n_cand, dtype=np.int64)
    mask, lo, hi = int(geo[3]) - 1, beams[3, 0], beams[3, 1]
    for m in range(u.shape[0]):
        live, base, kp, a0, a1 = _pose(m, u, v, phi, geo, cell_row, nb_off, rows)
        acc = 0.0
        if not live:
            for j in range(offsets.shape[0]):
                acc += log_table[offsets[j] + int(lo)]
            out[m] = acc
            continue
        tabs = (pick, flat, slide, base)
        for j in range(offsets.shape[0]):
            k = int(kp + beams[0, j]) & mask
            z = min(max(_ray(k, a0, a1, j, rows, tabs, beams), lo), hi)
            acc += log_table[offsets[j] + int(z)]
        out[m] = acc


def _code_at(codes: Any, width: int, pu: float, pv: float) -> int:
    """The safe code (march_kernel.py) of the cell at padded-grid (pu, pv); off the grid: blocked."""
    if not (0 <= pu < width and 0 <= pv < codes.shape[0] // width):
        return BLOCKED_CODE
    return int(codes[int(pv) * width + int(pu)])


def _refined(
    kf: float, a0: float, a1: float, j: int, rows: Any, tabs: Any, beams: Any, pose: Any,
    grids: Any, ref: Any,
) -> float:  # fmt: skip
    """The refined scaled range of one live ray (refine.py); kf: its heading in bins (≥ 0);
    pose: (u, v, cos φ, sin φ); grids: (safe_codes,) (march_kernel.py); ref: (wp, max_t,
    margin, res · scale, offset, bins − 1, rays marched so far, rays marched from the start
    so far, agreement in cells)."""
    lo, hi, mask = beams[3, 0], beams[3, 1], int(ref[5])
    k0 = int(kf)
    z0 = min(max(_ray(k0 & mask, a0, a1, j, rows, tabs, beams), lo), hi)
    z1 = min(max(_ray((k0 + 1) & mask, a0, a1, j, rows, tabs, beams), lo), hi)
    ca, sa = beams[1, j], beams[2, j]
    dx = pose[2] * ca - pose[3] * sa
    dy = pose[3] * ca + pose[2] * sa
    codes, width, unit = grids[0], int(ref[0]), ref[3]
    c0, c1 = (z0 - ref[4]) / unit, (z1 - ref[4]) / unit  # cells
    if abs(c1 - c0) <= ref[8]:
        # the bins nearly agree: their interpolation, if the ray itself ends there (a free
        # cell one cell before, a blocked one half a cell after, or the range's end)
        ci = c0 + (kf - k0) * (c1 - c0)
        back = max(ci - 1.0, 0.0)
        if _code_at(codes, width, pose[0] + back * dx, pose[1] + back * dy) != BLOCKED_CODE:
            past = ci + 0.5
            end = _code_at(codes, width, pose[0] + past * dx, pose[1] + past * dy)
            if end == BLOCKED_CODE or ci >= ref[1] - 1.0:
                return min(max(ci * unit + ref[4], lo), hi)
    ref[6] += 1.0
    t0 = max(min(c0, c1) - ref[2], 0.0)
    pu, pv = pose[0] + t0 * dx, pose[1] + t0 * dy
    if t0 > 0.0 and _code_at(codes, width, pu, pv) == BLOCKED_CODE:
        ref[7] += 1.0  # it met something before both bin rays did: from the start
        t = march_ray_coded(codes, width, pose[0], pose[1], dx, dy, ref[1])
    else:
        t = t0 + march_ray_coded(codes, width, pu, pv, dx, dy, ref[1] - t0)
    return min(max(t * unit + ref[4], lo), hi)


def _ranges_refined(
    u: Any, v: Any, phi: Any, geo: Any, cell_row: Any, nb_off: Any, pick: Any, flat: Any,
    slide: Any, beams: Any, codes: Any, ref: Any, out: Any,
) -> None:  # fmt: skip
    """_ranges with the refined query (_refined) for every live ray."""
    rows = np.empty(9 * int(geo[2]), dtype=np.int64)
    lo = beams[3, 0]
    grids = (codes,)
    pose = np.empty(4)
    for m in range(u.shape[0]):
        live, base, kp, a0, a1 = _pose(m, u, v, phi, geo, cell_row, nb_off, rows)
        if not live:
            out[m, :] = lo
            continue
        pose[0], pose[1], pose[2], pose[3] = u[m], v[m], math.cos(phi[m]), math.sin(phi[m])
        tabs = (pick, flat, slide, base)
        for j in range(out.shape[1]):
            kf = kp + beams[0, j] - 0.5
            out[m, j] = _refined(kf, a0, a1, j, rows, tabs, beams, pose, grids, ref)


def _log_sum_refined(
    u: Any, v: Any, phi: Any, geo: Any, cell_row: Any, nb_off: Any, pick: Any, flat: Any,
    slide: Any, beams: Any, codes: Any, ref: Any, log_table: Any, offsets: Any, out: Any,
) -> None:  # fmt: skip
    """_log_sum with the refined query (_refined) for every live ray."""
    rows = np.empty(9 * int(geo[2]), dtype=np.int64)
    lo = beams[3, 0]
    grids = (codes,)
    pose = np.empty(4)
    for m in range(u.shape[0]):
        live, base, kp, a0, a1 = _pose(m, u, v, phi, geo, cell_row, nb_off, rows)
        acc = 0.0
        if not live:
            for j in range(offsets.shape[0]):
                acc += log_table[offsets[j] + int(lo)]
            out[m] = acc
            continue
        pose[0], pose[1], pose[2], pose[3] = u[m], v[m], math.cos(phi[m]), math.sin(phi[m])
        tabs = (pick, flat, slide, base)
        for j in range(offsets.shape[0]):
            kf = kp + beams[0, j] - 0.5
            z = _refined(kf, a0, a1, j, rows, tabs, beams, pose, grids, ref)
            acc += log_table[offsets[j] + int(z)]
        out[m] = acc


_jit = numba.njit(cache=True, nogil=True, boundscheck=False)
_pose = _jit(_pose)
_ray = _jit(_ray)
_ranges_c: Any = _jit(_ranges)
_log_sum_c: Any = _jit(_log_sum)
_code_at = _jit(_code_at)
_refined = _jit(_refined)
_ranges_refined_c: Any = _jit(_ranges_refined)
_log_sum_refined_c: Any = _jit(_log_sum_refined)


def ranges(args: tuple[Any, ...], out: np.ndarray) -> np.ndarray:
    """Run the compiled range kernel on PickQuery's prepared arguments (pick_query.py)."""
    _ranges_c(*args, out)
    return out


def log_sum(
    args: tuple[Any, ...], log_table: np.ndarray, offsets: np.ndarray, out: np.ndarray
) -> np.ndarray:
    """Run the compiled fused kernel: Σ over beams of log_table[offsets[j] + bin] per pose."""
    _log_sum_c(*args, log_table, offsets, out)
    return out


def ranges_refined(
    args: tuple[Any, ...], refine: tuple[np.ndarray, np.ndarray], out: np.ndarray
) -> np.ndarray:
    """The range kernel with the refined query; refine: (safe_codes flat uint8, ref float64
    (9,)), as refine.py prepares them (ref[6], ref[7] count the rays marched)."""
    _ranges_refined_c(*args, *refine, out)
    return out


def log_sum_refined(
    args: tuple[Any, ...],
    refine: tuple[np.ndarray, np.ndarray],
    log_table: np.ndarray,
    offsets: np.ndarray,
    out: np.ndarray,
) -> np.ndarray:
    """The fused kernel with the refined query (see ranges_refined)."""
    _log_sum_refined_c(*args, *refine, log_table, offsets, out)
    return out
