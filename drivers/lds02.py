"""LDS-02 (LDROBOT LD08): sans-I/O frame codec, revolution assembler and asyncio driver.

Facts from docs/protocols/lds.md §5–§8 (every §N below is a section of that page). The sensor
only transmits (115200 baud, no commands): 47-byte
frames of 12 points, about 6 revolutions per second, clockwise. The driver turns them into
the points and the 360-beam :class:`~drivers.scan.Scan` the ROBOTIS ld08 driver would give.
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.byte_stream import ByteStreamCodec
from drivers.lidar_link import ScanCallback, SerialLidarDriver
from drivers.scan import Scan, ScanPoints

__all__ = [
    "BAUDRATE",
    "FRAME_SIZE",
    "LDS02Assembler",
    "LDS02Codec",
    "LDS02Counters",
    "LDS02Driver",
    "LDS02Frame",
    "crc8",
    "encode_frame",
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
    return np.array(_point_angles(start_angle, end_angle))


def _point_angles(start_angle: int, end_angle: int) -> list[float]:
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


@dataclass(slots=True)
class LDS02AssemblerCounters:
    revolutions: int = 0
    missing_points: int = 0  # estimated from angle gaps larger than the point spacing
    partial_revolutions: int = 0  # leading partial revolutions dropped after a (re)start


class LDS02Assembler:
    """Frames (with arrival times) → :class:`Scan` revolutions with their raw points.

    A revolution ends where the raw angle jumps back by more than 350° (§8), or when
    more than a revolution's time passed between frames, or once it holds a second of
    samples (MAX_POINTS: a sensor whose angle never wraps, e.g. a stalled one that keeps
    sending speed-0 frames, must not grow it without bound). The first revolution after a
    (re)start is dropped unless it starts within the first frame's span of 0°.

    Binning (the ld08 LaserScan rules on a regular grid): beam b covers ROS angles within
    ±0.5° of b degrees; the nearest point wins a shared beam (and brings its intensity);
    a beam with no point is NaN; one whose only points had distance 0 is 0.0 (no return —
    the ld08 driver drops those points, so it would publish NaN there).

    Timing: points are sampled at 2.3 kHz and a frame leaves the sensor after its last
    point, taking WIRE_TIME_S on the line; the earliest per-frame estimate of the first
    point's time is kept, and point times follow from the angles and the speed.
    """

    START_WINDOW_DEG = 12.0  # one frame spans ~10.3° at 6 Hz
    MAX_POINTS = int(SAMPLE_RATE_HZ)  # 1 s of samples: any revolution at >= 1 Hz has fewer

    def __init__(self, *, frame_id: str = "base_scan") -> None:
        self.frame_id = frame_id
        self.counters = LDS02AssemblerCounters()
        self._angles: list[float] = []  # raw device angles (deg) of the revolution so far
        self._dist: list[int] = []
        self._conf: list[int] = []
        self._times: list[float] = []
        self._speeds: list[int] = []
        self._last: tuple[float, float] | None = None  # raw angle, arrival time
        self._fresh = True
        self._leading_partial = False

    def reset(self) -> None:
        for part in (self._angles, self._dist, self._conf, self._times, self._speeds):
            part.clear()
        self._last = None
        self._fresh = True

    def add(self, frame: LDS02Frame, t: float) -> list[Scan]:
        """Add a frame that arrived at epoch time ``t``; return the revolutions it completed."""
        # plain Python per frame (12 points): numpy's per-call cost would dominate here
        out: list[Scan] = []
        a = _point_angles(frame.start_angle, frame.end_angle)
        last_point_t = t - WIRE_TIME_S
        times = [
            last_point_t - (POINTS_PER_FRAME - 1 - i) / SAMPLE_RATE_HZ
            for i in range(POINTS_PER_FRAME)
        ]
        speed = frame.speed if frame.speed > 0 else 360.0 * 6
        prev = a[0]
        if self._last is not None:
            prev = self._last[0]
            gap_deg = (a[0] - prev) % 360.0
            if self._angles and t - self._last[1] > gap_deg / speed + 360.0 / speed:
                out += self._close()
        lo = 0
        for i, angle in enumerate(a):
            if angle - prev < -350.0:  # the angle jumped back: a revolution ended (§8)
                if i > lo:
                    self._append(frame, a, times, lo, i)
                out += self._close()
                lo = i
            prev = angle
        self._append(frame, a, times, lo, POINTS_PER_FRAME)
        self._last = (a[-1], t)
        if len(self._angles) >= self.MAX_POINTS:
            out += self._close()
        return out

    def flush(self) -> list[Scan]:
        out = self._close() if self._angles else []
        self.reset()
        return out

    def _append(
        self, frame: LDS02Frame, a: list[float], times: list[float], lo: int, hi: int
    ) -> None:
        if self._fresh:
            self._fresh = False
            self._leading_partial = a[lo] > self.START_WINDOW_DEG
        self._angles += a[lo:hi]
        self._dist += frame.distances_mm[lo:hi]
        self._conf += frame.confidences[lo:hi]
        self._times += times[lo:hi]
        self._speeds.append(frame.speed)

    def _close(self) -> list[Scan]:
        if not self._angles:
            return []
        raw = np.array(self._angles)
        dist = np.array(self._dist, dtype=np.float64)
        conf = np.array(self._conf, dtype=np.float32)
        times = np.array(self._times)
        speed = float(np.mean(self._speeds))
        for part in (self._angles, self._dist, self._conf, self._times, self._speeds):
            part.clear()
        if self._leading_partial:
            self._leading_partial = False
            self.counters.partial_revolutions += 1
            return []
        if speed <= 0:
            speed = SAMPLE_RATE_HZ  # 1°/sample: a guess that keeps the arithmetic finite
        self.counters.revolutions += 1
        self.counters.missing_points += self._count_missing(raw, speed)
        return [self._build(raw, dist, conf, times, speed)]

    @staticmethod
    def _count_missing(raw: np.ndarray, speed: float) -> int:
        spacing = speed / SAMPLE_RATE_HZ
        inner = np.maximum(np.rint(np.diff(raw) / spacing) - 1, 0).sum()
        lead = math.floor(raw[0] / spacing)  # points that would fit in [0°, first)
        tail = max(math.ceil((360.0 - raw[-1]) / spacing) - 1, 0)  # ... in (last, 360°)
        return int(inner) + lead + tail

    def _build(
        self, raw: np.ndarray, dist: np.ndarray, conf: np.ndarray, times: np.ndarray, speed: float
    ) -> Scan:
        elapsed = (raw - raw[0]) / speed  # raw angles increase through a revolution
        stamp = float(np.min(times - elapsed))
        angle_deg, range_mm = to_rotation_centre(raw, dist)
        points = ScanPoints(
            angles=np.radians(angle_deg),
            ranges=range_mm / 1000.0,
            intensities=conf,
            stamps=stamp + elapsed,
        )
        beams = np.rint(angle_deg).astype(np.int64) % 360
        ranges = np.full(360, np.nan, dtype=np.float32)
        intensities = np.full(360, np.nan, dtype=np.float32)
        zero = range_mm == 0
        ranges[beams[zero]] = 0.0
        intensities[beams[zero]] = 0.0
        hit = np.flatnonzero(~zero)
        # nearest point per beam: sort by (beam, range) and keep each beam's first
        order = hit[np.lexsort((range_mm[hit], beams[hit]))]
        keep = order[np.r_[True, beams[order][1:] != beams[order][:-1]]] if len(order) else order
        ranges[beams[keep]] = range_mm[keep] / 1000.0
        intensities[beams[keep]] = conf[keep]
        return Scan.from_revolution(
            stamp=stamp,
            rpm=speed / 6.0,
            ranges=ranges,
            intensities=intensities,
            angle_min=0.0,
            angle_increment=2 * math.pi / 360,
            range_min=RANGE_MIN_M,
            range_max=RANGE_MAX_M,
            frame_id=self.frame_id,
            points=points,
            first_beam=int(beams[0]),
        )


class LDS02Driver(SerialLidarDriver):
    """Asyncio LDS-02 driver: ``await run()`` until ``await stop()``; scans go to ``on_scan``.

    The LD08 takes no commands, so a stalled stream is only reported (``stalls`` in
    :meth:`status`); a vanished port is reopened with backoff.
    """

    codec: LDS02Codec
    assembler: LDS02Assembler

    def __init__(
        self,
        path: str,
        *,
        baudrate: int = BAUDRATE,
        on_scan: ScanCallback | None = None,
        frame_id: str = "base_scan",
        clock: Callable[[], float] = time.time,
        stall_timeout_s: float = 1.0,
        backoff_s: tuple[float, float] = (0.1, 2.0),
    ) -> None:
        super().__init__(
            path,
            codec=LDS02Codec(),
            assembler=LDS02Assembler(frame_id=frame_id),
            baudrate=baudrate,
            on_scan=on_scan,
            clock=clock,
            stall_timeout_s=stall_timeout_s,
            backoff_s=backoff_s,
        )

    def _protocol_status(self) -> dict[str, object]:
        c, a = self.codec.counters, self.assembler.counters
        return {
            "frames": c.frames,
            "crc_errors": c.crc_errors,
            "implausible_frames": c.implausible_frames,
            "garbage_bytes": c.garbage_bytes,
            "overflows": c.overflows,
            "missing_points": a.missing_points,
            "partial_revolutions": a.partial_revolutions,
        }
