"""The velocity command every wheel driver shares: clamp to the model's limits, deadman.

``NS/cmd_vel`` (docs/wheel_sources.md): a command is clamped to the model's limits and
falls back to zero 0.5 s after the last new one, so a bridge that loses its command source
stops the robot. The OpenCR path, the direct XL430 path and the CAN path all use this one
object. The limits may change after a command was set (a wheel source learns the robot's
model when it connects), so the clamp applies when the command is read.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

__all__ = ["DEADMAN_TIMEOUT_S", "VelocityCommand"]

DEADMAN_TIMEOUT_S = 0.5  # cmd_vel: zero after 0.5 s without a new command


def _clamp(value: float, limit: float) -> float:
    return max(-limit, min(limit, value))


class VelocityCommand:
    """The body velocity (v m/s, w rad/s) to drive at now.

    ``set(v, w)`` stores a new command; ``current()`` returns it clamped symmetrically to
    ``max_linear`` / ``max_angular`` (as they are now) until ``timeout_s`` has passed
    without a new ``set()``, then (0, 0). ``generation`` counts ``set()`` calls so a driver can
    tell a fresh command from the one it already sent.
    """

    def __init__(
        self,
        max_linear: float,
        max_angular: float,
        timeout_s: float = DEADMAN_TIMEOUT_S,
        clock: Callable[[], float] = time.time,
    ) -> None:
        for name, value in (
            ("max_linear", max_linear),
            ("max_angular", max_angular),
            ("timeout_s", timeout_s),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value!r}")
        self.max_linear = float(max_linear)
        self.max_angular = float(max_angular)
        self.timeout_s = float(timeout_s)
        self._clock = clock
        self._command = (0.0, 0.0)
        self._set_at: float | None = None
        self.generation = 0

    def set(self, v: float, w: float) -> tuple[float, float]:
        """Store a command; returns it clamped. ValueError for NaN or infinite input."""
        if not (math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"velocity command must be finite, got v={v!r}, w={w!r}")
        self._command = (float(v), float(w))
        self._set_at = self._clock()
        self.generation += 1
        return self._clamped()

    def current(self) -> tuple[float, float]:
        """The command in force: the last one set, or (0, 0) once it is older than timeout_s."""
        if self.expired:
            return (0.0, 0.0)
        return self._clamped()

    def _clamped(self) -> tuple[float, float]:
        v, w = self._command
        return (_clamp(v, self.max_linear), _clamp(w, self.max_angular))

    @property
    def expired(self) -> bool:
        """True when no command was ever set or the last one timed out (deadman)."""
        if self._set_at is None:
            return True
        elapsed = self._clock() - self._set_at
        # A clock stepped backwards (wall time) must not keep an old command alive: stop.
        return elapsed >= self.timeout_s or elapsed < 0

    def stop(self) -> None:
        """Drop the command now (current() returns zero until the next set())."""
        self._command = (0.0, 0.0)
        self._set_at = None
        self.generation += 1
