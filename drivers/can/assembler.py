"""Wheel-encoder frames → encoder pairs with cumulative ticks: sans-I/O, no bytes, no clock.

The CAN driver (drivers/can/driver.py) decodes each frame (drivers/can/profile.py) and hands
the assembler what it carries, with the moment it arrived (``t``, monotonic seconds):

- :meth:`EncoderAssembler.wheel` — one WHEEL_LEFT / WHEEL_RIGHT frame: side, alive counter,
  the raw tick counter (``tick_bits`` wide, signed, wrapping), the wheel speed;
- :meth:`EncoderAssembler.status` — one ROBOT_STATUS: the robot's uptime (s mod 256);
- :meth:`EncoderAssembler.gap` — the driver saw the frames stop (the source stalled).

It returns the :class:`EncoderPair` s that are complete. Its three jobs:

1. **Pairing**: a left and a right frame of one sampling instant carry the same alive
   counter; a frame whose partner never came is dropped (``unpaired``).
2. **Unwrapping**: each side's raw counter is unwrapped against the previous one into a
   cumulative count; the first pair is the origin.
3. **Reboot detection**: a robot that restarted counts from a new origin; its pair must not
   be integrated as a jump. With an uptime signal: the uptime ran backwards (but for its
   wrap), or it advanced by more than ``UPTIME_TOLERANCE_S`` from what our clock says. After
   a gap the next pair is held up to ``HOLD_S`` for a status to tell. Without an uptime
   signal: a jump larger than the wheels can turn in the elapsed time (1.5 × the firmware's
   top speed, plus 0.1 s) is taken as a restart. Either way the odometry continues from the
   new counters (``tick_rebases``).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers.can.profile import unwrap_signed

__all__ = ["EncoderAssembler", "EncoderPair", "HOLD_S", "UPTIME_TOLERANCE_S"]

HOLD_S = 0.3  # after a gap, wait this long for a ROBOT_STATUS (100 ms period) before going on
UPTIME_TOLERANCE_S = 2.0  # whole-second uptime vs our clock: more apart = the robot restarted
UPTIME_MODULUS = 256


@dataclass(frozen=True, slots=True)
class EncoderPair:
    """Both wheels at one sampling instant: cumulative ticks (signs applied), rad/s."""

    t: float  # arrival of the pair's second frame (monotonic s)
    left_ticks: int
    right_ticks: int
    left_velocity_rad_s: float
    right_velocity_rad_s: float


@dataclass(slots=True)
class AssemblerCounters:
    pairs: int = 0
    unpaired: int = 0  # an encoder frame whose partner never came
    tick_rebases: int = 0  # the robot restarted: odometry continued from its new counters


_Reading = tuple[int | None, int, float]  # counter, raw ticks, velocity rad/s


class EncoderAssembler:
    """Pairs, unwraps and rebases wheel-encoder readings (module docstring)."""

    def __init__(
        self,
        *,
        tick_bits: int,
        max_ticks_per_s: float,
        has_uptime: bool,
        left_sign: int = 1,
        right_sign: int = 1,
    ) -> None:
        self.tick_bits = tick_bits
        self.max_ticks_per_s = max_ticks_per_s
        self.has_uptime = has_uptime
        self.signs = (left_sign, right_sign)
        self.counters = AssemblerCounters()
        self._pending: list[_Reading | None] = [None, None]
        self._raw: tuple[int, int] | None = None
        self._ticks = (0, 0)
        self._last_t: float | None = None
        self._uptime: tuple[float, float] | None = None  # (robot's uptime s, our t)
        self._restarted = False
        self._awaiting_status = False
        self._hold_until: float | None = None
        self._held: tuple[tuple[int, int, float, float], float] | None = None

    def wheel(
        self, side: int, counter: int | None, raw_ticks: int, velocity_rad_s: float, t: float
    ) -> list[EncoderPair]:
        """One encoder frame (side 0 = left, 1 = right); the pair it completes, if any."""
        self._pending[side] = (counter, raw_ticks, velocity_rad_s)
        other = self._pending[1 - side]
        if other is None:
            return []
        if counter is not None and other[0] != counter:
            self.counters.unpaired += 1  # the older frame's partner was lost: keep waiting
            self._pending[1 - side] = None
            return []
        left, right = self._pending
        assert left is not None and right is not None
        self._pending = [None, None]
        sl, sr = self.signs
        return self._pair((left[1], right[1], left[2] * sl, right[2] * sr), t)

    def status(self, uptime_s: float | None, t: float) -> list[EncoderPair]:
        """One ROBOT_STATUS; releases a pair held after a gap."""
        if self.has_uptime and uptime_s is not None:
            if self._uptime is not None and _uptime_says_restart(self._uptime, uptime_s, t):
                self._restarted = True
            self._uptime = (uptime_s, t)
        if not self._awaiting_status:
            return []
        self._awaiting_status = False
        held, self._held = self._held, None
        return [self._emit(*held)] if held is not None else []

    def gap(self) -> None:
        """The frames stopped: forget half pairs; hold the next pair for a status."""
        self._pending = [None, None]
        if self._raw is not None and self.has_uptime:
            self._awaiting_status, self._hold_until = True, None

    def _pair(self, pair: tuple[int, int, float, float], t: float) -> list[EncoderPair]:
        if self._awaiting_status:
            if self._hold_until is None:
                self._hold_until = t + HOLD_S
            if t < self._hold_until:
                self._held = (pair, t)
                return []
            self._awaiting_status = False
        self._held = None
        return [self._emit(pair, t)]

    def _emit(self, pair: tuple[int, int, float, float], t: float) -> EncoderPair:
        raw_left, raw_right, vel_left, vel_right = pair
        gap = t - self._last_t if self._last_t is not None else 0.0
        if self._raw is None:
            self._ticks = (raw_left, raw_right)
        elif self._restarted:  # new tick counters: continue the odometry from here
            self._restarted = False
            self.counters.tick_rebases += 1
        else:
            dl, dr = (
                unwrap_signed(old, new, self.tick_bits) - old
                for old, new in zip(self._raw, (raw_left, raw_right), strict=True)
            )
            limit = self.max_ticks_per_s * (gap + 0.1) * 1.5
            if max(abs(dl), abs(dr)) > limit:  # more than the wheels can turn: a restart
                self.counters.tick_rebases += 1
                dl = dr = 0
            self._ticks = (self._ticks[0] + dl, self._ticks[1] + dr)
        self._raw = (raw_left, raw_right)
        self._last_t = t
        self.counters.pairs += 1
        sl, sr = self.signs
        return EncoderPair(t, self._ticks[0] * sl, self._ticks[1] * sr, vel_left, vel_right)


def _uptime_says_restart(previous: tuple[float, float], uptime_s: float, t: float) -> bool:
    """Whole seconds mod 256 never run backwards (but for the wrap), and advance as our clock
    does (± UPTIME_TOLERANCE_S); a quick reboot fails only the first test."""
    last_uptime, last_t = previous
    half = UPTIME_MODULUS / 2
    went_back = (uptime_s - last_uptime) % UPTIME_MODULUS > half
    expected = last_uptime + (t - last_t)
    off = abs((uptime_s - expected + half) % UPTIME_MODULUS - half)
    return went_back or off > UPTIME_TOLERANCE_S
