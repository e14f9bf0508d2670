"""drivers/clock.py: device time → host time, byte-free (docs/clock.md)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.clock import DeviceClock, unwrap_counter

OFFSET = 1_700_000_000.0  # the host epoch at device time 0


def test_the_least_delayed_samples_set_the_offset_and_bursts_do_not_move_it() -> None:
    rng = np.random.default_rng(1)
    clock = DeviceClock()
    errors = []
    for i in range(3000):  # 10 s of a 300 Hz device
        d = i / 300.0
        delay = 0.0005 + rng.exponential(0.002)
        if 1000 <= i % 1500 < 1090:  # a 300 ms stall: everything arrives at its end, at once
            delay = (1090 - i % 1500) / 300.0
        host = clock.observe(d, OFFSET + d + delay)
        errors.append(host - (OFFSET + d))
    late = np.abs(errors[300:])
    assert late.max() < 0.004  # the burst's samples keep their send times
    assert np.median(late) < 0.001


def test_a_mapped_time_is_never_after_its_arrival() -> None:
    clock = DeviceClock()
    clock.observe(0.0, OFFSET + 0.010)
    assert clock.observe(1.0, OFFSET + 1.002) == pytest.approx(OFFSET + 1.002)
    assert clock.counters.clamped == 0  # the offset shrank to the new minimum instead
    assert clock.to_host(0.0) == pytest.approx(OFFSET + 0.002)


@pytest.mark.parametrize("ppm", [-200.0, 80.0, 300.0])
def test_drift_between_the_crystals_is_followed(ppm: float) -> None:
    rng = np.random.default_rng(2)
    clock = DeviceClock()
    worst = 0.0
    for i in range(20 * 50):  # 20 s at 50 Hz, delays of a few ms
        d = i / 50.0
        true_host = OFFSET + d * (1.0 + ppm * 1e-6)
        host = clock.observe(d, true_host + 0.0003 + rng.exponential(0.003))
        if i > 10 * 50:
            worst = max(worst, abs(host - true_host))
    assert worst < 0.001
    assert clock.status()["drift_ppm"] == pytest.approx(ppm, abs=60)


def test_a_device_reboot_resets_the_estimate() -> None:
    clock = DeviceClock()
    for i in range(50):
        clock.observe(100.0 + i * 0.02, OFFSET + i * 0.02 + 0.001)
    # the device restarts: its time starts again from 0 at host OFFSET + 2
    host = clock.observe(0.0, OFFSET + 2.0 + 0.001)
    assert clock.counters.resets == 1
    assert host == pytest.approx(OFFSET + 2.001)
    assert clock.observe(0.02, OFFSET + 2.0205) == pytest.approx(OFFSET + 2.0205)


def test_a_time_line_that_skipped_ahead_is_reanchored_within_the_jump_window() -> None:
    clock = DeviceClock(max_delay_s=0.1, jump_window_s=1.0)
    for i in range(300):
        clock.observe(i / 100.0, OFFSET + i / 100.0 + 0.001)
    # from device time 3 s on the device's time lags the host by 0.25 s (it lost 0.25 s)
    hosts = [clock.observe(3.0 + i / 100.0, OFFSET + 3.25 + i / 100.0 + 0.001) for i in range(300)]
    assert clock.counters.jumps == 1
    assert hosts[-1] == pytest.approx(OFFSET + 3.25 + 2.99 + 0.001, abs=1e-6)
    assert abs(hosts[150] - (OFFSET + 3.25 + 1.5)) < 0.002


def test_a_sustained_load_below_the_jump_bound_is_not_a_jump() -> None:
    rng = np.random.default_rng(3)
    clock = DeviceClock()
    for i in range(1000):  # every sample 20-90 ms late, but some less than others
        clock.observe(i / 100.0, OFFSET + i / 100.0 + rng.uniform(0.02, 0.09))
    assert clock.counters.jumps == 0
    assert clock.to_host(5.0) - (OFFSET + 5.0) == pytest.approx(0.02, abs=0.003)


def test_to_host_before_any_sample_is_an_error() -> None:
    with pytest.raises(RuntimeError):
        DeviceClock().to_host(0.0)


def test_unwrap_counter_steps_forward_and_sees_a_counter_that_went_back() -> None:
    assert unwrap_counter(65530, 4, 1 << 16) == 10
    assert unwrap_counter(100, 160, 1 << 16) == 60
    assert unwrap_counter(5000, 20, 1 << 32) is None  # a reboot: millis went back


def test_status_reports_the_estimate() -> None:
    clock = DeviceClock()
    clock.observe(1.0, OFFSET + 1.004)
    st = clock.status()
    assert st["offset_s"] == pytest.approx(OFFSET + 0.004) and st["samples"] == 1
    assert st["delay_ms"] == 0.0 and st["jumps"] == 0
