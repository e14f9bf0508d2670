"""XL430Driver: the wheel motors directly (IDs 1 and 2 through a U2D2, docs/protocols/xl430.md).

Against the project's emulated motors on a real PTY (firmware_sim MotorBusSim, the same
two motors the emulated OpenCR drives), through the project's DynamixelClient; identity
errors with a small in-test fake client.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator, Iterable, Mapping
from pathlib import Path
from typing import Any

import pytest
from waiting import wait_for
from wheel_helpers import (
    Muting,
    assert_pose_close,
    check_stall_and_jitter,
    drive_and_compare,
    running,
)

from drivers.dynamixel.client import PingInfo
from drivers.samples import OdometrySample
from drivers.tb3_models import MODELS
from drivers.xl430.driver import WrongMotorError, XL430Driver, XL430Sample, wheel_goal_raw
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig


@contextlib.asynccontextmanager
async def emulated(tmp_path: Path, **config: Any) -> AsyncIterator[EmulatedRobot]:
    async with EmulatedRobot(EmulatorConfig(motors_link=tmp_path / "motors", **config)) as emu:
        yield emu


# ---- goal velocity maths --------------------------------------------------------------------


def test_wheel_goal_matches_the_firmware_conversion() -> None:
    burger = MODELS["burger"]
    # docs/protocols/opencr.md §5: m/s × 1263.632956882, truncated; no sign flip for the right wheel
    assert wheel_goal_raw(0.1, 0.0, burger, 265) == (126, 126)
    assert wheel_goal_raw(-0.1, 0.0, burger, 265) == (-126, -126)
    left, right = wheel_goal_raw(0.0, 1.0, burger, 265)
    assert left == -right == -int(0.08 * 1263.632956882)


def test_wheel_goal_beyond_the_velocity_limit_keeps_the_curvature() -> None:
    burger = MODELS["burger"]
    left, right = wheel_goal_raw(0.15, 1.8, burger, 265)  # right wheel would need 371
    assert right == 265
    # curvature: (r + l) / (r − l) as commanded: v / (w · L/2)
    assert (right + left) / (right - left) == pytest.approx(0.15 / (1.8 * 0.08), rel=0.02)


# ---- against the emulated motors ------------------------------------------------------------


@pytest.mark.timeout(60)
async def test_setup_torque_on_and_samples_at_the_cycle_rate(tmp_path: Path) -> None:
    samples: list[XL430Sample] = []
    async with emulated(tmp_path) as emu:
        driver = XL430Driver(str(tmp_path / "motors"), on_sample=samples.append)
        assert not emu.wheel_motors.left.torque_enabled
        async with running(driver):
            await wait_for(lambda: len(samples) >= 10)
            status = driver.status()
            assert emu.wheel_motors.left.torque_enabled and emu.wheel_motors.right.torque_enabled
            limit = emu.wheel_motors.left.get("velocity_limit")
    assert status["connected"] and status["model"] == "burger"
    assert status["motor_model_number"] == 1060 and status["velocity_limit_raw"] == limit
    assert status["software_signs"] == (1, 1)  # the right motor reverses itself (drive mode)
    assert status["rate_hz"] > 5
    assert all(a.stamp < b.stamp for a, b in zip(samples, samples[1:], strict=False))


@pytest.mark.timeout(60)
async def test_waffle_motors_are_recognised(tmp_path: Path) -> None:
    async with emulated(tmp_path, model="waffle") as emu:
        driver = XL430Driver(str(tmp_path / "motors"))
        async with running(driver):
            await wait_for(lambda: driver.connected)
            status = driver.status()
        limit = emu.wheel_motors.left.get("velocity_limit")
    assert status["model"] == "waffle" and status["motor_model_number"] == 1030
    assert status["velocity_limit_raw"] == limit  # read from the motor (address 44)


@pytest.mark.slow
@pytest.mark.timeout(90)
async def test_scripted_drive_odometry_matches_true_pose(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    square = [(0.2, 0.0, 0.5), (0.0, 2.5, math.pi / 5)] * 4
    async with emulated(tmp_path) as emu:
        driver = XL430Driver(str(tmp_path / "motors"), on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(emu, driver, odoms, square)
    assert max(math.hypot(o.x, o.y) for o in odoms) > 0.1
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_factory_configured_motors_are_set_up_as_turtlebot3_does(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path) as emu:
        left, right = emu.wheel_motors.left, emu.wheel_motors.right
        for motor in (left, right):
            motor.set("operating_mode", 3)  # position mode, factory default
        right.set("drive_mode", 0)  # not yet reversed
        driver = XL430Driver(str(tmp_path / "motors"), on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(emu, driver, odoms, [(0.15, 0.8, 1.5)])
        assert left.get("operating_mode") == right.get("operating_mode") == 1
        assert right.get("drive_mode") & 1 and not left.get("drive_mode") & 1
    assert truth[0] > 0.1  # it went forward, not in a spin
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_unreversed_right_motor_without_configure_is_corrected_in_software(
    tmp_path: Path,
) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path) as emu:
        emu.wheel_motors.right.set("drive_mode", 0)
        driver = XL430Driver(str(tmp_path / "motors"), configure=False, on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(emu, driver, odoms, [(0.15, -0.8, 1.5)])
            assert driver.status()["software_signs"] == (1, -1)
        assert emu.wheel_motors.right.get("drive_mode") == 0  # left alone
    assert truth[0] > 0.1 and truth[2] < -0.3
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_deadman_and_stop_zero_the_goal_velocity(tmp_path: Path) -> None:
    async with emulated(tmp_path) as emu:
        left = emu.wheel_motors.left
        driver = XL430Driver(str(tmp_path / "motors"))
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(lambda: driver.connected)
            driver.set_velocity(0.1, 0.0)
            await wait_for(lambda: left.get("goal_velocity") == 126)
            t_set = time.monotonic()
            await wait_for(lambda: left.get("goal_velocity") == 0)  # 0.5 s without a command
            assert time.monotonic() - t_set > 0.4
            driver.set_velocity(0.1, 0.0)
            await wait_for(lambda: left.get("goal_velocity") == 126)
            await driver.stop()
            await asyncio.wait_for(task, 3.0)
            assert (
                left.get("goal_velocity") == 0 and emu.wheel_motors.right.get("goal_velocity") == 0
            )
        finally:
            await driver.stop()
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task


@pytest.mark.timeout(60)
async def test_u2d2_unplugged_and_back_recovers(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path) as emu:
        driver = XL430Driver(str(tmp_path / "motors"), on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: len(odoms) >= 3)
            emu.unplug("motors")
            await wait_for(
                lambda: driver.counters.losses + driver.counters.silences >= 1, timeout=10
            )
            assert not driver.status()["connected"]
            await asyncio.sleep(0.5)
            emu.plug("motors")
            truth = await drive_and_compare(emu, driver, odoms, [(0.12, 0.5, 1.0)])
            assert driver.status()["reconnects"] >= 1
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_faulty_bus_is_counted_and_odometry_holds(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path, faults="drop=9,corrupt=7,truncate=11,garbage=5") as emu:
        driver = XL430Driver(str(tmp_path / "motors"), on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(emu, driver, odoms, [(0.12, 0.6, 1.5)])
            status = driver.status()
    assert status["link"]["crc_errors"] > 0 and status["link"]["retries"] > 0
    assert_pose_close(odoms[-1], truth)


# ---- identity, with a fake client -------------------------------------------------------------


class FakeMotorClient:
    def __init__(self, models: Mapping[int, int]) -> None:
        self.models = models
        self.writes: list[tuple[int, int, bytes]] = []

    async def ping(self, id: int) -> PingInfo:
        return PingInfo(self.models[id], 46)

    async def read(self, id: int, address: int, length: int) -> bytes:
        return bytes(length)

    async def write(self, id: int, address: int, data: bytes) -> None:
        self.writes.append((id, address, data))

    async def sync_read(self, address: int, length: int, ids: Iterable[int]) -> dict[int, bytes]:
        return {id: bytes(length) for id in ids}

    async def sync_write(self, address: int, length: int, data_by_id: Mapping[int, bytes]) -> None:
        pass

    async def close(self) -> None:
        pass


@pytest.mark.timeout(10)
@pytest.mark.parametrize("models", [{1: 1020, 2: 1020}, {1: 1060, 2: 1030}])
async def test_wrong_motors_are_a_fatal_clear_error(models: dict[int, int]) -> None:
    client = FakeMotorClient(models)

    async def factory(path: str, baudrate: int) -> FakeMotorClient:
        return client

    driver = XL430Driver("/dev/fake", client_factory=factory)
    with pytest.raises(WrongMotorError, match="wheel motor|differ"):
        await asyncio.wait_for(driver.run(), 5)
    assert not client.writes  # nothing written to motors we do not know
    assert driver.status()["last_error"]


@pytest.mark.timeout(60)
async def test_silence_shorter_than_the_deadman_is_tolerated_longer_is_a_stall(
    tmp_path: Path,
) -> None:
    muting = Muting()
    async with emulated(tmp_path):
        driver = XL430Driver(str(tmp_path / "motors"), client_factory=muting)
        async with running(driver):
            await check_stall_and_jitter(driver, muting)
