"""``tb3-bridge calibrate``: EM of the beam model's intrinsic parameters (docs/offline.md); its
flags are in bridge/offline/arguments.py.

Readings from scans spread over a log, the ranges the map predicts at the given poses, and
Probabilistic Robotics Table 6.2 (estimator.sensors.learn_intrinsic_parameters); the result is
printed and written as the ``[beam_model]`` section of a ``--config`` TOML file.
"""

from __future__ import annotations

import argparse

import numpy as np

from bridge.config import BridgeConfig
from bridge.logs.poses import read_poses_csv
from bridge.logs.readers import RobotLog
from bridge.offline.tools import (
    CommandError,
    laser_poses_for_scans,
    load_map_or_fail,
    read_log_or_fail,
    report_error,
)
from estimator.maps import OccupancyGrid
from estimator.raycast import make_ray_caster
from estimator.sensors import BeamModelParams, learn_intrinsic_parameters, preprocess_ranges

BEAM_KEYS = ("z_hit", "z_short", "z_max", "z_rand", "sigma_hit", "lambda_short")
__all__ = ["beam_params_toml", "calibration_pairs", "main"]


def main(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        return _calibrate(args)
    except (CommandError, ValueError, OSError) as exc:
        return report_error("calibrate", exc)


def calibration_pairs(
    log: RobotLog,
    grid: OccupancyGrid,
    laser: np.ndarray,
    idx: np.ndarray,
    *,
    max_range: float,
    scans: int,
    beams: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Readings z and the ranges z* the map predicts at the given laser poses, (K,) each."""
    pick = np.unique(np.linspace(0, len(idx) - 1, min(scans, len(idx))).round().astype(np.int64))
    caster = make_ray_caster(grid, max_range, "march")
    zs, zstars = [], []
    for k in pick:
        scan = log.scans[idx[k]]
        z = preprocess_ranges(scan.ranges, max_range, scan.range_min)
        a = scan.angles()
        use = np.flatnonzero(~np.isnan(z))
        use = use[
            np.unique(np.linspace(0, use.size - 1, min(beams, use.size)).round().astype(np.int64))
        ]
        zs.append(z[use])
        zstars.append(caster.cast_poses(laser[k : k + 1], a[use])[0])
    return np.concatenate(zs), np.concatenate(zstars)


def _calibrate(args: argparse.Namespace) -> int:
    log = read_log_or_fail(args.log, args.scan_topic, args.odom_topic)
    grid = load_map_or_fail(args.calib_map)
    poses = read_poses_csv(args.poses) if args.poses is not None else None
    laser, idx = laser_poses_for_scans(log, poses, args.laser_pose, args.max_gap)
    max_range = float(args.max_range or log.scans[0].range_max)
    z, z_star = calibration_pairs(
        log, grid, laser, idx, max_range=max_range, scans=args.scans, beams=args.beams
    )
    p0 = BeamModelParams(max_range=max_range)
    learned = learn_intrinsic_parameters(z, z_star, p0, args.iterations)
    print(f"calibrate: {z.size} readings from {min(args.scans, len(idx))} scans of {log.source}")
    for k in BEAM_KEYS:
        print(f"  {k:<12} {getattr(learned, k):.6g}   (start {getattr(p0, k):g})")
    snippet = beam_params_toml(learned, f"learned by tb3-bridge calibrate from {log.source}")
    if args.out is not None:
        args.out.write_text(snippet)
        print(f"wrote {args.out} (use it with --config {args.out})")
    else:
        print(snippet, end="")
    return 0


def beam_params_toml(params: BeamModelParams, comment: str) -> str:
    """The ``[beam_model]`` TOML section (bridge/config.py) with the intrinsic parameters;
    z_max is left out: the service takes it from the lidar model, replay from the scans."""
    lines = [f"# beam model intrinsic parameters, {comment}", "[beam_model]"]
    lines += [f"{k} = {getattr(params, k):.10g}" for k in BEAM_KEYS]
    return "\n".join(lines) + "\n"
