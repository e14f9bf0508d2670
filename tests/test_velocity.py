"""VelocityCommand: clamp to the model's limits, reject non-finite input, 0.5 s deadman."""

from __future__ import annotations

import math

import pytest
from fake_clock import FakeClock

from drivers.tb3_models import MODELS
from drivers.velocity import DEADMAN_TIMEOUT_S, VelocityCommand


def test_clamps_to_the_model_limits() -> None:
    burger = MODELS["burger"]
    cmd = VelocityCommand(burger.max_linear_m_s, burger.max_angular_rad_s, clock=FakeClock())
    assert cmd.set(1.0, -10.0) == (0.22, -2.84)
    assert cmd.current() == (0.22, -2.84)
    assert cmd.set(-0.1, 0.5) == (-0.1, 0.5)


def test_deadman_zeroes_after_timeout() -> None:
    clock = FakeClock()
    cmd = VelocityCommand(0.22, 2.84, clock=clock)
    assert DEADMAN_TIMEOUT_S == 0.5
    assert cmd.current() == (0.0, 0.0) and cmd.expired  # nothing commanded yet
    cmd.set(0.1, 0.2)
    clock.now += 0.49
    assert cmd.current() == (0.1, 0.2)
    clock.now += 0.02
    assert cmd.current() == (0.0, 0.0)
    cmd.set(0.05, 0.0)  # a new command revives it
    assert cmd.current() == (0.05, 0.0)


def test_clock_stepping_back_stops_rather_than_keeps_driving() -> None:
    clock = FakeClock()
    cmd = VelocityCommand(0.22, 2.84, clock=clock)
    cmd.set(0.1, 0.0)
    clock.now -= 3600
    assert cmd.current() == (0.0, 0.0)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_rejects_non_finite(bad: float) -> None:
    cmd = VelocityCommand(0.22, 2.84, clock=FakeClock())
    cmd.set(0.1, 0.1)
    with pytest.raises(ValueError):
        cmd.set(bad, 0.0)
    with pytest.raises(ValueError):
        cmd.set(0.0, bad)
    assert cmd.current() == (0.1, 0.1)  # the previous command stands


def test_generation_and_stop() -> None:
    cmd = VelocityCommand(0.22, 2.84, clock=FakeClock())
    g0 = cmd.generation
    cmd.set(0.1, 0.0)
    assert cmd.generation == g0 + 1
    cmd.stop()
    assert cmd.current() == (0.0, 0.0) and cmd.generation == g0 + 2


@pytest.mark.parametrize("limits", [(0.0, 1.0), (1.0, -1.0), (math.nan, 1.0)])
def test_rejects_bad_limits(limits: tuple[float, float]) -> None:
    with pytest.raises(ValueError):
        VelocityCommand(*limits)


def test_limits_that_shrink_after_a_command_apply_to_it() -> None:
    """A wheel source learns the model at connection: a command set before must obey it."""
    cmd = VelocityCommand(0.26, 2.84, clock=FakeClock())  # the widest of all models
    cmd.set(0.25, 2.5)
    cmd.max_linear, cmd.max_angular = 0.22, 1.82
    assert cmd.current() == (0.22, 1.82)
