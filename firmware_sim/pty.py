"""A pseudo-terminal that looks like a serial device to any client.

The emulator owns the master side; the slave side is published as a stable symlink
(``--opencr-link /tmp/tb3/opencr``) that pyserial, the ROBOTIS DYNAMIXEL SDK or minicom
open as they would open /dev/ttyACM0. A PTY has no baud rate, so emulators pace their own
writes. ``unplug()``/``plug()`` make the device vanish and return, as a USB cable would.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import tty
from collections.abc import Callable
from pathlib import Path

__all__ = ["PtyDevice"]


class PtyDevice:
    """Serve the master side of a PTY whose slave is reachable at ``link_path``.

    ``on_data`` is called on the event loop with every chunk the client writes.
    Writes never block: if the client does not read and the kernel buffer is full,
    the bytes are dropped and counted in ``dropped_bytes`` (as a real UART would lose them).
    """

    def __init__(self, link_path: str | os.PathLike[str], on_data: Callable[[bytes], None]) -> None:
        self.link_path = Path(link_path)
        self._on_data = on_data
        self._master: int | None = None
        self._slave: int | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.dropped_bytes = 0
        self.bytes_in = 0
        self.bytes_out = 0

    @property
    def is_open(self) -> bool:
        return self._master is not None

    def open(self) -> None:
        """Create the PTY and point the symlink at its slave side."""
        if self._master is not None:
            return
        self._loop = asyncio.get_running_loop()
        master, slave = os.openpty()
        # Raw mode on the slave before any client opens it: no echo, no line editing,
        # so every byte reaches the other side unchanged.
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.link_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.link_path.with_name(self.link_path.name + ".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link_path)  # atomic: a client never sees a missing link mid-swap
        self._loop.add_reader(master, self._readable)

    def _readable(self) -> None:
        assert self._master is not None
        try:
            data = os.read(self._master, 65536)
        except BlockingIOError:
            return
        except OSError:
            return  # EIO when no slave fd is open; we hold one, so this is transient
        if data:
            self.bytes_in += len(data)
            self._on_data(data)

    def write(self, data: bytes) -> None:
        if self._master is None:
            self.dropped_bytes += len(data)
            return
        try:
            n = os.write(self._master, data)
        except (BlockingIOError, OSError):
            n = 0
        self.bytes_out += n
        self.dropped_bytes += len(data) - n

    def close(self) -> None:
        """Remove the device: the symlink goes, and an open client sees its port fail."""
        if self._master is None:
            return
        if self._loop is not None:
            self._loop.remove_reader(self._master)
        with contextlib.suppress(FileNotFoundError):
            if self.link_path.is_symlink():
                self.link_path.unlink()
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    # A USB device being pulled and plugged back in.
    unplug = close
    plug = open
