"""What every long-running ``tb3-bridge`` command shares, light enough for the ones that run
no bridge (``router``, ``fleet``): exit codes, the Ctrl-C handling and the live status line.
bridge/service/app.py re-exports them for the bridge's own commands.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Callable
from typing import Any, TextIO

__all__ = [
    "EXIT_DEVICE",
    "EXIT_FAILURE",
    "EXIT_USAGE",
    "FORCED_EXIT",
    "StatusPrinter",
    "install_signal_handlers",
]

EXIT_FAILURE = 1  # a task failed (a bug): logged, then the same ordered shutdown
EXIT_USAGE = 2  # bad configuration, map, Zenoh setup
EXIT_DEVICE = 3  # the wrong device or firmware on a port
FORCED_EXIT = 130  # second Ctrl-C


def install_signal_handlers(
    stop: asyncio.Event, on_first: Callable[[], None] | None = None
) -> None:
    """SIGINT/SIGTERM set ``stop``; a second one exits immediately (os._exit)."""
    loop = asyncio.get_running_loop()
    count = 0

    def handler() -> None:
        nonlocal count
        count += 1
        if count > 1:
            os._exit(FORCED_EXIT)
        if on_first is not None:
            on_first()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, handler)


class StatusPrinter:
    """The live status line (rewritten in place on a terminal), or JSON lines with ``--json``."""

    def __init__(self, json_lines: bool, stream: TextIO | None = None) -> None:
        self.json_lines = json_lines
        self.stream = stream or sys.stdout
        self.tty = self.stream.isatty()
        self._open_line = False

    def show(self, text: str, doc: dict[str, Any]) -> None:
        if self.json_lines:
            self.stream.write(json.dumps(doc, separators=(",", ":"), default=str) + "\n")
        elif self.tty:
            self.stream.write("\r" + text[:200] + "\x1b[K")
            self._open_line = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (not overwritten by the status line)."""
        self.end_line()
        self.stream.write(text + "\n")
        self.stream.flush()

    def end_line(self) -> None:
        if self._open_line:
            self.stream.write("\n")
            self._open_line = False
