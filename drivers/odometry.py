"""Wheel odometry from encoder ticks, as turtlebot3_node computes it (docs/protocols/opencr.md §7).

    Δs = r (Δθ_r + Δθ_l) / 2,   Δθ = r (Δθ_r − Δθ_l) / L   (or the IMU yaw, ``use_imu``)
integrated with the midpoint heading. Tick counters are int32 on the wire; use
:func:`unwrap_int32` to keep them cumulative across the wrap-around.
"""

from __future__ import annotations

import math

from drivers.samples import EncoderSample, OdometrySample
from tb3_common.angles import wrap_angle

__all__ = ["DiffDriveOdometry", "unwrap_int32"]

TICKS_PER_REV = 4096  # XL430/XM430 encoder resolution


def unwrap_int32(previous: int, raw: int) -> int:
    """Cumulative tick count: ``previous`` (cumulative) advanced by the int32 delta to ``raw``."""
    delta = (raw - previous) & 0xFFFFFFFF
    if delta >= 0x80000000:
        delta -= 0x100000000
    return previous + delta


class DiffDriveOdometry:
    """Integrates encoder samples into an odometry pose (x, y, yaw) in the odom frame."""

    def __init__(
        self,
        wheel_radius_m: float,
        wheel_separation_m: float,
        ticks_per_rev: int = TICKS_PER_REV,
        use_imu: bool = False,
    ) -> None:
        self.r = wheel_radius_m
        self.sep = wheel_separation_m
        self.rad_per_tick = 2 * math.pi / ticks_per_rev
        self.use_imu = use_imu
        self.reset()

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> None:
        self.x, self.y, self.yaw = x, y, yaw
        self._last: EncoderSample | None = None
        self._imu_yaw0: float | None = None
        self._yaw0 = yaw

    def rebase_imu(self) -> None:
        """The IMU's heading restarted (its board rebooted: the fused yaw starts again at 0):
        the next IMU yaw is taken as the current heading, so the pose carries on instead of
        turning by the IMU's reset."""
        self._imu_yaw0 = None
        self._yaw0 = self.yaw

    def update(self, sample: EncoderSample, imu_yaw: float | None = None) -> OdometrySample:
        """Advance by one encoder sample; ``imu_yaw`` (rad) is used when ``use_imu`` is set."""
        last, self._last = self._last, sample
        v = self.r * (sample.left_velocity_rad_s + sample.right_velocity_rad_s) / 2
        w = self.r * (sample.right_velocity_rad_s - sample.left_velocity_rad_s) / self.sep
        if last is None:
            if self.use_imu and imu_yaw is not None:
                self._imu_yaw0 = imu_yaw
            return OdometrySample(sample.stamp, self.x, self.y, self.yaw, v, w)
        d_left = (sample.left_ticks - last.left_ticks) * self.rad_per_tick
        d_right = (sample.right_ticks - last.right_ticks) * self.rad_per_tick
        ds = self.r * (d_right + d_left) / 2
        if self.use_imu and imu_yaw is not None:
            if self._imu_yaw0 is None:
                self._imu_yaw0 = imu_yaw
            new_yaw = wrap_angle(self._yaw0 + imu_yaw - self._imu_yaw0)
            d_yaw = wrap_angle(new_yaw - self.yaw)
        else:
            d_yaw = self.r * (d_right - d_left) / self.sep
        mid = self.yaw + d_yaw / 2
        self.x += ds * math.cos(mid)
        self.y += ds * math.sin(mid)
        self.yaw = wrap_angle(self.yaw + d_yaw)
        return OdometrySample(sample.stamp, self.x, self.y, self.yaw, v, w)
