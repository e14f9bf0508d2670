"""LDS-01 packets → :class:`~drivers.scan.Scan` revolutions, timed by the sensor (sans-I/O).

Revolutions are assembled by angle: a revolution ends after packet 59 or where the packet
index goes back (docs/protocols/lds.md §2), never because of a pause between arrivals, so a
batch of packets read late neither splits nor merges revolutions.

Timing comes from the sensor, not from when the bytes were read. Packet n of a revolution
carries readings 6n..6n+5 and is sent when its last reading is taken (plus WIRE_TIME_S on the
line); at ``rpm`` the sensor sends ``rpm`` packets a second (60 a revolution). So the packet
sequence is a clock: each packet advances the sensor's time by (index step) / rpm, with the
rpm the packet itself reports. :class:`~drivers.clock.DeviceClock` maps that time to host time
from the arrival times (their least-delayed samples). Up to six packets lost inside a
revolution are timed by the index. After more lost packets, a revolution cut short (the index
wraps early) or a pause longer than RESYNC_GAP_S, the index alone cannot say how much time went by: the
revolution collected so far is closed on its own time line and a new line starts, whose offset
the filter learns again from the arrivals (a stamp is never later than its arrival allows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.clock import DeviceClock
from drivers.lds01.codec import (
    NOMINAL_RPM,
    PACKETS_PER_REVOLUTION,
    RANGE_MAX_M,
    RANGE_MIN_M,
    READINGS_PER_PACKET,
    READINGS_PER_REVOLUTION,
    WIRE_TIME_S,
    LDS01Packet,
)
from drivers.scan import Scan

__all__ = ["AssemblerCounters", "LDS01Assembler", "RESYNC_GAP_S"]

RESYNC_GAP_S = 1.0  # no packet for this long: the stream stopped, its time line starts again
MAX_INNER_GAP = 7  # up to 6 packets (20 ms) lost inside a revolution keep the time line
GAP_SLACK_S = (
    0.002  # after lost packets: the first one may have waited this much less than the best
)


def _packet_rate(packet: LDS01Packet) -> float:
    """Packets per second the sensor sends at the rpm it reports (60 per revolution)."""
    rpm = packet.rpm
    return rpm if 60.0 <= rpm <= 600.0 else NOMINAL_RPM


@dataclass(slots=True)
class AssemblerCounters:
    revolutions: int = 0  # scans emitted
    missing_packets: int = 0  # packets absent from emitted revolutions (their readings NaN)
    partial_revolutions: int = 0  # leading partial revolutions dropped after a (re)start
    resyncs: int = 0  # pauses longer than RESYNC_GAP_S: the sensor's time line restarted
    gaps: int = 0  # packets lost between two received ones (a new time line started)


class LDS01Assembler:
    """Packets (with arrival times) → :class:`Scan` revolutions stamped by the sensor's time.

    Missing packets leave their six beams NaN and are counted; the revolution is still
    emitted. The first revolution after a (re)start is dropped unless it starts at packet 0.
    Reading k = 6n + j goes to beam 359 - k (ROS angle (359 - k)°, §3).
    """

    def __init__(self, *, frame_id: str = "base_scan", clock: DeviceClock | None = None) -> None:
        self.frame_id = frame_id
        self.counters = AssemblerCounters()
        self.clock = clock if clock is not None else DeviceClock()
        # index → (packet, sensor time of its sending, arrival)
        self._packets: dict[int, tuple[LDS01Packet, float, float]] = {}
        self._last: tuple[int, float, float] | None = None  # index, sensor time, arrival
        self._fresh = True  # no packet since (re)start
        self._leading_partial = False

    def reset(self) -> None:
        """Forget the revolution in progress and the time line (after a reconnect)."""
        self._packets.clear()
        self._last = None
        self._fresh = True
        self.clock.reset()

    def add(self, packet: LDS01Packet, t: float) -> list[Scan]:
        """Add a packet that arrived at epoch time ``t``; return the revolutions it completed."""
        out: list[Scan] = []
        last = self._last
        if last is not None:
            step = (packet.index - last[0]) % PACKETS_PER_REVOLUTION or PACKETS_PER_REVOLUTION
            paused = t - last[2] > RESYNC_GAP_S
            # a few packets lost inside a revolution: they took their time, the index says it
            lost_inside = 1 < step <= MAX_INNER_GAP and packet.index > last[0]
            if paused or (step != 1 and not lost_inside):
                # a stopped stream, or lost packets: the index no longer says how much time
                # went by (whole revolutions may be missing, or the unit skipped ahead), so
                # what was collected is closed on its time line and a new one starts
                out += self._close()
                if paused:
                    self.counters.resyncs += 1
                else:
                    self.counters.gaps += 1
                self.clock.reset()
                last = self._last = None
            elif packet.index <= last[0] and self._packets:
                out += self._close()
        device_t = 0.0 if last is None else last[1] + step / _packet_rate(packet)
        if self._fresh:
            self._fresh = False
            self._leading_partial = packet.index != 0
        self.clock.observe(device_t, t)
        self._packets[packet.index] = (packet, device_t, t)
        self._last = (packet.index, device_t, t)
        if packet.index == PACKETS_PER_REVOLUTION - 1:
            out += self._close()
        return out

    def flush(self) -> list[Scan]:
        """Emit the revolution in progress (the stream stalled); the next one starts afresh."""
        out = self._close() if self._packets else []
        self.reset()
        return out

    def _close(self) -> list[Scan]:
        entries = sorted(self._packets.items())
        self._packets.clear()
        if not entries:
            return []
        if self._leading_partial:
            self._leading_partial = False
            self.counters.partial_revolutions += 1
            return []
        self.counters.missing_packets += PACKETS_PER_REVOLUTION - len(entries)
        self.counters.revolutions += 1
        return [self._build(entries)]

    def _build(self, entries: list[tuple[int, tuple[LDS01Packet, float, float]]]) -> Scan:
        n = np.array([i for i, _ in entries])
        ranges_mm = np.array([e[0].ranges_mm for _, e in entries], dtype=np.float64)
        intens = np.array([e[0].intensities for _, e in entries], dtype=np.float32)
        sent = np.array([e[1] for _, e in entries])
        arrivals = np.array([e[2] for _, e in entries])
        speeds = np.array([e[0].speed for _, e in entries], dtype=np.float64)
        mean_rpm = float(speeds.mean()) / 10.0
        rpm = mean_rpm if mean_rpm > 0 else NOMINAL_RPM
        k = READINGS_PER_PACKET * n[:, None] + np.arange(READINGS_PER_PACKET)  # (P, 6)
        beams = (READINGS_PER_REVOLUTION - 1 - k).ravel()
        ranges = np.full(READINGS_PER_REVOLUTION, np.nan, dtype=np.float32)
        intensities = np.full(READINGS_PER_REVOLUTION, np.nan, dtype=np.float32)
        ranges[beams] = (ranges_mm / 1000.0).ravel()
        intensities[beams] = intens.ravel()
        reading_dt = 60.0 / rpm / READINGS_PER_REVOLUTION
        lead = WIRE_TIME_S + (READINGS_PER_PACKET * n + READINGS_PER_PACKET - 1) * reading_dt
        # reading 0 in sensor time (every packet's estimate, averaged), then in host time;
        # never after what the earliest arrival allows
        start = self.clock.to_host(float(np.mean(sent - lead)))
        stamp = min(start, float(np.min(arrivals - lead)))
        return Scan.from_revolution(
            stamp=stamp,
            rpm=rpm,
            ranges=ranges,
            intensities=intensities,
            angle_min=0.0,
            angle_increment=2 * np.pi / READINGS_PER_REVOLUTION,
            range_min=RANGE_MIN_M,
            range_max=RANGE_MAX_M,
            frame_id=self.frame_id,
            first_beam=READINGS_PER_REVOLUTION - 1,
        )
