"""The flags of the offline commands (``replay``'s own group, ``map-from-log``, ``eval``,
``calibrate``), for bridge/cli.py's command table.

This module imports nothing but argparse and bridge.config: the command line builds every
command's parser before it knows which one runs, and ``tb3-bridge --help`` must start without
numpy, rosbags or the estimator. ``replay``'s flags land in the typed configuration
(``replay.*``, also settable in a ``--config`` TOML file's ``[replay]`` section); the other
tools' flags stay in the parsed namespace their ``main`` reads, as replay's parameter-study
flags (``--seeds``, ``--vary``, ``--jobs``, ``--relations``: bridge/offline/replay_jobs.py) do. Each group is a table of rows
(bridge/flags.py).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bridge.config import RAY_CASTERS, BridgeConfig, parse_pose
from bridge.flags import COUNT, SECONDS, SWITCH, Flag, add_flags, choice, path, value

__all__ = [
    "DEFAULT_USABLE_RANGE_M",
    "calibrate_arguments",
    "eval_arguments",
    "log_options",
    "map_from_log_arguments",
    "replay_options",
    "study_options",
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
    # the config converts (and checks) the pose's text itself; the other tools take a pose here
    pose = value("X,Y,YAW", str if dest_prefix else _pose_arg)
    add_flags(p, "log", [
        Flag("--scan-topic", value("TOPIC"), f"{dest_prefix}scan_topic",
             "LaserScan topic (default: found by type)"),
        Flag("--odom-topic", value("TOPIC"), f"{dest_prefix}odom_topic",
             "Odometry topic (default: found by type)"),
        Flag("--laser-pose", pose, f"{dest_prefix}laser_pose",
             "laser mounting pose in the robot frame (default: the log's /tf_static, else 0,0,0)"),
    ])  # fmt: skip


def replay_options(p: argparse.ArgumentParser) -> None:
    """``replay``'s own flags (LOG, --out, --map, --initial-pose, --particles are the CLI's)."""
    log_options(p, dest_prefix="replay.")
    add_flags(p, "replay", [
        Flag("--out-bag", path("PATH"), "replay.out_bag",
             "also write the poses as geometry_msgs/PoseWithCovarianceStamped (/amcl_pose) "
             "into a new rosbag2 directory with one MCAP file (Foxglove, ros2 bag play)"),
        Flag("--beams", COUNT, "replay.beams",
             f"beams per scan for the beam model (default: {D.beams})"),
        Flag("--seed", COUNT, "replay.seed", f"random seed (default: {D.seed})"),
        Flag("--initial-std", value("SX,SY,SYAW"), "replay.initial_std",
             "spread of the initial particles around --initial-pose, m, m, rad "
             "(default: nav2_amcl's 0.5, 0.5, 0.262)"),
        Flag("--max-range", value("M", float), "replay.max_range",
             "z_max of the beam model (default: the scan's range_max)"),
        Flag("--ray-caster", choice(RAY_CASTERS), "replay.ray_caster",
             "auto: the lookup table whose layout fits the map and 256 MiB (refined on long "
             f"ranges), marching when none does (default: {D.ray_caster})"),
        Flag("--start", SECONDS, "replay.start",
             f"skip the first S s of the log (default: {D.start:g})"),
        Flag("--duration", SECONDS, "replay.duration",
             "replay only S s of the log (default: to its end)"),
        Flag("--no-map-check", {"action": "store_const", "const": False}, "replay.map_check",
             "start even when the first scan does not fit the map at --initial-pose"),
        Flag("--quiet", SWITCH, "replay.quiet", "no progress bar"),
    ])  # fmt: skip
    study_options(p)


def study_options(p: argparse.ArgumentParser) -> None:
    """replay's parameter study (bridge/offline/replay_jobs.py): several replays in parallel;
    plain destinations (``study_*``), read from the namespace, not [replay] entries."""
    add_flags(p, "parameter study: a replay per seed and per --vary combination", [
        Flag("--seeds", value("LIST"), "study_seeds",
             "seeds to replay, e.g. 0-4 or 0,3,7-9 (default: --seed)"),
        Flag("--vary", value("KEY=V1,V2"), "study_vary",
             "replay with each value (repeatable: every combination); KEY: particles, beams, "
             "mcl.NAME or beam_model.NAME", {"action": "append"}),
        Flag("--jobs", COUNT, "study_jobs",
             "replays at a time, each in its own process; one table of all at the end "
             "(default 1)"),
        Flag("--relations", path("FILE"), "study_relations",
             "each job's relation errors in the table (as tb3-bridge eval --relations)"),
    ])  # fmt: skip


def _max_gap(help: str) -> Flag:
    """The longest time between two poses the tools interpolate across."""
    return Flag("--max-gap", SECONDS, None, help, {"default": 0.5})


def map_from_log_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", type=Path, help="bag or CARMEN log with laser scans")
    add_flags(p, None, [
        Flag("--poses", path("POSES.csv"), None,
             "robot poses (stamp,x,y,yaw) interpolated to each scan (default: a CARMEN log's own)"),
        Flag("--out", path("MAP.yaml"), None, "map to write", {"required": True}),
        Flag("--resolution", value("M", float), None, "cell size (default 0.05)",
             {"default": 0.05}),
        Flag("--usable-range", value("M", float), None,
             "trust returns up to this range "
             f"(default: range_max, at most {DEFAULT_USABLE_RANGE_M:g} m)"),
        _max_gap("longest pose gap to interpolate over"),
    ])  # fmt: skip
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
    add_flags(p, None, [
        Flag("--time-offset", SECONDS, None, "add S seconds to the estimate's stamps first",
             {"default": 0.0}),
        _max_gap("longest gap between poses to interpolate over (default 0.5 s)"),
        Flag("--plot", path("OUT.png"), None, "draw the trajectories (matplotlib)"),
        Flag("--map", path("MAP.yaml"), "plot_map", "map under the plot"),
        Flag("--reference", path("FILE"), None,
             "reference path to draw (pose CSV or CARMEN log; default: the ground truth)"),
        Flag("--json", {"action": "store_true"}, "as_json", "print the errors as JSON"),
    ])  # fmt: skip


def calibrate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", type=Path, help="bag or CARMEN log with laser scans")
    add_flags(p, None, [
        Flag("--map", path("MAP.yaml"), "calib_map", "the map the poses are in",
             {"required": True}),
        Flag("--poses", path("POSES.csv"), None,
             "robot poses at the scans (e.g. replay --out; default: a CARMEN log's own)"),
        Flag("--out", path("FILE.toml"), None, "write the TOML snippet here"),
        Flag("--scans", COUNT, None, "scans used, evenly spread (default 400)", {"default": 400}),
        Flag("--beams", COUNT, None, f"beams per scan (default: replay's, {D.beams})",
             {"default": D.beams}),
        Flag("--max-range", value("M", float), None, "z_max (default: the scan's range_max)"),
        Flag("--iterations", COUNT, None, "EM iterations at most", {"default": 200}),
        _max_gap("longest pose gap to interpolate over"),
    ])  # fmt: skip
    log_options(p)
