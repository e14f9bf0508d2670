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
- ``"lut"``: a precomputed table over free sub-cells × θ bins (§3.3), built with
  ``"march"`` and cached on disk keyed by the map's hash. A lookup is read at the sub-cell
  centre and corrected for the pose's offset along the ray; the residual error comes from the
  θ bin and the offset across the ray (TurtleBot3 World: 95.7 % of rays within one cell of
  the reference, median 2.4 mm; tests/test_raycast.py states it).
"""

from __future__ import annotations

from typing import Any

from estimator.maps import OccupancyGrid
from estimator.raycast.base import RayCaster, blocked_mask
from estimator.raycast.lut import LutRayCaster, default_cache_dir
from estimator.raycast.march import MarchRayCaster, distance_transform
from estimator.raycast.traversal import ExactRayCaster, raycast_reference

__all__ = [
    "ExactRayCaster",
    "LutRayCaster",
    "MarchRayCaster",
    "RayCaster",
    "blocked_mask",
    "default_cache_dir",
    "distance_transform",
    "make_ray_caster",
    "raycast_reference",
]


def make_ray_caster(
    grid: OccupancyGrid, max_range: float, method: str = "lut", **kw: Any
) -> RayCaster:
    """Build a ray caster: method "lut" (fast, table), "march" (exact, distance transform) or "exact".

    kw: unknown_is_obstacle (all methods); theta_bins, subdivisions, max_bytes, cache_dir,
    use_cache ("lut").
    """
    if method == "lut":
        return LutRayCaster(grid, max_range, **kw)
    if method == "march":
        return MarchRayCaster(grid, max_range, **kw)
    if method == "exact":
        return ExactRayCaster(grid, max_range, **kw)
    raise ValueError(f"unknown ray-casting method {method!r}; use 'lut', 'march' or 'exact'")
