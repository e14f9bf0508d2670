"""The CAN driver and the emulated node on a real SocketCAN interface (vcan0), where one exists.

Set one up (Linux, root):  sudo modprobe vcan && sudo ip link add dev vcan0 type vcan &&
sudo ip link set up vcan0
"""

from __future__ import annotations

import asyncio
import math
import time
from pathlib import Path

import pytest

from drivers.can.driver import CanWheelDriver
from drivers.tb3_models import MODELS
from firmware_sim.can_sim import CanWheelsSim
from firmware_sim.robot import SimRobot

pytestmark = pytest.mark.skipif(
    not Path("/sys/class/net/vcan0").exists(),
    reason="no vcan0 network interface (this kernel has no vcan module loaded); create one with "
    "`sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0`",
)


@pytest.mark.timeout(30)
async def test_odometry_over_socketcan_matches_the_true_pose() -> None:
    start = (0.0, 0.0, 0.0)
    robot = SimRobot(MODELS["burger"], start)
    sim = CanWheelsSim(robot, "socketcan:vcan0")
    await sim.start()
    driver = CanWheelDriver("socketcan:vcan0")
    task = asyncio.create_task(driver.run())
    try:
        deadline = time.monotonic() + 5
        while not driver.ready:
            assert time.monotonic() < deadline, driver.status()
            await asyncio.sleep(0.02)
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            driver.set_velocity(0.12, 0.6)
            await asyncio.sleep(0.05)
        driver.set_velocity(0.0, 0.0)
        await asyncio.sleep(0.5)
        odom = (driver.latest.odometry if driver.latest else None)
        assert odom is not None
        x, y, yaw = robot.pose
        assert math.hypot(x, y) > 0.1
        assert math.hypot(odom.x - x, odom.y - y) < 0.01
        assert abs(math.degrees(math.remainder(odom.yaw - yaw, 2 * math.pi))) < 1.0
    finally:
        await driver.stop()
        await asyncio.wait_for(task, 10)
        await sim.close()
