"""drivers/health.py: one backoff, one rate estimator with its stall flag, one percentile helper,
and the lidar driver reporting a silent device with them (rate 0, stalled within 1 s)."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest
from fake_clock import FakeClock
from waiting import wait_for

from drivers.health import (
    BACKOFF_IDLE_S,
    BACKOFF_MAX_S,
    BACKOFF_PATIENT_S,
    MAX_LOOK_GAP_S,
    STALL_AFTER_S,
    Backoff,
    RateEstimator,
    SilenceClock,
    percentiles,
)
from drivers.lds01 import LDS01Driver, encode_packet
from drivers.velocity import DEADMAN_TIMEOUT_S
from firmware_sim.pty import PtyDevice


def test_backoff_doubles_to_its_limit_and_resets() -> None:
    b = Backoff(0.2, 2.0)
    assert [b.next() for _ in range(6)] == [0.2, 0.4, 0.8, 1.6, 2.0, 2.0]
    b.reset()
    assert b.next() == 0.2
    with pytest.raises(ValueError):
        Backoff(0.0, 1.0)
    with pytest.raises(ValueError):
        Backoff(2.0, 1.0)


def test_backoff_finds_a_returning_device_within_half_a_second_then_slows_down() -> None:
    clock = FakeClock(100.0)
    b = Backoff(clock=clock)  # the defaults: the reconnection policy of drivers/health.py
    waits = []
    while clock.now < 100.0 + BACKOFF_PATIENT_S + 10.0:  # a device gone for 40 s
        waits.append(b.next())
        clock.now += waits[-1] + 0.001  # each failed attempt costs a millisecond
    young = waits[: next(i for i, w in enumerate(waits) if w == BACKOFF_IDLE_S)]
    assert young[:3] == [0.1, 0.2, 0.4] and max(young) == BACKOFF_MAX_S == 0.5
    assert sum(young) == pytest.approx(BACKOFF_PATIENT_S, abs=0.6)  # 0.5 s apart for 30 s
    assert set(waits[len(young) :]) == {BACKOFF_IDLE_S}  # then one attempt every 2 s
    b.reset()  # a session came up: the next outage starts afresh
    assert b.next() == 0.1
    assert Backoff(0.2, 3.0, idle_s=1.0).idle_s == 3.0  # never faster than the young phase


def looking(clock: FakeClock, rate: RateEstimator, seconds: float, step: float = 0.01) -> None:
    """The driver's cycle: time passes and the driver looks every ``step``."""
    for _ in range(round(seconds / step)):
        clock.now += step
        rate.look()


def test_rate_is_exact_while_steady_then_decays_and_is_zero_once_stalled() -> None:
    clock = FakeClock(100.0)
    rate = RateEstimator(clock=clock)
    assert rate.rate_hz() == 0.0 and not rate.stalled() and rate.silence_s() is None
    rate.start()
    for _ in range(41):  # 20 Hz for 2 s
        rate.tick()
        looking(clock, rate, 0.05)
    clock.now -= 0.05
    assert rate.rate_hz() == pytest.approx(20.0)
    looking(clock, rate, 0.1)  # two periods without a sample: the figure already falls
    first = rate.rate_hz()
    looking(clock, rate, 0.2)
    second = rate.rate_hz()
    assert 20.0 > first > second > 0.0 and not rate.stalled()
    looking(clock, rate, 0.26)  # 0.56 s of silence in all
    assert rate.stalled() and rate.rate_hz() == 0.0
    assert rate.silence_s() == pytest.approx(0.56)
    rate.tick()  # one sample ends the stall; the rate counts the gap within the 2 s window
    assert not rate.stalled() and 0.0 < rate.rate_hz() < 20.0
    looking(clock, rate, 2.5)
    assert rate.rate_hz() == 0.0 and rate.stalled()


def test_a_session_that_never_delivers_is_stalled_from_its_start() -> None:
    clock = FakeClock(100.0)
    rate = RateEstimator(clock=clock)
    looking(clock, rate, 1.0)
    assert not rate.stalled()  # not armed: no session yet
    rate.start()
    looking(clock, rate, 0.4)
    assert not rate.stalled()
    looking(clock, rate, 0.2)
    assert rate.stalled()


def test_time_our_process_did_not_run_is_not_the_devices_silence() -> None:
    """A 2 s gap between two looks (the process starved) counts as MAX_LOOK_GAP_S only: the
    device is not stalled for it; a device silent while the driver runs still is."""
    clock = FakeClock(100.0)
    rate = RateEstimator(clock=clock)
    rate.start()
    rate.tick()
    clock.now += 2.0
    rate.look()
    assert not rate.stalled() and rate.silence_s() == pytest.approx(2.0)
    rate.tick()  # the backlog arrives as the process runs again
    looking(clock, rate, STALL_AFTER_S + 0.04)
    assert rate.stalled()
    quiet = SilenceClock(clock=clock)
    clock.now += 5.0
    assert quiet.seconds() == pytest.approx(MAX_LOOK_GAP_S)
    quiet.look()
    quiet.reset()
    assert quiet.seconds() == 0.0


def test_the_stall_threshold_is_the_deadman() -> None:
    # a gap shorter than the cmd_vel deadman must not stall a wheel source (docs/wheel_sources.md)
    assert STALL_AFTER_S == DEADMAN_TIMEOUT_S


def test_percentiles_keys_and_values_match_numpy() -> None:
    values = [3.0, 1.0, 4.0, 1.5, 9.0, 2.6, 5.3, 5.8]
    got = percentiles(values)
    assert list(got) == ["p50", "p95", "p99", "max"]
    for p in (50, 95, 99):
        assert got[f"p{p}"] == round(float(np.percentile(values, p)), 2)
    assert got["max"] == 9.0
    assert percentiles([0.001, 0.002], scale=1000) == {
        "p50": 1.5,
        "p95": 1.95,
        "p99": 1.99,
        "max": 2.0,
    }
    assert percentiles([]) == {"p50": None, "p95": None, "p99": None, "max": None}


def _revolution(rev: int) -> bytes:
    return b"".join(
        encode_packet(n, 3000, [1000 + rev] * 6, [2000] * 6) for n in range(60)
    )  # 300 rpm: one revolution per 0.2 s


@pytest.mark.timeout(30)
async def test_a_connected_but_silent_lidar_shows_rate_zero_and_stalled_within_1s(
    tmp_path: Path,
) -> None:
    path = tmp_path / "lds"
    device = PtyDevice(path, lambda data: None)
    device.open()
    scans: list[float] = []
    # the 'b'-resend hook waits 10 s here: only the stall flag is under test
    driver = LDS01Driver(str(path), on_scan=lambda s: scans.append(time.monotonic()),
                         stall_timeout_s=10.0)  # fmt: skip
    task = asyncio.create_task(driver.run())
    try:
        await wait_for(lambda: driver.connected, timeout=10)
        for rev in range(12):  # 5 Hz for 2.4 s, then silence with the port open
            device.write(_revolution(rev))
            await asyncio.sleep(0.2)
        await wait_for(lambda: len(scans) >= 10, timeout=10)
        streaming = driver.status()
        await wait_for(lambda: driver.status()["stalled"], timeout=2.0)
        noticed = time.monotonic() - scans[-1]
        status = driver.status()
    finally:
        await driver.stop()
        await task
        device.close()
    assert 4.0 < streaming["rate_hz"] < 6.0 and not streaming["stalled"], streaming
    assert 0.45 <= noticed < 1.0, noticed
    assert status["connected"] and status["rate_hz"] == 0.0, status
    assert "stalled" in status["last_error"] and status["stalled_episodes"] == 1, status


def test_without_a_look_cap_the_silence_is_the_wall_clocks() -> None:
    """For a consumer with no cycle of its own (the service's pose rate)."""
    clock = FakeClock(100.0)
    rate = RateEstimator(max_look_gap_s=None, clock=clock)
    rate.start()
    for _ in range(10):
        rate.tick()
        clock.now += 0.2
    assert rate.rate_hz() == pytest.approx(5.0, rel=0.3) and not rate.stalled()
    clock.now += STALL_AFTER_S
    assert rate.stalled() and rate.rate_hz() == 0.0
