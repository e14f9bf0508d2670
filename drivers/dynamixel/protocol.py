"""DYNAMIXEL Protocol 2.0 codec, sans-I/O: packet encoding, CRC-16, byte stuffing, streaming decode.

Wire layout (docs/protocols/dynamixel.md §1; every §N in this module is a section of that page),
all multi-byte fields little-endian::

    instruction:  FF FF FD 00 | ID | LEN_L LEN_H | INST | P1 .. Pn      | CRC_L CRC_H
    status:       FF FF FD 00 | ID | LEN_L LEN_H | 0x55 | ERR | P1 .. Pn | CRC_L CRC_H
                  `- header -'                    `------ LEN bytes, CRC included ------'

LEN counts INST through CRC after stuffing, so a packet is LEN + 7 bytes. The same codec serves
the client (drivers) and the device emulators (firmware_sim), so it encodes and decodes both kinds.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum

from drivers.dynamixel.errors import ProtocolError, StatusError

__all__ = [
    "BROADCAST_ID",
    "CLEAR_ERROR",
    "CLEAR_MULTI_TURN",
    "HEADER",
    "MAX_ID",
    "MAX_LENGTH",
    "MIN_STATUS_SIZE",
    "RESET_ALL",
    "RESET_EXCEPT_ID",
    "RESET_EXCEPT_ID_BAUD",
    "BACKUP_RESTORE",
    "BACKUP_STORE",
    "DecoderCounters",
    "Instruction",
    "Packet",
    "PacketDecoder",
    "action",
    "add_stuffing",
    "bulk_read",
    "bulk_write",
    "clear",
    "control_table_backup",
    "crc16",
    "decode_fast_sync_read",
    "decode_packet",
    "encode_fast_sync_read_status",
    "encode_packet",
    "encode_status",
    "factory_reset",
    "fast_bulk_read",
    "fast_sync_read",
    "ping",
    "read",
    "reboot",
    "reg_write",
    "remove_stuffing",
    "sync_read",
    "sync_write",
    "write",
]

HEADER = b"\xff\xff\xfd\x00"  # header + reserved byte, §1
_PATTERN = b"\xff\xff\xfd"  # what stuffing protects against, §4
_STUFFED = b"\xff\xff\xfd\xfd"
BROADCAST_ID = 0xFE
MAX_ID = 0xFC  # valid device IDs are 0..252; 0xFD and 0xFF never are (§1)
MAX_LENGTH = 1024  # largest LEN the SDK accepts on receive (§1, §4)
MIN_STATUS_SIZE = 11  # §1


class Instruction(IntEnum):
    """Instruction codes, §5."""

    PING = 0x01
    READ = 0x02
    WRITE = 0x03
    REG_WRITE = 0x04
    ACTION = 0x05
    FACTORY_RESET = 0x06
    REBOOT = 0x08
    CLEAR = 0x10
    CONTROL_TABLE_BACKUP = 0x20
    STATUS = 0x55
    SYNC_READ = 0x82
    SYNC_WRITE = 0x83
    FAST_SYNC_READ = 0x8A
    BULK_READ = 0x92
    BULK_WRITE = 0x93
    FAST_BULK_READ = 0x9A


# Factory Reset P1 (§5).
RESET_ALL = 0xFF
RESET_EXCEPT_ID = 0x01
RESET_EXCEPT_ID_BAUD = 0x02
# Clear P1 + the fixed key bytes that must follow it (§5).
CLEAR_MULTI_TURN = 0x01
CLEAR_ERROR = 0x02
_CLEAR_KEYS = {CLEAR_MULTI_TURN: b"\x44\x58\x4c\x22", CLEAR_ERROR: b"\x45\x52\x43\x4c"}
# Control Table Backup P1 + key "CTRL" (§5, newer e-Manual).
BACKUP_STORE = 0x01
BACKUP_RESTORE = 0x02
_BACKUP_KEY = b"\x43\x54\x52\x4c"


# -- CRC-16 (§2): poly 0x8005, init 0, MSB first, no final XOR ------------------------------------
def _make_crc_table() -> tuple[int, ...]:
    table = []
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x8005) if crc & 0x8000 else (crc << 1)
        table.append(crc & 0xFFFF)
    return tuple(table)


_CRC_TABLE = _make_crc_table()


def crc16(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-16/BUYPASS of ``data``, continuing from ``crc`` (so it can run over pieces)."""
    table = _CRC_TABLE
    for byte in data:
        # (crc >> 8) ^ byte is already < 256; the table entry keeps the result in 16 bits
        # once the shifted-out high byte is masked off.
        crc = ((crc << 8) & 0xFFFF) ^ table[(crc >> 8) ^ byte]
    return crc


# -- byte stuffing (§4) ---------------------------------------------------------------------------
def add_stuffing(region: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in ``region`` (INST through the last parameter)."""
    # Occurrences of FF FF FD cannot overlap (FD is not FF), so a left-to-right replace is
    # exactly the e-manual's sequential rule.
    return region.replace(_PATTERN, _STUFFED) if _PATTERN in region else region


def remove_stuffing(region: bytes) -> bytes:
    """Undo :func:`add_stuffing`; an unstuffed FF FF FD (Python SDK tx bug) passes unchanged."""
    return region.replace(_STUFFED, _PATTERN) if _STUFFED in region else region


# -- values ---------------------------------------------------------------------------------------
def _check_id(id: int, *, broadcast: bool = True) -> None:
    if not (0 <= id <= MAX_ID or (broadcast and id == BROADCAST_ID)):
        allowed = "0..252 or 254 (broadcast)" if broadcast else "0..252"
        raise ValueError(f"DYNAMIXEL ID must be {allowed}, got {id}")


def _u16(value: int, what: str) -> bytes:
    if not 0 <= value <= 0xFFFF:
        raise ValueError(f"{what} must be 0..65535, got {value}")
    return value.to_bytes(2, "little")


@dataclass(frozen=True, slots=True)
class Packet:
    """One instruction or status packet, with its parameters unstuffed.

    For a status packet (instruction 0x55) ``params[0]`` is the ERR byte; ``error`` and ``data``
    split it off.
    """

    id: int
    instruction: int
    params: bytes = b""

    def __post_init__(self) -> None:
        _check_id(self.id)
        if not 0 <= self.instruction <= 0xFF:
            raise ValueError(f"instruction must be 0..255, got {self.instruction}")
        if not isinstance(self.params, bytes):
            object.__setattr__(self, "params", bytes(self.params))
        if self.instruction == Instruction.STATUS and not self.params:
            raise ValueError("a status packet needs at least its ERR byte")

    @property
    def is_status(self) -> bool:
        return self.instruction == Instruction.STATUS

    @property
    def error(self) -> int:
        """The status ERR byte (§6)."""
        if not self.is_status:
            raise ValueError("only a status packet has an error byte")
        return self.params[0]

    @property
    def data(self) -> bytes:
        """Status parameters after the ERR byte."""
        if not self.is_status:
            raise ValueError("only a status packet has status data")
        return self.params[1:]

    @property
    def status_error(self) -> StatusError | None:
        """The ERR byte as a typed error, or ``None`` when it is 0."""
        err = self.error
        return StatusError(err, id=self.id) if err else None

    def encode(self) -> bytes:
        """Wire bytes of this packet (stuffed, with CRC)."""
        return encode_packet(self.id, self.instruction, self.params)

    def __repr__(self) -> str:
        try:
            name = Instruction(self.instruction).name
        except ValueError:
            name = f"0x{self.instruction:02X}"
        return f"Packet(id={self.id}, instruction={name}, params={self.params.hex(' ') or '-'})"


# -- encoding -------------------------------------------------------------------------------------
def encode_packet(id: int, instruction: int, params: bytes = b"", *, stuff: bool = True) -> bytes:
    """Frame ``params`` as a packet: stuffing (§4), LEN, CRC (§2).

    ``stuff=False`` sends FF FF FD in the parameters as is, as the Python SDK does (§4);
    it exists to test receivers and is never needed otherwise.
    """
    _check_id(id)
    if not 0 <= instruction <= 0xFF:
        raise ValueError(f"instruction must be 0..255, got {instruction}")
    region = bytes((instruction,)) + bytes(params)
    if stuff:
        region = add_stuffing(region)
    length = len(region) + 2
    if length > 0xFFFF:
        raise ValueError(f"packet too long: LEN {length} > 65535")
    body = HEADER + bytes((id, length & 0xFF, length >> 8)) + region
    crc = crc16(body)
    return body + bytes((crc & 0xFF, crc >> 8))


def encode_status(id: int, error: int = 0, data: bytes = b"") -> bytes:
    """A status packet from device ``id``: ERR byte then ``data`` (stuffed, as D2A does, §4)."""
    if not 0 <= error <= 0xFF:
        raise ValueError(f"status error byte must be 0..255, got {error}")
    return encode_packet(id, Instruction.STATUS, bytes((error,)) + bytes(data))


def encode_fast_sync_read_status(replies: Iterable[tuple[int, int, bytes]]) -> bytes:
    """The single Fast Sync Read reply for ``(id, error, data)`` devices, in order (§9).

    Layout: ``55 | ERR1 ID1 D1 CRC1 | ... | ERRk IDk Dk CRC``; each CRC is the running CRC of the
    packet so far, the last one the ordinary packet CRC. Not stuffed (§4).
    """
    replies = list(replies)
    if not replies:
        raise ValueError("a Fast Sync Read reply needs at least one device")
    sizes = {len(data) for _, _, data in replies}
    if len(sizes) != 1:
        raise ValueError("every device of a Fast Sync Read reply sends the same length")
    length = 1 + sum(len(data) + 4 for _, _, data in replies)
    if length > 0xFFFF:
        raise ValueError(f"packet too long: LEN {length} > 65535")
    out = bytearray(HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, Instruction.STATUS)))
    crc = crc16(out)
    for id, error, data in replies:
        _check_id(id, broadcast=False)
        if not 0 <= error <= 0xFF:
            raise ValueError(f"status error byte must be 0..255, got {error}")
        block = bytes((error, id)) + bytes(data)
        crc = crc16(block, crc)
        out += block
        out += bytes((crc & 0xFF, crc >> 8))
        crc = crc16(out[-2:], crc)
    return bytes(out)


def ping(id: int) -> bytes:
    return encode_packet(id, Instruction.PING)


def read(id: int, address: int, length: int) -> bytes:
    return encode_packet(id, Instruction.READ, _u16(address, "address") + _u16(length, "length"))


def write(id: int, address: int, data: bytes) -> bytes:
    return encode_packet(id, Instruction.WRITE, _u16(address, "address") + bytes(data))


def reg_write(id: int, address: int, data: bytes) -> bytes:
    return encode_packet(id, Instruction.REG_WRITE, _u16(address, "address") + bytes(data))


def action(id: int) -> bytes:
    return encode_packet(id, Instruction.ACTION)


def factory_reset(id: int, mode: int = RESET_ALL) -> bytes:
    if mode not in (RESET_ALL, RESET_EXCEPT_ID, RESET_EXCEPT_ID_BAUD):
        raise ValueError(f"factory reset mode must be 0xFF, 0x01 or 0x02, got {mode:#x}")
    return encode_packet(id, Instruction.FACTORY_RESET, bytes((mode,)))


def reboot(id: int) -> bytes:
    return encode_packet(id, Instruction.REBOOT)


def clear(id: int, mode: int = CLEAR_MULTI_TURN) -> bytes:
    """Clear: multi-turn position (0x01) or, in the C++ SDK, the error state (0x02); §5."""
    try:
        key = _CLEAR_KEYS[mode]
    except KeyError:
        raise ValueError(f"clear mode must be 0x01 or 0x02, got {mode:#x}") from None
    return encode_packet(id, Instruction.CLEAR, bytes((mode,)) + key)


def control_table_backup(id: int, mode: int = BACKUP_STORE) -> bytes:
    if mode not in (BACKUP_STORE, BACKUP_RESTORE):
        raise ValueError(f"backup mode must be 0x01 (store) or 0x02 (restore), got {mode:#x}")
    return encode_packet(id, Instruction.CONTROL_TABLE_BACKUP, bytes((mode,)) + _BACKUP_KEY)


def _id_list(ids: Iterable[int]) -> bytes:
    ids = list(ids)
    if not ids:
        raise ValueError("at least one device ID is needed")
    if len(set(ids)) != len(ids):
        raise ValueError(f"device IDs must be distinct, got {ids}")
    for id in ids:
        _check_id(id, broadcast=False)
    return bytes(ids)


def sync_read(address: int, length: int, ids: Iterable[int]) -> bytes:
    params = _u16(address, "address") + _u16(length, "length") + _id_list(ids)
    return encode_packet(BROADCAST_ID, Instruction.SYNC_READ, params)


def fast_sync_read(address: int, length: int, ids: Iterable[int]) -> bytes:
    params = _u16(address, "address") + _u16(length, "length") + _id_list(ids)
    return encode_packet(BROADCAST_ID, Instruction.FAST_SYNC_READ, params)


def sync_write(address: int, length: int, data_by_id: Mapping[int, bytes]) -> bytes:
    params = bytearray(_u16(address, "address") + _u16(length, "length"))
    _id_list(data_by_id)
    for id, data in data_by_id.items():
        if len(data) != length:
            raise ValueError(f"sync write of {length} bytes: ID {id} has {len(data)}")
        params.append(id)
        params += data
    return encode_packet(BROADCAST_ID, Instruction.SYNC_WRITE, bytes(params))


def _bulk_read_params(requests: Iterable[tuple[int, int, int]]) -> bytes:
    requests = list(requests)
    _id_list(id for id, _, _ in requests)
    params = bytearray()
    for id, address, length in requests:
        params.append(id)
        params += _u16(address, "address") + _u16(length, "length")
    return bytes(params)


def bulk_read(requests: Iterable[tuple[int, int, int]]) -> bytes:
    """Bulk Read of ``(id, address, length)`` triples, one per device (§5)."""
    return encode_packet(BROADCAST_ID, Instruction.BULK_READ, _bulk_read_params(requests))


def fast_bulk_read(requests: Iterable[tuple[int, int, int]]) -> bytes:
    """Fast Bulk Read; its parameter layout is assumed to be Bulk Read's (UNCONFIRMED, §5)."""
    return encode_packet(BROADCAST_ID, Instruction.FAST_BULK_READ, _bulk_read_params(requests))


def bulk_write(requests: Iterable[tuple[int, int, bytes]]) -> bytes:
    """Bulk Write of ``(id, address, data)`` triples, one per device (§5)."""
    requests = list(requests)
    _id_list(id for id, _, _ in requests)
    params = bytearray()
    for id, address, data in requests:
        params.append(id)
        params += _u16(address, "address") + _u16(len(data), "length") + bytes(data)
    return encode_packet(BROADCAST_ID, Instruction.BULK_WRITE, bytes(params))


# -- decoding -------------------------------------------------------------------------------------
@dataclass(slots=True)
class DecoderCounters:
    """What a :class:`PacketDecoder` has seen. Every discarded byte is counted somewhere."""

    packets: int = 0  # valid packets produced
    crc_errors: int = 0  # a complete frame whose CRC did not match
    length_errors: int = 0  # LEN too small for the packet kind, or larger than allowed
    header_errors: int = 0  # FF FF FD with a reserved byte not 0, or an impossible ID
    garbage_bytes: int = 0  # bytes dropped while looking for a header (incl. after errors)
    truncated: int = 0  # partial packets dropped by reset()
    overflows: int = 0  # packets dropped because nobody took them (pending queue full)

    @property
    def errors(self) -> int:
        return self.crc_errors + self.length_errors + self.header_errors + self.truncated


class PacketDecoder:
    """Streaming decoder: ``feed(bytes)``, then ``next()`` or iterate for complete packets.

    Framing follows the SDK receiver (§4): a header is FF FF FD 00 (so a stuffed
    FF FF FD FD is never a header), the ID must be 0..252 or 0xFE, LEN at least 3 (4 for a
    status) and at most ``max_buffer - 7``. Any failure, including a CRC mismatch, drops one byte
    and searches again, so a real packet hidden inside a broken one is still found. Parameters
    are unstuffed after the CRC check, except in a status from 0xFE (Fast Sync Read, which is not
    stuffed, §4); unstuffed parameters (Python SDK) decode too.

    Bounded: between calls the buffer holds at most one incomplete packet (``max_buffer`` bytes)
    and at most ``max_pending`` decoded packets wait; older ones are dropped and counted.
    """

    def __init__(self, max_buffer: int = MAX_LENGTH + 7, *, max_pending: int = 256) -> None:
        if max_buffer < MIN_STATUS_SIZE:
            raise ValueError(f"max_buffer must hold a minimal packet ({MIN_STATUS_SIZE} bytes)")
        if max_pending < 1:
            raise ValueError("max_pending must be at least 1")
        self.max_buffer = max_buffer
        self.max_length = max_buffer - 7
        self.max_pending = max_pending
        self.counters = DecoderCounters()
        self._buf = bytearray()
        self._pending: deque[Packet] = deque()

    @property
    def buffered(self) -> int:
        """Bytes held while waiting for the rest of a packet."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> None:
        self._buf += data
        self._parse()

    def next(self) -> Packet | None:
        return self._pending.popleft() if self._pending else None

    def __iter__(self) -> Iterator[Packet]:
        while self._pending:
            yield self._pending.popleft()

    def reset(self) -> int:
        """Drop buffered bytes (a partial packet counts as truncated) and waiting packets.

        Returns the number of bytes and packets discarded, e.g. to count stale input.
        """
        dropped = len(self._buf) + len(self._pending)
        if self._buf.startswith(HEADER):
            self.counters.truncated += 1
        else:
            self.counters.garbage_bytes += len(self._buf)
        self._buf.clear()
        self._pending.clear()
        return dropped

    def _emit(self, packet: Packet) -> None:
        if len(self._pending) >= self.max_pending:
            self._pending.popleft()
            self.counters.overflows += 1
        self._pending.append(packet)
        self.counters.packets += 1

    def _parse(self) -> None:
        buf = self._buf
        counters = self.counters
        pos = 0
        end = len(buf)
        while True:
            start = buf.find(_PATTERN, pos)
            if start < 0:
                # Keep a trailing FF or FF FF: it may be the start of the next header.
                keep = 2 if buf.endswith(b"\xff\xff") else 1 if buf.endswith(b"\xff") else 0
                counters.garbage_bytes += max(0, end - keep - pos)
                pos = max(pos, end - keep)
                break
            counters.garbage_bytes += start - pos
            pos = start
            if end - start < 7:
                break  # need ID and LEN before deciding anything
            consumed = self._try_packet(buf, start, end)
            if consumed == 0:
                break  # a plausible packet, not complete yet
            if consumed < 0:
                counters.garbage_bytes += 1
                pos = start + 1
            else:
                pos = start + consumed
        if pos:
            del buf[:pos]

    def _try_packet(self, buf: bytearray, start: int, end: int) -> int:
        """Decode the candidate at ``start``: bytes consumed, 0 if incomplete, -1 if invalid."""
        reserved = buf[start + 3]
        if reserved != 0x00:
            # FF FF FD FD is stuffing inside some packet; anything else is a corrupt header.
            if reserved != 0xFD:
                self.counters.header_errors += 1
            return -1
        id = buf[start + 4]
        if id > MAX_ID and id != BROADCAST_ID:
            self.counters.header_errors += 1
            return -1
        length = buf[start + 5] | (buf[start + 6] << 8)
        if length < 3 or length > self.max_length:
            self.counters.length_errors += 1
            return -1
        total = length + 7
        if end - start < total:
            return 0
        instruction = buf[start + 7]
        if instruction == Instruction.STATUS and length < 4:
            self.counters.length_errors += 1
            return -1
        crc_at = start + total - 2
        if crc16(memoryview(buf)[start:crc_at]) != buf[crc_at] | (buf[crc_at + 1] << 8):
            self.counters.crc_errors += 1
            return -1
        region = bytes(buf[start + 7 : crc_at])
        if not (instruction == Instruction.STATUS and id == BROADCAST_ID):
            region = remove_stuffing(region)
        self._emit(Packet(id, instruction, region[1:]))
        return total


def decode_packet(data: bytes) -> Packet:
    """Decode exactly one complete packet; raise :class:`ProtocolError` if ``data`` is not one."""
    decoder = PacketDecoder(max(len(data), MIN_STATUS_SIZE))
    decoder.feed(data)
    packet = decoder.next()
    if packet is None or decoder.buffered or decoder.next() is not None:
        c = decoder.counters
        raise ProtocolError(
            f"not one valid DYNAMIXEL packet ({len(data)} bytes: crc errors {c.crc_errors}, "
            f"length errors {c.length_errors}, garbage {c.garbage_bytes}): {bytes(data).hex(' ')}"
        )
    if stray := decoder.counters.garbage_bytes:
        raise ProtocolError(f"{stray} stray bytes around the packet: {bytes(data).hex(' ')}")
    return packet


def decode_fast_sync_read(
    packet: Packet, length: int | None = None
) -> dict[int, tuple[int, bytes]]:
    """Split a Fast Sync Read reply into ``{id: (error, data)}`` (§9).

    ``length`` is the requested data length; without it, it is inferred as the only block size
    whose inner running CRCs all check. Raises :class:`ProtocolError` on a malformed reply.
    """
    if not packet.is_status or packet.id != BROADCAST_ID:
        raise ProtocolError(f"not a Fast Sync Read reply: {packet!r}")
    params = packet.params
    span = len(params) + 2  # the packet's own CRC closes the last block
    sizes = [length + 4] if length is not None else range(5, span + 1)
    for block in sizes:
        if span % block:
            continue
        result = _split_fast_sync_read(params, block)
        if result is not None:
            return result
    raise ProtocolError(f"Fast Sync Read reply with inconsistent blocks or CRCs: {packet!r}")


def _split_fast_sync_read(params: bytes, block: int) -> dict[int, tuple[int, bytes]] | None:
    length = len(params) + 3
    head = HEADER + bytes((BROADCAST_ID, length & 0xFF, length >> 8, Instruction.STATUS))
    crc = crc16(head)
    out: dict[int, tuple[int, bytes]] = {}
    for offset in range(0, len(params) + 2, block):
        chunk = params[offset : offset + block - 2]
        crc = crc16(chunk, crc)
        inner = params[offset + block - 2 : offset + block]
        if inner:  # the last block's CRC was already checked by the decoder
            if inner[0] | (inner[1] << 8) != crc:
                return None
            crc = crc16(inner, crc)
        id = chunk[1]
        if id > MAX_ID or id in out:
            return None
        out[id] = (chunk[0], bytes(chunk[2:]))
    return out
