"""One lidar revolution as a frozen, timestamped value, shared by the LDS-01 and LDS-02 drivers.

Conventions (the ROBOTIS drivers' LaserScan, docs/protocols/lds.md §3, §8):

* Angles are in the sensor frame (``base_scan``), radians, counter-clockwise from x forward;
  beam ``i`` points at ``angle_min + i * angle_increment``. Both drivers publish 360 beams
  at 1° from angle 0, as the ROBOTIS LDS-01 driver does.
* ``ranges`` are metres, float32, with two distinct "no reading" values:

  - ``0.0``  the device reported *no return* for that beam (it sends 0 mm for nothing
    within 0.12-3.5 m on the LDS-01). The ROBOTIS drivers publish this 0.0 unchanged;
    it lies below ``range_min``, so a LaserScan consumer treats it as invalid, and a beam
    model treats it as a max-range reading (seed: "failures to detect").
  - ``NaN``  *no data*: the packet that would have carried the beam was lost or corrupt,
    or (LDS-02) no point fell into that 1° bin. Skip the beam.

* Both lidars spin clockwise seen from above, so beam ``i`` is *not* measured at
  ``stamp + i * time_increment`` as LaserScan assumes. Reading ``k`` of a revolution
  (k = 0 first) is measured at ``stamp + k * time_increment``; on the LDS-01 it lands in
  beam ``359 - k`` (:meth:`Scan.beam_times` gives the time of every beam).
* Every scalar field except ``stamp``/``stamp_end`` holds a float32-representable value,
  because LaserScan carries float32; converting to LaserScan fields and back (even through
  a CDR float32 encoding) therefore returns an identical Scan. ``stamp_end`` and ``rpm``
  are derived exactly from the other fields (see :meth:`Scan.from_revolution`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Scan", "ScanPoints", "f32"]


def f32(x: float) -> float:
    """``x`` rounded to the nearest float32 (the precision of every LaserScan scalar)."""
    return float(np.float32(x))


def _frozen_array(a: Any, dtype: type) -> np.ndarray:
    arr: np.ndarray = np.array(a, dtype=dtype, copy=True).reshape(-1)
    arr.flags.writeable = False
    return arr


def _stamp_to_ros(stamp: float) -> dict[str, int]:
    # Exact split: stamp - floor(stamp) is exact in float64, and the nanosecond rounding
    # error (< 0.5 ns) is far below the float64 spacing of epoch times (~238 ns), so
    # _stamp_from_ros gives back the same float.
    sec = math.floor(stamp)
    nanosec = round((stamp - sec) * 1e9)
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return {"sec": int(sec), "nanosec": int(nanosec)}


def _stamp_from_ros(stamp: dict[str, int]) -> float:
    return stamp["sec"] + stamp["nanosec"] / 1e9


@dataclass(frozen=True, slots=True, eq=False)
class ScanPoints:
    """The un-binned points of one revolution, in measurement order (LDS-02).

    ``angles``: (P,) float64 rad, sensor frame (after the ld08 transform, docs/protocols/lds.md §8);
    ``ranges``: (P,) float32 m from the centre of rotation, 0.0 = no return (the device
    sent distance 0; its angle is then the mirrored raw angle without the shift);
    ``intensities``: (P,) float32 (the LD08 confidence byte); ``stamps``: (P,) float64 epoch s.
    """

    angles: np.ndarray
    ranges: np.ndarray
    intensities: np.ndarray
    stamps: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles", _frozen_array(self.angles, np.float64))
        object.__setattr__(self, "ranges", _frozen_array(self.ranges, np.float32))
        object.__setattr__(self, "intensities", _frozen_array(self.intensities, np.float32))
        object.__setattr__(self, "stamps", _frozen_array(self.stamps, np.float64))
        n = len(self.angles)
        if not (len(self.ranges) == len(self.intensities) == len(self.stamps) == n):
            raise ValueError("ScanPoints arrays must all have the same length")

    def __len__(self) -> int:
        return len(self.angles)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ScanPoints):
            return NotImplemented
        return all(
            np.array_equal(getattr(self, n), getattr(other, n), equal_nan=True)
            for n in ("angles", "ranges", "intensities", "stamps")
        )

    def __repr__(self) -> str:
        return f"ScanPoints({len(self)} points)"


@dataclass(frozen=True, slots=True, eq=False)
class Scan:
    """One lidar revolution (see the module docstring for the 0.0 / NaN convention).

    stamp: epoch s of the revolution's first reading; stamp_end: of its last reading.
    angle_min, angle_increment: rad. time_increment, scan_time: s, from the measured
    rotation speed ``rpm``. range_min, range_max: m. ranges, intensities: (N,) float32.
    points: the raw points (LDS-02 only; not part of a LaserScan).
    """

    stamp: float
    stamp_end: float
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    ranges: np.ndarray
    intensities: np.ndarray
    frame_id: str = "base_scan"
    rpm: float = 0.0
    points: ScanPoints | None = field(default=None)
    #: the beam of reading 0 when the sensor turns clockwise, so that reading k lands in beam
    #: (first_beam - k) mod N (359 on the LDS-01); None = LaserScan order (beam i is reading i).
    first_beam: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "ranges", _frozen_array(self.ranges, np.float32))
        object.__setattr__(self, "intensities", _frozen_array(self.intensities, np.float32))
        if len(self.ranges) != len(self.intensities):
            raise ValueError(
                f"ranges ({len(self.ranges)}) and intensities ({len(self.intensities)}) differ in length"
            )

    # -- construction ------------------------------------------------------------------
    @classmethod
    def from_revolution(
        cls,
        *,
        stamp: float,
        rpm: float,
        ranges: Any,
        intensities: Any,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        frame_id: str = "base_scan",
        points: ScanPoints | None = None,
        first_beam: int | None = None,
    ) -> Scan:
        """Build a scan from a measured rotation speed, deriving the time fields.

        scan_time = 60 / rpm and time_increment = scan_time / N, both rounded to float32;
        rpm and stamp_end are then recomputed from them, and the stamp is rounded to whole
        nanoseconds (a ROS Time), so that :meth:`from_laserscan_fields` recomputes exactly
        the same values.
        """
        n = len(np.asarray(ranges).reshape(-1))
        stamp = _stamp_from_ros(_stamp_to_ros(float(stamp)))  # whole ns, as a ROS Time holds
        scan_time = f32(60.0 / rpm) if rpm > 0 else 0.0
        time_increment = f32(scan_time / n) if n else 0.0
        return cls(
            stamp=stamp,
            stamp_end=_stamp_end(stamp, time_increment, n),
            angle_min=f32(angle_min),
            angle_increment=f32(angle_increment),
            time_increment=time_increment,
            scan_time=scan_time,
            range_min=f32(range_min),
            range_max=f32(range_max),
            ranges=ranges,
            intensities=intensities,
            frame_id=frame_id,
            rpm=_rpm(scan_time),
            points=points,
            first_beam=first_beam,
        )

    # -- queries -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.ranges)

    @property
    def angle_max(self) -> float:
        return self.angle_min + (len(self.ranges) - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        """(N,) float64 rad: the direction of each beam in the sensor frame."""
        return self.angle_min + np.arange(len(self.ranges), dtype=np.float64) * self.angle_increment

    def beam_times(self) -> np.ndarray:
        """(N,) float64 epoch s: when each beam was measured (clockwise sensors: see module doc)."""
        k = np.arange(len(self.ranges), dtype=np.float64)
        if self.first_beam is not None:
            k = (self.first_beam - k) % len(self.ranges)
        return self.stamp + k * self.time_increment

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: beams with a real range reading inside [range_min, range_max]."""
        r = self.ranges
        with np.errstate(invalid="ignore"):
            return (r >= self.range_min) & (r <= self.range_max)

    # -- ROS LaserScan -----------------------------------------------------------------
    def to_laserscan_fields(self) -> dict[str, Any]:
        """The sensor_msgs/LaserScan fields, ``header.stamp`` as ``{"sec", "nanosec"}``.

        ranges/intensities are float32 arrays (copies), the scalars Python floats that are
        exactly representable in float32. ``points`` and ``first_beam`` have no LaserScan
        field and are not included.
        """
        return {
            "header": {"stamp": _stamp_to_ros(self.stamp), "frame_id": self.frame_id},
            "angle_min": self.angle_min,
            "angle_max": f32(self.angle_max),
            "angle_increment": self.angle_increment,
            "time_increment": self.time_increment,
            "scan_time": self.scan_time,
            "range_min": self.range_min,
            "range_max": self.range_max,
            "ranges": np.array(self.ranges, dtype=np.float32),
            "intensities": np.array(self.intensities, dtype=np.float32),
        }

    @classmethod
    def from_laserscan_fields(cls, d: dict[str, Any], *, first_beam: int | None = None) -> Scan:
        """Inverse of :meth:`to_laserscan_fields`; also accepts a LaserScan from any source
        (e.g. a rosbag) whose ``header.stamp`` has ``sec``/``nanosec`` or is a float."""
        header = d.get("header", {})
        stamp_raw = header.get("stamp", 0.0)
        stamp = _stamp_from_ros(stamp_raw) if isinstance(stamp_raw, dict) else float(stamp_raw)
        ranges = np.asarray(d["ranges"], dtype=np.float32)
        intensities = d.get("intensities")
        if intensities is None or len(intensities) != len(ranges):
            intensities = np.zeros(len(ranges), dtype=np.float32)  # LaserScan allows them empty
        time_increment = f32(d.get("time_increment", 0.0))
        scan_time = f32(d.get("scan_time", 0.0))
        return cls(
            stamp=stamp,
            stamp_end=_stamp_end(stamp, time_increment, len(ranges)),
            angle_min=f32(d["angle_min"]),
            angle_increment=f32(d["angle_increment"]),
            time_increment=time_increment,
            scan_time=scan_time,
            range_min=f32(d.get("range_min", 0.0)),
            range_max=f32(d.get("range_max", 0.0)),
            ranges=ranges,
            intensities=intensities,
            frame_id=str(header.get("frame_id", "base_scan")),
            rpm=_rpm(scan_time),
            first_beam=first_beam,
        )

    # -- value semantics -----------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scan):
            return NotImplemented
        scalars = [*_SCALARS_A, *_SCALARS_B]
        return (
            all(getattr(self, n) == getattr(other, n) for n in scalars)
            and np.array_equal(self.ranges, other.ranges, equal_nan=True)
            and np.array_equal(self.intensities, other.intensities, equal_nan=True)
            and self.points == other.points
        )

    def __repr__(self) -> str:
        n_nan = int(np.isnan(self.ranges).sum())
        n_zero = int((self.ranges == 0).sum())
        return (
            f"Scan(stamp={self.stamp:.6f}, {len(self)} beams, rpm={self.rpm:.1f}, "
            f"valid={int(self.valid.sum())}, no_return={n_zero}, no_data={n_nan}, "
            f"frame_id={self.frame_id!r}{', points=' + str(len(self.points)) if self.points else ''})"
        )


_SCALARS_A = ("stamp", "stamp_end", "angle_min", "angle_increment", "time_increment")
_SCALARS_B = ("scan_time", "range_min", "range_max", "frame_id", "rpm", "first_beam")


def _stamp_end(stamp: float, time_increment: float, n: int) -> float:
    return stamp + max(n - 1, 0) * time_increment


def _rpm(scan_time: float) -> float:
    return 60.0 / scan_time if scan_time > 0 else 0.0
