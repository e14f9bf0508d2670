"""The world the emulated sensors see: geometry or an occupancy grid, answering ray casts.

Two kinds of world share one small interface (:class:`World`):

* :class:`GeometryWorld` — line segments (polygons become their edges) and solid discs,
  plus optional :class:`MovingObstacle` discs walking back and forth ("unexpected objects"
  of the beam model, docs/estimator-models.md §1.5). Ray casts are exact, compiled
  (firmware_sim/lidar_kernels.py, the emulator's own caster, kept apart from the estimator's);
  ``raycast_numpy`` is the same cast in whole-array numpy passes, the reference.
* :class:`GridWorld` — a ROS map_server occupancy grid (docs/protocols/zenoh-ros2.md §5); a ray
  stops at the first occupied cell it enters (exact cell traversal, Amanatides & Woo).

A ray reports the distance to the first boundary it crosses at t ≥ 0 (segments are
two-sided; a disc's rim counts from inside too), or ``np.inf`` when nothing lies within
``max_range``. ``t`` (epoch seconds, scalar or one per ray) places moving obstacles;
``t=None`` casts against the static world only.

The built-in ``turtlebot3_world`` is the Gazebo TurtleBot3 World's 2D ground truth
(data/worlds/turtlebot3_world.json, Apache-2.0, see data/NOTICE.md). The geometry JSON
format for ``load_world(PATH)`` is described in docs/world.md and :func:`parse_world`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from firmware_sim import lidar_kernels as kernels
from firmware_sim.grid_world import GridWorld, as_rays, rays_f64, times_f64
from firmware_sim.world_file import WorldFormatError, parse_geometry

__all__ = [
    "BUILTIN_WORLDS",
    "TB3_WORLD_SPAWN",
    "GeometryWorld",
    "GridWorld",
    "MovingObstacle",
    "World",
    "WorldFormatError",
    "load_world",
    "parse_world",
    "random_moving_obstacles",
    "raycast_reference",
]

DATA_DIR = Path(__file__).resolve().parents[1] / "data"
BUILTIN_WORLDS: dict[str, Path] = {
    "turtlebot3_world": DATA_DIR / "worlds" / "turtlebot3_world.json"
}
# spawn_turtlebot3.launch.py (ROS 2): x −2.0, y −0.5, yaw 0 (data/worlds/turtlebot3_world.json)
TB3_WORLD_SPAWN: tuple[float, float, float] = (-2.0, -0.5, 0.0)

KeepClear = tuple[float, float] | Sequence[tuple[float, float]]  # one point or several

_CHUNK = 512  # rays per vectorised block: the (N, 3S) temporaries stay in cache
_NO_TIMES = np.zeros(0)  # the static world only


@runtime_checkable
class World(Protocol):
    """What a sensor emulator needs from a world."""

    name: str
    spawn: tuple[float, float, float]

    def raycast(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """(N,) distances to the first hit, ``np.inf`` where nothing lies within max_range."""
        ...

    def collides(self, x: float, y: float, radius: float, t: float | None = None) -> bool:
        """True when a disc of ``radius`` at (x, y) touches anything."""
        ...


# -- moving obstacles ----------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class MovingObstacle:
    """A person-sized disc walking from ``start`` to ``end`` and back, forever.

    Position at epoch time t: a triangle wave along the segment, ``phase_m`` metres along
    the out-and-back path at t = 0.
    """

    start: tuple[float, float]
    end: tuple[float, float]
    radius: float = 0.2
    speed: float = 0.5
    phase_m: float = 0.0

    def __post_init__(self) -> None:
        if not (self.radius > 0 and self.speed >= 0):
            raise ValueError(f"moving obstacle needs radius > 0 and speed ≥ 0, got {self}")

    @property
    def length(self) -> float:
        return math.dist(self.start, self.end)

    def position(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Centre (x, y) at time(s) t, arrays of t's shape."""
        length = self.length
        t_arr = np.asarray(t, dtype=np.float64)
        if length == 0.0:
            return np.full(t_arr.shape, self.start[0]), np.full(t_arr.shape, self.start[1])
        s = np.mod(t_arr * self.speed + self.phase_m, 2 * length)
        frac = np.where(s <= length, s, 2 * length - s) / length
        x = self.start[0] + frac * (self.end[0] - self.start[0])
        y = self.start[1] + frac * (self.end[1] - self.start[1])
        return x, y


def _moving_centres(moving: Sequence[MovingObstacle], t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Centres and radii of the moving discs at times t (N,) → (N, M) x, y and (M,) r."""
    cx = np.empty((t.shape[0], len(moving)))
    cy = np.empty_like(cx)
    for j, m in enumerate(moving):
        cx[:, j], cy[:, j] = m.position(t)
    return cx, cy, np.array([m.radius for m in moving])


# -- exact vectorised numpy kernels (GeometryWorld.raycast_numpy, the reference) ----------------
# Every ray-vs-segment and ray-vs-static-disc quantity is bilinear in the ray's features
# [ox, oy, 1, dx, dy, o×d, o·d, |o|²], so one matrix product (N, 8) @ (8, 3S + 2C) yields
# them all; the rest is a handful of elementwise passes. That is what makes ≥ 1 M rays/s.
_EPS_S = kernels.SEGMENT_EPS  # segments are closed and a hair longer (lidar_kernels.py)


def _static_matrix(seg: np.ndarray, circ: np.ndarray) -> np.ndarray:
    """(8, 3S + 2C): columns give denom, t·denom, s·denom per segment; b, c per disc."""
    s, c = len(seg), len(circ)
    m = np.zeros((8, 3 * s + 2 * c))
    ax, ay = seg[:, 0], seg[:, 1]
    ex, ey = seg[:, 2] - ax, seg[:, 3] - ay
    # Ray o + t·d meets segment a + s·e at t = (w × e)/(d × e), s = (w × d)/(d × e), w = a − o.
    m[3, :s], m[4, :s] = ey, -ex  # d × e
    m[0, s : 2 * s], m[1, s : 2 * s], m[2, s : 2 * s] = -ey, ex, ax * ey - ay * ex  # w × e
    m[3, 2 * s : 3 * s], m[4, 2 * s : 3 * s], m[5, 2 * s : 3 * s] = -ay, ax, -1.0  # w × d
    cx, cy, r = circ[:, 0], circ[:, 1], circ[:, 2]
    k = 3 * s
    # b = d·(centre − o) (projection), q = |o − centre|² − r² (< 0 inside the disc)
    m[3, k : k + c], m[4, k : k + c], m[6, k : k + c] = cx, cy, -1.0
    m[0, k + c :], m[1, k + c :], m[2, k + c :], m[7, k + c :] = (
        -2 * cx,
        -2 * cy,
        cx * cx + cy * cy - r * r,
        1.0,
    )
    return m


def _ray_features(ox: np.ndarray, oy: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    return np.stack(
        [ox, oy, np.ones_like(ox), dx, dy, ox * dy - oy * dx, ox * dx + oy * dy, ox * ox + oy * oy],
        axis=1,
    )


def _first_root(b: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Smallest t ≥ 0 with t² − 2bt + q = 0 (the rim of a disc along a unit ray), else inf."""
    disc = b * b - q
    with np.errstate(invalid="ignore"):
        root = np.sqrt(disc)  # NaN where the ray's line misses the disc
    near = b - root
    t = np.where(near >= 0.0, near, b + root)  # from inside, the rim is the far root
    return np.where(t >= 0.0, t, np.inf).min(axis=1)  # NaN compares False: a miss


def _static_cast(feat: np.ndarray, mat: np.ndarray, n_seg: int) -> np.ndarray:
    """(N,) nearest hit among the static segments and discs encoded in ``mat``."""
    prod = feat @ mat
    best = np.full(feat.shape[0], np.inf)
    if n_seg:
        s = n_seg
        denom = prod[:, :s]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.divide(prod[:, s : 2 * s], denom)
            u = np.divide(prod[:, 2 * s : 3 * s], denom)
        # 0 ≤ u ≤ 1 and t ≥ 0  ⇔  min(0.5 − |u − 0.5|, t) ≥ 0 (parallel rays give NaN: a miss)
        u -= 0.5
        np.abs(u, out=u)
        np.subtract(0.5 + _EPS_S, u, out=u)
        np.minimum(u, t, out=u)
        np.copyto(t, np.inf, where=~(u >= 0.0))
        best = t.min(axis=1)
    if mat.shape[1] > 3 * n_seg:
        c = (mat.shape[1] - 3 * n_seg) // 2
        k = 3 * n_seg
        best = np.minimum(best, _first_root(prod[:, k : k + c], prod[:, k + c :]))
    return best


def _ray_moving(ox, oy, dx, dy, cx: np.ndarray, cy: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(N,) distance to the nearest moving disc; centres (N, M) at each ray's own time."""
    px = cx - ox[:, None]
    py = cy - oy[:, None]
    b = px * dx[:, None] + py * dy[:, None]
    return _first_root(b, px * px + py * py - r * r)


def _point_segment_distance(x, y, seg: np.ndarray) -> np.ndarray:
    """Distances from point(s) (scalars, or (P, 1) columns) to each segment: (S,) or (P, S)."""
    ax, ay = seg[:, 0], seg[:, 1]
    ex, ey = seg[:, 2] - ax, seg[:, 3] - ay
    ll = ex * ex + ey * ey
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.clip(((x - ax) * ex + (y - ay) * ey) / ll, 0.0, 1.0)
    s = np.where(ll > 0, s, 0.0)
    return np.hypot(ax + s * ex - x, ay + s * ey - y)


def raycast_reference(
    world: GeometryWorld,
    ox: float,
    oy: float,
    angle: float,
    max_range: float,
    t: float | None = None,
) -> float:
    """One ray, one primitive at a time, straight from the geometry (slow; tests compare)."""
    dx, dy = math.cos(angle), math.sin(angle)
    best = math.inf
    for x1, y1, x2, y2 in world.segments:
        ex, ey = x2 - x1, y2 - y1
        denom = dx * ey - dy * ex
        if denom == 0.0:
            continue  # parallel (a collinear graze is not a hit)
        wx, wy = x1 - ox, y1 - oy
        d, s = (wx * ey - wy * ex) / denom, (wx * dy - wy * dx) / denom
        if d >= 0.0 and -_EPS_S <= s <= 1.0 + _EPS_S:
            best = min(best, d)
    discs = [tuple(c) for c in world.circles]
    if t is not None:
        discs += [(*(float(v) for v in m.position(t)), m.radius) for m in world.moving]
    for cx, cy, r in discs:
        b = (cx - ox) * dx + (cy - oy) * dy
        disc = b * b - ((cx - ox) ** 2 + (cy - oy) ** 2 - r * r)
        if disc < 0.0:
            continue
        for d in (b - math.sqrt(disc), b + math.sqrt(disc)):
            if d >= 0.0:
                best = min(best, d)
                break
    return best if best <= max_range else math.inf


# -- geometry worlds ---------------------------------------------------------------------------
@dataclass
class GeometryWorld:
    """Segments (S, 4) [x1 y1 x2 y2], solid discs (C, 3) [x y r] and moving discs."""

    segments: np.ndarray
    circles: np.ndarray
    moving: list[MovingObstacle] = field(default_factory=list)
    name: str = "geometry"
    spawn: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        self.segments = np.asarray(self.segments, dtype=np.float64).reshape(-1, 4)
        self.circles = np.asarray(self.circles, dtype=np.float64).reshape(-1, 3)
        if not (np.isfinite(self.segments).all() and np.isfinite(self.circles).all()):
            raise ValueError("world geometry must be finite")
        if (self.circles[:, 2] <= 0).any():
            raise ValueError("circle radii must be > 0")
        self.moving = list(self.moving)
        self._matrix = _static_matrix(self.segments, self.circles)
        # what the compiled caster reads, made once: segments as rows a, e = b − a; discs
        self._seg_rows = np.ascontiguousarray(
            np.column_stack([self.segments[:, :2], self.segments[:, 2:] - self.segments[:, :2]])
        )
        self._circ = np.ascontiguousarray(self.circles)
        self._walkers_of: tuple[list[MovingObstacle], np.ndarray] = ([], np.zeros((0, 8)))

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the static geometry."""
        xs = np.concatenate(
            [
                self.segments[:, 0],
                self.segments[:, 2],
                self.circles[:, 0] - self.circles[:, 2],
                self.circles[:, 0] + self.circles[:, 2],
            ]
        )
        ys = np.concatenate(
            [
                self.segments[:, 1],
                self.segments[:, 3],
                self.circles[:, 1] - self.circles[:, 2],
                self.circles[:, 1] + self.circles[:, 2],
            ]
        )
        if xs.size == 0:
            return (0.0, 0.0, 0.0, 0.0)
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    def raycast(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """(N,) exact distance to the first hit; ``np.inf`` beyond ``max_range``.

        ``ox``, ``oy``, ``angles`` (rad, world frame) broadcast to N rays; ``t`` is one epoch
        time or one per ray (moving obstacles); None ignores the moving obstacles. Cast by
        the compiled kernel (firmware_sim/lidar_kernels.py).
        """
        x, y, a = rays_f64(ox, oy, angles)
        times = _NO_TIMES
        if t is not None and self.moving:
            times = times_f64(t, x.shape[0])
        out = np.empty(x.shape[0])
        kernels.cast_geometry(
            x, y, a, times, self._seg_rows, self._circ, self._walkers(), float(max_range), out
        )
        return out

    def _walkers(self) -> np.ndarray:
        """(M, 8) the walking discs as the kernel reads them, rebuilt when ``moving`` changed."""
        seen, rows = self._walkers_of
        if seen != self.moving:
            rows = np.array(
                [
                    [*m.start, m.end[0] - m.start[0], m.end[1] - m.start[1]]
                    + [m.radius, m.speed, m.phase_m, m.length]
                    for m in self.moving
                ],
                dtype=np.float64,
            ).reshape(-1, 8)
            self._walkers_of = (list(self.moving), rows)
        return rows

    def raycast_numpy(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        """:meth:`raycast` by whole-array numpy passes (the emulator's caster before the
        compiled one; tests and benchmarks/bench_fleet_lidar.py compare the two)."""
        x, y, a = as_rays(ox, oy, angles)
        times = None
        if t is not None and self.moving:
            times = np.broadcast_to(np.asarray(t, dtype=np.float64), x.shape).ravel()
        out = np.empty(x.shape[0])
        for i in range(0, x.shape[0], _CHUNK):
            sl = slice(i, i + _CHUNK)
            out[sl] = self._cast_block(x[sl], y[sl], a[sl], None if times is None else times[sl])
        out[out > max_range] = np.inf
        return out

    def _cast_block(self, x, y, a, times) -> np.ndarray:
        dx, dy = np.cos(a), np.sin(a)
        best = _static_cast(_ray_features(x, y, dx, dy), self._matrix, len(self.segments))
        if times is not None:
            cx, cy, r = _moving_centres(self.moving, times)
            best = np.minimum(best, _ray_moving(x, y, dx, dy, cx, cy, r))
        return best

    def static_clearance(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """(P,) distance from each point to the nearest static geometry (negative inside a disc)."""
        xs = np.asarray(xs, dtype=np.float64).reshape(-1, 1)
        ys = np.asarray(ys, dtype=np.float64).reshape(-1, 1)
        best = np.full(xs.shape[0], np.inf)
        if len(self.segments):
            best = _point_segment_distance(xs, ys, self.segments).min(axis=1)
        if len(self.circles):
            c = self.circles
            best = np.minimum(best, (np.hypot(c[:, 0] - xs, c[:, 1] - ys) - c[:, 2]).min(axis=1))
        return best

    def clearance(self, x: float, y: float, t: float | None = None) -> float:
        """Distance from (x, y) to the nearest geometry (negative inside a disc)."""
        best = math.inf
        if len(self.segments):
            best = float(_point_segment_distance(x, y, self.segments).min())
        if len(self.circles):
            c = self.circles
            best = min(best, float((np.hypot(c[:, 0] - x, c[:, 1] - y) - c[:, 2]).min()))
        if t is not None and self.moving:
            cx, cy, r = _moving_centres(self.moving, np.array([float(t)]))
            best = min(best, float((np.hypot(cx[0] - x, cy[0] - y) - r).min()))
        return best

    def collides(self, x: float, y: float, radius: float, t: float | None = None) -> bool:
        """True when a disc of ``radius`` at (x, y) touches any geometry (moving ones at t)."""
        return self.clearance(x, y, t) <= radius

    def with_moving_obstacles(
        self, count: int, seed: int = 0, *, keep_clear: KeepClear | None = None
    ) -> GeometryWorld:
        """A copy of this world with ``count`` seeded walking people (see random_moving_obstacles)."""
        moving = random_moving_obstacles(self, count, seed, keep_clear=keep_clear)
        return GeometryWorld(self.segments, self.circles, moving, self.name, self.spawn)


# -- moving obstacle generation --------------------------------------------------------------------
def _reachable_cells(world: GeometryWorld, start: tuple[float, float], margin: float, step: float):
    """Flood fill of a coarse grid from ``start`` over cells with clearance > margin.

    Neighbouring centres are ``step`` apart and both clear by more than step/2, so the
    straight move between them cannot cross a segment: reachable means really reachable.
    """
    xmin, ymin, xmax, ymax = world.bounds
    nx, ny = int((xmax - xmin) / step) + 1, int((ymax - ymin) / step) + 1
    gx, gy = np.meshgrid(xmin + step * np.arange(nx), ymin + step * np.arange(ny))
    free = (world.static_clearance(gx.ravel(), gy.ravel()) > margin).reshape(ny, nx)
    seen = np.zeros_like(free)
    i0, j0 = round((start[0] - xmin) / step), round((start[1] - ymin) / step)
    stack = [(j0, i0)] if 0 <= i0 < nx and 0 <= j0 < ny and free[j0, i0] else []
    while stack:
        j, i = stack.pop()
        if seen[j, i]:
            continue
        seen[j, i] = True
        for jj, ii in ((j + 1, i), (j - 1, i), (j, i + 1), (j, i - 1)):
            if 0 <= jj < ny and 0 <= ii < nx and free[jj, ii] and not seen[jj, ii]:
                stack.append((jj, ii))
    return seen, xmin, ymin


def random_moving_obstacles(
    world: GeometryWorld,
    count: int,
    seed: int = 0,
    *,
    radius: float = 0.2,
    speed: float = 0.5,
    keep_clear: KeepClear | None = None,
    spawn_clearance_m: float = 0.6,
) -> list[MovingObstacle]:
    """``count`` people walking in the free space reachable from the spawn, deterministic in seed.

    Each walks 1–2.5 m back and forth at speed ± 20 %, never closer than 5 cm to the static
    geometry, and its whole path stays ``spawn_clearance_m`` + radius from ``keep_clear``
    (one point or several, e.g. every robot of a fleet; default: the world's spawn) so that
    the robots start unobstructed. The free space is the one reachable from the first of
    those points with room for a person next to it (else from the world's spawn).
    """
    if count <= 0:
        return []
    rng = np.random.default_rng(seed)
    points = _keep_clear_points(world, keep_clear)
    margin, step = radius + 0.05, 0.1
    for origin in [*points, world.spawn[:2]]:  # the first with room for a person around it
        reach, x0, y0 = _reachable_cells(world, origin, margin, step)
        cells = np.argwhere(reach)
        if cells.size:
            break
    else:
        raise ValueError("no free space reachable from the spawn for moving obstacles")
    out: list[MovingObstacle] = []
    for _ in range(2000 * count):
        j, i = cells[rng.integers(len(cells))]
        start = (x0 + i * step, y0 + j * step)
        heading, length = rng.uniform(-math.pi, math.pi), rng.uniform(1.0, 2.5)
        end = (start[0] + length * math.cos(heading), start[1] + length * math.sin(heading))
        if _path_ok(
            world, reach, x0, y0, step, start, end, margin, points, spawn_clearance_m + radius
        ):
            v = speed * rng.uniform(0.8, 1.2)
            out.append(MovingObstacle(start, end, radius, v, float(rng.uniform(0, 2 * length))))
            if len(out) == count:
                return out
    raise ValueError(
        f"could not place {count} moving obstacles clear of the geometry and the spawn"
    )


def _keep_clear_points(world: GeometryWorld, keep_clear: KeepClear | None) -> np.ndarray:
    """(P, 2) points the people's paths stay away from (the spawn when none given)."""
    if keep_clear is None:
        return np.array([world.spawn[:2]], dtype=np.float64)
    points = np.asarray(keep_clear, dtype=np.float64).reshape(-1, 2)
    if len(points) == 0:
        raise ValueError("keep_clear needs at least one point")
    return points


def _path_ok(world, reach, x0, y0, step, start, end, margin, points, spawn_gap) -> bool:
    seg = np.array([[start[0], start[1], end[0], end[1]]])
    if _point_segment_distance(points[:, :1], points[:, 1:], seg).min() < spawn_gap:
        return False
    # samples 5 cm apart, each clear by margin: the whole path is clear by margin − 2.5 cm
    f = np.linspace(0.0, 1.0, int(math.dist(start, end) / 0.05) + 2)
    x, y = start[0] + f * (end[0] - start[0]), start[1] + f * (end[1] - start[1])
    i, j = np.rint((x - x0) / step).astype(int), np.rint((y - y0) / step).astype(int)
    if not ((i >= 0) & (i < reach.shape[1]) & (j >= 0) & (j < reach.shape[0])).all():
        return False
    return bool(reach[j, i].all() and (world.static_clearance(x, y) > margin).all())


# -- loading -------------------------------------------------------------------------------------
def parse_world(doc: Any, name: str = "geometry", where: str = "<world>") -> GeometryWorld:
    """A :class:`GeometryWorld` from a decoded geometry JSON document (world_file format)."""
    segments, circles, spawn = parse_geometry(doc, name, where)
    return GeometryWorld(np.array(segments), np.array(circles), [], name, spawn)


def _load_grid(path: Path, name: str) -> GridWorld:
    from estimator.maps import load_map  # firmware_sim may use the estimator's map loader

    return GridWorld(load_map(path), name=name)


def load_world(name_or_path: str | Path, *, moving_obstacles: int = 0, seed: int = 0) -> World:
    """A built-in world by name, a geometry JSON file, or a map_server YAML (→ GridWorld).

    ``moving_obstacles`` adds that many seeded walking people (geometry worlds only), clear
    of the spawn pose.
    """
    key = str(name_or_path)
    if key in BUILTIN_WORLDS:
        path, name = BUILTIN_WORLDS[key], key
    else:
        path, name = Path(key), Path(key).stem
        if not path.is_file():
            raise FileNotFoundError(
                f"no world {key!r}: not a built-in ({', '.join(BUILTIN_WORLDS)}) nor a file"
            )
    if path.suffix.lower() in (".yaml", ".yml"):
        if moving_obstacles:
            raise ValueError("moving obstacles need a geometry world, not an occupancy grid")
        return _load_grid(path, name)
    try:
        doc = json.loads(path.read_text())
    except UnicodeDecodeError as exc:
        raise WorldFormatError(f"{path}: not a text file ({exc})") from exc
    except json.JSONDecodeError as exc:
        raise WorldFormatError(
            f"{path}: invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from exc
    world = parse_world(doc, name, str(path))
    if key == "turtlebot3_world":
        world.spawn = TB3_WORLD_SPAWN
    if moving_obstacles:
        world = world.with_moving_obstacles(moving_obstacles, seed)
    return world
