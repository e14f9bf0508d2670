"""A DYNAMIXEL Protocol 2.0 slave engine that behaves as Dynamixel2Arduino's ``Slave`` does.

The OpenCR firmware answers the host through this library (docs/protocols/opencr.md §2; a bare
§N in this module is a section of that page), so an emulator of the board copies its rules
rather than those of a real DYNAMIXEL motor:

- only Ping, Read and Write to the slave's own ID are answered; broadcast, other IDs,
  status packets and every other instruction get no reply at all;
- a packet with a bad CRC is dropped silently (the shared codec discards it);
- a Read answers exactly the requested length with ERR 0: zero-filled, and an item is
  copied in only if it lies wholly inside the span (gaps and partly covered items read 0);
- a Write updates only the items it wholly covers; for each, in registration order, the
  write callback runs and may refuse it with a status error (the item's old bytes return);
- writing the ID (address 7) with a value >= 0xFD gives ERR 4 and keeps the old ID.

The engine is sans-I/O: :meth:`DxlSlave.feed` takes received bytes and returns the wire
bytes of the replies, parsing with the project's one codec (drivers.dynamixel.protocol).
:class:`ReplyFaults` damages replies on purpose, for testing clients against a bad link.
"""

from __future__ import annotations

import asyncio
import logging
import random
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from drivers.dynamixel.protocol import (
    BROADCAST_ID,
    Instruction,
    Packet,
    PacketDecoder,
    encode_status,
)

__all__ = [
    "D2A_BUFFER_LENGTH",
    "ERR_ACCESS",
    "ERR_DATA_LENGTH",
    "ERR_DATA_LIMIT",
    "ERR_DATA_RANGE",
    "ERR_INSTRUCTION",
    "DxlSlave",
    "FaultCounters",
    "FaultSpec",
    "ItemTable",
    "PacketStream",
    "Periodic",
    "ReplyFaults",
    "SlaveCounters",
    "SlaveItem",
    "WriteCallback",
]

# Status error numbers (docs/protocols/dynamixel.md §6).
_log = logging.getLogger(__name__)

ERR_INSTRUCTION = 2
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7

# Dynamixel2Arduino config.h for the OpenCR: DEFAULT_DXL_BUF_LENGTH = 253 * 32 + 11 (§2).
D2A_BUFFER_LENGTH = 253 * 32 + 11
_STATUS_OVERHEAD = 11  # header, ID, LEN, INST, ERR, CRC: a Read may ask the buffer less this

# Library built-in items (§2): registered by the Slave before the firmware adds its own.
ID_ADDRESS = 7
PROTOCOL_VERSION = 2


@dataclass(frozen=True, slots=True)
class SlaveItem:
    """One registered item: ``size`` bytes of little-endian storage at ``address``."""

    name: str
    address: int
    size: int

    def __post_init__(self) -> None:
        if self.size < 1 or not 0 <= self.address <= 0xFFFF - self.size + 1:
            raise ValueError(f"{self.name}: bad item span {self.address}+{self.size}")

    @property
    def end(self) -> int:
        return self.address + self.size


class ItemTable:
    """Registered items and their bytes, in registration order (the order callbacks run).

    As in Dynamixel2Arduino each item owns its storage, so nothing exists between items:
    a read of an unregistered byte yields 0x00 and a write there changes nothing.
    """

    def __init__(self) -> None:
        self._items: list[SlaveItem] = []
        self._by_name: dict[str, SlaveItem] = {}
        self._data: dict[str, bytearray] = {}

    def add(self, name: str, address: int, size: int, initial: bytes = b"") -> SlaveItem:
        if name in self._by_name:
            raise ValueError(f"item {name!r} is registered already")
        if len(initial) > size:
            raise ValueError(f"{name}: initial value longer than {size} bytes")
        item = SlaveItem(name, address, size)
        self._items.append(item)
        self._by_name[name] = item
        self._data[name] = bytearray(initial.ljust(size, b"\x00"))
        return item

    def __contains__(self, name: object) -> bool:
        return name in self._by_name

    @property
    def items(self) -> tuple[SlaveItem, ...]:
        return tuple(self._items)

    def item(self, name: str) -> SlaveItem:
        return self._by_name[name]

    def get(self, name: str) -> bytes:
        return bytes(self._data[name])

    def set(self, name: str, data: bytes) -> None:
        storage = self._data[name]
        if len(data) != len(storage):
            raise ValueError(f"{name}: needs {len(storage)} bytes, got {len(data)}")
        storage[:] = data

    def read_span(self, address: int, length: int) -> bytes:
        """``length`` bytes from ``address``: zeros, with every wholly inside item copied in."""
        out = bytearray(length)
        end = address + length
        for item in self._items:
            if address <= item.address and item.end <= end:
                out[item.address - address : item.end - address] = self._data[item.name]
        return bytes(out)

    def covered_by(self, address: int, length: int) -> list[SlaveItem]:
        """Items wholly inside [address, address + length), in registration order."""
        end = address + length
        return [item for item in self._items if address <= item.address and item.end <= end]


class PacketStream:
    """The receive side of an emulated device: the shared codec plus the byte-gap rule.

    The real device drops a half-received packet after a 1.5 ms gap between bytes
    (docs/protocols/dynamixel.md §1),
    which is what lets it resynchronise after garbage that looked like a long header. A PTY
    on a loaded host can stall longer between the chunks of one write, so the emulator
    waits ``byte_gap_s`` (10 ms): still far below the SDK's ~34 ms timeout, so a client's
    retry after a lost reply gets through.
    """

    def __init__(self, buffer_length: int = D2A_BUFFER_LENGTH, byte_gap_s: float = 0.010) -> None:
        self.decoder = PacketDecoder(max_buffer=buffer_length)
        self.byte_gap_s = byte_gap_s
        self.stale_resets = 0
        self._last_rx: float | None = None

    def feed(self, data: bytes, now: float) -> list[Packet]:
        last, self._last_rx = self._last_rx, now
        if self.decoder.buffered and last is not None and now - last > self.byte_gap_s:
            self.decoder.reset()
            self.stale_resets += 1
        self.decoder.feed(data)
        return list(self.decoder)

    def reset(self) -> None:
        self.decoder.reset()
        self._last_rx = None


# (item, its bytes before this write) -> status error number; 0 accepts the new value.
WriteCallback = Callable[[SlaveItem, bytes], int]


@dataclass(slots=True)
class SlaveCounters:
    """What the slave did with the packets the codec handed it."""

    packets: int = 0
    replies: int = 0
    other_id: int = 0  # addressed to another device: ignored
    broadcast: int = 0  # refused without a reply (§2)
    unsupported: int = 0  # instructions other than Ping, Read, Write: no reply
    malformed: int = 0  # Read without 4 parameters, Write without data, Read too long
    status_packets: int = 0  # INST 0x55 received: ignored


class DxlSlave:
    """The Dynamixel2Arduino slave rules over an :class:`ItemTable` (module docstring).

    The built-in items (model number @0, firmware version @6, ID @7, protocol version @9)
    are registered first, as the library does; the device adds its own after them.
    ``on_write`` runs for each item a Write updates.
    """

    def __init__(
        self,
        id: int,
        model_number: int,
        firmware_version: int,
        *,
        on_write: WriteCallback | None = None,
        buffer_length: int = D2A_BUFFER_LENGTH,
        byte_gap_s: float = 0.010,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not 0 <= id < 0xFD:
            raise ValueError(f"slave ID must be 0..252, got {id}")
        self.table = ItemTable()
        self.table.add("model_number", 0, 2, model_number.to_bytes(2, "little"))
        self.table.add("firmware_version", 6, 1, bytes((firmware_version,)))
        self.table.add("id", ID_ADDRESS, 1, bytes((id,)))
        self.table.add("protocol_version", 9, 1, bytes((PROTOCOL_VERSION,)))
        self.on_write = on_write
        self.max_read_length = buffer_length - _STATUS_OVERHEAD
        self._clock = clock
        self.stream = PacketStream(buffer_length, byte_gap_s)
        self.counters = SlaveCounters()

    @property
    def id(self) -> int:
        return self.table.get("id")[0]

    def feed(self, data: bytes, now: float | None = None) -> list[bytes]:
        """Take received bytes; return the wire bytes of every reply, in order."""
        now = self._clock() if now is None else now
        replies = []
        for packet in self.stream.feed(data, now):
            reply = self.handle(packet)
            if reply is not None:
                replies.append(reply)
        return replies

    def handle(self, packet: Packet) -> bytes | None:
        """Answer one decoded packet (or not, as §2 says)."""
        c = self.counters
        c.packets += 1
        if packet.is_status:
            c.status_packets += 1
            return None
        if packet.id == BROADCAST_ID:
            c.broadcast += 1
            return None
        if packet.id != self.id:
            c.other_id += 1
            return None
        reply: bytes | None
        if packet.instruction == Instruction.PING:
            reply = self._ping()
        elif packet.instruction == Instruction.READ:
            reply = self._read(packet.params)
        elif packet.instruction == Instruction.WRITE:
            reply = self._write(packet.params)
        else:
            c.unsupported += 1
            return None
        if reply is None:
            c.malformed += 1
        else:
            c.replies += 1
        return reply

    def _ping(self) -> bytes:
        # Model number LSB, MSB, then firmware version (docs/protocols/dynamixel.md §8; §2),
        # from the items
        # themselves: a write to address 0 or 6 is accepted and shows up here.
        return encode_status(
            self.id, 0, self.table.get("model_number") + self.table.get("firmware_version")
        )

    def _read(self, params: bytes) -> bytes | None:
        if len(params) != 4:
            return None
        address = int.from_bytes(params[0:2], "little")
        length = int.from_bytes(params[2:4], "little")
        if length > self.max_read_length:
            return None
        return encode_status(self.id, 0, self.table.read_span(address, length))

    def _write(self, params: bytes) -> bytes | None:
        if len(params) <= 2:
            return None
        address = int.from_bytes(params[0:2], "little")
        data = params[2:]
        error = 0
        for item in self.table.covered_by(address, len(data)):
            old = self.table.get(item.name)
            self.table.set(item.name, data[item.address - address : item.end - address])
            if item.name == "id" and self.id >= 0xFD:
                error = ERR_DATA_RANGE
            elif self.on_write is not None:
                error = self.on_write(item, old)
            if error:
                # Refused: the item gets its old value back and the rest of the write is
                # skipped (Dynamixel2Arduino stops at the first error; UNCONFIRMED detail).
                self.table.set(item.name, old)
                break
        return encode_status(self.id, error)


# -- timing -------------------------------------------------------------------------------------
class Periodic:
    """Call ``fn()`` every ``period_s`` on the running event loop, at a fixed rate.

    Firmware loops run on timers, not tasks, so stopping is synchronous and leaves nothing
    pending. An exception in ``fn`` is logged and counted in ``errors``; the loop goes on.
    A tick that falls more than a period behind (a loaded host) is skipped, not bunched.
    """

    def __init__(self, period_s: float, fn: Callable[[], None]) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.period_s = period_s
        self._fn = fn
        self._handle: asyncio.TimerHandle | None = None
        self._next = 0.0
        self.errors = 0
        self.ticks = 0

    def start(self) -> None:
        if self._handle is not None:
            return
        loop = asyncio.get_running_loop()
        self._next = loop.time() + self.period_s
        self._handle = loop.call_at(self._next, self._run, loop)

    def _run(self, loop: asyncio.AbstractEventLoop) -> None:
        self.ticks += 1
        try:
            self._fn()
        except Exception:
            self.errors += 1
            if self.errors == 1 or self.errors % 1000 == 0:
                _log.exception("periodic %s failed (%d times)", self._fn, self.errors)
        now = loop.time()
        self._next += self.period_s
        if self._next < now - self.period_s:
            self._next = now + self.period_s
        self._handle = loop.call_at(self._next, self._run, loop)

    def stop(self) -> None:
        if self._handle is not None:
            self._handle.cancel()
            self._handle = None


# -- fault injection ------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class FaultSpec:
    """Deliberate damage to a device's replies, counted per device (0 = off).

    Parsed from ``--faults`` text such as ``drop=10,corrupt=7,garbage=5,truncate=13``:
    every ``drop``-th reply is not sent; every ``corrupt``-th has its CRC flipped; every
    ``truncate``-th loses its second half; every ``garbage``-th is preceded by
    ``garbage_bytes`` random bytes.
    """

    drop: int = 0
    corrupt: int = 0
    truncate: int = 0
    garbage: int = 0
    garbage_bytes: int = 8

    def __post_init__(self) -> None:
        for name in ("drop", "corrupt", "truncate", "garbage", "garbage_bytes"):
            if getattr(self, name) < 0:
                raise ValueError(f"fault {name} must be >= 0")

    @property
    def active(self) -> bool:
        return bool(self.drop or self.corrupt or self.truncate or self.garbage)

    @classmethod
    def parse(cls, text: str | None) -> FaultSpec:
        """``"drop=10,corrupt=7"`` -> FaultSpec; ``None`` or ``""`` -> no faults."""
        if not text:
            return cls()
        values: dict[str, int] = {}
        for part in text.split(","):
            key, sep, value = part.strip().partition("=")
            key = key.strip().replace("-", "_")
            if not sep or key not in cls.__dataclass_fields__:
                known = ", ".join(cls.__dataclass_fields__)
                raise ValueError(f"bad fault {part!r}: expected KEY=N with KEY one of {known}")
            try:
                values[key] = int(value)
            except ValueError:
                raise ValueError(f"bad fault {part!r}: {value!r} is not an integer") from None
        return cls(**values)


@dataclass(slots=True)
class FaultCounters:
    replies: int = 0
    dropped: int = 0
    corrupted: int = 0
    truncated: int = 0
    garbage: int = 0


class ReplyFaults:
    """Apply a :class:`FaultSpec` to a stream of replies (seeded, so runs repeat)."""

    def __init__(self, spec: FaultSpec | None = None, seed: int = 0) -> None:
        self.spec = spec or FaultSpec()
        self._rng = random.Random(seed)
        self.counters = FaultCounters()

    def apply(self, replies: Iterable[bytes]) -> bytes:
        """The bytes to put on the wire for ``replies``."""
        out = bytearray()
        for reply in replies:
            out += self._one(reply)
        return bytes(out)

    def _one(self, reply: bytes) -> bytes:
        spec, c = self.spec, self.counters
        c.replies += 1
        n = c.replies
        if not spec.active:
            return reply
        prefix = b""
        if spec.garbage and n % spec.garbage == 0:
            c.garbage += 1
            prefix = bytes(self._rng.randrange(256) for _ in range(spec.garbage_bytes))
        if spec.drop and n % spec.drop == 0:
            c.dropped += 1
            return prefix
        if spec.truncate and n % spec.truncate == 0:
            c.truncated += 1
            return prefix + reply[: len(reply) // 2]
        if spec.corrupt and n % spec.corrupt == 0:
            c.corrupted += 1
            return prefix + reply[:-1] + bytes((reply[-1] ^ 0xFF,))
        return prefix + reply
