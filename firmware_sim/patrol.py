"""A scripted patrol: drive a closed loop of waypoints forever with a pure-pursuit controller.

The default loop for ``turtlebot3_world`` weaves through the 3×3 cylinder grid — the lanes
half-way between cylinders and the ring between the cylinders and the outer wall — so the
lidar sees walls, pillars and cylinders from many places and headings (good for testing
localisation), and passes through the spawn pose (−2.0, −0.5).

Pure pursuit (Coulter 1992): steer along the circular arc that reaches the point of the path
one look-ahead distance ahead, curvature κ = 2 sin α / L_d, with α the bearing of that
point in the robot frame. Speed drops in sharp turns so that |ω| = v|κ| stays within the
limit; a goal behind the robot makes it turn on the spot first.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.tb3_models import TB3Model
from tb3_common.angles import wrap_angle

__all__ = ["TB3_WORLD_LOOP", "Patrol", "default_patrol", "smooth_loop"]

# Corners of the default loop (m, world frame = map frame). Lanes at ±0.55 run half-way
# between cylinders (0.8 m gaps); lanes at ±1.6 between the outer cylinders and the wall,
# hands and feet; x = −2.0 passes the spawn.
TB3_WORLD_LOOP: tuple[tuple[float, float], ...] = (
    (-2.0, -0.5),
    (-2.0, -1.0),
    (-1.6, -1.6),
    (-0.55, -1.6),
    (-0.55, -0.55),
    (0.55, -0.55),
    (0.55, -1.6),
    (1.6, -1.6),
    (1.6, 0.55),
    (0.55, 0.55),
    (0.55, 1.6),
    (-0.55, 1.6),
    (-0.55, 0.55),
    (-1.6, 0.55),
    (-2.0, 0.3),
)


def smooth_loop(corners: np.ndarray, iterations: int = 4, spacing_m: float = 0.05) -> np.ndarray:
    """A closed polyline through rounded corners (Chaikin corner cutting), resampled evenly.

    Chaikin keeps every point inside the convex hull of its neighbours: corners are cut,
    never overshot, so clearance checked on the polygon's inner side carries over.
    """
    pts = np.asarray(corners, dtype=np.float64)
    for _ in range(iterations):
        nxt = np.roll(pts, -1, axis=0)
        pts = np.stack([0.75 * pts + 0.25 * nxt, 0.25 * pts + 0.75 * nxt], axis=1).reshape(-1, 2)
    closed = np.vstack([pts, pts[:1]])
    seg = np.hypot(*np.diff(closed, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(8, int(s[-1] / spacing_m))
    u = np.linspace(0.0, s[-1], n, endpoint=False)
    return np.stack([np.interp(u, s, closed[:, 0]), np.interp(u, s, closed[:, 1])], axis=1)


class Patrol:
    """Pure pursuit around a closed path, forever.

    waypoints: (K, 2) closed loop (last joins first), dense enough to follow (see smooth_loop).
    ``command(pose)`` returns (v m/s, ω rad/s) with 0 ≤ v ≤ max_linear, |ω| ≤ max_angular.
    Progress is tracked along the loop (the nearest point is searched only a little ahead of
    the last one), so a path passing near itself is never short-cut. ``laps`` counts loops.
    """

    def __init__(
        self,
        waypoints: np.ndarray,
        max_linear: float,
        max_angular: float,
        *,
        lookahead_m: float = 0.25,
        search_ahead_m: float = 0.6,
    ) -> None:
        wp = np.asarray(waypoints, dtype=np.float64)
        if wp.ndim != 2 or wp.shape[1] != 2 or len(wp) < 3:
            raise ValueError("waypoints must be a (K ≥ 3, 2) array")
        if not (max_linear > 0 and max_angular > 0):
            raise ValueError("speed limits must be positive")
        self.waypoints = wp
        self.max_linear = float(max_linear)
        self.max_angular = float(max_angular)
        self.lookahead_m = lookahead_m
        seg = np.hypot(*np.diff(np.vstack([wp, wp[:1]]), axis=0).T)
        self._cum = np.concatenate([[0.0], np.cumsum(seg)])  # arc length at each waypoint
        self.length_m = float(self._cum[-1])
        self._search = max(2, int(np.ceil(search_ahead_m / max(float(seg.mean()), 1e-9))))
        self._index: int | None = None
        self.laps = 0
        self.progress_m = 0.0  # total arc length covered, all laps

    def _advance_index(self, x: float, y: float) -> int:
        k = len(self.waypoints)
        if self._index is None:  # first call: anywhere on the loop
            self._index = int(
                np.argmin(np.hypot(self.waypoints[:, 0] - x, self.waypoints[:, 1] - y))
            )
            return self._index
        ahead = (self._index + np.arange(self._search + 1)) % k
        d = np.hypot(self.waypoints[ahead, 0] - x, self.waypoints[ahead, 1] - y)
        new = int(ahead[int(np.argmin(d))])
        self.progress_m += float((self._cum[new] - self._cum[self._index]) % self.length_m)
        self.laps = int(self.progress_m // self.length_m)
        self._index = new
        return new

    def goal(self, x: float, y: float) -> tuple[float, float]:
        """The look-ahead point: first waypoint past the nearest one that is ≥ L_d away."""
        k = len(self.waypoints)
        i = self._advance_index(x, y)
        for j in range(1, k):
            px, py = self.waypoints[(i + j) % k]
            if math.hypot(px - x, py - y) >= self.lookahead_m:
                return float(px), float(py)
        return float(self.waypoints[(i + 1) % k, 0]), float(self.waypoints[(i + 1) % k, 1])

    def command(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """(v, ω) to follow the loop from ``pose`` (x, y, yaw)."""
        x, y, yaw = pose
        gx, gy = self.goal(x, y)
        alpha = math.atan2(gy - y, gx - x) - yaw
        alpha = wrap_angle(alpha)
        if abs(alpha) > math.pi / 2:  # goal behind: turn on the spot towards it
            return 0.0, math.copysign(self.max_angular, alpha)
        dist = math.hypot(gx - x, gy - y)
        kappa = 2.0 * math.sin(alpha) / max(dist, 1e-6)  # pure pursuit arc curvature
        v = self.max_linear
        if abs(kappa) * v > self.max_angular:
            v = self.max_angular / abs(kappa)
        w = max(-self.max_angular, min(self.max_angular, v * kappa))
        return v, w


def default_patrol(world_name: str = "turtlebot3_world", model: TB3Model | None = None) -> Patrol:
    """The built-in patrol loop of a built-in world, within the model's limits (≤ 0.2 m/s, 1.5 rad/s)."""
    if world_name != "turtlebot3_world":
        raise ValueError(f"no default patrol for world {world_name!r} (only turtlebot3_world)")
    max_v, max_w = 0.2, 1.5
    if model is not None:
        max_v, max_w = min(max_v, model.max_linear_m_s), min(max_w, model.max_angular_rad_s)
    return Patrol(smooth_loop(np.array(TB3_WORLD_LOOP)), max_v, max_w)
