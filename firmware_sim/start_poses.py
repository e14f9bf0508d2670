"""Where a fleet's robots start: spread over the free space, or checked when given.

Spreading (:func:`spread_start_poses`, the rule in docs/firmware_sim.md):

1. The free space is a 0.1 m lattice of points at least ``R + WALL_MARGIN_M`` from every
   obstacle, R being a robot's circumradius (its footprint's farthest corner from
   base_footprint, so any heading fits). A grid world counts unknown cells and the outside
   of the map as obstacles. Only the region connected to the world's spawn point counts
   (so no robot lands outside an arena's walls); when the spawn is not free, the largest
   connected region.
2. The first robot stands on a lattice point drawn from ``seed``; each next one on the
   point farthest from the robots already placed (greedy farthest-point sampling), the
   distance counted between the footprints' covering discs. Headings are drawn from ``seed``.
3. When the best point leaves less than ``gap_m`` between two covering discs the robots
   do not fit: ValueError saying how many did.

Given poses (:func:`check_start_poses`) must keep every footprint off the static world and
off each other's footprint (exact rectangle overlap), else ValueError naming the robots.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from firmware_sim.fleet_world import Footprint
from firmware_sim.grid_world import GridWorld
from firmware_sim.robot import Pose2D
from firmware_sim.world import GeometryWorld, World

__all__ = [
    "DEFAULT_GAP_M",
    "LATTICE_STEP_M",
    "WALL_MARGIN_M",
    "check_start_poses",
    "spread_start_poses",
]

LATTICE_STEP_M = 0.1
WALL_MARGIN_M = 0.05  # beyond the covering disc, to the static world
DEFAULT_GAP_M = 0.1  # between two robots' covering discs


def spread_start_poses(
    world: World,
    footprints: Sequence[Footprint],
    seed: int = 0,
    *,
    gap_m: float = DEFAULT_GAP_M,
    names: Sequence[str] | None = None,
) -> list[Pose2D]:
    """One start pose per footprint, spread over the free space (module docstring)."""
    rng = np.random.default_rng([seed, 0x53505244])  # its own stream ("SPRD")
    radii = [f.circumradius_m for f in footprints]
    lattice, keys, clearance = _lattice(world)
    free = {
        r: _connected_free(world, lattice, keys, clearance >= r + WALL_MARGIN_M) for r in set(radii)
    }
    gap_to_placed = np.full(len(lattice), np.inf)  # to the nearest placed covering disc
    poses: list[Pose2D] = []
    for i, r in enumerate(radii):
        candidates = np.flatnonzero(free[r])
        if len(candidates) == 0:
            raise ValueError(
                f"no free space in world {_name(world)!r} for a robot {2 * r:.2f} m across"
            )
        if not poses:
            k = int(candidates[rng.integers(len(candidates))])
        else:
            k = int(candidates[np.argmax(gap_to_placed[candidates])])
            if gap_to_placed[k] - r < gap_m:
                who = names[i] if names else f"robot {i + 1}"
                raise ValueError(
                    f"{len(radii)} robots do not fit in world {_name(world)!r}: {who} found no "
                    f"free spot {gap_m:.2f} m clear of the {len(poses)} placed before it "
                    "(give fewer robots or --start-poses)"
                )
        x, y = (float(v) for v in lattice[k])
        gap_to_placed = np.minimum(
            gap_to_placed, np.hypot(lattice[:, 0] - x, lattice[:, 1] - y) - r
        )
        poses.append((x, y, float(rng.uniform(-math.pi, math.pi))))
    return poses


def check_start_poses(
    world: World, poses: Sequence[Pose2D], footprints: Sequence[Footprint], names: Sequence[str]
) -> None:
    """ValueError when a footprint touches the static world or another robot's footprint."""
    corners = [fp.corners(p) for fp, p in zip(footprints, poses, strict=True)]
    for name, pose, box in zip(names, poses, corners, strict=True):
        if _touches_world(world, box):
            x, y, yaw = pose
            raise ValueError(f"start pose of {name} ({x:g}, {y:g}, {yaw:g}) overlaps an obstacle")
    for i in range(len(corners)):
        for j in range(i):
            if _rectangles_overlap(corners[i], corners[j]):
                raise ValueError(f"start poses of {names[j]} and {names[i]} overlap")


# -- free space -------------------------------------------------------------------------------
def _lattice(world: World) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, 2) lattice points, (K, 2) their integer (row, column) and (K,) their clearance (m)."""
    if isinstance(world, GeometryWorld):
        xmin, ymin, xmax, ymax = world.bounds
        rows, cols = np.mgrid[
            0 : int((ymax - ymin) / LATTICE_STEP_M) + 1, 0 : int((xmax - xmin) / LATTICE_STEP_M) + 1
        ]
        pts = np.column_stack(
            [xmin + LATTICE_STEP_M * cols.ravel(), ymin + LATTICE_STEP_M * rows.ravel()]
        )
        keys = np.column_stack([rows.ravel(), cols.ravel()])
        return pts, keys, world.static_clearance(pts[:, 0], pts[:, 1])
    if isinstance(world, GridWorld):
        return _grid_lattice(world)
    raise TypeError(f"cannot find free space in a {type(world).__name__}")


def _grid_lattice(world: GridWorld) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres of every k-th cell (k cells ≈ LATTICE_STEP_M), their index and clearance."""
    from estimator.raycast.march import distance_transform

    blocked = world.occupied | (np.asarray(world.grid.data) < 0)
    blocked = np.pad(blocked, 1, constant_values=True)  # beyond the map: nothing known
    dist = distance_transform(blocked)[1:-1, 1:-1]
    k = max(1, round(LATTICE_STEP_M / world.resolution))
    rows, cols = np.mgrid[0 : dist.shape[0] : k, 0 : dist.shape[1] : k]
    # a cell centre lies (d − √2/2) cells from the nearest point of a blocked cell at least
    clearance = (dist[rows, cols] - math.sqrt(0.5)) * world.resolution
    ox, oy, yaw = (float(v) for v in world.grid.origin)
    u, v = (cols + 0.5) * world.resolution, (rows + 0.5) * world.resolution
    c, s = math.cos(yaw), math.sin(yaw)
    pts = np.column_stack([(ox + c * u - s * v).ravel(), (oy + s * u + c * v).ravel()])
    keys = np.column_stack([(rows // k).ravel(), (cols // k).ravel()])
    return pts, keys, clearance.ravel()


def _connected_free(
    world: World, lattice: np.ndarray, keys: np.ndarray, free: np.ndarray
) -> np.ndarray:
    """The part of ``free`` connected to the spawn point (or the largest part): (K,) bool.

    Lattice neighbours are LATTICE_STEP_M apart, less than twice any clearance asked, so two
    free neighbours never lie on opposite sides of a wall.
    """
    index = {(int(a), int(b)): i for i, (a, b) in enumerate(keys) if free[i]}
    if not index:
        return np.zeros(len(lattice), dtype=bool)
    sx, sy = getattr(world, "spawn", (0.0, 0.0, 0.0))[:2]
    nearest = int(np.argmin(np.hypot(lattice[:, 0] - sx, lattice[:, 1] - sy)))
    firsts = [nearest] if free[nearest] else list(index.values())
    seen = np.zeros(len(lattice), dtype=bool)
    best: list[int] = []
    for first in firsts:
        if not seen[first]:
            part = _flood(first, keys, index, seen)
            best = part if len(part) > len(best) else best
    out = np.zeros(len(lattice), dtype=bool)
    out[best] = True
    return out


def _flood(
    first: int, keys: np.ndarray, index: dict[tuple[int, int], int], seen: np.ndarray
) -> list[int]:
    part, stack = [], [first]
    seen[first] = True
    while stack:
        i = stack.pop()
        part.append(i)
        a, b = int(keys[i, 0]), int(keys[i, 1])
        for nb in ((a + 1, b), (a - 1, b), (a, b + 1), (a, b - 1)):
            j = index.get(nb)
            if j is not None and not seen[j]:
                seen[j] = True
                stack.append(j)
    return part


# -- given poses --------------------------------------------------------------------------------
def _touches_world(world: World, box: np.ndarray) -> bool:
    """Any static obstacle on the rectangle's edges or diagonals, or at its centre."""
    starts = np.vstack([box, box[:2]])
    ends = np.vstack([np.roll(box, -1, axis=0), box[2:]])
    d = ends - starts
    lengths = np.hypot(d[:, 0], d[:, 1])
    hits = world.raycast(
        starts[:, 0], starts[:, 1], np.arctan2(d[:, 1], d[:, 0]), float(lengths.max())
    )
    if bool((hits <= lengths).any()):
        return True
    cx, cy = box.mean(axis=0)
    return bool(world.collides(float(cx), float(cy), 0.0))


def _rectangles_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test for two convex quadrilaterals (4, 2), touching counts."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for ex, ey in edges:
            axis = np.array([-ey, ex])
            pa, pb = a @ axis, b @ axis
            if pa.max() < pb.min() or pb.max() < pa.min():
                return False
    return True


def _name(world: World) -> str:
    return str(getattr(world, "name", type(world).__name__))
