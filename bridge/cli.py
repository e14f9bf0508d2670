"""``tb3-bridge``: the command line (documented in README and docs/bridge.md).

Every flag that configures the bridge maps to one field of :class:`~bridge.config.BridgeConfig`
(its ``dest`` is the dotted field name); flags not given leave the TOML file's value
(``--config``) or the default in place. A command's flags that are not configuration
(``record``'s OUT, ``eval``'s files) stay in the parsed namespace.

The commands are the table :data:`COMMANDS`: name → :class:`Command` (``"module:function"``, a
help line, and a function declaring the command's flags). The module is imported only when its
command runs, and the flag functions import nothing but argparse and bridge.config, so
``tb3-bridge --help`` starts without numpy, Zenoh, rosbags or the estimator
(tests/test_cli.py checks it; benchmarks/bench_cli_start.py times it).

Adding a command (``router``, ``fleet``, ...) is one entry in :data:`COMMANDS`::

    "router": Command(
        "bridge.net.router:main",  # main(args: argparse.Namespace, config: BridgeConfig) -> int
        "a Zenoh router for a fleet of bridges",
        router_arguments,  # declares its flags: p.add_argument(...), zenoh_options(p)
        description="...",  # optional: the paragraph under ``tb3-bridge router --help``
    ),

The function returns the exit status. The flag functions live in bridge/cli_options.py (sim,
run, replay, record, and the option groups to reuse: ``config_options`` for --config,
--namespace, --json, --log-level; ``zenoh_options``, ``ros2_options``, ``recording_options``,
``estimator_options``, ``view_options``) and bridge/offline/arguments.py (the offline tools);
a new flag that configures the bridge gets a field in bridge/config.py and that field's dotted
name as ``dest``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import textwrap
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from bridge.cli_options import (
    record_arguments,
    replay_arguments,
    run_arguments,
)
from bridge.config import BridgeConfig, ConfigError, load_config
from bridge.fleet.arguments import fleet_arguments, fleet_sim_arguments, router_arguments
from bridge.offline.arguments import calibrate_arguments, eval_arguments, map_from_log_arguments

__all__ = ["COMMANDS", "Command", "build_parser", "main", "parse_args"]

EPILOG = """\
examples:
  tb3-bridge sim                                  emulated TurtleBot3 World, patrol, live status
  tb3-bridge sim --duration 60 --json             one minute, JSON status lines, then a summary
  tb3-bridge run --opencr /dev/ttyACM0 --lidar /dev/ttyUSB0 --map my_map.yaml
  tb3-bridge replay run1.mcap --map map.yaml --out poses.csv

Zenoh keys (NS = --namespace): NS/pose NS/odom NS/scan NS/particles NS/status (published),
NS/cmd_vel NS/initialpose (subscribed), NS/sim/ground_truth (sim). Payloads: README.md, "Zenoh keys and payloads".
"""


class _Formatter(argparse.RawDescriptionHelpFormatter):
    def __init__(self, prog: str) -> None:
        super().__init__(prog, max_help_position=34, width=100)


def _desc(text: str) -> str:
    return textwrap.fill(text, width=100)


@dataclass(frozen=True, slots=True)
class Command:
    """One ``tb3-bridge`` command (see the module docstring)."""

    entry: str  # "module:function"; function(args, config) -> exit status, imported on use
    help: str  # the line in ``tb3-bridge --help``
    # declares the command's flags; imports nothing heavy (tb3-bridge --help builds them all)
    arguments: Callable[[argparse.ArgumentParser], None]
    description: str = ""  # the paragraph under ``tb3-bridge NAME --help`` (default: help)

    def load(self) -> Callable[[argparse.Namespace, BridgeConfig], int]:
        module, _, function = self.entry.partition(":")
        entry: Callable[[argparse.Namespace, BridgeConfig], int] = getattr(
            importlib.import_module(module), function
        )
        return entry


COMMANDS: dict[str, Command] = {
    "sim": Command(
        "bridge.fleet.sim:run_sim",
        "emulated TurtleBot3 + bridge in one process (--robots N: a fleet)",
        fleet_sim_arguments,
        description="The emulated OpenCR and lidar on PTYs, the bridge connected to them "
        "through the real serial drivers, MCL on the TurtleBot3 World map, Zenoh output "
        "and a live status line. Ctrl-C (or --duration) ends it with a summary. With "
        "--robots N: N robots in one world, each with its own bridge under its own namespace.",
    ),
    "run": Command(
        "bridge.service.app:run_bridge",
        "the bridge against a real (or separately emulated) robot",
        run_arguments,
        description="Connect to a TurtleBot3's OpenCR (or U2D2 motors) and lidar, localize "
        "on --map and publish over Zenoh.",
    ),
    "router": Command(
        "bridge.fleet.router:main",
        "a Zenoh router for a fleet of bridges",
        router_arguments,
        description="A Zenoh router (zenoh-python's router mode; the official zenohd serves "
        "equally, with the same --zenoh-config file). Robots and fleet tools connect to it "
        "with --zenoh-connect tcp/HOST:7447 (docs/fleet.md).",
    ),
    "fleet": Command(
        "bridge.fleet.view:main",
        "every robot on the Zenoh network: a live table, --json, or --echo KEY",
        fleet_arguments,
        description="Discover the bridges by their liveliness tokens (NS/alive/bridge) and show "
        "each one's pose, rate, latency, device health and last message; robots join and "
        "leave the table as their tokens come and go (docs/fleet.md).",
    ),
    "replay": Command(
        "bridge.offline.tools:run_replay",
        "offline localization on a recorded log",
        replay_arguments,
        description="Localize on a rosbag2 (sqlite3, MCAP), ROS 1 bag or CARMEN log as fast as "
        "the machine allows, and write the poses. Every flag is also a [replay] (or [estimator]) "
        "entry of a --config file.",
    ),
    "record": Command(
        "bridge.offline.record_cmd:main",
        "record a running bridge's scans, odometry and poses from Zenoh into MCAP",
        record_arguments,
    ),
    "map-from-log": Command(
        "bridge.offline.tools:run_map_from_log",
        "build a map_server map from a log's scans at known poses",
        map_from_log_arguments,
    ),
    "eval": Command(
        "bridge.offline.tools:run_eval",
        "accuracy of estimated poses: relation errors or absolute trajectory error",
        eval_arguments,
    ),
    "calibrate": Command(
        "bridge.offline.calibrate:main",
        "learn the beam model's parameters from a log, poses and a map",
        calibrate_arguments,
    ),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tb3-bridge",
        formatter_class=_Formatter,
        epilog=EPILOG,
        description=_desc(
            "TurtleBot3 hardware-in-the-loop bridge: OpenCR/LDS drivers (or byte-level "
            "emulators) → Monte Carlo Localization → poses over Zenoh (JSON, and ROS 2 CDR)."
        ),
    )
    parser.add_argument("--version", action=_Version, help="show the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, command in COMMANDS.items():
        p = sub.add_parser(
            name,
            formatter_class=_Formatter,
            help=command.help,
            description=_desc(command.description or command.help),
        )
        command.arguments(p)
    return parser


class _Version(argparse.Action):
    """--version, read from the installed package's metadata only when asked for (importing
    importlib.metadata costs more than the rest of ``--help``)."""

    def __init__(self, option_strings: Sequence[str], dest: str, **kwargs: object) -> None:
        super().__init__(option_strings, argparse.SUPPRESS, nargs=0, help=str(kwargs.get("help")))

    def __call__(self, parser: argparse.ArgumentParser, *_: object) -> None:
        print(f"{parser.prog} {_version()}")
        parser.exit()


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("tb3-bridge")
    except Exception:  # not installed (running from a checkout)
        return "unknown"


_TOP_LEVEL = ("namespace", "json", "log_level")


def parse_args(argv: Sequence[str] | None = None) -> tuple[argparse.Namespace, BridgeConfig]:
    """Parse the command line into the namespace and the configuration (exits 2 on bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # flags not given are None; only dotted config fields (and the top-level ones) go to the
    # config, a command's other flags stay in `args`
    given = {k: v for k, v in vars(args).items() if v is not None and ("." in k or k in _TOP_LEVEL)}
    try:
        config = load_config(args.command, given, getattr(args, "config_file", None))
    except ConfigError as exc:
        parser.exit(2, f"tb3-bridge: error: {exc}\n")
    return args, config


def main(argv: Sequence[str] | None = None) -> int:
    args, config = parse_args(argv)
    logging.basicConfig(
        level=config.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    return int(COMMANDS[args.command].load()(args, config))


if __name__ == "__main__":
    sys.exit(main())
