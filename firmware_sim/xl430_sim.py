"""The TurtleBot3 wheel motors (XL430-W250 / XM430-W210) as DYNAMIXEL devices, byte for byte.

Unlike the OpenCR's library slave, a real DYNAMIXEL motor checks what it is told
(docs/protocols/xl430.md §6): a Write must cover whole items of its control table, read-only
items and reserved bytes refuse it (ERR 7), EEPROM (0..63) is locked while torque is on
(ERR 7), values out of range get ERR 4 and a Goal Velocity beyond the Velocity Limit
ERR 6; a refused Write changes nothing. It answers Ping, Read, Write, Reg Write, Action,
Reboot, Factory Reset, and on the bus Sync Read/Write, Fast Sync Read and Bulk Read/Write;
broadcast instructions run silently except the reads and ping (docs/protocols/dynamixel.md
§7); the Status Return Level (68) decides what else is answered.

Motion (velocity mode, docs/protocols/xl430.md §4): with torque on, the shaft turns at Goal Velocity
(0.229 rpm units), ramped by Profile Acceleration when it is non-zero; with torque off,
or in any other mode (not emulated), it stands still. Drive Mode bit 0 reverses both the
command and the reported position/velocity. :class:`WheelMotors` mounts the pair on the
robot as TurtleBot3 does — left ID 1, right ID 2 mirrored and set to reverse mode, so a
positive goal drives both wheels forward — and turns the shared SimRobot's wheels.

Layers: :class:`XL430Sim` (one motor, sans-I/O), :class:`MotorBus` (the packets of a
multi-drop bus), :class:`MotorBusPort` (a byte-level port onto the bus, e.g. the OpenCR's
internal Serial3) and :class:`MotorBusSim` (the bus on a PTY, as a U2D2 exposes it).
Indirect addressing is not emulated: its bytes are plain storage.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from drivers.dynamixel.protocol import (
    BROADCAST_ID,
    RESET_EXCEPT_ID,
    RESET_EXCEPT_ID_BAUD,
    Instruction,
    Packet,
    encode_fast_sync_read_status,
    encode_status,
)
from drivers.opencr.control_table import ControlItem
from drivers.xl430.control_table import (
    BAUD_RATES,
    DRIVE_MODE_REVERSE,
    EEPROM_END,
    LEFT_ID,
    OPERATING_MODE_VELOCITY,
    RIGHT_ID,
    TICKS_PER_REV,
    VELOCITY_UNIT_RAD_S,
    VELOCITY_UNIT_RPM,
    XL430_DEFAULTS,
    XL430_ITEMS,
    XM430_DEFAULTS,
    XM430_ITEMS,
    XM430_MODEL_NUMBER,
)
from firmware_sim.dxl_slave import (
    ERR_ACCESS,
    ERR_DATA_LENGTH,
    ERR_DATA_LIMIT,
    ERR_DATA_RANGE,
    ERR_INSTRUCTION,
    FaultSpec,
    PacketStream,
    Periodic,
    ReplyFaults,
)
from firmware_sim.pty import PtyDevice
from firmware_sim.robot import SimRobot

__all__ = [
    "TURTLEBOT3_VELOCITY_LIMIT",
    "MotorBus",
    "MotorBusPort",
    "MotorBusSim",
    "WheelMotors",
    "XL430Sim",
]

# Firmware version reported by the emulated motors: recent X430 firmware (>= 45 has Fast
# Sync Read, docs/protocols/dynamixel.md §9). The version in shipped TurtleBot3 motors is
# UNCONFIRMED.
FIRMWARE_VERSION = 46
# Profile Acceleration unit 214.577 rev/min² in Goal Velocity units (0.229 rpm) per second.
_ACCEL_UNIT = 214.577 / 60 / VELOCITY_UNIT_RPM
_XL430_MODES = (1, 3, 4, 16)  # velocity, position, extended position, PWM (xl430.md §4)
_XM430_MODES = (0, 1, 3, 4, 5, 16)  # + current, current-based position (UNCONFIRMED, xl430.md §4)
_INT32 = 1 << 32
TURTLEBOT3_VELOCITY_LIMIT = 337  # see WheelMotors
_FORMATS = {"u8": "B", "i8": "b", "bool": "B", "u16": "H", "i16": "h", "u32": "I", "i32": "i"}


_READ_ONLY_INSTRUCTIONS = frozenset(
    (
        Instruction.PING,
        Instruction.READ,
        Instruction.SYNC_READ,
        Instruction.FAST_SYNC_READ,
        Instruction.BULK_READ,
        Instruction.FAST_BULK_READ,
    )
)


def _wrap_i32(value: int) -> int:
    return (value + (1 << 31)) % _INT32 - (1 << 31)


class XL430Sim:
    """One XL430-W250 (or XM430-W210) motor: its control table, rules and shaft state.

    Starts as TurtleBot3's setup tool leaves a wheel motor (FW-SETUP): the given ID, baud
    code 3 (1 Mbps), velocity mode, torque off. ``velocity_raw`` is the shaft's speed in
    Goal Velocity units, in the motor's reported frame (after Drive Mode reversal).
    """

    def __init__(
        self,
        id: int = LEFT_ID,
        *,
        model_number: int = XL430_DEFAULTS["model_number"],
        drive_mode: int = 0,
        operating_mode: int = OPERATING_MODE_VELOCITY,
        baud_rate: int = 3,
        firmware_version: int = FIRMWARE_VERSION,
    ) -> None:
        xm = model_number == XM430_MODEL_NUMBER
        self.items: dict[str, ControlItem] = XM430_ITEMS if xm else XL430_ITEMS
        self._defaults = dict(XM430_DEFAULTS if xm else XL430_DEFAULTS)
        self._defaults.update(firmware_version=firmware_version)
        self._modes = _XM430_MODES if xm else _XL430_MODES
        self.size = max(item.end for item in self.items.values())
        self._owner: list[ControlItem | None] = [None] * self.size
        for item in self.items.values():
            for a in range(item.address, item.end):
                self._owner[a] = item
        # Precompiled little-endian layouts: the 20 ms refresh touches a dozen items.
        self._layout = {
            n: (i.address, struct.Struct("<" + _FORMATS[i.type])) for n, i in self.items.items()
        }
        self.memory = bytearray(self.size)
        self._load_defaults(keep=())
        for name, value in (
            ("id", id),
            ("baud_rate", baud_rate),
            ("drive_mode", drive_mode),
            ("operating_mode", operating_mode),
        ):
            self.set(name, value)
        self.velocity_raw = 0.0
        self._registered: tuple[int, bytes] | None = None

    # -- typed access (the emulator's own side, no checks) -----------------------------------
    def get(self, name: str) -> int:
        address, layout = self._layout[name]
        return int(layout.unpack_from(self.memory, address)[0])

    def set(self, name: str, value: int) -> None:
        """Store a raw value (struct.error if it does not fit the item's type)."""
        address, layout = self._layout[name]
        layout.pack_into(self.memory, address, value)

    @property
    def id(self) -> int:
        return self.memory[self.items["id"].address]

    @property
    def torque_enabled(self) -> bool:
        return self.get("torque_enable") == 1

    @property
    def direction(self) -> int:
        """-1 with Drive Mode bit 0 (reverse) set, else +1."""
        return -1 if self.get("drive_mode") & DRIVE_MODE_REVERSE else 1

    def _load_defaults(self, keep: Iterable[str]) -> None:
        kept = {name: self.get(name) for name in keep}
        self.memory[:] = bytes(self.size)
        for name, value in {**self._defaults, **kept}.items():
            if name in self.items:
                self.set(name, value)

    # -- the wire's view ---------------------------------------------------------------------
    def read(self, address: int, length: int) -> tuple[int, bytes]:
        """(error, data): raw bytes of any span inside the table, ERR 7 past its end."""
        if address + length > self.size:
            return ERR_ACCESS, b""
        return 0, bytes(self.memory[address : address + length])

    def write(self, address: int, data: bytes, *, apply: bool = True) -> int:
        """Check a Write as the motor does; apply it only if all of it is accepted."""
        end = address + len(data)
        if not data or end > self.size:
            return ERR_ACCESS
        items: list[ControlItem] = []
        for a in range(address, end):
            item = self._owner[a]
            if item is None:
                return ERR_ACCESS  # reserved byte
            if not items or items[-1] is not item:
                items.append(item)
        for item in items:
            if item.address < address or item.end > end:
                return ERR_DATA_LENGTH
            if item.access != "RW":
                return ERR_ACCESS
            if item.address < EEPROM_END and self.torque_enabled:
                return ERR_ACCESS
            error = self._check_value(
                item, item.decode(data[item.address - address : item.end - address])
            )
            if error:
                return error
        if apply:
            old_mode = self.get("operating_mode")
            self.memory[address:end] = data
            if self.get("operating_mode") != old_mode:
                # docs/protocols/xl430.md §4: a mode change resets the profile and Goal PWM.
                self.set("profile_acceleration", 0)
                self.set("profile_velocity", 0)
                self.set("goal_pwm", self.get("pwm_limit"))
        return 0

    def _check_value(self, item: ControlItem, value: object) -> int:
        if not isinstance(value, int):
            return 0
        name = item.name
        if name == "goal_velocity":
            return ERR_DATA_LIMIT if abs(value) > self.get("velocity_limit") else 0
        valid = {
            "id": lambda v: 0 <= v <= 252,
            "baud_rate": lambda v: v in BAUD_RATES,
            "operating_mode": lambda v: v in self._modes,
            "drive_mode": lambda v: v & ~0x0D == 0,
            "torque_enable": lambda v: v in (0, 1),
            "status_return_level": lambda v: 0 <= v <= 2,
            "return_delay_time": lambda v: v <= 254,
            "velocity_limit": lambda v: 0 <= v <= 1023,
            "profile_acceleration": lambda v: 0 <= v <= 32767,
            "profile_velocity": lambda v: 0 <= v <= 32767,
        }.get(name)
        return ERR_DATA_RANGE if valid is not None and not valid(value) else 0

    def handle(self, packet: Packet) -> bytes | None:
        """Answer a packet addressed to this motor (or broadcast): the reply bytes or None."""
        inst, params = packet.instruction, packet.params
        error, data = 0, b""
        if inst == Instruction.PING:
            return encode_status(self.id, 0, self.read(0, 2)[1] + self.read(6, 1)[1])
        if inst == Instruction.READ and len(params) == 4:
            error, data = self.read(_u16(params, 0), _u16(params, 2))
        elif inst == Instruction.WRITE and len(params) > 2:
            error = self.write(_u16(params, 0), params[2:])
        elif inst == Instruction.REG_WRITE and len(params) > 2:
            error = self.write(_u16(params, 0), params[2:], apply=False)
            if not error:
                self._registered = (_u16(params, 0), params[2:])
                self.set("registered_instruction", 1)
        elif inst == Instruction.ACTION and self._registered is not None:
            error = self.write(*self._registered)
            self._registered = None
            self.set("registered_instruction", 0)
        elif inst == Instruction.REBOOT:
            self._reboot()
        elif inst == Instruction.FACTORY_RESET and len(params) == 1:
            if self.torque_enabled:
                error = ERR_ACCESS
            else:
                keep = {RESET_EXCEPT_ID: ("id",), RESET_EXCEPT_ID_BAUD: ("id", "baud_rate")}
                self._load_defaults(keep.get(params[0], ()))
        else:
            error = ERR_INSTRUCTION
        if packet.id == BROADCAST_ID or not self._answers(inst):
            return None
        return encode_status(self.id, error, data)

    def _answers(self, inst: int) -> bool:
        # Status Return Level (docs/protocols/dynamixel.md §7): 0 ping only, 1 + reads, 2 all.
        level = self.get("status_return_level")
        reads = (
            Instruction.READ,
            Instruction.SYNC_READ,
            Instruction.BULK_READ,
            Instruction.FAST_SYNC_READ,
        )
        return level >= 2 or (level == 1 and inst in reads)

    def answers_reads(self) -> bool:
        return self.get("status_return_level") >= 1

    def _reboot(self) -> None:
        """Power cycle: RAM (64 and up) back to defaults, EEPROM kept, shaft stopped."""
        eeprom = bytes(self.memory[:EEPROM_END])
        self._load_defaults(keep=())
        self.memory[:EEPROM_END] = eeprom
        self.velocity_raw = 0.0
        self._registered = None

    # -- motion ------------------------------------------------------------------------------
    def advance(self, dt: float) -> None:
        """Move ``velocity_raw`` toward the goal over ``dt`` seconds (velocity mode only)."""
        if not self.torque_enabled or self.get("operating_mode") != OPERATING_MODE_VELOCITY:
            self.velocity_raw = 0.0
            return
        goal = float(self.get("goal_velocity"))
        accel = self.get("profile_acceleration")
        if accel == 0:
            self.velocity_raw = goal  # a zero profile means "as fast as possible"
            return
        step = accel * _ACCEL_UNIT * max(dt, 0.0)
        self.velocity_raw += max(-step, min(step, goal - self.velocity_raw))

    def refresh(
        self, position_ticks: int, velocity_raw: int, tick_ms: int, supply_v: float
    ) -> None:
        """Update the read-only state items from the shaft (reported frame)."""
        limit = max(self.get("velocity_limit"), 1)
        moving = abs(velocity_raw) > self.get("moving_threshold")
        # A small friction load while turning (0.1 % units); the real load is UNCONFIRMED.
        load = (
            int(math.copysign(50 + 100 * min(abs(velocity_raw) / limit, 1.0), velocity_raw))
            if moving
            else 0
        )
        self.set("present_position", _wrap_i32(position_ticks + self.get("homing_offset")))
        self.set("present_velocity", _wrap_i32(velocity_raw))
        self.set("present_current" if "present_current" in self.items else "present_load", load)
        self.set("present_pwm", max(-885, min(885, int(885 * velocity_raw / limit))))
        self.set("velocity_trajectory", _wrap_i32(round(self.velocity_raw)))
        self.set("position_trajectory", self.get("present_position"))
        self.set("moving", int(moving))
        self.set("realtime_tick", tick_ms % 32768)
        self.set("present_input_voltage", max(0, min(0xFFFF, round(supply_v * 10))))
        self.set("present_temperature", 30)


def _u16(data: bytes, offset: int) -> int:
    return data[offset] | (data[offset + 1] << 8)


class WheelMotors:
    """The left (ID 1) and right (ID 2, mirrored, reverse mode) motors on one SimRobot.

    ``update(now)`` ramps each shaft, hands the wheel speeds to the robot, integrates it to
    ``now`` and refreshes each motor's present position (4096 ticks/rev from the robot's
    actual wheel angle, noise included, int32 wrapping) and present velocity.
    """

    def __init__(
        self,
        robot: SimRobot,
        *,
        seed: int = 0,
        supply_voltage: Callable[[], float] | None = None,
    ) -> None:
        self.robot = robot
        number = robot.model.motor_model_number
        self.left = XL430Sim(LEFT_ID, model_number=number)
        self.right = XL430Sim(RIGHT_ID, model_number=number, drive_mode=DRIVE_MODE_REVERSE)
        self.motors: dict[int, XL430Sim] = {LEFT_ID: self.left, RIGHT_ID: self.right}
        for motor in self.motors.values():
            # The OpenCR firmware clamps its goals to ±337 (LIMIT_X_MAX_VELOCITY) and so presumes
            # motors that accept them; at the factory Velocity Limit (XL430 265, XM430 330) a
            # full-speed goal would be refused. What real TurtleBot3 motors hold is UNCONFIRMED.
            motor.set("velocity_limit", TURTLEBOT3_VELOCITY_LIMIT)
        # Mirrored mounting: the right shaft turns the other way for forward motion.
        self._mount = {LEFT_ID: 1, RIGHT_ID: -1}
        # A motor powers up at whatever absolute angle its shaft is in (seeded).
        offsets = np.random.default_rng([seed, 0x430]).integers(0, TICKS_PER_REV, size=2)
        self._offset = {LEFT_ID: int(offsets[0]), RIGHT_ID: int(offsets[1])}
        self.supply_voltage = supply_voltage or (lambda: 12.0)
        self._t = robot.clock()
        self._boot = self._t
        self.update(self._t, changed=True)

    def update(self, now: float | None = None, *, changed: bool = False) -> None:
        """Bring motors and robot to ``now``; ``changed``: a command arrived at ``now``."""
        now = self.robot.clock() if now is None else now
        if now <= self._t and not changed:
            return  # already up to date
        dt, self._t = max(0.0, now - self._t), max(self._t, now)
        for motor in self.motors.values():
            motor.advance(dt)
        left, right = (
            self._sign(i) * m.velocity_raw * VELOCITY_UNIT_RAD_S for i, m in self.motors.items()
        )
        self.robot.set_wheel_velocity(left, right, now)
        self.robot.advance(now)
        tick_ms = int((now - self._boot) * 1000)
        supply = self.supply_voltage()
        for k, (i, motor) in enumerate(self.motors.items()):
            s = self._sign(i)
            angle = self.robot.wheel_angle_rad[k]
            ticks = self._offset[i] + round(s * angle * TICKS_PER_REV / (2 * math.pi))
            velocity = round(s * self.robot.wheel_velocity_rad_s[k] / VELOCITY_UNIT_RAD_S)
            motor.refresh(ticks, velocity, tick_ms, supply)

    def _sign(self, id: int) -> int:
        """Wheel-forward sign of a motor's reported frame: mounting × drive mode."""
        return self._mount[id] * self.motors[id].direction


class MotorBus:
    """A multi-drop DYNAMIXEL bus with the wheel motors on it: packets in, replies out."""

    def __init__(self, motors: WheelMotors) -> None:
        self.wheels = motors
        self.motors = motors.motors

    def handle(self, packet: Packet, now: float | None = None) -> list[bytes]:
        if packet.is_status:
            return []
        now = self.wheels.robot.clock() if now is None else now
        self.wheels.update(now)  # reads see the state of this instant
        replies = self._dispatch(packet)
        if packet.instruction not in _READ_ONLY_INSTRUCTIONS:
            self.wheels.update(now, changed=True)  # a new goal or torque applies from now
        return replies

    def _by_id(self) -> list[XL430Sim]:
        return sorted(self.motors.values(), key=lambda m: m.id)

    def _find(self, id: int) -> XL430Sim | None:
        return next((m for m in self.motors.values() if m.id == id), None)

    def _dispatch(self, packet: Packet) -> list[bytes]:
        inst, p = packet.instruction, packet.params
        if packet.id != BROADCAST_ID:
            m = self._find(packet.id)
            reply = m.handle(packet) if m is not None else None
            return [reply] if reply is not None else []
        if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ) and len(p) >= 5:
            address, length = _u16(p, 0), _u16(p, 2)
            found = [(m, m.read(address, length)) for id in p[4:] if (m := self._find(id))]
            found = [(m, r) for m, r in found if m.answers_reads()]
            if inst == Instruction.SYNC_READ:
                return [encode_status(m.id, err, data) for m, (err, data) in found]
            # LEN is 16 bits (docs/protocols/dynamixel.md §1): a span no reply can carry is ignored
            if not found or 1 + len(found) * (length + 4) > 0xFFFF:
                return []
            blocks = [(m.id, err, data.ljust(length, b"\x00")) for m, (err, data) in found]
            return [encode_fast_sync_read_status(blocks)]
        if inst == Instruction.BULK_READ:
            out = []
            for k in range(0, len(p) - len(p) % 5, 5):
                m = self._find(p[k])
                if m is not None and m.answers_reads():
                    out.append(encode_status(m.id, *m.read(_u16(p, k + 1), _u16(p, k + 3))))
            return out
        if inst == Instruction.SYNC_WRITE and len(p) > 4:
            address, length = _u16(p, 0), _u16(p, 2)
            for k in range(4, len(p) - length, length + 1):
                if (m := self._find(p[k])) is not None:
                    m.write(address, p[k + 1 : k + 1 + length])
            return []
        if inst == Instruction.BULK_WRITE:
            k = 0
            while k + 5 <= len(p):
                length = _u16(p, k + 3)
                if (m := self._find(p[k])) is not None and k + 5 + length <= len(p):
                    m.write(_u16(p, k + 1), p[k + 5 : k + 5 + length])
                k += 5 + length
            return []
        if inst == Instruction.PING:
            # Every motor answers a broadcast ping, in ID order (dynamixel.md §7).
            return [
                encode_status(m.id, 0, m.read(0, 2)[1] + m.read(6, 1)[1]) for m in self._by_id()
            ]
        for m in self._by_id():
            m.handle(packet)  # other broadcasts run silently (dynamixel.md §7)
        return []


class MotorBusPort:
    """A byte-level port onto a :class:`MotorBus`: wire bytes in, decoded replies out.

    The OpenCR talks to its motors through one of these (its Serial3 at 1 Mbps,
    docs/protocols/opencr.md §5), so
    its commands travel as real Protocol 2.0 packets through the shared codec.
    """

    def __init__(self, bus: MotorBus) -> None:
        self.bus = bus
        self._rx = PacketStream()
        self._tx = PacketStream()

    def transact(self, request: bytes, now: float | None = None) -> list[Packet]:
        replies: list[bytes] = []
        for packet in self._tx.feed(request, 0.0):
            replies += self.bus.handle(packet, now)
        return self._rx.feed(b"".join(replies), 0.0)


class MotorBusSim:
    """The wheel motors on a PTY (``--motors-link``), as a U2D2 exposes IDs 1 and 2.

    Replies go out as soon as a packet is parsed; every 20 ms the motors are brought up
    to date so that profile ramps and the robot move even when nobody asks.
    """

    def __init__(
        self,
        motors: WheelMotors,
        link_path: str | Path,
        *,
        faults: FaultSpec | None = None,
        seed: int = 0,
        period_s: float = 0.020,
    ) -> None:
        self.bus = MotorBus(motors)
        self.stream = PacketStream()
        self.faults = ReplyFaults(faults, seed)
        self.device = PtyDevice(link_path, self._on_data)
        self._clock = motors.robot.clock
        self.ticker = Periodic(period_s, motors.update)

    @property
    def link_path(self) -> Path:
        return self.device.link_path

    def feed(self, data: bytes, now: float | None = None) -> bytes:
        """Sans-I/O entry: received bytes -> the bytes put on the wire in reply."""
        now = self._clock() if now is None else now
        replies: list[bytes] = []
        for packet in self.stream.feed(data, time.monotonic()):
            replies += self.bus.handle(packet, now)
        return self.faults.apply(replies)

    def _on_data(self, data: bytes) -> None:
        out = self.feed(data)
        if out:
            self.device.write(out)

    def start(self) -> None:
        """Open the PTY and start the 20 ms update (call from the running event loop)."""
        self.device.open()
        self.ticker.start()

    def close(self) -> None:
        self.ticker.stop()
        self.device.close()

    def unplug(self) -> None:
        """The U2D2 pulled out: the link vanishes, the motors keep their state."""
        self.device.unplug()
        self.stream.reset()

    def plug(self) -> None:
        self.device.plug()
