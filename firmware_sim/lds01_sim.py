"""Byte-level LDS-01 emulator on a PTY (docs/protocols/lds.md §1–§4), sensing a simulated world.

The emulated unit waits for 'b' (or streams from power-up with ``autostart=True``, as
units built after Oct 2017 do), stops on 'e', and ignores every other byte. It turns at
300 rpm with a little jitter; each of the 60 packets of a revolution is written when
its last reading has been taken plus the time the packet needs on a 230400-baud line,
on an asyncio timer, so the stream has the real device's pace. Each reading is ray-cast
from where the sensor was at that reading's own time (``SimRobot.pose_at``), with the
mounting offset of the model (docs/estimator-models.md §2.5), then passed through the beam error
model of :mod:`firmware_sim.lidar_noise`. The casts and the noise of a packet's six readings
run in compiled kernels (firmware_sim/lidar_kernels.py, the emulator's own), and a
revolution's reading times and random numbers are made at its start.
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from typing import Protocol

import numpy as np

from drivers import lds01
from drivers.tb3_models import TB3Model
from firmware_sim import lidar_kernels as kernels
from firmware_sim.lidar_noise import LidarNoise
from firmware_sim.pty import PtyDevice
from firmware_sim.robot import SimRobot

__all__ = ["LDS01Sim", "PacedLidarSim", "RaycastWorld"]

_K = np.arange(lds01.READINGS_PER_REVOLUTION)  # reading k of a revolution
_ANGLES = np.radians(lds01.READINGS_PER_REVOLUTION - 1 - _K)  # lds.md §3: ROS angle 359 - k
_NONE = np.zeros(0)  # no ray origins in the sensor frame: the sensor's own


class RaycastWorld(Protocol):
    """The part of :class:`firmware_sim.world.World` a lidar needs."""

    def raycast(
        self,
        ox: np.ndarray,
        oy: np.ndarray,
        angles: np.ndarray,
        max_range: float,
        t: np.ndarray | float | None = None,
    ) -> np.ndarray: ...


class PacedLidarSim:
    """A spinning sensor on a PTY that writes one unit (packet/frame) at a time on a timer.

    Subclasses give the due time of the next unit (``_next_due``) and build it (``_emit``).
    ``halt()`` stops the stream as a stalled motor would; ``unplug()``/``plug()`` pull the
    USB cable (the unit loses power, so it waits for its start condition again).
    """

    MAX_CATCH_UP = 64  # units written at once after a late timer, beyond that skip ahead

    def __init__(
        self,
        robot: SimRobot,
        world: RaycastWorld,
        link_path: str | os.PathLike[str],
        *,
        model: TB3Model | None = None,
        noise: LidarNoise | None = None,
        rng: np.random.Generator | None = None,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self.robot = robot
        self.world = world
        self.model = model or robot.model
        self.noise = noise if noise is not None else LidarNoise()
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.clock = clock or robot.clock
        self.pty = PtyDevice(link_path, self._on_data)
        self.streaming = False
        self.units_sent = 0
        self.skipped_units = 0  # not sent because the emulator's timer ran far too late
        self.damage: Callable[[bytes], bytes] | None = None  # fault injection (firmware_sim.faults)
        self._timer: asyncio.TimerHandle | None = None

    # -- lifecycle -----------------------------------------------------------------------
    @property
    def link_path(self) -> os.PathLike[str]:
        return self.pty.link_path

    def start(self) -> None:
        """Power up: create the PTY (call from the event loop). The compiled casts are ready
        first (built or loaded from numba's cache), so the first units are not late."""
        kernels.warm_up()
        self.pty.open()
        self._power_up()

    def close(self) -> None:
        self._stop_stream()
        self.pty.close()

    def unplug(self) -> None:
        self._stop_stream()
        self.pty.unplug()

    def plug(self) -> None:
        self.pty.plug()
        self._power_up()

    def halt(self) -> None:
        """Stop streaming as a stalled unit would (fault injection); the PTY stays."""
        self._stop_stream()

    def resume(self) -> None:
        """Stream again after :meth:`halt` (the motor turns again)."""
        self._start_stream()

    async def __aenter__(self) -> PacedLidarSim:
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    # -- for subclasses ------------------------------------------------------------------
    def _power_up(self) -> None:
        """What the unit does when powered (default: nothing until told)."""

    def _on_data(self, data: bytes) -> None:
        """Bytes written by the client (default: ignored, a transmit-only sensor)."""

    def _anchor(self, now: float) -> None:
        """Set the rotation so that the next unit starts being measured at ``now``."""
        raise NotImplementedError

    def _next_due(self) -> float:
        raise NotImplementedError

    def _emit(self) -> bytes:
        raise NotImplementedError

    # -- pacing --------------------------------------------------------------------------
    def _start_stream(self) -> None:
        if self.streaming or not self.pty.is_open:
            return
        self.streaming = True
        self._anchor(self.clock())
        self._schedule()

    def _stop_stream(self) -> None:
        self.streaming = False
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _schedule(self) -> None:
        delay = max(0.0, self._next_due() - self.clock())
        self._timer = asyncio.get_running_loop().call_later(delay, self._tick)

    def _tick(self) -> None:
        self._timer = None
        if not self.streaming:
            return
        now = self.clock()
        self.robot.advance(now)
        sent = 0
        while self._next_due() <= now:
            if sent >= self.MAX_CATCH_UP:
                # a stalled emulator process: a real sensor would not buffer a backlog
                self.skipped_units += 1
                self._anchor(now)
                break
            unit = self._emit()
            self.pty.write(unit if self.damage is None else self.damage(unit))
            self.units_sent += 1
            sent += 1
        self._schedule()

    # -- sensing -------------------------------------------------------------------------
    def _cast(
        self,
        times: np.ndarray,
        local_angles: np.ndarray,
        max_range: float,
        local_origin: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> np.ndarray:
        """True distances (m) along rays given in the sensor frame, each at its own time.

        ``local_angles``: ray directions in the sensor frame (rad, CCW); ``local_origin``:
        optional ray origins in the sensor frame (m). The sensor sits at the model's mounting
        offset on the robot's x axis (base_footprint → base_scan).
        """
        stamps = times.tolist()
        arcs = self.robot.arcs_between(min(stamps), max(stamps))
        if arcs is not None:  # every reading in the past: the compiled path
            ox, oy, angles = np.empty(len(stamps)), np.empty(len(stamps)), np.empty(len(stamps))
            lx, ly = local_origin if local_origin is not None else (_NONE, _NONE)
            kernels.sensor_rays(
                arcs, kernels.f64_vector(times), self.model.lidar_offset_x_m,
                kernels.f64_vector(local_angles), kernels.f64_vector(lx), kernels.f64_vector(ly),
                ox, oy, angles,
            )  # fmt: skip
            return np.asarray(
                self.world.raycast(ox, oy, angles, max_range, times), dtype=np.float64
            )
        x, y, yaw = np.array([self.robot.pose_at(t) for t in stamps]).T
        c, s = np.cos(yaw), np.sin(yaw)
        ox = x + self.model.lidar_offset_x_m * c
        oy = y + self.model.lidar_offset_x_m * s
        if local_origin is not None:
            lx, ly = local_origin
            ox, oy = ox + c * lx - s * ly, oy + s * lx + c * ly
        return np.asarray(
            self.world.raycast(ox, oy, yaw + local_angles, max_range, times), dtype=np.float64
        )


class LDS01Sim(PacedLidarSim):
    """The LDS-01 on a PTY: 'b' starts it, 'e' stops it; 60 packets per revolution."""

    def __init__(
        self,
        robot: SimRobot,
        world: RaycastWorld,
        link_path: str | os.PathLike[str],
        *,
        model: TB3Model | None = None,
        noise: LidarNoise | None = None,
        rng: np.random.Generator | None = None,
        autostart: bool = False,
        rpm: float = lds01.NOMINAL_RPM,
        rpm_jitter: float = 1.0,  # std of the per-revolution speed, rpm (spec: 300 ± 10)
        clock: Callable[[], float] | None = None,
    ) -> None:
        super().__init__(robot, world, link_path, model=model, noise=noise, rng=rng, clock=clock)
        self.autostart = autostart
        self.rpm = rpm
        self.rpm_jitter = rpm_jitter
        self.commands = {"start": 0, "stop": 0, "ignored_bytes": 0}
        self.revolutions = 0
        self.revolution_starts: list[float] = []  # epoch time of reading 0 (tests, last few)
        self._rev_start = 0.0
        self._rev_rpm = rpm
        self._packet = 0
        # each revolution's reading times and random numbers (_new_revolution)
        self._rev_times: np.ndarray = np.zeros(lds01.READINGS_PER_REVOLUTION)
        self._draws = LidarNoise.off().draw(self.rng, lds01.READINGS_PER_REVOLUTION)
        self._intensity_normal = np.zeros(lds01.READINGS_PER_REVOLUTION)
        self._noise_args = np.zeros(5)

    def _power_up(self) -> None:
        if self.autostart:
            self._start_stream()

    def _on_data(self, data: bytes) -> None:
        # Any byte sequence is fine: 'b' and 'e' act in order, everything else is ignored.
        for byte in data:
            if byte == lds01.CMD_START[0]:
                self.commands["start"] += 1
                self._start_stream()
            elif byte == lds01.CMD_STOP[0]:
                self.commands["stop"] += 1
                self._stop_stream()
            else:
                self.commands["ignored_bytes"] += 1

    @property
    def _reading_dt(self) -> float:
        return 60.0 / self._rev_rpm / lds01.READINGS_PER_REVOLUTION

    def _anchor(self, now: float) -> None:
        self._packet = 0
        self._new_revolution(now)

    def _new_revolution(self, start: float) -> None:
        self._rev_start = start
        jitter = self.rpm_jitter * float(self.rng.standard_normal()) if self.rpm_jitter else 0.0
        self._rev_rpm = min(max(self.rpm + jitter, self.rpm - 10.0), self.rpm + 10.0)
        self.revolution_starts = [*self.revolution_starts[-9:], start]
        # What does not depend on where the robot is, for the whole revolution at once: each
        # reading's time, and the random numbers of its noise and intensity. The casts wait for
        # each packet's readings: the robot's pose at a reading is known only once it is past.
        self._rev_times = start + _K * self._reading_dt
        self._draws = self.noise.draw(self.rng, lds01.READINGS_PER_REVOLUTION)
        self._intensity_normal = self.rng.standard_normal(lds01.READINGS_PER_REVOLUTION)
        n = self.noise
        self._noise_args = np.array(
            [n.sigma_hit, n.lambda_short, lds01.RANGE_MAX_M, lds01.RANGE_MIN_M, lds01.RANGE_MAX_M]
        )

    def _next_due(self) -> float:
        last_k = lds01.READINGS_PER_PACKET * self._packet + lds01.READINGS_PER_PACKET - 1
        return self._rev_start + last_k * self._reading_dt + lds01.WIRE_TIME_S

    def _emit(self) -> bytes:
        n = self._packet
        sl = slice(lds01.READINGS_PER_PACKET * n, lds01.READINGS_PER_PACKET * (n + 1))
        z_star = self._cast(self._rev_times[sl], _ANGLES[sl], lds01.RANGE_MAX_M + 1.0)
        d = self._draws
        mm = np.empty(lds01.READINGS_PER_PACKET, dtype=np.int64)
        intensity = np.empty_like(mm)
        kernels.lds01_readings(
            kernels.f64_vector(z_star), d.kind[sl], d.normal[sl], d.aux[sl],
            self._intensity_normal[sl], self._noise_args, mm, intensity,
        )  # fmt: skip
        packet = lds01.encode_packet(
            n, round(self._rev_rpm * 10), tuple(mm.tolist()), tuple(intensity.tolist())
        )
        self._packet += 1
        if self._packet == lds01.PACKETS_PER_REVOLUTION:
            self._packet = 0
            self.revolutions += 1
            self._new_revolution(self._rev_start + 60.0 / self._rev_rpm)
        return packet
