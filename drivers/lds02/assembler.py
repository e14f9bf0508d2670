"""LDS-02 (LD08) frames → :class:`~drivers.scan.Scan` revolutions, timed by the sensor (sans-I/O).

Facts from docs/protocols/lds.md §5–§8. Revolutions are assembled by angle (the raw angle
jumps back by more than 350°, §8), never because of a pause between arrivals. Timing comes
from each frame's own millisecond timestamp (§6), taken as the time of the frame's last
point; :class:`~drivers.clock.DeviceClock` maps it to host time from the arrival times, so a
batch of frames read late keeps the times they were measured at.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.clock import DeviceClock, unwrap_counter
from drivers.lds02.codec import (
    POINTS_PER_FRAME,
    RANGE_MAX_M,
    RANGE_MIN_M,
    SAMPLE_RATE_HZ,
    WIRE_TIME_S,
    LDS02Frame,
    point_angles,
    to_rotation_centre,
)
from drivers.scan import Scan, ScanPoints

__all__ = ["LDS02Assembler", "LDS02AssemblerCounters", "TIMESTAMP_MODULUS_MS"]

TIMESTAMP_MODULUS_MS = 1 << 16  # the u16 timestamp wraps (its wrap-around is UNCONFIRMED, §6)
# more than this between two frames' timestamps: the sensor restarted (or its time line did)
MAX_TIMESTAMP_STEP_S = 5.0


@dataclass(slots=True)
class LDS02AssemblerCounters:
    revolutions: int = 0
    resyncs: int = 0  # timestamps that went back or leapt: the sensor's time line restarted
    missing_points: int = 0  # estimated from angle gaps larger than the point spacing
    partial_revolutions: int = 0  # leading partial revolutions dropped after a (re)start


class LDS02Assembler:
    """Frames (with arrival times) → :class:`Scan` revolutions with their raw points.

    A revolution ends where the raw angle jumps back by more than 350° (§8), or when the
    sensor's timestamps say that a revolution's time passed between two frames (frames
    were lost), or when its time line restarted, or once it holds a second of
    samples (MAX_POINTS: a sensor whose angle never wraps, e.g. a stalled one that keeps
    sending speed-0 frames, must not grow it without bound). The first revolution after a
    (re)start is dropped unless it starts within the first frame's span of 0°.

    Binning (the ld08 LaserScan rules on a regular grid): beam b covers ROS angles within
    ±0.5° of b degrees; the nearest point wins a shared beam (and brings its intensity);
    a beam with no point is NaN; one whose only points had distance 0 is 0.0 (no return —
    the ld08 driver drops those points, so it would publish NaN there).

    Timing: points are sampled at 2.3 kHz; a frame's timestamp is its last point's time and
    the frame then takes WIRE_TIME_S on the line, so the clock filter's host time of the
    timestamp (its least-delayed arrival) less WIRE_TIME_S is when the last point was taken.
    The earliest per-frame estimate of the first point's time is kept, and point times follow
    from the angles and the speed.
    """

    START_WINDOW_DEG = 12.0  # one frame spans ~10.3° at 6 Hz
    MAX_POINTS = int(SAMPLE_RATE_HZ)  # 1 s of samples: any revolution at >= 1 Hz has fewer

    def __init__(self, *, frame_id: str = "base_scan", clock: DeviceClock | None = None) -> None:
        self.frame_id = frame_id
        self.counters = LDS02AssemblerCounters()
        self.clock = clock if clock is not None else DeviceClock()
        self._angles: list[float] = []  # raw device angles (deg) of the revolution so far
        self._dist: list[int] = []
        self._conf: list[int] = []
        self._times: list[float] = []  # sensor time (s) of each point
        self._speeds: list[int] = []
        self._last: tuple[float, int, float] | None = None  # raw angle, raw ms, sensor time
        self._fresh = True
        self._leading_partial = False

    def reset(self) -> None:
        for part in (self._angles, self._dist, self._conf, self._times, self._speeds):
            part.clear()
        self._last = None
        self._fresh = True
        self.clock.reset()

    def add(self, frame: LDS02Frame, t: float) -> list[Scan]:
        """Add a frame that arrived at epoch time ``t``; return the revolutions it completed."""
        # plain Python per frame (12 points): numpy's per-call cost would dominate here
        out: list[Scan] = []
        a = point_angles(frame.start_angle, frame.end_angle)
        device_t = self._device_time(frame, out)
        self.clock.observe(device_t, t)
        times = [
            device_t - (POINTS_PER_FRAME - 1 - i) / SAMPLE_RATE_HZ for i in range(POINTS_PER_FRAME)
        ]
        speed = frame.speed if frame.speed > 0 else 360.0 * 6
        prev = a[0]
        if self._last is not None:
            prev, _, last_t = self._last
            gap_deg = (a[0] - prev) % 360.0
            if self._angles and device_t - last_t > gap_deg / speed + 360.0 / speed:
                out += self._close()
        lo = 0
        for i, angle in enumerate(a):
            if angle - prev < -350.0:  # the angle jumped back: a revolution ended (§8)
                if i > lo:
                    self._append(frame, a, times, lo, i)
                out += self._close()
                lo = i
            prev = angle
        self._append(frame, a, times, lo, POINTS_PER_FRAME)
        self._last = (a[-1], frame.timestamp_ms, device_t)
        if len(self._angles) >= self.MAX_POINTS:
            out += self._close()
        return out

    def _device_time(self, frame: LDS02Frame, out: list[Scan]) -> float:
        """The frame's timestamp as seconds on the current time line; a timestamp that went
        back or leapt ends the revolution (added to ``out``) and restarts the time line."""
        if self._last is None:
            return 0.0
        _, last_ms, last_t = self._last
        step = unwrap_counter(last_ms, frame.timestamp_ms, TIMESTAMP_MODULUS_MS)
        if step is not None and step / 1000.0 <= MAX_TIMESTAMP_STEP_S:
            return last_t + step / 1000.0
        out += self._close()
        self.counters.resyncs += 1
        self.clock.reset()
        self._last = None
        return 0.0

    def flush(self) -> list[Scan]:
        out = self._close() if self._angles else []
        self.reset()
        return out

    def _append(
        self, frame: LDS02Frame, a: list[float], times: list[float], lo: int, hi: int
    ) -> None:
        if self._fresh:
            self._fresh = False
            self._leading_partial = a[lo] > self.START_WINDOW_DEG
        self._angles += a[lo:hi]
        self._dist += frame.distances_mm[lo:hi]
        self._conf += frame.confidences[lo:hi]
        self._times += times[lo:hi]
        self._speeds.append(frame.speed)

    def _close(self) -> list[Scan]:
        if not self._angles:
            return []
        raw = np.array(self._angles)
        dist = np.array(self._dist, dtype=np.float64)
        conf = np.array(self._conf, dtype=np.float32)
        times = np.array(self._times)
        # sensor time → host time: one offset for the revolution (the drift within it is nil)
        times += self.clock.to_host(float(times[-1])) - float(times[-1]) - WIRE_TIME_S
        speed = float(np.mean(self._speeds))
        for part in (self._angles, self._dist, self._conf, self._times, self._speeds):
            part.clear()
        if self._leading_partial:
            self._leading_partial = False
            self.counters.partial_revolutions += 1
            return []
        if speed <= 0:
            speed = SAMPLE_RATE_HZ  # 1°/sample: a guess that keeps the arithmetic finite
        self.counters.revolutions += 1
        self.counters.missing_points += self._count_missing(raw, speed)
        return [self._build(raw, dist, conf, times, speed)]

    @staticmethod
    def _count_missing(raw: np.ndarray, speed: float) -> int:
        spacing = speed / SAMPLE_RATE_HZ
        inner = np.maximum(np.rint(np.diff(raw) / spacing) - 1, 0).sum()
        lead = math.floor(raw[0] / spacing)  # points that would fit in [0°, first)
        tail = max(math.ceil((360.0 - raw[-1]) / spacing) - 1, 0)  # ... in (last, 360°)
        return int(inner) + lead + tail

    def _build(
        self, raw: np.ndarray, dist: np.ndarray, conf: np.ndarray, times: np.ndarray, speed: float
    ) -> Scan:
        elapsed = (raw - raw[0]) / speed  # raw angles increase through a revolution
        stamp = float(np.min(times - elapsed))
        angle_deg, range_mm = to_rotation_centre(raw, dist)
        points = ScanPoints(
            angles=np.radians(angle_deg),
            ranges=range_mm / 1000.0,
            intensities=conf,
            stamps=stamp + elapsed,
        )
        beams = np.rint(angle_deg).astype(np.int64) % 360
        ranges = np.full(360, np.nan, dtype=np.float32)
        intensities = np.full(360, np.nan, dtype=np.float32)
        zero = range_mm == 0
        ranges[beams[zero]] = 0.0
        intensities[beams[zero]] = 0.0
        hit = np.flatnonzero(~zero)
        # nearest point per beam: sort by (beam, range) and keep each beam's first
        order = hit[np.lexsort((range_mm[hit], beams[hit]))]
        keep = order[np.r_[True, beams[order][1:] != beams[order][:-1]]] if len(order) else order
        ranges[beams[keep]] = range_mm[keep] / 1000.0
        intensities[beams[keep]] = conf[keep]
        return Scan.from_revolution(
            stamp=stamp,
            rpm=speed / 6.0,
            ranges=ranges,
            intensities=intensities,
            angle_min=0.0,
            angle_increment=2 * math.pi / 360,
            range_min=RANGE_MIN_M,
            range_max=RANGE_MAX_M,
            frame_id=self.frame_id,
            points=points,
            first_beam=int(beams[0]),
        )
