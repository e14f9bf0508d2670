"""The serial lidar driver base: open the port, read, feed the codec, recover, report (asyncio).

Shared by the LDS-01 and LDS-02 drivers, which plug in their codec, their revolution
assembler and their commands. The supervision is the same for both: a port that is missing
or vanishes is reopened with backoff (drivers/health.py: within 0.5 s of its return during the
first 30 s of an outage, every 2 s after); a stream that stops (no valid packet for
``stall_timeout_s``) gets the driver's stall hook (the LDS-01 re-sends 'b'); scans go to a
plain callback whose exceptions are counted, never allowed to kill the driver.

Health (drivers/health.py, as every device reports it): ``rate_hz`` counts revolutions over
the last 2 s and decays when they stop; a lidar that is connected but delivered no revolution
for ``STALL_AFTER_S`` (0.5 s, 2.5 LDS-01 revolutions) shows ``stalled`` with rate 0 and says so
in ``last_error``, within 1 s of its last scan.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from typing import Any, Protocol, TypeVar

from drivers.clock import DeviceClock
from drivers.health import BACKOFF_INITIAL_S, BACKOFF_MAX_S, Backoff, RateEstimator
from drivers.scan import Scan
from drivers.serial_io import SerialLink, SerialLinkError, TapFactory, open_serial

__all__ = ["LidarAssembler", "LidarCodec", "ScanCallback", "SerialLidarDriver"]

log = logging.getLogger(__name__)

ScanCallback = Callable[[Scan], None]
_PacketT_co = TypeVar("_PacketT_co", covariant=True)
_PacketT_contra = TypeVar("_PacketT_contra", contravariant=True)


class LidarCodec(Protocol[_PacketT_co]):
    """A sans-I/O decoder: ``feed`` bytes, then iterate the complete packets (or frames)."""

    def feed(self, data: bytes) -> None: ...
    def reset(self) -> None: ...
    def __iter__(self) -> Iterator[_PacketT_co]: ...


class LidarAssembler(Protocol[_PacketT_contra]):
    """Packets with their arrival times → completed revolutions stamped by the sensor's own
    time through ``clock`` (drivers/clock.py; sans-I/O)."""

    clock: DeviceClock

    def add(self, packet: _PacketT_contra, t: float) -> list[Scan]: ...
    def flush(self) -> list[Scan]: ...
    def reset(self) -> None: ...


class SerialLidarDriver:
    """Base class: subclasses hand over their codec and assembler, and add the command hooks."""

    def __init__(
        self,
        path: str,
        *,
        codec: LidarCodec[Any],
        assembler: LidarAssembler[Any],
        baudrate: int,
        on_scan: ScanCallback | None = None,
        clock: Callable[[], float] = time.time,
        stall_timeout_s: float = 1.0,
        backoff_s: tuple[float, float] = (BACKOFF_INITIAL_S, BACKOFF_MAX_S),
        read_timeout_s: float = 0.05,
    ) -> None:
        self.path = str(path)
        self.codec = codec
        self.assembler = assembler
        self.baudrate = baudrate
        self.on_scan = on_scan
        self.clock = clock
        self.stall_timeout_s = stall_timeout_s
        self.backoff_s = backoff_s
        self.tap: TapFactory | None = None  # sees the port's bytes (drivers/serial_io.py)
        self.read_timeout_s = read_timeout_s
        self.latest_scan: Scan | None = None
        self._link: SerialLink | None = None
        self._stop = asyncio.Event()
        self._run_task: asyncio.Task[Any] | None = None
        self._bytes_in = 0  # of links already closed
        self._done = asyncio.Event()
        self._rate = RateEstimator()
        self._stalled = False
        self._last_valid = 0.0  # loop time of the last valid packet (or of the opening)
        self._loop_time: Callable[[], float] = time.monotonic  # the serving loop's clock
        self._stats: dict[str, Any] = {
            "connects": 0,
            "reconnects": 0,
            "open_failures": 0,
            "stalls": 0,  # no valid packet for stall_timeout_s: the stall hook ran
            "stalled_episodes": 0,  # connected, no revolution for STALL_AFTER_S
            "scans": 0,
            "callback_errors": 0,
            "last_error": None,
        }

    # -- hooks for subclasses ------------------------------------------------------------
    def _on_open(self) -> None:
        """Called after every successful open (the LDS-01 sends 'b')."""

    def _on_stall(self) -> None:
        """Called when no valid packet arrived for stall_timeout_s (repeats while stalled)."""

    def _on_stopping(self) -> None:
        """Called before closing because stop() was asked for (the LDS-01 sends 'e')."""

    def _protocol_status(self) -> dict[str, object]:
        return {}

    # -- public API ----------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._link is not None and self._link.is_open

    async def run(self) -> None:
        """Serve the lidar until :meth:`stop` (or cancellation). Never raises for device trouble."""
        self._run_task = asyncio.current_task()
        self._done.clear()
        backoff = Backoff(*self.backoff_s)
        try:
            while not self._stop.is_set():
                try:
                    link = await open_serial(self.path, self.baudrate, tap=self.tap)
                except SerialLinkError as exc:
                    self._note_error(exc, "open_failures")
                    await self._sleep_unless_stopped(backoff.next())
                    continue
                backoff.reset()
                self._stats["connects"] += 1
                self._stats["reconnects"] = self._stats["connects"] - 1
                await self._serve(link)
                if not self._stop.is_set():
                    await self._sleep_unless_stopped(backoff.next())
        finally:
            self._run_task = None
            self._done.set()

    async def stop(self) -> None:
        """Ask run() to send its stop command, close the port and return; wait for it.

        A stopped driver stays stopped (make a new one to start again).
        """
        self._stop.set()
        task = self._run_task
        if task is not None and task is not asyncio.current_task():  # not from on_scan
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._done.wait(), 2.0)

    @property
    def stalled(self) -> bool:
        """Connected, but no revolution for STALL_AFTER_S (since the last one or the opening)."""
        return self.connected and self._rate.stalled()

    def _update_stall(self) -> None:
        self._rate.look()
        stalled = self.stalled
        if stalled and not self._stalled:
            self._stats["stalled_episodes"] += 1
            quiet = self._rate.silence_s()
            since = f"{quiet:.1f} s" if quiet is not None else "the port opened"
            self._stats["last_error"] = f"stalled: no revolution for {since}"
        self._stalled = stalled

    def status(self) -> dict[str, Any]:
        """Health: connected, stalled, port, reconnects, stalls, scan rate, error counters."""
        self._update_stall()
        link = self._link
        silence = self._rate.silence_s()
        return {
            "port": self.path,
            "connected": self.connected,
            "stalled": self.stalled,
            **self._stats,
            "rate_hz": round(self._rate.rate_hz(), 2) if self.connected else 0.0,
            "silence_s": round(silence, 3) if silence is not None else None,
            "rpm": self.latest_scan.rpm if self.latest_scan is not None else 0.0,
            "bytes_in": self._bytes_in + (link.counters.bytes_in if link is not None else 0),
            **self._protocol_status(),
        }

    # -- internals -----------------------------------------------------------------------
    def _reset_stream(self) -> None:
        """Forget partial input (after a reconnect)."""
        self.codec.reset()
        self.assembler.reset()

    def _flush(self) -> list[Scan]:
        """Emit the revolution in progress (on a stall)."""
        return self.assembler.flush()

    def _feed(self, data: bytes, t: float) -> tuple[int, list[Scan]]:
        """Parse ``data`` that arrived at ``t``: (valid packets seen, revolutions completed)."""
        self.codec.feed(data)
        packets = 0
        scans: list[Scan] = []
        for packet in self.codec:
            packets += 1
            scans += self.assembler.add(packet, t)
        return packets, scans

    def _on_bytes(self, data: bytes) -> None:
        """The link's consumer: parse and deliver bytes in the transport's callback, as they
        arrive (one event-loop turn per chunk, no task woken for it)."""
        packets, scans = self._feed(data, self.clock())
        if packets:
            self._last_valid = self._loop_time()
        self._deliver(scans)

    async def _serve(self, link: SerialLink) -> None:
        self._link = link
        self._reset_stream()
        self._rate.start()
        self._stalled = False
        loop = asyncio.get_running_loop()
        self._loop_time = loop.time
        self._last_valid = loop.time()
        try:
            self._on_open()
            link.set_consumer(self._on_bytes)
            while not self._stop.is_set():
                await link.read(self.read_timeout_s)  # the stall watch: bytes go to _on_bytes
                now = loop.time()
                self._update_stall()
                if now - self._last_valid > self.stall_timeout_s:
                    self._stats["stalls"] += 1
                    self._deliver(self._flush())
                    self._on_stall()
                    self._last_valid = now
        except SerialLinkError as exc:
            self._note_error(exc)
        finally:
            # stop() or cancellation (a TaskGroup shutting down): tell the device too
            if link.is_open:
                with contextlib.suppress(Exception):
                    self._on_stopping()
            link.set_consumer(None)
            await link.aclose()  # the fd is released before we reopen or return
            self._bytes_in += link.counters.bytes_in
            self._link = None
            self._reset_stream()

    def _write(self, data: bytes) -> bool:
        link = self._link
        if link is None or not link.is_open:
            return False
        try:
            link.write(data)
        except SerialLinkError as exc:
            self._note_error(exc)
            return False
        return True

    def _deliver(self, scans: list[Scan]) -> None:
        for scan in scans:
            self.latest_scan = scan
            self._stats["scans"] += 1
            self._rate.tick()
            self._stalled = False
            if self.on_scan is None:
                continue
            try:
                self.on_scan(scan)
            except Exception:  # a consumer's bug must not stop the lidar
                self._stats["callback_errors"] += 1
                log.exception("%s: on_scan callback failed", self.path)

    def _note_error(self, exc: BaseException, counter: str | None = None) -> None:
        if counter:
            self._stats[counter] += 1
        self._stats["last_error"] = str(exc)

    async def _sleep_unless_stopped(self, seconds: float) -> None:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), seconds)
