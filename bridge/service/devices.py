"""The service's devices from its configuration (bridge/service/core.py builds them under
supervision): the wheel source — CAN encoders (--can), XL430 motors through a U2D2 (--motors)
or the OpenCR — and the LDS-01 or LDS-02 lidar, each port with the recording's raw tap
(--record-raw) when there is one.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from bridge.config import DeviceSettings
from bridge.logs.record import ServiceRecording
from drivers.can.driver import CanWheelDriver
from drivers.lds01 import RANGE_MAX_M as LDS01_RANGE_MAX_M
from drivers.lds01 import LDS01Driver
from drivers.lds02 import RANGE_MAX_M as LDS02_RANGE_MAX_M
from drivers.lds02 import LDS02Driver
from drivers.opencr.driver import FirmwareMismatchError, OpenCRDriver, WrongDeviceError
from drivers.samples import OdometrySample
from drivers.scan import Scan
from drivers.serial_io import TapFactory
from drivers.wheels import WheelSource
from drivers.wheels.dynamixel import default_client_factory
from drivers.xl430.driver import WrongMotorError, XL430Driver

__all__ = ["FATAL_DEVICE_ERRORS", "lidar_limits", "make_lidar", "make_wheels"]

# the wrong device or firmware on a port: retrying cannot help (drivers' own fatal errors)
FATAL_DEVICE_ERRORS: tuple[type[BaseException], ...] = (
    WrongDeviceError,
    FirmwareMismatchError,
    WrongMotorError,
)


def _raw_tap(recording: ServiceRecording | None) -> TapFactory | None:
    """--record-raw: what copies a port's bytes into the raw log."""
    raw = recording.raw if recording is not None else None
    return raw.tap if raw is not None else None


def make_wheels(
    d: DeviceSettings,
    *,
    on_odometry: Callable[[OdometrySample], None],
    clock: Callable[[], float],
    recording: ServiceRecording | None,
) -> WheelSource:
    """The configured wheel source: CAN encoders, XL430 motors, else the OpenCR."""
    if d.can is not None:
        # CAN encoders carry no model information: the configured model, else a burger
        return CanWheelDriver(
            d.can, model=d.model or "burger", on_odometry=on_odometry, clock=clock
        )
    raw = _raw_tap(recording)
    factory = functools.partial(default_client_factory, tap=raw) if raw is not None else None
    if d.motors is not None:
        return XL430Driver(
            d.motors,
            baudrate=d.motors_baud,
            model=d.model,
            on_odometry=on_odometry,
            clock=clock,
            client_factory=factory,
        )
    return OpenCRDriver(
        d.opencr,
        baudrate=d.opencr_baud,
        model=d.model,
        use_imu=d.use_imu,
        on_odometry=on_odometry,
        on_sample=recording.opencr_sample if recording is not None else None,
        clock=clock,
        client_factory=factory,
    )


def make_lidar(
    d: DeviceSettings,
    *,
    on_scan: Callable[[Scan], None],
    clock: Callable[[], float],
    recording: ServiceRecording | None,
) -> LDS01Driver | LDS02Driver:
    """The configured lidar's driver (its model's default baud rate unless one is given)."""
    cls = LDS01Driver if d.lidar_model == "lds01" else LDS02Driver
    kwargs: dict[str, Any] = {"on_scan": on_scan, "clock": clock}
    if d.lidar_baud is not None:
        kwargs["baudrate"] = d.lidar_baud
    lidar = cls(d.lidar, **kwargs)
    lidar.tap = _raw_tap(recording)
    return lidar


def lidar_limits(lidar_model: str) -> tuple[float, float]:
    """(range_min, range_max) m of a lidar model (docs/protocols/lds.md §3, §5)."""
    if lidar_model == "lds01":
        return 0.12, LDS01_RANGE_MAX_M
    return 0.16, LDS02_RANGE_MAX_M
