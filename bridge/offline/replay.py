"""Offline localization on a recorded log (``tb3-bridge replay``), as fast as the machine allows.

One pass over the log's scans in time order, through the service's own Localizer and so the
one MCL cycle (bridge/service/localizer.py, estimator/mcl ``MonteCarloLocalization.cycle``).
Each scan is timed, as in the service, at the middle of its revolution, and the odometry pose
there is interpolated between the two odometry messages around it — or, for a recording made
by the bridge, read from the per-scan poses the service itself used (``scan_odom``), so that
the same seed gives the same poses. Deskewing follows the same rule: a bridge recording says
how the service deskewed each scan (``scan_deskew``: the twist and the first beam); other
logs are deskewed with the odometry's twist over the revolution and the LaserScan's beam
timing (beam i at stamp + i · time_increment; none when time_increment is 0).
:func:`build_localizer` configures it as the service does ([mcl], [beam_model], the ray
caster of ``make_ray_caster(..., "auto")``), with z_max the scan's ``range_max``.

Before the first step the map is checked against the log (:func:`check_initial_pose`,
:func:`scan_fit`), so a wrong map or initial pose gives a clear error instead of a lost filter.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import IO, Any, Literal

import numpy as np

from bridge.logs.poses import PoseTrack
from bridge.logs.readers import LogScan, RobotLog
from bridge.service.localizer import (
    Localizer,
    RevolutionMotion,
    beam_time_offsets,
    cov3_from_ros,
    revolution_twist,
)
from estimator.evaluation import interpolate_poses
from estimator.maps import OccupancyGrid
from estimator.mcl import MCLConfig
from estimator.mcl.quality import QualityConfig
from estimator.mcl.recovery import RecoveryConfig
from estimator.raycast import make_ray_caster
from estimator.sensors import BeamModelParams

__all__ = [
    "DEFAULT_BEAMS",
    "DEFAULT_INITIAL_STD",
    "FIT_RADIUS_M",
    "Progress",
    "ReplayError",
    "ReplayOptions",
    "ReplayResult",
    "build_localizer",
    "check_initial_pose",
    "replay_log",
    "replay_max_range",
    "scan_fit",
]

DEFAULT_BEAMS = 60  # BeamModel's own default (beams per scan, spread over the valid returns)
# nav2_amcl's initial pose covariance: 0.25 m², 0.25 m², (π/12)² rad²
# (docs/protocols/zenoh-ros2.md §4)
DEFAULT_INITIAL_STD = (0.5, 0.5, math.pi / 12)
# A return "fits" the map when it ends this close to an occupied cell (scan_fit); the replay
# refuses to start when fewer than MIN_INITIAL_FIT of the first scan's returns fit
FIT_RADIUS_M = 0.5
MIN_INITIAL_FIT = 0.3


class ReplayError(Exception):
    """The log cannot be localized on this map (the message says why and what to change)."""


@dataclass(frozen=True, slots=True)
class ReplayOptions:
    """Settings of one replay; None means "the service's default" (see build_localizer)."""

    initial_pose: tuple[float, float, float] | Literal["global"] = "global"
    initial_std: tuple[float, float, float] = DEFAULT_INITIAL_STD  # m, m, rad
    particles: int | None = None
    beams: int = DEFAULT_BEAMS
    seed: int | None = 0  # the MCL's seed (None: [mcl] seed, else unseeded); sim's default is 0
    laser_pose: tuple[float, float, float] | None = None  # None: the log's /tf_static, else 0
    max_range: float | None = None  # None: the first scan's range_max
    mcl: Mapping[str, Any] = field(default_factory=dict)  # MCLConfig keywords ([mcl])
    beam_model: Mapping[str, Any] = field(default_factory=dict)  # BeamModelParams ([beam_model])
    quality: Mapping[str, Any] = field(default_factory=dict)  # QualityConfig ([quality])
    recovery: Mapping[str, Any] = field(default_factory=dict)  # RecoveryConfig ([recovery])
    ray_caster: str = "auto"  # auto | lut | march | exact (estimator.raycast.make_ray_caster)
    deskew: bool = True  # as the service: a bridge recording's scans as it deskewed them
    start: float = 0.0  # s after the log's first scan
    duration: float | None = None  # s of log to replay (None: to the end)
    map_check: bool = True  # refuse a first scan that does not fit the map at the initial pose


@dataclass(frozen=True, slots=True)
class ReplayResult:
    track: PoseTrack
    scans_used: int
    scans_skipped: int  # outside the odometry's time span or the --start/--duration window
    wall_time_s: float
    log_time_s: float  # span of log time replayed
    laser_pose: tuple[float, float, float]
    max_range: float
    particles: int
    initial_fit: float | None  # share of the first scan's returns near a wall (scan_fit)
    final_fit: float
    mcl_status: dict[str, object] = field(default_factory=dict)
    odometry: str = "interpolated"  # or "scan_odom": the bridge's own per-scan poses
    deskewed_scans: int = 0
    ray_caster: str = ""  # the caster's summary() (method, memory, accuracy)

    @property
    def scans_per_s(self) -> float:
        return self.scans_used / self.wall_time_s if self.wall_time_s > 0 else math.inf

    @property
    def real_time_factor(self) -> float:
        return self.log_time_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


# -- the filter ------------------------------------------------------------------------------
def build_localizer(
    grid: OccupancyGrid,
    *,
    max_range: float,
    laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
    range_min: float = 0.0,
    particles: int | None = None,
    beams: int = DEFAULT_BEAMS,
    seed: int | None = 0,
    mcl: Mapping[str, Any] | None = None,
    beam_model: Mapping[str, Any] | None = None,
    ray_caster: str = "auto",
    quality: Mapping[str, Any] | None = None,
    recovery: Mapping[str, Any] | None = None,
) -> Localizer:
    """The service's localizer (bridge/service/localizer.py), configured as the service does.

    mcl / beam_model / quality / recovery: the keywords of those TOML sections (MCLConfig,
    BeamModelParams, QualityConfig, RecoveryConfig);
    particles and seed override theirs (None: keep). z_max is ``max_range`` unless
    beam_model says otherwise, as in the service; the ray caster is the one
    ``make_ray_caster`` chooses for ``ray_caster`` ("auto": the service's choice).
    """
    mcl_kw = dict(mcl or {})
    if particles is not None:
        mcl_kw["particles"] = particles
    if seed is not None:
        mcl_kw["seed"] = seed
    try:
        config = MCLConfig(**mcl_kw)
        params = BeamModelParams(**{"max_range": float(max_range), **dict(beam_model or {})})
        caster = make_ray_caster(grid, params.max_range, ray_caster)
        quality_config = QualityConfig(**dict(quality or {}))
        recovery_config = RecoveryConfig(**dict(recovery or {}))
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"estimator settings: {exc}") from exc
    return Localizer(
        grid,
        laser_pose=laser_pose,
        range_min=range_min,
        range_max=float(max_range),
        config=config,
        beam_params=dict(beam_model or {}),
        max_beams=beams,
        caster=caster,
        quality=quality_config,
        recovery=recovery_config,
    )


# -- map checks ------------------------------------------------------------------------------
def check_initial_pose(grid: OccupancyGrid, pose: tuple[float, float, float]) -> None:
    """Raise ReplayError when the pose is off the map or not in a free cell."""
    x, y, _ = pose
    col, row = grid.world_to_cell(x, y)
    if not bool(grid.in_bounds(col, row)):
        (x0, y0), (x1, y1) = _extent(grid)
        raise ReplayError(
            f"initial pose ({x:.2f}, {y:.2f}) is off the map, which spans "
            f"x {x0:.2f}..{x1:.2f}, y {y0:.2f}..{y1:.2f} m: wrong map, or a pose in another frame?"
        )
    value = int(grid.value_at(x, y))
    if value != 0:
        what = "an occupied" if value == 100 else "an unknown"
        raise ReplayError(
            f"initial pose ({x:.2f}, {y:.2f}) is in {what} cell of the map: wrong map or pose?"
        )


def _extent(grid: OccupancyGrid) -> tuple[tuple[float, float], tuple[float, float]]:
    xs, ys = grid.cell_to_world(np.array([0, grid.width - 1]), np.array([0, grid.height - 1]))
    return (float(xs.min()), float(ys.min())), (float(xs.max()), float(ys.max()))


def scan_fit(
    grid: OccupancyGrid,
    pose: tuple[float, float, float] | np.ndarray,
    laser_pose: tuple[float, float, float],
    ranges: np.ndarray,
    angles: np.ndarray,
    max_range: float,
    range_min: float = 0.0,
    radius: float = FIT_RADIUS_M,
) -> float:
    """Share of a scan's returns that end within ``radius`` of an occupied cell of the map.

    returns: range_min < r < max_range (NaN if the scan has none). With the right map and a
    pose within about ``radius``, most returns end on or near a mapped wall; returns that end
    in unknown space, off the map or in open free space are what a wrong map (or a wrong
    pose, or a wrong laser mounting) produces.
    """
    r = np.asarray(ranges, dtype=np.float64)
    ok = np.isfinite(r) & (r > range_min) & (r < max_range)
    if not ok.any():
        return math.nan
    x, y, th = (float(v) for v in pose)
    lx, ly, lth = laser_pose
    sx = x + lx * math.cos(th) - ly * math.sin(th)
    sy = y + lx * math.sin(th) + ly * math.cos(th)
    a = th + lth + np.asarray(angles, dtype=np.float64)[ok]
    col, row = grid.world_to_cell(sx + r[ok] * np.cos(a), sy + r[ok] * np.sin(a))
    k = max(1, int(math.ceil(radius / grid.resolution)))
    near = np.zeros(col.shape, dtype=bool)
    for dr in range(-k, k + 1):
        for dc in range(-k, k + 1):
            if dr * dr + dc * dc > k * k:
                continue
            c, rr = col + dc, row + dr
            on = grid.in_bounds(c, rr)
            near[on] |= grid.occupied_mask[rr[on], c[on]]
    return float(near.mean())


# -- the replay ------------------------------------------------------------------------------
ProgressFn = Callable[[int, int, float], None]  # (scans done, scans total, log seconds done)
# after each scan's cycle: (index, scans total, scan, odometry pose, PoseResult, Localizer); it may
# block, which paces the replay (replay --view, bridge/view/replay_view.py)
ScanHook = Callable[[int, int, LogScan, tuple[float, float, float], Any, Localizer], None]


_SAME_STAMP_S = 1e-6  # a scan and its scan_odom pose: the same time through a ROS Time (1 ns)


def _window(log: RobotLog, opts: ReplayOptions) -> list[int]:
    """Indices of the scans to replay: inside --start/--duration and the odometry's span;
    for a bridge recording, only the scans the service's estimator took (scan_odom), in the
    order it took them (a lidar whose bytes arrive in bursts on a loaded machine can give a
    revolution an earlier stamp than the one before it)."""
    t0 = log.scans[0].stamp + opts.start
    t1 = math.inf if opts.duration is None else t0 + opts.duration
    chosen = [i for i, s in enumerate(log.scans) if t0 <= s.stamp <= t1]
    if log.scan_odom_stamps is not None:  # the service's own pose for it, whatever /odom has
        taken = {i: _scan_odom_index(log, log.scans[i].mid_stamp) for i in chosen}
        order = log.scan_odom_order
        kept = [i for i in chosen if taken[i] is not None]
        return kept if order is None else sorted(kept, key=lambda i: order[taken[i]])  # type: ignore[index]
    lo, hi = log.odom_stamps[0], log.odom_stamps[-1]
    return [i for i in chosen if lo <= log.scans[i].stamp <= hi]


def replay_max_range(log: RobotLog, opts: ReplayOptions) -> float:
    """The range_max a replay gives the beam model: --max-range, else its first scan's."""
    chosen = _window(log, opts)
    first = log.scans[chosen[0]] if chosen else log.scans[0]
    max_range = float(opts.max_range or first.range_max)
    if not (math.isfinite(max_range) and max_range > 0):
        raise ReplayError(f"the scans' range_max is {max_range}: give --max-range")
    return max_range


def _scan_odom_index(log: RobotLog, t: float) -> int | None:
    stamps = log.scan_odom_stamps
    assert stamps is not None
    k = int(np.searchsorted(stamps, t))
    near = [j for j in (k - 1, k) if 0 <= j < len(stamps) and abs(stamps[j] - t) < _SAME_STAMP_S]
    return near[0] if near else None


def _odometry_at_scans(log: RobotLog, chosen: list[int], stamps: np.ndarray) -> np.ndarray:
    """(N, 3) odom poses at the scans' mid times: the service's own (scan_odom), else
    interpolated between the odometry messages around each time."""
    if log.scan_odom_poses is not None:
        idx = [_scan_odom_index(log, log.scans[i].mid_stamp) for i in chosen]
        return log.scan_odom_poses[np.asarray(idx, dtype=np.int64)]
    odom, _ = interpolate_poses(log.odom_stamps, log.odom_poses, stamps)
    return odom


def _ranges(scan: LogScan) -> np.ndarray:
    return np.asarray(scan.ranges, dtype=np.float64)


def replay_log(
    log: RobotLog,
    grid: OccupancyGrid,
    opts: ReplayOptions | None = None,
    progress: ProgressFn | None = None,
    on_scan: ScanHook | None = None,
) -> ReplayResult:
    """Localize every scan of ``log`` on ``grid``; see the module docstring."""
    opts = opts or ReplayOptions()
    if len(log.odom_stamps) < 2 and log.scan_odom_stamps is None:
        raise ReplayError(
            f"{log.source}: fewer than two odometry messages: nothing to predict from"
        )
    chosen = _window(log, opts)
    if not chosen:
        raise ReplayError(
            f"{log.source}: no scan inside the odometry's time span "
            f"({log.odom_stamps[0]:.3f}..{log.odom_stamps[-1]:.3f} s) and the chosen window"
        )
    first = log.scans[chosen[0]]
    laser_pose = opts.laser_pose or log.laser_pose or (0.0, 0.0, 0.0)
    max_range = replay_max_range(log, opts)
    loc = build_localizer(
        grid,
        max_range=max_range,
        laser_pose=laser_pose,
        range_min=first.range_min,
        particles=opts.particles,
        beams=opts.beams,
        seed=opts.seed,
        mcl=opts.mcl,
        beam_model=opts.beam_model,
        quality=opts.quality,
        recovery=opts.recovery,
        ray_caster=opts.ray_caster,
    )
    initial_fit = _initialize(loc, grid, opts, first, laser_pose, max_range)
    # the service times a scan at the middle of its revolution and takes the odometry there;
    # a recording made by the bridge has those very poses (scan_odom), other logs interpolate
    stamps = np.array([log.scans[i].mid_stamp for i in chosen])
    odom = _odometry_at_scans(log, chosen, stamps)
    t_start = time.perf_counter()
    updates, order = _service_updates(log, chosen, opts)
    scans = [log.scans[i] for i in chosen]
    motions = _motions(
        log,
        scans,
        odom_at=None
        if log.scan_odom_stamps is not None
        else (lambda t: interpolate_poses(log.odom_stamps, log.odom_poses, t)[0]),
    )
    if not opts.deskew:
        motions = [None] * len(scans)
    poses, covs = _track(
        loc, scans, stamps, odom, progress, updates, order, motions, on_scan=on_scan
    )
    wall = time.perf_counter() - t_start
    last = log.scans[chosen[-1]]
    final_fit = scan_fit(
        grid, poses[-1], laser_pose, _ranges(last), last.angles(), max_range, last.range_min
    )
    return ReplayResult(
        PoseTrack(stamps, poses, covs),
        scans_used=len(chosen),
        scans_skipped=len(log.scans) - len(chosen),
        wall_time_s=wall,
        log_time_s=float(stamps[-1] - stamps[0]),
        laser_pose=laser_pose,
        max_range=float(loc.sensor_model.params.max_range),
        particles=loc.mcl.config.particles,
        initial_fit=initial_fit,
        final_fit=final_fit,
        mcl_status=loc.status(),
        odometry="scan_odom" if log.scan_odom_stamps is not None else "interpolated",
        deskewed_scans=loc.deskewed_scans,
        ray_caster=loc.sensor_model.caster.summary(),
    )


def _track(
    loc: Localizer,
    scans: list[LogScan],
    stamps: np.ndarray,
    odom: np.ndarray,
    progress: ProgressFn | None,
    updates: list[tuple[float, float, np.ndarray]] | None = None,
    order: np.ndarray | None = None,
    motions: list[RevolutionMotion | None] | None = None,
    on_scan: ScanHook | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One Localizer cycle per scan: poses (N, 3) and covariances (N, 3, 3).

    updates: the service's odometry-only updates (order time, stamp, odom pose), applied in
    between the scans by their order times (``order``, (N,)), as the service applied them.
    """
    poses = np.empty((len(scans), 3))
    covs = np.empty((len(scans), 3, 3))
    pending = list(updates or [])
    for k, scan in enumerate(scans):
        while pending and order is not None and pending[0][0] < order[k]:
            _, t, pose = pending.pop(0)
            loc.odometry_update(t, (float(pose[0]), float(pose[1]), float(pose[2])))
        x, y, yaw = (float(v) for v in odom[k])
        motion = motions[k] if motions is not None else None
        result = loc.scan_update(
            float(stamps[k]), (x, y, yaw), scan.ranges, scan.angles(), motion=motion
        )
        poses[k] = (result.x, result.y, result.yaw)
        covs[k] = cov3_from_ros(result.covariance)
        if on_scan is not None:
            on_scan(k, len(scans), scan, (x, y, yaw), result, loc)
        if progress is not None:
            progress(k + 1, len(scans), stamps[k] - stamps[0])
    return poses, covs


def _motions(
    log: RobotLog,
    scans: list[LogScan],
    odom_at: Callable[[np.ndarray], np.ndarray] | None,
) -> list[RevolutionMotion | None]:
    """How to deskew each scan: a bridge recording's own record (scan_deskew, matched by the
    scan's mid time; None where the service did not deskew), else (``odom_at``: odometry
    poses (N, 3) at times (N,)) the odometry's twist over the revolution, LaserScan order."""
    if odom_at is None:
        rows = log.scan_deskew if log.scan_deskew is not None else np.zeros((0, 4))
        out: list[RevolutionMotion | None] = []
        for scan in scans:
            t = scan.mid_stamp
            k = int(np.searchsorted(rows[:, 0], t)) if len(rows) else 0
            hit = [
                j for j in (k - 1, k) if 0 <= j < len(rows) and abs(rows[j, 0] - t) < _SAME_STAMP_S
            ]
            if not hit:
                out.append(None)
                continue
            _, v, w, first = rows[hit[0]]
            first_beam = None if first < 0 else int(first)
            dt = beam_time_offsets(scan.stamp, scan.time_increment, len(scan.ranges), first_beam, t)
            out.append(RevolutionMotion(float(v), float(w), dt))
        return out
    motions: list[RevolutionMotion | None] = [None] * len(scans)
    timed = [k for k, s in enumerate(scans) if s.time_increment > 0 and len(s.ranges) > 1]
    if not timed:
        return motions
    ends = odom_at(np.array([[scans[k].stamp, scans[k].stamp_end] for k in timed]).ravel())
    for j, k in enumerate(timed):
        s = scans[k]
        v, w = revolution_twist(ends[2 * j], ends[2 * j + 1], s.stamp_end - s.stamp)
        dt = beam_time_offsets(s.stamp, s.time_increment, len(s.ranges), None, s.mid_stamp)
        motions[k] = RevolutionMotion(v, w, dt)
    return motions


def _service_updates(
    log: RobotLog, chosen: list[int], opts: ReplayOptions
) -> tuple[list[tuple[float, float, np.ndarray]], np.ndarray | None]:
    """A bridge recording's odometry-only updates inside the replayed window, and the order
    times of the chosen scans (both None/empty for other logs)."""
    if log.scan_odom_order is None:
        return [], None
    order = np.array(
        [log.scan_odom_order[_scan_odom_index(log, log.scans[i].mid_stamp)] for i in chosen]
    )  # type: ignore[index]
    if (
        log.odom_update_order is None
        or log.odom_update_stamps is None
        or log.odom_update_poses is None
    ):
        return [], order
    # from the log's start, the updates before the first scan count too (the service ran them
    # while the lidar spun up); a window starts with its first scan
    t0 = -math.inf if opts.start <= 0 else log.scans[0].stamp + opts.start
    t1 = math.inf if opts.duration is None else log.scans[0].stamp + opts.start + opts.duration
    updates = [
        (float(o), float(t), p)
        for o, t, p in zip(
            log.odom_update_order, log.odom_update_stamps, log.odom_update_poses, strict=True
        )
        if t0 <= t <= t1
    ]
    return sorted(updates, key=lambda u: u[0]), order


def _initialize(
    loc: Localizer,
    grid: OccupancyGrid,
    opts: ReplayOptions,
    first: LogScan,
    laser_pose: tuple[float, float, float],
    max_range: float,
) -> float | None:
    """Place the particles; with a pose, check it and the first scan against the map."""
    if opts.initial_pose == "global":
        loc.initialize_global()
        return None
    check_initial_pose(grid, opts.initial_pose)
    fit = scan_fit(
        grid,
        opts.initial_pose,
        laser_pose,
        _ranges(first),
        first.angles(),
        max_range,
        first.range_min,
    )
    if opts.map_check and not fit >= MIN_INITIAL_FIT:
        raise ReplayError(
            f"the map does not match the log: at the initial pose only {fit:.0%} of the first "
            f"scan's returns end within {FIT_RADIUS_M:g} m of a wall of the map (the rest end "
            "in unknown space, off the map or in open space). Wrong map, wrong initial pose, "
            "or a laser mounting pose to give with --laser-pose? (--no-map-check goes on anyway)"
        )
    loc.initialize_pose(opts.initial_pose, np.diag(np.square(opts.initial_std)))
    return fit


# -- progress --------------------------------------------------------------------------------
class Progress:
    """A one-line progress bar on stderr: scans done, scans/s, real-time factor, ETA.

    On a terminal the line is redrawn in place at most ``hz`` times a second; otherwise a
    plain line is printed every ``every_s`` seconds, so logs stay readable.
    """

    def __init__(
        self, stream: IO[str] | None = None, *, hz: float = 4.0, every_s: float = 10.0
    ) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = 1.0 / hz if self.tty else every_s
        self._t0: float | None = None  # set at the first scan: map and caster set-up excluded
        self._last = -math.inf

    def line(self, done: int, total: int, log_s: float) -> str:
        if self._t0 is None:
            self._t0 = time.perf_counter()
        wall = max(time.perf_counter() - self._t0, 1e-9)
        rate = done / wall
        eta = (total - done) / rate if rate > 0 else math.inf
        width = 24
        filled = int(width * done / total) if total else width
        return (
            f"replay [{'#' * filled}{'.' * (width - filled)}] {done}/{total} scans "
            f"{rate:6.1f} scans/s  {log_s / wall:5.1f}x real time  ETA {_clock(eta)}"
        )

    def __call__(self, done: int, total: int, log_s: float) -> None:
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = self._last = now  # the first line after one period, with a real rate
        if now - self._last < self.period and done < total:
            return
        self._last = now
        text = self.line(done, total, log_s)
        if self.tty:
            self.stream.write("\r" + text + ("\n" if done >= total else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()


def _clock(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    m, s = divmod(int(seconds + 0.5), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"
