"""Asyncio driver for wheel encoders on a CAN bus: a wheel source like the OpenCR driver.

It opens a python-can bus from a spec string (drivers/can/bus.py) and lets python-can's own
``can.Notifier`` hand every received frame to the event loop. Frames are checked and decoded
through the profile's DBC (drivers/can/profile.py); the encoder frames go to the sans-I/O
:class:`~drivers.can.assembler.EncoderAssembler` (pairing, unwrapping, reboot detection),
whose pairs are integrated into odometry (drivers/odometry.py). The session sends the velocity
command (every 20 ms, clamped, 0.5 s deadman: drivers/velocity.py) and a heartbeat (100 ms).

The life of the connection is the one every wheel source has (drivers/wheels/supervised.py):
no encoder pair for 0.5 s → *stalled* (reported, counted; over with the next pair); silence
for 2 s, a reader error (socketcand server gone), a bus-off error frame or five failed sends
in a row → the bus is closed and opened again with backoff. Malformed frames are counted by
kind and dropped (CanCodec); an exception while handling a frame or in a user callback is
counted and logged, never fatal.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import can

from drivers.can.assembler import EncoderAssembler, EncoderPair
from drivers.can.bus import BusSpec, open_bus, parse_bus_spec, probe_tcp, run_in_thread
from drivers.can.profile import CanCodec, CanFrame, CanProfile, CanProtocolError, physical_limits
from drivers.odometry import DiffDriveOdometry
from drivers.samples import EncoderSample, OdometrySample
from drivers.tb3_models import TB3Model, model_by_name
from drivers.velocity import VelocityCommand
from drivers.wheels.supervised import SupervisedDevice, SupervisionCounters

__all__ = [
    "CAN_ERR_BUSOFF",
    "BusLostError",
    "CanDriverCounters",
    "CanRobotStatus",
    "CanWheelDriver",
    "CanWheelSample",
    "GroundTruth",
]

log = logging.getLogger(__name__)

CAN_ERR_BUSOFF = 0x040  # linux/can/error.h: error class "bus off" in an error frame's ID
MAX_SEND_FAILURES = 5  # in a row: the transmit path is gone (bus off, server gone)
NOTIFIER_POLL_S = 0.05  # the Notifier thread's recv timeout: how long its stop() may wait


class BusLostError(ConnectionError):
    """The bus failed under the session (reader error, bus off, sends failing)."""


@dataclass(frozen=True, slots=True)
class CanRobotStatus:
    """ROBOT_STATUS (0x122, 100 ms)."""

    stamp: float
    torque_enabled: bool
    heartbeat_timeout: bool
    command_error: bool
    motor_fault: bool
    battery_voltage_v: float
    battery_percentage: float
    rejected_frames: int


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """SIM_GROUND_TRUTH (emulator only): the simulated robot's true pose, world frame."""

    stamp: float
    x: float
    y: float
    yaw: float


@dataclass(frozen=True, slots=True)
class CanWheelSample:
    """One encoder pair: the encoders and the odometry they give."""

    stamp: float
    encoders: EncoderSample
    odometry: OdometrySample


@dataclass(slots=True)
class CanDriverCounters(SupervisionCounters):
    bus_off: int = 0
    error_frames: int = 0
    send_errors: int = 0
    receive_errors: int = 0  # exceptions while handling a received frame (logged)


class _Receiver(can.Listener):
    """The driver's listener on one session's Notifier: frames and reader errors, in the loop.
    Once the session is over (``active`` false) whatever its reader still hands over is dropped."""

    def __init__(self, driver: CanWheelDriver) -> None:
        self._driver = driver
        self.active = True

    def on_message_received(self, msg: can.Message) -> None:
        if not self.active:
            return
        try:
            self._driver._on_message(msg)
        except Exception:  # our bug or a user callback's: count it, keep receiving
            self._driver.counters.receive_errors += 1
            log.exception("%s: handling a CAN frame failed", self._driver.name)

    def on_error(self, exc: Exception) -> None:
        if self.active:
            self._driver._lost = exc

    def stop(self) -> None:
        pass


class CanWheelDriver(SupervisedDevice[can.BusABC]):
    """Wheel encoders and velocity commands over CAN (module docstring)."""

    lost_errors = (can.CanError, OSError)

    def __init__(
        self,
        spec: str,
        *,
        model: str = "burger",
        profile: CanProfile | None = None,
        on_odometry: Callable[[OdometrySample], None] | None = None,
        on_encoders: Callable[[EncoderSample], None] | None = None,
        on_status: Callable[[CanRobotStatus], None] | None = None,
        on_ground_truth: Callable[[GroundTruth], None] | None = None,
        clock: Callable[[], float] = time.time,
        **supervision: float,
    ) -> None:
        self.spec: BusSpec = parse_bus_spec(spec)
        if self.spec.interface not in can.VALID_INTERFACES:
            raise ValueError(f"unknown python-can interface {self.spec.interface!r} in {spec!r}")
        self.counters: CanDriverCounters
        super().__init__(str(self.spec), counters=CanDriverCounters(), **supervision)
        self.codec = CanCodec(profile)
        self.profile = p = self.codec.profile
        self.model: TB3Model = model_by_name(model)
        radius = p.wheel_radius_m or self.model.wheel_radius_m
        self._odometry = DiffDriveOdometry(
            radius, p.wheel_separation_m or self.model.wheel_separation_m, p.ticks_per_rev
        )
        self._command = VelocityCommand(
            self.model.max_linear_m_s, self.model.max_angular_rad_s, clock=clock
        )
        self.on_odometry, self.on_encoders = on_odometry, on_encoders
        self.on_status, self.on_ground_truth = on_status, on_ground_truth
        self._clock = clock
        self.command_period_s = self._period(p.command_frame, 0.02)
        self.heartbeat_period_s = self._period(p.heartbeat_frame, 0.1)
        wheel_rev_s = self.model.firmware_max_linear_m_s / radius / (2 * math.pi)
        self.assembler = EncoderAssembler(
            tick_bits=self.codec.signal_bits(p.left_frame, p.ticks_signal),
            max_ticks_per_s=wheel_rev_s * p.ticks_per_rev,
            has_uptime=self._status_has(p.uptime_signal),
            left_sign=p.left_sign,
            right_sign=p.right_sign,
        )
        self.latest: CanWheelSample | None = None
        self.robot_status: CanRobotStatus | None = None
        self.ground_truth: GroundTruth | None = None
        self._bus: can.BusABC | None = None
        self._notifier: can.Notifier | None = None
        self._receiver: _Receiver | None = None
        self._lost: Exception | None = None
        self._send_failures = 0

    def _period(self, frame: str | None, default: float) -> float:
        return self.codec.period_s(frame, default) if frame and self.codec.has(frame) else default

    def _status_has(self, signal: str | None) -> bool:
        frame = self.profile.status_frame
        if signal is None or frame is None or not self.codec.has(frame):
            return False
        return signal in {s.name for s in self.codec.message(frame).signals}

    # -- commands ------------------------------------------------------------------------------
    def set_velocity(self, v: float, w: float) -> None:
        """Command body velocity (m/s, rad/s): clamped to the model, zero 0.5 s after the last call."""
        self._command.set(v, w)

    async def set_torque(self, on: bool) -> None:
        """Wheel motor torque on/off (MOTOR_CONTROL); raises ConnectionError when the bus is down."""
        if self.profile.torque_frame is None:
            raise ValueError("this CAN profile has no torque frame")
        if not self._send(self.profile.torque_frame, {self.profile.torque_signal: int(bool(on))}):
            raise ConnectionError(f"{self.spec}: CAN bus not connected ({self._last_error})")

    # -- the supervised session ------------------------------------------------------------------
    async def _open(self) -> can.BusABC:
        if self.spec.interface == "socketcand":
            assert self.spec.host is not None and self.spec.port is not None
            if not await probe_tcp(self.spec.host, self.spec.port):
                raise ConnectionError(f"no socketcand server at {self.spec.host}:{self.spec.port}")
        try:
            return await run_in_thread(open_bus, self.spec)
        except Exception as exc:  # python-can raises CanError, OSError, ValueError ...
            raise ConnectionError(f"cannot open {self.spec}: {exc}") from exc

    async def _connected(self, bus: can.BusABC) -> None:
        self._bus, self._lost, self._send_failures = bus, None, 0
        self.codec.resync()
        self.assembler.gap()
        loop = asyncio.get_running_loop()
        self._receiver = _Receiver(self)
        self._notifier = can.Notifier(bus, [self._receiver], timeout=NOTIFIER_POLL_S, loop=loop)

    async def _session(self, bus: can.BusABC) -> None:
        loop = asyncio.get_running_loop()
        next_cmd = next_beat = loop.time()
        while not self._stopping.is_set():
            now = loop.time()
            if now >= next_cmd:
                self._send_command()
                next_cmd = max(next_cmd + self.command_period_s, now)
            if now >= next_beat and self.codec.has(self.profile.heartbeat_frame):
                assert self.profile.heartbeat_frame is not None
                self._send(self.profile.heartbeat_frame, {})
                next_beat = max(next_beat + self.heartbeat_period_s, now)
            if self._lost is not None:
                raise BusLostError(f"bus lost: {self._lost}")
            self._watch()
            await self._wait(min(next_cmd, next_beat) - loop.time())

    async def _on_stop(self, bus: can.BusABC) -> None:
        self._command.stop()
        self._send_command()

    async def _close(self, bus: can.BusABC) -> None:
        if self._receiver is not None:
            self._receiver.active = False
        notifier, self._notifier = self._notifier, None
        self._bus = None
        try:
            if notifier is not None:
                # joins its reader thread (one poll), off the loop; the bus closes after it
                await run_in_thread(notifier.stop, 10 * NOTIFIER_POLL_S)
        finally:
            bus.shutdown()

    def _on_stall(self) -> None:
        self.codec.resync()
        self.assembler.gap()

    # -- transmit ------------------------------------------------------------------------------------
    def _send_command(self) -> None:
        p = self.profile
        if p.command_frame is None:
            return
        v, w = self._command.current()
        # stay inside the DBC's declared range too (cantools encodes strictly)
        lo, hi = physical_limits(self.codec, p.command_frame, p.linear_signal)
        v = max(lo, min(hi, v))
        lo, hi = physical_limits(self.codec, p.command_frame, p.angular_signal)
        w = max(lo, min(hi, w))
        self._send(p.command_frame, {p.linear_signal: v, p.angular_signal: w})

    def _send(self, name: str, signals: dict[str, float]) -> bool:
        bus = self._bus
        if bus is None:
            return False
        arbitration_id, data = self.codec.encode(name, signals)
        msg = can.Message(
            arbitration_id=arbitration_id, data=data, is_extended_id=arbitration_id > 0x7FF
        )
        try:
            bus.send(msg, timeout=0.0)
        except (can.CanError, OSError) as exc:
            self.counters.send_errors += 1
            self._send_failures += 1
            self._note_error(f"send {name}: {exc}")
            if self._send_failures >= MAX_SEND_FAILURES and self._lost is None:
                self._lost = ConnectionError(f"{self._send_failures} sends failed in a row: {exc}")
            return False
        self._send_failures = 0
        return True

    # -- receive (on the loop, from the Notifier) ---------------------------------------------------
    def _on_message(self, msg: can.Message) -> None:
        if self._bus is None:
            return  # a frame still queued from a closed session
        if msg.is_error_frame:
            self.counters.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.counters.bus_off += 1
                self._lost = ConnectionError("bus off")
            return
        if msg.is_remote_frame:
            return
        try:
            frame = self.codec.decode(msg.arbitration_id, bytes(msg.data), msg.is_extended_id)
        except CanProtocolError as exc:
            self._note_error(str(exc))
            return
        if frame is not None:
            self._on_frame(frame, time.monotonic())

    def _on_frame(self, frame: CanFrame, t: float) -> None:
        p, s = self.profile, frame.signals
        if frame.name in (p.left_frame, p.right_frame):
            velocity = (
                float(s[p.velocity_signal]) * p.velocity_to_rad_s if p.velocity_signal else 0.0
            )
            side = 0 if frame.name == p.left_frame else 1
            pairs = self.assembler.wheel(side, frame.counter, int(s[p.ticks_signal]), velocity, t)
        elif frame.name == p.status_frame:
            uptime = s.get(p.uptime_signal) if p.uptime_signal else None
            pairs = self.assembler.status(float(uptime) if uptime is not None else None, t)
            self._on_status(frame)
        elif frame.name == p.ground_truth_frame:
            self.ground_truth = GroundTruth(
                self._clock(), float(s["X"]), float(s["Y"]), float(s["Yaw"])
            )
            self._deliver(self.on_ground_truth, self.ground_truth)
            return
        else:
            return
        for pair in pairs:
            self._emit(pair)

    def _emit(self, pair: EncoderPair) -> None:
        stamp = self._clock()
        encoders = EncoderSample(
            stamp,
            pair.left_ticks,
            pair.right_ticks,
            pair.left_velocity_rad_s,
            pair.right_velocity_rad_s,
        )
        sample = CanWheelSample(stamp, encoders, self._odometry.update(encoders))
        self.latest = sample
        self._sample_delivered()
        self._deliver(self.on_encoders, encoders)
        self._deliver(self.on_odometry, sample.odometry)

    def _on_status(self, frame: CanFrame) -> None:
        s = frame.signals
        self.robot_status = CanRobotStatus(
            self._clock(),
            bool(s.get("TorqueEnabled", 0)),
            bool(s.get("HeartbeatTimeout", 0)),
            bool(s.get("CommandError", 0)),
            bool(s.get("MotorFault", 0)),
            float(s.get("BatteryVoltage", 0.0)),
            float(s.get("BatteryPercentage", 0.0)),
            int(s.get("RejectedFrames", 0)),
        )
        self._deliver(self.on_status, self.robot_status)

    def status(self) -> dict[str, Any]:
        """Health (drivers.wheels.source.STATUS_KEYS), the bus, the frames' counters."""
        base = super().status()
        return {
            "bus": str(self.spec),
            "bus_open": self._bus is not None,
            "model": self.model.name,
            "command": self._command.current(),
            **base,
            "counters": {
                **base["counters"],
                **asdict(self.assembler.counters),
                **self.codec.counters.as_dict(),
            },
            "robot": asdict(self.robot_status) if self.robot_status else None,
        }
