"""How far behind the bridge is (docs/overload.md): dropped revolutions by cause,
the event loop's lag, and the lidar's revolutions per second by the revolutions' own stamps."""

from __future__ import annotations

import asyncio
import time
from collections import Counter, deque
from typing import Any

from drivers.health import percentiles

__all__ = ["DROP_CAUSES", "LAG_PERIOD_S", "OverloadMonitor"]

LAG_PERIOD_S = 0.05  # the loop-lag probe: how late a 50 ms sleep wakes up
OVERLOAD_WINDOW_S = 5.0  # a drop, or a loop lag over OVERLOAD_LAG_S, this recent: overloaded
OVERLOAD_LAG_S = 0.1
SILENT_AFTER_S = 0.6  # no revolution for this long: revolutions_hz is 0
# queue_full: the estimator was behind (the oldest waiting revolution went); stale_odometry:
# odometry did not cover the revolution in time; mistimed: stamped after it arrived
DROP_CAUSES = ("queue_full", "stale_odometry", "mistimed")


class OverloadMonitor:
    """Counts drops and loop lag; ``await run()`` probes the lag (a task of the service)."""

    def __init__(self) -> None:
        self.drops: Counter[str] = Counter(dict.fromkeys(DROP_CAUSES, 0))
        self._recent_drops: deque[float] = deque(maxlen=256)  # monotonic times
        self._lags: deque[tuple[float, float]] = deque(maxlen=400)  # (monotonic, lag s)
        self._stamps: deque[float] = deque(maxlen=26)
        self._last_revolution = -float("inf")

    def revolution(self, stamp: float) -> None:
        """A revolution arrived (its first reading's stamp)."""
        self._stamps.append(stamp)
        self._last_revolution = time.monotonic()

    def drop(self, cause: str) -> None:
        if cause not in DROP_CAUSES:
            raise ValueError(f"unknown drop cause {cause!r}")
        self.drops[cause] += 1
        self._recent_drops.append(time.monotonic())

    def revolutions_hz(self) -> float:
        """Revolutions per second by their stamps over the last 25 (the lidar's rotation,
        whatever the arrival pattern); 0 while the lidar is silent."""
        st = self._stamps
        if len(st) < 2 or time.monotonic() - self._last_revolution > SILENT_AFTER_S:
            return 0.0
        span = st[-1] - st[0]
        return round((len(st) - 1) / span, 2) if span > 0 else 0.0

    def status(self, queue_depth: int) -> dict[str, Any]:
        recent = time.monotonic() - OVERLOAD_WINDOW_S
        lags = [lag for t, lag in self._lags if t >= recent]
        drops = sum(1 for t in self._recent_drops if t >= recent)
        lag_max = max(lags, default=0.0)
        return {
            "overloaded": drops > 0 or lag_max > OVERLOAD_LAG_S,
            "queue_depth": queue_depth,
            "dropped_revolutions": sum(self.drops.values()),
            "dropped_recent": drops,
            "drops": dict(self.drops),
            "loop_lag_ms": percentiles((lag for _, lag in self._lags), scale=1000),
            "loop_lag_max_recent_ms": round(lag_max * 1000.0, 1),
        }

    async def run(self) -> None:
        """Probe the event loop's lag: how much later than asked a short sleep wakes up."""
        loop = asyncio.get_running_loop()
        while True:
            asked = loop.time()
            await asyncio.sleep(LAG_PERIOD_S)
            self._lags.append((time.monotonic(), max(0.0, loop.time() - asked - LAG_PERIOD_S)))
