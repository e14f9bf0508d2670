"""python-can buses from spec strings, opened without blocking the asyncio loop.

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
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import can

__all__ = ["BusSpec", "open_bus", "parse_bus_spec", "probe_tcp", "run_in_thread"]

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
