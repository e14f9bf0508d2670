"""Acceptance: the official ROBOTIS DYNAMIXEL SDK against the emulator's PTYs.

The SDK runs in a worker thread (asyncio.to_thread), exactly as it would run against
/dev/ttyACM0, while the emulator serves its PTYs on the event loop. Times are taken from
the board's own millis / the motors' realtime tick where possible, so that a loaded host
shifts samples but does not bend the measured rates.
"""

from __future__ import annotations

import asyncio
import os
import struct
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import dynamixel_sdk as sdk
import numpy as np
import pytest

from drivers.opencr.control_table import OPENCR_UNREGISTERED_GAPS, decode_block
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig

pytestmark = pytest.mark.timeout(60)

ATTEMPTS = 5  # per request, see Sdk.read
EXPECTED_TICKS_PER_S = 0.10 / (2 * np.pi * 0.033) * 4096  # ≈ 1976 ticks/s at 0.10 m/s


class Sdk:
    """One SDK port, Protocol 2.0 at 1 Mbps, as turtlebot3_node opens the OpenCR."""

    def __init__(self, path: Path) -> None:
        self.port = sdk.PortHandler(str(path))
        self.packet = sdk.PacketHandler(2.0)
        assert self.port.openPort(), f"SDK could not open {path}"
        assert self.port.setBaudRate(1_000_000)
        self.requests = self.retries = 0

    def close(self) -> None:
        self.port.closePort()

    def ping_raw(self, id: int, attempts: int = ATTEMPTS) -> tuple[int, int] | None:
        """(model number, firmware version) from the status parameters of a unicast ping."""
        tx = [0] * 10
        tx[sdk.protocol2_packet_handler.PKT_ID] = id
        tx[sdk.protocol2_packet_handler.PKT_LENGTH_L] = 3
        tx[sdk.protocol2_packet_handler.PKT_INSTRUCTION] = sdk.INST_PING
        for _ in range(attempts):
            rx, result, error = self.packet.txRxPacket(self.port, tx)
            if result == sdk.COMM_SUCCESS:
                p = sdk.protocol2_packet_handler.PKT_PARAMETER0
                assert error == 0
                return rx[p + 1] | rx[p + 2] << 8, rx[p + 3]
        return None

    # A lost reply is sent for again, as a client must. In this one process the SDK's
    # busy-wait competes with the emulator for the GIL, so on a loaded host a reply can miss
    # the SDK's ~35 ms deadline now and then; ``retries`` counts those.
    def read(self, id: int, address: int, length: int) -> bytes:
        for _ in range(ATTEMPTS):
            self.requests += 1
            data, result, error = self.packet.readTxRx(self.port, id, address, length)
            if result == sdk.COMM_SUCCESS:
                assert error == 0
                return bytes(data)
            self.retries += 1
        raise AssertionError(self.packet.getTxRxResult(result))

    def write(self, id: int, address: int, data: bytes) -> None:
        for _ in range(ATTEMPTS):
            self.requests += 1
            result, error = self.packet.writeTxRx(self.port, id, address, len(data), list(data))
            if result == sdk.COMM_SUCCESS:
                assert error == 0
                return
            self.retries += 1
        raise AssertionError(self.packet.getTxRxResult(result))


def until_success(request: Callable[[], int], attempts: int = ATTEMPTS) -> None:
    """A group request, sent again after a lost reply (see :class:`Sdk`)."""
    for _ in range(attempts):
        if request() == sdk.COMM_SUCCESS:
            return
    raise AssertionError(f"no reply after {attempts} attempts")


@pytest.fixture
async def opencr(tmp_path: Path) -> AsyncIterator[EmulatedRobot]:
    async with EmulatedRobot(
        EmulatorConfig(opencr_link=tmp_path / "opencr", start_pose=(0, 0, 0))
    ) as emu:
        yield emu


async def with_sdk(path: Path, job):  # type: ignore[no-untyped-def]
    """Run ``job(sdk)`` in a worker thread with an SDK port that is always closed again."""

    def run():  # type: ignore[no-untyped-def]
        client = Sdk(path)
        try:
            return job(client)
        finally:
            client.close()

    return await asyncio.to_thread(run)


async def test_ping_returns_model_0x5000_and_firmware_5(opencr: EmulatedRobot) -> None:
    link = opencr.links()["opencr"]

    def job(c: Sdk) -> tuple[object, ...]:
        model, result, error = c.packet.ping(c.port, 200)
        raw = c.ping_raw(200)
        c.port.writePort(
            list(os.urandom(40)) + [0xFF, 0xFF, 0xFD, 0x00, 0xC8, 0xF0]
        )  # junk + a stub
        time.sleep(0.05)
        after = c.ping_raw(200)
        broadcast, _ = c.packet.broadcastPing(c.port)
        return model, result, error, raw, after, broadcast, c.ping_raw(1)

    model, result, error, raw, after, broadcast, other = await with_sdk(link, job)
    assert (model, result, error) == (0x5000, sdk.COMM_SUCCESS, 0)
    assert raw == (0x5000, 5) and after == (0x5000, 5)
    # no broadcast ping answer, no other IDs (docs/protocols/opencr.md §2)
    assert broadcast == {} and other is None


async def test_reading_10_to_181_returns_a_consistent_table(opencr: EmulatedRobot) -> None:
    await asyncio.sleep(0.1)  # a few firmware cycles
    head, block = await with_sdk(
        opencr.links()["opencr"], lambda c: (c.read(200, 0, 10), c.read(200, 10, 172))
    )
    assert (
        head[0:2] == b"\x00\x50" and head[2:6] == b"\x01\x00\x00\x00" and head[6:8] == b"\x05\xc8"
    )
    assert head[8] == 0 and head[9] == 2
    for lo, hi in OPENCR_UNREGISTERED_GAPS:
        if lo >= 10 and hi <= 181:
            assert block[lo - 10 : hi - 9] == bytes(hi + 1 - lo), (lo, hi)
    items = decode_block(10, block)
    assert 50 <= items["millis"] <= 20_000  # type: ignore[operator]
    assert items["battery_voltage"] in (1199, 1200) and items["battery_percentage"] in range(
        8300, 8340
    )
    assert items["device_status"] == 0 and items["motor_connect"] and items["motor_torque_enable"]
    assert items["connect_ros2"] is False  # nobody sent a heartbeat yet
    assert (
        items["imu_orientation_w"] == pytest.approx(1.0)
        and items["imu_linear_acceleration_z"] > 9.7
    )
    assert items["present_velocity_left"] == items["present_velocity_right"] == 0


@pytest.mark.timeout(45)
async def test_cmd_vel_with_heartbeat_drives_both_encoders_and_the_watchdog_stops_them(
    opencr: EmulatedRobot,
) -> None:
    board = opencr.devices["opencr"]

    def sample(c: Sdk) -> tuple[int, int, int]:
        items = decode_block(10, c.read(200, 10, 172))
        return items["millis"], items["present_position_left"], items["present_position_right"]  # type: ignore[return-value]

    def job(c: Sdk) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]], float]:
        counter, next_beat, last_beat = 0, time.monotonic(), 0.0
        driving: list[tuple[int, int, int]] = []
        t_end = time.monotonic() + 3.3
        commanded = False
        while time.monotonic() < t_end:  # the node's 10 Hz heartbeat, 20 Hz table reads
            if time.monotonic() >= next_beat:
                counter = (counter + 1) % 256
                c.write(200, 19, bytes((counter,)))
                last_beat = time.time()  # the board restarted its 500 ms timer before replying
                next_beat += 0.1
            if not commanded and time.monotonic() > t_end - 3.0:  # connected by now
                c.write(200, 150, struct.pack("<6i", 10, 0, 0, 0, 0, 0))  # 0.10 m/s
                commanded = True
            if commanded:
                driving.append(sample(c))
            time.sleep(0.02)
        stopping: list[tuple[int, int, int]] = []
        while time.time() < last_beat + 1.2:
            stopping.append(sample(c))
            time.sleep(0.01)
        assert c.retries <= 0.25 * c.requests, (c.retries, c.requests)  # usually 0
        return driving, stopping, last_beat

    driving, stopping, last_beat = await with_sdk(opencr.links()["opencr"], job)
    # rates from a straight-line fit of ticks against the board's own millis, after the start
    d = np.array([s for s in driving if s[0] >= driving[0][0] + 300], dtype=float)
    assert len(d) > 20
    for k in (1, 2):
        rate = np.polyfit(d[:, 0] / 1000, d[:, k], 1)[0]
        print(f"wheel {k}: {rate:.1f} ticks/s (expected {EXPECTED_TICKS_PER_S:.1f})")
        assert rate == pytest.approx(EXPECTED_TICKS_PER_S, rel=0.05), (
            f"wheel {k}: {rate:.1f} ticks/s"
        )
    # after the heartbeat stops, both encoders stop within 0.6 s
    final = stopping[-1]
    assert stopping[-1][1:] == stopping[-8][1:]  # at rest for a while at the end
    first_still = next(s for s in stopping if s[1:] == final[1:])
    stop_epoch = board.boot_time + first_still[0] / 1000
    print(f"stopped {stop_epoch - last_beat:.3f} s after the last heartbeat")
    assert 0.45 < stop_epoch - last_beat < 0.6, stop_epoch - last_beat
    assert opencr.robot.commanded_wheel_velocity == (0.0, 0.0)


async def test_unplugged_board_vanishes_and_answers_again_when_plugged_back(
    opencr: EmulatedRobot,
) -> None:
    link = opencr.links()["opencr"]
    assert await with_sdk(link, lambda c: c.ping_raw(200)) == (0x5000, 5)
    opencr.unplug("opencr")
    assert not os.path.lexists(link)
    await asyncio.sleep(0.05)
    opencr.plug("opencr")
    assert os.path.exists(link)
    assert await with_sdk(link, lambda c: c.ping_raw(200)) == (0x5000, 5)


async def test_faults_reach_the_wire(tmp_path: Path) -> None:
    config = EmulatorConfig(opencr_link=tmp_path / "opencr", faults="drop=2")
    async with EmulatedRobot(config) as emu:
        link = emu.links()["opencr"]
        got = await with_sdk(link, lambda c: [c.ping_raw(200, attempts=1) for _ in range(6)])
        counters = emu.devices["opencr"].faults.counters
    assert counters.replies == 6 and counters.dropped == 3  # every second reply withheld
    answered = [r for r in got if r is not None]
    assert 1 <= len(answered) <= 3 and set(answered) == {(0x5000, 5)}
    assert got[1] is None and got[3] is None and got[5] is None


async def test_the_motor_bus_with_sdk_sync_write_sync_read_and_bulk_read(tmp_path: Path) -> None:
    config = EmulatorConfig(motors_link=tmp_path / "motors", start_pose=(0, 0, 0))
    async with EmulatedRobot(config) as emu:

        def job(c: Sdk) -> tuple[object, ...]:
            pings = c.packet.broadcastPing(c.port)[0]
            torque = sdk.GroupSyncWrite(c.port, c.packet, 64, 1)
            goal = sdk.GroupSyncWrite(c.port, c.packet, 104, 4)
            for id in (1, 2):
                torque.addParam(id, [1])
                goal.addParam(id, list(struct.pack("<i", 100)))
            assert torque.txPacket() == sdk.COMM_SUCCESS and goal.txPacket() == sdk.COMM_SUCCESS
            state = sdk.GroupSyncRead(c.port, c.packet, 120, 16)  # tick .. present position
            for id in (1, 2):
                state.addParam(id)
            samples = []
            for _ in range(2):
                until_success(state.txRxPacket)
                samples.append(
                    {
                        id: (
                            state.getData(id, 120, 2),
                            state.getData(id, 128, 4),
                            state.getData(id, 132, 4),
                        )
                        for id in (1, 2)
                    }
                )
                time.sleep(1.0)
            bulk = sdk.GroupBulkRead(c.port, c.packet)
            bulk.addParam(1, 64, 1)
            bulk.addParam(2, 0, 2)
            until_success(bulk.txRxPacket)
            return pings, samples, bulk.getData(1, 64, 1), bulk.getData(2, 0, 2)

        pings, samples, torque_1, model_2 = await with_sdk(emu.links()["motors"], job)
    assert pings == {1: [1060, 46], 2: [1060, 46]}
    assert torque_1 == 1 and model_2 == 1060
    expected = 100 * 0.229 / 60 * 4096  # ticks/s at 100 units
    for id in (1, 2):
        (t0, _, p0), (t1, v1, p1) = samples[0][id], samples[1][id]
        assert v1 == 100  # reverse mode makes the right motor read positive too
        dt = ((t1 - t0) % 32768) / 1000
        assert (p1 - p0) / dt == pytest.approx(expected, rel=0.02)
