"""``tb3-bridge sim``: the embedded default, one command (docs/bridge.md).

In one process: the emulated OpenCR and lidar on PTYs (firmware_sim.EmulatedRobot, the same
bytes a real TurtleBot3 sends), the bridge connected to their links through the real serial
drivers, MCL on the TurtleBot3 World map, a scripted patrol driving the robot through its
OpenCR control table (or ``--drive zenoh``: whatever arrives on ``NS/cmd_vel``), the true pose
on ``NS/sim/ground_truth`` at 25 Hz, and a live status line comparing the estimate with the
truth. ``--duration`` (or Ctrl-C) ends it with a one-paragraph summary.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from bridge.config import BridgeConfig
from bridge.net.payloads import InitialPoseCommand
from bridge.service.app import (
    Shell,
    StatusPrinter,
    UsageError,
    fmt_ms,
    initial_pose_command,
    overload_note,
    run_command,
)
from bridge.service.core import BridgeService, PoseEvent
from bridge.service.supervisor import NamedTask
from drivers.health import percentiles
from estimator.maps import builtin_map_path
from firmware_sim.emulator import DEFAULT_START_POSE, EmulatedRobot, EmulatorConfig
from firmware_sim.patrol import Patrol, default_patrol
from firmware_sim.robot import SimRobot, WheelNoise
from tb3_common.angles import wrap_angle

__all__ = ["SETTLE_S", "SimTracker", "run_sim"]

PATROL_PERIOD_S = 0.1  # 10 Hz commands, well inside the 0.5 s velocity deadman
SETTLE_S = 10.0  # errors before this are convergence, not tracking: left out of the RMS
STATUS_PERIOD_S = 0.5


class SimTracker:
    """Every published pose against the emulator's true pose at the pose's stamp."""

    def __init__(self, robot: SimRobot, clock: Any = time.time) -> None:
        self.robot = robot
        self.clock = clock
        self.started = clock()
        self.rows: list[
            tuple[float, float, float, str]
        ] = []  # (t since start, err m, err rad, source)
        self.latencies_ms: list[float] = []
        self.truth: tuple[float, float, float] | None = None
        self.last: PoseEvent | None = None

    def on_pose(self, event: PoseEvent) -> None:
        r = event.result
        self.robot.advance(self.clock())  # pose_at() needs the body integrated up to now
        tx, ty, tyaw = self.robot.pose_at(r.stamp)
        self.truth = (tx, ty, tyaw)
        self.rows.append(
            (
                r.stamp - self.started,
                math.hypot(r.x - tx, r.y - ty),
                abs(wrap_angle(r.yaw - tyaw)),
                r.source,
            )
        )
        if event.latency_ms is not None:
            self.latencies_ms.append(event.latency_ms)
        self.last = event

    def summary(self, elapsed_s: float, service: BridgeService) -> dict[str, Any]:
        settled = [(e, a) for t, e, a, _ in self.rows if t >= SETTLE_S] or [
            (e, a) for _, e, a, _ in self.rows
        ]
        err = np.array([e for e, _ in settled]) if settled else np.zeros(0)
        yaw = np.array([a for _, a in settled]) if settled else np.zeros(0)

        def rms(a: np.ndarray) -> float | None:
            return float(np.sqrt(np.mean(a * a))) if a.size else None

        return {
            "duration_s": round(elapsed_s, 1),
            "poses": len(self.rows),
            "pose_rate_hz": round(len(self.rows) / elapsed_s, 2) if elapsed_s > 0 else 0.0,
            "scans": service.scans_received,
            "scans_dropped": service.scans_dropped,
            "odometry_only_poses": sum(1 for *_, s in self.rows if s == "odometry"),
            "rms_position_error_m": rms(err),
            "max_position_error_m": float(err.max()) if err.size else None,
            "rms_yaw_error_rad": rms(yaw),
            "error_window_start_s": SETTLE_S if any(t >= SETTLE_S for t, *_ in self.rows) else 0.0,
            "latency_ms": percentiles(self.latencies_ms),
            "update_ms": percentiles(service.update_ms),
        }


def summary_paragraph(s: dict[str, Any]) -> str:
    def cm(v: float | None) -> str:
        return "n/a" if v is None else f"{100 * v:.1f} cm"

    def deg(v: float | None) -> str:
        return "n/a" if v is None else f"{math.degrees(v):.2f}°"

    lat, upd = s["latency_ms"], s["update_ms"]
    return (
        f"Ran {s['duration_s']:.1f} s: {s['poses']} poses at {s['pose_rate_hz']:.2f} Hz from {s['scans']} lidar "
        f"revolutions ({s['scans_dropped']} dropped, {s['odometry_only_poses']} odometry-only poses). "
        f"Against the true pose (from {s['error_window_start_s']:.0f} s on): position error {cm(s['rms_position_error_m'])} "
        f"RMS, {cm(s['max_position_error_m'])} max; heading error {deg(s['rms_yaw_error_rad'])} RMS. "
        f"Latency from the revolution's last byte to the published pose: p50 {fmt_ms(lat['p50']).strip()} ms, "
        f"p95 {fmt_ms(lat['p95']).strip()} ms, p99 {fmt_ms(lat['p99']).strip()} ms; "
        f"estimator update p50 {fmt_ms(upd['p50']).strip()} ms."
    )


def _status_line(
    tracker: SimTracker, service: BridgeService, elapsed: float
) -> tuple[str, dict[str, Any]]:
    st = service.status()
    last = tracker.last
    doc: dict[str, Any] = {
        "t": round(elapsed, 2),
        "pose_rate_hz": st["pose"]["rate_hz"],
        "latency_ms": st["pose"]["latency_ms"],
    }
    if last is None or tracker.truth is None:
        devices = ", ".join(
            f"{n} {'ok' if d.get('connected') else 'connecting'}" for n, d in st["devices"].items()
        )
        return f"{elapsed:6.1f} s  waiting for the first pose ({devices})", doc
    r, (tx, ty, tyaw) = last.result, tracker.truth
    _, err, err_yaw, source = tracker.rows[-1]
    doc |= {
        "true": {"x": tx, "y": ty, "yaw": tyaw},
        "estimate": {"stamp": r.stamp, "x": r.x, "y": r.y, "yaw": r.yaw, "source": source},
        "error": {"position_m": err, "yaw_rad": err_yaw},
    }
    line = (
        f"{elapsed:6.1f} s  true ({tx:+.2f}, {ty:+.2f}, {math.degrees(tyaw):+4.0f}°)  "
        f"est ({r.x:+.2f}, {r.y:+.2f}, {math.degrees(r.yaw):+4.0f}°)  "
        f"err {100 * err:4.1f} cm {math.degrees(err_yaw):4.1f}°  "
        f"{st['pose']['rate_hz']:3.1f} Hz  latency {fmt_ms(st['pose']['latency_ms']['p50'])} ms  {source}"
        f"  fit {r.fit:4.2f}{'  LOST' if r.lost else ''}"
    )
    doc["quality"] = {"fit": None if math.isnan(r.fit) else r.fit, "lost": r.lost}
    if (note := overload_note(st)) is not None:
        line += "  " + note
    return line, doc


def run_sim(args: argparse.Namespace, config: BridgeConfig) -> int:
    """``tb3-bridge sim``: the shared lifecycle (bridge/service/app.py) around the emulator
    (every flag of ``sim`` is in ``config``)."""
    if config.view.teleop and config.sim.drive == "patrol":  # the page drives, not the patrol
        config = replace(config, sim=replace(config.sim, drive="zenoh"))
    return run_command("tb3-bridge sim", config, _sim)


def _emulator_config(config: BridgeConfig, links: Path) -> EmulatorConfig:
    kw: dict[str, Any] = {
        "seed": config.sim.seed,
        "wheel_noise": WheelNoise(*config.sim.wheel_noise),
        "moving_obstacles": config.sim.moving_obstacles,
        "world": config.sim.world,
        "lidar": config.devices.lidar_model,
        "lidar_link": links / "lidar",
        "faults": config.sim.faults,
        "fault_log": Path(config.sim.fault_log) if config.sim.fault_log else None,
    }
    if config.devices.encoders == "can":
        # python-can's in-process virtual bus, named per run so parallel sims never share one
        kw["can"] = f"virtual:{links.name}"
    else:
        kw["opencr_link"] = links / "opencr"
    if config.devices.model is not None:
        kw["model"] = config.devices.model
    if config.sim.start_pose is not None:
        kw["start_pose"] = config.sim.start_pose
    return EmulatorConfig(**kw)


async def _sim(shell: Shell) -> int:
    config = shell.config
    if config.estimator.map is None and _patrol_world(config.sim.world) != "turtlebot3_world":
        raise UsageError(f"give --map MAP.yaml for world {config.sim.world!r}")
    with tempfile.TemporaryDirectory(prefix="tb3-sim-") as tmp:
        ecfg = _emulator_config(config, Path(tmp))
        patrol: Patrol | None = None
        if config.sim.drive == "patrol":
            try:
                patrol = default_patrol(_patrol_world(config.sim.world), _model(ecfg.model))
            except ValueError as exc:
                raise UsageError(f"{exc}; use --drive zenoh") from exc
        try:
            emulated = EmulatedRobot(ecfg)
        except ValueError as exc:  # a --faults SPEC the emulator cannot take
            raise UsageError(str(exc)) from exc
        async with emulated as emu:
            return await _run_with(shell, emu, patrol)


def _patrol_world(world: str) -> str:
    """The built-in TurtleBot3 World map used as the world has the same layout (and patrol)."""
    with contextlib.suppress(OSError):
        if Path(world).resolve() == builtin_map_path("turtlebot3_world").resolve():
            return "turtlebot3_world"
    return world


def _model(name: str) -> Any:
    from drivers.tb3_models import model_by_name

    return model_by_name(name)


async def _run_with(shell: Shell, emu: EmulatedRobot, patrol: Patrol | None) -> int:
    config, printer, stop = shell.config, shell.printer, shell.stop
    links = emu.links()
    devices = replace(config.devices, lidar=str(links["lidar"]), motors=None, lidar_baud=None)
    if emu.config.can is not None:
        devices = replace(devices, can=emu.config.can, model=emu.model.name)
    else:
        devices = replace(devices, opencr=str(links["opencr"]), can=None)
    svc_config = replace(config, devices=devices)
    sx, sy, syaw = emu.config.start_pose if emu.config.start_pose else DEFAULT_START_POSE
    initial = initial_pose_command(config.estimator.initial_pose, InitialPoseCommand(sx, sy, syaw))
    refusal = (
        "the sim's patrol is driving (start it with --drive zenoh to take NS/cmd_vel)"
        if patrol
        else None
    )
    service = BridgeService(
        svc_config, shell.session, shell.grid, initial_pose=initial, cmd_vel_refusal=refusal
    )
    tracker = SimTracker(emu.robot)
    service.listeners.append(tracker.on_pose)
    started = time.monotonic()
    printer.message(
        f"tb3-bridge sim: {emu.model.name} with {_lidar_label(config)} in {config.sim.world}, start ({sx:+.2f}, {sy:+.2f}, "
        f"{math.degrees(syaw):+.0f}°), drive {config.sim.drive}, Zenoh keys {config.namespace}/... (Ctrl-C to stop)"
    )
    # the sim's own tasks, in the service's group: stopped first on the way out, so nothing
    # commands the motors once they are zeroed
    tasks: list[NamedTask] = [
        ("tb3-sim-ground-truth", lambda: _ground_truth(emu, service, config.sim.ground_truth_hz)),
        ("tb3-sim-status-line", lambda: _status(tracker, service, printer, started)),
    ]
    if patrol is not None:
        tasks.append(("tb3-sim-patrol", lambda: _drive(patrol, emu, service, stop)))
    if config.sim.duration is not None:
        duration = config.sim.duration
        tasks.append(("tb3-sim-duration", lambda: _stop_after(duration, stop)))
    failed = await shell.serve(service, tasks)
    if failed is not None:
        return failed
    summary = tracker.summary(time.monotonic() - started, service)
    if config.json:
        printer.message(json.dumps({"summary": summary}, separators=(",", ":")))
    else:
        printer.message(summary_paragraph(summary))
    return 0


def _lidar_label(config: BridgeConfig) -> str:
    return config.devices.lidar_model.upper().replace("LDS0", "LDS-0")


async def _ground_truth(emu: EmulatedRobot, service: BridgeService, rate_hz: float) -> None:
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    while True:
        if service.io is not None:
            stamp, x, y, yaw = emu.ground_truth()
            service.io.publish_ground_truth(stamp, x, y, yaw)
        next_t += period
        await asyncio.sleep(max(0.0, next_t - time.monotonic()))


async def _drive(
    patrol: Patrol, emu: EmulatedRobot, service: BridgeService, stop: asyncio.Event
) -> None:
    """The scripted patrol, through the bridge's own OpenCR driver (the robot moves only when
    commanded through its control table, as the real one)."""
    while not stop.is_set():
        _, x, y, yaw = emu.ground_truth()
        if service.wheels_ready():
            service.set_velocity(*patrol.command((x, y, yaw)))
        await asyncio.sleep(PATROL_PERIOD_S)


async def _status(
    tracker: SimTracker, service: BridgeService, printer: StatusPrinter, started: float
) -> None:
    period = (
        STATUS_PERIOD_S
        if printer.tty and not printer.json_lines
        else 1.0
        if printer.json_lines
        else 5.0
    )
    while True:
        await asyncio.sleep(period)
        line, doc = _status_line(tracker, service, time.monotonic() - started)
        printer.show(line, doc)


async def _stop_after(seconds: float, stop: asyncio.Event) -> None:
    await asyncio.sleep(seconds)
    stop.set()
