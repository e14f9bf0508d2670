"""The estimator side of the service: odometry history, deskewing, and feeding the MCL cycle.

No asyncio here. :class:`OdometryHistory` lives on the event loop (drivers feed it);
:class:`Localizer` lives on the one estimator thread (bridge/service/core.py hands it every job
through a single-worker executor, so scans and initial-pose requests are applied in order).

Per revolution: the odometry pose at the scan's time (interpolated), the scan deskewed with
the robot's motion during the revolution (:class:`RevolutionMotion`, :func:`deskew`), then
the one MCL cycle of estimator/mcl (``MonteCarloLocalization.cycle``: predict, gate, weight,
resample; its policy is ``[mcl]`` configuration) — and a pose for every scan. While the lidar
is down, :meth:`Localizer.odometry_update` moves the particles with odometry alone, so the
published covariance grows with the distance travelled (the motion model's noise). The
Localizer takes plain numbers and arrays; the service converts its Zenoh payloads.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers.samples import OdometrySample
from estimator.maps import OccupancyGrid
from estimator.mcl import CycleResult, MCLConfig, MonteCarloLocalization
from estimator.mcl.quality import LocalizationQuality, QualityConfig, QualityMonitor, beam_fit
from estimator.mcl.recovery import RecoveryConfig, ScanResetting
from estimator.raycast import RayCaster, make_ray_caster
from estimator.sensors import BeamModel, BeamModelParams
from tb3_common.angles import wrap_angle

__all__ = [
    "INITIAL_POSE_COVARIANCE",
    "Localizer",
    "OdometryHistory",
    "PoseResult",
    "RevolutionMotion",
    "beam_time_offsets",
    "build_beam_model",
    "cov3_from_ros",
    "deskew",
    "revolution_motion",
    "revolution_twist",
]

# nav2_amcl's initial pose covariance (0.5 m, 0.5 m, π/12 rad std; docs/protocols/zenoh-ros2.md §4)
INITIAL_POSE_COVARIANCE = np.diag([0.25, 0.25, (math.pi / 12) ** 2])
# how far past the newest odometry sample a pose may be extrapolated with its (v, w)
MAX_EXTRAPOLATION_S = 0.25
# beams per scan used by the beam model (BeamModel's own default, spread over the revolution)
DEFAULT_MAX_BEAMS = 60
_TABLE_STEP_M = 0.005  # BeamModel's default log-density table step
_TABLE_CELLS = 1000  # at most this many steps per axis of that table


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
                wrap_angle(newest.yaw + newest.w * dt),
            )
        after = newest
        for before in reversed(self._samples):
            if before.stamp <= t:
                f = (t - before.stamp) / (after.stamp - before.stamp)
                return (
                    before.x + f * (after.x - before.x),
                    before.y + f * (after.y - before.y),
                    wrap_angle(before.yaw + f * wrap_angle(after.yaw - before.yaw)),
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
        out[:, 2] = wrap_angle(out[:, 2])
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
    return new_r, wrap_angle(new_a)


def beam_time_offsets(
    stamp: float, time_increment: float, n: int, first_beam: int | None, t_ref: float
) -> np.ndarray:
    """(n,) s from ``t_ref`` to each beam's measurement: reading k is taken at ``stamp + k ·
    time_increment`` and lands in beam ``(first_beam - k) mod n`` for a sensor turning
    clockwise (drivers/scan.py), in beam k when ``first_beam`` is None (LaserScan order).
    Written once for the service and replay, so both get the very same floats."""
    k = np.arange(n, dtype=np.float64)
    if first_beam is not None:
        k = (first_beam - k) % n
    return (stamp + k * time_increment) - t_ref


def revolution_twist(
    start: Sequence[float], end: Sequence[float], duration: float
) -> tuple[float, float]:
    """(v m/s, w rad/s): the constant body twist that carries odometry pose ``start`` to
    ``end`` in ``duration`` s along a circular arc (0, 0 for a non-positive duration)."""
    if not duration > 0:
        return 0.0, 0.0
    dth = wrap_angle(float(end[2]) - float(start[2]))
    dx, dy = float(end[0]) - float(start[0]), float(end[1]) - float(start[1])
    heading = float(start[2]) + 0.5 * dth  # an arc's chord points along its mean heading
    forward = dx * math.cos(heading) + dy * math.sin(heading)
    arc = forward / float(np.sinc(0.5 * dth / math.pi))  # chord = arc · sin(dθ/2) / (dθ/2)
    return arc / duration, dth / duration


@dataclass(frozen=True, slots=True)
class RevolutionMotion:
    """The robot's motion during one revolution, to deskew it: a constant body twist (v m/s,
    w rad/s) and each beam's time from the scan's reference time (``beam_dt`` (B,) s)."""

    v: float
    w: float
    beam_dt: np.ndarray

    def beam_odom(self, ref: Sequence[float]) -> np.ndarray:
        """(B, 3) odometry pose at each beam's time: ``ref`` moved along the arc."""
        x, y, th = (float(c) for c in ref)
        dt = np.asarray(self.beam_dt, dtype=np.float64)
        dth = self.w * dt
        chord = self.v * dt * np.sinc(0.5 * dth / np.pi)
        heading = th + 0.5 * dth
        out = np.column_stack([x + chord * np.cos(heading), y + chord * np.sin(heading), th + dth])
        out[:, 2] = wrap_angle(out[:, 2])
        return out


def revolution_motion(
    history: OdometryHistory,
    stamp: float,
    stamp_end: float,
    time_increment: float,
    n: int,
    first_beam: int | None,
    t_ref: float,
) -> RevolutionMotion | None:
    """What the service deskews a revolution with (first reading at ``stamp``, last at
    ``stamp_end``; beams as :func:`beam_time_offsets`): the odometry's twist from the first
    reading to the last (past the newest sample, along its arc) and each beam's time from
    ``t_ref``; None without odometry."""
    start, end = history.at(stamp), history.at(stamp_end)
    if start is None or end is None:
        return None
    v, w = revolution_twist(start, end, stamp_end - stamp)
    return RevolutionMotion(v, w, beam_time_offsets(stamp, time_increment, n, first_beam, t_ref))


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
    deskewed: bool = False  # the scan was deskewed before weighting
    log_w_avg: float = math.nan  # the cycle's log average likelihood (NaN: not weighted)
    # localization quality (estimator/mcl/quality.py): share of beams the map explains at the
    # estimate, w_fast / w_slow, the lost state; injected: scan-consistent poses put in
    fit: float = math.nan
    w_ratio: float = math.nan
    lost: bool = False
    injected: int = 0


def cov3_from_ros(covariance: Sequence[float]) -> np.ndarray:
    """The (x, y, yaw) block of a ROS 6×6 covariance."""
    c = np.asarray(covariance, dtype=np.float64).reshape(6, 6)
    idx = [0, 1, 5]
    return c[np.ix_(idx, idx)]


def build_beam_model(
    grid: OccupancyGrid,
    caster: RayCaster,
    *,
    laser_pose: tuple[float, float, float],
    range_min: float,
    max_range: float,
    beam_params: dict[str, Any] | None = None,
    max_beams: int = DEFAULT_MAX_BEAMS,
) -> BeamModel:
    """The beam model every command uses: z_max = ``max_range`` unless ``beam_params`` say
    otherwise; its log-density table keeps the 5 mm step up to 5 m of range and is coarsened
    beyond (50 m: 5 cm, far below σ_hit), so it stays about 4 MB."""
    params = BeamModelParams(**{"max_range": float(max_range), **(beam_params or {})})
    table_step = max(_TABLE_STEP_M, params.max_range / _TABLE_CELLS)
    return BeamModel(
        grid,
        params,
        caster,
        laser_pose,
        max_beams=max_beams or None,
        range_min=range_min,
        table_step=table_step,
    )


class Localizer:
    """Feeds one MCL cycle (estimator/mcl) on one map for one lidar mounting; call every
    method from the same thread.

    ``sensor_model``: a ready model; without it, :func:`build_beam_model` on ``caster``
    (the service and replay build theirs with ``make_ray_caster(..., "auto")``)."""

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
        quality: QualityConfig | None = None,
        recovery: RecoveryConfig | None = None,
    ) -> None:
        self.grid = grid
        if sensor_model is None:
            if caster is None:
                caster = make_ray_caster(grid, float(range_max), "auto")
            sensor_model = build_beam_model(
                grid,
                caster,
                laser_pose=laser_pose,
                range_min=range_min,
                max_range=range_max,
                beam_params=beam_params,
                max_beams=max_beams,
            )
        self.sensor_model = sensor_model
        # OccupancyGrid is frozen: its fields are read-only, which the FreeSpaceMap protocol's
        # plain attributes do not admit for mypy (estimator/mcl/filter.py)
        self.mcl = MonteCarloLocalization(grid, self.sensor_model, config or MCLConfig())  # type: ignore[arg-type]
        self.monitor = QualityMonitor(quality)
        self.recovery = ScanResetting(self.mcl, recovery)
        self.scans = 0
        self.weighted_scans = 0
        self.searching_scans = 0  # weighted while standing still, unconverged (roughened)
        self.deskewed_scans = 0
        self.odometry_only = 0
        self.initializations = 0
        self.last_compute_ms = 0.0

    @property
    def initialized(self) -> bool:
        return self.mcl.initialized

    def initialize_pose(self, mean: Sequence[float], cov: np.ndarray | None = None) -> None:
        """A Gaussian around ``mean`` (x, y, yaw) with ``cov`` (3, 3) over (x, y, yaw),
        nav2_amcl's default spread when None; the next scan is weighted."""
        self.mcl.initialize_gaussian(mean, INITIAL_POSE_COVARIANCE if cov is None else cov)
        self.initializations += 1
        self.monitor.reset()
        self.recovery.trust(np.asarray(mean, dtype=np.float64))

    def initialize_global(self) -> None:
        """Particles uniform over the map's free space; the next scan is weighted."""
        self.mcl.initialize_global()
        self.initializations += 1
        self.monitor.reset()
        self.recovery.anchor = None

    def scan_update(
        self,
        stamp: float,
        odom: tuple[float, float, float],
        ranges: np.ndarray,
        angles: np.ndarray,
        *,
        motion: RevolutionMotion | None = None,
        with_particles: bool = False,
    ) -> PoseResult:
        """One MCL cycle for a revolution whose odometry pose at ``stamp`` is ``odom``;
        ``motion``: the robot's motion during the revolution, to :func:`deskew` the scan."""
        started = time.perf_counter()
        if motion is not None:
            beam_odom = motion.beam_odom(odom)
            ranges, angles = deskew(ranges, angles, beam_odom, odom, self.sensor_model.laser_pose)
            self.deskewed_scans += 1
        result = self.mcl.cycle(odom, ranges, angles)
        self.scans += 1
        self.weighted_scans += result.weighted
        self.searching_scans += result.searching
        injected = self._watch(result, ranges, angles)
        return self._result(
            stamp, "mcl", result, started, with_particles, deskewed=motion is not None,
            injected=injected,
        )  # fmt: skip

    def _watch(self, result: CycleResult, ranges: np.ndarray, angles: np.ndarray) -> int:
        """The quality of the estimate against this scan (weighted or not: a filter whose
        odometry stands still while the robot moves is not weighted, and its scans show it);
        while lost (and once tracked), inject scan-consistent poses (estimator/mcl/recovery.py)
        and weight the next scan whatever the motion; how many went in."""
        est = result.estimate
        pose = np.array([est.x, est.y, est.yaw])
        q = self.monitor.observe(
            beam_fit(self.sensor_model, pose, ranges, angles, self.monitor.config.k_sigma),
            result.log_w_avg,
        )
        if not q.lost:
            if q.fit >= self.monitor.config.found_fit:
                self.recovery.trust(pose)
            return 0
        if self.recovery.anchor is None:  # never tracked (a global start): the filter searches
            return 0
        self.mcl.force_update()
        return self.recovery.inject(ranges, angles, q.lost_scans)

    def odometry_update(self, stamp: float, odom: tuple[float, float, float]) -> PoseResult:
        """The lidar is down: follow odometry alone; the spread grows with the motion noise."""
        started = time.perf_counter()
        self.mcl.predict_to(odom)
        self.odometry_only += 1
        return self._result(stamp, "odometry", None, started, False)

    def _result(
        self,
        stamp: float,
        source: str,
        cycle: CycleResult | None,
        started: float,
        with_particles: bool,
        deskewed: bool = False,
        injected: int = 0,
    ) -> PoseResult:
        est = cycle.estimate if cycle is not None else self.mcl.estimate()
        q: LocalizationQuality = self.monitor.quality()
        self.last_compute_ms = (time.perf_counter() - started) * 1000.0
        return PoseResult(
            stamp=stamp,
            x=est.x,
            y=est.y,
            yaw=est.yaw,
            covariance=tuple(est.covariance_6x6()),
            source=source,
            weighted=cycle is not None and cycle.weighted,
            compute_ms=self.last_compute_ms,
            n_particles=est.n_particles,
            ess=est.ess,
            particles=self.mcl.particles.copy() if with_particles else None,
            weights=self.mcl.weights.copy() if with_particles else None,
            deskewed=deskewed,
            log_w_avg=cycle.log_w_avg if cycle is not None else math.nan,
            fit=q.fit,
            w_ratio=q.ratio,
            lost=q.lost,
            injected=injected,
        )

    def status(self) -> dict[str, Any]:
        return {
            "initialized": self.initialized,
            "scans": self.scans,
            "weighted_scans": self.weighted_scans,
            "searching_scans": self.searching_scans,
            "deskewed_scans": self.deskewed_scans,
            "odometry_only_updates": self.odometry_only,
            "initializations": self.initializations,
            "last_update_ms": round(self.last_compute_ms, 2),
            "max_range_m": self.sensor_model.params.max_range,
            "laser_pose": self.sensor_model.laser_pose,
            **(self.mcl.status() if self.initialized else {}),
            **self.quality_status(),
        }

    def quality_status(self) -> dict[str, Any]:
        """The quality figures for NS/status (NaN as None: JSON has no NaN)."""
        q = self.monitor.quality()
        return {
            "fit": None if math.isnan(q.fit) else round(q.fit, 3),
            "w_ratio": None if math.isnan(q.ratio) else round(q.ratio, 3),
            "lost": q.lost,
            "times_lost": self.monitor.times_lost,
            "recovery_injections": self.recovery.injections,
            "recovery_particles": self.recovery.injected_particles,
        }
