"""Helpers for the wheel-source driver tests (OpenCRDriver, XL430Driver): run a driver, drive a
script through it, compare its odometry with the emulated robot's true motion."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

from drivers.samples import OdometrySample
from drivers.wheels.dynamixel import DynamixelWheelSource
from firmware_sim.emulator import EmulatedRobot

Pose = tuple[float, float, float]


async def wait_for(predicate: Callable[[], bool], timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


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
