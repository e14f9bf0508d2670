"""The process shell of ``tb3-bridge run`` and ``tb3-bridge sim``, and ``run`` itself.

Both commands share one lifecycle (:func:`run_command`): signal handlers, the map, the one
Zenoh session, then the command's body, which builds a :class:`BridgeService` and hands it,
with its own tasks, to :meth:`Shell.serve`: devices, estimator and those tasks run in one group
(bridge/service/supervisor.py) until Ctrl-C, ``--duration`` or a failure, then shut down in
order (the command's tasks, motors to cmd_vel 0, lidar 'e', estimator, Zenoh). The exit status
says how it ended: 0 stopped, 1 a task failed, 2 usage (map, world, Zenoh set-up), 3 the wrong
device or firmware on a port, 130 a second Ctrl-C.

Signals only set the stop event; a second Ctrl-C forces the exit at once.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass
from typing import Any

import zenoh

from bridge.config import BridgeConfig, InitialPose
from bridge.net.payloads import InitialPoseCommand
from bridge.net.zenoh_io import ZenohSetupError, close_session, open_session
from bridge.service.console import (
    EXIT_DEVICE,
    EXIT_FAILURE,
    EXIT_USAGE,
    FORCED_EXIT,
    StatusPrinter,
    install_signal_handlers,
)
from bridge.service.core import FATAL_DEVICE_ERRORS, BridgeService
from bridge.service.supervisor import NamedTask
from bridge.view.hub import ViewError, ViewHub, start_views
from estimator.maps import MapError, OccupancyGrid, builtin_map_path, load_map

__all__ = [
    "EXIT_DEVICE",
    "EXIT_FAILURE",
    "EXIT_USAGE",
    "Shell",
    "StatusPrinter",
    "UsageError",
    "initial_pose_command",
    "install_signal_handlers",
    "load_grid",
    "run_bridge",
    "run_command",
]


def load_grid(config: BridgeConfig) -> OccupancyGrid:
    """The map to localize on: ``--map`` or the built-in TurtleBot3 World map."""
    path = (
        config.estimator.map
        if config.estimator.map is not None
        else builtin_map_path("turtlebot3_world")
    )
    return load_map(path)


def initial_pose_command(
    value: InitialPose | None, default: InitialPoseCommand
) -> InitialPoseCommand:
    if value is None:
        return default
    if value == "global":
        return InitialPoseCommand(global_localization=True)
    x, y, yaw = value
    return InitialPoseCommand(x, y, yaw)


def fmt_ms(value: float | None) -> str:
    return "  -" if value is None else f"{value:3.0f}"


def service_line(status: dict[str, Any]) -> str:
    """``wheels ok 20.0 Hz | lidar ok 5.0 Hz | pose (+0.51, -1.34, +90°) 5.0 Hz mcl | 9 ms``."""
    parts = []
    for name, st in status["devices"].items():
        state = ("STALLED" if st.get("stalled") else "ok") if st.get("connected") else "DOWN"
        parts.append(f"{name} {state} {st.get('rate_hz') or 0:4.1f} Hz")
    pose = status["pose"]
    last = pose["last"]
    where = (
        f"({last['x']:+.2f}, {last['y']:+.2f}, {math.degrees(last['yaw']):+4.0f}°)"
        if last
        else "(none yet)"
    )
    source = status["estimator"]["pose_source"] or "-"
    parts.append(f"pose {where} {pose['rate_hz']:3.1f} Hz {source}")
    parts.append(f"latency {fmt_ms(pose['latency_ms']['p50'])} ms")
    if (shown := overload_note(status)) is not None:
        parts.append(shown)
    return " | ".join(parts)


def overload_note(status: dict[str, Any]) -> str | None:
    """``OVERLOADED queue 2, 14 dropped, lag 180 ms`` while the bridge is behind (docs/overload.md)."""
    o = status.get("overload")
    if not o or not o.get("overloaded"):
        return None
    return (
        f"OVERLOADED queue {o['queue_depth']}, {o['dropped_revolutions']} dropped, "
        f"lag {o['loop_lag_max_recent_ms']:.0f} ms"
    )


async def _print_status(service: BridgeService, printer: StatusPrinter, period: float) -> None:
    while True:
        await asyncio.sleep(period)
        status = service.status()
        printer.show(f"{status['uptime_s']:7.1f} s  " + service_line(status), status)


class UsageError(Exception):
    """Something the user can change on the command line (a world without its map...): exit 2."""


@dataclass(frozen=True, slots=True)
class Shell:
    """What the shared lifecycle has set up for a command's body."""

    prog: str  # "tb3-bridge run", the first word of every message
    config: BridgeConfig
    printer: StatusPrinter
    stop: asyncio.Event  # set by Ctrl-C / SIGTERM (or the command, e.g. --duration)
    grid: OccupancyGrid
    session: zenoh.Session

    async def serve(self, service: BridgeService, tasks: Sequence[NamedTask] = ()) -> int | None:
        """Run ``service`` with the command's ``tasks`` in its group until stopped or a failure,
        ordered shutdown included; None when stopped on request, else the exit status."""
        fatal: list[BaseException] = []
        failed: list[BaseException] = []
        try:
            await service.run(self.stop, tasks)
        except* FATAL_DEVICE_ERRORS as group:
            fatal += group.exceptions
        except* Exception as group:
            failed += group.exceptions
        finally:
            self.printer.end_line()
        for exc in (*fatal, *failed):
            self.printer.message(f"{self.prog}: {exc}")
        if fatal:
            return EXIT_DEVICE
        return EXIT_FAILURE if failed else None


# The interpreter lets a thread that waits for the GIL take it after this long (CPython's default
# is 5 ms). The estimator thread holds the GIL between its numpy calls for milliseconds at a time;
# each time the event loop returns from a system call (a serial read or write, epoll) while the
# estimator runs, it waits up to one interval to go on, so a 5 ms interval puts several 5 ms
# waits into the path from a revolution's last byte to its pose (docs/overload.md, "The GIL").
GIL_SWITCH_INTERVAL_MS = 0.5
GIL_SWITCH_ENV = "TB3_GIL_SWITCH_INTERVAL_MS"  # an override, for measuring (benchmarks/bench_gil.py)


def set_gil_switch_interval() -> float:
    """Set the interpreter's switch interval (``GIL_SWITCH_INTERVAL_MS``, or the environment's
    ``TB3_GIL_SWITCH_INTERVAL_MS`` when it holds a positive number); return it in ms."""
    try:
        ms = float(os.environ.get(GIL_SWITCH_ENV, GIL_SWITCH_INTERVAL_MS))
    except ValueError:
        ms = GIL_SWITCH_INTERVAL_MS
    if not (math.isfinite(ms) and ms > 0):
        ms = GIL_SWITCH_INTERVAL_MS
    sys.setswitchinterval(ms / 1000.0)
    return ms


def run_command(prog: str, config: BridgeConfig, body: Callable[[Shell], Awaitable[int]]) -> int:
    """The lifecycle of a service command: ``body`` runs once the map and Zenoh are up."""
    set_gil_switch_interval()
    try:
        return asyncio.run(_shell(prog, config, body))
    except KeyboardInterrupt:  # Ctrl-C before the handlers were installed
        return FORCED_EXIT


async def _shell(prog: str, config: BridgeConfig, body: Callable[[Shell], Awaitable[int]]) -> int:
    printer = StatusPrinter(config.json)
    stop = asyncio.Event()
    install_signal_handlers(stop, lambda: printer.message("stopping (Ctrl-C again to force)..."))
    try:
        grid = load_grid(config)
        session = open_session(config.zenoh)
    except (MapError, ZenohSetupError) as exc:
        printer.message(f"{prog}: {exc}")
        return EXIT_USAGE
    views: ViewHub | None = None  # --view, --foxglove: their own thread (bridge/view/hub.py)
    try:
        views = start_views(config, session, grid, printer.message)
        return await body(Shell(prog, config, printer, stop, grid, session))
    except (UsageError, ViewError) as exc:
        printer.message(f"{prog}: {exc}")
        return EXIT_USAGE
    finally:
        if views is not None:
            views.stop()
        close_session(session)


def run_bridge(args: argparse.Namespace, config: BridgeConfig) -> int:
    """``tb3-bridge run``: the service against real (or separately emulated) devices (every
    flag of ``run`` is in ``config``; ``args`` is the command table's usual first argument)."""
    return run_command("tb3-bridge run", config, _run)


async def _run(shell: Shell) -> int:
    config, printer = shell.config, shell.printer
    initial = initial_pose_command(
        config.estimator.initial_pose, InitialPoseCommand(global_localization=True)
    )
    d = config.devices
    wheels = f"motors {d.motors}" if d.motors else f"OpenCR {d.opencr}"
    printer.message(
        f"tb3-bridge run: {wheels}, {d.lidar_model.upper()} {d.lidar}, map {shell.grid.source or 'built-in'}, "
        f"Zenoh keys {config.namespace}/... (Ctrl-C to stop)"
    )
    service = BridgeService(config, shell.session, shell.grid, initial_pose=initial)
    period = 1.0 if printer.json_lines or printer.tty else 5.0
    failed = await shell.serve(
        service, [("tb3-status-line", lambda: _print_status(service, printer, period))]
    )
    if failed is not None:
        return failed
    printer.message("tb3-bridge run: stopped (motors at 0, lidar stopped, Zenoh closed)")
    return 0
