"""A clock the test sets by hand, for code that takes ``clock: Callable[[], float]``
(drivers, the emulators' devices, the velocity deadman)."""

from __future__ import annotations

__all__ = ["FakeClock"]


class FakeClock:
    """``clock()`` is :attr:`now` (seconds), which only the test moves."""

    def __init__(self, now: float = 1000.0) -> None:
        self.now = now

    def __call__(self) -> float:
        return self.now
