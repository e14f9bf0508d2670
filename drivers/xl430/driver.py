"""The TurtleBot3 wheel motors driven directly, through a U2D2 (docs/protocols/xl430.md).

Left motor ID 1, right motor ID 2, both XL430-W250 (Burger) or XM430-W210 (Waffle), in
velocity mode. The right wheel's sign lives in the motor, not in software: TurtleBot3's
setup tool sets the right motor's Drive Mode bit 0 (reverse), which inverts Goal Velocity
*and* Present Position/Velocity, so a positive value means "forward" on both wheels, as
the OpenCR firmware assumes (no sign flip). This driver checks that setup on every
connection and, with ``configure=True`` (default), applies it as the setup tool does
(torque off, Operating Mode 1, Drive Mode reverse bit on the right motor only, written
only when different since these are EEPROM items). With ``configure=False`` it leaves the
motors as they are and corrects the sign in software from the Drive Mode it reads.

The cycle (every ``period_s``, 20 Hz by default):
- Sync Read 128..135 (Present Velocity + Present Position) from IDs 1 and 2;
- Sync Write Goal Velocity (104, 4 bytes) for both wheels, from the shared
  VelocityCommand (clamped, 0.5 s deadman): wheel m/s = v ∓ w·L/2, → rad/s → 0.229 rpm
  units, truncated toward zero and clamped to each motor's Velocity Limit (44).
Sync Write gets no reply, so it is sent every cycle: a lost packet costs one period.
Addresses come from the motor's control table (drivers/xl430/control_table.py). The driver is
*ready* for velocity commands once the first sample of a session has been read.
"""

from __future__ import annotations

import asyncio
import math
import struct
from dataclasses import dataclass
from typing import Any, Unpack

from drivers.dynamixel.errors import DynamixelError, ProtocolError
from drivers.odometry import unwrap_int32
from drivers.samples import EncoderSample, OdometrySample
from drivers.tb3_models import MODELS, TB3Model
from drivers.wheels.dynamixel import DynamixelClientAPI, DynamixelOptions, DynamixelWheelSource
from drivers.wheels.supervised import next_deadline
from drivers.xl430.control_table import (
    DRIVE_MODE_REVERSE,
    LEFT_ID,
    OPERATING_MODE_VELOCITY,
    RIGHT_ID,
    TICKS_PER_REV,
    VELOCITY_UNIT_RAD_S,
    XL430_ITEMS,
    XL430_MODEL_NUMBER,
    XM430_MODEL_NUMBER,
    items_for_model,
)

__all__ = ["MotorSetupError", "WrongMotorError", "XL430Driver", "XL430Sample", "wheel_goal_raw"]

PERIOD_S = 0.05
# the items the cycle uses sit at the same addresses on the XL430 and the XM430
_GOAL_VELOCITY = XL430_ITEMS["goal_velocity"]
_TORQUE_ENABLE = XL430_ITEMS["torque_enable"]
_PRESENT_START = XL430_ITEMS["present_velocity"].address  # Present Velocity, Present Position
_PRESENT_LENGTH = XL430_ITEMS["present_position"].end - _PRESENT_START


class WrongMotorError(DynamixelError):
    """A motor ID answers with a model that is not a TurtleBot3 wheel motor (fatal)."""


class MotorSetupError(DynamixelError):
    """A motor refused its velocity-mode setup (e.g. EEPROM write with torque on)."""


@dataclass(frozen=True, slots=True)
class XL430Sample:
    """One cycle: the encoders (ticks cumulative, rad/s) and the odometry they give."""

    stamp: float
    encoders: EncoderSample
    odometry: OdometrySample


def wheel_goal_raw(v: float, w: float, model: TB3Model, limit_raw: int) -> tuple[int, int]:
    """Goal Velocity units (0.229 rpm) of the left and right wheel for body (v, w).

    As the OpenCR firmware computes it (docs/protocols/opencr.md §5): left = v − w·L/2,
    right = v + w·L/2 (m/s),
    ÷ r → rad/s → units, truncated toward zero. A wheel faster than ``limit_raw`` (the
    motor's Velocity Limit, beyond which it refuses the goal) slows both wheels by the same
    factor, so the robot keeps the commanded curvature instead of swerving.
    """
    half = w * model.wheel_separation_m / 2
    speeds = [
        (v - half) / model.wheel_radius_m / VELOCITY_UNIT_RAD_S,
        (v + half) / model.wheel_radius_m / VELOCITY_UNIT_RAD_S,
    ]
    fastest = max(abs(s) for s in speeds)
    if fastest > limit_raw:
        speeds = [s * limit_raw / fastest for s in speeds]
    left, right = (max(-limit_raw, min(limit_raw, int(s))) for s in speeds)
    return left, right


class XL430Driver(DynamixelWheelSource[XL430Sample]):
    """Two wheel motors on one bus as a wheel source (same interface as OpenCRDriver)."""

    fatal_errors = (WrongMotorError,)

    def __init__(
        self,
        path: str,
        *,
        configure: bool = True,
        period_s: float = PERIOD_S,
        **options: Unpack[DynamixelOptions[XL430Sample]],
    ) -> None:
        super().__init__(path, **options)
        self.configure = configure
        self._period_s = period_s
        self._signs = (1, 1)  # software sign per wheel (only when Drive Mode is not as set up)
        self._limit_raw = 0
        self._raw: tuple[int, int] | None = None
        self._ticks = (0, 0)
        self.motor_model_number: int | None = None
        self.goal_writes = 0

    async def set_torque(self, on: bool) -> None:
        client = self._client
        if client is None or not self.connected:
            raise DynamixelError(f"{self.path}: motors not connected ({self._last_error})")
        for id in (LEFT_ID, RIGHT_ID):
            await client.write(id, _TORQUE_ENABLE.address, _TORQUE_ENABLE.encode(int(on)))

    def _ready(self) -> bool:
        return self.latest is not None

    # -- setup --------------------------------------------------------------------------------
    async def _connected(self, client: DynamixelClientAPI) -> None:
        models = {}
        for id in (LEFT_ID, RIGHT_ID):
            info = await client.ping(id)
            models[id] = int(info.model_number)
            if models[id] not in (XL430_MODEL_NUMBER, XM430_MODEL_NUMBER):
                raise WrongMotorError(
                    f"{self.path}: ID {id} is model {models[id]}, not a TurtleBot3 wheel motor "
                    f"(XL430-W250 = {XL430_MODEL_NUMBER}, XM430-W210 = {XM430_MODEL_NUMBER})"
                )
        if models[LEFT_ID] != models[RIGHT_ID]:
            raise WrongMotorError(f"{self.path}: the wheel motors differ: {models}")
        self.motor_model_number = models[LEFT_ID]
        if not self._model_override:
            self.model = MODELS[
                "burger" if self.motor_model_number == XL430_MODEL_NUMBER else "waffle"
            ]
        self._model_known()
        await self._setup_motors(client)

    async def _setup_motors(self, client: DynamixelClientAPI) -> None:
        """Velocity mode, right motor reversed (FW-SETUP), torque on; read the speed limit."""
        items = items_for_model(self.motor_model_number or XL430_MODEL_NUMBER)
        drive_mode, mode, torque = (
            items["drive_mode"],
            items["operating_mode"],
            items["torque_enable"],
        )
        limits = []
        signs = []
        for id, reverse in ((LEFT_ID, False), (RIGHT_ID, True)):
            state = await client.read(
                id, drive_mode.address, 2
            )  # drive mode (10), operating mode (11)
            want_drive = (state[0] & ~DRIVE_MODE_REVERSE) | (DRIVE_MODE_REVERSE if reverse else 0)
            if self.configure and (state[0] != want_drive or state[1] != OPERATING_MODE_VELOCITY):
                # EEPROM needs torque off (docs/protocols/xl430.md §6)
                await client.write(id, torque.address, b"\x00")
                await client.write(id, drive_mode.address, bytes((want_drive,)))
                await client.write(id, mode.address, bytes((OPERATING_MODE_VELOCITY,)))
                state = await client.read(id, drive_mode.address, 2)
            if state[1] != OPERATING_MODE_VELOCITY:
                raise MotorSetupError(
                    f"{self.path}: motor {id} is in operating mode {state[1]}, not velocity (1)"
                    + ("" if self.configure else "; use configure=True to set it up")
                )
            reversed_now = bool(state[0] & DRIVE_MODE_REVERSE)
            signs.append(1 if reversed_now == reverse else -1)
            limit = items["velocity_limit"]
            limits.append(int(limit.decode(await client.read(id, limit.address, limit.size))))
        self._signs = (signs[0], signs[1])
        self._limit_raw = min(limits)
        for id in (LEFT_ID, RIGHT_ID):
            await client.write(id, torque.address, b"\x01")

    # -- cycle --------------------------------------------------------------------------------
    async def _session(self, client: DynamixelClientAPI) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time()
        while not self._stopping.is_set():
            self._clear_wake()
            now = loop.time()
            await self._send_goal(client)
            if now >= deadline:
                await self._read_cycle(client)
                deadline = next_deadline(deadline, self._period_s, now)
            self._watch()
            await self._wait(deadline - loop.time())

    async def _on_stop(self, client: DynamixelClientAPI) -> None:
        self._command.stop()
        await self._send_goal(client)

    async def _send_goal(self, client: DynamixelClientAPI) -> None:
        assert self.model is not None
        left, right = wheel_goal_raw(*self._command.current(), self.model, self._limit_raw)
        data = {
            LEFT_ID: struct.pack("<i", left * self._signs[0]),
            RIGHT_ID: struct.pack("<i", right * self._signs[1]),
        }
        ok, _ = await self._call(
            client.sync_write(_GOAL_VELOCITY.address, _GOAL_VELOCITY.size, data), alive=False
        )
        self.goal_writes += ok

    async def _read_cycle(self, client: DynamixelClientAPI) -> None:
        ok, replies = await self._call(
            client.sync_read(_PRESENT_START, _PRESENT_LENGTH, (LEFT_ID, RIGHT_ID))
        )
        if not ok or replies is None:
            return
        stamp = self._clock()
        try:
            values = [struct.unpack("<ii", replies[id]) for id in (LEFT_ID, RIGHT_ID)]
        except (KeyError, struct.error):
            self.counters.protocol_errors += 1
            self._note_error(ProtocolError(f"sync read reply of the wrong shape: {replies!r}"))
            return
        (vel_l, pos_l), (vel_r, pos_r) = values
        sl, sr = self._signs
        raw = (pos_l * sl, pos_r * sr)
        self._ticks = self._advance_ticks(raw, stamp)
        self._raw = raw
        encoders = EncoderSample(
            stamp,
            self._ticks[0],
            self._ticks[1],
            vel_l * sl * VELOCITY_UNIT_RAD_S,
            vel_r * sr * VELOCITY_UNIT_RAD_S,
        )
        assert self._odometry is not None
        self._publish(XL430Sample(stamp, encoders, self._odometry.update(encoders)))

    def _advance_ticks(self, raw: tuple[int, int], stamp: float) -> tuple[int, int]:
        """Cumulative ticks, int32 wrap-around unwrapped.

        A motor that rebooted while the link was down restarts its position count; a jump
        larger than the wheels could turn in the elapsed time (at 1.5 × the Velocity Limit,
        plus one revolution) is taken as such a restart and not integrated.
        """
        if self._raw is None:
            return raw
        last = self.latest.stamp if self.latest is not None else stamp
        max_rad = 1.5 * self._limit_raw * VELOCITY_UNIT_RAD_S * max(0.0, stamp - last)
        max_ticks = max_rad / (2 * math.pi) * TICKS_PER_REV + TICKS_PER_REV
        deltas = [unwrap_int32(prev, now) - prev for prev, now in zip(self._raw, raw, strict=True)]
        if any(abs(d) > max_ticks for d in deltas):
            self.counters.protocol_errors += 1
            self._note_error(ProtocolError(f"encoder jump {deltas} ticks: motor restarted?"))
            return self._ticks
        return (self._ticks[0] + deltas[0], self._ticks[1] + deltas[1])

    def _status_extra(self) -> dict[str, Any]:
        return {
            "motor_model_number": self.motor_model_number,
            "velocity_limit_raw": self._limit_raw,
            "software_signs": self._signs,
            "goal_writes": self.goal_writes,
        }
