"""Acceptance: ``python -m firmware_sim --can socketcand:…`` in one process, the
CAN driver through python-can's socketcand interface in this one.
"""

from __future__ import annotations

import asyncio
import math
import re
import signal
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import pytest
from waiting import wait_for

from drivers.can.driver import CanWheelDriver

START = (-2.0, -0.5, 0.0)


@asynccontextmanager
async def emulator(port: int = 0) -> AsyncIterator[tuple[asyncio.subprocess.Process, str]]:
    """The emulator in a subprocess; yields it and the spec it prints for its CAN server."""
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "firmware_sim", "--can", f"socketcand:127.0.0.1:{port}",
        "--start-pose=" + ",".join(str(v) for v in START),
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        spec = None
        lines = []
        while spec is None:
            line = (await asyncio.wait_for(proc.stdout.readline(), 30)).decode()
            if not line:
                raise AssertionError(f"emulator exited: {''.join(lines)}")
            lines.append(line)
            if match := re.search(r"can on (socketcand:\S+)", line):
                spec = match.group(1)
        yield proc, spec
    finally:
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(proc.wait(), 10)
            except TimeoutError:
                proc.kill()
                await proc.wait()


async def drive(driver: CanWheelDriver, v: float, w: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.set_velocity(v, w)
        await asyncio.sleep(0.05)


async def stop_and_settle(driver: CanWheelDriver) -> None:
    driver.set_velocity(0.0, 0.0)
    await asyncio.sleep(0.4)
    truth_at = driver.ground_truth.stamp if driver.ground_truth else 0.0
    await wait_for(
        lambda: driver.ground_truth is not None and driver.ground_truth.stamp > truth_at + 0.15,
        timeout=10,
        what="fresh ground truth",
    )


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_commands_move_the_emulated_robot_and_odometry_matches_its_true_pose() -> None:
    async with emulator() as (proc, spec):
        driver = CanWheelDriver(spec)
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(
                lambda: driver.ready and driver.ground_truth is not None,
                timeout=10,
                what="encoders up",
            )
            for v, w, seconds in (
                (0.15, 0.0, 1.0),
                (0.12, 0.9, 1.5),
                (0.1, -1.2, 1.0),
                (0.0, 1.5, 0.6),
            ):
                await drive(driver, v, w, seconds)
            await stop_and_settle(driver)
            truth, odom = driver.ground_truth, (driver.latest.odometry if driver.latest else None)
            assert truth is not None and odom is not None
            assert math.hypot(truth.x - START[0], truth.y - START[1]) > 0.3  # it really moved
            # odometry starts at (0, 0, 0) in the odom frame: map it through the start pose
            x0, y0, th0 = START
            x = x0 + odom.x * math.cos(th0) - odom.y * math.sin(th0)
            y = y0 + odom.x * math.sin(th0) + odom.y * math.cos(th0)
            assert math.hypot(x - truth.x, y - truth.y) < 0.01
            assert abs(math.degrees(math.remainder(th0 + odom.yaw - truth.yaw, 2 * math.pi))) < 1.0
            status = driver.status()
            assert status["counters"]["crc_errors"] == 0 and status["reconnects"] == 0
            assert status["robot"]["torque_enabled"]
            # the emulator stops cleanly on SIGTERM; the driver notices its server is gone
            proc.send_signal(signal.SIGTERM)
            assert await asyncio.wait_for(proc.wait(), 15) == 0
            await wait_for(
                lambda: not driver.connected and driver.counters.losses >= 1,
                timeout=10,
                what="bus lost",
            )
        finally:
            await driver.stop()
            await asyncio.wait_for(task, 10)


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_emulator_restart_on_the_same_port_is_survived_without_an_odometry_jump() -> None:
    async with emulator() as (proc, spec):
        port = int(spec.split(":")[2])
        driver = CanWheelDriver(spec)
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(lambda: driver.ready, timeout=10, what="encoders up")
            await drive(driver, 0.15, 0.5, 1.0)
            await stop_and_settle(driver)
            before = driver.latest.odometry if driver.latest else None
            proc.send_signal(signal.SIGTERM)
            await asyncio.wait_for(proc.wait(), 15)
            await wait_for(lambda: not driver.ready, timeout=10, what="encoders down")
            async with emulator(port):  # the same server address, a freshly booted robot
                await wait_for(lambda: driver.ready, timeout=20, what="reconnected")
                n = driver.counters.samples
                await wait_for(lambda: driver.counters.samples > n + 5, timeout=10, what="samples")
                after = driver.latest.odometry if driver.latest else None
                assert before is not None and after is not None
                # new motors, new tick offsets: re-based, not integrated as a huge move
                assert driver.assembler.counters.tick_rebases == 1
                assert math.hypot(after.x - before.x, after.y - before.y) < 0.01
                assert driver.status()["reconnects"] >= 1
        finally:
            await driver.stop()
            await asyncio.wait_for(task, 10)
