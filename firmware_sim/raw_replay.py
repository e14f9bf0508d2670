"""Play recorded device byte streams back onto PTYs (``python -m firmware_sim --replay-raw DIR``).

``tb3-bridge sim|run --record-raw DIR`` (drivers/rawlog.py, RawLogWriter) writes one file per
serial device, ``DIR/<device>.tb3raw``; this module is the other end: every file becomes a
PTY whose symlink is ``<link dir>/<device>``, and the bytes the device sent (RAW_RX records)
are written to it at their original pace, so a bridge can be run against a real robot's
recorded bytes. A recording cannot answer new requests: bytes a client writes are counted
and dropped. Two ways to pace:

- lockstep (default): each device's recording is a sequence of host writes and device
  replies; each recorded host write waits for the client's next write, and the replies after
  it go out at their recorded delays from that moment (so a DYNAMIXEL driver, which drops
  input that arrives before its request, gets its status packets, and a lidar streams at its
  own pace after the 'b' that started it). A client that does not write stalls the replay
  for at most ``lockstep_timeout_s`` per recorded write.
- timed (``lockstep=False``): every device on one clock, recorded time mapped to wall time
  / ``speed`` from the moment the replay starts.

The replay starts when any client first writes to any device (the host speaks first: OpenCR
requests, the LDS-01 'b'), or at once with ``wait_for_client=False``.

The file format is drivers/rawlog.py's (one file per device, every chunk with its time).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drivers.rawlog import RAW_RX, RAW_SUFFIX, RAW_TX, read_raw
from firmware_sim.pty import PtyDevice

__all__ = ["RawDevice", "RawReplay", "add_arguments", "main"]


@dataclass
class RawDevice:
    """One recorded device being replayed."""

    name: str
    link: Path
    header: dict[str, Any]
    chunks: list[tuple[float, bytes]]  # device→host (epoch s, data), in time order
    first_tx: float | None  # recorded time of the host's first write, if any
    # (epoch s, kind, data) host writes and device replies in recorded order (lockstep)
    records: list[tuple[float, int, bytes]] = field(default_factory=list)
    pty: PtyDevice | None = None
    bytes_sent: int = 0
    bytes_from_client: int = 0
    sent_chunks: int = 0
    client_wrote: asyncio.Event | None = None
    client_writes: int = 0

    @classmethod
    def load(cls, path: Path, link_dir: Path) -> RawDevice:
        header, records = read_raw(path)
        rx = sorted((t, d) for t, k, d in records if k == RAW_RX and d)
        tx = [t for t, k, d in records if k == RAW_TX and d]
        name = path.name.removesuffix(RAW_SUFFIX)
        ordered = [(t, k, d) for t, k, d in records if k in (RAW_RX, RAW_TX) and d]
        return cls(name, link_dir / name, header, rx, min(tx) if tx else None, ordered)


@dataclass
class RawReplay:
    """Every ``*.tb3raw`` file in ``directory`` on a PTY at ``link_dir/<device>``.

    ``async with RawReplay(dir) as rp: await rp.finished.wait()``. speed: 2.0 plays twice
    as fast. wait_for_client: start the shared clock at the first byte a client writes.
    """

    directory: Path
    link_dir: Path | None = None
    speed: float = 1.0
    wait_for_client: bool = True
    lockstep: bool = True
    lockstep_timeout_s: float = 0.1  # two 20 Hz OpenCR read cycles
    devices: list[RawDevice] = field(default_factory=list)
    started: asyncio.Event = field(default_factory=asyncio.Event)
    finished: asyncio.Event = field(default_factory=asyncio.Event)
    _task: asyncio.Task[None] | None = None

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ValueError(f"speed must be a positive number, not {self.speed!r}")
        files = sorted(self.directory.glob("*" + RAW_SUFFIX))
        if not files:
            raise ValueError(f"{self.directory}: no *{RAW_SUFFIX} recordings")
        link_dir = Path(self.link_dir) if self.link_dir is not None else self.directory
        self.devices = [RawDevice.load(f, link_dir) for f in files]

    @property
    def origin(self) -> float:
        """The recorded time that maps to the start of the replay: the host's first write
        anywhere (or, with no host writes at all, the first device byte)."""
        firsts = [d.first_tx for d in self.devices if d.first_tx is not None]
        if firsts:
            return min(firsts)
        starts = [d.chunks[0][0] for d in self.devices if d.chunks]
        return min(starts) if starts else 0.0

    def links(self) -> dict[str, Path]:
        return {d.name: d.link for d in self.devices}

    async def start(self) -> None:
        for dev in self.devices:
            dev.pty = PtyDevice(dev.link, functools.partial(self._from_client, dev))
            dev.pty.open()
        if not self.wait_for_client:
            self.started.set()
        self._task = asyncio.get_running_loop().create_task(self._play())

    def _from_client(self, dev: RawDevice, data: bytes) -> None:
        dev.bytes_from_client += len(data)
        dev.client_writes += 1
        self.started.set()
        if dev.client_wrote is not None:
            dev.client_wrote.set()

    async def _play(self) -> None:
        await self.started.wait()
        if self.lockstep:
            await asyncio.gather(*(self._play_lockstep(dev) for dev in self.devices))
            self.finished.set()
            return
        wall0, rec0 = time.monotonic(), self.origin
        queue = sorted((t, i, d) for i, dev in enumerate(self.devices) for t, d in dev.chunks)
        for t, i, data in queue:
            delay = wall0 + (t - rec0) / self.speed - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            dev = self.devices[i]
            if dev.pty is not None:
                dev.pty.write(data)
                dev.bytes_sent += len(data)
                dev.sent_chunks += 1
        self.finished.set()

    async def _play_lockstep(self, dev: RawDevice) -> None:
        """One device: each recorded host write is matched to the client's next write (or
        ``lockstep_timeout_s``), and the replies after it keep their recorded delays. Matching
        writes one for one, not byte for byte, resynchronises by itself when the client's
        requests differ from the recorded host's (a velocity write fewer, a retry more)."""
        dev.client_wrote = asyncio.Event()
        anchor_wall, anchor_rec = time.monotonic(), self.origin
        seen = dev.client_writes
        for t, kind, data in dev.records:
            if kind == RAW_TX:
                deadline = time.monotonic() + self.lockstep_timeout_s
                while dev.client_writes == seen and time.monotonic() < deadline:
                    dev.client_wrote.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(
                            dev.client_wrote.wait(), max(0.0, deadline - time.monotonic())
                        )
                seen = dev.client_writes
                anchor_wall, anchor_rec = time.monotonic(), t
                continue
            delay = anchor_wall + (t - anchor_rec) / self.speed - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            if dev.pty is not None:
                dev.pty.write(data)
                dev.bytes_sent += len(data)
                dev.sent_chunks += 1

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for dev in self.devices:
            if dev.pty is not None:
                dev.pty.close()
                dev.pty = None

    async def __aenter__(self) -> RawReplay:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def status(self) -> dict[str, Any]:
        return {
            d.name: {
                "link": str(d.link),
                "recorded_from": d.header.get("device"),
                "bytes_sent": d.bytes_sent,
                "bytes_total": sum(len(c) for _, c in d.chunks),
                "bytes_from_client": d.bytes_from_client,
                "dropped_bytes": d.pty.dropped_bytes if d.pty is not None else 0,
            }
            for d in self.devices
        }


# -- command line (python -m firmware_sim --replay-raw DIR) ----------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    g = parser.add_argument_group("replaying recorded bytes (instead of emulating)")
    g.add_argument(
        "--replay-raw",
        type=Path,
        metavar="DIR",
        help="play the device→host bytes of DIR/*.tb3raw (tb3-bridge --record-raw) onto PTYs",
    )
    g.add_argument(
        "--replay-link-dir",
        type=Path,
        metavar="DIR",
        help="where the PTY links go, one per recorded device (default: the recording's DIR)",
    )
    g.add_argument(
        "--replay-speed", type=float, default=1.0, metavar="X", help="playback speed (default 1)"
    )
    g.add_argument(
        "--replay-now",
        action="store_true",
        help="start at once instead of at the first byte a client writes",
    )
    g.add_argument(
        "--replay-timed",
        action="store_true",
        help="pace every device by the recorded clock alone (default: lockstep, each reply "
        "after the client's request as recorded)",
    )
    g.add_argument(
        "--replay-exit",
        action="store_true",
        help="exit when the recording has been played (default: keep the PTYs open)",
    )


def main(args: argparse.Namespace) -> int:
    """Run a raw replay until it ends (--replay-exit) or SIGINT/SIGTERM."""
    try:
        replay = RawReplay(
            args.replay_raw,
            args.replay_link_dir,
            speed=args.replay_speed,
            wait_for_client=not args.replay_now,
            lockstep=not args.replay_timed,
        )
    except (OSError, ValueError) as exc:
        print(f"firmware_sim: {exc}", file=sys.stderr)
        return 1
    try:
        asyncio.run(_run(replay, exit_at_end=args.replay_exit))
    except OSError as exc:
        print(f"firmware_sim: {exc}", file=sys.stderr)
        return 1
    return 0


async def _run(replay: RawReplay, *, exit_at_end: bool) -> None:
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    try:
        async with replay:
            for dev in replay.devices:
                total = sum(len(c) for _, c in dev.chunks)
                print(
                    f"firmware_sim: replaying {dev.name} (recorded from "
                    f"{dev.header.get('device')}, {total} bytes) on {dev.link} -> "
                    f"{os.path.realpath(dev.link)}",
                    flush=True,
                )
            when = "now" if replay.started.is_set() else "at the first byte a client writes"
            print(f"firmware_sim: ready, playback starts {when} (Ctrl-C to stop)", flush=True)
            waits = [asyncio.ensure_future(stop.wait())]
            if exit_at_end:
                waits.append(asyncio.ensure_future(replay.finished.wait()))
            done_task = asyncio.ensure_future(_announce_end(replay))
            try:
                await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for t in (*waits, done_task):
                    t.cancel()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print(f"firmware_sim: replay stopped: {json.dumps(replay.status())}", flush=True)


async def _announce_end(replay: RawReplay) -> None:
    await replay.finished.wait()
    print("firmware_sim: recording played to the end", flush=True)
