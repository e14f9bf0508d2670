"""Helpers for the wheel-source driver tests (OpenCRDriver, XL430Driver): run a driver, drive a
script through it, compare its odometry with the emulated robot's true motion."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Iterable, Mapping
from typing import Any

from waiting import wait_for

from drivers.dynamixel.errors import DeviceTimeoutError
from drivers.samples import OdometrySample
from drivers.wheels.dynamixel import (
    DynamixelClientAPI,
    DynamixelWheelSource,
    default_client_factory,
)
from firmware_sim.emulator import EmulatedRobot

Pose = tuple[float, float, float]


@contextlib.asynccontextmanager
async def running(driver: DynamixelWheelSource[Any]) -> AsyncIterator[asyncio.Task[None]]:
    """``driver.run()`` as a task for the block; stopped (and awaited) after it."""
    task = asyncio.create_task(driver.run())
    try:
        yield task
    finally:
        await driver.stop()
        if not task.done():
            task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task


def true_pose(emu: EmulatedRobot) -> Pose:
    _, x, y, yaw = emu.ground_truth()
    return (x, y, yaw)


def relative_pose(start: Pose, end: Pose) -> Pose:
    """``end`` expressed in the frame of ``start`` (the odom frame starts at the start pose)."""
    dx, dy = end[0] - start[0], end[1] - start[1]
    c, s = math.cos(start[2]), math.sin(start[2])
    dyaw = (end[2] - start[2] + math.pi) % (2 * math.pi) - math.pi
    return (c * dx + s * dy, -s * dx + c * dy, dyaw)


def assert_pose_close(odom: OdometrySample, truth: Pose) -> None:
    err_xy = math.hypot(odom.x - truth[0], odom.y - truth[1])
    err_yaw = abs((odom.yaw - truth[2] + math.pi) % (2 * math.pi) - math.pi)
    print(f"odometry error {err_xy * 1000:.2f} mm, {math.degrees(err_yaw):.3f} deg; truth {truth}")
    assert err_xy < 0.01, f"position error {err_xy * 100:.2f} cm (odom {odom}, truth {truth})"
    assert err_yaw < math.radians(1.0), f"heading error {math.degrees(err_yaw):.2f} deg"


async def drive_script(
    driver: DynamixelWheelSource[Any], steps: list[tuple[float, float, float]]
) -> None:
    """Command (v, w) for d seconds each, refreshing within the 0.5 s deadman."""
    for v, w, duration in steps:
        end = time.monotonic() + duration
        while time.monotonic() < end:
            driver.set_velocity(v, w)
            await asyncio.sleep(0.1)
    driver.set_velocity(0.0, 0.0)


async def drive_and_compare(
    emu: EmulatedRobot,
    driver: DynamixelWheelSource[Any],
    odoms: list[OdometrySample],
    script: list[tuple[float, float, float]],
) -> Pose:
    """Run ``script`` through the driver; return the true relative motion once stopped."""
    await wait_for(lambda: len(odoms) >= 3)
    start = true_pose(emu)
    await drive_script(driver, script)
    await wait_for(lambda: emu.robot.wheel_velocity_rad_s == (0.0, 0.0), timeout=5)
    n = len(odoms)
    await wait_for(lambda: len(odoms) >= n + 3)
    return relative_pose(start, true_pose(emu))


class MutableClient:
    """The real DYNAMIXEL client, made to stop answering while ``muted``: a device gone
    silent while its port stays open (each request then fails as a timeout would)."""

    def __init__(self, inner: DynamixelClientAPI) -> None:
        self.inner = inner
        self.muted = False

    async def _gate(self) -> None:
        if self.muted:
            await asyncio.sleep(0.02)
            raise DeviceTimeoutError("muted by the test")

    async def ping(self, id: int) -> Any:
        await self._gate()
        return await self.inner.ping(id)

    async def read(self, id: int, address: int, length: int) -> bytes:
        await self._gate()
        return await self.inner.read(id, address, length)

    async def write(self, id: int, address: int, data: bytes) -> None:
        await self._gate()
        await self.inner.write(id, address, data)

    async def sync_read(self, address: int, length: int, ids: Iterable[int]) -> dict[int, bytes]:
        await self._gate()
        return await self.inner.sync_read(address, length, ids)

    async def sync_write(self, address: int, length: int, data_by_id: Mapping[int, bytes]) -> None:
        await self._gate()
        await self.inner.sync_write(address, length, data_by_id)

    async def close(self) -> None:
        await self.inner.close()


class Muting:
    """A client factory whose clients can all be muted at once (``mute()`` / ``unmute()``)."""

    def __init__(self) -> None:
        self.clients: list[MutableClient] = []
        self.muted = False

    async def __call__(self, path: str, baudrate: int) -> MutableClient:
        client = MutableClient(await default_client_factory(path, baudrate))
        client.muted = self.muted
        self.clients.append(client)
        return client

    def set(self, muted: bool) -> None:
        self.muted = muted
        for client in self.clients:
            client.muted = muted


async def check_stall_and_jitter(driver: DynamixelWheelSource[Any], muting: Muting) -> None:
    """The health contract of a wheel source (drivers/health.py, docs/wheel_sources.md):

    - a gap shorter than the 0.5 s deadman (0.3 s here) never makes it un-ready;
    - silent 0.5 s: stalled (rate 0, not ready, ``last_error``, ``stalls`` +1), shown within 1 s;
    - answering again before the 2 s reconnect timeout: ready again, no reconnection.
    """
    await wait_for(lambda: driver.ready, timeout=10)
    await asyncio.sleep(0.3)
    assert driver.status()["rate_hz"] > 10  # 20 Hz nominal
    muting.set(True)
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        assert driver.ready, driver.status()
        await asyncio.sleep(0.01)
    await wait_for(lambda: driver.status()["stalled"], timeout=2)
    quiet = driver.status()["silence_s"]
    status = driver.status()
    assert 0.5 <= quiet < 1.0, status
    assert status["rate_hz"] == 0 and not status["ready"] and status["connected"], status
    assert "stalled" in status["last_error"] and status["counters"]["stalls"] == 1, status
    muting.set(False)
    await wait_for(lambda: driver.ready, timeout=2)
    c = driver.status()["counters"]
    assert c["recoveries"] == 1 and c["connects"] == 1 and c["silences"] == 0, c
