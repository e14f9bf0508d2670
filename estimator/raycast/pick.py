"""Which table ray to read for a query: the one closest across the query ray (the "pick").

A table entry is exact for the ray from its sample point (a sub-cell centre) at the bin
heading; read for a query from p, it is slid along the ray to p, which is exact, and off by
the offset *across* the ray, which is what makes a lookup land on the wrong side of a corner
or on the next step of a staircase wall. The containing sub-cell's sample can be up to
0.35 cell across (s = 2); among the samples of the cell and of its eight neighbours (9 · s²
candidates) one is usually much closer across the ray — which one depends only on the bin,
on where p lies in its cell (``PICK_CLASSES`` × ``PICK_CLASSES`` position classes) and on
which neighbours are free (a blocked neighbour has no table row). ``pick_table`` lists the
best candidate for every (free-neighbour mask, position class, bin), so a query reads its
candidate with one gather from a row per pose.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

__all__ = ["NEIGHBOURS", "PICK_CLASSES", "candidate_offsets", "pick_reference", "pick_table"]

PICK_CLASSES = 8  # position classes per cell side
# the cell itself, then its eight neighbours: (column, row) offsets; mask bit n − 1 ↔ entry n
NEIGHBOURS = ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1))
_NEIGHBOUR_PENALTY = 1e-6  # cells: on a tie across the ray, read the cell's own sample


def candidate_offsets(subdivisions: int) -> np.ndarray:
    """(9 · s², 2) sample points of the candidates, in cells from the query cell's corner.

    Candidate c is neighbour c // s² (NEIGHBOURS order), sub-cell c % s² (row-major).
    """
    s = subdivisions
    sub = np.array([((m % s + 0.5) / s, (m // s + 0.5) / s) for m in range(s * s)])
    return np.concatenate([sub + np.array(nb, dtype=float) for nb in NEIGHBOURS])


@lru_cache(maxsize=8)
def pick_table(subdivisions: int, bins: int) -> np.ndarray:
    """(256, PICK_CLASSES², bins) uint8: the candidate to read, by free-neighbour mask,
    position class (row-major over the cell) and θ bin. Cached per process (~0.1-1 s)."""
    q = PICK_CLASSES
    n_sub = subdivisions * subdivisions
    cand = candidate_offsets(subdivisions)  # (C, 2)
    centres = (np.stack(np.meshgrid(np.arange(q), np.arange(q)), -1).reshape(-1, 2) + 0.5) / q
    theta = np.arange(bins) * (2.0 * math.pi / bins)
    rel = cand[None, :, :] - centres[:, None, :]  # (Q², C, 2)
    across = np.abs(
        -rel[None, :, :, 0] * np.sin(theta)[:, None, None]
        + rel[None, :, :, 1] * np.cos(theta)[:, None, None]
    )  # (B, Q², C)
    across[:, :, n_sub:] += _NEIGHBOUR_PENALTY
    order = np.argsort(across, axis=2, kind="stable")  # candidates by preference
    neighbour = order // n_sub  # 0 = the cell itself (always allowed), else NEIGHBOURS index
    own_rank = np.argmax(neighbour == 0, axis=2)  # the first own sample: the fallback
    masks = np.arange(256)[:, None, None]
    best = np.broadcast_to(
        np.take_along_axis(order, own_rank[..., None], 2)[..., 0], (256, bins, q * q)
    )
    best = best.copy()
    # walk the preference list from just before the fallback down to the top: the last
    # allowed candidate written is the most preferred one
    for r in range(int(own_rank.max()) - 1, -1, -1):
        nb_r = neighbour[:, :, r]
        allowed = (r < own_rank)[None] & (((masks >> np.maximum(nb_r - 1, 0)[None]) & 1) == 1)
        np.copyto(best, order[None, :, :, r], where=allowed)
    return np.ascontiguousarray(best.transpose(0, 2, 1)).astype(np.uint8)


def pick_reference(subdivisions: int, bins: int, mask: int, fx: float, fy: float, k: int) -> int:
    """The candidate for one query, by a plain loop over candidates (the slow reference).

    fx, fy: the query's position class centre in cells from its cell's corner."""
    theta = k * (2.0 * math.pi / bins)
    n_sub = subdivisions * subdivisions
    best, best_d = -1, math.inf
    for c, (sx, sy) in enumerate(candidate_offsets(subdivisions)):
        nb = c // n_sub
        if nb > 0 and not (mask >> (nb - 1)) & 1:
            continue
        d = abs(-(sx - fx) * math.sin(theta) + (sy - fy) * math.cos(theta))
        d += _NEIGHBOUR_PENALTY if nb > 0 else 0.0
        if d < best_d:
            best, best_d = c, d
    return best
