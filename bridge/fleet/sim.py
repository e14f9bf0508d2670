"""``tb3-bridge sim --robots N``: N emulated robots in one world, one bridge stack each, one process.

The emulator side is :class:`~firmware_sim.fleet.EmulatedFleet` (docs/firmware_sim.md): every
robot has its own PTYs (or CAN bus), body and seed, and each lidar sees the other robots. Per
robot this module builds what ``tb3-bridge sim`` builds for one (bridge/service/sim.py): its own
:class:`~bridge.service.core.BridgeService` (drivers on that robot's links, its own estimator
thread) under its own namespace (``--namespace-pattern``, default ``tb3_{i}``), its patrol and
its ``NS/sim/ground_truth``. All of them share the process's one Zenoh session, so the live view
(which discovers robots by their liveliness tokens) shows every robot in its selector.

With the patrol, the robots start spread evenly along the patrol loop of the TurtleBot3 World,
heading along it: they drive the same path the same way, time-shifted, so they never meet. With
``--drive zenoh`` they are spread over the free space (firmware_sim.start_poses).

Without ``--robots`` the command is the one-robot sim, unchanged.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from bridge.config import BridgeConfig, ConfigError
from bridge.fleet.arguments import DEFAULT_PATTERN, namespaces
from bridge.net.payloads import InitialPoseCommand
from bridge.service import sim as single
from bridge.service.app import (
    EXIT_DEVICE,
    EXIT_FAILURE,
    EXIT_USAGE,
    Shell,
    StatusPrinter,
    UsageError,
    initial_pose_command,
    run_command,
)
from bridge.service.core import FATAL_DEVICE_ERRORS, BridgeService
from bridge.service.supervisor import NamedTask
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.fleet import EmulatedFleet, FleetConfig
from firmware_sim.patrol import Patrol, default_patrol
from firmware_sim.robot import Pose2D, WheelNoise

__all__ = ["RobotStack", "loop_start_poses", "run_sim"]

PROG = "tb3-bridge sim"


@dataclass
class RobotStack:
    """One robot of the fleet: its emulator, its bridge and what the sim tracks of it."""

    namespace: str
    emu: EmulatedRobot
    service: BridgeService
    tracker: single.SimTracker
    patrol: Patrol | None


def run_sim(args: argparse.Namespace, config: BridgeConfig) -> int:
    """``tb3-bridge sim``: the one-robot sim, or with ``--robots N`` the fleet."""
    count = getattr(args, "robots", None)
    pattern = getattr(args, "namespace_pattern", None)
    if count is None:
        if pattern is not None:
            print(f"{PROG}: --namespace-pattern needs --robots N")
            return EXIT_USAGE
        return single.run_sim(args, config)
    try:
        names = namespaces(pattern or DEFAULT_PATTERN, count)
        _check_fleet_flags(config)
    except ValueError as exc:
        print(f"{PROG}: {exc}")
        return EXIT_USAGE
    if config.view.teleop and config.sim.drive == "patrol":  # the page drives, not the patrol
        config = replace(config, sim=replace(config.sim, drive="zenoh"))
    return run_command(PROG, config, lambda shell: _fleet(shell, names))


def _check_fleet_flags(config: BridgeConfig) -> None:
    if config.record.out is not None or config.record.raw is not None:
        raise ValueError("--record/--record-raw record one robot; not with --robots")
    if config.sim.start_pose is not None:
        raise ValueError("--start-pose is for one robot; a fleet's start poses are spread")
    if config.sim.fault_log is not None:
        raise ValueError("--fault-log logs one robot's faults; not with --robots")
    if config.estimator.initial_pose is not None:
        raise ValueError("--initial-pose is for one robot; each robot starts from its own pose")


def loop_start_poses(patrol: Patrol, count: int) -> list[Pose2D]:
    """``count`` poses evenly spaced along the patrol's loop, each heading along it."""
    wp = patrol.waypoints
    k = len(wp)
    poses: list[Pose2D] = []
    for i in range(count):
        j = (i * k) // count
        (x, y), (nx, ny) = wp[j], wp[(j + 1) % k]
        poses.append((float(x), float(y), math.atan2(ny - y, nx - x)))
    return poses


def _fleet_config(config: BridgeConfig, link_dir: Path, count: int) -> FleetConfig:
    sim, devices = config.sim, config.devices
    template = EmulatorConfig(
        wheel_noise=WheelNoise(*sim.wheel_noise),
        moving_obstacles=sim.moving_obstacles,
        world=sim.world,
        lidar=devices.lidar_model,
        faults=sim.faults,  # every robot's devices get the same fault plan
    )
    model = devices.model or EmulatorConfig.model
    starts = None
    if sim.drive == "patrol":
        starts = loop_start_poses(_patrol(config, model), count)
    can = devices.encoders == "can"
    return FleetConfig(
        link_dir,
        robots=count,
        models=model,
        start_poses=starts,
        seed=sim.seed,
        opencr=not can,
        # python-can's in-process virtual bus, one per robot, named per run
        can=f"virtual:{link_dir.name}" if can else None,
        template=template,
    )


def _patrol(config: BridgeConfig, model: str) -> Patrol:
    try:
        return default_patrol(single._patrol_world(config.sim.world), single._model(model))
    except ValueError as exc:
        raise UsageError(f"{exc}; use --drive zenoh") from exc


async def _fleet(shell: Shell, names: list[str]) -> int:
    config = shell.config
    if (
        config.estimator.map is None
        and single._patrol_world(config.sim.world) != "turtlebot3_world"
    ):
        raise UsageError(f"give --map MAP.yaml for world {config.sim.world!r}")
    with tempfile.TemporaryDirectory(prefix="tb3-fleet-") as tmp:
        try:
            fleet = EmulatedFleet(_fleet_config(config, Path(tmp), len(names)))
        except ValueError as exc:
            raise UsageError(str(exc)) from exc
        async with fleet:
            stacks = [
                _stack(shell, ns, fleet.robots[name], fleet.start_poses[name])
                for ns, name in zip(names, fleet.names, strict=True)
            ]
            return await _run_fleet(shell, stacks)


def _stack(shell: Shell, namespace: str, emu: EmulatedRobot, start: Pose2D) -> RobotStack:
    config = shell.config
    links = emu.links()
    devices = replace(config.devices, lidar=str(links["lidar"]), motors=None, lidar_baud=None)
    if emu.config.can is not None:
        devices = replace(devices, can=emu.devices["can"].spec, model=emu.model.name)
    else:
        devices = replace(devices, opencr=str(links["opencr"]), can=None)
    try:
        svc_config = replace(
            config, namespace=namespace, devices=devices, ros2=_ros2(config, namespace)
        )
    except ConfigError as exc:
        raise UsageError(str(exc)) from exc
    patrol = _patrol(config, emu.model.name) if config.sim.drive == "patrol" else None
    refusal = "the sim's patrol is driving (start it with --drive zenoh to take NS/cmd_vel)"
    service = BridgeService(
        svc_config,
        shell.session,
        shell.grid,
        initial_pose=initial_pose_command(None, InitialPoseCommand(*start)),
        cmd_vel_refusal=refusal if patrol else None,
    )
    tracker = single.SimTracker(emu.robot)
    service.listeners.append(tracker.on_pose)
    return RobotStack(namespace, emu, service, tracker, patrol)


def _ros2(config: BridgeConfig, namespace: str) -> Any:
    """rmw_zenoh keys carry no NS: each robot's ROS topics go under its own ROS namespace."""
    ros2 = config.ros2
    if ros2.mode != "rmw_zenoh":
        return ros2
    own = "/".join(part for part in (ros2.namespace.strip("/"), namespace) if part)
    return replace(ros2, namespace=own)


def _robot_tasks(stack: RobotStack, shell: Shell) -> list[NamedTask]:
    emu, service, hz = stack.emu, stack.service, shell.config.sim.ground_truth_hz
    tasks: list[NamedTask] = [
        (f"tb3-sim-ground-truth-{stack.namespace}", lambda: single._ground_truth(emu, service, hz))
    ]
    patrol = stack.patrol
    if patrol is not None:
        tasks.append(
            (
                f"tb3-sim-patrol-{stack.namespace}",
                lambda: single._drive(patrol, emu, service, shell.stop),
            )
        )
    return tasks


async def _run_fleet(shell: Shell, stacks: list[RobotStack]) -> int:
    config, printer, stop = shell.config, shell.printer, shell.stop
    first, last = stacks[0].namespace, stacks[-1].namespace
    printer.message(
        f"{PROG}: {len(stacks)} × {stacks[0].emu.model.name} with {single._lidar_label(config)} "
        f"in {config.sim.world}, drive {config.sim.drive}, Zenoh keys {first}/... … {last}/... "
        "(Ctrl-C to stop)"
    )
    started = time.monotonic()
    statuses: list[int] = []

    async def serve(stack: RobotStack) -> None:
        status = await _serve_one(shell, stack)
        if status is not None:
            statuses.append(status)
            stop.set()  # one robot's failure ends the whole sim, like the one-robot sim's

    lines = asyncio.create_task(_status_lines(stacks, printer, started))
    timer = (
        asyncio.create_task(single._stop_after(config.sim.duration, stop))
        if config.sim.duration is not None
        else None
    )
    try:
        async with asyncio.TaskGroup() as group:
            for stack in stacks:
                group.create_task(serve(stack))
    finally:
        for task in (lines, timer):
            if task is not None:
                task.cancel()
        await asyncio.gather(lines, *([timer] if timer else []), return_exceptions=True)
        printer.end_line()
    if statuses:
        return EXIT_DEVICE if EXIT_DEVICE in statuses else EXIT_FAILURE
    _print_summary(stacks, printer, time.monotonic() - started, config.json)
    return 0


async def _serve_one(shell: Shell, stack: RobotStack) -> int | None:
    """One robot's service until the shared stop; its exit status when it failed."""
    fatal: list[BaseException] = []
    failed: list[BaseException] = []
    try:
        await stack.service.run(shell.stop, _robot_tasks(stack, shell))
    except* FATAL_DEVICE_ERRORS as group:
        fatal += group.exceptions
    except* Exception as group:
        failed += group.exceptions
    for exc in (*fatal, *failed):
        shell.printer.message(f"{PROG}: {stack.namespace}: {exc}")
    if fatal:
        return EXIT_DEVICE
    return EXIT_FAILURE if failed else None


# -- the live lines and the summary ------------------------------------------------------------


class LiveBlock:
    """One line per robot, rewritten in place on a terminal (cursor back up the block)."""

    def __init__(self, printer: StatusPrinter) -> None:
        self.printer = printer
        self.height = 0

    def show(self, lines: list[str]) -> None:
        out = self.printer.stream
        if self.height:
            out.write(f"\x1b[{self.height}F")  # back to the block's first line
        for line in lines:
            out.write(line[:200] + "\x1b[K\n")
        out.flush()
        self.height = len(lines)


async def _status_lines(stacks: list[RobotStack], printer: StatusPrinter, started: float) -> None:
    """One line per robot (JSON: one document per robot with its ``robot``)."""
    tty = printer.tty and not printer.json_lines
    period = single.STATUS_PERIOD_S if tty else 1.0 if printer.json_lines else 5.0
    block = LiveBlock(printer)
    while True:
        await asyncio.sleep(period)
        elapsed = time.monotonic() - started
        rows = [(s.namespace, *single._status_line(s.tracker, s.service, elapsed)) for s in stacks]
        if printer.json_lines:
            for ns, _, doc in rows:
                printer.show("", {"robot": ns, **doc})
        elif tty:
            block.show([f"{ns:>8}  {line}" for ns, line, _ in rows])
        else:
            for ns, line, _ in rows:
                printer.message(f"{ns}  {line}")


def fleet_summary(robots: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The fleet's line: worst and mean of the robots' own summaries."""
    rms = [s["rms_position_error_m"] for s in robots.values()]
    rates = [s["pose_rate_hz"] for s in robots.values()]
    known = [v for v in rms if v is not None]
    return {
        "robots": len(robots),
        "min_pose_rate_hz": min(rates),
        "mean_pose_rate_hz": round(sum(rates) / len(rates), 2),
        "max_rms_position_error_m": max(known) if len(known) == len(rms) else None,
        "scans_dropped": sum(s["scans_dropped"] for s in robots.values()),
    }


def _print_summary(
    stacks: list[RobotStack], printer: StatusPrinter, elapsed: float, as_json: bool
) -> None:
    robots = {s.namespace: s.tracker.summary(elapsed, s.service) for s in stacks}
    fleet = fleet_summary(robots)
    if as_json:
        doc = {"summary": {"fleet": fleet, "robots": robots}}
        printer.message(json.dumps(doc, separators=(",", ":")))
        return
    for ns, summary in robots.items():
        printer.message(f"{ns}: {single.summary_paragraph(summary)}")
    worst = fleet["max_rms_position_error_m"]
    printer.message(
        f"Fleet: {fleet['robots']} robots, pose rate {fleet['min_pose_rate_hz']:.2f} Hz at the "
        f"slowest ({fleet['mean_pose_rate_hz']:.2f} Hz mean), worst RMS position error "
        + ("n/a" if worst is None else f"{100 * worst:.1f} cm")
        + f", {fleet['scans_dropped']} revolutions dropped."
    )
