"""The CAN wheel-encoder profile: a DBC file plus a small signal mapping, and its E2E codec.

Sans-I/O: frames in and out are ``(arbitration_id, data)``; no python-can here.

Layout of the built-in profile (drivers/can/tb3_wheels.dbc, docs/can.md), all classic
8-byte frames, standard IDs, Intel byte order::

    byte   0    1    2    3    4    5    6         7
         +----+----+----+----+----+----+---------+-----+
    0x120| Ticks (int32)     | Vel int16 | cnt:4 . | CRC |  WHEEL_LEFT   20 ms, robot → host
    0x121| Ticks (int32)     | Vel int16 | cnt:4 . | CRC |  WHEEL_RIGHT  20 ms
    0x122|flags| Vbat u16 | % | rej |    | cnt:4 . | CRC |  ROBOT_STATUS 100 ms
    0x110| Linear  | Angular |         | cnt:4 . | CRC |  VELOCITY_COMMAND 20 ms, host → robot
    0x111|              (zero)           | cnt:4 . | CRC |  HEARTBEAT 100 ms
    0x112|torq|            (zero)        | cnt:4 . | CRC |  MOTOR_CONTROL on request
    0x1F0| X 0.5 mm| Y 0.5 mm| Yaw 1e-4 | cnt:4 . | CRC |  SIM_GROUND_TRUTH (emulator only)

E2E protection (in the spirit of AUTOSAR E2E profile 1): ``AliveCounter`` counts 0..15 per
frame ID; ``Crc`` is CRC-8 SAE J1850 (polynomial 0x1D, init 0xFF, final XOR 0xFF) over the
frame ID as two little-endian bytes followed by every payload byte except the CRC byte, so
a frame copied onto another ID fails too. A receiver drops a frame whose length differs
from the DBC, whose CRC is wrong, whose counter repeats, or whose counter jumps by more
than ``max_counter_delta`` (it resynchronises on that frame); gaps up to the limit are
accepted and counted as lost frames. Frames whose DBC message has no counter or CRC signal
are simply not checked for it, so any DBC works.
"""

from __future__ import annotations

import functools
import json
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import cantools

__all__ = [
    "DEFAULT_DBC",
    "CanCodec",
    "CanCodecCounters",
    "CanFrame",
    "CanProfile",
    "CanProtocolError",
    "ChecksumError",
    "CounterError",
    "DlcError",
    "crc8_j1850",
    "physical_limits",
    "unwrap_signed",
]

DEFAULT_DBC = Path(__file__).resolve().with_name("tb3_wheels.dbc")


# -- CRC-8 SAE J1850 ---------------------------------------------------------------------------
def _j1850_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_J1850 = _j1850_table()


def crc8_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850: poly 0x1D, init 0xFF, no reflection, final XOR 0xFF (check 0x4B)."""
    crc = 0xFF
    for b in data:
        crc = _J1850[crc ^ b]
    return crc ^ 0xFF


def unwrap_signed(previous: int, raw: int, bits: int) -> int:
    """Cumulative count: ``previous`` advanced by the shortest ``bits``-wide delta to ``raw``."""
    span = 1 << bits
    delta = (raw - previous) % span
    if delta >= span // 2:
        delta -= span
    return previous + delta


# -- errors: "the bus carried garbage" (counted, the frame dropped) --------------------------------
class CanProtocolError(Exception):
    """A frame failed a check; ``kind`` names the counter it is counted under."""

    kind = "decode_errors"


class DlcError(CanProtocolError):
    kind = "dlc_errors"


class ChecksumError(CanProtocolError):
    kind = "crc_errors"


class CounterError(CanProtocolError):
    """Repeated (``kind`` = "repeated") or jumping (``kind`` = "counter_jumps") alive counter."""

    def __init__(self, message: str, kind: str) -> None:
        super().__init__(message)
        self.kind = kind


# -- the mapping -----------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CanProfile:
    """Which DBC messages and signals mean what; every default describes tb3_wheels.dbc.

    A controller with another DBC needs only a different mapping (``CanProfile.load``):
    frame and signal names, ticks per wheel revolution, the factor from the DBC's velocity
    unit to rad/s, a sign per wheel (+1 when forward motion counts up), and optionally the
    wheel radius and separation (else those of the TurtleBot3 model). A frame name set to
    None is not used (no heartbeat, no status...).
    """

    dbc_path: Path = DEFAULT_DBC
    left_frame: str = "WHEEL_LEFT"
    right_frame: str = "WHEEL_RIGHT"
    ticks_signal: str = "Ticks"
    velocity_signal: str | None = "Velocity"
    ticks_per_rev: int = 4096  # XL430/XM430 encoder resolution
    velocity_to_rad_s: float = 1.0
    left_sign: int = 1
    right_sign: int = 1
    wheel_radius_m: float | None = None
    wheel_separation_m: float | None = None
    command_frame: str | None = "VELOCITY_COMMAND"
    linear_signal: str = "Linear"
    angular_signal: str = "Angular"
    heartbeat_frame: str | None = "HEARTBEAT"
    torque_frame: str | None = "MOTOR_CONTROL"
    torque_signal: str = "TorqueEnable"
    status_frame: str | None = "ROBOT_STATUS"
    uptime_signal: str | None = "Uptime"  # in status_frame, s mod 256: tells of a restart
    ground_truth_frame: str | None = "SIM_GROUND_TRUTH"
    counter_signal: str = "AliveCounter"
    crc_signal: str = "Crc"
    max_counter_delta: int = 2  # accept one lost frame between two good ones

    def __post_init__(self) -> None:
        if (
            self.ticks_per_rev <= 0
            or self.left_sign not in (1, -1)
            or self.right_sign not in (1, -1)
        ):
            raise ValueError("ticks_per_rev must be > 0 and the wheel signs ±1")
        if not 1 <= self.max_counter_delta <= 14:
            raise ValueError("max_counter_delta must be 1..14")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], base_dir: Path | None = None) -> CanProfile:
        """A profile from a dict (e.g. decoded JSON); ``dbc`` paths are relative to base_dir."""
        known = {f.name for f in fields(cls)}
        values = dict(mapping)
        if "dbc" in values:
            values["dbc_path"] = values.pop("dbc")
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown CAN profile keys {unknown}; known: {sorted(known)}")
        hints = typing.get_type_hints(cls)
        for key, value in values.items():  # JSON may hold any type (found by fuzzing)
            hint = hints[key]
            if not _fits(hint, value):
                kind = hint.__name__ if isinstance(hint, type) else str(hint)
                raise ValueError(f"CAN profile key {key!r} must be {kind}, not {value!r}")
        if "dbc_path" in values:
            path = Path(values["dbc_path"])
            values["dbc_path"] = path if path.is_absolute() or base_dir is None else base_dir / path
        return replace(cls(), **values)

    @classmethod
    def load(cls, path: str | Path) -> CanProfile:
        """A profile from a JSON file: ``{"dbc": "my.dbc", "ticks_per_rev": 8192, ...}``."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
        except (OSError, ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8,
            # or arrays nested thousands deep (found by fuzzing)
            raise ValueError(f"{p}: cannot read CAN profile: {exc}") from exc
        if not isinstance(doc, dict):
            raise ValueError(f"{p}: a CAN profile is a JSON object")
        return cls.from_mapping(doc, p.parent)


def _fits(hint: Any, value: Any) -> bool:
    """Whether a JSON value can stand for a field annotated ``hint`` (a bool is no number)."""
    union = typing.get_origin(hint) in (typing.Union, types.UnionType)
    for t in typing.get_args(hint) if union else (hint,):
        number = isinstance(value, int | float) and not isinstance(value, bool)
        if (
            (t is type(None) and value is None)
            or (t is Path and isinstance(value, str | Path))
            or (t is str and isinstance(value, str))
            or (t is int and number and isinstance(value, int))
            or (t is float and number)
        ):
            return True
    return False


# -- frames ----------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class CanFrame:
    """One decoded frame: DBC message name, physical signal values, its alive counter."""

    name: str
    arbitration_id: int
    data: bytes
    signals: Mapping[str, float]
    counter: int | None = None
    lost: int = 0  # frames missing just before this one (counter gap)

    def __repr__(self) -> str:
        return f"CanFrame({self.name} 0x{self.arbitration_id:03X} [{self.data.hex(' ')}] {dict(self.signals)})"


@dataclass(slots=True)
class CanCodecCounters:
    frames: int = 0
    unknown_ids: int = 0
    dlc_errors: int = 0
    crc_errors: int = 0
    repeated: int = 0
    counter_jumps: int = 0
    lost_frames: int = 0
    decode_errors: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @property
    def rejected(self) -> int:
        return (
            self.dlc_errors
            + self.crc_errors
            + self.repeated
            + self.counter_jumps
            + self.decode_errors
        )


@dataclass(slots=True)
class _Message:
    """One DBC message with where its E2E fields sit."""

    db: Any  # cantools Message
    counter: Any | None  # cantools Signal
    crc_byte: int | None


@functools.lru_cache(maxsize=16)
def _load_dbc(path: str) -> Any:
    """A parsed DBC (cached: cantools takes milliseconds per file; the objects are only read)."""
    try:
        db = cantools.database.load_file(path, database_format="dbc")
    except (OSError, cantools.database.UnsupportedDatabaseFormatError, ValueError) as exc:
        raise ValueError(f"cannot load DBC {path}: {exc}") from exc
    if not isinstance(db, cantools.database.can.Database):
        raise ValueError(f"{path} is not a CAN database")
    return db


class CanCodec:
    """Encode and check frames of a profile; one instance per endpoint (it keeps counters).

    ``encode(name, signals)`` → ``(arbitration_id, data)`` with the next alive counter and
    the CRC filled in. ``decode(arbitration_id, data)`` → :class:`CanFrame`, ``None`` for an
    ID the DBC does not know, or raises a :class:`CanProtocolError` (also counted).
    """

    def __init__(self, profile: CanProfile | None = None) -> None:
        self.profile = profile or CanProfile()
        self.db = _load_dbc(str(self.profile.dbc_path))
        self._by_name: dict[str, _Message] = {}
        self._by_id: dict[int, _Message] = {}
        for msg in self.db.messages:
            entry = _Message(
                msg, self._signal(msg, self.profile.counter_signal), self._crc_byte(msg)
            )
            self._by_name[msg.name] = entry
            if not msg.is_extended_frame:
                self._by_id[msg.frame_id] = entry
            else:
                self._by_id[msg.frame_id | 0x8000_0000] = entry
        self._tx_counter: dict[int, int] = {}
        self._rx_counter: dict[int, int] = {}
        self.counters = CanCodecCounters()
        self._check_mapping()

    # -- introspection ---------------------------------------------------------------------------
    def message(self, name: str) -> Any:
        try:
            return self._by_name[name].db
        except KeyError:
            raise ValueError(f"DBC {self.profile.dbc_path.name} has no message {name!r}") from None

    def has(self, name: str | None) -> bool:
        return name is not None and name in self._by_name

    def frame_id(self, name: str) -> int:
        return int(self.message(name).frame_id)

    def period_s(self, name: str, default: float) -> float:
        """The DBC's GenMsgCycleTime of a message in seconds, else ``default``."""
        cycle = self.message(name).cycle_time
        return cycle / 1000.0 if cycle else default

    def signal_bits(self, name: str, signal: str) -> int:
        return int(self.message(name).get_signal_by_name(signal).length)

    # -- encode ------------------------------------------------------------------------------------
    def encode(self, name: str, signals: Mapping[str, float] | None = None) -> tuple[int, bytes]:
        """Wire bytes of message ``name``; signals not given are 0, counter and CRC are added."""
        entry = self._by_name.get(name)
        if entry is None:
            raise ValueError(f"DBC has no message {name!r}")
        msg = entry.db
        values: dict[str, float] = {s.name: 0 for s in msg.signals}
        values.update(signals or {})
        if entry.counter is not None:
            c = self._tx_counter.get(msg.frame_id, -1)
            c = (c + 1) % (1 << entry.counter.length)
            self._tx_counter[msg.frame_id] = c
            values[entry.counter.name] = c
        data = bytearray(msg.encode(values, scaling=True, padding=False, strict=True))
        if entry.crc_byte is not None:
            data[entry.crc_byte] = self._crc(msg.frame_id, data, entry.crc_byte)
        return int(msg.frame_id), bytes(data)

    # -- decode ------------------------------------------------------------------------------------
    def decode(
        self, arbitration_id: int, data: bytes, is_extended_id: bool = False
    ) -> CanFrame | None:
        key = arbitration_id | (0x8000_0000 if is_extended_id else 0)
        entry = self._by_id.get(key)
        if entry is None:
            self.counters.unknown_ids += 1
            return None
        try:
            frame = self._check(entry, bytes(data))
        except CanProtocolError as exc:
            setattr(self.counters, exc.kind, getattr(self.counters, exc.kind) + 1)
            raise
        self.counters.frames += 1
        self.counters.lost_frames += frame.lost
        return frame

    def resync(self, name: str | None = None) -> None:
        """Forget the receive counters (after a timeout or reconnect: the next frame syncs)."""
        if name is None:
            self._rx_counter.clear()
        else:
            self._rx_counter.pop(self.frame_id(name), None)

    def _check(self, entry: _Message, data: bytes) -> CanFrame:
        msg = entry.db
        if len(data) != msg.length:
            raise DlcError(f"{msg.name}: {len(data)} bytes, the DBC says {msg.length}")
        if entry.crc_byte is not None:
            expect = self._crc(msg.frame_id, data, entry.crc_byte)
            if data[entry.crc_byte] != expect:
                raise ChecksumError(
                    f"{msg.name}: CRC 0x{data[entry.crc_byte]:02X}, expected 0x{expect:02X}"
                )
        try:
            signals = msg.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools raises several types for bad payloads
            raise CanProtocolError(f"{msg.name}: {exc}") from exc
        counter, lost = None, 0
        if entry.counter is not None:
            counter = int(signals[entry.counter.name])
            lost = self._check_counter(msg, counter, 1 << entry.counter.length)
        return CanFrame(msg.name, int(msg.frame_id), data, signals, counter, lost)

    def _check_counter(self, msg: Any, counter: int, span: int) -> int:
        last = self._rx_counter.get(msg.frame_id)
        self._rx_counter[msg.frame_id] = counter
        if last is None:
            return 0  # first frame (or first after resync) defines the sequence
        delta = (counter - last) % span
        if delta == 0:
            raise CounterError(f"{msg.name}: alive counter {counter} repeated", "repeated")
        if delta > self.profile.max_counter_delta:
            raise CounterError(
                f"{msg.name}: alive counter jumped {last} → {counter}", "counter_jumps"
            )
        return delta - 1

    # -- internals ---------------------------------------------------------------------------------
    def _crc(self, frame_id: int, data: bytes | bytearray, crc_byte: int) -> int:
        ident = (frame_id & 0xFFFF).to_bytes(2, "little")
        return crc8_j1850(ident + bytes(data[:crc_byte]) + bytes(data[crc_byte + 1 :]))

    def _signal(self, msg: Any, name: str) -> Any | None:
        for s in msg.signals:
            if s.name == name:
                return s
        return None

    def _crc_byte(self, msg: Any) -> int | None:
        s = self._signal(msg, self.profile.crc_signal)
        if s is None:
            return None
        if s.length != 8 or s.start % 8 != 0 or s.is_signed or s.scale != 1 or s.offset != 0:
            raise ValueError(f"{msg.name}.{s.name}: a CRC signal must be one whole unsigned byte")
        return int(s.start // 8)

    def _check_mapping(self) -> None:
        p = self.profile
        needed = [(p.left_frame, p.ticks_signal), (p.right_frame, p.ticks_signal)]
        if p.velocity_signal is not None:
            needed += [(p.left_frame, p.velocity_signal), (p.right_frame, p.velocity_signal)]
        if p.command_frame is not None:
            needed += [(p.command_frame, p.linear_signal), (p.command_frame, p.angular_signal)]
        if p.torque_frame is not None:
            needed.append((p.torque_frame, p.torque_signal))
        for frame, signal in needed:
            entry = self._by_name.get(frame)
            if entry is None or self._signal(entry.db, signal) is None:
                raise ValueError(
                    f"DBC {p.dbc_path.name}: the profile needs signal {frame}.{signal}"
                )


def physical_limits(codec: CanCodec, frame: str, signal: str) -> tuple[float, float]:
    """(min, max) physical range of a signal as the DBC declares it (±inf when it does not)."""
    s = codec.message(frame).get_signal_by_name(signal)
    lo = s.minimum if s.minimum is not None else -math.inf
    hi = s.maximum if s.maximum is not None else math.inf
    return float(lo), float(hi)
