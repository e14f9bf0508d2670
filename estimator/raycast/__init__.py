"""Ray casting on an occupancy grid: the expected range z* of the beam model.

Sources: docs/estimator-models.md §1.5 (the beam model), §2.4 (nav2_amcl), §3 (ray casting).

A ray starts at the sensor (x, y) with heading θ and stops where it first enters a *blocked*
cell: occupied, unknown (unless ``unknown_is_obstacle=False``) or off the map, as nav2_amcl's
``map_calc_range`` does (§2.4). The range is clipped to ``max_range``; a ray that starts
in a blocked cell has range 0.

Methods (choose with ``make_ray_caster``; numbers in docs/estimator-maps-sensors.md):
- ``raycast_reference``: cell-by-cell grid traversal (Amanatides & Woo 1987), a plain loop.
- ``"exact"``: the same traversal vectorised over rays (all rays step one cell together).
- ``"march"``: ray marching on the Euclidean distance transform (range_libc's RM, §3.1),
  with a conservative step, so it is exact too (equal to the traversal up to 1e-6 cells).
- ``"lut"``: a precomputed table over free sub-cells × θ bins (§3.3), exact at sub-cell
  centres and bin headings (built by sweeps, sweep.py), uint16 or uint8 entries, cached
  on disk keyed by the map's hash. A lookup is read at the sub-cell centre and corrected for
  the pose's offset along the ray; the residual error comes from the θ bin and the offset
  across the ray. Its ``accuracy`` (share of a fixed-seed sample of rays within one cell of
  the exact traversal) is measured at build and cached with it.
- ``"auto"``: ``choose_ray_caster`` picks the most accurate table layout that fits the memory
  budget (256 MiB by default) and a build of at most MAX_BUILD_WORK, read with the pick
  (pick.py) and, with numba, refined (refine.py: marched exactly from just before where the
  two bracketing θ bins hit), else "march".
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast.base import RayCaster, blocked_mask, sample_rays
from estimator.raycast.lut import (
    ACCURACY_RAYS,
    LutRayCaster,
    default_cache_dir,
    entry_bits_for,
    lut_bytes,
)
from estimator.raycast.march import MarchRayCaster, distance_transform
from estimator.raycast.office import office_map
from estimator.raycast.pick_query import KERNEL_AVAILABLE
from estimator.raycast.sweep import free_runs
from estimator.raycast.traversal import ExactRayCaster, raycast_reference

__all__ = [
    "ACCURACY_RAYS",
    "AUTO_LAYOUTS",
    "DEFAULT_MEMORY_BUDGET",
    "MAX_BUILD_WORK",
    "ExactRayCaster",
    "LutRayCaster",
    "MarchRayCaster",
    "RayCaster",
    "blocked_mask",
    "choose_ray_caster",
    "default_cache_dir",
    "distance_transform",
    "entry_bits_for",
    "lut_bytes",
    "make_ray_caster",
    "mean_reach",
    "office_map",
    "raycast_reference",
    "sample_rays",
]

DEFAULT_MEMORY_BUDGET = 256 * 2**20  # bytes: what "auto" may spend on a table
# (sub-cells per side, θ bins) that "auto" tries, most accurate first
AUTO_LAYOUTS = ((2, 1024), (2, 512), (1, 512), (1, 256), (1, 128), (1, 64))
# Work of a table build, in cells × runs gathered (sweep.py): free cells · s² · B patterns,
# each gathering about 1 + 0.37 · (cells the ray crosses) runs (0.37: the mean |minor
# component| of a heading over an octant) for every ray still going — the build drops the
# finished ones — so a run count of 1 + BUILD_RUNS_PER_CELL · mean_reach, mean_reach being
# how far the map's rays go (in cells, at most max_range). Calibrated on the build times in
# docs/estimator-maps-sensors.md: ACES at 512 bins and 3.5 m is about 4e9, 11 CPU-s.
BUILD_RUNS_PER_CELL = 0.37
MAX_BUILD_WORK = 7.0e9


def mean_reach(grid: OccupancyGrid, max_range: float, unknown_is_obstacle: bool = True) -> float:
    """Mean free run, in cells, from the free cells along ±x and ±y, each capped at max_range:
    the build cost's proxy for how far the map's rays go (free_runs, sweep.py)."""
    blocked = blocked_mask(grid, unknown_is_obstacle)
    free = ~blocked
    if not free.any():
        return 0.0
    cap = max_range / grid.resolution
    runs = free_runs(blocked)
    return float(np.minimum(runs[:, free], cap).mean())


def choose_ray_caster(
    grid: OccupancyGrid,
    max_range: float,
    memory_budget_bytes: int = DEFAULT_MEMORY_BUDGET,
    *,
    unknown_is_obstacle: bool = True,
    pick: bool = True,
    refine: bool | None = None,
) -> tuple[str, dict[str, Any]]:
    """The "auto" rule: (method, keywords) for make_ray_caster.

    The first layout of AUTO_LAYOUTS — (s, B): s × s sub-cells per free cell, B θ bins — whose
    table fits memory_budget_bytes (lut_bytes: entries of entry_bits_for — 8 bits for a
    3.5 m lidar at 5 cm, 16 for a long-range one — the sub-cell index and, with the pick and
    the refinement, their arrays) and whose build stays within MAX_BUILD_WORK (free cells ·
    s² · B · (1 + BUILD_RUNS_PER_CELL · mean_reach)) gives a "lut" with those settings; if
    none fits, "march" (exact, no table, ~50× slower). pick (default on): read the sample
    closest across the ray among the cell's and its neighbours' (pick.py) — about twice the
    CPU per ray of a plain lookup for 2-4 points more of the rays within one cell. refine
    (refine.py: each ray checked against its two bracketing θ bins, and marched exactly from
    just before where they hit unless they agree; 4-6× the CPU per ray of the pick): None
    turns it on, with the pick and numba, when half a θ bin at max_range spans more than one
    cell (max_range / resolution · π / B > 1: a long-range lidar, where the bin's rounding
    left 82 % of the rays within one cell on ACES); True / False force it.
    TurtleBot3 World (7 939 free cells) gets (2, 1024) (51 MiB); a building floor of
    300 000-450 000 free cells at 5 cm gets (1, 512) with a 3.5 m lidar (160-230 MiB of the
    256 MiB default) and (1, 256) with 16-bit entries for a 50 m one.
    """
    free = int((~blocked_mask(grid, unknown_is_obstacle)[1:-1, 1:-1]).sum())
    bits = entry_bits_for(grid, max_range)
    runs_per_pattern = 1.0 + BUILD_RUNS_PER_CELL * mean_reach(grid, max_range, unknown_is_obstacle)
    for s, bins in AUTO_LAYOUTS:
        if free * s * s * bins * runs_per_pattern > MAX_BUILD_WORK:
            continue
        if refine is None:  # the bin's half-width at max range, in cells, beyond one cell
            refine_it = (
                pick and KERNEL_AVAILABLE and max_range / grid.resolution * math.pi / bins > 1
            )
        else:
            refine_it = refine
        size = lut_bytes(free, grid.data.shape, s, bins, bits, pick=pick, refine=refine_it)
        if size <= memory_budget_bytes:
            return "lut", {
                "subdivisions": s,
                "theta_bins": bins,
                "entry_bits": bits,
                "pick": pick,
                "refine": refine_it,
                "max_bytes": memory_budget_bytes,
            }
    return "march", {}


def make_ray_caster(
    grid: OccupancyGrid,
    max_range: float,
    method: str = "lut",
    *,
    memory_budget_bytes: int = DEFAULT_MEMORY_BUDGET,
    **kw: Any,
) -> RayCaster:
    """Build a ray caster: "auto" (choose_ray_caster decides), "lut" (fast, table),
    "march" (exact, distance transform) or "exact" (the vectorised traversal).

    kw: unknown_is_obstacle (all methods); theta_bins, subdivisions, max_bytes, entry_bits,
    pick, refine, cache_dir, use_cache ("lut"; "auto" passes cache_dir and use_cache on to its
    table). memory_budget_bytes is used by "auto" only ("lut" has its own max_bytes, 64 MiB);
    "auto" takes pick (default True; False: twice the speed, fewer rays within one cell) and
    refine (default: on with the pick when numba is installed).
    """
    if method == "auto":
        chosen, settings = choose_ray_caster(
            grid,
            max_range,
            memory_budget_bytes,
            unknown_is_obstacle=kw.get("unknown_is_obstacle", True),
            pick=kw.pop("pick", True),
            refine=kw.pop("refine", None),
        )
        if chosen == "lut":
            return LutRayCaster(grid, max_range, **{**kw, **settings})
        kw = {k: v for k, v in kw.items() if k == "unknown_is_obstacle"}
        return MarchRayCaster(grid, max_range, **kw)
    if method == "lut":
        return LutRayCaster(grid, max_range, **kw)
    if method == "march":
        return MarchRayCaster(grid, max_range, **kw)
    if method == "exact":
        return ExactRayCaster(grid, max_range, **kw)
    raise ValueError(
        f"unknown ray-casting method {method!r}; use 'auto', 'lut', 'march' or 'exact'"
    )
