"""The one contract every wheel source keeps: the OpenCR board, the XL430 motors, CAN encoders.

The bridge service (bridge/service/core.py) drives any of them through :class:`WheelSource`
alone — no probing for attributes — and reads their health through ``status()``, whose
common keys are listed in :data:`STATUS_KEYS` (docs/wheel_sources.md).

``connected``: a session with the device is up (port open and identity checked, or the CAN
bus open). ``ready``: it can take velocity commands now — connected, samples flowing (not
stalled: see drivers/health.py), and the device itself willing (the OpenCR firmware obeys
``cmd_vel`` only once it has seen our heartbeat). A gap in the samples shorter than the
``cmd_vel`` deadman (0.5 s) never makes a source un-ready.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from drivers.samples import OdometrySample
from drivers.tb3_models import TB3Model

__all__ = ["STATUS_KEYS", "WheelSample", "WheelSource"]

# keys every wheel source's status() carries (drivers/wheels/supervised.py builds them)
STATUS_KEYS = (
    "connected",
    "ready",
    "stalled",
    "state",
    "last_error",
    "reconnects",
    "rate_hz",
    "silence_s",
    "model",
    "command",
    "counters",
)


class WheelSample(Protocol):
    """What a wheel source's sample carries at least (OpenCRSample, XL430Sample, CanWheelSample)."""

    @property
    def stamp(self) -> float: ...
    @property
    def odometry(self) -> OdometrySample: ...


@runtime_checkable
class WheelSource(Protocol):
    """A wheel source as the bridge uses it (module docstring)."""

    @property
    def connected(self) -> bool: ...
    @property
    def ready(self) -> bool: ...
    @property
    def model(self) -> TB3Model | None: ...
    @property
    def latest(self) -> WheelSample | None: ...

    def set_velocity(self, v: float, w: float) -> None:
        """Body velocity (m/s, rad/s): clamped to the model, zero 0.5 s after the last call."""
        ...

    def status(self) -> dict[str, Any]: ...
    async def run(self) -> None: ...
    async def stop(self) -> None: ...
