"""The OpenCR control table of the TurtleBot3 ROS 2 firmware (V221004R1, FIRMWARE_VER 5).

Typed data for docs/protocols/opencr.md §3, shared by the driver (decoding the 20 Hz block read of
10..181) and the emulator (serving reads and writes exactly as the firmware does, §2).
A bare §N in this module is a section of docs/protocols/opencr.md.
Sans-I/O: nothing here touches a port.

Every item holds its raw wire value; ``scale`` and ``unit`` say how that value maps to a
physical quantity (``physical = raw * scale``), e.g. battery_voltage raw 1180 → 11.80 V.

Memory layout (addresses, C type sizes; ``..`` = unregistered, reads 0x00)::

      0 model_number u16    2 model_information u32   6 fw u8   7 id u8   8 ..   9 protocol u8
     10 millis u32   14 debug_mode  15 connect_ros2  16 connect_manipulator  17 ..
     18 device_status i8   19 heartbeat u8   20..23 led_1..4   24..25 ..   26,27 button_1,2
     28,29 bumper_1,2   30 illumination u16   32..33 ..   34 ir u32   38 sonar f32
     42 battery_voltage u32   46 battery_percentage u32   50 sound u8   51..58 ..
     59 imu_re_calibration   60..108 IMU floats (gyro, accel, magnetic, quaternion w,x,y,z)
    112..119 ..   120..140 present current/velocity/position L,R (i32)   144..147 ..
    148 motor_connect   149 motor_torque_enable   150..170 cmd_vel (6 × i32)
    174,178 profile_acceleration L,R (u32)   182..198 ..
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

__all__ = [
    "OPENCR_FIRMWARE_VERSION",
    "OPENCR_ID",
    "OPENCR_ITEMS",
    "OPENCR_MODEL_NUMBER",
    "OPENCR_TABLE",
    "OPENCR_UNREGISTERED_GAPS",
    "READ_BLOCK_LENGTH",
    "READ_BLOCK_START",
    "VELOCITY_UNIT_RAD_S",
    "VELOCITY_UNIT_RPM",
    "ControlItem",
    "ItemValue",
    "decode_block",
    "encode_block",
    "unregistered_gaps",
]

# docs/protocols/opencr.md §1: the firmware's DYNAMIXEL slave identity.
OPENCR_ID = 200
OPENCR_MODEL_NUMBER = 0x5000
OPENCR_FIRMWARE_VERSION = 5  # the firmware's FIRMWARE_VER; the older noetic firmware reported 4

# XL430/XM430 velocity unit (docs/protocols/xl430.md §7), used by present_velocity_left/right too:
# 0.229 rpm, in rad/s as the OpenCR firmware and turtlebot3_node compute it (0.229 × 2π/60).
# The DYNAMIXEL SDK's unit table gives 0.0239691227, 0.05 % smaller; the robot's own software wins.
VELOCITY_UNIT_RPM = 0.229
VELOCITY_UNIT_RAD_S = VELOCITY_UNIT_RPM * 2 * math.pi / 60

# docs/protocols/opencr.md §4 step 4: the node reads 10..181 in one request every 50 ms.
READ_BLOCK_START = 10
READ_BLOCK_LENGTH = 172

ItemValue = int | float | bool

# C type -> (struct format, size, integer range or None)
_TYPES: dict[str, tuple[str, int, tuple[int, int] | None]] = {
    "u8": ("<B", 1, (0, 0xFF)),
    "i8": ("<b", 1, (-0x80, 0x7F)),
    "bool": ("<B", 1, (0, 1)),
    "u16": ("<H", 2, (0, 0xFFFF)),
    "i16": ("<h", 2, (-0x8000, 0x7FFF)),
    "u32": ("<I", 4, (0, 0xFFFFFFFF)),
    "i32": ("<i", 4, (-0x80000000, 0x7FFFFFFF)),
    "f32": ("<f", 4, None),
}


@dataclass(frozen=True, slots=True)
class ControlItem:
    """One registered control-table item: where it lives, its C type, and its units.

    ``access`` is the host's view ('R' or 'RW'); the OpenCR firmware itself blocks almost
    no writes (§2), the XL430 does (EEPROM while torque is on, read-only items).
    """

    name: str
    address: int
    size: int
    type: str  # 'u8', 'i8', 'bool', 'u16', 'i16', 'u32', 'i32', 'f32'
    access: str  # 'R' | 'RW'
    unit: str = ""
    scale: float = 1.0

    @classmethod
    def of(
        cls, name: str, address: int, type_: str, access: str, unit: str = "", scale: float = 1.0
    ) -> ControlItem:
        """An item whose size follows from its C type."""
        if type_ not in _TYPES:
            raise ValueError(f"{name}: unknown type {type_!r}")
        return cls(name, address, _TYPES[type_][1], type_, access, unit, scale)

    def __post_init__(self) -> None:
        if self.type not in _TYPES:
            raise ValueError(f"{self.name}: unknown type {self.type!r}")
        if _TYPES[self.type][1] != self.size:
            raise ValueError(f"{self.name}: size {self.size} does not match type {self.type}")
        if self.access not in ("R", "RW"):
            raise ValueError(f"{self.name}: access must be 'R' or 'RW', not {self.access!r}")
        if not 0 <= self.address <= 0xFFFF:
            raise ValueError(f"{self.name}: address {self.address} out of range")

    @property
    def end(self) -> int:
        """One past the item's last byte."""
        return self.address + self.size

    def encode(self, value: ItemValue) -> bytes:
        """The item's little-endian wire bytes; ValueError if ``value`` does not fit."""
        fmt, _, limits = _TYPES[self.type]
        if limits is None:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{self.name}: expected a number, got {value!r}")
            return struct.pack(fmt, float(value))
        if isinstance(value, float):
            if not value.is_integer():
                raise ValueError(f"{self.name}: {self.type} needs an integer, got {value!r}")
            value = int(value)
        if not isinstance(value, int):
            raise ValueError(f"{self.name}: expected an integer, got {value!r}")
        lo, hi = limits
        if not lo <= int(value) <= hi:
            raise ValueError(f"{self.name}: {value} outside {self.type} range {lo}..{hi}")
        return struct.pack(fmt, int(value))

    def decode(self, data: bytes) -> ItemValue:
        """The raw value from exactly ``size`` little-endian bytes."""
        if len(data) != self.size:
            raise ValueError(f"{self.name}: needs {self.size} bytes, got {len(data)}")
        fmt = _TYPES[self.type][0]
        (value,) = struct.unpack(fmt, data)
        if self.type == "bool":
            return value != 0  # the firmware stores a C bool; any non-zero byte is true
        return value  # type: ignore[no-any-return]

    def physical(self, raw: ItemValue) -> float:
        """``raw`` in the item's ``unit`` (raw × scale)."""
        return float(raw) * self.scale


_i = ControlItem.of


def _opencr_table() -> tuple[ControlItem, ...]:
    # Registration order: Dynamixel2Arduino's Slave registers its built-in items first
    # (model number, firmware version, ID, protocol version; docs/protocols/opencr.md §2), then the
    # firmware adds its own. That the firmware adds them in address order, as §3 lists
    # them, is UNCONFIRMED; only write callbacks of one Write depend on it (§2).
    items = [
        _i("model_number", 0, "u16", "R"),
        _i("firmware_version", 6, "u8", "R"),
        _i("id", 7, "u8", "R"),
        _i("protocol_version", 9, "u8", "R"),
        _i("model_information", 2, "u32", "R"),  # 1 burger, 2 waffle, 3 waffle + manipulator
        _i("millis", 10, "u32", "R", "ms"),
        _i("debug_mode", 14, "bool", "RW"),
        _i("connect_ros2", 15, "bool", "R"),
        _i("connect_manipulator", 16, "bool", "R"),
        _i("device_status", 18, "i8", "R"),  # 0 running, -1 motors not connected (FW)
        _i("heartbeat", 19, "u8", "RW"),
    ]
    items += [_i(f"led_{n}", 19 + n, "bool", "RW") for n in range(1, 5)]
    items += [
        _i("button_1", 26, "bool", "R"),
        _i("button_2", 27, "bool", "R"),
        _i("bumper_1", 28, "bool", "R"),
        _i("bumper_2", 29, "bool", "R"),
        # The firmware registers illumination as u16 (2 bytes); the node declares 4 (§3).
        _i("illumination", 30, "u16", "R"),
        _i("ir", 34, "u32", "R"),
        _i("sonar", 38, "f32", "R", "cm"),
        _i("battery_voltage", 42, "u32", "R", "V", 0.01),
        _i("battery_percentage", 46, "u32", "R", "%", 0.01),
        _i("sound", 50, "u8", "RW"),
        _i("imu_re_calibration", 59, "bool", "RW"),
    ]
    for base, group, unit in (
        (60, "angular_velocity", "rad/s"),
        (72, "linear_acceleration", "m/s^2"),
        (84, "magnetic", ""),  # ADC × 15e-8, unit UNCONFIRMED (§8)
    ):
        items += [
            _i(f"imu_{group}_{axis}", base + 4 * k, "f32", "R", unit)
            for k, axis in enumerate("xyz")
        ]
    items += [_i(f"imu_orientation_{c}", 96 + 4 * k, "f32", "R") for k, c in enumerate("wxyz")]
    for base, group, unit, scale in (
        (120, "present_current", "", 1.0),  # XM430: 2.69 mA units; XL430: load, 0.1 %
        (128, "present_velocity", "rpm", VELOCITY_UNIT_RPM),
        (136, "present_position", "tick", 1.0),
    ):
        items += [
            _i(f"{group}_{side}", base + 4 * k, "i32", "R", unit, scale)
            for k, side in enumerate(("left", "right"))
        ]
    items += [
        _i("motor_connect", 148, "bool", "R"),
        _i("motor_torque_enable", 149, "bool", "RW"),
    ]
    for base, group, unit in ((150, "linear", "m/s"), (162, "angular", "rad/s")):
        items += [
            _i(f"cmd_velocity_{group}_{axis}", base + 4 * k, "i32", "RW", unit, 0.01)
            for k, axis in enumerate("xyz")
        ]
    items += [
        _i("profile_acceleration_left", 174, "u32", "RW", "rev/min^2", 214.577),
        _i("profile_acceleration_right", 178, "u32", "RW", "rev/min^2", 214.577),
    ]
    return tuple(items)


OPENCR_TABLE: tuple[ControlItem, ...] = _opencr_table()
OPENCR_ITEMS: dict[str, ControlItem] = {item.name: item for item in OPENCR_TABLE}

# docs/protocols/opencr.md §3: bytes nothing is registered at, inclusive ranges (they read 0x00).
# 199 and up are unregistered too on the builds without the OpenManipulator.
OPENCR_UNREGISTERED_GAPS: tuple[tuple[int, int], ...] = (
    (8, 8),
    (17, 17),
    (24, 25),
    (32, 33),
    (51, 58),
    (112, 119),
    (144, 147),
    (182, 198),
)


def unregistered_gaps(table: Iterable[ControlItem], end: int) -> tuple[tuple[int, int], ...]:
    """Inclusive address ranges in [0, end) that no item of ``table`` covers."""
    covered = bytearray(end)
    for item in table:
        for a in range(item.address, min(item.end, end)):
            covered[a] = 1
    gaps: list[tuple[int, int]] = []
    start: int | None = None
    for a in range(end + 1):
        free = a < end and not covered[a]
        if free and start is None:
            start = a
        elif not free and start is not None:
            gaps.append((start, a - 1))
            start = None
    return tuple(gaps)


def decode_block(
    start: int, data: bytes, table: Iterable[ControlItem] = OPENCR_TABLE
) -> dict[str, ItemValue]:
    """Every item lying wholly inside ``data`` read from ``start``, by name.

    Partly covered items are left out, as the firmware leaves them out of a read (§2).
    """
    end = start + len(data)
    return {
        item.name: item.decode(data[item.address - start : item.end - start])
        for item in table
        if start <= item.address and item.end <= end
    }


def encode_block(
    start: int,
    length: int,
    values: Mapping[str, ItemValue],
    table: Mapping[str, ControlItem] = OPENCR_ITEMS,
) -> bytes:
    """``length`` bytes from ``start``: zero-filled, with each named item's encoded value.

    ValueError if a named item is unknown or not wholly inside the span.
    """
    out = bytearray(length)
    for name, value in values.items():
        item = table.get(name)
        if item is None:
            raise ValueError(f"unknown control item {name!r}")
        if item.address < start or item.end > start + length:
            raise ValueError(f"{name} ({item.address}..{item.end - 1}) not inside the span")
        out[item.address - start : item.end - start] = item.encode(value)
    return bytes(out)
