"""The emulated robot's CAN node: wheel encoders out, velocity commands in (docs/can.md).

The node sits in front of the same wheel motors as the OpenCR emulator
(:class:`~firmware_sim.xl430_sim.WheelMotors`, one :class:`~firmware_sim.robot.SimRobot`):

- every 20 ms (the DBC's cycle times): WHEEL_LEFT and WHEEL_RIGHT with the motors' present
  position (4096 ticks/rev, forward positive, int32) and velocity, the same alive counter;
- every 100 ms: ROBOT_STATUS, and SIM_GROUND_TRUTH (the true pose, emulator only);
- VELOCITY_COMMAND sets the wheels' goal velocities as the OpenCR firmware does (same
  clamps and 0.229 rpm units); MOTOR_CONTROL switches torque;
- watchdog: without a HEARTBEAT for 0.5 s (as the OpenCR firmware, docs/protocols/opencr.md §6),
  or a VELOCITY_COMMAND for 0.5 s, the wheels stop; host frames failing their checks are counted
  and reported in ROBOT_STATUS.

Transports, from the spec string: ``socketcand:HOST:PORT[:CHANNEL]`` serves the bus with
:class:`~firmware_sim.socketcand_server.SocketcandServer` (no kernel support needed);
``virtual:NAME``, ``socketcan:vcan0`` or any python-can interface joins that bus.
:meth:`step` and :meth:`handle_frame` are the sans-I/O core.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from drivers.can.bus import BusSpec, open_bus, parse_bus_spec
from drivers.can.profile import CanCodec, CanProfile, CanProtocolError
from drivers.opencr.control_table import VELOCITY_UNIT_RAD_S
from drivers.tb3_models import TB3Model, model_by_name
from firmware_sim.opencr_sim import Battery, wheel_goal_velocities
from firmware_sim.robot import SimRobot
from firmware_sim.socketcand_server import SocketcandServer
from firmware_sim.xl430_sim import WheelMotors

__all__ = ["CanFaults", "CanWheelsSim"]

WATCHDOG_S = 0.5  # OpenCR firmware HEARTBEAT_TIMEOUT_MS, and the cmd_vel deadman


@dataclass(frozen=True, slots=True)
class CanFaults:
    """Damage the node's encoder frames on purpose: every Nth frame (0 = never)."""

    drop_every: int = 0  # not sent (the counter still advances: the receiver sees a gap)
    corrupt_every: int = 0  # one payload bit flipped after the CRC was computed
    repeat_every: int = 0  # sent twice
    bad_dlc_every: int = 0  # one byte short

    @classmethod
    def parse(cls, text: str | None) -> CanFaults:
        """``drop=10,corrupt=7,repeat=13,bad_dlc=17`` → CanFaults; ValueError when malformed."""
        if not text:
            return cls()
        values: dict[str, int] = {}
        for part in text.split(","):
            key, _, value = part.partition("=")
            field_name = f"{key.strip()}_every"
            if field_name not in cls.__dataclass_fields__ or not value.strip().isdigit():
                raise ValueError(
                    f"CAN faults {text!r}: expected drop=N,corrupt=N,repeat=N,bad_dlc=N"
                )
            values[field_name] = int(value)
        return cls(**values)


class _PythonCanTransport:
    """The node on a python-can bus (virtual, socketcan, ...)."""

    def __init__(self, spec: BusSpec) -> None:
        self.spec = spec
        self.bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self.errors = 0

    async def start(self, on_frame: Callable[[int, bytes, bool], None]) -> None:
        self.bus = open_bus(self.spec)
        transport = self

        class Receiver(can.Listener):
            def on_message_received(self, msg: can.Message) -> None:
                if not (msg.is_error_frame or msg.is_remote_frame):
                    on_frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)

            def on_error(self, exc: Exception) -> None:
                transport.errors += 1

        # python-can's Notifier reads the bus (a thread, or the loop for an fd) into the loop
        loop = asyncio.get_running_loop()
        self._notifier = can.Notifier(self.bus, [Receiver()], timeout=0.05, loop=loop)

    def send(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> None:
        if self.bus is None:
            return
        try:
            self.bus.send(
                can.Message(
                    arbitration_id=arbitration_id, data=data, is_extended_id=is_extended_id
                ),
                timeout=0.0,
            )
        except (can.CanError, OSError):
            self.errors += 1

    async def close(self) -> None:
        if self._notifier is not None:
            self._notifier.stop(timeout=0.1)
            self._notifier = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None


class CanWheelsSim:
    """The CAN node of one emulated robot (module docstring). ``start``/``close`` are async."""

    def __init__(
        self,
        robot: SimRobot,
        spec: str,
        model: TB3Model | str | None = None,
        *,
        motors: WheelMotors | None = None,
        profile: CanProfile | None = None,
        faults: CanFaults | None = None,
        ground_truth: bool = True,
        seed: int = 0,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.robot = robot
        self.model = model_by_name(model) if isinstance(model, str) else (model or robot.model)
        self.motors = motors or WheelMotors(robot, seed=seed)
        self.codec = CanCodec(profile)
        self.profile = self.codec.profile
        self.faults = faults or CanFaults()
        self.ground_truth = ground_truth and self.codec.has(self.profile.ground_truth_frame)
        self.clock = clock or robot.clock
        self.bus_spec = parse_bus_spec(spec)
        self.transport: SocketcandServer | _PythonCanTransport
        if self.bus_spec.interface == "socketcand":
            assert self.bus_spec.host is not None and self.bus_spec.port is not None
            self.transport = SocketcandServer(
                self.bus_spec.host, self.bus_spec.port, clock=self.clock
            )
        else:
            self.transport = _PythonCanTransport(self.bus_spec)
        self.period_s = self.codec.period_s(self.profile.left_frame, 0.02)
        self.slow_every = (
            max(1, round(self.codec.period_s(self.profile.status_frame or "", 0.1) / self.period_s))
            if self.codec.has(self.profile.status_frame)
            else 5
        )
        self.silent = False  # a stalled node: sends nothing, still obeys
        self._plugged = True
        self._cycle = 0
        self._frames_sent = 0
        self._last_heartbeat: float | None = None
        self._last_command: float | None = None
        self._command = (0.0, 0.0)
        self._goal: tuple[int, int] | None = None
        self._torque = True
        self._command_error = False
        self.rejected_frames = 0
        self.received: dict[str, int] = {}
        self._boot = self.clock()
        self._task: asyncio.Task[None] | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    @property
    def spec(self) -> str:
        """The spec a client uses to reach this node (the real port when 0 was asked)."""
        if isinstance(self.transport, SocketcandServer):
            return f"socketcand:{self.transport.host}:{self.transport.port}:{self.bus_spec.channel}"
        return str(self.bus_spec)

    async def start(self) -> None:
        for motor in self.motors.motors.values():
            motor.set("torque_enable", 1)  # as the OpenCR firmware does at power-up
        await self.transport.start(self.handle_frame)
        self._task = asyncio.create_task(self._run(), name="tb3-can-sim")

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        await self.transport.close()

    def unplug(self) -> None:
        """Cable pulled: nothing sent or received; a socketcand server goes away entirely."""
        self._plugged = False
        if isinstance(self.transport, SocketcandServer):
            asyncio.get_running_loop().create_task(self.transport.close())

    def plug(self) -> None:
        self._plugged = True
        if isinstance(self.transport, SocketcandServer):
            asyncio.get_running_loop().create_task(self.transport.start())

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while True:
            for arbitration_id, data in self.step(self.clock()):
                self.transport.send(arbitration_id, data)
            deadline += self.period_s
            now = loop.time()
            if deadline < now - 1.0:  # fell far behind (suspended): do not burst
                deadline = now
            await asyncio.sleep(max(0.0, deadline - now))

    # -- sans-I/O core -------------------------------------------------------------------------
    def step(self, now: float) -> list[tuple[int, bytes]]:
        """One 20 ms cycle: drive the motors, then the frames due now (faults applied)."""
        self._drive(now)
        p = self.profile
        frames: list[tuple[int, bytes]] = []
        for name, motor in ((p.left_frame, self.motors.left), (p.right_frame, self.motors.right)):
            signals: dict[str, float] = {p.ticks_signal: motor.get("present_position")}
            if p.velocity_signal is not None:
                signals[p.velocity_signal] = round(
                    motor.get("present_velocity") * VELOCITY_UNIT_RAD_S / p.velocity_to_rad_s, 3
                )
            frames += self._damage(self.codec.encode(name, signals))
        if self._cycle % self.slow_every == 0:
            if p.status_frame and self.codec.has(p.status_frame):
                frames.append(self.codec.encode(p.status_frame, self._status(now)))
                self._command_error = False
            if self.ground_truth and p.ground_truth_frame:
                frames.append(self.codec.encode(p.ground_truth_frame, self._truth()))
        self._cycle += 1
        if self.silent or not self._plugged:
            return []
        return frames

    def handle_frame(self, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> None:
        """A frame from the bus: commands obeyed, anything malformed counted and dropped."""
        if not self._plugged:
            return
        try:
            frame = self.codec.decode(arbitration_id, data, is_extended_id)
        except CanProtocolError:
            self.rejected_frames += 1
            self._command_error = True
            return
        if frame is None:
            return
        now = self.clock()
        self.received[frame.name] = self.received.get(frame.name, 0) + 1
        p = self.profile
        if frame.name == p.heartbeat_frame:
            self._last_heartbeat = now
        elif frame.name == p.command_frame:
            self._last_command = now
            self._command = (
                float(frame.signals[p.linear_signal]),
                float(frame.signals[p.angular_signal]),
            )
        elif frame.name == p.torque_frame:
            self._torque = bool(frame.signals[p.torque_signal])
            for motor in self.motors.motors.values():
                motor.set("torque_enable", int(self._torque))
                if not self._torque:
                    motor.velocity_raw = 0.0

    @property
    def watchdog_tripped(self) -> bool:
        now = self.clock()
        return self._last_heartbeat is None or now - self._last_heartbeat > WATCHDOG_S

    def status(self) -> dict[str, Any]:
        return {
            "spec": self.spec,
            "frames_sent": self._frames_sent,
            "received": dict(self.received),
            "rejected_frames": self.rejected_frames,
            "watchdog_tripped": self.watchdog_tripped,
            "codec": self.codec.counters.as_dict(),
        }

    # -- internals -------------------------------------------------------------------------------
    def _drive(self, now: float) -> None:
        v, w = self._command
        stale = self._last_command is None or now - self._last_command > WATCHDOG_S
        if self.watchdog_tripped or stale or not self._torque:
            v, w = 0.0, 0.0
        # the OpenCR firmware's clamps and units (firmware_sim.opencr_sim)
        v = max(-self.model.firmware_max_linear_m_s, min(self.model.firmware_max_linear_m_s, v))
        w = max(
            -self.model.firmware_max_angular_rad_s, min(self.model.firmware_max_angular_rad_s, w)
        )
        goal = wheel_goal_velocities(v, w, self.model.wheel_separation_m)
        if goal != self._goal:  # written on change only, so an OpenCR beside us can drive too
            self.motors.left.set("goal_velocity", goal[0])
            self.motors.right.set("goal_velocity", goal[1])
            self._goal = goal
        self.motors.update(now)

    def _damage(self, frame: tuple[int, bytes]) -> list[tuple[int, bytes]]:
        self._frames_sent += 1
        n, f = self._frames_sent, self.faults
        arbitration_id, data = frame
        if f.drop_every and n % f.drop_every == 0:
            return []
        if f.corrupt_every and n % f.corrupt_every == 0:
            data = bytes([data[0] ^ 0x01]) + data[1:]
        if f.bad_dlc_every and n % f.bad_dlc_every == 0:
            data = data[:-1]
        if f.repeat_every and n % f.repeat_every == 0:
            return [(arbitration_id, data), (arbitration_id, data)]
        return [(arbitration_id, data)]

    def _status(self, now: float) -> dict[str, float]:
        voltage = self.motors.supply_voltage()
        return {
            "TorqueEnabled": int(all(m.torque_enabled for m in self.motors.motors.values())),
            "HeartbeatTimeout": int(self.watchdog_tripped),
            "CommandError": int(self._command_error),
            "MotorFault": 0,
            "BatteryVoltage": round(voltage, 2),
            "BatteryPercentage": round(max(0.0, min(100.0, Battery.percentage(voltage)))),
            "RejectedFrames": self.rejected_frames % 256,
            "Uptime": int(now - self._boot) % 256,
        }

    def _truth(self) -> dict[str, float]:
        x, y, yaw = self.robot.pose
        lim = 16.38  # the frame's range: int16 in 0.5 mm steps
        return {"X": max(-lim, min(lim, x)), "Y": max(-lim, min(lim, y)), "Yaw": yaw}
