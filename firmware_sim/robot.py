"""The simulated robot body: a differential drive with noisy wheels and a true pose.

Every emulated device of one robot (OpenCR, direct XL430 motors, lidars, CAN encoders)
shares one :class:`SimRobot`, so they all see the same motion.

Kinematics (ROS frame: x forward, y left, yaw counter-clockwise):
    v = r (u_l + u_r) / 2,   θ̇ = (r / L) (u_r − u_l)
with wheel angular velocities u in rad/s, radius r and separation L. The lecture
(docs/estimator-models.md §6.1) writes θ̇ = (r/L)(u_l − u_r); in the ROS frame a faster right
wheel turns left, so the physical sign is the one above.

Real motion is noisy (the lecture's "real motion model"): during each control period the
actual wheel speeds are the commanded ones plus zero-mean Gaussian noise with standard
deviation α1|u_l| + α2|u_r| (left) and α3|u_l| + α4|u_r| (right). Between noise draws the
wheel speeds are constant, so the pose is integrated exactly along circular arcs.

Where the noise lives: the motors' velocity loops turn the wheels at the commanded speed,
and the encoders count that rotation (``wheel_angle_rad``, ``wheel_velocity_rad_s``); the
noise is the difference between the wheels' rotation and the ground motion (slip, tyre
deformation, uneven floor), so it moves the true pose but not the encoders. That is what
makes wheel odometry drift from the truth, as the odometry motion model assumes. With the
noise off, the encoders and the true pose agree exactly.
"""

from __future__ import annotations

import bisect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.tb3_models import TB3Model
from tb3_common.angles import wrap_angle

__all__ = ["Pose2D", "SimRobot", "WheelNoise"]

Pose2D = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class WheelNoise:
    """α1..α4 of the lecture's differential-drive noise (std of wheel speed, per |u|)."""

    alpha1: float = 0.0
    alpha2: float = 0.0
    alpha3: float = 0.0
    alpha4: float = 0.0

    @property
    def is_zero(self) -> bool:
        return self.alpha1 == self.alpha2 == self.alpha3 == self.alpha4 == 0.0


def integrate_arc(pose: Pose2D, v: float, w: float, dt: float) -> Pose2D:
    """Exact pose after driving at constant (v, w) for dt seconds."""
    x, y, th = pose
    if abs(w) < 1e-9:
        return (x + v * dt * math.cos(th), y + v * dt * math.sin(th), th)
    th2 = th + w * dt
    r = v / w
    return (
        x + r * (math.sin(th2) - math.sin(th)),
        y - r * (math.cos(th2) - math.cos(th)),
        wrap_angle(th2),
    )


@dataclass(slots=True)
class _Segment:
    t0: float
    pose0: Pose2D
    v: float
    w: float


class SimRobot:
    """A TurtleBot3 body moving in continuous time.

    Call :meth:`advance(now)` to bring the state up to ``now`` (any emulator may do so;
    calls are idempotent for the same time). Commands take effect from the moment they
    are given. ``pose_at(t)`` answers for any time in the last ``history_s`` seconds.
    """

    def __init__(
        self,
        model: TB3Model,
        start_pose: Pose2D = (0.0, 0.0, 0.0),
        noise: WheelNoise | None = None,
        rng: np.random.Generator | None = None,
        clock: Callable[[], float] = time.time,
        noise_period_s: float = 0.02,  # OpenCR firmware motor loop: 20 ms
        history_s: float = 10.0,
    ) -> None:
        self.model = model
        self.noise = noise or WheelNoise()
        self.rng = rng or np.random.default_rng(0)
        self.clock = clock
        self.noise_period_s = noise_period_s
        self.history_s = history_s
        now = clock()
        self._t = now
        self._pose: Pose2D = (
            float(start_pose[0]),
            float(start_pose[1]),
            wrap_angle(float(start_pose[2])),
        )
        self._cmd = (0.0, 0.0)  # commanded wheel angular velocities (rad/s), left/right
        self._actual = (0.0, 0.0)
        self._next_noise_t = now
        self.wheel_angle_rad = [0.0, 0.0]  # cumulative wheel rotation (what encoders count), L/R
        self._segments: list[_Segment] = [_Segment(now, self._pose, 0.0, 0.0)]
        self._seg_t: list[float] = [now]
        self._seg_rows: list[tuple[float, ...]] = [(now, *self._pose, 0.0, 0.0)]  # arcs_between

    # -- commands --------------------------------------------------------------
    def set_wheel_velocity(
        self, left_rad_s: float, right_rad_s: float, now: float | None = None
    ) -> None:
        """Command wheel angular velocities (rad/s, forward positive for both wheels)."""
        self.advance(self.clock() if now is None else now)
        cmd = (float(left_rad_s), float(right_rad_s))
        if cmd != self._cmd:
            self._cmd = cmd
            self._next_noise_t = self._t  # redraw the actual speeds at once
            self._draw_actual()

    def set_body_velocity(self, v: float, w: float, now: float | None = None) -> None:
        """Command body (v m/s, ω rad/s) through the inverse kinematics."""
        r, sep = self.model.wheel_radius_m, self.model.wheel_separation_m
        self.set_wheel_velocity((v - w * sep / 2) / r, (v + w * sep / 2) / r, now)

    def teleport(self, pose: Pose2D, now: float | None = None) -> None:
        """Move the true pose instantly (kidnapped-robot tests); wheels don't notice."""
        self.advance(self.clock() if now is None else now)
        self._pose = (pose[0], pose[1], wrap_angle(pose[2]))
        self._push_segment()

    # -- state -----------------------------------------------------------------
    @property
    def commanded_wheel_velocity(self) -> tuple[float, float]:
        return self._cmd

    @property
    def wheel_velocity_rad_s(self) -> tuple[float, float]:
        """Wheel angular velocities as the encoders see them (the commanded ones)."""
        return self._cmd

    @property
    def ground_wheel_velocity_rad_s(self) -> tuple[float, float]:
        """Effective wheel speeds over the ground now (command + the lecture's noise)."""
        return self._actual

    @property
    def body_velocity(self) -> tuple[float, float]:
        """True body velocity (v m/s, ω rad/s) over the ground, noise included."""
        ul, ur = self._actual
        r, sep = self.model.wheel_radius_m, self.model.wheel_separation_m
        return r * (ul + ur) / 2, r * (ur - ul) / sep

    @property
    def time(self) -> float:
        return self._t

    @property
    def pose(self) -> Pose2D:
        return self._pose

    def advance(self, now: float) -> None:
        """Integrate the motion up to ``now`` (no-op for times already reached)."""
        while self._t < now:
            if self._next_noise_t <= self._t:
                self._draw_actual()
            t_end = min(now, self._next_noise_t)
            self._integrate(t_end - self._t)
            self._t = t_end

    def pose_at(self, t: float) -> Pose2D:
        """The true pose at time ``t`` (clamped to the kept history and to now)."""
        if t >= self._t:
            return self._pose
        i = max(0, bisect.bisect_right(self._seg_t, t) - 1)
        seg = self._segments[i]
        return integrate_arc(seg.pose0, seg.v, seg.w, max(0.0, t - seg.t0))

    def arcs_between(self, t_first: float, t_last: float) -> np.ndarray | None:
        """(K, 6) rows t0, x, y, yaw, v, w of the arcs driven from ``t_first`` to ``t_last``,
        oldest first: :meth:`pose_at` (t) for t in the span is ``integrate_arc`` from the last
        row with t0 ≤ t (the first row for earlier times). None when ``t_last`` is not in the
        past (pose_at answers with the pose now there)."""
        if t_last >= self._t:
            return None
        i = max(0, bisect.bisect_right(self._seg_t, t_first) - 1)
        j = max(0, bisect.bisect_right(self._seg_t, t_last) - 1)
        return np.array(self._seg_rows[i : j + 1])

    # -- internals -------------------------------------------------------------
    def _draw_actual(self) -> None:
        ul, ur = self._cmd
        n = self.noise
        if n.is_zero:
            self._actual = (ul, ur)
        else:
            sl = n.alpha1 * abs(ul) + n.alpha2 * abs(ur)
            sr = n.alpha3 * abs(ul) + n.alpha4 * abs(ur)
            self._actual = (
                ul + sl * self.rng.standard_normal(),
                ur + sr * self.rng.standard_normal(),
            )
        self._next_noise_t = self._t + self.noise_period_s
        self._push_segment()

    def _push_segment(self) -> None:
        v, w = self.body_velocity
        self._segments.append(_Segment(self._t, self._pose, v, w))
        self._seg_t.append(self._t)
        self._seg_rows.append((self._t, *self._pose, v, w))
        cutoff = self._t - self.history_s
        if len(self._seg_t) > 64 and self._seg_t[32] < cutoff:
            k = bisect.bisect_left(self._seg_t, cutoff) - 1
            if k > 0:
                del self._segments[:k]
                del self._seg_t[:k]
                del self._seg_rows[:k]

    def _integrate(self, dt: float) -> None:
        if dt <= 0:
            return
        v, w = self.body_velocity
        self._pose = integrate_arc(self._pose, v, w, dt)
        self.wheel_angle_rad[0] += self._cmd[0] * dt
        self.wheel_angle_rad[1] += self._cmd[1] * dt
