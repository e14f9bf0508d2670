"""Health figures every device driver reports the same way: backoff, rate, stall, percentiles.

One policy each, shared by the wheel sources (drivers/wheels/), the lidars
(drivers/serial_lidar.py) and the bridge service:

- :class:`Backoff` — the wait between reconnection attempts: 0.1 s, doubling, at most 0.5 s
  while the outage is young; one attempt every 2 s once it has lasted 30 s; back to 0.1 s
  once a session was established (the policy, and why, below).
- :class:`RateEstimator` — samples per second over the last ``window_s`` (2 s), which decays
  while no sample arrives and is 0 once the device is *stalled*: silent for more than
  ``stall_after_s`` — silent as the driver saw it while it ran (:class:`SilenceClock`): time
  our own process did not run (a machine loaded beyond its cores) is not the device's silence.
- :func:`percentiles` — ``{"p50", "p95", "p99", "max"}`` of a series (None when empty).

The silence thresholds (see docs/wheel_sources.md, "Thresholds, and why"):

- ``STALL_AFTER_S = 0.5`` s: a device that sent nothing for half a second is *stalled*
  (``status()["stalled"]``, rate 0). Half a second is the ``cmd_vel`` deadman
  (drivers/velocity.py): a gap shorter than the deadman is scheduling jitter the command path
  already tolerates (the last command keeps driving), so no wheel source refuses a command
  for it. It is 10 periods of the 20 Hz DYNAMIXEL wheel sources, 25 of the 50 Hz CAN
  encoders, 2.5 revolutions of the LDS-01: a loaded 2-core machine delays a period by
  tens of milliseconds, not by ten periods. And it is short enough to show a silent device
  as stalled within 1 s.
- ``RECONNECT_AFTER_S = 2.0`` s: silent that long, the session is closed and opened again
  (a device that rebooted or a server that went away). Four deadmen: a reconnection costs a
  session set-up, so only a real fault should cause one. It is counted with the same
  :class:`SilenceClock`.

The reconnection policy (``BACKOFF_*``): most outages are short — a cable pulled and pushed
back, a board rebooting (the OpenCR is back in about 2 s), a USB hub resetting — and the robot
is blind or lame for as long as the bridge has not noticed the device's return, so the wait
between attempts never exceeds ``BACKOFF_MAX_S = 0.5`` s during the first
``BACKOFF_PATIENT_S = 30`` s of an outage: a device that returns is found within 0.5 s (plus
its session set-up). An attempt on a missing port is one failed ``open()`` (microseconds); on a
port that is there but mute it is one open and one request timing out (tens of milliseconds of
waiting, almost no CPU), so two attempts a second are no spin. After 30 s the device is taken
for really gone (unplugged for good, powered off) and tried every ``BACKOFF_IDLE_S = 2`` s: a
bridge can wait for it for days at one failed open every 2 s, and still finds it within 2 s.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Iterable

__all__ = [
    "BACKOFF_IDLE_S",
    "BACKOFF_INITIAL_S",
    "BACKOFF_MAX_S",
    "BACKOFF_PATIENT_S",
    "MAX_LOOK_GAP_S",
    "RECONNECT_AFTER_S",
    "STALL_AFTER_S",
    "Backoff",
    "RateEstimator",
    "SilenceClock",
    "percentiles",
]

BACKOFF_INITIAL_S = 0.1
BACKOFF_MAX_S = 0.5  # a device that returns is found within this (module doc: the policy)
BACKOFF_PATIENT_S = 30.0  # an outage this long: the device is taken for gone ...
BACKOFF_IDLE_S = 2.0  # ... and tried this often
STALL_AFTER_S = 0.5  # = the cmd_vel deadman (drivers/velocity.py DEADMAN_TIMEOUT_S)
RECONNECT_AFTER_S = 2.0  # silent this long: close the session and open it again
RATE_WINDOW_S = 2.0
MAX_LOOK_GAP_S = 0.15  # a gap between two looks of a driver counts at most this much silence


class Backoff:
    """The wait between reconnection attempts (the policy: module doc).

    ``next()`` gives the wait before the next attempt: ``initial_s``, doubling up to
    ``max_s``, for the first ``patient_s`` of the outage (from the first ``next()`` after a
    ``reset()``), then ``idle_s``. ``reset()`` after a success: the next outage starts afresh.
    """

    def __init__(
        self,
        initial_s: float = BACKOFF_INITIAL_S,
        max_s: float = BACKOFF_MAX_S,
        *,
        patient_s: float = BACKOFF_PATIENT_S,
        idle_s: float | None = BACKOFF_IDLE_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (0 < initial_s <= max_s and math.isfinite(max_s)):
            raise ValueError(f"backoff needs 0 < initial <= max, got {initial_s}, {max_s}")
        if not patient_s >= 0:
            raise ValueError(f"backoff needs patient_s >= 0, got {patient_s}")
        self.initial_s = float(initial_s)
        self.max_s = float(max_s)
        self.patient_s = float(patient_s)
        # never shorter than max_s: a long outage is not retried faster than a young one
        self.idle_s = self.max_s if idle_s is None else max(float(idle_s), self.max_s)
        self._clock = clock
        self._next = self.initial_s
        self._since: float | None = None  # the outage's first next()

    def next(self) -> float:
        now = self._clock()
        if self._since is None:
            self._since = now
        if now - self._since >= self.patient_s:
            return self.idle_s
        wait = self._next
        self._next = min(2 * self._next, self.max_s)
        return wait

    def reset(self) -> None:
        self._next = self.initial_s
        self._since = None


class SilenceClock:
    """Seconds of silence the driver itself was awake to see.

    ``reset()`` at an event; ``look()`` from every cycle of the driver. Each gap between two
    looks counts at most ``max_look_gap_s``: a driver looks at least every 0.1 s (its cycle, or
    one request with its retries), so a longer gap is time our process did not run (a loaded
    machine, a long garbage collection) and says nothing about the device. A device that is
    really silent while the driver runs accumulates silence at the wall clock's pace.
    """

    def __init__(
        self,
        *,
        max_look_gap_s: float | None = MAX_LOOK_GAP_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        # None: no cap, the wall clock (for a consumer that has no cycle of its own)
        self.max_look_gap_s = math.inf if max_look_gap_s is None else float(max_look_gap_s)
        self._clock = clock
        self._quiet = 0.0
        self._seen = clock()

    def reset(self) -> None:
        self._quiet = 0.0
        self._seen = self._clock()

    def look(self) -> None:
        now = self._clock()
        self._quiet += min(max(0.0, now - self._seen), self.max_look_gap_s)
        self._seen = now

    def seconds(self) -> float:
        return self._quiet + min(max(0.0, self._clock() - self._seen), self.max_look_gap_s)


class RateEstimator:
    """Events per second over a sliding window, and the stall flag of the device sending them.

    ``start()`` when a session begins (arms the stall flag), ``tick()`` at each event,
    ``look()`` from every driver cycle. ``rate_hz()`` is (n − 1) / span of the events within
    the last ``window_s``, where the span reaches to *now* once the silence is longer than one
    mean interval: the figure decays while nothing arrives instead of holding the last rate,
    and is 0 while stalled. ``stalled()``: armed, and silent for more than ``stall_after_s``
    as the driver saw it (:class:`SilenceClock`).
    """

    def __init__(
        self,
        *,
        window_s: float = RATE_WINDOW_S,
        stall_after_s: float = STALL_AFTER_S,
        max_look_gap_s: float | None = MAX_LOOK_GAP_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not (stall_after_s > 0 and window_s > 0):
            raise ValueError("window_s and stall_after_s must be positive")
        self.window_s = float(window_s)
        self.stall_after_s = float(stall_after_s)
        self._clock = clock
        self._silence = SilenceClock(max_look_gap_s=max_look_gap_s, clock=clock)
        self._times: deque[float] = deque()
        self._last: float | None = None
        self._armed = False
        self.count = 0

    def start(self) -> None:
        """A new session: forget the window, arm the stall flag, silence counts from now."""
        self._times.clear()
        self._silence.reset()
        self._armed = True

    def tick(self) -> None:
        now = self._clock()
        self._times.append(now)
        self._last = now
        self._silence.reset()
        self.count += 1
        self._prune(now)

    def look(self) -> None:
        self._silence.look()

    def _prune(self, now: float) -> None:
        times = self._times
        while times and now - times[0] > self.window_s:
            times.popleft()

    def silence_s(self) -> float | None:
        """Wall-clock seconds since the last event (None before the first one)."""
        return None if self._last is None else max(0.0, self._clock() - self._last)

    def stalled(self) -> bool:
        return self._armed and self._silence.seconds() > self.stall_after_s

    def rate_hz(self) -> float:
        now = self._clock()
        self._prune(now)
        times = self._times
        if len(times) < 2 or self.stalled():
            return 0.0
        span = times[-1] - times[0]
        mean_interval = span / (len(times) - 1)
        span = max(span, now - times[0] - mean_interval)  # silence stretches the span
        return (len(times) - 1) / span if span > 0 else 0.0


def percentiles(
    values: Iterable[float], ps: tuple[int, ...] = (50, 95, 99), *, scale: float = 1.0
) -> dict[str, float | None]:
    """``{"p50": …, "p95": …, "p99": …, "max": …}`` of ``values`` × ``scale``, rounded to
    0.01 (linear interpolation between ranks, as numpy.percentile's default); every value
    None when there is no data."""
    data = sorted(float(v) * scale for v in values)
    out: dict[str, float | None] = dict.fromkeys([*(f"p{p}" for p in ps), "max"])
    if not data:
        return out
    for p in ps:
        rank = (len(data) - 1) * p / 100
        lo = math.floor(rank)
        hi = min(lo + 1, len(data) - 1)
        out[f"p{p}"] = round(data[lo] + (data[hi] - data[lo]) * (rank - lo), 2)
    out["max"] = round(data[-1], 2)
    return out
