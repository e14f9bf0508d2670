"""A seeded office-like occupancy grid: the building-scale map the ray-casting tests and benchmark use.

Real building maps (docs/offline.md, map-from-log) are a few hundred thousand free cells at
5 cm: corridors, rooms behind 10-20 cm walls with door gaps, furniture, pillars, and rooms the
robot never saw (unknown). ``office_map`` draws such a floor from a seed, so a test or a
benchmark anyone reruns gets the same map without shipping a large file.
"""

from __future__ import annotations

import numpy as np

from estimator.maps import OccupancyGrid

__all__ = ["office_map"]


def office_map(
    seed: int = 0, size: int = 1000, resolution: float = 0.05, room_m: float = 4.0
) -> OccupancyGrid:
    """A size × size office floor: a grid of rooms split by corridors, doors, furniture, unknown rooms.

    The building is an L: the square but for a 1 m unknown margin and one unknown corner; rooms are about room_m wide and
    split at random; about one room in two is unknown (closed, never mapped); every other room
    has one or two doors, desks and pillars. Free cells are about half of the map.
    """
    if size < 40:
        raise ValueError(f"an office map needs at least 40 × 40 cells, got {size}")
    rng = np.random.default_rng(seed)
    cell = resolution
    data = np.full((size, size), -1, dtype=np.int8)
    margin = int(round(1.0 / cell))
    lo, hi = margin, size - margin
    data[lo:hi, lo:hi] = 0
    wall = max(2, int(round(0.1 / cell)))
    _box(data, lo, lo, hi, hi, wall)
    corridor = int(round(1.8 / cell))
    step = int(round(room_m / cell)) * 2 + corridor
    # corridors run along x and y every `step` cells; the blocks between them are split into rooms
    for y0 in range(lo + wall, hi - wall, step):
        for x0 in range(lo + wall, hi - wall, step):
            y1 = min(y0 + step - corridor, hi - wall)
            x1 = min(x0 + step - corridor, hi - wall)
            if y1 - y0 > 4 * wall and x1 - x0 > 4 * wall:
                _block(data, rng, x0, y0, x1, y1, wall, cell)
    # an L-shaped floor: one corner of the square is outside the building (unknown)
    cut = int(0.45 * (hi - lo))
    cx = lo if rng.uniform() < 0.5 else hi - cut
    cy = lo if rng.uniform() < 0.5 else hi - cut
    data[cy : cy + cut, cx : cx + cut] = -1
    _box(data, cx - wall, cy - wall, cx + cut + wall, cy + cut + wall, wall)
    data[cy : cy + cut, cx : cx + cut] = -1
    return OccupancyGrid(data, resolution, (0.0, 0.0, 0.0), source=f"office_map(seed={seed})")


def _box(data: np.ndarray, x0: int, y0: int, x1: int, y1: int, wall: int) -> None:
    """Walls of thickness `wall` on the inside of the rectangle [x0, x1) × [y0, y1)."""
    data[y0 : y0 + wall, x0:x1] = 100
    data[y1 - wall : y1, x0:x1] = 100
    data[y0:y1, x0 : x0 + wall] = 100
    data[y0:y1, x1 - wall : x1] = 100


def _block(
    data: np.ndarray,
    rng: np.random.Generator,
    x0: int,
    y0: int,
    x1: int,
    y1: int,
    wall: int,
    cell: float,
) -> None:
    """Split one block between corridors into 2-4 rooms, each walled, with doors and furniture."""
    rooms = [(x0, y0, x1, y1)]
    for _ in range(int(rng.integers(1, 3))):
        bx0, by0, bx1, by1 = rooms.pop(int(rng.integers(len(rooms))))
        if bx1 - bx0 >= by1 - by0:
            cut = int(rng.integers(bx0 + (bx1 - bx0) // 3, bx1 - (bx1 - bx0) // 3))
            rooms += [(bx0, by0, cut + wall, by1), (cut, by0, bx1, by1)]
        else:
            cut = int(rng.integers(by0 + (by1 - by0) // 3, by1 - (by1 - by0) // 3))
            rooms += [(bx0, by0, bx1, cut + wall), (bx0, cut, bx1, by1)]
    door = int(round(0.9 / cell))
    for rx0, ry0, rx1, ry1 in rooms:
        _box(data, rx0, ry0, rx1, ry1, wall)
        if rng.uniform() < 0.5:
            data[ry0 + wall : ry1 - wall, rx0 + wall : rx1 - wall] = -1  # never mapped
            continue
        for _ in range(int(rng.integers(1, 3))):
            _door(data, rng, rx0, ry0, rx1, ry1, wall, door)
        _furniture(data, rng, rx0 + wall, ry0 + wall, rx1 - wall, ry1 - wall, cell)


def _door(
    data: np.ndarray,
    rng: np.random.Generator,
    x0: int,
    y0: int,
    x1: int,
    y1: int,
    wall: int,
    door: int,
) -> None:
    """A door gap in one of the room's four walls (towards a corridor or a neighbour)."""
    side = int(rng.integers(4))
    if side < 2 and x1 - x0 > door + 4 * wall:
        at = int(rng.integers(x0 + 2 * wall, x1 - 2 * wall - door))
        ys = slice(y0, y0 + wall) if side == 0 else slice(y1 - wall, y1)
        data[ys, at : at + door] = 0
    elif y1 - y0 > door + 4 * wall:
        at = int(rng.integers(y0 + 2 * wall, y1 - 2 * wall - door))
        xs = slice(x0, x0 + wall) if side == 2 else slice(x1 - wall, x1)
        data[at : at + door, xs] = 0


def _furniture(
    data: np.ndarray, rng: np.random.Generator, x0: int, y0: int, x1: int, y1: int, cell: float
) -> None:
    """Desks (0.6-1.6 m rectangles) and pillars or bins (0.1-0.3 m squares) inside a room."""
    w, h = x1 - x0, y1 - y0
    for _ in range(int(rng.integers(1, 5))):
        dw = int(rng.uniform(0.6, 1.6) / cell)
        dh = int(rng.uniform(0.5, 0.9) / cell)
        if rng.uniform() < 0.5:
            dw, dh = dh, dw
        if dw + 4 < w and dh + 4 < h:
            cx = int(rng.integers(x0 + 2, x1 - dw - 2))
            cy = int(rng.integers(y0 + 2, y1 - dh - 2))
            data[cy : cy + dh, cx : cx + dw] = 100
    for _ in range(int(rng.integers(0, 6))):
        d = max(1, int(rng.uniform(0.1, 0.3) / cell))
        if d + 4 < min(w, h):
            cx = int(rng.integers(x0 + 2, x1 - d - 2))
            cy = int(rng.integers(y0 + 2, y1 - d - 2))
            data[cy : cy + d, cx : cx + d] = 100
