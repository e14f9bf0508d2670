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

from firmware_sim.grid_world import as_rays
from firmware_sim.robot import Pose2D, SimRobot

__all__ = ["FOOTPRINTS", "POSE_STEP_S", "FleetView", "FleetWorld", "Footprint", "RobotBody"]

# Bodies are placed at their pose at the reading's time to within POSE_STEP_S / 2 (one pose
# per body per 5 ms of reading times): at TurtleBot3 speeds (≤ 0.26 m/s, ≤ 2.84 rad/s) that
# is ≤ 0.7 mm of travel and ≤ 7 mrad of turn, below the lidars' 1 mm resolution at the edge
# of a burger. An LDS-01 packet spans 3.3 ms and an LDS-02 frame 5.2 ms: one or two poses.
POSE_STEP_S = 0.005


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

    def poses_at(self, times: np.ndarray) -> np.ndarray:
        """(K, 3) poses at the given (K,) times (the body brought up to the latest first)."""
        self.robot.advance(min(float(times.max()), self.robot.clock()))
        return np.array([self.robot.pose_at(float(t)) for t in times])


class FleetWorld:
    """The shared world: ``base`` (static geometry, people) plus every robot's body."""

    def __init__(self, base: Any, bodies: Sequence[RobotBody]) -> None:
        self.base = base
        self.bodies = list(bodies)
        fp = [b.footprint for b in self.bodies]
        self._half_x = np.array([f.length_m / 2 for f in fp])
        self._half_y = np.array([f.width_m / 2 for f in fp])
        self._centre_x = np.array([f.centre_x_m for f in fp])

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
        world's rule for moving things), robot ``exclude`` not at all."""
        out = np.asarray(self.base.raycast(ox, oy, angles, max_range, t), dtype=np.float64)
        others = [i for i in range(len(self.bodies)) if i != exclude]
        if t is None or not others:
            return out
        x, y, a = as_rays(ox, oy, angles)
        times = np.broadcast_to(np.asarray(t, dtype=np.float64), x.shape).ravel()
        poses = self._body_poses(others, times)  # (N, M, 3)
        hit = _ray_boxes(
            x, y, np.cos(a), np.sin(a), poses,
            self._centre_x[others], self._half_x[others], self._half_y[others],
        )  # fmt: skip
        hit[hit > max_range] = np.inf
        return np.minimum(out, hit)

    def _body_poses(self, others: list[int], times: np.ndarray) -> np.ndarray:
        """(N, M, 3): each listed body's pose at each ray's time, one pose per POSE_STEP_S."""
        t0, t1 = float(times.min()), float(times.max())
        buckets, inverse = np.unique(
            ((times - t0) / POSE_STEP_S).astype(np.int64), return_inverse=True
        )
        ref = np.clip(t0 + (buckets + 0.5) * POSE_STEP_S, t0, t1)
        table = np.stack([self.bodies[i].poses_at(ref) for i in others], axis=1)  # (B, M, 3)
        return table[inverse.ravel()]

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

    def collides(self, x: float, y: float, radius: float, t: float | None = None) -> bool:
        return self.fleet.collides(x, y, radius, t, exclude=self.exclude)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.fleet.base, name)


def _ray_boxes(ox, oy, dx, dy, poses: np.ndarray, cx, hx, hy) -> np.ndarray:
    """(N,) distance along unit rays to the nearest of M oriented boxes (slab test).

    ``poses`` (N, M, 3) places box j for ray i; box j is centred ``cx[j]`` ahead of its pose
    with half sizes hx[j], hy[j]. A ray starting inside a box sees the box's far side.
    """
    c, s = np.cos(poses[..., 2]), np.sin(poses[..., 2])
    wx = ox[:, None] - (poses[..., 0] + cx * c)
    wy = oy[:, None] - (poses[..., 1] + cx * s)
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
    bx, by, yaw = body.poses_at(np.array([t]))[0]
    fp = body.footprint
    c, s = math.cos(yaw), math.sin(yaw)
    wx, wy = x - (bx + fp.centre_x_m * c), y - (by + fp.centre_x_m * s)
    px, py = abs(c * wx + s * wy), abs(c * wy - s * wx)
    return math.hypot(max(0.0, px - fp.length_m / 2), max(0.0, py - fp.width_m / 2))
