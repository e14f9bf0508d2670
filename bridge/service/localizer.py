"""The estimator side of the service: odometry history and MCL, scan by scan.

No asyncio here. :class:`OdometryHistory` lives on the event loop (drivers feed it);
:class:`Localizer` lives on the one estimator thread (bridge/service/core.py hands it every job
through a single-worker executor, so scans and initial-pose requests are applied in order).

Per revolution (issue 5 §1): the odometry pose at the scan's time (interpolated), one MCL
cycle — predict with the odometry step, weight with the beam model when the robot moved
(always on the first scan after an initialisation), resample when the ESS is low — and a
pose for every scan, unlike AMCL's "update only after 0.25 m". While the lidar is down,
:meth:`Localizer.odometry_update` moves the particles with odometry alone, so the published
covariance grows with the distance travelled (the motion model's noise).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from bridge.net.payloads import InitialPoseCommand
from drivers.samples import OdometrySample
from estimator.maps import OccupancyGrid
from estimator.mcl import MCLConfig, MonteCarloLocalization
from estimator.raycast import RayCaster, make_ray_caster
from estimator.sensors import BeamModel, BeamModelParams

__all__ = [
    "INITIAL_POSE_COVARIANCE",
    "Localizer",
    "OdometryHistory",
    "PoseResult",
    "cov3_from_ros",
    "deskew",
]

# nav2_amcl's initial pose covariance (0.5 m, 0.5 m, π/12 rad std; docs/protocols/zenoh-ros2.md §4)
INITIAL_POSE_COVARIANCE = np.diag([0.25, 0.25, (math.pi / 12) ** 2])
# how far past the newest odometry sample a pose may be extrapolated with its (v, w)
MAX_EXTRAPOLATION_S = 0.25
# beams per scan used by the beam model (BeamModel's own default, spread over the revolution)
DEFAULT_MAX_BEAMS = 60
# below these spreads (position std m, yaw std rad) the set counts as converged: a robot
# standing still is then no longer re-weighted
CONVERGED_STD = (0.10, 0.10)
# jitter (x m, y m, yaw rad std) applied before each scan weighted while standing unconverged
ROUGHENING_STD = (0.02, 0.02, 0.02)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class OdometryHistory:
    """The last ``horizon_s`` of wheel odometry, to read the odom pose at any recent time."""

    def __init__(self, horizon_s: float = 10.0) -> None:
        self.horizon_s = horizon_s
        self._samples: deque[OdometrySample] = deque()
        self.out_of_order = 0

    @property
    def latest(self) -> OdometrySample | None:
        return self._samples[-1] if self._samples else None

    def add(self, sample: OdometrySample) -> None:
        values = (sample.stamp, sample.x, sample.y, sample.yaw, sample.v, sample.w)
        if not all(math.isfinite(v) for v in values):
            self.out_of_order += 1
            return
        if self._samples and sample.stamp <= self._samples[-1].stamp:
            self.out_of_order += 1  # a clock step or a replayed sample: keep time monotonic
            return
        self._samples.append(sample)
        while self._samples and self._samples[0].stamp < sample.stamp - self.horizon_s:
            self._samples.popleft()

    def at(self, t: float) -> tuple[float, float, float] | None:
        """Odom pose (x, y, yaw) at time ``t``: interpolated between samples, extrapolated a
        little past the newest with its velocity, clamped to the oldest; None when empty."""
        if not self._samples:
            return None
        newest = self._samples[-1]
        if t >= newest.stamp:
            dt = min(t - newest.stamp, MAX_EXTRAPOLATION_S)
            yaw = newest.yaw + 0.5 * newest.w * dt  # midpoint heading of the arc
            return (
                newest.x + newest.v * dt * math.cos(yaw),
                newest.y + newest.v * dt * math.sin(yaw),
                _wrap(newest.yaw + newest.w * dt),
            )
        after = newest
        for before in reversed(self._samples):
            if before.stamp <= t:
                f = (t - before.stamp) / (after.stamp - before.stamp)
                return (
                    before.x + f * (after.x - before.x),
                    before.y + f * (after.y - before.y),
                    _wrap(before.yaw + f * _wrap(after.yaw - before.yaw)),
                )
            after = before
        oldest = self._samples[0]
        return (oldest.x, oldest.y, oldest.yaw)

    def poses_at(self, times: np.ndarray) -> np.ndarray | None:
        """Vectorised :meth:`at` for many times (one per beam): (N, 3), or None when empty."""
        if not self._samples:
            return None
        s = self._samples
        t = np.fromiter((o.stamp for o in s), float, len(s))
        x = np.fromiter((o.x for o in s), float, len(s))
        y = np.fromiter((o.y for o in s), float, len(s))
        yaw = np.unwrap(np.fromiter((o.yaw for o in s), float, len(s)))
        q = np.asarray(times, dtype=np.float64)
        out = np.column_stack([np.interp(q, t, x), np.interp(q, t, y), np.interp(q, t, yaw)])
        late = q > t[-1]
        if late.any():  # past the newest sample: along its arc, as at()
            newest = s[-1]
            dt = np.minimum(q[late] - t[-1], MAX_EXTRAPOLATION_S)
            heading = yaw[-1] + 0.5 * newest.w * dt
            out[late, 0] = x[-1] + newest.v * dt * np.cos(heading)
            out[late, 1] = y[-1] + newest.v * dt * np.sin(heading)
            out[late, 2] = yaw[-1] + newest.w * dt
        out[:, 2] = (out[:, 2] + np.pi) % (2 * np.pi) - np.pi
        return out


def deskew(
    ranges: np.ndarray,
    angles: np.ndarray,
    beam_odom: np.ndarray,
    ref_odom: Sequence[float],
    laser_pose: Sequence[float],
) -> tuple[np.ndarray, np.ndarray]:
    """Undo the robot's motion during a revolution: each beam's reading, taken from the sensor
    pose at its own time (``beam_odom`` (B, 3), odom frame), re-expressed from the sensor pose
    at the reference time (``ref_odom``). A TurtleBot3 turning at 1.5 rad/s turns 17° during
    one 0.2 s LDS-01 revolution; without this the beams at both ends of the scan are off by
    ±8.5° from the single pose the beam model assumes. Returns (ranges, angles), (B,) each;
    beams without a reading (0.0 = no return, NaN = no data) keep their value and only have
    their direction corrected."""
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(angles, dtype=np.float64)
    lx, ly, lth = (float(v) for v in laser_pose)

    def sensor(o: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, s_ = np.cos(o[..., 2]), np.sin(o[..., 2])
        return o[..., 0] + c * lx - s_ * ly, o[..., 1] + s_ * lx + c * ly, o[..., 2] + lth

    sx, sy, sth = sensor(np.asarray(beam_odom, dtype=np.float64))
    rx, ry, rth = sensor(np.asarray(ref_odom, dtype=np.float64))
    valid = np.isfinite(r) & (r > 0)
    rv = np.where(valid, r, 0.0)
    ex, ey = sx + rv * np.cos(sth + a), sy + rv * np.sin(sth + a)
    dx, dy = ex - rx, ey - ry
    new_r = np.where(valid, np.hypot(dx, dy), r)
    new_a = np.where(valid, np.arctan2(dy, dx) - rth, a + (sth - rth))
    return new_r, (new_a + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True, slots=True)
class PoseResult:
    """One published pose: what it is, where it came from and what it cost."""

    stamp: float
    x: float
    y: float
    yaw: float
    covariance: tuple[float, ...]  # 36, ROS row-major
    source: str  # "mcl" (weighted by this scan or predicted through it) or "odometry"
    weighted: bool  # the scan was used to weight the particles
    compute_ms: float
    n_particles: int
    ess: float
    particles: np.ndarray | None = None  # (M, 3) copy, when asked for
    weights: np.ndarray | None = None


def cov3_from_ros(covariance: Sequence[float]) -> np.ndarray:
    """The (x, y, yaw) block of a ROS 6×6 covariance."""
    c = np.asarray(covariance, dtype=np.float64).reshape(6, 6)
    idx = [0, 1, 5]
    return c[np.ix_(idx, idx)]


class Localizer:
    """MCL on one map for one lidar mounting; call every method from the same thread."""

    def __init__(
        self,
        grid: OccupancyGrid,
        *,
        laser_pose: tuple[float, float, float],
        range_min: float,
        range_max: float,
        config: MCLConfig | None = None,
        beam_params: dict[str, Any] | None = None,
        max_beams: int = DEFAULT_MAX_BEAMS,
        sensor_model: BeamModel | None = None,
        caster: RayCaster | None = None,
    ) -> None:
        """``sensor_model``: a ready beam model (replay builds one for building-sized maps and
        long-range lidars); without it, the service's: a lookup-table ray caster on ``grid``
        (``caster``, when the service built it beforehand)."""
        self.grid = grid
        if sensor_model is None:
            params = BeamModelParams(**{"max_range": range_max, **(beam_params or {})})
            if caster is None:
                caster = make_ray_caster(grid, params.max_range, "lut")
            sensor_model = BeamModel(
                grid, params, caster, laser_pose, max_beams=max_beams, range_min=range_min
            )
        self.sensor_model = sensor_model
        # OccupancyGrid is frozen: its fields are read-only, which the FreeSpaceMap protocol's
        # plain attributes do not admit for mypy (estimator/mcl/filter.py)
        self.mcl = MonteCarloLocalization(grid, self.sensor_model, config or MCLConfig())  # type: ignore[arg-type]
        self._odom: np.ndarray | None = None  # odometry pose the particles correspond to
        self._weigh_next = True
        self.scans = 0
        self.weighted_scans = 0
        self.searching_scans = 0  # weighted while standing still, unconverged (roughened)
        self.odometry_only = 0
        self.initializations = 0
        self.last_compute_ms = 0.0

    @property
    def initialized(self) -> bool:
        return self.mcl.initialized

    def initialize(self, command: InitialPoseCommand) -> None:
        """A Gaussian around a pose (AMCL's default spread unless a covariance is given), or global."""
        if command.global_localization:
            self.mcl.initialize_global()
        else:
            cov = (
                INITIAL_POSE_COVARIANCE
                if command.covariance is None
                else cov3_from_ros(command.covariance)
            )
            self.mcl.initialize_gaussian((command.x, command.y, command.yaw), cov)
        self._weigh_next = True  # the first scan after an (re)initialisation is always weighted
        self.initializations += 1

    def _predict_to(self, odom: tuple[float, float, float]) -> float:
        """Move the particles by the odometry step since the last call; the distance moved."""
        now = np.asarray(odom, dtype=np.float64)
        moved = 0.0
        if self._odom is not None:
            moved = math.hypot(now[0] - self._odom[0], now[1] - self._odom[1]) + abs(
                _wrap(now[2] - self._odom[2])
            )
            if moved > 0:
                self.mcl.predict(self._odom, now)
        self._odom = now
        return moved

    def _converged(self) -> bool:
        """Whether the whole set is tight (CONVERGED_STD): weighted position spread and the
        circular spread of yaw, std = sqrt(-2 ln R) with R the mean resultant length."""
        p, w = self.mcl.particles, self.mcl.weights
        mx, my = float(w @ p[:, 0]), float(w @ p[:, 1])
        var_xy = float(w @ ((p[:, 0] - mx) ** 2 + (p[:, 1] - my) ** 2))
        r = math.hypot(float(w @ np.cos(p[:, 2])), float(w @ np.sin(p[:, 2])))
        pos_std, yaw_std = CONVERGED_STD
        return var_xy < pos_std**2 and r > math.exp(-(yaw_std**2) / 2)

    def scan_update(
        self,
        stamp: float,
        odom: tuple[float, float, float],
        ranges: np.ndarray,
        angles: np.ndarray,
        *,
        beam_odom: np.ndarray | None = None,
        with_particles: bool = False,
    ) -> PoseResult:
        """One MCL cycle for a revolution whose odometry pose at ``stamp`` is ``odom``;
        ``beam_odom`` (B, 3): the odometry pose at each beam's time, to :func:`deskew` it."""
        started = time.perf_counter()
        if beam_odom is not None:
            ranges, angles = deskew(ranges, angles, beam_odom, odom, self.sensor_model.laser_pose)
        moved = self._predict_to(odom)
        # A converged filter on a robot standing still is not re-weighted: the same scan again
        # and again would collapse the set while no motion noise spreads it. An unconverged one
        # (after a global start or a rough initial pose) keeps localizing while it stands:
        # each scan is weighted after roughening the set, so it searches instead of collapsing.
        searching = moved == 0 and not self._weigh_next and not self._converged()
        weighted = moved > 0 or self._weigh_next or searching
        if searching:
            self.mcl.roughen(ROUGHENING_STD)
            self.searching_scans += 1
        if weighted:
            self.mcl.update(ranges, angles)
            self._weigh_next = False
            self.weighted_scans += 1
            if self.mcl.needs_resampling():
                self.mcl.resample()
        self.scans += 1
        return self._result(stamp, "mcl", weighted, started, with_particles)

    def odometry_update(self, stamp: float, odom: tuple[float, float, float]) -> PoseResult:
        """The lidar is down: follow odometry alone; the spread grows with the motion noise."""
        started = time.perf_counter()
        self._predict_to(odom)
        self.odometry_only += 1
        return self._result(stamp, "odometry", False, started, False)

    def _result(
        self, stamp: float, source: str, weighted: bool, started: float, with_particles: bool
    ) -> PoseResult:
        est = self.mcl.estimate()
        self.last_compute_ms = (time.perf_counter() - started) * 1000.0
        return PoseResult(
            stamp=stamp,
            x=est.x,
            y=est.y,
            yaw=est.yaw,
            covariance=tuple(est.covariance_6x6()),
            source=source,
            weighted=weighted,
            compute_ms=self.last_compute_ms,
            n_particles=est.n_particles,
            ess=est.ess,
            particles=self.mcl.particles.copy() if with_particles else None,
            weights=self.mcl.weights.copy() if with_particles else None,
        )

    def status(self) -> dict[str, Any]:
        return {
            "initialized": self.initialized,
            "scans": self.scans,
            "weighted_scans": self.weighted_scans,
            "searching_scans": self.searching_scans,
            "odometry_only_updates": self.odometry_only,
            "initializations": self.initializations,
            "last_update_ms": round(self.last_compute_ms, 2),
            "max_range_m": self.sensor_model.params.max_range,
            "laser_pose": self.sensor_model.laser_pose,
            **(self.mcl.status() if self.initialized else {}),
        }
