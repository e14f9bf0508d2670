"""The offline commands ``replay``, ``map-from-log`` and ``eval`` (docs/offline.md); ``calibrate``
is in bridge/offline/calibrate.py and uses the helpers here.

Each command is ``run_*(args, config) -> exit status``, named in bridge/cli.py's command table;
their flags are declared in bridge/offline/arguments.py (``replay``'s land in
``config.replay``). Errors a user can fix (unreadable log, wrong map, bad pose file) print one
line on stderr and exit 1.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from bridge.config import BridgeConfig
from bridge.logs.poses import PoseTrack, read_poses_csv, write_poses_csv
from bridge.logs.readers import LogError, RobotLog, read_log
from bridge.offline.arguments import DEFAULT_USABLE_RANGE_M
from bridge.offline.replay import (
    FIT_RADIUS_M,
    Progress,
    ReplayError,
    ReplayOptions,
    ReplayResult,
    replay_log,
)
from bridge.offline.replay_jobs import StudyArgs, run_study
from bridge.view.replay_view import replay_views
from estimator.evaluation import (
    absolute_trajectory_error,
    interpolate_poses,
    read_relations,
    relation_errors,
)
from estimator.mapping import occupancy_grid_mapping, write_map_server_map
from estimator.maps import MapError, OccupancyGrid, builtin_map_path, load_map

__all__ = [
    "CommandError",
    "laser_poses_for_scans",
    "load_map_or_fail",
    "plot_trajectories",
    "read_log_or_fail",
    "report_error",
    "run_eval",
    "run_map_from_log",
    "run_replay",
]


class CommandError(Exception):
    """A problem the user can fix; printed as one line."""


def report_error(command: str, exc: BaseException) -> int:
    print(f"tb3-bridge {command}: error: {exc}", file=sys.stderr)
    return 1


def read_log_or_fail(
    path: Path, scan_topic: str | None = None, odom_topic: str | None = None
) -> RobotLog:
    try:
        return read_log(path, scan_topic, odom_topic)
    except LogError as exc:
        raise CommandError(str(exc)) from exc


def load_map_or_fail(path: Path | None) -> OccupancyGrid:
    try:
        return load_map(path if path is not None else builtin_map_path())
    except MapError as exc:
        raise CommandError(str(exc)) from exc


# -- replay ----------------------------------------------------------------------------------
def run_replay(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        return _replay(config, args)
    except (CommandError, ReplayError, OSError) as exc:
        return report_error("replay", exc)


def _replay(config: BridgeConfig, args: argparse.Namespace | None = None) -> int:
    r = config.replay
    study = StudyArgs.from_namespace(args, r.out)
    if r.log is None:
        raise CommandError("give the LOG to replay")
    if r.out_bag is not None and r.out_bag.exists():
        raise CommandError(f"--out-bag {r.out_bag} already exists")
    log = read_log_or_fail(r.log, r.scan_topic, r.odom_topic)
    grid = load_map_or_fail(config.estimator.map)
    initial = config.estimator.initial_pose or "global"
    opts = ReplayOptions(
        initial_pose=initial,
        particles=config.estimator.particles,
        beams=r.beams,
        seed=r.seed,
        laser_pose=r.laser_pose,
        max_range=r.max_range,
        mcl=config.mcl,
        beam_model=config.beam_model,
        quality=config.quality,
        recovery=config.recovery,
        ray_caster=r.ray_caster,
        deskew=config.estimator.deskew,
        start=r.start,
        duration=r.duration,
        map_check=r.map_check,
        **({"initial_std": r.initial_std} if r.initial_std else {}),
    )
    s = log.scans[0]
    source = "--laser-pose" if r.laser_pose else ("/tf_static" if log.laser_pose else "default")
    lp = opts.laser_pose or log.laser_pose or (0.0, 0.0, 0.0)
    print(
        f"log: {log.source}: {len(log.scans)} scans on {log.topics['scan']} ({len(s.ranges)} beams, "
        f"{math.degrees(s.angle_increment * (len(s.ranges) - 1)):.1f}° wide, range_max "
        f"{s.range_max:g} m), {len(log.odom_stamps)} odometry on {log.topics['odom']}, "
        f"{log.duration:.1f} s; laser pose {lp[0]:g},{lp[1]:g},{lp[2]:g} ({source})"
    )
    print(
        f"map: {grid.source or config.estimator.map} {grid.width}×{grid.height} @ {grid.resolution:g} m; "
        f"initial pose {'global' if initial == 'global' else ','.join(f'{v:g}' for v in initial)}"
    )
    if study.wanted:  # several replays: --seeds, --vary, --jobs (bridge/offline/replay_jobs.py)
        shown = (config.view.web, config.view.foxglove)
        if r.out_bag is not None or any(v not in (None, "off") for v in shown):
            raise CommandError("--out-bag and the live views are for one replay, not a study")
        return run_study(log, grid, opts, study, quiet=r.quiet)
    progress = None if r.quiet else Progress()
    # --view on a terminal: the page stays up after the last scan until Ctrl-C
    views = replay_views(
        config, grid, opts.laser_pose or log.laser_pose, print, linger=sys.stdin.isatty()
    )
    with views as on_scan:
        result = replay_log(log, grid, opts, progress, on_scan=on_scan)
    _report_replay(result)
    if r.out is not None:
        write_poses_csv(r.out, result.track)
        print(f"wrote {r.out} ({len(result.track)} poses)")
    if r.out_bag is not None:
        _write_pose_bag(r.out_bag, result.track)
        print(f"wrote {r.out_bag} (/amcl_pose, {len(result.track)} messages)")
    return 0


def _report_replay(r: ReplayResult) -> None:
    fit = f"{r.initial_fit:.0%} at the start, " if r.initial_fit is not None else ""
    x, y, yaw = r.track.poses[-1]
    near = f"within {FIT_RADIUS_M:g} m of a wall"
    print(
        f"done: {r.scans_used} scans ({r.scans_skipped} skipped) in {r.wall_time_s:.1f} s: "
        f"{r.scans_per_s:.1f} scans/s, {r.real_time_factor:.1f}x real time; "
        f"{r.particles} particles, z_max {r.max_range:g} m; ray caster {r.ray_caster}; "
        f"{r.deskewed_scans} scans deskewed"
    )
    print(
        f"final pose: x {x:.3f} m, y {y:.3f} m, yaw {math.degrees(yaw):.1f}°; scan returns "
        f"{near}: {fit}{r.final_fit:.0%} at the end"
    )


def _write_pose_bag(path: Path, track: PoseTrack) -> None:
    from bridge.logs.record import Recorder

    with Recorder(path) as rec:
        for k in range(len(track)):
            cov = None if track.covariances is None else track.covariances[k]
            rec.write_pose_values(float(track.stamps[k]), track.poses[k], cov)


# -- map-from-log ----------------------------------------------------------------------------
def run_map_from_log(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        return _map_from_log(args)
    except (CommandError, ValueError, OSError) as exc:
        return report_error("map-from-log", exc)


def laser_poses_for_scans(
    log: RobotLog,
    poses: PoseTrack | None,
    laser_pose: tuple[float, float, float] | None,
    max_gap: float = 0.5,
) -> tuple[np.ndarray, np.ndarray]:
    """(laser poses (K, 3), indices of the scans they belong to): the CARMEN log's own laser
    poses, or robot poses interpolated to the scan stamps ⊕ the laser mounting pose."""
    if poses is None:
        if log.scan_poses is None:
            raise CommandError(f"{log.source} carries no poses: give --poses POSES.csv")
        return log.scan_poses, np.arange(len(log.scans))
    stamps = np.array([s.stamp for s in log.scans])
    robot, ok = interpolate_poses(poses.stamps, poses.poses, stamps, max_gap)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        raise CommandError(
            f"no scan stamp of {log.source} ({stamps[0]:.2f}..{stamps[-1]:.2f} s) lies within "
            f"the poses' span ({poses.stamps[0]:.2f}..{poses.stamps[-1]:.2f} s)"
        )
    lx, ly, lth = laser_pose or log.laser_pose or (0.0, 0.0, 0.0)
    r = robot[idx]
    c, s = np.cos(r[:, 2]), np.sin(r[:, 2])
    out = np.column_stack([r[:, 0] + lx * c - ly * s, r[:, 1] + lx * s + ly * c, r[:, 2] + lth])
    return out, idx


def _map_from_log(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    log = read_log_or_fail(args.log, args.scan_topic, args.odom_topic)
    poses = read_poses_csv(args.poses) if args.poses is not None else None
    laser, idx = laser_poses_for_scans(log, poses, args.laser_pose, args.max_gap)
    scans = [log.scans[i] for i in idx]
    max_range = max(s.range_max for s in scans)
    usable = args.usable_range or min(max_range, DEFAULT_USABLE_RANGE_M)
    m = occupancy_grid_mapping(
        laser,
        [s.ranges for s in scans],
        [s.angles() for s in scans],
        max_range=max_range,
        usable_range=usable,
        min_range=max(s.range_min for s in scans),
        resolution=args.resolution,
    )
    cells = m.trinary()
    path = write_map_server_map(cells, m.resolution, m.origin, args.out)
    h, w = cells.shape
    print(
        f"map-from-log: {len(scans)} scans of {log.source} (usable range {usable:g} m) → "
        f"{path} + {path.with_suffix('.pgm').name}: {w}×{h} cells @ {m.resolution:g} m, "
        f"origin {m.origin[0]:.3f},{m.origin[1]:.3f}; {int((cells == 0).sum())} free, "
        f"{int((cells == 100).sum())} occupied; {time.perf_counter() - t0:.1f} s"
    )
    return 0


# -- eval ------------------------------------------------------------------------------------
def run_eval(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        return _eval(args)
    except (CommandError, ValueError, OSError) as exc:
        return report_error("eval", exc)


def _stats_line(name: str, s: Any, unit: str, scale: float = 1.0) -> str:
    return (
        f"{name}: mean {s.mean * scale:.4f} {unit}, std {s.std * scale:.4f}, "
        f"max {s.max * scale:.4f} (n = {s.count})"
    )


def _eval(args: argparse.Namespace) -> int:
    est = read_poses_csv(args.poses)
    stamps = est.stamps + args.time_offset
    report: dict[str, Any] = {"poses": len(est)}
    reference: PoseTrack | None = None
    if args.relations is not None:
        rel = read_relations(args.relations)
        errors = relation_errors(stamps, est.poses, rel, args.max_gap)
        report["relations"] = {"file": str(args.relations), "total": len(rel), **errors.as_dict()}
        lines = [
            f"relations: {len(rel)} in {args.relations}, {errors.translational.count} evaluated "
            f"({errors.skipped} outside the estimate)",
            _stats_line("translational error", errors.translational, "m"),
            _stats_line("rotational error   ", errors.rotational, "deg"),
        ]
    else:
        reference = read_poses_csv(args.ground_truth)
        ate = absolute_trajectory_error(
            stamps, est.poses, reference.stamps, reference.poses, args.max_gap
        )
        report["ate"] = {
            "position_rmse_m": ate.position_rmse_m,
            "yaw_rmse_deg": ate.yaw_rmse_deg,
            "position_m": {f.name: getattr(ate.position, f.name) for f in fields(ate.position)},
            "yaw_deg": {f.name: getattr(ate.yaw, f.name) for f in fields(ate.yaw)},
        }
        lines = [
            f"absolute trajectory error over {ate.position.count} of {len(est)} poses:",
            f"position: RMSE {ate.position_rmse_m:.4f} m, "
            + _stats_line("error", ate.position, "m"),
            f"yaw: RMSE {ate.yaw_rmse_deg:.3f} deg, " + _stats_line("error", ate.yaw, "deg"),
        ]
    print(json.dumps(report, indent=2) if args.as_json else "\n".join(lines))
    if args.plot is not None:
        if args.reference is not None:
            reference = _read_reference(args.reference)
        grid = load_map_or_fail(args.plot_map) if args.plot_map is not None else None
        plot_trajectories(args.plot, est, reference, grid)
        print(f"wrote {args.plot}", file=sys.stderr if args.as_json else sys.stdout)
    return 0


def _read_reference(path: Path) -> PoseTrack:
    if path.name.lower().endswith((".log", ".clf", ".log.gz", ".clf.gz")):
        log = read_log(path)
        if log.scan_poses is None:
            raise CommandError(f"{path} has no poses")
        return PoseTrack(np.array([s.stamp for s in log.scans]), log.scan_poses)
    return read_poses_csv(path)


def plot_trajectories(
    out: Path,
    estimate: PoseTrack,
    reference: PoseTrack | None,
    grid: OccupancyGrid | None,
    dpi: int = 120,
) -> Path:
    """Estimate (and reference) paths over the map, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 8), dpi=dpi)
    if grid is not None:
        shade = np.where(grid.data == 100, 0.0, np.where(grid.data == 0, 1.0, 0.8))
        x0, y0, _ = grid.origin
        extent = (x0, x0 + grid.width * grid.resolution, y0, y0 + grid.height * grid.resolution)
        ax.imshow(shade, origin="lower", cmap="gray", vmin=0, vmax=1, extent=extent)
    if reference is not None:
        ax.plot(
            reference.poses[:, 0],
            reference.poses[:, 1],
            "-",
            color="tab:green",
            lw=1.2,
            label="reference",
        )
    ax.plot(
        estimate.poses[:, 0], estimate.poses[:, 1], "-", color="tab:red", lw=0.8, label="estimate"
    )
    ax.plot(*estimate.poses[0, :2], "o", color="tab:red", ms=5)
    pts = (
        estimate.poses[:, :2]
        if reference is None
        else np.vstack([estimate.poses[:, :2], reference.poses[:, :2]])
    )
    lo, hi = pts.min(axis=0) - 2.0, pts.max(axis=0) + 2.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
