"""Exact ranges from every free (sub-)cell at one heading at once: the lookup table's builder.

A ray that starts at the same point of its cell — (i + fx, j + fy) — and runs at the same
heading θ crosses the same sequence of cell boundaries whatever the cell (i, j): the steps of
the Amanatides & Woo traversal, as cell offsets (a_n, b_n) from the start cell and entry
distances t_n, do not depend on i or j. So one ``traversal_pattern`` per (start point in the
cell, θ) serves every cell, and the range from cell c is t_n* for the first step n* whose cell
c + (a_n*, b_n*) is blocked.

The steps group into runs along the heading's major axis (a row for |cos θ| ≥ |sin θ|, else a
column): within a run the cells are consecutive, so the first blocked cell of the run seen
from c is read off ``free_runs`` — how many free cells follow each cell in that direction —
with one gather per run for all cells at once. ``range_steps_reference`` is the same
computation, one cell and one step at a time.

Why this is not estimator/raycast/traversal.py's walk: that one follows one ray from one pose;
the table needs the steps as offsets that hold for every cell at once, which a per-ray walk
cannot give. tests/test_raycast.py checks the tables built from these patterns against
traversal.py's ``raycast_reference``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["free_runs", "range_steps", "range_steps_reference", "traversal_pattern"]

# direction order of free_runs: +x, −x, +y, −y
_PX, _NX, _PY, _NY = range(4)


def traversal_pattern(
    fx: float, fy: float, theta: float, max_t: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cells a ray from (fx, fy) in cell (0, 0) at heading theta enters before max_t (cells).

    Returns a (N,) int64 column offsets, b (N,) int64 row offsets and t (N,) float64 entry
    distances in cells, in the order entered; ties step in x first, as raycast_reference does.
    """
    dx, dy = math.cos(theta), math.sin(theta)
    step_i = 1 if dx > 0 else -1
    step_j = 1 if dy > 0 else -1
    t_x = math.inf if dx == 0 else ((1.0 - fx) if dx > 0 else -fx) / dx
    t_y = math.inf if dy == 0 else ((1.0 - fy) if dy > 0 else -fy) / dy
    dt_x = math.inf if dx == 0 else 1.0 / abs(dx)
    dt_y = math.inf if dy == 0 else 1.0 / abs(dy)
    i = j = 0
    a, b, t = [], [], []
    while True:
        if t_x <= t_y:
            tn, i, t_x = t_x, i + step_i, t_x + dt_x
        else:
            tn, j, t_y = t_y, j + step_j, t_y + dt_y
        if tn >= max_t:
            break
        a.append(i)
        b.append(j)
        t.append(tn)
    return np.array(a, dtype=np.int64), np.array(b, dtype=np.int64), np.array(t)


def free_runs(blocked: np.ndarray) -> np.ndarray:
    """(4, H, W) uint16: free cells from each cell on, going +x, −x, +y, −y (0 on a blocked cell).

    Capped at 65535; the outermost rows and columns of ``blocked`` must be blocked (the rim of
    base.blocked_mask), so every run ends on the grid.
    """
    out = np.empty((4, *blocked.shape), dtype=np.uint16)
    for axis, t_first in ((1, False), (0, True)):
        b = blocked.T if t_first else blocked
        n = b.shape[1]
        idx = np.arange(n)
        nxt = np.minimum.accumulate(np.where(b, idx, n)[:, ::-1], axis=1)[:, ::-1]
        prv = np.maximum.accumulate(np.where(b, idx, -1), axis=1)
        fwd = np.minimum(nxt - idx, 65535).astype(np.uint16)
        bwd = np.minimum(idx - prv, 65535).astype(np.uint16)
        k = _PX if axis == 1 else _PY
        out[k] = fwd.T if t_first else fwd
        out[k + 1] = bwd.T if t_first else bwd
    return out


def _runs(a: np.ndarray, b: np.ndarray, x_major: bool) -> list[tuple[int, int, int, int]]:
    """(first step, length, column offset, row offset) of each run of the pattern's steps."""
    minor = b if x_major else a
    starts = np.flatnonzero(np.r_[True, minor[1:] != minor[:-1]]) if minor.size else minor
    ends = np.r_[starts[1:], minor.size]
    return [(int(s), int(e - s), int(a[s]), int(b[s])) for s, e in zip(starts, ends, strict=True)]


def range_steps(
    runs: np.ndarray, cells: np.ndarray, width: int, pattern: tuple[np.ndarray, ...], theta: float
) -> np.ndarray:
    """First blocked step n* (1-based; N + 1 when none) of one pattern from every given cell.

    runs: free_runs of the blocked mask (uint16, or uint8 when the pattern has < 250 steps),
    padded by at least the pattern's reach on every side;
    cells: (K,) int64 flat indices into runs[d] (row-major, row length width);
    pattern: (a, b, t) from traversal_pattern. Returns (K,) uint16.
    """
    a, b, _ = pattern
    dx, dy = math.cos(theta), math.sin(theta)
    x_major = abs(dx) >= abs(dy)
    direction = (_PX if dx > 0 else _NX) if x_major else (_PY if dy > 0 else _NY)
    flat = runs[direction].ravel()
    # state == first step of the next run + 1 while no run has hit yet; a hit leaves it at
    # n* ≤ that run's last step, which no later run start equals (one where, no masking)
    # gather through a view that starts at the run's offset: no index arithmetic per run
    base = int(cells.min()) if cells.size else 0
    ids = np.arange(cells.size)
    where = cells - base
    state = np.ones(cells.size, dtype=np.uint16)
    out = np.full(cells.size, a.size + 1, dtype=np.uint16)
    for r, (first, length, da, db) in enumerate(_runs(a, b, x_major)):
        seen = flat[base + db * width + da :].take(where)
        np.minimum(seen, length, out=seen)
        seen += first + 1
        alive = state == first + 1
        np.copyto(state, seen, where=alive)
        if r % 4 == 3:
            # drop finished rays once a good share has hit (a gather per ray per run is the cost)
            live = state == first + length + 1
            if 2 * np.count_nonzero(live) < live.size:
                done = ~live
                out[ids[done]] = state[done]
                ids, where, state = ids[live], where[live], state[live]
                if ids.size == 0:
                    break
    out[ids] = np.minimum(state, a.size + 1)
    return out


def range_steps_reference(
    blocked: np.ndarray, row: int, col: int, pattern: tuple[np.ndarray, ...]
) -> int:
    """range_steps for one cell of ``blocked``, walking the pattern's steps one by one (the slow
    reference); a step off the grid counts as blocked."""
    a, b, _ = pattern
    h, w = blocked.shape
    for n in range(a.size):
        j, i = row + int(b[n]), col + int(a[n])
        if not (0 <= j < h and 0 <= i < w) or blocked[j, i]:
            return n + 1
    return a.size + 1
