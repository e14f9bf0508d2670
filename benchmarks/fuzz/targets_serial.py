"""The lidar codecs (LDS-01, LDS-02) with their revolution assemblers, and the CAN profile.

Lidar checks, after every input: the codec's buffer holds less than one packet once drained
(and never more than ``max_buffer``); every byte fed is accounted for, as a byte of a decoded
packet, a counted garbage byte, an overflow or a byte still buffered; the assembler holds a
bounded number of readings; and a good packet sent after any junk is decoded. The lidar
codecs document no error at all: they count.

CAN (``can-tb3``: the shipped DBC, ``can-user``: a user DBC loaded through a JSON mapping):
an input is a 4-byte little-endian arbitration word (bit 31: extended ID) and the payload.
``CanCodec.decode`` may raise its documented CanProtocolError (counted); a frame it returns
has the message's length and finite signals, and every call is counted exactly once.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers import lds01, lds02
from drivers.can.profile import CanCodec, CanProfile, CanProtocolError, crc8_j1850
from fuzz.mutate import Field, Sample
from fuzz.runner import Target, Violation, plain_build

__all__ = ["TARGETS"]

_RECOVERY_EVERY = 64


# -- LDS-01 ----------------------------------------------------------------------------------
def _lds01_repair(data: bytes, rng: random.Random) -> bytes:
    """Fix checksum (a) of every 42-byte packet that starts on a multiple of 42."""
    buf = bytearray(data)
    size = lds01.PACKET_SIZE
    for at in range(0, len(buf) - size + 1, size):
        if buf[at] == lds01.SYNC:
            buf[at + 40] = buf[at + 41] = lds01.checksum_a(buf[at : at + 40])
    return bytes(buf)


@dataclass(frozen=True)
class _Lidar:
    """What the two lidar streams' checks need to know of their model."""

    packet_size: int  # bytes of one packet (LDS-01) or frame (LDS-02)
    packet_s: float  # sensor time from one packet to the next
    beams: int  # readings of a whole revolution
    max_left: int  # bytes a drained codec may still hold
    whole: Callable[[Any], int]  # packets (or frames) of ``packet_size`` the counters took
    held: Callable[[Any], int]  # what the assembler holds (packets or readings)
    max_held: int


_LDS01 = _Lidar(
    lds01.PACKET_SIZE,
    1 / 300,  # 60 packets a revolution at 300 rpm
    lds01.READINGS_PER_REVOLUTION,
    lds01.PACKET_SIZE,
    lambda c: c.packets,
    lambda assembler: len(assembler._packets),
    lds01.PACKETS_PER_REVOLUTION,
)
# readings an assembler may hold: one second of samples (a revolution at 1 Hz or faster)
_LDS02 = _Lidar(
    lds02.FRAME_SIZE,
    lds02.WIRE_TIME_S,
    360,
    lds02.FRAME_SIZE - 1,
    lambda c: c.frames + c.implausible_frames,
    lambda assembler: len(assembler._angles),
    int(lds02.SAMPLE_RATE_HZ) + lds02.POINTS_PER_FRAME,
)


class _LidarStream:
    """One codec and its assembler fed a stream in two pieces per input (a random cut), with
    the module's checks after each input; ``name`` labels its violations."""

    def __init__(
        self, name: str, lidar: _Lidar, codec: Any, assembler: Any, rng: random.Random
    ) -> None:
        self.name = name
        self.lidar = lidar
        self.codec = codec
        self.assembler = assembler
        self.rng = rng  # where each input is cut in two
        self.fed = 0
        self.t = 1_700_000_000.0  # this stream's sensor time

    def feed(self, data: bytes) -> list[Any]:
        """The packets decoded from ``data``."""
        codec, assembler, lidar = self.codec, self.assembler, self.lidar
        cut = self.rng.randrange(len(data) + 1)
        packets = []
        for piece in (data[:cut], data[cut:]):
            codec.feed(piece)
            self.fed += len(piece)
            for packet in codec:
                packets.append(packet)
                self.t += lidar.packet_s
                for scan in assembler.add(packet, self.t):
                    if len(scan.ranges) != lidar.beams:
                        raise Violation(f"{self.name}: a scan of {len(scan.ranges)} beams")
        c = codec.counters
        if codec.buffered > lidar.max_left:
            raise Violation(f"{self.name}: {codec.buffered} bytes left after draining")
        counted = (
            lidar.packet_size * lidar.whole(c) + c.garbage_bytes + c.overflows + codec.buffered
        )
        if counted != self.fed:
            raise Violation(f"{self.name}: {self.fed} bytes fed, {counted} accounted for")
        if lidar.held(assembler) > lidar.max_held:
            raise Violation(f"{self.name}: the assembler holds {lidar.held(assembler)}")
        return packets


class LDS01Harness:
    """One stream per checksum mode, inputs dealt round robin; packets into the assembler."""

    def __init__(self) -> None:
        rng = random.Random(11)
        self.streams = [
            _LidarStream(mode, _LDS01, lds01.LDS01Codec(mode), lds01.LDS01Assembler(), rng)
            for mode in ("count", "strict", "off")
        ]
        self.n = 0
        self.good = lds01.encode_packet(7, 3000, [500 + i for i in range(6)], [100] * 6)

    def run(self, data: bytes) -> None:
        self.n += 1
        stream = self.streams[self.n % 3]
        stream.feed(data)
        if self.n % _RECOVERY_EVERY < 3:
            got = stream.feed(self.good * 3 + bytes((lds01.SYNC,)))
            if not any(p.encode() == self.good for p in got):
                raise Violation(f"{stream.name}: a good packet after junk is lost")

    def counted(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for stream in self.streams:
            c = stream.codec.counters
            for kind in ("checksum_errors", "dropped_packets", "garbage_bytes", "overflows"):
                out[f"{stream.name}.{kind}"] = getattr(c, kind)
        return out


def _lds01_samples() -> list[Sample]:
    out = []
    for index in (0, 1, 30, 58, 59):
        for speed in (0, 3000, 0xFFFF):
            ranges = [(index * 6 + j) * 10 for j in range(6)]
            wire = lds01.encode_packet(index, speed, ranges, [j * 500 for j in range(6)])
            out.append(
                Sample(wire, sync=b"\xfa", fields=(Field(1, 1), Field(2, 2)), repair=_lds01_repair)
            )
    revolution = b"".join(lds01.encode_packet(n, 3000, [1000] * 6, [200] * 6) for n in range(60))
    out.append(Sample(revolution, sync=b"\xfa", repair=_lds01_repair))
    bad = bytearray(out[0].data)
    bad[40] ^= 0xFF  # a checksum the sensor got wrong: count mode takes it when aligned
    out.append(Sample(bytes(bad) + out[1].data, sync=b"\xfa", repair=_lds01_repair))
    return out


# -- LDS-02 ----------------------------------------------------------------------------------
def _lds02_repair(data: bytes, rng: random.Random) -> bytes:
    """Fix the CRC-8 of every 47-byte frame that starts on a multiple of 47."""
    buf = bytearray(data)
    size = lds02.FRAME_SIZE
    for at in range(0, len(buf) - size + 1, size):
        if buf[at] == lds02.HEADER:
            buf[at + size - 1] = lds02.crc8(buf[at : at + size - 1])
    return bytes(buf)


class LDS02Harness:
    def __init__(self) -> None:
        rng = random.Random(13)
        self.stream = _LidarStream("lds02", _LDS02, lds02.LDS02Codec(), lds02.LDS02Assembler(), rng)
        self.n = 0
        self.good = lds02.encode_frame(2160, 1000, [800] * 12, [200] * 12, 1900, 1234)

    def run(self, data: bytes) -> None:
        self.n += 1
        self.stream.feed(data)
        if self.n % _RECOVERY_EVERY == 0:
            got = self.stream.feed(self.good * 2)
            if not any(f.encode() == self.good for f in got):
                raise Violation("a good frame after junk is lost")

    def counted(self) -> dict[str, int]:
        c = self.stream.codec.counters
        return {
            "crc_errors": c.crc_errors,
            "implausible_frames": c.implausible_frames,
            "garbage_bytes": c.garbage_bytes,
            "overflows": c.overflows,
        }


def _lds02_samples() -> list[Sample]:
    out = []
    fields = (Field(1, 1), Field(2, 2), Field(4, 2), Field(42, 2), Field(44, 2))
    for start in (0, 1000, 35000, 35900):
        for speed in (0, 2160, 0xFFFF):
            end = (start + 1100) % 36000
            wire = lds02.encode_frame(speed, start, [500] * 12, [100] * 12, end, start // 10)
            out.append(Sample(wire, sync=b"\x54", fields=fields, repair=_lds02_repair))
    alt = lds02.encode_frame(2160, 500, [0] * 12, [0] * 12, 1500, 7, lds02.VER_LEN_ALT)
    out.append(Sample(alt, sync=b"\x54", fields=fields, repair=_lds02_repair))
    revolution = b"".join(
        lds02.encode_frame(2160, a, [900] * 12, [150] * 12, (a + 1100) % 36000, a // 100)
        for a in range(0, 36000, 1140)
    )
    out.append(Sample(revolution, sync=b"\x54", repair=_lds02_repair))
    # a stalled sensor: speed 0 and the same angles, frame after frame (all plausible)
    stalled = lds02.encode_frame(0, 9000, [700] * 12, [90] * 12, 9000, 1)
    out.append(Sample(stalled * 40, sync=b"\x54", repair=_lds02_repair))
    return out


# -- CAN -------------------------------------------------------------------------------------
_EXTENDED = 0x8000_0000

# A user's DBC unlike the shipped one: an extended ID, big-endian (Motorola) signals, a 6-byte
# frame, a value table, and no E2E signals; mapped through JSON as docs/can.md describes.
_USER_DBC = """VERSION ""
NS_ :
BS_:
BU_: DRIVE HOST
BO_ 2566848513 LEFT_AXIS: 6 DRIVE
 SG_ Count : 7|32@0- (1,0) [-2147483648|2147483647] "count" HOST
 SG_ Rpm : 39|16@0- (0.1,0) [-3276.8|3276.7] "rpm" HOST
BO_ 2566848514 RIGHT_AXIS: 6 DRIVE
 SG_ Count : 7|32@0- (1,0) [-2147483648|2147483647] "count" HOST
 SG_ Rpm : 39|16@0- (0.1,0) [-3276.8|3276.7] "rpm" HOST
BO_ 1281 DRIVE_CMD: 5 HOST
 SG_ V : 0|16@1- (0.001,0) [-1|1] "m/s" DRIVE
 SG_ W : 16|16@1- (0.001,0) [-3|3] "rad/s" DRIVE
 SG_ Mode : 32|8@1+ (1,0) [0|3] "" DRIVE
VAL_ 1281 Mode 0 "idle" 1 "drive" 2 "brake" ;
"""
_USER_MAPPING = {
    "dbc": "drive.dbc",
    "left_frame": "LEFT_AXIS",
    "right_frame": "RIGHT_AXIS",
    "ticks_signal": "Count",
    "velocity_signal": "Rpm",
    "ticks_per_rev": 8192,
    "velocity_to_rad_s": 2 * math.pi / 60,
    "right_sign": -1,
    "command_frame": "DRIVE_CMD",
    "linear_signal": "V",
    "angular_signal": "W",
    "heartbeat_frame": None,
    "torque_frame": None,
    "status_frame": None,
    "ground_truth_frame": None,
}


def _frame_input(arbitration_id: int, data: bytes, extended: bool) -> bytes:
    return (arbitration_id | (_EXTENDED if extended else 0)).to_bytes(4, "little") + data


def _can_repair(data: bytes, rng: random.Random) -> bytes:
    """Refresh the E2E CRC (byte 7 of the shipped profile's 8-byte frames, docs/can.md)."""
    if len(data) != 12:
        return data
    ident = int.from_bytes(data[:4], "little") & 0xFFFF
    payload = bytearray(data[4:])
    payload[7] = crc8_j1850(ident.to_bytes(2, "little") + bytes(payload[:7]))
    return data[:4] + bytes(payload)


class CanHarness:
    def __init__(self, profile: CanProfile) -> None:
        self.codec = CanCodec(profile)
        self.calls = 0

    def run(self, data: bytes) -> None:
        word = int.from_bytes(data[:4].ljust(4, b"\x00"), "little")
        arbitration_id, extended = word & 0x1FFF_FFFF, bool(word & _EXTENDED)
        payload = data[4:]
        self.calls += 1
        try:
            frame = self.codec.decode(arbitration_id, payload, is_extended_id=extended)
        finally:
            c = self.codec.counters
            if c.frames + c.unknown_ids + c.rejected != self.calls:
                raise Violation(f"{self.calls} frames decoded, {c.as_dict()} counted")
        if frame is None:
            return
        msg = self.codec.message(frame.name)
        if frame.arbitration_id != arbitration_id or len(frame.data) != msg.length:
            raise Violation(f"{frame!r} does not match its DBC message")
        for name, value in frame.signals.items():
            if not math.isfinite(float(value)):
                raise Violation(f"{frame.name}.{name} = {value}")

    def counted(self) -> dict[str, int]:
        return {"unknown_ids": self.codec.counters.unknown_ids}  # the rest raise, and are tallied


def _can_samples(codec: CanCodec, repair: bool) -> list[Sample]:
    out = []
    for msg in codec.db.messages:
        for fraction in (0.0, 0.25, 1.0):
            values = {}
            for s in msg.signals:
                lo = s.minimum if s.minimum is not None else 0
                hi = s.maximum if s.maximum is not None else 0
                values[s.name] = lo + (hi - lo) * fraction
            _, data = codec.encode(msg.name, values)
            wire = _frame_input(msg.frame_id, data, msg.is_extended_frame)
            out.append(
                Sample(
                    wire, fields=(Field(0, 4), Field(10, 1)), repair=_can_repair if repair else None
                )
            )
    return out


def _build_can_tb3(workdir: Path) -> tuple[CanHarness, list[Sample]]:
    profile = CanProfile()
    return CanHarness(profile), _can_samples(CanCodec(profile), repair=True)


def _build_can_user(workdir: Path) -> tuple[CanHarness, list[Sample]]:
    (workdir / "drive.dbc").write_text(_USER_DBC)
    (workdir / "drive.json").write_text(json.dumps(_USER_MAPPING))
    profile = CanProfile.load(workdir / "drive.json")
    return CanHarness(profile), _can_samples(CanCodec(profile), repair=False)


class CanProfileHarness:
    """A JSON mapping file through ``CanProfile.load`` and ``CanCodec`` (documented: ValueError)."""

    def __init__(self, workdir: Path) -> None:
        self.dir = workdir / "can-profile"
        self.dir.mkdir(exist_ok=True)
        (self.dir / "drive.dbc").write_text(_USER_DBC)
        self.path = self.dir / "profile.json"

    def run(self, data: bytes) -> None:
        self.path.write_bytes(data)
        CanCodec(CanProfile.load(self.path))

    def counted(self) -> dict[str, int]:
        return {}


def _build_can_profile(workdir: Path) -> tuple[CanProfileHarness, list[Sample]]:
    shipped = {f: getattr(CanProfile(), f) for f in CanProfile.__dataclass_fields__}
    shipped["dbc_path"] = str(shipped["dbc_path"])
    docs = [_USER_MAPPING, shipped, {"ticks_per_rev": 4096, "max_counter_delta": 3}]
    samples = [Sample(json.dumps(d, indent=1).encode(), sync=b"{", text=True) for d in docs]
    return CanProfileHarness(workdir), samples


TARGETS = (
    Target("lds01", "byte", (), plain_build(LDS01Harness, _lds01_samples), max_size=600),
    Target("lds02", "byte", (), plain_build(LDS02Harness, _lds02_samples), max_size=2048),
    Target("can-tb3", "byte", (CanProtocolError,), _build_can_tb3, max_size=80),
    Target("can-user", "byte", (CanProtocolError,), _build_can_user, max_size=80),
    Target("can-profile", "structured", (ValueError,), _build_can_profile),
)
