"""Many emulated TurtleBot3s in one world, each on its own PTYs under one link directory.

    config = FleetConfig(Path("/tmp/fleet"), robots=3, can="virtual:fleet")
    async with EmulatedFleet(config) as fleet:
        fleet.links()["tb3_2"]["opencr"]     # Path("/tmp/fleet/tb3_2/opencr")
        fleet.can_specs()["tb3_2"]           # "virtual:fleet-tb3_2"
        stamp, x, y, yaw = fleet.ground_truth("tb3_2")

Every robot is a complete :class:`~firmware_sim.emulator.EmulatedRobot` (its own body,
motors, devices and seed), so it moves only when commanded through its own devices. They
share one :class:`~firmware_sim.fleet_world.FleetWorld`: each lidar sees the static world,
its people and every other robot's footprint, never its own. Start poses are spread over
the free space or checked (firmware_sim.start_poses). Layout and rules: docs/firmware_sim.md.
"""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from drivers.can.bus import parse_bus_spec
from drivers.tb3_models import model_by_name
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.fleet_world import FOOTPRINTS, FleetWorld, RobotBody
from firmware_sim.robot import Pose2D
from firmware_sim.start_poses import DEFAULT_GAP_M, check_start_poses, spread_start_poses
from firmware_sim.world import GeometryWorld, load_world

__all__ = [
    "CAN_SPEC_FILE",
    "EmulatedFleet",
    "FleetConfig",
    "robot_can_spec",
    "robot_names",
    "robot_seed",
]

CAN_SPEC_FILE = "can"  # DIR/<name>/can: one line, the spec a client passes to --can
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")
_LINK_FIELDS = ("opencr_link", "motors_link", "lidar_link", "can")


@dataclass
class FleetConfig:
    """A fleet to emulate. ``template`` holds what every robot shares (world, moving
    obstacles, lidar kind/noise/autostart, wheel noise, faults); its ``model``, ``seed`` and
    ``start_pose`` are replaced per robot and its links must be left unset."""

    link_dir: Path
    robots: int | None = None  # default: as many as names, start_poses or models list, else 1
    names: Sequence[str] | None = None  # default tb3_1 … tb3_N
    models: str | Sequence[str] = "burger"  # one for all, or one per robot
    start_poses: Sequence[Pose2D] | None = None  # None: spread over the free space
    seed: int = 0
    opencr: bool = True  # DIR/<name>/opencr
    lidar: bool = True  # DIR/<name>/lidar
    motors: bool = False  # DIR/<name>/motors
    can: str | None = None  # a --can spec, made per robot by robot_can_spec
    gap_m: float = DEFAULT_GAP_M  # spread: clearance between two robots' covering discs
    template: EmulatorConfig = field(default_factory=EmulatorConfig)


def robot_names(count: int | None, names: Sequence[str] | None = None) -> list[str]:
    """The robots' names: ``names`` checked, or tb3_1 … tb3_N. ValueError when unusable."""
    if names is None:
        n = 1 if count is None else count
        if n < 1:
            raise ValueError(f"a fleet needs at least one robot, got {n}")
        return [f"tb3_{i}" for i in range(1, n + 1)]
    out = [str(name).strip() for name in names]
    if count is not None and count != len(out):
        raise ValueError(f"{count} robots but {len(out)} names ({','.join(out)})")
    if not out:
        raise ValueError("a fleet needs at least one robot name")
    for name in out:
        if not _NAME.fullmatch(name):
            raise ValueError(
                f"robot name {name!r}: use 1-64 letters, digits, '_' or '-', starting with a "
                "letter or digit (it becomes a directory and a Zenoh key chunk)"
            )
    if len(set(out)) != len(out):
        raise ValueError(f"robot names must differ: {','.join(out)}")
    return out


def robot_seed(seed: int, index: int) -> int:
    """Robot ``index``'s own seed (0-based), derived from the fleet's: the streams differ."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def robot_can_spec(spec: str, index: int, name: str) -> str:
    """The CAN bus of robot ``index`` (0-based) for the fleet's ``--can`` spec.

    ``virtual:NAME`` → ``virtual:NAME-<name>``; ``socketcand:HOST:PORT[:CH]`` → port
    PORT + index (port 0: each robot any free port); any other ``IFACE:CHANNEL`` → the
    channel's trailing number + index (``socketcan:vcan0`` → vcan0, vcan1, …). Options after
    a comma are kept. ValueError when the spec cannot be spread.
    """
    bus = parse_bus_spec(spec)  # ValueError on a malformed spec
    head, comma, options = spec.strip().partition(",")
    tail = comma + options
    if bus.interface == "virtual":
        return f"virtual:{bus.channel}-{name}{tail}"
    if bus.interface == "socketcand":
        assert bus.port is not None
        port = bus.port + index if bus.port else 0
        if port > 65535:
            raise ValueError(f"CAN spec {spec!r}: robot {name} would need port {port} > 65535")
        return f"socketcand:{bus.host}:{port}:{bus.channel}{tail}"
    number = re.search(r"(\d+)$", bus.channel)
    if number is None:
        raise ValueError(
            f"CAN spec {spec!r}: a fleet needs one bus per robot; give a channel ending in a "
            "number (e.g. socketcan:vcan0 -> vcan0, vcan1, ...) or virtual:/socketcand:"
        )
    channel = bus.channel[: number.start()] + str(int(number.group(1)) + index)
    return f"{bus.interface}:{channel}{tail}"


class EmulatedFleet:
    """N robots in one world (module docstring). ``ValueError`` at construction when the
    names, models, start poses or CAN spec do not work; use ``async with``."""

    def __init__(self, config: FleetConfig, *, clock: Callable[[], float] = time.time) -> None:
        self.config = config
        template = config.template
        unset = [f for f in _LINK_FIELDS if getattr(template, f) is not None]
        if unset:
            raise ValueError(f"FleetConfig.template: leave {', '.join(unset)} unset")
        self.names = robot_names(self._count(), config.names)
        self.models = self._models()
        footprints = [FOOTPRINTS[m] for m in self.models]
        static = load_world(template.world)
        if config.start_poses is None:
            poses = spread_start_poses(
                static, footprints, config.seed, gap_m=config.gap_m, names=self.names
            )
        else:
            poses = [tuple(float(v) for v in p) for p in config.start_poses]  # type: ignore[misc]
            if len(poses) != len(self.names) or any(len(p) != 3 for p in poses):
                raise ValueError(
                    f"{len(self.names)} robots need {len(self.names)} start poses X,Y,YAW, "
                    f"got {len(poses)}"
                )
            check_start_poses(static, poses, footprints, self.names)
        self.start_poses: dict[str, Pose2D] = dict(zip(self.names, poses, strict=True))
        base = static
        if template.moving_obstacles:
            if not isinstance(static, GeometryWorld):
                raise ValueError("moving obstacles need a geometry world, not an occupancy grid")
            base = static.with_moving_obstacles(
                template.moving_obstacles, config.seed, keep_clear=[p[:2] for p in poses]
            )
        self.robots: dict[str, EmulatedRobot] = {}
        for i, name in enumerate(self.names):
            self.robots[name] = EmulatedRobot(self._robot_config(i, name), clock=clock)
        emus = list(self.robots.values())
        self.world = FleetWorld(
            base, [RobotBody(e.robot, fp) for e, fp in zip(emus, footprints, strict=True)]
        )
        for i, emu in enumerate(emus):
            emu.world = self.world.seen_by(i)
        self._started = False

    def _count(self) -> int | None:
        """``robots``, else as many as the names, start poses or models listed, else 1."""
        c = self.config
        if c.robots is not None or c.names is not None:
            return c.robots
        if c.start_poses is not None:
            return len(c.start_poses)
        return 1 if isinstance(c.models, str) else len(c.models)

    def _models(self) -> list[str]:
        models = self.config.models
        names = [models] * len(self.names) if isinstance(models, str) else list(models)
        if len(names) != len(self.names):
            raise ValueError(f"{len(self.names)} robots but {len(names)} models")
        for m in names:
            model_by_name(m)  # ValueError naming the choices
        return names

    def _robot_config(self, index: int, name: str) -> EmulatorConfig:
        c, d = self.config, self.config.link_dir / name
        return replace(
            c.template,
            model=self.models[index],
            seed=robot_seed(c.seed, index),
            start_pose=self.start_poses[name],
            opencr_link=d / "opencr" if c.opencr else None,
            motors_link=d / "motors" if c.motors else None,
            lidar_link=d / "lidar" if c.lidar else None,
            can=robot_can_spec(c.can, index, name) if c.can else None,
        )

    # -- lifecycle ---------------------------------------------------------------------------
    async def start(self) -> None:
        """Start every robot's devices, in name order; their links appear under link_dir."""
        if self._started:
            return
        self._started = True
        try:
            for name, emu in self.robots.items():
                await emu.start()
                if "can" in emu.devices:
                    spec_file = self.config.link_dir / name / CAN_SPEC_FILE
                    spec_file.parent.mkdir(parents=True, exist_ok=True)
                    spec_file.write_text(emu.devices["can"].spec + "\n")
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        """Stop every robot, last first; links, CAN spec files and empty robot dirs go."""
        for name in reversed(self.names):
            await self.robots[name].close()
            robot_dir = self.config.link_dir / name
            with contextlib.suppress(FileNotFoundError):
                (robot_dir / CAN_SPEC_FILE).unlink()
            with contextlib.suppress(OSError):
                robot_dir.rmdir()  # only when empty
        self._started = False

    async def __aenter__(self) -> EmulatedFleet:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- what clients need -------------------------------------------------------------------
    def links(self) -> dict[str, dict[str, Path]]:
        """Robot name -> device name -> the path a client opens."""
        return {name: emu.links() for name, emu in self.robots.items()}

    def can_specs(self) -> dict[str, str]:
        """Robot name -> the spec a client passes to --can (real ports once started)."""
        return {
            name: emu.devices["can"].spec
            for name, emu in self.robots.items()
            if "can" in emu.devices
        }

    def ground_truth(self, name: str) -> tuple[float, float, float, float]:
        """(stamp, x, y, yaw) of robot ``name``'s true pose now."""
        return self.robots[name].ground_truth()
