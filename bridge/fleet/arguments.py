"""The flags of ``tb3-bridge router``, ``tb3-bridge fleet`` and ``sim --robots`` (bridge/cli.py's
command table names these functions), as tables of rows (bridge/flags.py). Like
bridge/cli_options.py, this module imports nothing but argparse, bridge.config and
tb3_common.arguments: ``tb3-bridge --help`` builds every parser.

``--robots``, ``--namespace-pattern``, ``--listen``, ``--echo`` and ``--period`` are the
commands' own flags (they stay in the parsed namespace); the Zenoh flags are the shared group.
"""

from __future__ import annotations

import argparse

from bridge.cli_options import config_options, sim_arguments, zenoh_options
from bridge.flags import ENDPOINTS, ON_OFF, SECONDS, Flag, add_flags, path, value
from tb3_common.arguments import robot_count

__all__ = [
    "DEFAULT_ROUTER_LISTEN",
    "fleet_arguments",
    "fleet_sim_arguments",
    "namespaces",
    "router_arguments",
]

DEFAULT_ROUTER_LISTEN = "tcp/0.0.0.0:7447"  # Zenoh's registered port
DEFAULT_PATTERN = "tb3_{i}"
MAX_SIM_ROBOTS = 64


def namespaces(pattern: str, count: int) -> list[str]:
    """``pattern`` with ``{i}`` = 1 … count: the robots' namespaces. ValueError when the
    pattern has no ``{i}``, other fields, or gives a namespace Zenoh keys cannot start with."""
    from bridge.config import ConfigError, validate_namespace

    if "{i}" not in pattern:
        raise ValueError(f"--namespace-pattern {pattern!r} must contain {{i}} (the robot's number)")
    try:
        names = [pattern.format(i=i) for i in range(1, count + 1)]
    except (KeyError, IndexError, ValueError) as exc:
        raise ValueError(
            f"--namespace-pattern {pattern!r}: only {{i}} may be a field ({exc})"
        ) from None
    for ns in names:
        try:
            validate_namespace(ns)
        except ConfigError as exc:
            raise ValueError(f"--namespace-pattern {pattern!r}: {exc}") from None
    return names


def fleet_sim_arguments(p: argparse.ArgumentParser) -> None:
    """``sim``'s flags and the fleet's: N robots in one world, one bridge stack each."""
    add_flags(p, "fleet (docs/fleet.md)", [
        Flag("--robots", value("N", robot_count(MAX_SIM_ROBOTS)), None,
             "emulate N robots in one world, each with its own bridge stack under its own "
             "namespace (default: one robot under --namespace)"),
        Flag("--namespace-pattern", value("PATTERN"), None,
             f"the robots' namespaces with --robots, {{i}} = 1..N (default: {DEFAULT_PATTERN})"),
    ])  # fmt: skip
    sim_arguments(p)


def router_arguments(p: argparse.ArgumentParser) -> None:
    add_flags(p, None, [
        Flag("--listen", ENDPOINTS, None,
             f"listen on ENDPOINT (repeatable; default: {DEFAULT_ROUTER_LISTEN}, or the "
             "--zenoh-config file's listen endpoints)"),
        Flag("--duration", SECONDS, None, "stop after S seconds (default: until Ctrl-C)"),
    ])  # fmt: skip
    config_options(p, namespace=False)
    add_flags(p, "Zenoh", [
        Flag("--zenoh-config", path("FILE.json5"), "zenoh.config_file",
             "a Zenoh config file (zenohd's format); the router mode and --listen go on top"),
        Flag("--zenoh-connect", ENDPOINTS, "zenoh.connect",
             "another router to mesh with, e.g. tcp/10.0.0.2:7447 (repeatable)"),
        Flag("--zenoh-multicast", ON_OFF, "zenoh.multicast_scouting",
             "answer multicast scouting on the LAN (default: the config file's, else Zenoh's: on)"),
    ])  # fmt: skip


def fleet_arguments(p: argparse.ArgumentParser) -> None:
    add_flags(p, None, [
        Flag("--echo", value("KEY"), None,
             "print every robot's NS/KEY as it arrives (e.g. pose, status, sim/ground_truth) "
             "instead of the table"),
        Flag("--period", SECONDS, None,
             "redraw the table (or print a --json line) every S seconds (default: 1)",
             {"default": 1.0}),
        Flag("--duration", SECONDS, None, "stop after S seconds"),
    ])  # fmt: skip
    config_options(p, namespace=False)
    zenoh_options(p)
