"""Asyncio DYNAMIXEL Protocol 2.0 client over a serial port (drivers.serial_io.SerialLink).

One request is in flight per port (an ``asyncio.Lock``): flush stale input, send, collect the
status packets of the addressed IDs until the SDK's packet timeout (§10) runs out, retry
on silence or a broken reply. A device that answers with an error status raises
:class:`StatusError` at once (it heard us; resending would not help).

Section numbers (§N) are those of docs/protocols/dynamixel.md.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from drivers.dynamixel import protocol as dxl
from drivers.dynamixel.errors import DeviceTimeoutError, ProtocolError, StatusError
from drivers.dynamixel.protocol import BROADCAST_ID, DecoderCounters, Packet, PacketDecoder
from drivers.serial_io import SerialLink, TapFactory, open_serial

__all__ = ["ClientCounters", "DynamixelClient", "PingInfo", "packet_timeout_s"]

log = logging.getLogger(__name__)

LATENCY_TIMER_MS = 16.0  # SDK port handler LATENCY_TIMER (§10)
_CLOSE_WAIT_S = 2.0


def packet_timeout_s(
    expected_bytes: int, baudrate: int, latency_timer_ms: float = LATENCY_TIMER_MS
) -> float:
    """The SDK's packet timeout (§10): 10 bit times per byte + 2 latency timers + 2 ms."""
    byte_time_ms = 10_000.0 / baudrate
    return (byte_time_ms * expected_bytes + 2.0 * latency_timer_ms + 2.0) / 1000.0


@dataclass(frozen=True, slots=True)
class PingInfo:
    """A ping reply (§8)."""

    model_number: int
    firmware_version: int


@dataclass(slots=True)
class ClientCounters:
    """What a :class:`DynamixelClient` has done and seen since it was opened."""

    requests: int = 0  # API calls that sent a packet
    replies: int = 0  # status packets accepted as answers
    retries: int = 0  # packets sent again after a failed attempt
    timeouts: int = 0  # attempts that ended without every expected reply
    failures: int = 0  # requests that gave up (DeviceTimeoutError / ProtocolError)
    status_errors: int = 0  # replies whose ERR byte reported an error
    hardware_alerts: int = 0  # replies with the alert bit set (data still valid)
    bad_replies: int = 0  # status packets from the right ID but of the wrong shape
    unexpected_replies: int = 0  # packets from other IDs, duplicates, non-status packets
    stale_bytes: int = 0  # bytes (or leftover packets) flushed before a request
    protocol: DecoderCounters = field(default_factory=DecoderCounters)

    @property
    def crc_errors(self) -> int:
        return self.protocol.crc_errors

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["crc_errors"] = self.crc_errors
        return out


def _unicast(id: int, what: str) -> None:
    if id == BROADCAST_ID:
        raise ValueError(f"{what}: needs one device ID, not broadcast")


class _Attempt:
    """The status packets one attempt is waiting for, keyed by ID."""

    def __init__(self, ids: Iterable[int], lengths: Mapping[int, int] | None) -> None:
        self.ids = list(ids)
        self.lengths = lengths  # expected data length per ID, or None: any
        self.got: dict[int, Packet] = {}
        self.problem: str | None = None

    @property
    def done(self) -> bool:
        return len(self.got) == len(self.ids)

    def missing(self) -> list[int]:
        return [id for id in self.ids if id not in self.got]


class DynamixelClient:
    """Request/response DYNAMIXEL client on one serial port. Use :meth:`open`.

    ``retries`` extra attempts follow a timeout or a malformed reply. ``latency_timer_ms`` is the
    USB adapter latency the SDK budgets twice per packet (16 ms); ``timeout_s``, when given,
    replaces the computed per-attempt timeout.
    """

    def __init__(
        self,
        link: SerialLink,
        baudrate: int = 1_000_000,
        *,
        retries: int = 2,
        latency_timer_ms: float = LATENCY_TIMER_MS,
        timeout_s: float | None = None,
    ) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.link = link
        self.port = link.path
        self.baudrate = baudrate
        self.retries = retries
        self.latency_timer_ms = latency_timer_ms
        self.timeout_s = timeout_s
        self._decoder = PacketDecoder()
        self.counters = ClientCounters(protocol=self._decoder.counters)
        self._lock = asyncio.Lock()

    @classmethod
    async def open(
        cls,
        path: str,
        baudrate: int = 1_000_000,
        *,
        retries: int = 2,
        latency_timer_ms: float = LATENCY_TIMER_MS,
        timeout_s: float | None = None,
        tap: TapFactory | None = None,
    ) -> DynamixelClient:
        """Open ``path``; PortNotFoundError/PortBusyError/PortPermissionError pass through.
        ``tap``: sees the port's bytes (drivers/serial_io.py)."""
        link = await open_serial(str(path), baudrate, tap=tap)
        return cls(
            link, baudrate, retries=retries, latency_timer_ms=latency_timer_ms, timeout_s=timeout_s
        )

    async def close(self) -> None:
        """Close the port, and wait until it is released so that it can be reopened at once."""
        await self.link.aclose(_CLOSE_WAIT_S)

    async def __aenter__(self) -> DynamixelClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # -- requests -----------------------------------------------------------------------------
    async def ping(self, id: int) -> PingInfo:
        """Ping one device: its model number and firmware version (§8)."""
        _unicast(id, "ping (use broadcast_ping)")
        reply = (await self._request(dxl.ping(id), [id], {id: 3}, 11))[id]
        data = reply.data
        return PingInfo(data[0] | (data[1] << 8), data[2])

    async def broadcast_ping(self) -> dict[int, PingInfo]:
        """Ping every device on the bus; ``{}`` if none answers (§7)."""
        # SDK broadcastPing: 14-byte replies from up to 252 IDs, + 3 ms per ID + 16 ms.
        timeout = (14 * dxl.MAX_ID * 10_000.0 / self.baudrate + 3.0 * dxl.MAX_ID + 16.0) / 1000
        attempt = _Attempt(range(dxl.MAX_ID + 1), dict.fromkeys(range(dxl.MAX_ID + 1), 3))
        async with self._lock:
            self.counters.requests += 1
            self._flush()
            self.link.write(dxl.ping(BROADCAST_ID))
            await self._collect(attempt, timeout)
        found = {}
        for id, packet in sorted(attempt.got.items()):
            data = packet.data
            found[id] = PingInfo(data[0] | (data[1] << 8), data[2])
        return found

    async def read(self, id: int, address: int, length: int) -> bytes:
        _unicast(id, "read")
        reply = await self._request(dxl.read(id, address, length), [id], {id: length}, length + 11)
        return reply[id].data

    async def write(self, id: int, address: int, data: bytes) -> None:
        """Write ``data`` at ``address``; to BROADCAST_ID it is sent without waiting (§7)."""
        if id == BROADCAST_ID:
            await self._send_only(dxl.write(id, address, data))
            return
        await self._request(dxl.write(id, address, data), [id], {id: 0}, 11)

    async def sync_read(self, address: int, length: int, ids: Iterable[int]) -> dict[int, bytes]:
        """Sync Read: one status packet per ID, in request order (§9)."""
        ids = list(ids)
        wire = dxl.sync_read(address, length, ids)
        # SDK syncReadTx budgets (11 + length) bytes per device.
        replies = await self._request(
            wire, ids, dict.fromkeys(ids, length), (11 + length) * len(ids)
        )
        return {id: replies[id].data for id in ids}

    async def fast_sync_read(
        self, address: int, length: int, ids: Iterable[int]
    ) -> dict[int, bytes]:
        """Fast Sync Read: one packet from 0xFE with every device's data (§9)."""
        ids = list(ids)
        wire = dxl.fast_sync_read(address, length, ids)
        async with self._lock:
            self.counters.requests += 1
            packet = await self._attempts(wire, [BROADCAST_ID], None, (11 + length) * len(ids))
        try:
            blocks = dxl.decode_fast_sync_read(packet[BROADCAST_ID], length)
        except ProtocolError:
            self.counters.bad_replies += 1
            raise
        out = {}
        for id in ids:
            if id not in blocks:
                raise ProtocolError(f"{self.port}: Fast Sync Read reply lacks device {id}")
            error, data = blocks[id]
            self._check_status(id, error)
            out[id] = data
        return out

    async def bulk_read(self, requests: Iterable[tuple[int, int, int]]) -> dict[int, bytes]:
        """Bulk Read of ``(id, address, length)`` triples: ``{id: data}``."""
        requests = list(requests)
        lengths = {id: length for id, _, length in requests}
        # SDK bulkReadTx budgets (length + 10) bytes per device.
        expected = sum(length + 10 for length in lengths.values())
        replies = await self._request(dxl.bulk_read(requests), list(lengths), lengths, expected)
        return {id: replies[id].data for id in lengths}

    async def sync_write(self, address: int, length: int, data_by_id: Mapping[int, bytes]) -> None:
        """Sync Write (broadcast): no device replies (§7)."""
        await self._send_only(dxl.sync_write(address, length, data_by_id))

    async def bulk_write(self, requests: Iterable[tuple[int, int, bytes]]) -> None:
        """Bulk Write of ``(id, address, data)`` triples (broadcast, no replies)."""
        await self._send_only(dxl.bulk_write(requests))

    # -- machinery ----------------------------------------------------------------------------
    async def _send_only(self, wire: bytes) -> None:
        async with self._lock:
            self.counters.requests += 1
            self._flush()
            self.link.write(wire)

    async def _request(
        self, wire: bytes, ids: list[int], lengths: Mapping[int, int] | None, expected: int
    ) -> dict[int, Packet]:
        async with self._lock:
            self.counters.requests += 1
            replies = await self._attempts(wire, ids, lengths, expected)
        for id in ids:
            self._check_status(id, replies[id].error)
        return replies

    async def _attempts(
        self, wire: bytes, ids: list[int], lengths: Mapping[int, int] | None, expected: int
    ) -> dict[int, Packet]:
        """Send ``wire`` up to 1 + retries times until every ID in ``ids`` has answered."""
        timeout = self.timeout_s
        if timeout is None:
            timeout = packet_timeout_s(expected, self.baudrate, self.latency_timer_ms)
        attempt = _Attempt(ids, lengths)
        for n in range(self.retries + 1):
            if n:
                self.counters.retries += 1
            attempt = _Attempt(ids, lengths)
            self._flush()
            self.link.write(wire)
            await self._collect(attempt, timeout)
            if attempt.done:
                return attempt.got
            self.counters.timeouts += 1
        self.counters.failures += 1
        missing = attempt.missing()
        if attempt.problem is not None:
            raise ProtocolError(f"{self.port}: {attempt.problem}")
        who = f"device {missing[0]}" if len(missing) == 1 else f"devices {missing}"
        raise DeviceTimeoutError(
            f"{who} on {self.port} did not answer within {timeout * 1000:.1f} ms "
            f"({self.retries + 1} attempts); check the ID, the baud rate "
            f"({self.baudrate}), power and cabling",
            id=missing[0] if missing else None,
            port=self.port,
            timeout_s=timeout,
            attempts=self.retries + 1,
        )

    def _flush(self) -> None:
        """Drop input left over from earlier exchanges (late replies, line noise)."""
        stale = self.link.discard_input()
        stale += self._decoder.reset()
        if stale:
            log.debug("%s: discarded %d stale bytes/packets", self.port, stale)
            self.counters.stale_bytes += stale

    async def _collect(self, attempt: _Attempt, timeout: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while not attempt.done:
            remaining = deadline - loop.time()
            if remaining <= 0:
                return
            chunk = await self.link.read(remaining)
            if chunk:
                self._decoder.feed(chunk)
                for packet in self._decoder:
                    self._accept(attempt, packet)

    def _accept(self, attempt: _Attempt, packet: Packet) -> None:
        if not packet.is_status or packet.id not in attempt.ids or packet.id in attempt.got:
            self.counters.unexpected_replies += 1
            return
        want = attempt.lengths[packet.id] if attempt.lengths is not None else None
        # An error status may carry no data (§6: Read outside the table); let it through
        # so the caller gets the StatusError.
        if want is not None and len(packet.data) != want and not packet.error & 0x7F:
            self.counters.bad_replies += 1
            attempt.problem = (
                f"device {packet.id} sent {len(packet.data)} data bytes, expected {want}"
            )
            return
        self.counters.replies += 1
        attempt.got[packet.id] = packet

    def _check_status(self, id: int, error: int) -> None:
        if not error:
            return
        if error & 0x7F:
            self.counters.status_errors += 1
            raise StatusError(error, id=id)
        # Alert only: the instruction was processed and the data is valid (§6); the
        # hardware fault is for the caller to inspect at address 70.
        self.counters.hardware_alerts += 1
        log.warning("%s: device %d reports a hardware alert (see address 70)", self.port, id)
