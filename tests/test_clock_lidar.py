"""The lidar assemblers under late bursts, byte-free: revolutions by angle, stamps by the
sensor's time (drivers/lds01/assembler.py, drivers/lds02/assembler.py, docs/clock.md)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.lds01 import WIRE_TIME_S, LDS01Assembler, LDS01Packet
from drivers.lds02 import WIRE_TIME_S as LD08_WIRE_TIME_S
from drivers.lds02 import LDS02Assembler, LDS02Frame
from drivers.scan import Scan

T0 = 1_700_000_000.0


def late(
    sent: np.ndarray, rng: np.random.Generator, stalls: list[tuple[float, float]]
) -> np.ndarray:
    """Arrival times: a little jitter, and everything sent during a stall read at its end."""
    arrival = sent + 0.0002 + rng.exponential(0.001, len(sent))
    for start, length in stalls:
        held = (sent >= start) & (sent < start + length)
        arrival[held] = np.maximum(arrival[held], start + length)
    return arrival


def lds01_stream(
    revs: int, rng: np.random.Generator
) -> tuple[list[LDS01Packet], np.ndarray, list[float]]:
    packets, sent, starts = [], [], []
    t = T0
    for _ in range(revs):
        rpm = 300.0 + rng.normal(0, 1.0)
        speed = round(rpm * 10)
        dt = 60.0 / (speed / 10) / 360
        starts.append(t)
        for n in range(60):
            packets.append(LDS01Packet(n, speed, (0,) * 6, tuple(1000 + n + j for j in range(6))))
            sent.append(t + (6 * n + 5) * dt + WIRE_TIME_S)
        t += 360 * dt
    return packets, np.array(sent), starts


STALLS = [(T0 + 2.0 + 1.3 * i, 0.05 + 0.25 * (i % 2)) for i in range(12)]  # 50-300 ms each


def test_lds01_late_bursts_neither_split_nor_merge_revolutions_and_keep_their_times() -> None:
    rng = np.random.default_rng(4)
    packets, sent, starts = lds01_stream(100, rng)
    arrival = late(sent, rng, STALLS)
    asm = LDS01Assembler()
    scans: list[Scan] = []
    for p, t in zip(packets, arrival, strict=True):
        scans += asm.add(p, float(t))
    assert len(scans) == 100 and asm.counters.missing_packets == 0
    errors = np.array([s.stamp - t for s, t in zip(scans, starts, strict=True)])
    assert np.abs(errors).max() < 0.003  # vs up to 300 ms when stamped on arrival
    assert asm.counters.resyncs == 0 and asm.clock.counters.jumps == 0


def test_lds01_a_pause_of_the_stream_restarts_the_time_line() -> None:
    rng = np.random.default_rng(5)
    packets, sent, starts = lds01_stream(20, rng)
    sent[600:] += 2.0  # the unit stopped for 2 s after revolution 10
    asm = LDS01Assembler()
    scans: list[Scan] = []
    for p, t in zip(packets, late(sent, rng, []), strict=True):
        scans += asm.add(p, float(t))
    assert len(scans) == 20 and asm.counters.resyncs == 1
    assert abs(scans[15].stamp - (starts[15] + 2.0)) < 0.003


def test_lds02_late_bursts_keep_the_frames_timestamps() -> None:
    rng = np.random.default_rng(6)
    frames, sent, first_point = [], [], []
    step = 94  # 0.94° between points: 2162°/s at 2.3 kHz
    a = 0
    for f in range(32 * 60):
        end = (a + 11 * step) % 36000
        last_point = T0 + (12 * f + 11) / 2300.0
        frames.append(
            LDS02Frame(
                2162, a, (800,) * 12, (200,) * 12, end, round((last_point - T0) * 1000) & 0xFFFF
            )
        )
        sent.append(last_point + LD08_WIRE_TIME_S)
        first_point.append(last_point - 11 / 2300.0)
        a = (a + 12 * step) % 36000
    arrival = late(np.array(sent), rng, STALLS)
    asm = LDS02Assembler()
    scans: list[Scan] = []
    for fr, t in zip(frames, arrival, strict=True):
        scans += asm.add(fr, float(t))
    # one revolution every 383 points; 60 s of frames: 5.6 revolutions a second, none split
    assert len(scans) == pytest.approx(12 * 32 * 60 / 383, abs=1)
    assert asm.counters.resyncs == 0
    assert scans[0].points is not None
    for s in scans[1:]:
        assert s.points is not None
        k = int(round((s.points.stamps[0] - T0) * 2300.0))  # the index of its first point
        assert abs(s.points.stamps[0] - (T0 + k / 2300.0)) < 0.002
