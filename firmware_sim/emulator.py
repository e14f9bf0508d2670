"""One emulated TurtleBot3: a SimRobot body and every configured device, started together.

    async with EmulatedRobot(EmulatorConfig(opencr_link=Path("/tmp/tb3/opencr"))) as emu:
        ...  # any serial client may now open /tmp/tb3/opencr
        emu.unplug("opencr"); emu.plug("opencr")
        stamp, x, y, yaw = emu.ground_truth()

All devices share one :class:`~firmware_sim.robot.SimRobot`, so they see the same motion,
and one pair of wheel motors (:class:`~firmware_sim.xl430_sim.WheelMotors`): the OpenCR
drives them over its internal bus, and ``motors_link`` exposes the same two motors
directly, as a U2D2 would.

Adding a device kind: give :class:`EmulatorConfig` its fields, write one
``_build_<kind>()`` method returning the device (or ``None`` when not configured) and
list it in ``_BUILDERS``. A device has ``start()``, ``close()``, ``unplug()`` and
``plug()``; ``start``/``close`` may be plain or ``async``.
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from drivers.tb3_models import TB3Model, model_by_name
from firmware_sim.can_sim import CanWheelsSim
from firmware_sim.dxl_slave import FaultSpec
from firmware_sim.faults import (
    FaultLog,
    FaultScheduler,
    check_devices,
    emulator_actions,
    split_faults,
)
from firmware_sim.lds01_sim import LDS01Sim
from firmware_sim.lds02_sim import LDS02Sim
from firmware_sim.lidar_noise import LidarNoise
from firmware_sim.opencr_sim import OpenCRSim
from firmware_sim.robot import Pose2D, SimRobot, WheelNoise
from firmware_sim.world import load_world
from firmware_sim.xl430_sim import MotorBusSim, WheelMotors

__all__ = ["DEFAULT_START_POSE", "Device", "EmulatedRobot", "EmulatorConfig"]

# TurtleBot3 World spawn point (firmware_sim.world TB3_WORLD_SPAWN).
DEFAULT_START_POSE: Pose2D = (-2.0, -0.5, 0.0)


class Device(Protocol):
    """What the emulator needs of a device (``start``/``close`` may also be ``async``)."""

    def start(self) -> object: ...
    def close(self) -> object: ...
    def unplug(self) -> None: ...
    def plug(self) -> None: ...


@dataclass
class EmulatorConfig:
    """Everything an emulated robot needs; every default is written here once."""

    model: str = "burger"
    seed: int = 0
    start_pose: Pose2D = DEFAULT_START_POSE
    wheel_noise: WheelNoise = field(default_factory=WheelNoise)
    opencr_link: Path | None = None
    motors_link: Path | None = None
    # Lidar: link, "lds01" | "lds02", noise model.
    lidar_link: Path | None = None
    lidar: str = "lds01"
    lidar_noise: LidarNoise = field(default_factory=LidarNoise)  # the beam model's four error types
    lidar_autostart: bool = False  # LDS-01 streams from power-up (units after Oct 2017), no 'b'
    world: str = "turtlebot3_world"  # what the lidar senses (firmware_sim.world.load_world)
    moving_obstacles: int = 0  # seeded people walking in a geometry world ("unexpected objects")
    can: str | None = None  # CAN encoders, e.g. "virtual:tb3"
    # --faults text: per-reply DYNAMIXEL faults ("drop=10") and scheduled windows
    # ("lidar_stall=120:3"), firmware_sim.faults
    faults: str | None = None
    fault_log: Path | None = None  # JSON lines, one per fault window start / end


class EmulatedRobot:
    """The robot body plus its devices (module docstring). Use ``async with``."""

    def __init__(
        self, config: EmulatorConfig | None = None, *, clock: Callable[[], float] = time.time
    ) -> None:
        self.config = config or EmulatorConfig()
        self.model: TB3Model = model_by_name(self.config.model)
        self.fault_plan = split_faults(self.config.faults)
        self.scheduled_faults = self.fault_plan.scheduled
        self.faults = FaultSpec.parse(self.fault_plan.reply)
        c = self.config
        configured = {"opencr": c.opencr_link, "motors": c.motors_link, "lidar": c.lidar_link}
        devices = {name for name, link in configured.items() if link is not None}
        check_devices(
            self.scheduled_faults, devices | ({"can"} if c.can else set()), c.lidar
        )  # ValueError early on a bad spec
        self.fault_log: FaultLog | None = None
        self.fault_scheduler: FaultScheduler | None = None
        self._fault_task: asyncio.Task[None] | None = None
        self.clock = clock
        self.robot = SimRobot(
            self.model,
            self.config.start_pose,
            noise=self.config.wheel_noise,
            rng=np.random.default_rng(self.config.seed),
            clock=clock,
        )
        self.wheel_motors = WheelMotors(self.robot, seed=self.config.seed)
        # What the sensors sense: built from the config at start() unless set before (a
        # fleet gives each robot its view of the shared world, firmware_sim.fleet).
        self.world: Any = None
        self.devices: dict[str, Any] = {}
        self._started = False

    # -- lifecycle ---------------------------------------------------------------------------
    async def start(self) -> None:
        """Build and start every configured device (call from the running event loop)."""
        if self._started:
            return
        self._started = True
        try:
            if self.world is None:
                self.world = self._build_world()
            for name, build in self._BUILDERS:
                device = build(self)
                if device is None:
                    continue
                self.devices[name] = device
                await _maybe_await(device.start())
            if self.scheduled_faults:
                self._start_faults()
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        """Stop every device, last started first; their links disappear."""
        if self._fault_task is not None:
            self._fault_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._fault_task
            self._fault_task = None
        if self.fault_log is not None:
            self.fault_log.close()
        for name in reversed(list(self.devices)):
            await _maybe_await(self.devices.pop(name).close())
        self._started = False

    async def __aenter__(self) -> EmulatedRobot:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def unplug(self, name: str) -> None:
        """Pull a device's cable: its link vanishes, the device keeps running."""
        self.devices[name].unplug()

    def plug(self, name: str) -> None:
        self.devices[name].plug()

    def _start_faults(self) -> None:
        self.fault_log = FaultLog(self.config.fault_log, clock=self.clock)
        self.fault_scheduler = FaultScheduler(
            self.scheduled_faults,
            emulator_actions(self),
            self.fault_log,
            seed=self.config.seed,
            after_s=self.fault_plan.after_s,
            gap_s=self.fault_plan.gap_s,
        )
        self._fault_task = asyncio.create_task(self.fault_scheduler.run(), name="tb3-sim-faults")

    def new_opencr(self) -> OpenCRSim:
        """A freshly booted board on the same link and motors (a reboot fault)."""
        board = self._build_opencr()
        if board is None:
            raise RuntimeError("no OpenCR configured")
        return board

    def links(self) -> dict[str, Path]:
        """Device name -> the path a client opens."""
        out = {}
        for name, device in self.devices.items():
            path = getattr(device, "link_path", None)
            if path is not None:
                out[name] = Path(path)
        return out

    # -- ground truth --------------------------------------------------------------------------
    def ground_truth(self) -> tuple[float, float, float, float]:
        """(stamp, x, y, yaw) of the true pose now (epoch seconds, map frame), for publishing."""
        now = self.clock()
        self.robot.advance(now)
        x, y, yaw = self.robot.pose
        return now, x, y, yaw

    # -- one builder per device kind -----------------------------------------------------------
    def _build_world(self) -> Any:
        return load_world(
            self.config.world, moving_obstacles=self.config.moving_obstacles, seed=self.config.seed
        )

    def _build_opencr(self) -> OpenCRSim | None:
        if self.config.opencr_link is None:
            return None
        return OpenCRSim(
            self.robot,
            self.config.opencr_link,
            self.model,
            motors=self.wheel_motors,
            faults=self.faults,
            seed=self.config.seed,
        )

    def _build_motors(self) -> MotorBusSim | None:
        if self.config.motors_link is None:
            return None
        return MotorBusSim(
            self.wheel_motors, self.config.motors_link, faults=self.faults, seed=self.config.seed
        )

    def _build_lidar(self) -> LDS01Sim | LDS02Sim | None:
        if self.config.lidar_link is None:
            return None
        kinds = {"lds01": LDS01Sim, "lds02": LDS02Sim}
        if self.config.lidar not in kinds:
            raise ValueError(f"unknown lidar {self.config.lidar!r}; choose lds01 or lds02")
        # the LDS-02 always streams from power-up; only the LDS-01 waits for 'b' by default
        extra = (
            {"autostart": True}
            if self.config.lidar_autostart and self.config.lidar == "lds01"
            else {}
        )
        return kinds[self.config.lidar](
            self.robot,
            self.world,
            self.config.lidar_link,
            model=self.model,
            noise=self.config.lidar_noise,
            rng=np.random.default_rng([self.config.seed, 0x4C4453]),  # its own stream ("LDS")
            **extra,
        )

    def _build_can(self) -> CanWheelsSim | None:
        if self.config.can is None:
            return None
        return CanWheelsSim(
            self.robot,
            self.config.can,
            self.model,
            motors=self.wheel_motors,
            seed=self.config.seed,
            clock=self.clock,
        )

    _BUILDERS: tuple[tuple[str, Callable[[EmulatedRobot], Any]], ...] = (
        ("opencr", _build_opencr),
        ("motors", _build_motors),
        ("lidar", _build_lidar),
        ("can", _build_can),
    )


async def _maybe_await(result: object) -> None:
    if inspect.isawaitable(result):
        await result
