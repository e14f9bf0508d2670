"""LDS-02 (LDROBOT LD08): the frame codec (``codec``), the revolution assembler (``assembler``),
both without I/O, and the asyncio driver (``driver``; imported only when asked for, so the
emulator and the offline tools that use the codec do not load the serial transport)."""

from typing import TYPE_CHECKING, Any

from drivers.lds02.assembler import TIMESTAMP_MODULUS_MS, LDS02Assembler, LDS02AssemblerCounters
from drivers.lds02.codec import (
    BAUDRATE,
    CRC8_TABLE,
    FRAME_SIZE,
    HEADER,
    LD08_OFFSET_X_MM,
    LD08_OFFSET_Y_MM,
    LD08_SLOPE,
    POINTS_PER_FRAME,
    RANGE_MAX_M,
    RANGE_MIN_M,
    SAMPLE_RATE_HZ,
    VER_LEN,
    VER_LEN_ALT,
    WIRE_TIME_S,
    LDS02Codec,
    LDS02Counters,
    LDS02Frame,
    crc8,
    encode_frame,
    point_angles,
    point_angles_deg,
    to_rotation_centre,
)

if TYPE_CHECKING:
    from drivers.lds02.driver import LDS02Driver

__all__ = [
    "BAUDRATE",
    "CRC8_TABLE",
    "FRAME_SIZE",
    "HEADER",
    "LD08_OFFSET_X_MM",
    "LD08_OFFSET_Y_MM",
    "LD08_SLOPE",
    "POINTS_PER_FRAME",
    "RANGE_MAX_M",
    "RANGE_MIN_M",
    "SAMPLE_RATE_HZ",
    "TIMESTAMP_MODULUS_MS",
    "VER_LEN",
    "VER_LEN_ALT",
    "WIRE_TIME_S",
    "LDS02Assembler",
    "LDS02AssemblerCounters",
    "LDS02Codec",
    "LDS02Counters",
    "LDS02Driver",
    "LDS02Frame",
    "crc8",
    "encode_frame",
    "point_angles",
    "point_angles_deg",
    "to_rotation_centre",
]


def __getattr__(name: str) -> Any:
    if name == "LDS02Driver":
        from drivers.lds02.driver import LDS02Driver

        return LDS02Driver
    raise AttributeError(f"module 'drivers.lds02' has no attribute {name!r}")
