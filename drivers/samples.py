"""Typed, timestamped samples that every driver produces, whatever wire the data came on.

``stamp`` is UNIX epoch seconds (float) of the moment the sample describes, from the
same clock everywhere in the bridge and the emulator (README, "Zenoh keys and payloads").
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EncoderSample", "OdometrySample"]


@dataclass(frozen=True, slots=True)
class EncoderSample:
    """Wheel encoders: cumulative ticks (already unwrapped from int32) and wheel speeds."""

    stamp: float
    left_ticks: int
    right_ticks: int
    left_velocity_rad_s: float
    right_velocity_rad_s: float


@dataclass(frozen=True, slots=True)
class OdometrySample:
    """Wheel odometry in the ``odom`` frame: pose (m, m, rad) and body velocity (m/s, rad/s)."""

    stamp: float
    x: float
    y: float
    yaw: float
    v: float
    w: float
