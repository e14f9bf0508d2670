"""Supervision of device drivers: restart a driver that fails, with backoff, and report it.

The drivers already reconnect on their own when a port vanishes or a device goes silent
(drivers/opencr/link.py, drivers/lidar_link.py). What is left for the service is a driver
whose ``run()`` itself fails (a bug, an unexpected exception): :class:`Supervised` builds a
fresh driver and starts it again after 0.5, 1, 2 ... 30 s, counts the restarts, and keeps the
reason for ``NS/status``. Errors listed as ``fatal`` (the device on the port is the wrong
device or runs the wrong firmware: retrying cannot help) are re-raised to the service.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Any, Protocol

__all__ = ["Driver", "Supervised"]

log = logging.getLogger(__name__)

BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 30.0


class Driver(Protocol):
    """What every device driver here offers (OpenCRDriver, XL430Drive, LDS01Driver, LDS02Driver)."""

    async def run(self) -> None: ...

    async def stop(self) -> None: ...

    def status(self) -> dict[str, Any]: ...


class Supervised:
    """One device: the current driver instance, its restarts, and the last failure."""

    def __init__(
        self,
        name: str,
        factory: Callable[[], Any],
        *,
        fatal: tuple[type[BaseException], ...] = (),
        backoff_initial_s: float = BACKOFF_INITIAL_S,
        backoff_max_s: float = BACKOFF_MAX_S,
    ) -> None:
        self.name = name
        self._factory = factory
        self._fatal = fatal
        self._backoff = (backoff_initial_s, backoff_max_s)
        self.driver: Any = None
        self.restarts = 0
        self.last_failure: str | None = None
        self._stopping = asyncio.Event()

    async def run(self) -> None:
        """Run drivers until :meth:`stop`; raises only the fatal errors."""
        backoff = self._backoff[0]
        while not self._stopping.is_set():
            self.driver = self._factory()
            try:
                await self.driver.run()
                if self._stopping.is_set():
                    return
                raise RuntimeError("driver run() returned without being stopped")
            except self._fatal:
                raise
            except Exception as exc:  # anything else: report, wait, start a fresh driver
                self.restarts += 1
                self.last_failure = f"{type(exc).__name__}: {exc}"
                log.error(
                    "%s driver failed (%s); restarting in %.1f s",
                    self.name,
                    self.last_failure,
                    backoff,
                )
            if self._stopping.is_set():
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stopping.wait(), backoff)
            backoff = min(2 * backoff, self._backoff[1])

    async def stop(self) -> None:
        """Ask the current driver to stop (its own ordered stop: cmd_vel 0, lidar 'e')."""
        self._stopping.set()
        if self.driver is not None:
            await self.driver.stop()

    def status(self) -> dict[str, Any]:
        base: dict[str, Any] = (
            self.driver.status() if self.driver is not None else {"connected": False}
        )
        return {**base, "restarts": self.restarts, "last_failure": self.last_failure}
