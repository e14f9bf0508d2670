"""LDS-01 (HLS-LFCD2) packet codec: bytes ↔ :class:`LDS01Packet`, no I/O.

Facts from docs/protocols/lds.md §1–§4 (every §N below is a section of that page). The
sensor streams 42-byte packets at 230400 baud once it has
received ``'b'`` (units built after Oct 2017 stream at power-up); ``'e'`` stops it.
Sixty packets make one clockwise revolution of 360 one-degree readings.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

from drivers.byte_stream import ByteStreamCodec

__all__ = [
    "BAUDRATE",
    "CMD_START",
    "CMD_STOP",
    "ChecksumMode",
    "LDS01Codec",
    "LDS01Counters",
    "LDS01Packet",
    "NOMINAL_RPM",
    "PACKETS_PER_REVOLUTION",
    "PACKET_SIZE",
    "RANGE_MAX_M",
    "RANGE_MIN_M",
    "READINGS_PER_PACKET",
    "READINGS_PER_REVOLUTION",
    "SYNC",
    "WIRE_TIME_S",
    "checksum_a",
    "encode_packet",
    "reading_angle_deg",
]

BAUDRATE = 230400
CMD_START = b"b"  # §1: starts the motor and the stream
CMD_STOP = b"e"  # §1: stops it
SYNC = 0xFA
INDEX_BASE = 0xA0  # packet n of a revolution carries index 0xA0 + n (§2)
PACKETS_PER_REVOLUTION = 60
READINGS_PER_PACKET = 6
READINGS_PER_REVOLUTION = PACKETS_PER_REVOLUTION * READINGS_PER_PACKET
PACKET_SIZE = 42
RANGE_MIN_M = 0.12  # §3 LaserScan fields
RANGE_MAX_M = 3.5
NOMINAL_RPM = 300.0  # §1: 300 ± 10 rpm
WIRE_TIME_S = PACKET_SIZE * 10 / BAUDRATE  # 8N1: 10 bit times per byte, 1.82 ms a packet

# sync, index, speed, then (intensity, range, reserved) x 6, then the two checksum bytes
_LAYOUT = struct.Struct("<BBH" + "HHH" * READINGS_PER_PACKET + "BB")

ChecksumMode = Literal["strict", "count", "off"]
_MODES = ("strict", "count", "off")


def checksum_a(head: bytes | bytearray) -> int:
    """Checksum variant (a) of §4 (UNCONFIRMED): (0xFF - sum of bytes 0..39) & 0xFF.

    The sensor is said to send it in both byte 40 and byte 41.
    """
    return (0xFF - sum(head[:40])) & 0xFF


def reading_angle_deg(k: int) -> int:
    """ROS angle (degrees, counter-clockwise) of reading k of a revolution: 359 - k (§3)."""
    return READINGS_PER_REVOLUTION - 1 - k


def _u16s(values: tuple[int, ...], what: str) -> tuple[int, ...]:
    if type(values) is not tuple:  # the decoder hands over tuples of ints: keep that path cheap
        values = tuple(map(int, values))
    if len(values) != READINGS_PER_PACKET:
        raise ValueError(f"{what}: need {READINGS_PER_PACKET} values, got {len(values)}")
    if min(values) < 0 or max(values) > 0xFFFF:
        raise ValueError(f"{what}: values must fit in u16: {values}")
    return values


@dataclass(frozen=True, slots=True)
class LDS01Packet:
    """One 42-byte packet (§2), little-endian::

        0      1      2-3     4+6j       6+6j      8+6j       40    41
        0xFA   0xA0+n speed   intensity  range_mm  reserved   chk   chk     (j = 0..5)
               n=0..59 0.1rpm u16        u16       u16        (a)   (a)

    ``checksum`` holds the two received checksum bytes; ``checksum_ok`` whether they match
    variant (a).
    """

    index: int  # n = 0..59, the packet's place in the revolution
    speed: int  # 0.1 rpm
    intensities: tuple[int, ...]
    ranges_mm: tuple[int, ...]
    reserved: tuple[int, ...] = (0,) * READINGS_PER_PACKET
    checksum: tuple[int, int] | None = None
    checksum_ok: bool = True

    def __post_init__(self) -> None:
        if not 0 <= self.index < PACKETS_PER_REVOLUTION:
            raise ValueError(f"packet index must be 0..59, got {self.index}")
        if not 0 <= self.speed <= 0xFFFF:
            raise ValueError(f"speed must fit in u16, got {self.speed}")
        object.__setattr__(self, "intensities", _u16s(self.intensities, "intensities"))
        object.__setattr__(self, "ranges_mm", _u16s(self.ranges_mm, "ranges_mm"))
        object.__setattr__(self, "reserved", _u16s(self.reserved, "reserved"))

    @property
    def rpm(self) -> float:
        return self.speed / 10.0

    def encode(self) -> bytes:
        """Wire bytes; the checksum is variant (a) unless explicit bytes were given."""
        return encode_packet(
            self.index, self.speed, self.ranges_mm, self.intensities, self.reserved, self.checksum
        )

    def __repr__(self) -> str:
        return (
            f"LDS01Packet(index=0x{INDEX_BASE + self.index:02X}, rpm={self.rpm:.1f}, "
            f"ranges_mm={list(self.ranges_mm)}, intensities={list(self.intensities)}, "
            f"checksum_ok={self.checksum_ok}, bytes={self.encode().hex(' ')})"
        )


def encode_packet(
    index: int,
    speed: int,
    ranges_mm: tuple[int, ...] | list[int],
    intensities: tuple[int, ...] | list[int],
    reserved: tuple[int, ...] | list[int] = (0,) * READINGS_PER_PACKET,
    checksum: tuple[int, int] | None = None,
) -> bytes:
    """Build one packet (index n = 0..59, speed in 0.1 rpm), checksum variant (a) by default."""
    if not 0 <= index < PACKETS_PER_REVOLUTION:
        raise ValueError(f"packet index must be 0..59, got {index}")
    fields: list[int] = []
    for inten, rng, res in zip(
        _u16s(tuple(intensities), "intensities"),
        _u16s(tuple(ranges_mm), "ranges_mm"),
        _u16s(tuple(reserved), "reserved"),
        strict=True,
    ):
        fields += (inten, rng, res)
    head = _LAYOUT.pack(SYNC, INDEX_BASE + index, speed, *fields, 0, 0)[:40]
    c0, c1 = checksum if checksum is not None else (checksum_a(head),) * 2
    return head + bytes((c0, c1))


@dataclass(slots=True)
class LDS01Counters:
    packets: int = 0  # accepted
    checksum_errors: int = 0  # variant (a) mismatches seen in accepted or dropped packets
    dropped_packets: int = 0  # rejected for their checksum (strict mode)
    garbage_bytes: int = 0  # skipped while searching for a packet start
    overflows: int = 0  # bytes discarded because the input buffer was full


class LDS01Codec(ByteStreamCodec[LDS01Packet]):
    """Sans-I/O packet decoder: ``feed(bytes)``, then ``next()`` until it returns None.

    Framing (§3): a packet starts with 0xFA followed by an index byte 0xA0..0xDB. Since
    0xFA can also occur inside a packet, a candidate is confirmed by its checksum or, when
    that is not used, by the next packet's 0xFA right after it:

    * ``"count"`` (default): a packet whose checksum (a) matches is taken at once; one that
      does not is taken, and counted, if the next byte is 0xFA (the stream is aligned),
      else it is treated as a false start and skipped.
    * ``"strict"``: only packets whose checksum matches; the rest are dropped and counted.
    * ``"off"``: the checksum is ignored (as every ROBOTIS client does, §4); a packet is
      taken when the next byte is 0xFA. Junk right after a packet costs that packet.

    Waiting for the next 0xFA delays a packet by at most one packet period (3.3 ms).
    """

    def __init__(self, checksum: ChecksumMode = "count", max_buffer: int = 1 << 16) -> None:
        if checksum not in _MODES:
            raise ValueError(f"checksum mode must be one of {_MODES}, got {checksum!r}")
        super().__init__(max(max_buffer, PACKET_SIZE + 1))
        self.checksum: ChecksumMode = checksum
        self.counters: LDS01Counters = LDS01Counters()

    def next(self) -> LDS01Packet | None:
        """The next complete packet, or None when more bytes are needed."""
        buf, c = self._buf, self.counters
        while True:
            if not self._seek(SYNC):
                return None
            if len(buf) < 2:
                return None
            if not INDEX_BASE <= buf[1] < INDEX_BASE + PACKETS_PER_REVOLUTION:
                c.garbage_bytes += 1
                del buf[:1]
                continue
            if len(buf) < PACKET_SIZE:
                return None
            expected = checksum_a(buf)
            verdict = self._judge(buf, expected)
            if verdict is None:
                return None
            if not verdict:
                c.garbage_bytes += 1  # a false start: skip the 0xFA only, resync inside
                del buf[:1]
                continue
            v = _LAYOUT.unpack_from(buf)
            del buf[:PACKET_SIZE]
            return self._decode(v, expected)

    def _judge(self, buf: bytearray, expected: int) -> bool | None:
        """True = take the candidate at buf[0] (whose checksum (a) is ``expected``), False =
        skip it, None = need one more byte."""
        if self.checksum != "off":
            if buf[40] == expected and buf[41] == expected:
                return True
            if self.checksum == "strict":
                self.counters.checksum_errors += 1
                self.counters.dropped_packets += 1
                return False
        if len(buf) <= PACKET_SIZE:
            return None
        aligned = buf[PACKET_SIZE] == SYNC
        if aligned and self.checksum == "count":
            self.counters.checksum_errors += 1
        return aligned

    def _decode(self, v: tuple[int, ...], expected: int) -> LDS01Packet:
        self.counters.packets += 1
        # the fields of a decoded packet are in range by their struct layout: the packet is
        # built without the constructor's checks (a dataclass __init__ and __post_init__ cost
        # more than the rest of the decoding, 300 packets a second)
        packet = _new_packet(LDS01Packet)
        _set(packet, "index", v[1] - INDEX_BASE)
        _set(packet, "speed", v[2])
        _set(packet, "intensities", v[3:21:3])
        _set(packet, "ranges_mm", v[4:21:3])
        _set(packet, "reserved", v[5:21:3])
        _set(packet, "checksum", (v[21], v[22]))
        _set(packet, "checksum_ok", v[21] == expected and v[22] == expected)
        return packet


_new_packet = object.__new__
_set = object.__setattr__
