"""bridge.service.supervisor: a failing driver is restarted with backoff and reported; fatal errors
are not retried; a failing task in the process's group asks for shutdown instead of cancelling
its siblings.

The drivers here are small stand-ins (the real ones only fail this way through bugs); the real
drivers' own reconnects are exercised in tests/test_service_bridge.py.
"""

from __future__ import annotations

import asyncio
import time
from typing import Any

import pytest

from bridge.service.supervisor import Supervised, TaskSupervisor

pytestmark = pytest.mark.timeout(30)


class FlakyDriver:
    """Fails ``failures`` times (across instances), then runs until stopped."""

    made = 0

    def __init__(self, failures: int, error: type[Exception] = RuntimeError) -> None:
        FlakyDriver.made += 1
        self.instance = FlakyDriver.made
        self.failures = failures
        self.error = error
        self._stop = asyncio.Event()
        self.stopped = False

    async def run(self) -> None:
        if self.instance <= self.failures:
            raise self.error(f"boom {self.instance}")
        await self._stop.wait()

    async def stop(self) -> None:
        self.stopped = True
        self._stop.set()

    def status(self) -> dict[str, Any]:
        return {"connected": not self._stop.is_set(), "instance": self.instance}


@pytest.fixture(autouse=True)
def _reset() -> None:
    FlakyDriver.made = 0


async def test_restarts_with_backoff_and_reports() -> None:
    sup = Supervised("lidar", lambda: FlakyDriver(2), backoff_initial_s=0.05, backoff_max_s=1.0)
    started = time.monotonic()
    task = asyncio.create_task(sup.run())
    while FlakyDriver.made < 3:
        await asyncio.sleep(0.01)
    took = time.monotonic() - started
    assert took >= 0.05 + 0.1 * 0.9  # 0.05 s, then doubled
    st = sup.status()
    assert (
        st["restarts"] == 2 and st["last_failure"] == "RuntimeError: boom 2" and st["instance"] == 3
    )
    await sup.stop()
    await asyncio.wait_for(task, 2)
    assert sup.driver.stopped


async def test_fatal_errors_are_not_retried() -> None:
    class WrongDevice(Exception):
        pass

    sup = Supervised(
        "wheels", lambda: FlakyDriver(5, WrongDevice), fatal=(WrongDevice,), backoff_initial_s=0.01
    )
    with pytest.raises(WrongDevice):
        await asyncio.wait_for(sup.run(), 2)
    assert FlakyDriver.made == 1


async def test_stop_during_backoff_returns_at_once() -> None:
    sup = Supervised("wheels", lambda: FlakyDriver(100), backoff_initial_s=10.0)
    task = asyncio.create_task(sup.run())
    while sup.restarts == 0:
        await asyncio.sleep(0.01)
    started = time.monotonic()
    await sup.stop()
    await asyncio.wait_for(task, 2)
    assert time.monotonic() - started < 1.0 and FlakyDriver.made == 1


async def test_a_driver_that_returns_by_itself_is_restarted() -> None:
    class Quitter(FlakyDriver):
        async def run(self) -> None:
            if self.instance == 1:
                return
            await self._stop.wait()

    sup = Supervised("lidar", lambda: Quitter(0), backoff_initial_s=0.01)
    task = asyncio.create_task(sup.run())
    while FlakyDriver.made < 2:
        await asyncio.sleep(0.01)
    assert sup.restarts == 1 and "returned" in (sup.last_failure or "")
    await sup.stop()
    await asyncio.wait_for(task, 2)


async def test_status_before_the_first_driver() -> None:
    sup = Supervised("wheels", lambda: FlakyDriver(0))
    assert sup.status() == {"connected": False, "restarts": 0, "last_failure": None}


async def test_a_failing_task_leaves_its_siblings_to_the_owners_shutdown() -> None:
    order: list[str] = []

    async def sibling(name: str) -> None:
        try:
            await asyncio.sleep(3600)
        except asyncio.CancelledError:
            order.append(name)
            raise

    async def broken() -> None:
        await asyncio.sleep(0.05)
        raise RuntimeError("boom")

    async with TaskSupervisor() as group:
        first, second = (
            group.start("first", sibling("first")),
            group.start("second", sibling("second")),
        )
        group.start("broken", broken())
        await asyncio.wait_for(group.wait(asyncio.Event()), 2)
        assert not first.done() and not second.done()  # a plain TaskGroup would have cancelled both
        await group.cancel([second])
        await group.cancel([first])
    assert order == ["second", "first"]  # in the owner's order
    assert [str(e) for e in group.failures] == ["boom"]


async def test_wait_returns_on_the_stop_request_and_finish_cancels_the_late() -> None:
    stop = asyncio.Event()
    async with TaskSupervisor() as group:
        slow = group.start("slow", asyncio.sleep(3600))
        asyncio.get_running_loop().call_later(0.05, stop.set)
        await asyncio.wait_for(group.wait(stop), 2)
        await group.finish([slow], timeout_s=0.05)
        assert slow.cancelled()
    assert group.failures == []


async def test_a_bug_is_logged_with_its_traceback_an_expected_failure_without(
    caplog: pytest.LogCaptureFixture,
) -> None:
    class WrongDevice(Exception):
        pass

    async def fail(exc: Exception) -> None:
        raise exc

    async with TaskSupervisor(expected=(WrongDevice,)) as group:
        group.start("bug", fail(RuntimeError("a bug")))
        group.start("device", fail(WrongDevice("not an OpenCR")))
        while len(group.failures) < 2:
            await asyncio.sleep(0.01)
    logged = {r.getMessage().split(" ")[0]: r.exc_info for r in caplog.records}
    assert logged["bug"] is not None and logged["device"] is None
