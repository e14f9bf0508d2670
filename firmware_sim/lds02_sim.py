"""Byte-level LDS-02 (LDROBOT LD08) emulator on a PTY (docs/protocols/lds.md §5–§8;
bare §N below are its sections).

Transmit-only, as the real sensor: from power-up it streams 47-byte frames of 12 points
at 115200 baud, sampling at 2.3 kHz while turning clockwise at about 6 revolutions per
second. A frame is written when its last point has been sampled plus the frame's time on
the line.

The geometry is the one the ld08 driver's transform undoes (§8): the optics measure
along a line that misses the centre of rotation — in the rotating frame the point at raw
distance d lies at (d + 5.9, 0.11923·d − 20.14) mm. So each point is ray-cast from that
offset origin along that direction, and the raw distance is the hit's x-extent along the
line; after the driver's transform, the point is exactly the world point hit (to 1 mm).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable

import numpy as np

from drivers import lds02
from drivers.tb3_models import TB3Model
from firmware_sim.lds01_sim import PacedLidarSim, RaycastWorld
from firmware_sim.lidar_noise import MAX, LidarNoise, lds02_confidence
from firmware_sim.robot import SimRobot

__all__ = ["LDS02Sim"]

_POINT_DT = 1.0 / lds02.SAMPLE_RATE_HZ
_N = lds02.POINTS_PER_FRAME
_LINE_NORM = math.hypot(1.0, lds02.LD08_SLOPE)  # metres along the line per metre of x-extent
_LINE_TILT = math.atan(lds02.LD08_SLOPE)


class LDS02Sim(PacedLidarSim):
    """The LDS-02 on a PTY, streaming from power-up; input bytes are ignored.

    ``step_centideg``: the angle between points in 0.01° (94 → 0.94° per point at 2.3 kHz,
    i.e. 2162°/s, 6.0 Hz). The frame span (11 steps) is then a whole number of 0.01°, so
    the ld08 integer division (§8) reproduces the sampled angles exactly.
    """

    def __init__(
        self,
        robot: SimRobot,
        world: RaycastWorld,
        link_path: str | os.PathLike[str],
        *,
        model: TB3Model | None = None,
        noise: LidarNoise | None = None,
        rng: np.random.Generator | None = None,
        step_centideg: int = 94,
        clock: Callable[[], float] | None = None,
    ) -> None:
        super().__init__(robot, world, link_path, model=model, noise=noise, rng=rng, clock=clock)
        if not 1 <= step_centideg <= 300:
            raise ValueError(f"step_centideg must be 1..300, got {step_centideg}")
        self.step = step_centideg
        self.speed_deg_s = round(step_centideg / 100.0 * lds02.SAMPLE_RATE_HZ)
        self.ignored_bytes = 0
        self._power_on_t = 0.0
        self._start_angle = 0  # 0.01°, of the next frame's first point
        self._frame_t0 = 0.0  # epoch time of the next frame's first point

    def _power_up(self) -> None:
        self._power_on_t = self.clock()
        self._start_stream()

    def _on_data(self, data: bytes) -> None:
        self.ignored_bytes += len(data)  # §5: the LD08 takes no commands

    def _anchor(self, now: float) -> None:
        self._start_angle = int(self.rng.integers(0, 36000))
        self._frame_t0 = now

    def _next_due(self) -> float:
        return self._frame_t0 + (_N - 1) * _POINT_DT + lds02.WIRE_TIME_S

    def _emit(self) -> bytes:
        start = self._start_angle
        end = (start + (_N - 1) * self.step) % 36000
        raw = lds02.point_angles_deg(start, end)
        times = self._frame_t0 + np.arange(_N) * _POINT_DT
        # the rotating frame's x axis, in the (counter-clockwise) sensor frame
        alpha = np.radians(360.0 - raw)
        ex, ey = lds02.LD08_OFFSET_X_MM / 1000.0, lds02.LD08_OFFSET_Y_MM / 1000.0
        origin = (ex * np.cos(alpha) - ey * np.sin(alpha), ex * np.sin(alpha) + ey * np.cos(alpha))
        along = self._cast(times, alpha + _LINE_TILT, lds02.RANGE_MAX_M + 1.0, origin)
        z, kind = self.noise.sample(along, self.rng, lds02.RANGE_MAX_M)
        with np.errstate(invalid="ignore"):
            d_mm = np.where(np.isfinite(z) & (z > 0), np.rint(z * 1000.0 / _LINE_NORM), 0.0)
        _, centre_mm = lds02.to_rotation_centre(raw, d_mm)
        in_range = (centre_mm >= lds02.RANGE_MIN_M * 1000) & (centre_mm <= lds02.RANGE_MAX_M * 1000)
        d_mm = np.where(in_range & (kind != MAX), d_mm, 0.0).astype(np.int64)
        conf = lds02_confidence(np.where(d_mm > 0, centre_mm / 1000.0, 0.0), self.rng)
        stamp_ms = int((times[-1] - self._power_on_t) * 1000.0) & 0xFFFF  # wrap UNCONFIRMED (§6)
        frame = lds02.encode_frame(
            self.speed_deg_s, start, d_mm.tolist(), conf.tolist(), end, stamp_ms
        )
        self._start_angle = (start + _N * self.step) % 36000
        self._frame_t0 += _N * _POINT_DT
        return frame
