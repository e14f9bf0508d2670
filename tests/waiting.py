"""The one way tests wait: poll a condition until it holds, or fail naming what was awaited.

``await wait_for(...)`` in async tests (it sleeps on the loop, so ``call_soon_threadsafe`` work
and the drivers' tasks run meanwhile); :func:`wait_for_sync` in plain tests (child processes,
Zenoh callbacks on Zenoh's threads).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

__all__ = ["wait_for", "wait_for_sync"]

POLL_S = 0.01


def _expired(deadline: float, what: str, timeout: float) -> None:
    if time.monotonic() > deadline:
        raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")


async def wait_for(
    predicate: Callable[[], object], timeout: float = 5.0, what: str = "the condition"
) -> None:
    """Until ``predicate()`` is true, for at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not predicate():
        _expired(deadline, what, timeout)
        await asyncio.sleep(POLL_S)


def wait_for_sync(
    predicate: Callable[[], object], timeout: float = 5.0, what: str = "the condition"
) -> None:
    """:func:`wait_for` for code without an event loop (blocks the calling thread)."""
    deadline = time.monotonic() + timeout
    while not predicate():
        _expired(deadline, what, timeout)
        time.sleep(POLL_S)
