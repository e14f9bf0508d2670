"""Process-level pieces shared by ``tb3-bridge run`` and ``tb3-bridge sim``: signals, the map,
the initial pose, the live status line, and ``run`` itself.

Signals only set the stop event (the service then shuts down in order); a second Ctrl-C
forces the exit at once.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import os
import signal
import sys
from collections.abc import Callable
from typing import Any, TextIO

from bridge.config import BridgeConfig, InitialPose
from bridge.net.payloads import InitialPoseCommand
from bridge.net.zenoh_io import ZenohSetupError, close_session, open_session
from bridge.service.core import FATAL_DEVICE_ERRORS, BridgeService
from estimator.maps import MapError, OccupancyGrid, builtin_map_path, load_map

__all__ = [
    "EXIT_DEVICE",
    "EXIT_USAGE",
    "StatusPrinter",
    "initial_pose_command",
    "install_signal_handlers",
    "load_grid",
    "run_bridge",
]

log = logging.getLogger(__name__)

EXIT_USAGE = 2  # bad configuration, map, Zenoh setup
EXIT_DEVICE = 3  # the wrong device or firmware on a port
FORCED_EXIT = 130  # second Ctrl-C


def install_signal_handlers(
    stop: asyncio.Event, on_first: Callable[[], None] | None = None
) -> None:
    """SIGINT/SIGTERM set ``stop``; a second one exits immediately (os._exit)."""
    loop = asyncio.get_running_loop()
    count = 0

    def handler() -> None:
        nonlocal count
        count += 1
        if count > 1:
            os._exit(FORCED_EXIT)
        if on_first is not None:
            on_first()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, handler)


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


class StatusPrinter:
    """The live status line (rewritten in place on a terminal), or JSON lines with ``--json``."""

    def __init__(self, json_lines: bool, stream: TextIO | None = None) -> None:
        self.json_lines = json_lines
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self._open_line = False

    def show(self, text: str, doc: dict[str, Any]) -> None:
        if self.json_lines:
            self.stream.write(json.dumps(doc, separators=(",", ":"), default=str) + "\n")
        elif self.tty:
            self.stream.write("\r" + text[:200] + "\x1b[K")
            self._open_line = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (not overwritten by the status line)."""
        self.end_line()
        self.stream.write(text + "\n")
        self.stream.flush()

    def end_line(self) -> None:
        if self._open_line:
            self.stream.write("\n")
            self._open_line = False


def fmt_ms(value: float | None) -> str:
    return "  -" if value is None else f"{value:3.0f}"


def service_line(status: dict[str, Any]) -> str:
    """``wheels ok 20.0 Hz | lidar ok 5.0 Hz | pose (+0.51, -1.34, +90°) 5.0 Hz mcl | 9 ms``."""
    parts = []
    for name, st in status["devices"].items():
        state = "ok" if st.get("connected") else "DOWN"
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
    return " | ".join(parts)


async def _print_status(service: BridgeService, printer: StatusPrinter, period: float) -> None:
    while True:
        await asyncio.sleep(period)
        status = service.status()
        printer.show(f"{status['uptime_s']:7.1f} s  " + service_line(status), status)


def run_bridge(config: BridgeConfig) -> int:
    """``tb3-bridge run``: the service against real (or separately emulated) devices."""
    try:
        return asyncio.run(_run(config))
    except KeyboardInterrupt:  # Ctrl-C before the handlers were installed
        return FORCED_EXIT


async def _run(config: BridgeConfig) -> int:
    printer = StatusPrinter(config.json)
    stop = asyncio.Event()
    install_signal_handlers(stop, lambda: printer.message("stopping (Ctrl-C again to force)..."))
    try:
        grid = load_grid(config)
    except MapError as exc:
        printer.message(f"tb3-bridge: {exc}")
        return EXIT_USAGE
    initial = initial_pose_command(
        config.estimator.initial_pose, InitialPoseCommand(global_localization=True)
    )
    try:
        session = open_session(config.zenoh)
    except ZenohSetupError as exc:
        printer.message(f"tb3-bridge: {exc}")
        return EXIT_USAGE
    d = config.devices
    wheels = f"motors {d.motors}" if d.motors else f"OpenCR {d.opencr}"
    printer.message(
        f"tb3-bridge run: {wheels}, {d.lidar_model.upper()} {d.lidar}, map {grid.source or 'built-in'}, "
        f"Zenoh keys {config.namespace}/... (Ctrl-C to stop)"
    )
    fatal: BaseException | None = None
    try:
        service = BridgeService(config, session, grid, initial_pose=initial)
        period = 1.0 if printer.json_lines or printer.tty else 5.0
        status_task = asyncio.create_task(_print_status(service, printer, period))
        try:
            await service.run(stop)
        except* FATAL_DEVICE_ERRORS as group:
            fatal = group.exceptions[0]
        finally:
            status_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await status_task
            printer.end_line()
    finally:
        close_session(session)
    if fatal is not None:
        printer.message(f"tb3-bridge: {fatal}")
        return EXIT_DEVICE
    printer.message("tb3-bridge: stopped (motors at 0, lidar stopped, Zenoh closed)")
    return 0
