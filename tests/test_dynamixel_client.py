"""DynamixelClient over a real PTY, against a tiny responder built on the same codec."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from waiting import wait_for

from drivers.dynamixel import protocol as dxl
from drivers.dynamixel.client import DynamixelClient, PingInfo, packet_timeout_s
from drivers.dynamixel.errors import DeviceTimeoutError, StatusError
from drivers.dynamixel.protocol import BROADCAST_ID, Instruction, Packet, PacketDecoder
from drivers.serial_io import PortClosedError, PortNotFoundError
from firmware_sim.pty import PtyDevice

MODEL, FIRMWARE = 1030, 38  # XM430-W210 in the e-manual's ping example


def u16(data: bytes, at: int) -> int:
    return data[at] | (data[at + 1] << 8)


class MiniServo:
    """DYNAMIXEL devices on a PTY answering Ping/Read/Write and the group reads/writes.

    Fault knobs apply to the next request(s): ``silent`` swallows N requests, ``garbage`` is sent
    before the next reply, ``corrupt`` breaks the CRC of N replies, ``error`` is the ERR byte of
    the next reply, ``extra`` is sent before the next reply (e.g. another device's status).
    """

    def __init__(self, link_path: Path, ids: tuple[int, ...] = (1,)) -> None:
        self.tables = {id: bytearray(256) for id in ids}
        self.decoder = PacketDecoder()
        self.pty = PtyDevice(link_path, self._on_data)
        self.requests: list[Packet] = []
        self.silent = 0
        self.corrupt = 0
        self.error = 0
        self.garbage = b""
        self.extra = b""

    @property
    def path(self) -> str:
        return str(self.pty.link_path)

    def _on_data(self, data: bytes) -> None:
        self.decoder.feed(data)
        for packet in self.decoder:
            self.requests.append(packet)
            if self.silent:
                self.silent -= 1
                continue
            for reply in self._replies(packet):
                self._send(reply)

    def _replies(self, p: Packet) -> list[bytes]:
        if p.id in self.tables:
            table = self.tables[p.id]
            if p.instruction == Instruction.PING:
                return [self._status(p.id, bytes((MODEL & 0xFF, MODEL >> 8, FIRMWARE)))]
            if p.instruction == Instruction.READ:
                addr, length = u16(p.params, 0), u16(p.params, 2)
                return [self._status(p.id, bytes(table[addr : addr + length]))]
            if p.instruction == Instruction.WRITE:
                addr = u16(p.params, 0)
                table[addr : addr + len(p.params) - 2] = p.params[2:]
                return [self._status(p.id, b"")]
            return []
        if p.id != BROADCAST_ID:
            return []
        # every device answers, in ID order (docs/protocols/dynamixel.md §7)
        if p.instruction == Instruction.PING:
            return [
                self._status(id, bytes((MODEL & 0xFF, MODEL >> 8, FIRMWARE))) for id in self.tables
            ]
        addr, length = u16(p.params, 0), u16(p.params, 2)
        if p.instruction == Instruction.SYNC_READ:
            return [
                self._status(id, bytes(self.tables[id][addr : addr + length]))
                for id in p.params[4:]
                if id in self.tables
            ]
        if p.instruction == Instruction.FAST_SYNC_READ:
            blocks = [
                (id, self.error, bytes(self.tables[id][addr : addr + length]))
                for id in p.params[4:]
            ]
            self.error = 0
            return [dxl.encode_fast_sync_read_status(blocks)]
        if p.instruction == Instruction.BULK_READ:
            out = []
            for i in range(0, len(p.params), 5):
                id, a, n = p.params[i], u16(p.params, i + 1), u16(p.params, i + 3)
                if id in self.tables:
                    out.append(self._status(id, bytes(self.tables[id][a : a + n])))
            return out
        if p.instruction == Instruction.SYNC_WRITE:
            for i in range(4, len(p.params), length + 1):
                self.tables[p.params[i]][addr : addr + length] = p.params[i + 1 : i + 1 + length]
        if p.instruction == Instruction.BULK_WRITE:
            i = 0
            while i < len(p.params):
                id, a, n = p.params[i], u16(p.params, i + 1), u16(p.params, i + 3)
                self.tables[id][a : a + n] = p.params[i + 5 : i + 5 + n]
                i += 5 + n
        return []

    def _status(self, id: int, data: bytes) -> bytes:
        error, self.error = self.error, 0
        return dxl.encode_status(id, error, data)

    def _send(self, wire: bytes) -> None:
        if self.corrupt:
            self.corrupt -= 1
            wire = wire[:-1] + bytes((wire[-1] ^ 0xFF,))
        self.pty.write(self.extra + self.garbage + wire)
        self.garbage = self.extra = b""


@pytest.fixture
async def servo(tmp_path: Path) -> AsyncIterator[MiniServo]:
    device = MiniServo(tmp_path / "dxl", ids=(1, 2))
    device.pty.open()
    yield device
    device.pty.close()


@pytest.fixture
async def client(servo: MiniServo) -> AsyncIterator[DynamixelClient]:
    # A generous fixed timeout: functional tests must not depend on the machine's load.
    c = await DynamixelClient.open(servo.path, timeout_s=0.3)
    yield c
    await c.close()


def test_timeout_is_the_sdk_formula() -> None:
    # docs/protocols/dynamixel.md §10: a 172-byte read at 1 Mbps ~35.8 ms, a write ~34.1 ms.
    assert packet_timeout_s(172 + 11, 1_000_000) == pytest.approx(0.03583)
    assert packet_timeout_s(11, 1_000_000) == pytest.approx(0.03411)
    assert packet_timeout_s(11, 57_600) == pytest.approx((11 * 10_000 / 57_600 + 34) / 1000)


@pytest.mark.timeout(20)
async def test_ping_read_write_with_sdk_timing(servo: MiniServo) -> None:
    async with await DynamixelClient.open(servo.path) as c:
        assert await c.ping(1) == PingInfo(MODEL, FIRMWARE)
        await c.write(1, 116, (512).to_bytes(4, "little"))
        assert await c.read(1, 116, 4) == (512).to_bytes(4, "little")
        assert servo.tables[1][116:120] == (512).to_bytes(4, "little")
        assert c.counters.requests == 3 and c.counters.replies == 3
    # exact e-manual bytes went over the wire
    assert servo.requests[0].encode() == bytes.fromhex("FF FF FD 00 01 03 00 01 19 4E")


@pytest.mark.timeout(20)
async def test_stuffed_data_survives_the_round_trip(
    client: DynamixelClient, servo: MiniServo
) -> None:
    data = bytes.fromhex("FF FF FD 00 FF FF FD FD")
    await client.write(2, 10, data)
    assert servo.tables[2][10:18] == data
    assert await client.read(2, 10, 8) == data


@pytest.mark.timeout(20)
async def test_group_reads_and_writes(client: DynamixelClient, servo: MiniServo) -> None:
    await client.sync_write(
        116, 4, {1: (150).to_bytes(4, "little"), 2: (170).to_bytes(4, "little")}
    )
    await client.bulk_write([(1, 32, (160).to_bytes(2, "little")), (2, 31, bytes([80]))])
    assert await client.sync_read(116, 4, [1, 2]) == {
        1: (150).to_bytes(4, "little"),
        2: (170).to_bytes(4, "little"),
    }
    assert await client.bulk_read([(1, 32, 2), (2, 31, 1)]) == {
        1: (160).to_bytes(2, "little"),
        2: bytes([80]),
    }
    assert await client.fast_sync_read(116, 4, [2, 1]) == {
        2: (170).to_bytes(4, "little"),
        1: (150).to_bytes(4, "little"),
    }
    assert client.counters.timeouts == 0


@pytest.mark.timeout(20)
async def test_one_request_in_flight(client: DynamixelClient, servo: MiniServo) -> None:
    for id in (1, 2):
        servo.tables[id][:64] = bytes((id * 64 + i) % 256 for i in range(64))
    calls = [client.read(id, addr, 1) for addr in range(0, 64, 4) for id in (1, 2)]
    results = await asyncio.gather(*calls)
    expected = [bytes([(id * 64 + addr) % 256]) for addr in range(0, 64, 4) for id in (1, 2)]
    assert results == expected
    assert client.counters.unexpected_replies == 0 and client.counters.timeouts == 0


@pytest.mark.timeout(20)
async def test_silent_device_raises_timeout_naming_id_and_port(servo: MiniServo) -> None:
    async with await DynamixelClient.open(servo.path, retries=2) as c:
        timeout = packet_timeout_s(11, c.baudrate)
        start = time.monotonic()
        with pytest.raises(DeviceTimeoutError) as info:
            await c.ping(7)  # nobody has ID 7
        elapsed = time.monotonic() - start
    err = info.value
    assert err.id == 7 and err.port == servo.path and err.attempts == 3
    assert "device 7" in str(err) and servo.path in str(err)
    assert elapsed >= 3 * timeout * 0.95  # it waited the SDK timeout on every attempt
    assert c.counters.timeouts == 3 and c.counters.retries == 2 and c.counters.failures == 1
    assert sum(p.id == 7 for p in servo.requests) == 3


@pytest.mark.timeout(20)
async def test_retry_after_silence(client: DynamixelClient, servo: MiniServo) -> None:
    servo.silent = 1
    assert await client.ping(1) == PingInfo(MODEL, FIRMWARE)
    assert client.counters.retries == 1 and client.counters.timeouts == 1


@pytest.mark.timeout(20)
async def test_bad_crc_then_good_retry(client: DynamixelClient, servo: MiniServo) -> None:
    servo.tables[1][132:136] = (166).to_bytes(4, "little")
    servo.corrupt = 1
    assert await client.read(1, 132, 4) == (166).to_bytes(4, "little")
    assert client.counters.crc_errors == 1 and client.counters.retries == 1


@pytest.mark.timeout(20)
async def test_garbage_before_the_reply(client: DynamixelClient, servo: MiniServo) -> None:
    servo.garbage = bytes.fromhex("00 13 FF FF FD FD FF FF FD 00 FD 00 FF")
    assert await client.ping(2) == PingInfo(MODEL, FIRMWARE)
    assert client.counters.retries == 0
    assert client.counters.protocol.garbage_bytes > 0


@pytest.mark.timeout(20)
async def test_reply_from_another_id_is_counted_and_skipped(
    client: DynamixelClient, servo: MiniServo
) -> None:
    servo.extra = dxl.encode_status(9, 0, b"\x01\x02\x03\x04")
    servo.tables[1][0:4] = b"\x0a\x0b\x0c\x0d"
    assert await client.read(1, 0, 4) == b"\x0a\x0b\x0c\x0d"
    assert client.counters.unexpected_replies == 1 and client.counters.retries == 0


@pytest.mark.timeout(20)
async def test_stale_bytes_are_flushed_before_a_request(
    client: DynamixelClient, servo: MiniServo
) -> None:
    # A late reply shaped exactly like the answer to come: it must not be taken for it.
    stale = dxl.encode_status(1, 0, b"\xde\xad\xbe\xef")
    before = client.link.counters.bytes_in
    servo.pty.write(stale)
    await wait_for(lambda: client.link.counters.bytes_in >= before + len(stale))
    servo.tables[1][0:4] = b"\x01\x02\x03\x04"
    assert await client.read(1, 0, 4) == b"\x01\x02\x03\x04"
    assert client.counters.stale_bytes == len(stale)


@pytest.mark.timeout(20)
async def test_status_error_is_raised_typed_without_retry(
    client: DynamixelClient, servo: MiniServo
) -> None:
    servo.error = 0x07
    with pytest.raises(StatusError) as info:
        await client.write(1, 0, b"\x00\x00")
    assert (info.value.code, info.value.name, info.value.id, info.value.alert) == (
        7,
        "Access Error",
        1,
        False,
    )
    assert client.counters.status_errors == 1 and client.counters.retries == 0
    servo.error = 0x84
    with pytest.raises(StatusError) as info:
        await client.sync_read(0, 2, [1, 2])
    assert (info.value.code, info.value.alert, info.value.id) == (4, True, 1)


@pytest.mark.timeout(20)
async def test_alert_only_returns_data_and_counts(
    client: DynamixelClient, servo: MiniServo
) -> None:
    servo.tables[2][5] = 42
    servo.error = 0x80
    assert await client.read(2, 5, 1) == bytes([42])
    assert client.counters.hardware_alerts == 1 and client.counters.status_errors == 0


@pytest.mark.timeout(20)
async def test_fast_sync_read_status_error(client: DynamixelClient, servo: MiniServo) -> None:
    servo.error = 0x06
    with pytest.raises(StatusError) as info:
        await client.fast_sync_read(0, 4, [2, 1])
    assert info.value.code == 6 and info.value.id == 2


@pytest.mark.timeout(20)
async def test_broadcast_ping_finds_every_device(client: DynamixelClient) -> None:
    assert await client.broadcast_ping() == {
        1: PingInfo(MODEL, FIRMWARE),
        2: PingInfo(MODEL, FIRMWARE),
    }


@pytest.mark.timeout(20)
async def test_wrong_calls_are_value_errors(client: DynamixelClient) -> None:
    with pytest.raises(ValueError):
        await client.read(BROADCAST_ID, 0, 1)
    with pytest.raises(ValueError):
        await client.sync_write(0, 4, {1: b"\x00"})


@pytest.mark.timeout(20)
async def test_missing_port_is_port_not_found(tmp_path: Path) -> None:
    with pytest.raises(PortNotFoundError):
        await DynamixelClient.open(str(tmp_path / "nothing-here"))


@pytest.mark.timeout(20)
async def test_unplugged_device_surfaces_as_port_closed(servo: MiniServo) -> None:
    c = await DynamixelClient.open(servo.path, timeout_s=0.3)
    try:
        assert await c.ping(1) == PingInfo(MODEL, FIRMWARE)
        servo.pty.unplug()
        await wait_for(lambda: not c.link.is_open)
        with pytest.raises(PortClosedError):
            await c.ping(1)
    finally:
        await c.close()


@pytest.mark.timeout(20)
async def test_close_releases_the_port_for_an_immediate_reopen(servo: MiniServo) -> None:
    # A reconnecting driver closes and reopens at once; the exclusive lock must be gone by then.
    for _ in range(3):
        c = await DynamixelClient.open(servo.path, timeout_s=0.3)
        assert await c.ping(1) == PingInfo(MODEL, FIRMWARE)
        await c.close()
