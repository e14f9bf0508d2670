"""One world shared by many emulated robots: each robot's body is an obstacle for the others.

A :class:`FleetWorld` wraps the static world (geometry or grid, with its walking people)
and the bodies of every robot in it. A robot's body is the rectangle of its model's
footprint (:data:`FOOTPRINTS`, sources in docs/world.md), placed where that robot's
:class:`~firmware_sim.robot.SimRobot` was at each reading's time. Each robot's lidar casts
through :meth:`FleetWorld.seen_by`, a view that leaves out the robot's own body.

Bodies move only as their robots are driven; nothing collides (robots pass through each
other and through walls, as the single emulated robot passes through walls).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from firmware_sim import lidar_kernels as kernels
from firmware_sim.grid_world import rays_f64, times_f64
from firmware_sim.robot import Pose2D, SimRobot

__all__ = ["FOOTPRINTS", "POSE_SLOT_S", "FleetView", "FleetWorld", "Footprint", "RobotBody"]

# Bodies are placed where they were in the reading's 2 ms time slot: each body's box is
# computed once per slot for every lidar of the fleet (FleetWorld._boxes_at), at the slot's
# middle or the latest time known, so a reading sees a body as it was at most 2 ms from the
# reading's own time: at TurtleBot3 speeds (≤ 0.26 m/s, ≤ 2.84 rad/s) ≤ 0.5 mm of travel and
# ≤ 6 mrad of turn (≤ 0.8 mm at a Burger's corner), below the lidars' 1 mm resolution.
POSE_SLOT_S = 0.002
_KEPT_SLOTS = 128  # 256 ms of boxes: every lidar's packets, even after a late timer
_NO_SLOTS = np.zeros(0, dtype=np.int64)  # each ray's row of the box table: its slot − first


@dataclass(frozen=True, slots=True)
class Footprint:
    """A model's body seen from above: a ``length_m`` × ``width_m`` rectangle (x along the
    heading) centred ``centre_x_m`` ahead of base_footprint (the wheel axle's centre)."""

    length_m: float
    width_m: float
    centre_x_m: float

    @property
    def circumradius_m(self) -> float:
        """Distance from base_footprint to the farthest corner: a disc covering any yaw."""
        return math.hypot(abs(self.centre_x_m) + self.length_m / 2, self.width_m / 2)

    def corners(self, pose: Pose2D) -> np.ndarray:
        """(4, 2) world corners, counter-clockwise, of the body at ``pose``."""
        x, y, yaw = pose
        hx, hy = self.length_m / 2, self.width_m / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]]) + [self.centre_x_m, 0.0]
        c, s = math.cos(yaw), math.sin(yaw)
        return np.column_stack(
            [x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]]
        )


# ROBOTIS TurtleBot3 e-Manual, "Specifications": Size (L x W x H) Burger 138 × 178 × 192 mm,
# Waffle and Waffle Pi 281 × 306 × 141 mm. Centre: the middle of the footprint polygons in
# ROBOTIS' turtlebot3_navigation costmap parameters (Burger x −0.105..0.041, Waffle/Waffle Pi
# x −0.205..0.077), which is also where the LDS sits (base_scan, drivers/tb3_models.py).
FOOTPRINTS: dict[str, Footprint] = {
    "burger": Footprint(0.138, 0.178, -0.032),
    "waffle": Footprint(0.281, 0.306, -0.064),
    "waffle_pi": Footprint(0.281, 0.306, -0.064),
}


@dataclass(frozen=True, slots=True)
class RobotBody:
    """One robot as an obstacle: its moving body and the rectangle it occupies."""

    robot: SimRobot
    footprint: Footprint

    def poses_at(self, times: Sequence[float], now: float | None = None) -> list[Pose2D]:
        """Poses at the given times (the body brought up to the latest, at most ``now``)."""
        robot = self.robot
        robot.advance(min(max(times), robot.clock() if now is None else now))
        return [robot.pose_at(t) for t in times]


class FleetWorld:
    """The shared world: ``base`` (static geometry, people) plus every robot's body."""

    def __init__(self, base: Any, bodies: Sequence[RobotBody]) -> None:
        self.base = base
        self.bodies = list(bodies)
        fp = [b.footprint for b in self.bodies]
        self._half_x = np.array([f.length_m / 2 for f in fp])
        self._half_y = np.array([f.width_m / 2 for f in fp])
        self._centre_x = np.array([f.centre_x_m for f in fp])
        self._radius = np.hypot(self._half_x, self._half_y)  # box centre to a corner
        # every body's box in the last _KEPT_SLOTS time slots: slot k in row k % _KEPT_SLOTS
        self._ring = np.zeros((_KEPT_SLOTS, len(self.bodies), 4))
        self._ring_slot = [-1] * _KEPT_SLOTS  # the slot each row holds (-1: none yet)
        self._others_of: dict[int | None, np.ndarray] = {}

    @property
    def name(self) -> str:
        return str(self.base.name)

    @property
    def spawn(self) -> tuple[float, float, float]:
        return tuple(self.base.spawn)  # type: ignore[return-value]

    def seen_by(self, index: int) -> FleetView:
        """The world as robot ``index``'s sensors see it: every body but its own."""
        return FleetView(self, exclude=index)

    def raycast(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
        *,
        exclude: int | None = None,
    ) -> np.ndarray:
        """(N,) distance to the first hit; bodies count only when ``t`` is given (the static
        world's rule for moving things), robot ``exclude`` not at all. The boxes are cast by
        the compiled kernel (firmware_sim/lidar_kernels.py)."""
        x, y, a = rays_f64(ox, oy, angles)
        out = np.array(self.base.raycast(x, y, a, max_range, t), dtype=np.float64)
        others = self._others(exclude)
        if t is None or len(others) == 0:
            return out
        times = times_f64(t, x.shape[0])
        stamps = times.tolist()
        first = math.floor(min(stamps) / POSE_SLOT_S)
        last = math.floor(max(stamps) / POSE_SLOT_S)
        if last - first < 16:  # an LDS-01 packet spans 1 to 3 slots, an LDS-02 frame 3 or 4
            for k in range(first, last + 1):
                self._boxes_at(k)
            # ray i reads row ⌊t / POSE_SLOT_S⌋ % _KEPT_SLOTS of the ring
            table, origin, slot = self._ring, 0, _NO_SLOTS
        else:
            (table, slot), origin = self._box_table(times), 0
        kernels.cast_boxes(
            x, y, a, times, POSE_SLOT_S, origin, table, slot, others, self._half_x,
            self._half_y, float(max_range), out,
        )  # fmt: skip
        return out

    def _dense_boxes(self, first: int, last: int) -> np.ndarray:
        """(last − first + 1, M, 4) every body's box in each slot from first to last."""
        if first == last:  # most LDS-01 packets
            return self._boxes_at(first)[None]
        return np.array([self._boxes_at(k) for k in range(first, last + 1)])

    def _box_table(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K, M, 4) every body's box in each time slot the rays span, and (N,) each ray's
        row of it."""
        slots = np.floor(times / POSE_SLOT_S).astype(np.int64)
        first, last = int(slots.min()), int(slots.max())
        if last - first < 16:
            return self._dense_boxes(first, last), slots - first
        unique, inverse = np.unique(slots, return_inverse=True)
        # copies: more slots than the ring holds may be asked for
        table = np.array([self._boxes_at(int(k)).copy() for k in unique])
        return table, inverse.ravel().astype(np.int64)

    def raycast_numpy(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
        *,
        exclude: int | None = None,
    ) -> np.ndarray:
        """:meth:`raycast` by whole-array numpy passes, the base world's ``raycast_numpy``
        when it has one (the emulator's caster before the compiled one; the reference)."""
        x, y, a = rays_f64(ox, oy, angles)
        base = getattr(self.base, "raycast_numpy", self.base.raycast)
        out = np.asarray(base(x, y, a, max_range, t), dtype=np.float64)
        others = self._others(exclude)
        if t is None or len(others) == 0:
            return out
        times = times_f64(t, x.shape[0])
        boxes = self._boxes_for(times)[:, others]  # (N or 1, M, 4)
        dx, dy = np.cos(a), np.sin(a)
        near = _near_rays(x, y, dx, dy, boxes, self._radius[others])
        if not near.any():  # most readings: no robot near any ray
            return out
        picked = others[near]
        hit = _ray_boxes(x, y, dx, dy, boxes[:, near], self._half_x[picked], self._half_y[picked])
        hit[hit > max_range] = np.inf
        return np.minimum(out, hit)

    def _boxes_for(self, times: np.ndarray) -> np.ndarray:
        """(N, M, 4) the boxes each ray meets at its time, or (1, M, 4) when they share a slot."""
        table, slot = self._box_table(times)
        return table if len(table) == 1 else table[slot]

    def _others(self, exclude: int | None) -> np.ndarray:
        """Indices of every body but ``exclude`` (kept per robot)."""
        others = self._others_of.get(exclude)
        if others is None:
            others = np.array([i for i in range(len(self.bodies)) if i != exclude], dtype=np.intp)
            self._others_of[exclude] = others
        return others

    def _boxes_at(self, slot: int) -> np.ndarray:
        """(M, 4): every body's box centre x, y and heading cos, sin in time slot ``slot``
        (a row of the ring, computed the first time the slot is asked for)."""
        row = slot % _KEPT_SLOTS
        boxes = self._ring[row]
        if self._ring_slot[row] == slot:
            return boxes
        now = self.bodies[0].robot.clock()
        t = min((slot + 0.5) * POSE_SLOT_S, now)
        poses = np.array([body.poses_at([t], now)[0] for body in self.bodies])
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        boxes[:, 0] = poses[:, 0] + self._centre_x * c
        boxes[:, 1] = poses[:, 1] + self._centre_x * s
        boxes[:, 2], boxes[:, 3] = c, s
        self._ring_slot[row] = slot
        return boxes

    def collides(
        self,
        x: float,
        y: float,
        radius: float,
        t: float | None = None,
        *,
        exclude: int | None = None,
    ) -> bool:
        """True when a disc at (x, y) touches the static world or (at time t) another body."""
        if self.base.collides(x, y, radius, t):
            return True
        if t is None:
            return False
        for i, body in enumerate(self.bodies):
            if i != exclude and _box_distance(x, y, body, float(t)) <= radius:
                return True
        return False


class FleetView:
    """A :class:`~firmware_sim.world.World` for one robot's sensors (``FleetWorld.seen_by``).

    Attributes it does not define (``moving``, ``segments``, ``bounds``...) are the static
    world's.
    """

    def __init__(self, fleet: FleetWorld, exclude: int) -> None:
        self.fleet = fleet
        self.exclude = exclude
        self.name = fleet.name
        self.spawn = fleet.spawn

    def raycast(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        return self.fleet.raycast(ox, oy, angles, max_range, t, exclude=self.exclude)

    def raycast_numpy(
        self,
        ox: np.ndarray | float,
        oy: np.ndarray | float,
        angles: np.ndarray | float,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray:
        return self.fleet.raycast_numpy(ox, oy, angles, max_range, t, exclude=self.exclude)

    def collides(self, x: float, y: float, radius: float, t: float | None = None) -> bool:
        return self.fleet.collides(x, y, radius, t, exclude=self.exclude)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.fleet.base, name)


def _near_rays(ox, oy, dx, dy, boxes: np.ndarray, radius) -> np.ndarray:
    """(M,) whether any ray passes within ``radius`` of box j's centre, ahead of its origin
    (a cheap superset of the boxes a ray can meet)."""
    wx = boxes[..., 0] - ox[:, None]
    wy = boxes[..., 1] - oy[:, None]
    along = wx * dx[:, None] + wy * dy[:, None]
    across = wx * dy[:, None] - wy * dx[:, None]
    return ((np.abs(across) <= radius) & (along >= -radius)).any(axis=0)


def _ray_boxes(ox, oy, dx, dy, boxes: np.ndarray, hx, hy) -> np.ndarray:
    """(N,) distance along unit rays to the nearest of M oriented boxes (slab test).

    ``boxes`` (N or 1, M, 4) holds box j's centre x, y and heading cos, sin for ray i; its
    half sizes are hx[j], hy[j]. A ray starting inside a box sees the box's far side.
    """
    c, s = boxes[..., 2], boxes[..., 3]
    wx = ox[:, None] - boxes[..., 0]
    wy = oy[:, None] - boxes[..., 1]
    px, py = c * wx + s * wy, c * wy - s * wx  # origins in each box's frame
    lx, ly = c * dx[:, None] + s * dy[:, None], c * dy[:, None] - s * dx[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        ix, iy = 1.0 / lx, 1.0 / ly
        ax, bx = (-hx - px) * ix, (hx - px) * ix
        ay, by = (-hy - py) * iy, (hy - py) * iy
    near = np.maximum(np.minimum(ax, bx), np.minimum(ay, by))
    far = np.minimum(np.maximum(ax, bx), np.maximum(ay, by))
    # a ray exactly along a box edge gives NaN (0 · inf): a graze, not a hit
    hit = far >= np.maximum(near, 0.0)
    dist = np.where(near >= 0.0, near, far)
    return np.where(hit, dist, np.inf).min(axis=1)


def _box_distance(x: float, y: float, body: RobotBody, t: float) -> float:
    """Distance from (x, y) to ``body``'s rectangle at time t (0 inside)."""
    bx, by, yaw = body.poses_at([t])[0]
    fp = body.footprint
    c, s = math.cos(yaw), math.sin(yaw)
    wx, wy = x - (bx + fp.centre_x_m * c), y - (by + fp.centre_x_m * s)
    px, py = abs(c * wx + s * wy), abs(c * wy - s * wx)
    return math.hypot(max(0.0, px - fp.length_m / 2), max(0.0, py - fp.width_m / 2))
