"""The flags of the offline commands (``replay``'s own group, ``map-from-log``, ``eval``,
``calibrate``), for bridge/cli.py's command table.

This module imports nothing but argparse and bridge.config: the command line builds every
command's parser before it knows which one runs, and ``tb3-bridge --help`` must start without
numpy, rosbags or the estimator. ``replay``'s flags land in the typed configuration
(``replay.*``, also settable in a ``--config`` TOML file's ``[replay]`` section); the other
tools' flags stay in the parsed namespace their ``main`` reads.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bridge.config import RAY_CASTERS, BridgeConfig, parse_pose

__all__ = [
    "DEFAULT_USABLE_RANGE_M",
    "calibrate_arguments",
    "eval_arguments",
    "log_options",
    "map_from_log_arguments",
    "replay_options",
]

D = BridgeConfig().replay  # replay's defaults, written once in bridge/config.py
DEFAULT_USABLE_RANGE_M = (
    15.0  # map-from-log trusts returns up to here (ACES: walls stay one cell thin)
)


def _pose_arg(text: str) -> tuple[float, float, float]:
    try:
        return parse_pose(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def log_options(p: argparse.ArgumentParser, *, dest_prefix: str = "") -> None:
    """Which topics of the log to read and where the laser sits (``dest_prefix`` "replay."
    puts them into the configuration)."""
    g = p.add_argument_group("log")
    g.add_argument(
        "--scan-topic",
        metavar="TOPIC",
        dest=f"{dest_prefix}scan_topic",
        help="LaserScan topic (default: found by type)",
    )
    g.add_argument(
        "--odom-topic",
        metavar="TOPIC",
        dest=f"{dest_prefix}odom_topic",
        help="Odometry topic (default: found by type)",
    )
    g.add_argument(
        "--laser-pose",
        metavar="X,Y,YAW",
        # the config converts (and checks) the text itself; the other tools take a pose here
        type=str if dest_prefix else _pose_arg,
        dest=f"{dest_prefix}laser_pose",
        help="laser mounting pose in the robot frame (default: the log's /tf_static, else 0,0,0)",
    )


def replay_options(p: argparse.ArgumentParser) -> None:
    """``replay``'s own flags (LOG, --out, --map, --initial-pose, --particles are the CLI's)."""
    log_options(p, dest_prefix="replay.")
    o = p.add_argument_group("replay")
    o.add_argument(
        "--out-bag",
        metavar="PATH",
        type=Path,
        dest="replay.out_bag",
        help="also write the poses as geometry_msgs/PoseWithCovarianceStamped (/amcl_pose) "
        "into a new rosbag2 directory with one MCAP file (Foxglove, ros2 bag play)",
    )
    o.add_argument(
        "--beams",
        metavar="N",
        type=int,
        dest="replay.beams",
        help=f"beams per scan for the beam model (default: {D.beams})",
    )
    o.add_argument(
        "--seed", metavar="N", type=int, dest="replay.seed", help=f"random seed (default: {D.seed})"
    )
    o.add_argument(
        "--initial-std",
        metavar="SX,SY,SYAW",
        dest="replay.initial_std",
        help="spread of the initial particles around --initial-pose, m, m, rad "
        "(default: nav2_amcl's 0.5, 0.5, 0.262)",
    )
    o.add_argument(
        "--max-range",
        metavar="M",
        type=float,
        dest="replay.max_range",
        help="z_max of the beam model (default: the scan's range_max)",
    )
    o.add_argument(
        "--ray-caster",
        choices=RAY_CASTERS,
        dest="replay.ray_caster",
        help="auto: lookup table on TurtleBot3-sized maps, distance-transform marching on big "
        f"ones (default: {D.ray_caster})",
    )
    o.add_argument(
        "--start",
        metavar="S",
        type=float,
        dest="replay.start",
        help=f"skip the first S s of the log (default: {D.start:g})",
    )
    o.add_argument(
        "--duration",
        metavar="S",
        type=float,
        dest="replay.duration",
        help="replay only S s of the log (default: to its end)",
    )
    o.add_argument(
        "--no-map-check",
        action="store_const",
        const=False,
        dest="replay.map_check",
        help="start even when the first scan does not fit the map at --initial-pose",
    )
    o.add_argument(
        "--quiet", action="store_const", const=True, dest="replay.quiet", help="no progress bar"
    )


def map_from_log_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", type=Path, help="bag or CARMEN log with laser scans")
    p.add_argument(
        "--poses",
        metavar="POSES.csv",
        type=Path,
        help="robot poses (stamp,x,y,yaw) interpolated to each scan (default: a CARMEN log's own)",
    )
    p.add_argument("--out", metavar="MAP.yaml", type=Path, required=True, help="map to write")
    p.add_argument(
        "--resolution", metavar="M", type=float, default=0.05, help="cell size (default 0.05)"
    )
    p.add_argument(
        "--usable-range",
        metavar="M",
        type=float,
        help="trust returns up to this range "
        f"(default: range_max, at most {DEFAULT_USABLE_RANGE_M:g} m)",
    )
    p.add_argument(
        "--max-gap",
        metavar="S",
        type=float,
        default=0.5,
        help="longest pose gap to interpolate over",
    )
    log_options(p)


def eval_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("poses", metavar="POSES.csv", type=Path, help="the estimate (stamp,x,y,yaw)")
    ref = p.add_mutually_exclusive_group(required=True)
    ref.add_argument(
        "--relations", metavar="FILE", type=Path, help="Kümmerle et al. 2009 relations file"
    )
    ref.add_argument(
        "--ground-truth", metavar="FILE", type=Path, help="ground-truth poses (stamp,x,y,yaw CSV)"
    )
    p.add_argument(
        "--time-offset",
        metavar="S",
        type=float,
        default=0.0,
        help="add S seconds to the estimate's stamps first",
    )
    p.add_argument(
        "--max-gap",
        metavar="S",
        type=float,
        default=0.5,
        help="longest gap between poses to interpolate over (default 0.5 s)",
    )
    p.add_argument(
        "--plot", metavar="OUT.png", type=Path, help="draw the trajectories (matplotlib)"
    )
    p.add_argument(
        "--map", metavar="MAP.yaml", type=Path, dest="plot_map", help="map under the plot"
    )
    p.add_argument(
        "--reference",
        metavar="FILE",
        type=Path,
        help="reference path to draw (pose CSV or CARMEN log; default: the ground truth)",
    )
    p.add_argument("--json", action="store_true", dest="as_json", help="print the errors as JSON")


def calibrate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", type=Path, help="bag or CARMEN log with laser scans")
    p.add_argument(
        "--map",
        metavar="MAP.yaml",
        type=Path,
        dest="calib_map",
        required=True,
        help="the map the poses are in",
    )
    p.add_argument(
        "--poses",
        metavar="POSES.csv",
        type=Path,
        help="robot poses at the scans (e.g. replay --out; default: a CARMEN log's own)",
    )
    p.add_argument("--out", metavar="FILE.toml", type=Path, help="write the TOML snippet here")
    p.add_argument(
        "--scans",
        metavar="N",
        type=int,
        default=400,
        help="scans used, evenly spread (default 400)",
    )
    p.add_argument(
        "--beams",
        metavar="N",
        type=int,
        default=D.beams,
        help=f"beams per scan (default: replay's, {D.beams})",
    )
    p.add_argument(
        "--max-range", metavar="M", type=float, help="z_max (default: the scan's range_max)"
    )
    p.add_argument("--iterations", metavar="N", type=int, default=200, help="EM iterations at most")
    p.add_argument(
        "--max-gap",
        metavar="S",
        type=float,
        default=0.5,
        help="longest pose gap to interpolate over",
    )
    log_options(p)
