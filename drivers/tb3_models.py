"""TurtleBot3 model constants (docs/protocols/opencr.md §5, §7; docs/estimator-models.md §2.5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["MODELS", "TB3Model", "model_by_name", "model_by_information"]


@dataclass(frozen=True, slots=True)
class TB3Model:
    name: str
    model_information: int  # OpenCR control table address 2
    wheel_radius_m: float
    wheel_separation_m: float
    turning_radius_m: float
    robot_radius_m: float
    max_linear_m_s: float  # published spec / teleop limits
    max_angular_rad_s: float
    firmware_max_rpm: int  # OpenCR firmware speed limit source
    motor_model_number: int  # XL430-W250 = 1060, XM430-W210 = 1030
    lidar_offset_x_m: float  # base_footprint -> base_scan (docs/estimator-models.md §2.5)

    @property
    def laser_pose(self) -> tuple[float, float, float]:
        """Where the lidar sits: base_footprint → base_scan as (x m, y m, yaw rad).

        The robot model's description (turtlebot3_description's URDF: the scan joint sits on
        the robot's centre line, facing forward), not anything a wheel source measures; every
        user of the laser's mounting (the estimator, recordings, the emulated lidar) takes it
        from here."""
        return (self.lidar_offset_x_m, 0.0, 0.0)

    @property
    def firmware_max_linear_m_s(self) -> float:
        # OpenCR firmware: max_lin = 0.033 * 2π * rpm / 60
        return self.wheel_radius_m * 2 * math.pi * self.firmware_max_rpm / 60

    @property
    def firmware_max_angular_rad_s(self) -> float:
        return self.firmware_max_linear_m_s / self.turning_radius_m


MODELS: dict[str, TB3Model] = {
    "burger": TB3Model("burger", 1, 0.033, 0.160, 0.080, 0.105, 0.22, 2.84, 61, 1060, -0.032),
    "waffle": TB3Model("waffle", 2, 0.033, 0.287, 0.1435, 0.220, 0.26, 1.82, 77, 1030, -0.064),
    "waffle_pi": TB3Model("waffle_pi", 2, 0.033, 0.287, 0.1435, 0.220, 0.26, 1.82, 77, 1030, -0.064),
}


def model_by_name(name: str) -> TB3Model:
    try:
        return MODELS[name]
    except KeyError:
        raise ValueError(f"unknown TurtleBot3 model {name!r}; choose one of {sorted(MODELS)}") from None


def model_by_information(value: int) -> TB3Model:
    """Map the OpenCR's model_information (address 2) to a model: 1 burger, 2/3 waffle."""
    if value == 1:
        return MODELS["burger"]
    if value in (2, 3):
        return MODELS["waffle"]
    raise ValueError(f"OpenCR reports unknown model_information {value}")
