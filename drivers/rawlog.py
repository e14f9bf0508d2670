"""The raw-log format: every byte a serial device sent and was sent, with its time.

``tb3-bridge sim|run --record-raw DIR`` writes one file per serial device, ``DIR/<device>.tb3raw``
(:class:`RawLogWriter`, handed to each port as its tap: :func:`drivers.serial_io.open_serial`);
``python -m firmware_sim --replay-raw DIR`` plays the device's bytes back onto PTYs
(firmware_sim/raw_replay.py, :func:`read_raw`).

File format (version 1), one file per device:
    line 1: a JSON object and "\\n": {"format": "tb3-raw", "version": 1, "device": the port
            path it was recorded from, "baudrate": n}
    then records: RAW_HEADER ``<dBI`` (13 bytes, little-endian): epoch seconds (float64),
    kind (RAW_RX 0 = device→host, RAW_TX 1 = host→device, RAW_OPEN 2 = the port was
    (re)opened, no data), length (uint32); followed by ``length`` bytes of data.
"""

from __future__ import annotations

import json
import math
import re
import struct
import time
from pathlib import Path
from typing import IO, Any

from drivers.serial_io import Tap

__all__ = [
    "RAW_HEADER",
    "RAW_OPEN",
    "RAW_RX",
    "RAW_SUFFIX",
    "RAW_TX",
    "RawLogWriter",
    "encode_raw_header",
    "read_raw",
]

RAW_HEADER = struct.Struct("<dBI")
RAW_RX, RAW_TX, RAW_OPEN = 0, 1, 2
RAW_SUFFIX = ".tb3raw"
RAW_FORMAT = "tb3-raw"
_KINDS = {"rx": RAW_RX, "tx": RAW_TX}


def encode_raw_header(device: str, baudrate: int) -> bytes:
    """The first line of a raw file."""
    doc = {"format": RAW_FORMAT, "version": 1, "device": device, "baudrate": baudrate}
    return json.dumps(doc).encode() + b"\n"


def read_raw(path: str | Path) -> tuple[dict[str, Any], list[tuple[float, int, bytes]]]:
    """One raw file → (header dict, [(epoch_s, kind, data), ...]) in file order.

    A record cut short at the end (recording interrupted) is dropped; a file that does not
    start with a tb3-raw header is a ValueError.
    """
    blob = Path(path).read_bytes()
    nl = blob.find(b"\n")
    try:
        header = json.loads(blob[:nl]) if nl > 0 else None
    except ValueError:
        header = None
    if not isinstance(header, dict) or header.get("format") != RAW_FORMAT:
        raise ValueError(f"{path}: not a {RAW_FORMAT} recording")
    out: list[tuple[float, int, bytes]] = []
    pos = nl + 1
    while pos + RAW_HEADER.size <= len(blob):
        stamp, kind, n = RAW_HEADER.unpack_from(blob, pos)
        pos += RAW_HEADER.size
        if pos + n > len(blob) or not math.isfinite(stamp):
            break
        out.append((stamp, kind, blob[pos : pos + n]))
        pos += n
    return header, out


class RawLogWriter:
    """Writes the bytes of every port it is the tap of: ``open_serial(path, baud, tap=w.tap)``.

    Each port gets ``directory/<name>.tb3raw`` (name from the port path: ``/dev/ttyACM0`` →
    ``ttyACM0``; two ports of the same name → ``name-2``); a reopened port appends to the
    same file after a RAW_OPEN record. ``bytes`` counts the data written per file name.
    """

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, IO[bytes]] = {}
        self._names: dict[str, str] = {}
        self.bytes: dict[str, int] = {}
        self._closed = False

    def tap(self, path: str, baudrate: int) -> Tap:
        """The tap of one newly opened port (a :data:`drivers.serial_io.TapFactory`)."""
        opened = [time.time()]  # the RAW_OPEN record goes out with the first byte (if any)

        def tap(direction: str, stamp: float, data: bytes) -> None:
            fh = self._file(path, baudrate)
            if fh is None:
                return
            if opened:
                fh.write(RAW_HEADER.pack(opened.pop(), RAW_OPEN, 0))
            fh.write(RAW_HEADER.pack(stamp, _KINDS[direction], len(data)) + data)
            self.bytes[self._names[path]] += len(data)

        return tap

    def _file(self, path: str, baudrate: int) -> IO[bytes] | None:
        if self._closed:
            return None
        fh = self._files.get(path)
        if fh is None:
            name = self._unique_name(path)
            fh = (self.directory / (name + RAW_SUFFIX)).open("wb")
            fh.write(encode_raw_header(path, baudrate))
            self._files[path] = fh
            self.bytes[name] = 0
        return fh

    def _unique_name(self, path: str) -> str:
        base = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).name) or "device"
        name, n = base, 1
        while name in self._names.values():
            n += 1
            name = f"{base}-{n}"
        self._names[path] = name
        return name

    def close(self) -> None:
        """Close every file; bytes tapped afterwards are not written."""
        self._closed = True
        for fh in self._files.values():
            fh.close()

    def __enter__(self) -> RawLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
