"""The fleet flags of ``python -m firmware_sim`` (--link-dir, --robots, ...) and their checks.

With ``--link-dir DIR`` the emulator runs a :class:`~firmware_sim.fleet.EmulatedFleet`
instead of one robot; the per-robot rules are in docs/firmware_sim.md.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from drivers.tb3_models import MODELS
from firmware_sim.emulator import EmulatorConfig
from firmware_sim.fleet import FleetConfig
from firmware_sim.robot import Pose2D
from tb3_common.arguments import robot_count

__all__ = ["add_arguments", "check_arguments", "fleet_config_from_args", "wanted"]

# single-robot flags that a fleet replaces by its own rules
_SINGLE_ONLY = {
    "opencr_link": "--opencr-link",
    "motors_link": "--motors-link",
    "lidar_link": "--lidar-link",
}


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",")]


def _models(text: str) -> list[str]:
    models = [part.strip() for part in text.split(",")]
    for m in models:
        if m not in MODELS:
            raise argparse.ArgumentTypeError(
                f"unknown model {m!r}; choose from {', '.join(sorted(MODELS))}"
            )
    return models


def _poses(text: str) -> list[Pose2D]:
    poses = []
    for part in text.split(";"):
        try:
            values = [float(v) for v in part.split(",")]
        except ValueError:
            values = []
        if len(values) != 3:
            raise argparse.ArgumentTypeError(
                f"start poses: expected X,Y,YAW;X,Y,YAW;..., got {part.strip()!r} in {text!r}"
            )
        poses.append((values[0], values[1], values[2]))
    return poses


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "fleet (many robots in one world; each robot's links under DIR/<name>/)"
    )
    g.add_argument(
        "--link-dir",
        type=Path,
        metavar="DIR",
        help="emulate a fleet: DIR/<name>/opencr and DIR/<name>/lidar per robot (+ motors with "
        "--motors; --can per robot); replaces --opencr-link/--motors-link/--lidar-link",
    )
    g.add_argument(
        "--robots", type=robot_count(), metavar="N", help="number of robots (default: 1)"
    )
    g.add_argument(
        "--robot-names",
        type=_names,
        metavar="A,B,...",
        help="the robots' names, also their Zenoh namespaces (default: tb3_1 ... tb3_N)",
    )
    g.add_argument(
        "--robot-models",
        type=_models,
        metavar="M1,M2,...",
        help="one model per robot (default: --model for every robot)",
    )
    g.add_argument(
        "--start-poses",
        type=_poses,
        metavar="X,Y,YAW;...",
        help="one true start pose per robot (default: spread over the free space from --seed)",
    )
    g.add_argument(
        "--motors", action="store_true", help="also DIR/<name>/motors, the wheel motors directly"
    )


def wanted(args: argparse.Namespace) -> bool:
    return args.link_dir is not None


def check_arguments(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Usage errors (exit 2) for flags that do not go together."""
    fleet_only = {
        "--robots": args.robots is not None,
        "--robot-names": args.robot_names is not None,
        "--robot-models": args.robot_models is not None,
        "--start-poses": args.start_poses is not None,
        "--motors": args.motors,
    }
    if not wanted(args):
        given = [flag for flag, on in fleet_only.items() if on]
        if given:
            verb = "needs" if len(given) == 1 else "need"
            parser.error(f"{', '.join(given)} {verb} --link-dir DIR (a fleet's links)")
        return
    for attr, flag in _SINGLE_ONLY.items():
        if getattr(args, attr) is not None:
            parser.error(f"{flag} is for one robot; with --link-dir the links are DIR/<name>/...")
    if args.start_pose != EmulatorConfig.start_pose:
        parser.error("--start-pose is for one robot; a fleet takes --start-poses X,Y,YAW;...")
    if args.namespace != "tb3":
        parser.error("--namespace is for one robot; a fleet's namespaces are its robot names")
    if args.robot_models is not None and args.model != EmulatorConfig.model:
        parser.error("give the models either as --model (all robots) or --robot-models")
    if args.replay_raw is not None:
        parser.error("--replay-raw replays one recorded robot, not a fleet")


def fleet_config_from_args(args: argparse.Namespace, template: EmulatorConfig) -> FleetConfig:
    """The fleet to emulate; ``template`` is the single-robot config the other flags made."""
    shared = _strip_links(template)
    return FleetConfig(
        link_dir=args.link_dir,
        robots=args.robots,
        names=args.robot_names,
        models=args.robot_models if args.robot_models is not None else args.model,
        start_poses=args.start_poses,
        seed=args.seed,
        motors=args.motors,
        can=args.can,
        template=shared,
    )


def _strip_links(config: EmulatorConfig) -> EmulatorConfig:
    return replace(config, opencr_link=None, motors_link=None, lidar_link=None, can=None)
