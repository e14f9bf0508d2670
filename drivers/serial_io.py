"""Asyncio serial link shared by every serial driver (OpenCR, XL430 via U2D2, LDS-01, LDS-02).

A thin adapter over pyserial-asyncio-fast: bytes arrive into a buffer that the driver's
codec consumes (or, with :meth:`SerialLink.set_consumer`, go straight to a callback); opening errors are translated into the problems a user can act on
(port missing, permission denied, port busy), and a device that vanishes mid-run
(USB unplugged, emulator killed) surfaces as :class:`PortClosedError` on the next read.

A port opened with a ``tap`` (a :data:`TapFactory`, e.g. drivers/rawlog.py's writer for
``--record-raw``) hands every chunk it reads or writes to the tap as well.
"""

from __future__ import annotations

import asyncio
import errno
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial
import serial_asyncio_fast

__all__ = [
    "PortBusyError",
    "PortClosedError",
    "PortNotFoundError",
    "PortPermissionError",
    "SerialLink",
    "SerialLinkError",
    "Tap",
    "TapFactory",
    "open_serial",
]

# tap(direction "rx" | "tx", epoch s, data): sees every chunk a link reads or writes
Tap = Callable[[str, float, bytes], None]
# (port path, baud rate) → the tap of a link that was just opened on that port
TapFactory = Callable[[str, int], Tap]


class SerialLinkError(Exception):
    """The serial port could not be used (root of this module's errors)."""


class PortNotFoundError(SerialLinkError):
    """The port path does not exist (device not plugged in, wrong path)."""


class PortPermissionError(SerialLinkError):
    """The port exists but this user may not open it."""


class PortBusyError(SerialLinkError):
    """Another process holds the port (ModemManager, another bridge, a terminal)."""


class PortClosedError(SerialLinkError):
    """The port went away while in use (device unplugged, emulator stopped)."""


def _classify(path: str, exc: BaseException) -> SerialLinkError:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text or not os.path.exists(path):
        return PortNotFoundError(f"{path}: no such serial port (is the device plugged in?)")
    if code == errno.EACCES or "Permission denied" in text:
        return PortPermissionError(
            f"{path}: permission denied. Add your user to the 'dialout' group "
            f"(sudo usermod -aG dialout $USER, then log in again) or install the TurtleBot3 "
            f"udev rule (see README, 'Connecting a real TurtleBot3')"
        )
    if code in (errno.EBUSY, errno.EAGAIN) or "busy" in text.lower() or "lock" in text.lower():
        return PortBusyError(f"{path}: port is busy (another program has it open)")
    return SerialLinkError(f"{path}: cannot open serial port: {exc}")


class _LinkProtocol(asyncio.Protocol):
    def __init__(self, link: SerialLink) -> None:
        self._link = link

    def data_received(self, data: bytes) -> None:
        self._link._on_data(data)

    def connection_lost(self, exc: Exception | None) -> None:
        self._link._on_lost(exc)


@dataclass
class LinkCounters:
    bytes_in: int = 0
    bytes_out: int = 0


class SerialLink:
    """An open serial port: buffered reads, writes, and a clean close.

    Use :func:`open_serial` to make one. Reads return whatever bytes have arrived
    (at least one), so the caller's codec sees the stream in arbitrary chunks.
    """

    def __init__(self, path: str, tap: Tap | None = None) -> None:
        self.path = path
        self.counters = LinkCounters()
        self._buffer = bytearray()
        # one reader waits at a time, on a future that data (or the port's end) resolves; its
        # timeout is a loop timer kept across reads and only pushed on (see read)
        self._waiter: asyncio.Future[None] | None = None
        self._timer: asyncio.TimerHandle | None = None
        self._deadline = 0.0
        # a consumer (set_consumer) takes the bytes in the transport's callback as they
        # arrive; its failure is raised by the next read
        self._consumer: Callable[[bytes], None] | None = None
        self._consumer_exc: Exception | None = None
        self._closed_exc: SerialLinkError | None = None
        self._transport: asyncio.Transport | None = None
        self._closing_transport: asyncio.Transport | None = None
        self.tap = tap

    # -- protocol callbacks -------------------------------------------------
    def _on_data(self, data: bytes) -> None:
        self.counters.bytes_in += len(data)
        if self.tap is not None:
            self.tap("rx", time.time(), data)
        consumer = self._consumer
        if consumer is not None:
            try:
                consumer(data)
            except Exception as exc:  # surfaces in the reader's task, as if it had parsed them
                self._consumer, self._consumer_exc = None, exc
                self._wake()
            return
        self._buffer += data
        self._wake()

    def _on_lost(self, exc: Exception | None) -> None:
        reason = f": {exc}" if exc else ""
        self._closed_exc = PortClosedError(f"{self.path}: serial port closed{reason}")
        self._wake()

    def _wake(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def _on_timer(self) -> None:
        """The read timer: time out the waiting read at its deadline, or move on to it."""
        self._timer = None
        waiter = self._waiter
        if waiter is None or waiter.done():
            return
        loop = waiter.get_loop()
        if loop.time() >= self._deadline:
            waiter.set_result(None)
        else:
            self._timer = loop.call_at(self._deadline, self._on_timer)

    # -- public API ----------------------------------------------------------
    @property
    def is_open(self) -> bool:
        return self._closed_exc is None

    async def read(self, timeout: float | None = None) -> bytes:
        """Return the bytes received so far, waiting up to ``timeout`` s for at least one.

        Returns ``b""`` on timeout. Raises :class:`PortClosedError` once the port is gone
        and its buffered bytes have been handed out.
        """
        if not self._buffer:
            self._raise_pending()
            await self._wait(timeout)
            if not self._buffer:
                self._raise_pending()
                return b""
        data = bytes(self._buffer)
        self._buffer.clear()
        return data

    def set_consumer(self, consumer: Callable[[bytes], None] | None) -> None:
        """Hand every chunk to ``consumer`` in the transport's callback, as it arrives (what
        was buffered first), instead of buffering it for :meth:`read`: no task wakes up per
        chunk. :meth:`read` then only waits (returning ``b""``) and raises when the port
        closes or ``consumer`` raised (the exception itself; the consumer is dropped)."""
        self._consumer = consumer
        if consumer is not None and self._buffer:
            data = bytes(self._buffer)
            self._buffer.clear()
            consumer(data)

    def _raise_pending(self) -> None:
        exc = self._consumer_exc
        if exc is not None:
            self._consumer_exc = None
            raise exc
        if self._closed_exc is not None:
            raise self._closed_exc

    async def _wait(self, timeout: float | None) -> None:
        """Until bytes arrive, the port ends or ``timeout`` s pass. A read that comes back with
        bytes leaves its timer pending: the next read moves the deadline on instead of making
        a timer (and a task, as asyncio.wait_for would) for every few bytes."""
        loop = asyncio.get_running_loop()
        waiter = self._waiter = loop.create_future()
        if timeout is not None:
            self._deadline = loop.time() + timeout
            if self._timer is not None and self._timer.when() > self._deadline:
                self._timer.cancel()  # a shorter timeout than the last read's
                self._timer = None
            if self._timer is None:
                self._timer = loop.call_at(self._deadline, self._on_timer)
        elif self._timer is not None:
            self._timer.cancel()
            self._timer = None
        try:
            await waiter
        finally:
            self._waiter = None

    def discard_input(self) -> int:
        """Drop bytes that arrived but were not read yet (stale replies); return how many."""
        n = len(self._buffer)
        self._buffer.clear()
        return n

    def write(self, data: bytes) -> None:
        if self._closed_exc is not None:
            raise self._closed_exc
        assert self._transport is not None
        self.counters.bytes_out += len(data)
        if self.tap is not None:
            self.tap("tx", time.time(), data)
        self._transport.write(data)

    def close(self) -> None:
        """Start closing the port. The fd (and its exclusive lock) is released a little later,
        in pyserial-asyncio-fast's executor: use :meth:`aclose` to reopen the port at once."""
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None
        transport, self._closing_transport = self._transport, self._transport
        if transport is not None:
            transport.close()
            self._transport = None
        if self._closed_exc is None:
            self._closed_exc = PortClosedError(f"{self.path}: closed")

    async def aclose(self, timeout: float = 2.0) -> None:
        """Close the port and wait until it is released (so that it can be reopened at once)."""
        self.close()
        transport = self._closing_transport
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while transport is not None and getattr(transport, "serial", None) is not None:
            if loop.time() > deadline:
                break
            await asyncio.sleep(0.002)
        self._closing_transport = None

    async def __aenter__(self) -> SerialLink:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()


async def open_serial(path: str, baudrate: int, *, tap: TapFactory | None = None) -> SerialLink:
    """Open ``path`` at ``baudrate`` (8N1, no flow control, exclusive) as a :class:`SerialLink`;
    ``tap(path, baudrate)``, if given, makes the link's tap before its first byte."""
    loop = asyncio.get_running_loop()
    link = SerialLink(path, tap(path, baudrate) if tap is not None else None)
    try:
        transport, _ = await serial_asyncio_fast.create_serial_connection(
            loop, lambda: _LinkProtocol(link), path, baudrate=baudrate, exclusive=True
        )
    except (serial.SerialException, OSError, ValueError) as exc:
        raise _classify(path, exc) from exc
    link._transport = transport
    return link
