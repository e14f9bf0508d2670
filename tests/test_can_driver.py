"""The CAN wheel driver against the emulated CAN node: motion, odometry, faults, recovery.

In-process on python-can's virtual bus (and over socketcand on loopback for the server
going away). Noise is off, so odometry must match the true pose to 1 cm / 1°.
"""

from __future__ import annotations

import asyncio
import math
import time
import uuid
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import can
import pytest
from waiting import wait_for

from drivers.can.driver import CAN_ERR_BUSOFF, CanWheelDriver
from drivers.can.profile import CanCodec
from drivers.samples import OdometrySample
from drivers.tb3_models import MODELS
from firmware_sim.can_sim import CanFaults, CanWheelsSim
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.robot import SimRobot

BURGER = MODELS["burger"]
START = (-2.0, -0.5, 0.3)


def virtual_spec() -> str:
    return f"virtual:tb3-test-{uuid.uuid4().hex[:8]}"


@asynccontextmanager
async def rig(
    spec: str | None = None, faults: CanFaults | None = None, **driver_options
) -> AsyncIterator[tuple[SimRobot, CanWheelsSim, CanWheelDriver]]:
    robot = SimRobot(BURGER, START)
    sim = CanWheelsSim(robot, spec or virtual_spec(), faults=faults)
    await sim.start()
    driver = CanWheelDriver(sim.spec, **driver_options)
    task = asyncio.create_task(driver.run())
    try:
        yield robot, sim, driver
    finally:
        await driver.stop()
        await asyncio.wait_for(task, 10)
        await sim.close()


async def drive(driver: CanWheelDriver, v: float, w: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        driver.set_velocity(v, w)  # a teleop would repeat its command like this
        await asyncio.sleep(0.05)


async def settle(driver: CanWheelDriver, robot: SimRobot) -> None:
    """Stop and wait until the encoders have reported the robot at rest."""
    driver.set_velocity(0.0, 0.0)
    await asyncio.sleep(0.3)
    n = driver.counters.samples
    await wait_for(lambda: driver.counters.samples >= n + 3, what="fresh encoder samples")


def assert_odometry_matches(odom: OdometrySample | None, robot: SimRobot, start=START) -> None:
    """Odometry (odom frame, from (0, 0, 0)) mapped through the start pose = the true pose."""
    assert odom is not None
    x0, y0, th0 = start
    x = x0 + odom.x * math.cos(th0) - odom.y * math.sin(th0)
    y = y0 + odom.x * math.sin(th0) + odom.y * math.cos(th0)
    yaw = math.remainder(th0 + odom.yaw, 2 * math.pi)
    tx, ty, tyaw = robot.pose
    assert math.hypot(x - tx, y - ty) < 0.01, (
        f"odometry ({x:.4f}, {y:.4f}) vs truth ({tx:.4f}, {ty:.4f})"
    )
    assert abs(math.degrees(math.remainder(yaw - tyaw, 2 * math.pi))) < 1.0


# -- motion ----------------------------------------------------------------------------------------
@pytest.mark.timeout(30)
async def test_velocity_commands_move_the_robot_and_odometry_follows() -> None:
    async with rig() as (robot, sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        await drive(driver, 0.15, 0.6, 1.5)
        await drive(driver, 0.1, -1.0, 1.0)
        await settle(driver, robot)
        moved = math.hypot(robot.pose[0] - START[0], robot.pose[1] - START[1])
        assert moved > 0.25
        assert_odometry_matches((driver.latest.odometry if driver.latest else None), robot)
        status = driver.status()
        assert status["ready"] and status["state"] == "connected" and status["reconnects"] == 0
        assert not status["stalled"] and status["counters"]["stalls"] == 0
        assert status["rate_hz"] > 30  # 50 Hz nominal, on a loaded machine
        assert status["counters"]["crc_errors"] == status["counters"]["counter_jumps"] == 0
        assert status["robot"]["torque_enabled"] and not status["robot"]["heartbeat_timeout"]
        truth = driver.ground_truth
        assert (
            truth is not None
            and math.hypot(truth.x - robot.pose[0], truth.y - robot.pose[1]) < 0.001
        )
        assert sim.received["VELOCITY_COMMAND"] > 40 and sim.received["HEARTBEAT"] > 10


@pytest.mark.timeout(30)
async def test_commands_are_clamped_and_stop_after_the_deadman() -> None:
    async with rig() as (robot, _sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        driver.set_velocity(5.0, 10.0)
        assert driver.status()["command"] == (BURGER.max_linear_m_s, BURGER.max_angular_rad_s)
        with pytest.raises(ValueError):
            driver.set_velocity(math.nan, 0.0)
        driver.set_velocity(0.2, 0.0)  # once, then silence
        begin = robot.pose
        await asyncio.sleep(1.2)
        assert robot.body_velocity == (0.0, 0.0)
        travelled = math.hypot(robot.pose[0] - begin[0], robot.pose[1] - begin[1])
        assert 0.05 < travelled < 0.2 * 0.8  # ≈ 0.5 s worth, never the whole 1.2 s


async def test_emulator_heartbeat_watchdog_and_bad_host_frames() -> None:
    """Sans-I/O: the node's step/handle_frame with a fake clock."""
    now = [1000.0]
    robot = SimRobot(BURGER, (0.0, 0.0, 0.0), clock=lambda: now[0])
    sim = CanWheelsSim(robot, virtual_spec(), clock=lambda: now[0])
    host, rx = CanCodec(), CanCodec()

    def run(seconds: float, heartbeat: bool) -> dict[str, dict]:
        seen: dict[str, dict] = {}
        for _ in range(round(seconds / 0.02)):
            if heartbeat:
                sim.handle_frame(*host.encode("HEARTBEAT"))
            sim.handle_frame(*host.encode("VELOCITY_COMMAND", {"Linear": 0.1, "Angular": 0.0}))
            now[0] += 0.02
            for frame_id, data in sim.step(now[0]):
                frame = rx.decode(frame_id, data)
                assert frame is not None
                seen[frame.name] = dict(frame.signals)
        return seen

    for motor in sim.motors.motors.values():
        motor.set("torque_enable", 1)
    seen = run(1.0, heartbeat=False)
    assert (
        robot.pose[0] == 0.0 and seen["ROBOT_STATUS"]["HeartbeatTimeout"] == 1
    )  # no heartbeat, no motion
    run(1.0, heartbeat=True)
    assert robot.pose[0] == pytest.approx(0.1, abs=0.01)
    x = robot.pose[0]
    seen = run(1.0, heartbeat=False)  # the host goes quiet: stops after 0.5 s
    assert robot.pose[0] - x == pytest.approx(0.05, abs=0.01)
    assert seen["ROBOT_STATUS"]["HeartbeatTimeout"] == 1
    # malformed host frames: counted, flagged in the next status, never obeyed
    frame_id, data = host.encode("VELOCITY_COMMAND", {"Linear": 0.2, "Angular": 0.0})
    sim.handle_frame(frame_id, data[:7])
    sim.handle_frame(frame_id, bytes([data[0] ^ 4]) + data[1:])
    assert sim.rejected_frames == 2

    def next_status() -> dict:
        for _ in range(10):
            frames = {
                f.name: dict(f.signals) for f in (rx.decode(*w) for w in sim.step(now[0])) if f
            }
            if "ROBOT_STATUS" in frames:
                return frames["ROBOT_STATUS"]
        raise AssertionError("no ROBOT_STATUS within 10 cycles")

    first = next_status()
    assert first["CommandError"] == 1 and first["RejectedFrames"] == 2
    assert next_status()["CommandError"] == 0  # the flag covers one status period
    sim.handle_frame(*host.encode("MOTOR_CONTROL", {"TorqueEnable": 0}))
    run(0.5, heartbeat=True)
    assert not any(m.torque_enabled for m in sim.motors.motors.values())


# -- faults ----------------------------------------------------------------------------------------------
@pytest.mark.timeout(30)
async def test_dropped_corrupt_repeated_and_short_frames_are_counted_and_dropped() -> None:
    faults = CanFaults(drop_every=7, corrupt_every=11, repeat_every=13, bad_dlc_every=17)
    async with rig(faults=faults) as (robot, _sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        await drive(driver, 0.12, 0.8, 2.0)
        await settle(driver, robot)
        c = driver.status()["counters"]
        assert (
            c["lost_frames"] > 0
            and c["crc_errors"] > 0
            and c["repeated"] > 0
            and c["dlc_errors"] > 0
        )
        assert c["samples"] > 40  # about half the pairs survive this much damage
        # ticks are absolute: a lost frame costs time resolution, not distance
        assert_odometry_matches((driver.latest.odometry if driver.latest else None), robot)


@pytest.mark.timeout(30)
async def test_a_gap_shorter_than_the_deadman_keeps_the_source_ready() -> None:
    """15 missed 20 ms periods (a loaded machine, a busy bus) are not a fault: commands go on."""
    async with rig() as (_robot, sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        sim.silent = True
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            assert driver.ready, driver.status()
            await asyncio.sleep(0.01)
        sim.silent = False
        n = driver.counters.samples
        await wait_for(lambda: driver.counters.samples > n + 5, what="samples again")
        c = driver.status()["counters"]
        assert c["stalls"] == 0 and c["connects"] == 1 and driver.ready, c


@pytest.mark.timeout(30)
async def test_a_stalled_bus_is_reported_and_recovers() -> None:
    async with rig() as (robot, sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        sim.silent = True
        silent_at = time.monotonic()
        await wait_for(lambda: driver.status()["stalled"], timeout=3, what="stalled")
        status = driver.status()
        # stalled 0.5 s after the last pair (drivers/health.py; it came up to a 20 ms period
        # before the silence began), shown within 1 s, with rate 0
        assert 0.45 <= time.monotonic() - silent_at < 1.0, time.monotonic() - silent_at
        assert status["connected"] and not status["ready"] and status["rate_hz"] == 0
        assert "stalled" in status["last_error"] and status["counters"]["stalls"] == 1
        sim.silent = False
        await wait_for(lambda: driver.ready, what="encoders back")
        assert driver.counters.recoveries == 1 and driver.assembler.counters.tick_rebases == 0
        assert driver.counters.connects == 1  # 1 s of silence: no reconnection
        await drive(driver, 0.1, 0.0, 0.5)
        await settle(driver, robot)
        assert_odometry_matches((driver.latest.odometry if driver.latest else None), robot)


@pytest.mark.timeout(30)
async def test_garbage_and_error_frames_from_another_node_do_no_harm() -> None:
    spec = virtual_spec()
    async with rig(spec) as (robot, _sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        other = can.Bus(interface="virtual", channel=spec.split(":", 1)[1])
        try:
            before = driver.counters.samples
            for msg in (
                can.Message(arbitration_id=0x120, data=b"\x01\x02", is_extended_id=False),
                can.Message(arbitration_id=0x121, data=bytes(8), is_extended_id=False),
                can.Message(arbitration_id=0x7AB, data=b"\x00", is_extended_id=False),
                can.Message(arbitration_id=0x120, is_remote_frame=True, is_extended_id=False),
                can.Message(arbitration_id=0x120, data=bytes(8), is_extended_id=True),
                can.Message(
                    arbitration_id=0x004, is_error_frame=True, data=bytes(8)
                ),  # not bus-off
            ):
                other.send(msg)
            await wait_for(lambda: driver.counters.error_frames == 1, what="the error frame")
            c = driver.status()["counters"]
            assert c["dlc_errors"] >= 1 and c["crc_errors"] >= 1 and c["unknown_ids"] >= 2
            await wait_for(lambda: driver.counters.samples > before + 10, what="samples to go on")
            assert driver.counters.connects == 1 and driver.ready
        finally:
            other.shutdown()


@pytest.mark.timeout(30)
async def test_bus_off_and_failing_sends_reopen_the_bus() -> None:
    spec = virtual_spec()
    async with rig(spec) as (_robot, _sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        other = can.Bus(interface="virtual", channel=spec.split(":", 1)[1])
        try:
            other.send(
                can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, data=bytes(8))
            )
            await wait_for(lambda: driver.counters.connects == 2 and driver.ready, what="reopened")
            assert driver.counters.bus_off == 1 and driver.counters.losses == 1
        finally:
            other.shutdown()

        # A transmit path that fails (as a bus-off controller does) cannot be produced on the
        # virtual bus: replace this bus's send with one that raises.
        def broken_send(msg: can.Message, timeout: float | None = None) -> None:
            raise can.CanOperationError("Transmit buffer full")

        assert driver._bus is not None
        driver._bus.send = broken_send  # type: ignore[method-assign]
        await wait_for(
            lambda: driver.counters.connects == 3 and driver.ready, what="reopened again"
        )
        assert driver.counters.send_errors >= 5


@pytest.mark.timeout(40)
async def test_socketcand_server_going_away_and_coming_back() -> None:
    async with rig("socketcand:127.0.0.1:0") as (robot, sim, driver):
        await wait_for(lambda: driver.ready, what="encoders up")
        await drive(driver, 0.12, 0.5, 1.0)
        await settle(driver, robot)
        sim.unplug()  # the server closes every connection and stops listening
        await wait_for(lambda: not driver.status()["bus_open"], timeout=5, what="the bus to drop")
        await asyncio.sleep(0.5)
        status = driver.status()
        assert status["state"] in ("disconnected", "connecting") and not status["connected"]
        assert status["counters"]["losses"] + status["counters"]["silences"] >= 1
        sim.plug()
        await wait_for(lambda: driver.ready, timeout=10, what="reconnection")
        assert driver.counters.connects >= 2 and driver.status()["reconnects"] >= 1
        await drive(driver, 0.12, -0.5, 1.0)
        await settle(driver, robot)
        assert driver.assembler.counters.tick_rebases == 0
        assert_odometry_matches((driver.latest.odometry if driver.latest else None), robot)


@pytest.mark.timeout(20)
async def test_no_server_means_backoff_not_a_crash_and_stop_is_prompt() -> None:
    probe = await asyncio.start_server(lambda r, w: None, "127.0.0.1", 0)
    port = probe.sockets[0].getsockname()[1]
    probe.close()
    await probe.wait_closed()
    driver = CanWheelDriver(f"socketcand:127.0.0.1:{port}")
    task = asyncio.create_task(driver.run())
    await asyncio.sleep(0.5)
    status = driver.status()
    assert (
        status["state"] in ("disconnected", "connecting")
        and "no socketcand server" in status["last_error"]
    )
    assert driver.counters.connects == 0
    started = time.monotonic()
    await driver.stop()
    await asyncio.wait_for(task, 5)
    assert time.monotonic() - started < 3.0
    with pytest.raises(ValueError, match="unknown python-can interface"):
        CanWheelDriver("nonsense:x")


@pytest.mark.timeout(30)
async def test_torque_off_holds_the_wheels() -> None:
    async with rig() as (robot, _sim, driver):
        await wait_for(lambda: driver.ready and driver.robot_status is not None, what="status")
        await driver.set_torque(False)
        await wait_for(
            lambda: driver.robot_status is not None and not driver.robot_status.torque_enabled,
            what="torque off",
        )
        begin = robot.pose
        await drive(driver, 0.15, 0.0, 0.5)
        assert robot.pose == begin
        await driver.set_torque(True)
        await drive(driver, 0.15, 0.0, 0.5)
        assert robot.pose != begin


# -- inside the composed emulator -------------------------------------------------------------------
@pytest.mark.timeout(30)
async def test_emulated_robot_offers_can_encoders_and_can_be_unplugged() -> None:
    spec = virtual_spec()
    async with EmulatedRobot(EmulatorConfig(can=spec, start_pose=START)) as emu:
        assert isinstance(emu.devices["can"], CanWheelsSim)
        driver = CanWheelDriver(spec)
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(lambda: driver.ready, what="encoders up")
            await drive(driver, 0.1, 0.3, 1.0)
            await settle(driver, emu.robot)
            assert_odometry_matches((driver.latest.odometry if driver.latest else None), emu.robot)
            emu.unplug("can")
            await wait_for(lambda: not driver.ready, what="encoders down")
            emu.plug("can")
            await wait_for(lambda: driver.ready, what="encoders back")
        finally:
            await driver.stop()
            await asyncio.wait_for(task, 10)
