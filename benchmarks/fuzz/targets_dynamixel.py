"""DYNAMIXEL Protocol 2.0 in both directions (drivers/dynamixel/, firmware_sim/).

- ``dynamixel-opencr``: instruction packets as the OpenCR emulator parses them (its
  Dynamixel2Arduino slave and the firmware's write callbacks, firmware_sim/opencr_sim.py).
- ``dynamixel-xl430``: instruction packets as the XL430 motor bus emulator parses them
  (firmware_sim/xl430_sim.py: sync/bulk/fast reads and writes, reg write, reboot...).
- ``dynamixel-status``: status packets as the client parses them (drivers/dynamixel/client.py).

Checks: the decoder's buffer stays within ``max_buffer``; every reply an emulator sends is one
valid status packet; after any input the device (or client) still works: the emulators answer
a ping after the 1.5 ms-class byte gap, and the client's decoder finds a good status packet
that follows the junk. The emulators document no error at all for wire input (they count);
the client raises ProtocolError (malformed reply) and StatusError (the ERR byte).
"""

from __future__ import annotations

import random
from collections.abc import Sequence

from drivers.dynamixel import protocol as dxl
from drivers.dynamixel.client import DynamixelClient, PingInfo, _Attempt
from drivers.dynamixel.errors import ProtocolError, StatusError
from drivers.dynamixel.protocol import BROADCAST_ID, HEADER, MAX_ID, Packet, PacketDecoder
from drivers.opencr.control_table import OPENCR_ID, OPENCR_TABLE
from drivers.tb3_models import MODELS
from drivers.xl430.control_table import XL430_ITEMS
from firmware_sim.dxl_slave import PacketStream
from firmware_sim.opencr_sim import OpenCRSim
from firmware_sim.robot import SimRobot
from firmware_sim.xl430_sim import MotorBus, WheelMotors
from fuzz.mutate import Field, Sample
from fuzz.runner import Target, Violation, plain_build

__all__ = ["TARGETS"]

_LEN = Field(5, 2)
_ID = Field(4, 1)
_ADDRESS = Field(8, 2)
_LENGTH = Field(10, 2)
_RECOVERY_EVERY = 64
_GAP_S = 0.05  # longer than the emulators' byte gap: a half packet is dropped (PacketStream)


def _reframe(data: bytes, rng: random.Random) -> bytes:
    """Valid framing (LEN, stuffing, CRC) around what a mutation left after the header."""
    if len(data) < 8 or data[:4] != HEADER:
        return data
    id = data[4]
    if id > MAX_ID and id != BROADCAST_ID:
        return data
    body = data[7:-2] if len(data) > 9 else data[7:]
    return dxl.encode_packet(id, body[0], body[1:], stuff=rng.random() < 0.8)


def _sample(wire: bytes, *fields: Field) -> Sample:
    return Sample(wire, sync=HEADER, fields=(_LEN, _ID, *fields), repair=_reframe)


def _check_replies(replies: Sequence[bytes], who: str) -> list[Packet]:
    packets = []
    for wire in replies:
        try:
            packet = dxl.decode_packet(wire)
        except ProtocolError as exc:
            raise Violation(f"{who} sent an invalid packet: {exc}") from None
        if not packet.is_status:
            raise Violation(f"{who} sent a non-status packet {packet!r}")
        packets.append(packet)
    return packets


def _check_buffer(decoder: PacketDecoder, who: str) -> None:
    if decoder.buffered > decoder.max_buffer:
        raise Violation(f"{who}: {decoder.buffered} bytes buffered > bound {decoder.max_buffer}")


def _decoder_errors(decoder: PacketDecoder) -> dict[str, int]:
    """The frames a decoder discarded, by why (its garbage bytes are the mutations' own)."""
    c = decoder.counters
    return {k: getattr(c, k) for k in ("crc_errors", "length_errors", "header_errors", "truncated")}


class _Clock:
    def __init__(self) -> None:
        self.t = 1_700_000_000.0

    def __call__(self) -> float:
        return self.t


# -- the OpenCR emulator ---------------------------------------------------------------------
class OpenCRHarness:
    """Wire bytes into the emulated OpenCR's slave (firmware callbacks included)."""

    def __init__(self) -> None:
        self.clock = _Clock()
        self.board = OpenCRSim(SimRobot(MODELS["burger"], clock=self.clock))
        self.slave = self.board.slave
        self.n = 0

    def run(self, data: bytes) -> None:
        self.n += 1
        # most inputs continue the stream; every 4th comes after a gap (a new burst)
        self.clock.t += _GAP_S if self.n % 4 == 0 else 0.001
        replies = self.slave.feed(data, self.clock.t)
        _check_buffer(self.slave.stream.decoder, "OpenCR decoder")
        _check_replies(replies, "OpenCR")
        if self.n % _RECOVERY_EVERY == 0:
            self.board.step()
            self.clock.t += _GAP_S
            id = self.slave.id
            answers = _check_replies(self.slave.feed(dxl.ping(id), self.clock.t), "OpenCR")
            if len(answers) != 1 or answers[0].id != id or len(answers[0].data) != 3:
                raise Violation(f"OpenCR (ID {id}) does not answer a ping after junk: {answers}")

    def counted(self) -> dict[str, int]:
        s = self.slave.counters
        return {
            **_decoder_errors(self.slave.stream.decoder),
            "malformed": s.malformed,
            "unsupported": s.unsupported,
        }


def _opencr_samples() -> list[Sample]:
    out = [_sample(dxl.ping(OPENCR_ID)), _sample(dxl.ping(BROADCAST_ID))]
    out.append(_sample(dxl.read(OPENCR_ID, 10, 172), _ADDRESS, _LENGTH))  # the driver's block
    for item in OPENCR_TABLE:
        out.append(_sample(dxl.read(OPENCR_ID, item.address, item.size), _ADDRESS, _LENGTH))
        if item.access == "RW":
            value = bytes((1,)) + bytes(item.size - 1)
            out.append(_sample(dxl.write(OPENCR_ID, item.address, value), _ADDRESS))
    out.append(_sample(dxl.write(OPENCR_ID, 150, (20).to_bytes(4, "little") * 6), _ADDRESS))
    out.append(_sample(dxl.write(OPENCR_ID, 7, bytes((201,))), _ADDRESS))
    out.append(_sample(dxl.sync_read(136, 8, [OPENCR_ID]), _ADDRESS, _LENGTH))
    out.append(_sample(dxl.reboot(OPENCR_ID)))
    return out


# -- the XL430 motor bus emulator ------------------------------------------------------------
class XL430Harness:
    """Wire bytes into the emulated wheel motors (IDs 1 and 2 on one bus)."""

    def __init__(self) -> None:
        self.clock = _Clock()
        self.wheels = WheelMotors(SimRobot(MODELS["burger"], clock=self.clock), seed=1)
        self.bus = MotorBus(self.wheels)
        self.stream = PacketStream()  # as firmware_sim.xl430_sim.MotorBusSim receives
        self.n = 0

    def _feed(self, data: bytes) -> list[bytes]:
        replies: list[bytes] = []
        for packet in self.stream.feed(data, self.clock.t):
            replies += self.bus.handle(packet, self.clock.t)
        return replies

    def run(self, data: bytes) -> None:
        self.n += 1
        self.clock.t += _GAP_S if self.n % 4 == 0 else 0.001
        replies = self._feed(data)
        _check_buffer(self.stream.decoder, "XL430 decoder")
        _check_replies(replies, "XL430 bus")
        if self.n % _RECOVERY_EVERY == 0:
            self.clock.t += _GAP_S
            answers = _check_replies(self._feed(dxl.ping(BROADCAST_ID)), "XL430 bus")
            if len(answers) != len(self.bus.motors):
                raise Violation(f"{len(answers)} motors answer a broadcast ping after junk")

    def counted(self) -> dict[str, int]:
        return _decoder_errors(self.stream.decoder)


def _xl430_samples() -> list[Sample]:
    i32 = (100).to_bytes(4, "little")
    a, b = _ADDRESS, _LENGTH
    out = [
        _sample(dxl.ping(1)),
        _sample(dxl.ping(BROADCAST_ID)),
        _sample(dxl.read(1, 132, 4), a, b),
        _sample(dxl.read(2, 0, 147), a, b),
        _sample(dxl.write(1, 64, b"\x01"), a),
        _sample(dxl.write(2, 104, i32), a),
        _sample(dxl.write(BROADCAST_ID, 64, b"\x01"), a),
        _sample(dxl.reg_write(1, 104, i32), a),
        _sample(dxl.action(BROADCAST_ID)),
        _sample(dxl.reboot(2)),
        _sample(dxl.factory_reset(1, dxl.RESET_EXCEPT_ID)),
        _sample(dxl.clear(1)),
        _sample(dxl.control_table_backup(1)),
        _sample(dxl.sync_read(132, 4, [1, 2]), a, b),
        _sample(dxl.fast_sync_read(128, 8, [1, 2]), a, b),
        _sample(dxl.bulk_read([(1, 132, 4), (2, 128, 4)]), Field(9, 2), Field(11, 2)),
        _sample(dxl.fast_bulk_read([(1, 132, 4), (2, 126, 10)]), Field(9, 2), Field(11, 2)),
        _sample(dxl.sync_write(104, 4, {1: i32, 2: i32}), a, b),
        _sample(dxl.bulk_write([(1, 104, i32), (2, 64, b"\x01")]), Field(9, 2), Field(11, 2)),
    ]
    for item in list(XL430_ITEMS.values())[:48]:
        out.append(_sample(dxl.read(1, item.address, item.size), a, b))
        if item.access == "RW":
            out.append(_sample(dxl.write(2, item.address, bytes(item.size)), a))
    return out


# -- the client ------------------------------------------------------------------------------
class _NoPort:
    """What DynamixelClient touches of its link here: the name and the input flush."""

    path = "fuzz"

    def discard_input(self) -> int:
        return 0


# (ids, expected data length per id or None, kind) of the requests the client makes
_REQUESTS: tuple[tuple[list[int], dict[int, int] | None, str], ...] = (
    ([1], {1: 3}, "ping"),
    ([200], {200: 172}, "read"),
    ([1], {1: 4}, "read"),
    ([1, 2], {1: 4, 2: 4}, "sync_read"),
    ([1, 2], {1: 4, 2: 10}, "bulk_read"),
    ([BROADCAST_ID], None, "fast_sync_read"),
    ([1], {1: 0}, "write"),
)


class StatusHarness:
    """Reply bytes through the client's decoder and reply checks, one request per input.

    DynamixelClient runs these steps inside its asyncio request loop; the harness calls the
    same methods (flush, accept, status check) without a port, so the bytes take the client's
    path without a PTY in between.
    """

    def __init__(self) -> None:
        self.client = DynamixelClient(_NoPort())  # type: ignore[arg-type]
        self.decoder = self.client._decoder
        self.rng = random.Random(7)
        self.n = 0
        self.good = dxl.encode_status(1, 0, b"\x06\x04\x2a")
        self.filler = bytes(self.decoder.max_buffer)

    def run(self, data: bytes) -> None:
        self.n += 1
        ids, lengths, kind = _REQUESTS[self.n % len(_REQUESTS)]
        if self.n % 8:
            self.client._flush()  # as a request does; every 8th keeps the earlier bytes
        attempt = _Attempt(ids, lengths)
        cut = self.rng.randrange(len(data) + 1)
        for piece in (data[:cut], data[cut:]):
            self.decoder.feed(piece)
            _check_buffer(self.decoder, "client decoder")
            for packet in self.decoder:
                self.client._accept(attempt, packet)
        if self.n % _RECOVERY_EVERY == 0:
            self._recovery()
        if not attempt.done:
            if attempt.problem is not None:
                raise ProtocolError(attempt.problem)
            return
        self._use(attempt, kind)

    def _use(self, attempt: _Attempt, kind: str) -> None:
        """What the client's request methods do with a complete set of replies."""
        if kind == "fast_sync_read":
            blocks = dxl.decode_fast_sync_read(attempt.got[BROADCAST_ID], 4)
            for id, (error, _data) in blocks.items():
                self.client._check_status(id, error)
            return
        for id in attempt.ids:
            reply = attempt.got[id]
            self.client._check_status(id, reply.error)
            want = attempt.lengths[id] if attempt.lengths is not None else None
            if want is not None and len(reply.data) != want:
                raise Violation(f"accepted {len(reply.data)} data bytes, expected {want}")
            if kind == "ping":
                PingInfo(reply.data[0] | (reply.data[1] << 8), reply.data[2])

    def _recovery(self) -> None:
        self.decoder.feed(self.good + self.filler)
        found = [p for p in self.decoder if p.is_status and p.id == 1 and p.data == b"\x06\x04\x2a"]
        if not found:
            raise Violation("the client decoder does not find a good reply after junk")

    def counted(self) -> dict[str, int]:
        k = self.client.counters
        return {
            **_decoder_errors(self.decoder),
            "bad_replies": k.bad_replies,
            "unexpected_replies": k.unexpected_replies,
        }


def _status_samples() -> list[Sample]:
    out = []
    for id in (1, 2, 200):
        for error in (0, 0x80, 1, 2, 4, 7, 0x85):
            for data in (b"", b"\x06\x04\x2a", b"\x00\x01\x02\x03", bytes(range(10))):
                out.append(_sample(dxl.encode_status(id, error, data)))
    out.append(_sample(dxl.encode_status(200, 0, bytes(172))))
    out.append(_sample(dxl.encode_status(1, 0, b"\xff\xff\xfd\x00")))  # stuffed on the wire
    out.append(_sample(dxl.encode_packet(1, 0x55, b"\x00\xff\xff\xfd\x01", stuff=False)))
    for replies in (
        [(1, 0, b"\x01\x02\x03\x04"), (2, 0, b"\x05\x06\x07\x08")],
        [(1, 0x80, bytes(4))],
    ):
        out.append(_sample(dxl.encode_fast_sync_read_status(replies)))
    return out


TARGETS = (
    Target(
        "dynamixel-opencr", "byte", (), plain_build(OpenCRHarness, _opencr_samples), max_size=600
    ),
    Target("dynamixel-xl430", "byte", (), plain_build(XL430Harness, _xl430_samples), max_size=600),
    Target(
        "dynamixel-status",
        "byte",
        (ProtocolError, StatusError),
        plain_build(StatusHarness, _status_samples),
        max_size=600,
    ),
)
