"""Device time → host time: the clock filter every timestamping driver uses (sans-I/O).

A device says when it measured something in its own time: a millisecond counter (the OpenCR's
``millis`` item, the LD08's frame timestamp) or, for the LDS-01, the packet sequence itself
(docs/protocols/lds.md §1–§2: fixed packets, their index and the rpm field). The host only
knows when it *read* the bytes, and that arrival time is the send time plus a delay that is
never negative: the wire, the kernel's buffer, and however long the process waited for the
CPU. A batch of bytes read 300 ms late carries 300 ms of delay in every arrival time.

The filter (docs/clock.md) estimates ``host = device + offset + drift · (device - ref)``:

* **offset** — the smallest ``arrival - device`` seen in a sliding window (``window_s`` of
  device time, kept as one minimum per ``bucket_s``). Delays only ever add, so the minimum is
  the sample that waited least, and a burst of late samples cannot move it.
* **drift** — the slope between the lowest point of the window's older half and of its newer
  half (two crystals differ by some tens of ppm), clamped to ``max_drift``.
* A mapped time is never later than the arrival (nothing is read before it was sent).
* **jumps** — a device counter that goes backwards (a reboot) or a timeline whose every sample
  in the last ``jump_window_s`` waited more than ``max_delay_s`` (the device's own time lost
  data or skipped ahead, e.g. a whole lost revolution of an LDS-01) restarts the estimate from
  the newest samples; both are counted.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

__all__ = ["ClockCounters", "DeviceClock", "unwrap_counter"]


def unwrap_counter(previous: int, raw: int, modulus: int) -> int | None:
    """Forward step of a wrapping counter from ``previous`` to ``raw`` (both ``mod modulus``),
    or None when the step is more than half the range (the counter went back: a reboot)."""
    step = (raw - previous) % modulus
    return step if step <= modulus // 2 else None


@dataclass(slots=True)
class ClockCounters:
    samples: int = 0
    resets: int = 0  # the device's time went backwards (reboot) or was reset by its driver
    jumps: int = 0  # every recent sample far later than the estimate: re-anchored
    clamped: int = 0  # mapped times that would have been after their arrival


class DeviceClock:
    """Fuses (device time, arrival time) pairs into host times of the device's samples."""

    def __init__(
        self,
        *,
        window_s: float = 8.0,
        bucket_s: float = 0.5,
        max_drift: float = 500e-6,
        max_delay_s: float = 0.1,
        jump_window_s: float = 1.0,
    ) -> None:
        if not 0 < bucket_s <= window_s:
            raise ValueError("need 0 < bucket_s <= window_s")
        self.window_s = window_s
        self.bucket_s = bucket_s
        self.max_drift = max_drift
        self.max_delay_s = max_delay_s
        self.jump_window_s = jump_window_s
        self.counters = ClockCounters()
        # per bucket: (bucket number, device time, arrival - device) of its least-delayed sample
        self._buckets: deque[tuple[int, float, float]] = deque()
        self._drift = 0.0
        self._last_device: float | None = None
        self._late_since: float | None = None  # device time from which every sample was late
        self.last_delay_s = 0.0  # arrival - mapped time of the newest sample

    def reset(self) -> None:
        """Forget the estimate (the device restarted, or a reconnect)."""
        self._buckets.clear()
        self._drift = 0.0
        self._last_device = None
        self._late_since = None
        self.counters.resets += 1

    @property
    def ready(self) -> bool:
        return bool(self._buckets)

    def observe(self, device_t: float, arrival: float) -> float:
        """Add one sample (device time s, arrival epoch s); return its host time."""
        if self._last_device is not None and device_t < self._last_device - 1e-9:
            self.reset()
        self._last_device = device_t
        self.counters.samples += 1
        self._add(device_t, arrival - device_t)
        host = self.to_host(device_t)
        if host > arrival:
            self.counters.clamped += 1
            host = arrival
        self.last_delay_s = arrival - host
        self._watch_jump(device_t, arrival, host)
        return host

    def to_host(self, device_t: float) -> float:
        """Host time of a device time with the current estimate (``observe`` something first)."""
        if not self._buckets:
            raise RuntimeError("DeviceClock.to_host before any sample")
        d = self._drift
        offset = min(o + d * (device_t - t) for _, t, o in self._buckets)
        return device_t + offset

    def status(self) -> dict[str, Any]:
        offset = None
        if self._buckets and self._last_device is not None:
            offset = round(self.to_host(self._last_device) - self._last_device, 6)
        c = self.counters
        return {
            "offset_s": offset,
            "drift_ppm": round(self._drift * 1e6, 1),
            "delay_ms": round(self.last_delay_s * 1000.0, 1),
            "samples": c.samples,
            "resets": c.resets,
            "jumps": c.jumps,
        }

    # -- internals ---------------------------------------------------------------------------
    def _add(self, device_t: float, offset: float) -> None:
        b = math.floor(device_t / self.bucket_s)
        buckets = self._buckets
        if buckets and buckets[-1][0] == b:
            if offset < buckets[-1][2]:
                buckets[-1] = (b, device_t, offset)
        else:
            buckets.append((b, device_t, offset))
            keep = math.ceil(self.window_s / self.bucket_s)
            while len(buckets) > keep or (buckets and buckets[0][0] <= b - keep):
                buckets.popleft()
            self._drift = self._estimate_drift()

    def _estimate_drift(self) -> float:
        buckets = list(self._buckets)[:-1]  # complete buckets only
        if len(buckets) < 4:
            return 0.0
        half = len(buckets) // 2
        _, t0, o0 = min(buckets[:half], key=lambda e: e[2])
        _, t1, o1 = min(buckets[half:], key=lambda e: e[2])
        if t1 - t0 < self.bucket_s:
            return 0.0
        slope = (o1 - o0) / (t1 - t0)
        return max(-self.max_drift, min(self.max_drift, slope))

    def _watch_jump(self, device_t: float, arrival: float, host: float) -> None:
        if arrival - host <= self.max_delay_s:
            self._late_since = None
            return
        if self._late_since is None:
            self._late_since = device_t
            return
        if device_t - self._late_since >= self.jump_window_s:
            # the device's time line moved: keep only what came since it did
            self.counters.jumps += 1
            self._buckets.clear()
            self._drift = 0.0
            self._late_since = None
            self._add(device_t, arrival - device_t)
