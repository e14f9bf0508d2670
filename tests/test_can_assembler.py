"""EncoderAssembler (drivers/can/assembler.py), byte-free: readings and times in, pairs out.

Pairing by alive counter, unwrapping the 32-bit tick counters, and a robot restart (from the
uptime in ROBOT_STATUS, or from an impossible jump without it) continuing the odometry instead
of jumping it.
"""

from __future__ import annotations

import pytest

from drivers.can.assembler import HOLD_S, EncoderAssembler, EncoderPair

BITS = 32
MAX_TICKS_PER_S = 4000.0  # a burger wheel at the firmware's top speed is about 3800 ticks/s


def assembler(*, uptime: bool = True, right_sign: int = 1) -> EncoderAssembler:
    return EncoderAssembler(
        tick_bits=BITS, max_ticks_per_s=MAX_TICKS_PER_S, has_uptime=uptime, right_sign=right_sign
    )


def both(
    a: EncoderAssembler, counter: int, left: int, right: int, t: float, vel: float = 0.0
) -> list[EncoderPair]:
    out = a.wheel(0, counter, left, vel, t)
    return out + a.wheel(1, counter, right, vel, t)


def wrap(value: int) -> int:
    """A cumulative count as the frame's signed 32-bit signal carries it."""
    return (value + 2**31) % 2**32 - 2**31


def test_a_left_and_right_frame_of_one_instant_make_a_pair() -> None:
    a = assembler()
    assert a.wheel(0, 3, 100, 1.5, 0.0) == []
    (pair,) = a.wheel(1, 3, 200, -0.5, 0.001)
    assert pair == EncoderPair(0.001, 100, 200, 1.5, -0.5)  # the first pair is the origin
    (pair,) = both(a, 4, 130, 260, 0.02)
    assert (pair.left_ticks, pair.right_ticks) == (130, 260)
    assert a.counters.pairs == 2 and a.counters.unpaired == 0


def test_a_frame_whose_partner_was_lost_is_dropped_not_paired_across_instants() -> None:
    a = assembler()
    both(a, 0, 0, 0, 0.0)
    assert a.wheel(0, 1, 10, 0.0, 0.02) == []  # its right partner is lost
    assert a.wheel(1, 2, 22, 0.0, 0.04) == []  # the next instant: counters differ
    (pair,) = a.wheel(0, 2, 21, 0.0, 0.041)
    assert (pair.left_ticks, pair.right_ticks) == (21, 22)
    assert a.counters.unpaired == 1


def test_frames_without_a_counter_pair_in_arrival_order() -> None:
    a = assembler()
    assert a.wheel(1, None, 5, 0.0, 0.0) == []
    (pair,) = a.wheel(0, None, 7, 0.0, 0.0)
    assert (pair.left_ticks, pair.right_ticks) == (7, 5)


def test_ticks_are_unwrapped_across_the_int32_boundary() -> None:
    a = assembler()
    start = 2**31 - 50
    both(a, 0, wrap(start), wrap(-start), 0.0)
    (pair,) = both(a, 1, wrap(start + 60), wrap(-start - 60), 0.02)
    assert (pair.left_ticks, pair.right_ticks) == (start + 60, -start - 60)


def test_signs_apply_to_ticks_and_speeds() -> None:
    a = assembler(right_sign=-1)
    both(a, 0, 0, 0, 0.0)
    (pair,) = both(a, 1, 40, -40, 0.02, vel=2.0)
    assert (pair.left_ticks, pair.right_ticks) == (40, 40)
    assert (pair.left_velocity_rad_s, pair.right_velocity_rad_s) == (2.0, -2.0)


def test_without_uptime_a_jump_the_wheels_cannot_make_is_a_restart() -> None:
    a = assembler(uptime=False)
    both(a, 0, 1000, 1000, 0.0)
    both(a, 1, 1050, 1050, 0.02)
    # 0.02 s later the counters sit 500 000 ticks away: a rebooted robot, not motion
    (pair,) = both(a, 2, 501_050, -3, 0.04)
    assert (pair.left_ticks, pair.right_ticks) == (1050, 1050)
    assert a.counters.tick_rebases == 1
    (pair,) = both(a, 3, 501_080, 27, 0.06)  # and it integrates from the new counters
    assert (pair.left_ticks, pair.right_ticks) == (1080, 1080)


def test_uptime_running_backwards_rebases_even_a_small_jump() -> None:
    a = assembler()
    a.status(100.0, 0.0)
    both(a, 0, 5000, 5000, 0.0)
    both(a, 1, 5010, 5010, 0.02)
    a.status(1.0, 0.05)  # a quick reboot: the counters restarted near zero
    (pair,) = both(a, 2, 30, 30, 0.06)
    assert (pair.left_ticks, pair.right_ticks) == (5010, 5010) and a.counters.tick_rebases == 1


def test_uptime_that_advanced_less_than_our_clock_is_a_restart() -> None:
    a = assembler()
    a.status(10.0, 0.0)
    both(a, 0, 0, 0, 0.0)
    a.gap()  # the frames stop for 10 s
    assert both(a, 1, 7, 7, 10.0) == []  # after a gap the pair waits for a status to tell
    (pair,) = a.status(13.0, 10.05)  # 20 s of uptime expected, 13 s reported: it rebooted
    assert (pair.left_ticks, pair.right_ticks) == (0, 0) and a.counters.tick_rebases == 1


def test_after_a_gap_the_pair_goes_on_if_no_status_comes_within_the_hold() -> None:
    a = assembler()
    a.status(10.0, 0.0)
    both(a, 0, 0, 0, 0.0)
    a.gap()
    assert both(a, 1, 100, 100, 1.0) == []
    (pair,) = both(a, 2, 110, 110, 1.0 + HOLD_S + 0.01)
    assert (pair.left_ticks, pair.right_ticks) == (110, 110) and a.counters.tick_rebases == 0


def test_a_gap_without_a_restart_integrates_the_motion_made_meanwhile() -> None:
    a = assembler()
    a.status(10.0, 0.0)
    both(a, 0, 0, 0, 0.0)
    a.gap()
    assert both(a, 1, 900, 800, 1.0) == []  # held for the status
    (pair,) = a.status(11.0, 1.02)  # uptime as expected: no restart
    assert (pair.left_ticks, pair.right_ticks) == (900, 800) and a.counters.tick_rebases == 0


@pytest.mark.parametrize("uptime", [250.0, 255.0])
def test_uptime_wrapping_at_256_is_not_a_restart(uptime: float) -> None:
    a = assembler()
    a.status(uptime, 0.0)
    both(a, 0, 0, 0, 0.0)
    a.status((uptime + 3) % 256, 3.0)
    (pair,) = both(a, 1, 10, 10, 3.01)
    assert a.counters.tick_rebases == 0 and pair.left_ticks == 10
