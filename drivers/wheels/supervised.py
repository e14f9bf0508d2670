"""Connect, run, lose the device, back off, reconnect: the life of every wheel source.

:class:`SupervisedDevice` owns that loop for the OpenCR board, the XL430 motors
(drivers/wheels/dynamixel.py) and the CAN encoders (drivers/can/driver.py). A subclass says
how to open the connection (``_open``), check the device (``_connected``), what one session
does (``_session``), how to stop it (``_on_stop``) and to close it (``_close``). Around that
the base keeps the health every wheel source reports alike (drivers/health.py):

- states ``connecting`` → ``connected`` → (lost / silent) → ``disconnected`` → wait (one
  :class:`~drivers.health.Backoff`: 0.1 s doubling to 0.5 s, every 2 s once the outage has
  lasted 30 s) → ``connecting`` …; ``stopped`` when ``run()`` ends. Only ``fatal_errors``
  (the wrong device: retrying cannot fix it) end ``run()``;
- *stalled*: connected, but no sample for ``STALL_AFTER_S`` (0.5 s, the cmd_vel deadman):
  ``status()["stalled"]``, the rate shows 0, ``counters.stalls`` +1 and ``last_error`` say
  so; the next sample ends it (``counters.recoveries`` +1);
- *silent*: no sign of life for ``RECONNECT_AFTER_S`` (2 s): the session ends
  (``counters.silences``) and is opened again.

Both silences are counted while the driver runs (drivers.health.SilenceClock): time our own
process did not get the CPU is not the device's silence.

User callbacks (``on_sample`` …) go through :meth:`_deliver`: their exceptions are counted
(``counters.callback_errors``) and logged, never fatal.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Generic, TypeVar

from drivers.health import (
    BACKOFF_INITIAL_S,
    BACKOFF_MAX_S,
    RECONNECT_AFTER_S,
    STALL_AFTER_S,
    Backoff,
    RateEstimator,
    SilenceClock,
)

__all__ = [
    "DeviceSilentError",
    "SupervisedDevice",
    "SupervisionCounters",
    "next_deadline",
]

log = logging.getLogger(__name__)
ConnT = TypeVar("ConnT")
T = TypeVar("T")


class DeviceSilentError(ConnectionError):
    """The device gave no sign of life within the reconnect timeout."""


@dataclass(slots=True)
class SupervisionCounters:
    """Health counters of one supervised device (``status()["counters"]``)."""

    connects: int = 0  # sessions established (identity checked)
    reconnects: int = 0  # sessions established after a lost one
    connect_failures: int = 0  # missing / busy / not answering while connecting
    losses: int = 0  # the connection failed mid-session (port gone, bus lost)
    silences: int = 0  # sessions ended because the device gave no sign of life
    stalls: int = 0  # no sample for STALL_AFTER_S while connected
    recoveries: int = 0  # ... and samples again
    samples: int = 0  # samples delivered
    callback_errors: int = 0  # exceptions raised by user callbacks


class SupervisedDevice(Generic[ConnT]):
    """Base of a wheel source: ``run()`` keeps a session alive; ``stop()`` ends it."""

    fatal_errors: tuple[type[BaseException], ...] = ()
    lost_errors: tuple[type[BaseException], ...] = (OSError,)  # end a session, retry

    def __init__(
        self,
        name: str,
        *,
        counters: SupervisionCounters | None = None,
        backoff_initial_s: float = BACKOFF_INITIAL_S,
        backoff_max_s: float = BACKOFF_MAX_S,
        silence_timeout_s: float = RECONNECT_AFTER_S,
        stall_after_s: float = STALL_AFTER_S,
    ) -> None:
        self.name = name
        self.counters = counters if counters is not None else SupervisionCounters()
        self._backoff = Backoff(backoff_initial_s, backoff_max_s)
        self._silence_timeout_s = silence_timeout_s
        self._rate = RateEstimator(stall_after_s=stall_after_s)
        self._state = "idle"
        self._session_up = False
        self._session_samples = 0
        self._stalled = False
        self._last_error: str | None = None
        self._quiet = SilenceClock()  # since the last sign of life (a reply, a frame)
        self._stopping = asyncio.Event()
        self._wakeup = asyncio.Event()
        self._done = asyncio.Event()
        self._running = False

    # -- subclass hooks ---------------------------------------------------------------------
    async def _open(self) -> ConnT:
        """Open the connection; raise one of ``lost_errors`` when that fails."""
        raise NotImplementedError

    async def _connected(self, conn: ConnT) -> None:
        """Check the device's identity and set it up; raise a fatal error if it is wrong."""

    async def _session(self, conn: ConnT) -> None:
        """Run the cycle until ``self._stopping`` is set or the connection fails."""
        raise NotImplementedError

    async def _on_stop(self, conn: ConnT) -> None:
        """Best effort on the way out (command zero velocity)."""

    async def _close(self, conn: ConnT) -> None:
        """Release the connection (bounded: the base waits at most 1 s)."""

    def _on_stall(self) -> None:
        """Called once when the samples stop (the stalled state begins)."""

    def _ready(self) -> bool:
        """The device's own readiness for velocity commands (besides samples flowing)."""
        return True

    def _status_extra(self) -> dict[str, Any]:
        return {}

    # -- the WheelSource properties ---------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._session_up

    @property
    def stalled(self) -> bool:
        """Connected, but no sample for ``stall_after_s`` (since the last one, or since the
        session began), as the driver saw it (drivers.health.SilenceClock)."""
        return self._session_up and self._rate.stalled()

    @property
    def ready(self) -> bool:
        """Can take velocity commands now: connected, a sample this session, not stalled,
        and the device willing (:meth:`_ready`)."""
        return self._session_up and self._session_samples > 0 and not self.stalled and self._ready()

    def rate_hz(self) -> float:
        """Samples per second; decays when they stop, 0 once stalled (drivers/health.py)."""
        return self._rate.rate_hz() if self._session_up else 0.0

    # -- lifecycle --------------------------------------------------------------------------
    async def run(self) -> None:
        """Connect and keep the session running until ``stop()``; reconnect with backoff."""
        if self._running:
            raise RuntimeError(f"{type(self).__name__}.run() is already running")
        self._running = True
        self._done.clear()
        try:
            while not self._stopping.is_set():
                if await self._one_connection():
                    self._backoff.reset()
                if self._stopping.is_set():
                    break
                self._state = "disconnected"
                self._wakeup.clear()
                await self._wait(self._backoff.next())
        finally:
            self._state = "stopped"
            self._running = False
            self._done.set()

    async def _one_connection(self) -> bool:
        """Open, check, run one session. True if the session was established."""
        self._state = "connecting"
        try:
            conn = await self._open()
        except self.lost_errors as exc:
            self.counters.connect_failures += 1
            self._note_error(exc)
            return False
        established = False
        try:
            self._alive()
            await self._connected(conn)
            established = True
            self._begin_session()
            log.info("%s: connected", self.name)
            await self._session(conn)
            if self._stopping.is_set():
                await self._best_effort_stop(conn)
        except self.fatal_errors as exc:
            self._note_error(exc)
            log.error("%s: %s", self.name, exc)
            raise
        except asyncio.CancelledError:
            if established:
                await self._best_effort_stop(conn)
            raise
        except self.lost_errors as exc:
            self._count_loss(exc, established)
        finally:
            self._session_up = False  # before awaiting the close: status() is current
            if self._state == "connected":
                self._state = "disconnected"
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._close(conn), 1.0)
        return established

    def _begin_session(self) -> None:
        self.counters.connects += 1
        if self.counters.connects > 1:
            self.counters.reconnects += 1
        self._session_samples = 0
        self._stalled = False
        self._rate.start()
        self._session_up = True
        self._state = "connected"

    def _count_loss(self, exc: BaseException, established: bool) -> None:
        if not established:
            self.counters.connect_failures += 1
        elif isinstance(exc, DeviceSilentError):
            self.counters.silences += 1
        else:
            self.counters.losses += 1
        self._note_error(exc)
        if established:
            log.warning("%s: connection lost (%s); reconnecting", self.name, exc)

    async def _best_effort_stop(self, conn: ConnT) -> None:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(self._on_stop(conn), 0.3)

    async def stop(self) -> None:
        """Stop: the session sends its last command (zero) and closes the connection."""
        self._stopping.set()
        self._wakeup.set()
        if self._running:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._done.wait(), 3.0)

    # -- helpers for sessions -------------------------------------------------------------------
    async def _wait(self, seconds: float) -> None:
        """Sleep up to ``seconds``; return early on ``stop()`` or a wake-up since the last
        ``_clear_wake()`` (a new command)."""
        if seconds <= 0 or self._stopping.is_set():
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._wakeup.wait(), seconds)

    def _wake(self) -> None:
        self._wakeup.set()

    def _clear_wake(self) -> None:
        """Called by a session before it looks at its inputs, so no wake-up is lost."""
        self._wakeup.clear()

    def _alive(self) -> None:
        """The device just proved it is there (a correct reply, a frame)."""
        self._quiet.reset()

    def _watch(self) -> None:
        """Called by the session every cycle: stall edges; silence ends the session."""
        self._update_stall()
        self._quiet.look()
        quiet = self._quiet.seconds()
        if quiet > self._silence_timeout_s:
            raise DeviceSilentError(f"{self.name}: no sign of life for {quiet:.1f} s")

    def _update_stall(self) -> None:
        """Count and report the beginning of a stall (from the session and from status())."""
        self._rate.look()
        stalled = self.stalled
        if stalled and not self._stalled:
            self.counters.stalls += 1
            silence = self._rate.silence_s()
            since = f"{silence:.2f} s" if silence is not None else "the session began"
            self._last_error = f"stalled: no samples for {since}"
            log.warning("%s: %s", self.name, self._last_error)
            self._on_stall()
        self._stalled = stalled

    def _note_error(self, exc: BaseException | str) -> None:
        self._last_error = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"

    def _deliver(self, callback: Callable[[T], object] | None, value: T) -> None:
        """Hand a sample to user code; its exceptions are counted, never fatal."""
        if callback is None:
            return
        try:
            callback(value)
        except Exception:
            self.counters.callback_errors += 1
            log.exception("%s: callback failed", self.name)

    def _sample_delivered(self) -> None:
        """Count a sample; ends a stall (``recoveries``)."""
        self.counters.samples += 1
        self._session_samples += 1
        self._rate.tick()
        self._alive()
        if self._stalled:
            self._stalled = False
            self.counters.recoveries += 1

    def status(self) -> dict[str, Any]:
        """Health, with the keys of drivers.wheels.source.STATUS_KEYS and the subclass's."""
        self._update_stall()
        silence = self._rate.silence_s()
        return {
            "connected": self.connected,
            "ready": self.ready,
            "stalled": self.stalled,
            "state": self._state,
            "last_error": self._last_error,
            "reconnects": self.counters.reconnects,
            "rate_hz": round(self.rate_hz(), 2),
            "silence_s": round(silence, 3) if silence is not None else None,
            "counters": asdict(self.counters),
            **self._status_extra(),
        }


def next_deadline(deadline: float, period: float, now: float) -> float:
    """The next tick of a fixed-rate schedule; ticks missed while late are skipped, not burst.

    ``period <= 0`` means "as fast as possible": the next tick is now."""
    if period <= 0:
        return now
    deadline += period
    if deadline <= now:
        deadline = now + period - (now - deadline) % period
    return deadline
