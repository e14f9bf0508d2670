"""Wheel sources: the one contract (:class:`WheelSource`) and the supervised base they share.

    drivers.wheels.source      WheelSource, WheelSample, STATUS_KEYS
    drivers.wheels.supervised  SupervisedDevice: connect, run, stall, reconnect with backoff
    drivers.wheels.dynamixel   DynamixelWheelSource: the OpenCR board and the XL430 motors

The sources themselves: drivers.opencr.driver.OpenCRDriver, drivers.xl430.driver.XL430Driver,
drivers.can.driver.CanWheelDriver. See docs/wheel_sources.md.
"""

from drivers.wheels.source import STATUS_KEYS, WheelSample, WheelSource
from drivers.wheels.supervised import (
    DeviceSilentError,
    SupervisedDevice,
    SupervisionCounters,
    next_deadline,
)

__all__ = [
    "STATUS_KEYS",
    "DeviceSilentError",
    "SupervisedDevice",
    "SupervisionCounters",
    "WheelSample",
    "WheelSource",
    "next_deadline",
]
