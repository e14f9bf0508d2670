"""LDS-01 (HLS-LFCD2): the packet codec (``codec``), the revolution assembler (``assembler``),
both without I/O, and the asyncio driver (``driver``; imported only when asked for, so the
emulator and the offline tools that use the codec do not load the serial transport)."""

from typing import TYPE_CHECKING, Any

from drivers.lds01.assembler import RESYNC_GAP_S, AssemblerCounters, LDS01Assembler
from drivers.lds01.codec import (
    BAUDRATE,
    CMD_START,
    CMD_STOP,
    INDEX_BASE,
    NOMINAL_RPM,
    PACKET_SIZE,
    PACKETS_PER_REVOLUTION,
    RANGE_MAX_M,
    RANGE_MIN_M,
    READINGS_PER_PACKET,
    READINGS_PER_REVOLUTION,
    SYNC,
    WIRE_TIME_S,
    ChecksumMode,
    LDS01Codec,
    LDS01Counters,
    LDS01Packet,
    checksum_a,
    encode_packet,
    reading_angle_deg,
)

if TYPE_CHECKING:
    from drivers.lds01.driver import LDS01Driver

__all__ = [
    "BAUDRATE",
    "CMD_START",
    "CMD_STOP",
    "INDEX_BASE",
    "NOMINAL_RPM",
    "PACKETS_PER_REVOLUTION",
    "PACKET_SIZE",
    "RANGE_MAX_M",
    "RANGE_MIN_M",
    "READINGS_PER_PACKET",
    "READINGS_PER_REVOLUTION",
    "RESYNC_GAP_S",
    "SYNC",
    "WIRE_TIME_S",
    "AssemblerCounters",
    "ChecksumMode",
    "LDS01Assembler",
    "LDS01Codec",
    "LDS01Counters",
    "LDS01Driver",
    "LDS01Packet",
    "checksum_a",
    "encode_packet",
    "reading_angle_deg",
]


def __getattr__(name: str) -> Any:
    if name == "LDS01Driver":
        from drivers.lds01.driver import LDS01Driver

        return LDS01Driver
    raise AttributeError(f"module 'drivers.lds01' has no attribute {name!r}")
