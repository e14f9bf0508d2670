"""python-can buses from spec strings, and frames handed to the asyncio loop.

Spec strings (the ``--can`` option; docs/can.md):

    socketcan:vcan0                      Linux SocketCAN interface
    socketcand:HOST:PORT[:CHANNEL]       a socketcand server (channel default vcan0)
    virtual:NAME                         python-can's in-process virtual bus
    INTERFACE:CHANNEL[,key=value...]     any other python-can interface, e.g.
                                         pcan:PCAN_USBBUS1,bitrate=500000

Options after a comma are passed to ``can.Bus`` (numbers converted), for every form.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import can

__all__ = ["BusReader", "BusSpec", "open_bus", "parse_bus_spec", "probe_tcp", "run_in_thread"]

DEFAULT_SOCKETCAND_CHANNEL = "vcan0"
_T = TypeVar("_T")


@dataclass(frozen=True, slots=True)
class BusSpec:
    """A parsed ``--can`` spec: python-can interface name, channel and Bus options."""

    interface: str
    channel: str
    options: dict[str, Any] = field(default_factory=dict)
    host: str | None = None  # socketcand only
    port: int | None = None

    def __str__(self) -> str:
        if self.interface == "socketcand":
            return f"socketcand:{self.host}:{self.port}:{self.channel}"
        return f"{self.interface}:{self.channel}"


def _option_value(text: str) -> Any:
    for convert in (int, float):
        try:
            return convert(text)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(text.lower(), text)


def parse_bus_spec(spec: str) -> BusSpec:
    """Parse a spec string; ValueError with the accepted forms when it is malformed."""
    forms = "socketcan:IFACE, socketcand:HOST:PORT[:CHANNEL], virtual:NAME or INTERFACE:CHANNEL"
    head, *opts = spec.strip().split(",")
    options: dict[str, Any] = {}
    for opt in opts:
        key, sep, value = opt.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"CAN spec {spec!r}: option {opt!r} is not key=value")
        options[key.strip()] = _option_value(value.strip())
    interface, sep, rest = head.partition(":")
    if not sep or not interface or not rest:
        raise ValueError(f"CAN spec {spec!r}: expected {forms}")
    if interface == "socketcand":
        parts = rest.split(":")
        if len(parts) not in (2, 3) or not parts[0]:
            raise ValueError(f"CAN spec {spec!r}: expected socketcand:HOST:PORT[:CHANNEL]")
        try:
            port = int(parts[1])
        except ValueError:
            raise ValueError(f"CAN spec {spec!r}: port {parts[1]!r} is not a number") from None
        if not 0 <= port <= 65535:
            raise ValueError(f"CAN spec {spec!r}: port {port} out of range")
        channel = parts[2] if len(parts) == 3 and parts[2] else DEFAULT_SOCKETCAND_CHANNEL
        return BusSpec("socketcand", channel, options, parts[0], port)
    return BusSpec(interface, rest, options)


def open_bus(spec: BusSpec | str) -> can.BusABC:
    """Open the python-can bus (blocking: socketcand connects and handshakes here)."""
    s = parse_bus_spec(spec) if isinstance(spec, str) else spec
    kwargs = dict(s.options)
    if s.interface == "socketcand":
        kwargs.update(host=s.host, port=s.port)
    return can.Bus(interface=s.interface, channel=s.channel, **kwargs)


async def probe_tcp(host: str, port: int, timeout: float = 1.0) -> bool:
    """True when something accepts TCP connections at host:port.

    python-can's socketcand client retries a refused connect in a tight loop for 10 s, so
    the driver checks that the server is there before handing over to it.
    """
    try:
        _, writer = await asyncio.wait_for(asyncio.open_connection(host, port), timeout)
    except (TimeoutError, OSError):
        return False
    writer.close()
    with contextlib.suppress(OSError):
        await writer.wait_closed()
    return True


class BusReader:
    """Hands every received message to the event loop: ``on_message(msg)`` in loop context.

    A bus with a file descriptor (SocketCAN) is watched by the loop itself; other buses
    (virtual, socketcand) are read by one thread. Errors from the bus go to ``on_error``
    (once) and end the reading. python-can's socketcand client returns "no message" at
    once, forever, when the server has closed the connection; many such instant returns
    in a row are reported as a lost connection.
    """

    def __init__(
        self,
        bus: can.BusABC,
        loop: asyncio.AbstractEventLoop,
        on_message: Callable[[can.Message], None],
        on_error: Callable[[Exception], None],
        *,
        name: str = "tb3-can-rx",
        poll_s: float = 0.05,
    ) -> None:
        self.bus = bus
        self._loop = loop
        self._on_message = on_message
        self._on_error = on_error
        self._name = name
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._fd: int | None = None

    def start(self) -> None:
        try:
            fd = self.bus.fileno()
        except NotImplementedError:
            fd = -1
        if fd >= 0:
            self._fd = fd
            self._loop.add_reader(fd, self._drain)
        else:
            self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop reading (joins the thread; at most one poll period)."""
        self._stop.set()
        if self._fd is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)
            self._fd = None
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _drain(self) -> None:
        try:
            while (msg := self.bus.recv(0.0)) is not None:
                self._on_message(msg)
        except (can.CanError, OSError) as exc:
            self._report(exc)

    def _report(self, exc: Exception) -> None:
        if self._stop.is_set():
            return
        if self._fd is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._fd)
            self._fd = None
        self._on_error(exc)

    def _run(self) -> None:
        instant = 0
        while not self._stop.is_set():
            started = time.monotonic()
            try:
                msg = self.bus.recv(self._poll_s)
            except Exception as exc:  # python-can wraps transport failures variously
                if not self._stop.is_set():
                    self._call(self._report, exc)
                return
            if msg is not None:
                instant = 0
                self._call(self._on_message, msg)
                continue
            instant = instant + 1 if time.monotonic() - started < self._poll_s / 10 else 0
            if instant >= 200:
                self._call(self._report, ConnectionError("the CAN server closed the connection"))
                return

    def _call(self, fn: Callable[..., None], arg: object) -> None:
        with contextlib.suppress(RuntimeError):  # loop already closed: nobody to tell
            self._loop.call_soon_threadsafe(fn, arg)


async def run_in_thread(fn: Callable[..., _T], *args: Any) -> _T:
    """Run a blocking call (python-can's socketcand handshake) in its own thread.

    Not the loop's default executor: its threads outlive the caller. If we are cancelled
    meanwhile, a bus the call still returns is shut down.
    """
    loop = asyncio.get_running_loop()
    future: asyncio.Future[_T] = loop.create_future()

    def settle(result: Any, error: BaseException | None) -> None:
        if future.cancelled():
            if error is None and hasattr(result, "shutdown"):
                result.shutdown()
            return
        if error is not None:
            future.set_exception(error)
        else:
            future.set_result(result)

    def work() -> None:
        try:
            result: Any = fn(*args)
        except BaseException as exc:  # handed to the awaiting task
            loop.call_soon_threadsafe(settle, None, exc)
        else:
            loop.call_soon_threadsafe(settle, result, None)

    thread = threading.Thread(target=work, name="tb3-can-open", daemon=True)
    thread.start()
    result = await future
    thread.join(timeout=1.0)
    return result
