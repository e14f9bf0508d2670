"""LDS-02 (LDROBOT LD08) frame codec, point angles and the ld08 transform; no I/O.

Facts from docs/protocols/lds.md §5–§8 (every §N below is a section of that page). The sensor
only transmits (115200 baud, no commands): 47-byte
frames of 12 points, about 6 revolutions per second, clockwise.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from drivers.byte_stream import ByteStreamCodec

__all__ = [
    "BAUDRATE",
    "CRC8_TABLE",
    "FRAME_SIZE",
    "HEADER",
    "LD08_OFFSET_X_MM",
    "LD08_OFFSET_Y_MM",
    "LD08_SLOPE",
    "LDS02Codec",
    "LDS02Counters",
    "LDS02Frame",
    "POINTS_PER_FRAME",
    "RANGE_MAX_M",
    "RANGE_MIN_M",
    "SAMPLE_RATE_HZ",
    "VER_LEN",
    "VER_LEN_ALT",
    "WIRE_TIME_S",
    "crc8",
    "encode_frame",
    "point_angles",
    "point_angles_deg",
    "to_rotation_centre",
]

BAUDRATE = 115200
HEADER = 0x54
VER_LEN = 0x2C  # low 5 bits: 12 points (§6)
VER_LEN_ALT = VER_LEN | (0x07 << 5)  # 0xEC, also accepted by the ld08 parser
POINTS_PER_FRAME = 12
FRAME_SIZE = 47
SAMPLE_RATE_HZ = 2300.0  # §5: sampling fixed at 2.3 kHz
RANGE_MIN_M = 0.16  # §5 specification
RANGE_MAX_M = 8.0
WIRE_TIME_S = FRAME_SIZE * 10 / BAUDRATE  # 8N1, 4.08 ms a frame
# §8: the ld08 transform from the measuring optics to the centre of rotation (mm)
LD08_OFFSET_X_MM = 5.9
LD08_OFFSET_Y_MM = -20.14
LD08_SLOPE = 0.11923
_LD08_PI = 3.14159  # the ld08 driver converts the shift to degrees with this value, not math.pi

_LAYOUT = struct.Struct("<BBHH" + "HB" * POINTS_PER_FRAME + "HHB")


def _crc8_table(poly: int = 0x4D) -> tuple[int, ...]:
    """MSB-first CRC-8 table, no reflection (§7): it starts 0x00, 0x4D, 0x9A, 0xD7, 0x79."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE = _crc8_table()


def crc8(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-8 of §7 (poly 0x4D, init 0, no final XOR); crc8(b"123456789") == 0xC3."""
    table = CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc


def point_angles_deg(start_angle: int, end_angle: int) -> np.ndarray:
    """(12,) raw device angles of a frame's points, degrees clockwise, as the ld08 driver does.

    §8: step = ((end + 36000 - start) % 36000) // 11 / 100 — the division by 11 is an
    integer one, made before the division by 100 — and point i is start + i·step, wrapped
    at 360. (The ld08 LaserScan path uses start + 11·step for the last point too; only its
    per-frame copy overwrites it with the end angle, so the scan never sees that.)
    """
    return np.array(point_angles(start_angle, end_angle))


def point_angles(start_angle: int, end_angle: int) -> list[float]:
    """:func:`point_angles_deg` as a plain list (per frame, numpy's call cost would dominate)."""
    diff = (end_angle + 36000 - start_angle) % 36000
    step = (diff // (POINTS_PER_FRAME - 1)) / 100.0
    start = start_angle / 100.0
    angles = [start + i * step for i in range(POINTS_PER_FRAME)]
    return [a - 360.0 if a >= 360.0 else a for a in angles]


def to_rotation_centre(
    raw_angle_deg: np.ndarray, distance_mm: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The ld08 transform (§8): raw (angle clockwise, distance) → (ROS angle deg, range mm).

    The optics measure along a line offset from the centre of rotation: the point lies at
    x = d + 5.9, y = 0.11923·d - 20.14 (mm) in the rotating frame. The result is mirrored
    to counter-clockwise angles, 360 - a + atan(y/x), wrapped into [0, 360). Distance 0
    (no return) stays 0 at angle 360 - a.
    """
    a = np.asarray(raw_angle_deg, dtype=np.float64)
    d = np.asarray(distance_mm, dtype=np.float64)
    x = d + LD08_OFFSET_X_MM
    y = d * LD08_SLOPE + LD08_OFFSET_Y_MM
    hit = d > 0
    shift = np.where(hit, np.arctan(y / x) * 180.0 / _LD08_PI, 0.0)
    angle = np.mod(360.0 - a + shift, 360.0)
    return angle, np.where(hit, np.hypot(x, y), 0.0)


def _check_fields(values: tuple[int, ...], limit: int, what: str) -> tuple[int, ...]:
    if type(values) is not tuple:  # the decoder hands over tuples of ints: keep that path cheap
        values = tuple(map(int, values))
    if len(values) != POINTS_PER_FRAME:
        raise ValueError(f"{what}: need {POINTS_PER_FRAME} values, got {len(values)}")
    if min(values) < 0 or max(values) > limit:
        raise ValueError(f"{what}: values must be within 0..{limit}: {values}")
    return values


@dataclass(frozen=True, slots=True)
class LDS02Frame:
    """One 47-byte frame (§6), packed little-endian::

    0     1       2-3     4-5          6+3i       8+3i        42-43      44-45   46
    0x54  0x2C    speed   start_angle  distance   confidence  end_angle  time    CRC8
                  deg/s   0.01 deg     mm u16     u8          0.01 deg   ms      (§7)
                                       (i = 0..11)
    """

    speed: int  # degrees per second
    start_angle: int  # 0.01°
    distances_mm: tuple[int, ...]
    confidences: tuple[int, ...]
    end_angle: int  # 0.01°
    timestamp_ms: int
    ver_len: int = VER_LEN

    def __post_init__(self) -> None:
        for name in ("speed", "start_angle", "end_angle", "timestamp_ms"):
            if not 0 <= getattr(self, name) <= 0xFFFF:
                raise ValueError(f"{name} must fit in u16, got {getattr(self, name)}")
        if self.ver_len not in (VER_LEN, VER_LEN_ALT):
            raise ValueError(f"ver_len must be 0x2C or 0xEC, got 0x{self.ver_len:02X}")
        object.__setattr__(
            self, "distances_mm", _check_fields(self.distances_mm, 0xFFFF, "distances_mm")
        )
        object.__setattr__(
            self, "confidences", _check_fields(self.confidences, 0xFF, "confidences")
        )

    def encode(self) -> bytes:
        return encode_frame(
            self.speed,
            self.start_angle,
            self.distances_mm,
            self.confidences,
            self.end_angle,
            self.timestamp_ms,
            self.ver_len,
        )

    def point_angles_deg(self) -> np.ndarray:
        return point_angles_deg(self.start_angle, self.end_angle)

    @property
    def plausible(self) -> bool:
        """The ld08 sanity check (§8): the frame spans no more than 1.5× what 12 samples
        at this speed cover. Its angle arithmetic is integer degrees."""
        span = (self.end_angle // 100 - self.start_angle // 100 + 360) % 360
        return span <= self.speed * POINTS_PER_FRAME / SAMPLE_RATE_HZ * 1.5

    def __repr__(self) -> str:
        return (
            f"LDS02Frame(speed={self.speed}°/s, start={self.start_angle / 100:.2f}°, "
            f"end={self.end_angle / 100:.2f}°, t={self.timestamp_ms} ms, "
            f"distances_mm={list(self.distances_mm)}, bytes={self.encode().hex(' ')})"
        )


def encode_frame(
    speed: int,
    start_angle: int,
    distances_mm: tuple[int, ...] | list[int],
    confidences: tuple[int, ...] | list[int],
    end_angle: int,
    timestamp_ms: int,
    ver_len: int = VER_LEN,
) -> bytes:
    """Wire bytes of one frame, CRC-8 appended."""
    points: list[int] = []
    for d, c in zip(
        _check_fields(tuple(distances_mm), 0xFFFF, "distances_mm"),
        _check_fields(tuple(confidences), 0xFF, "confidences"),
        strict=True,
    ):
        points += (d, c)
    body = _LAYOUT.pack(HEADER, ver_len, speed, start_angle, *points, end_angle, timestamp_ms, 0)[
        :-1
    ]
    return body + bytes((crc8(body),))


@dataclass(slots=True)
class LDS02Counters:
    frames: int = 0  # accepted
    crc_errors: int = 0
    implausible_frames: int = 0  # rejected by the sanity check (§8)
    garbage_bytes: int = 0  # skipped while searching for a header
    overflows: int = 0  # bytes discarded because the input buffer was full


class LDS02Codec(ByteStreamCodec[LDS02Frame]):
    """Sans-I/O frame decoder: ``feed(bytes)``, then ``next()`` until it returns None.

    As the ld08 parser (§8): search for 0x54 followed by 0x2C or 0xEC; on a CRC mismatch
    skip those two header bytes and search again (a real frame may start inside); a frame
    with a good CRC but an implausible angle span is consumed and counted.
    """

    def __init__(self, max_buffer: int = 1 << 16) -> None:
        super().__init__(max(max_buffer, FRAME_SIZE))
        self.counters: LDS02Counters = LDS02Counters()

    def next(self) -> LDS02Frame | None:
        buf, c = self._buf, self.counters
        while True:
            if not self._seek(HEADER):
                return None
            if len(buf) < 2:
                return None
            if buf[1] not in (VER_LEN, VER_LEN_ALT):
                c.garbage_bytes += 1
                del buf[:1]
                continue
            if len(buf) < FRAME_SIZE:
                return None
            if crc8(memoryview(buf)[: FRAME_SIZE - 1]) != buf[FRAME_SIZE - 1]:
                c.crc_errors += 1
                c.garbage_bytes += 2
                del buf[:2]
                continue
            v = _LAYOUT.unpack_from(buf)
            del buf[:FRAME_SIZE]
            frame = LDS02Frame(
                speed=v[2],
                start_angle=v[3],
                distances_mm=v[4:28:2],
                confidences=v[5:28:2],
                end_angle=v[28],
                timestamp_ms=v[29],
                ver_len=v[1],
            )
            if not frame.plausible:
                c.implausible_frames += 1
                continue
            c.frames += 1
            return frame
