"""Supervision: restart a device driver that fails, with backoff; keep the process's tasks in one
group that shuts down in order.

The drivers already reconnect on their own when a port vanishes or a device goes silent
(drivers/wheels/supervised.py, drivers/serial_lidar.py). What is left for the service is a driver
whose ``run()`` itself fails (a bug, an unexpected exception): :class:`Supervised` builds a
fresh driver and starts it again after 0.5, 1, 2 ... 30 s, counts the restarts, and keeps the
reason for ``NS/status``. Errors listed as ``fatal`` (the device on the port is the wrong
device or runs the wrong firmware: retrying cannot help) are re-raised to the service.

:class:`TaskSupervisor` holds every task of the process (the devices, the estimator loops, and
a command's own tasks such as the sim's patrol) in one ``asyncio.TaskGroup``. A plain TaskGroup
cancels all siblings the moment one task fails, which would leave the motors turning at their
last command; here a failure is logged, kept, and only *asks* for shutdown, which the owner
then does in its own order (bridge/service/core.py: the command's tasks, the motors, the lidar,
the estimator).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Coroutine, Iterable
from types import TracebackType
from typing import Any, Generic, Protocol, TypeVar

from drivers.health import Backoff

__all__ = ["Driver", "NamedTask", "Supervised", "TaskSupervisor"]

log = logging.getLogger(__name__)

BACKOFF_INITIAL_S = 0.5
BACKOFF_MAX_S = 30.0

# a task a command adds to the process's group: (name, a function making its coroutine); a
# function rather than the coroutine itself, so one never started is never left un-awaited
NamedTask = tuple[str, Callable[[], Coroutine[Any, Any, None]]]


class Driver(Protocol):
    """What every device driver here offers (the wheel sources of drivers.wheels, LDS01Driver,
    LDS02Driver)."""

    async def run(self) -> None: ...

    async def stop(self) -> None: ...

    def status(self) -> dict[str, Any]: ...


DriverT = TypeVar("DriverT", bound=Driver)


class Supervised(Generic[DriverT]):
    """One device: the current driver instance, its restarts, and the last failure."""

    def __init__(
        self,
        name: str,
        factory: Callable[[], DriverT],
        *,
        fatal: tuple[type[BaseException], ...] = (),
        backoff_initial_s: float = BACKOFF_INITIAL_S,
        backoff_max_s: float = BACKOFF_MAX_S,
    ) -> None:
        self.name = name
        self._factory = factory
        self._fatal = fatal
        # plain doubling (drivers/health.py): a driver that fails is a bug, not an outage
        self._backoff = Backoff(backoff_initial_s, backoff_max_s, patient_s=math.inf)
        self.driver: DriverT | None = None
        self.restarts = 0
        self.last_failure: str | None = None
        self._stopping = asyncio.Event()

    async def run(self) -> None:
        """Run drivers until :meth:`stop`; raises only the fatal errors."""
        while not self._stopping.is_set():
            driver = self.driver = self._factory()
            backoff = self._backoff.next()
            try:
                await driver.run()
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


class TaskSupervisor:
    """One ``asyncio.TaskGroup`` whose failures ask for an ordered shutdown instead of cancelling
    every sibling at once. ``async with`` it, :meth:`start` tasks, :meth:`wait` for the stop
    request or the first failure, then stop the tasks in the order the owner needs
    (:meth:`cancel`); the failures are in :attr:`failures`, oldest first."""

    def __init__(self, expected: tuple[type[BaseException], ...] = ()) -> None:
        self._group = asyncio.TaskGroup()
        self._expected = expected  # failures whose message says it all: logged without traceback
        self.failures: list[Exception] = []
        self.failed = asyncio.Event()

    async def __aenter__(self) -> TaskSupervisor:
        await self._group.__aenter__()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        await self._group.__aexit__(exc_type, exc, tb)

    def start(self, name: str, coro: Coroutine[Any, Any, None]) -> asyncio.Task[None]:
        return self._group.create_task(self._watch(name, coro), name=name)

    async def _watch(self, name: str, coro: Coroutine[Any, Any, None]) -> None:
        try:
            await coro
        except asyncio.CancelledError:
            raise
        except Exception as exc:  # kept and reported; the owner shuts down in order
            log.error(
                "%s failed: %s: %s; shutting down",
                name,
                type(exc).__name__,
                exc,
                exc_info=None if isinstance(exc, self._expected) else exc,
            )
            self.failures.append(exc)
            self.failed.set()

    async def wait(self, stop: asyncio.Event) -> None:
        """Until ``stop`` is set or a task has failed."""
        waiters = [asyncio.ensure_future(stop.wait()), asyncio.ensure_future(self.failed.wait())]
        try:
            await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for w in waiters:
                w.cancel()
            await asyncio.gather(*waiters, return_exceptions=True)

    @staticmethod
    async def cancel(tasks: Iterable[asyncio.Task[None]]) -> None:
        """Cancel ``tasks`` and wait until each has ended."""
        pending = [t for t in tasks if not t.done()]
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)

    async def finish(self, tasks: Iterable[asyncio.Task[None]], timeout_s: float) -> None:
        """Give ``tasks`` (stopped already) ``timeout_s`` to end by themselves, then cancel them."""
        pending = [t for t in tasks if not t.done()]
        if not pending:
            return
        _, late = await asyncio.wait(pending, timeout=timeout_s)
        for task in late:
            log.error("%s did not end %.0f s after its stop; cancelled", task.get_name(), timeout_s)
        await self.cancel(late)
