"""OpenCRDriver over a real PTY, with the project's DynamixelClient.

Two far ends: ``FakeOpenCR`` below (a minimal board of this test file: control-table memory,
Ping/Read/Write, a SimRobot moved by cmd_vel, fault hooks on its replies, so each driver
behaviour can be provoked exactly), and the project's byte-level emulator
(firmware_sim.emulator) for the acceptance runs at the end.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

import pytest
from waiting import wait_for
from wheel_helpers import (
    Muting,
    assert_pose_close,
    check_stall_and_jitter,
    drive_and_compare,
    drive_script,
    relative_pose,
    running,
)

from drivers.dynamixel import protocol as dxl
from drivers.dynamixel.protocol import Instruction, PacketDecoder, encode_status
from drivers.opencr.control_table import OPENCR_ITEMS, encode_block
from drivers.opencr.driver import (
    FirmwareMismatchError,
    NotConnectedError,
    OpenCRDriver,
    OpenCRSample,
    WrongDeviceError,
    encode_cmd_vel,
    quaternion_yaw,
)
from drivers.samples import OdometrySample
from drivers.tb3_models import MODELS
from drivers.wheels.supervised import next_deadline
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.pty import PtyDevice
from firmware_sim.robot import SimRobot

TICKS_PER_RAD = 4096 / (2 * math.pi)
VEL_UNIT = 0.229 * 2 * math.pi / 60


def _i32(value: int) -> int:
    value &= 0xFFFFFFFF
    return value - (1 << 32) if value >= 1 << 31 else value


class FakeOpenCR:
    """A small OpenCR of this test: answers Ping/Read/Write to ID 200 from a 256-byte table.

    cmd_vel (150, 170) moves ``robot`` (exact, no noise); encoders are the robot's wheel
    angles plus ``tick_offset``. ``fault(reply) -> bytes`` may damage each reply; ``mute``
    makes it silent.
    """

    def __init__(
        self,
        link: Path,
        *,
        model_number: int = 0x5000,
        firmware: int = 5,
        model_information: int = 1,
        tick_offset: tuple[int, int] = (0, 0),
    ) -> None:
        self.robot = SimRobot(MODELS["burger"])
        self.mem = bytearray(256)
        self.mem[0:10] = encode_block(
            0, 10, {"model_number": model_number, "model_information": model_information,
                    "firmware_version": firmware, "id": 200, "protocol_version": 2},
        )  # fmt: skip
        self.mem[42:50] = encode_block(42, 8, {"battery_voltage": 1180, "battery_percentage": 7500})
        self.mem[26] = 1  # button 1 pressed
        self.mem[149] = 1  # torque on
        self.tick_offset = tick_offset
        self.t0 = time.time()
        self.writes: list[tuple[int, bytes, float]] = []
        self.reads = 0
        self.fault: Callable[[bytes], bytes] | None = None
        self.mute = False
        self.imu_from_robot = False
        self._decoder = PacketDecoder()
        self.pty = PtyDevice(link, self._on_data)

    def writes_at(self, address: int) -> list[bytes]:
        return [data for a, data, _ in self.writes if a == address]

    def _refresh(self) -> None:
        now = time.time()
        self.robot.advance(now)
        struct.pack_into("<I", self.mem, 10, int((now - self.t0) * 1000) & 0xFFFFFFFF)
        ul, ur = self.robot.wheel_velocity_rad_s
        struct.pack_into("<ii", self.mem, 128, int(ul / VEL_UNIT), int(ur / VEL_UNIT))
        left = _i32(int(self.robot.wheel_angle_rad[0] * TICKS_PER_RAD) + self.tick_offset[0])
        right = _i32(int(self.robot.wheel_angle_rad[1] * TICKS_PER_RAD) + self.tick_offset[1])
        struct.pack_into("<ii", self.mem, 136, left, right)
        if self.imu_from_robot:
            yaw = self.robot.pose[2]
            struct.pack_into("<4f", self.mem, 96, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))

    def _on_write(self, address: int, data: bytes) -> None:
        self.writes.append((address, data, time.time()))
        self.mem[address : address + len(data)] = data
        if address <= 150 and address + len(data) >= 174:
            v = struct.unpack_from("<i", self.mem, 150)[0] * 0.01
            w = struct.unpack_from("<i", self.mem, 170)[0] * 0.01
            self.robot.set_body_velocity(v, w)

    def _on_data(self, data: bytes) -> None:
        self._decoder.feed(data)
        for packet in self._decoder:
            if packet.is_status or packet.id != 200 or self.mute:
                continue
            if packet.instruction == Instruction.PING:
                reply = encode_status(200, 0, bytes(self.mem[0:2]) + bytes(self.mem[6:7]))
            elif packet.instruction == Instruction.READ:
                address, length = struct.unpack("<HH", packet.params)
                self._refresh()
                self.reads += 1
                reply = encode_status(200, 0, bytes(self.mem[address : address + length]))
            elif packet.instruction == Instruction.WRITE:
                address = struct.unpack_from("<H", packet.params)[0]
                self._on_write(address, packet.params[2:])
                reply = encode_status(200, 0)
            else:
                continue
            self.pty.write(self.fault(reply) if self.fault else reply)


@pytest.fixture
async def board(tmp_path: Path) -> AsyncIterator[FakeOpenCR]:
    fake = FakeOpenCR(tmp_path / "opencr")
    fake.pty.open()
    yield fake
    fake.pty.close()


# ---- wire format (spec vectors) ----------------------------------------------------------


def test_cmd_vel_payload_matches_the_spec_packet() -> None:
    # docs/protocols/opencr.md §4 step 6: 0.10 m/s and 0.50 rad/s
    wire = dxl.write(200, 150, encode_cmd_vel(0.10, 0.50))
    assert wire == bytes.fromhex(
        "FF FF FD 00 C8 1D 00 03 96 00 0A 00 00 00 00 00 00 00 00 00 00 00 00 00"
        " 00 00 00 00 00 00 32 00 00 00 4D 37"
    )
    # truncation toward zero, as int() in turtlebot3_node
    assert struct.unpack("<6i", encode_cmd_vel(0.199, -0.199)) == (19, 0, 0, 0, 0, -19)
    assert struct.unpack("<6i", encode_cmd_vel(-0.056, 2.849)) == (-5, 0, 0, 0, 0, 284)


def test_quaternion_yaw() -> None:
    for yaw in (0.0, 0.5, -2.0, 3.1):
        assert quaternion_yaw(math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)) == pytest.approx(yaw)


def test_schedule_skips_missed_ticks_instead_of_bursting() -> None:
    assert next_deadline(10.0, 0.05, 10.01) == pytest.approx(10.05)
    assert next_deadline(10.0, 0.05, 10.33) == pytest.approx(10.35)  # late: next on the grid
    assert next_deadline(10.0, 0.0, 12.0) == 12.0  # period 0: as fast as possible


# ---- against the fake board -----------------------------------------------------------------


@pytest.mark.timeout(30)
async def test_cycle_reads_20hz_heartbeat_10hz_and_decodes_samples(board: FakeOpenCR) -> None:
    samples: list[OpenCRSample] = []
    driver = OpenCRDriver(str(board.pty.link_path), on_sample=samples.append)
    t0 = time.monotonic()
    async with running(driver):
        await wait_for(lambda: len(samples) >= 20)
        elapsed = time.monotonic() - t0
        status = driver.status()
    assert status["connected"] and status["model"] == "burger" and status["firmware_version"] == 5
    # 20 samples at 20 Hz take ~1 s; a loaded machine may be slower, never much faster
    assert elapsed > 0.8
    beats = [d[0] for d in board.writes_at(19)]
    assert len(beats) >= 5 and beats[:5] == [0, 1, 2, 3, 4]
    assert 1.2 < len(samples) / len(beats) < 3.0  # 20 Hz reads vs 10 Hz heartbeat
    s = samples[-1]
    assert s.battery.voltage_v == pytest.approx(11.80) and s.battery.percentage == pytest.approx(
        75.0
    )
    assert s.buttons == (True, False) and s.torque_enabled and s.bumpers == (False, False)
    assert s.millis > 0 and s.encoders.stamp == s.stamp == s.odometry.stamp
    assert all(b.stamp < a.stamp for b, a in zip(samples, samples[1:], strict=False))
    assert status["rate_hz"] > 5


@pytest.mark.timeout(30)
async def test_cmd_vel_clamped_written_at_150_and_deadman_zeroes(board: FakeOpenCR) -> None:
    def changes() -> list[tuple[tuple[int, ...], float]]:
        """The cmd_vel values written at 150, consecutive repeats folded, with their first time."""
        out: list[tuple[tuple[int, ...], float]] = []
        for address, data, t in board.writes:
            if address == 150:
                value = struct.unpack("<6i", data)
                if not out or out[-1][0] != value:
                    out.append((value, t))
        return out

    driver = OpenCRDriver(str(board.pty.link_path))
    async with running(driver):
        await wait_for(lambda: driver.connected)
        await wait_for(lambda: len(changes()) >= 1)  # zero at connect
        assert changes()[0][0] == (0,) * 6
        driver.set_velocity(0.10, 0.50)
        await wait_for(lambda: len(changes()) >= 2)
        assert changes()[1][0] == (10, 0, 0, 0, 0, 50)
        t_set = time.time()
        driver.set_velocity(5.0, -50.0)  # burger limits: 0.22 m/s, 2.84 rad/s
        await wait_for(lambda: len(changes()) >= 3)
        assert changes()[2][0] == (22, 0, 0, 0, 0, -284)
        # a steady command is repeated after every heartbeat (the firmware drops cmd_vel
        # while its ROS link is down, so a single write could be lost for good)
        await wait_for(
            lambda: (
                sum(1 for a, d, _ in board.writes if a == 150 and struct.unpack("<6i", d)[0] == 22)
                >= 3
            )
        )
        await wait_for(lambda: len(changes()) >= 4)  # deadman: nothing new for 0.5 s
        value, t_zero = changes()[3]
        assert value == (0,) * 6
        assert 0.45 < t_zero - t_set < 1.5
    with pytest.raises(ValueError):
        driver.set_velocity(math.nan, 0.0)


@pytest.mark.timeout(30)
async def test_services_write_their_addresses(board: FakeOpenCR) -> None:
    driver = OpenCRDriver(str(board.pty.link_path), model="waffle")
    with pytest.raises(NotConnectedError):
        await driver.set_torque(False)
    async with running(driver):
        await wait_for(lambda: driver.connected)
        await driver.set_torque(False)
        await driver.play_sound(3)
        await driver.recalibrate_imu()
        with pytest.raises(ValueError):
            await driver.play_sound(9)
        assert board.writes_at(149) == [b"\x00"]
        assert board.writes_at(50) == [b"\x03"]
        assert board.writes_at(59) == [b"\x01"]
        assert driver.model is not None and driver.model.name == "waffle"  # override wins


@pytest.mark.timeout(30)
async def test_stop_sends_zero_velocity_and_ends_run(board: FakeOpenCR) -> None:
    driver = OpenCRDriver(str(board.pty.link_path))
    task = asyncio.create_task(driver.run())
    await wait_for(lambda: driver.connected)
    driver.set_velocity(0.1, 0.0)
    await wait_for(lambda: board.writes_at(150)[-1:] == [encode_cmd_vel(0.1, 0.0)])
    await driver.stop()
    await asyncio.wait_for(task, 2.0)
    assert board.writes_at(150)[-1] == encode_cmd_vel(0.0, 0.0)
    assert driver.status()["state"] == "stopped"


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("model_number", "firmware", "error", "text"),
    [
        (1060, 5, WrongDeviceError, "not an OpenCR with the TurtleBot3 ROS 2 firmware"),
        (0x5000, 4, FirmwareMismatchError, "firmware version 4"),
    ],
)
async def test_identity_errors_are_fatal_and_clear(
    tmp_path: Path, model_number: int, firmware: int, error: type[Exception], text: str
) -> None:
    fake = FakeOpenCR(tmp_path / "opencr", model_number=model_number, firmware=firmware)
    fake.pty.open()
    try:
        driver = OpenCRDriver(str(fake.pty.link_path))
        with pytest.raises(error, match=text):
            await asyncio.wait_for(driver.run(), 5.0)
        assert "TurtleBot3 ROS 2 firmware" in driver.status()["last_error"]
        assert not fake.writes  # nothing written to a device we do not know
    finally:
        fake.pty.close()


@pytest.mark.timeout(20)
async def test_missing_port_is_reported_and_retried_with_backoff(tmp_path: Path) -> None:
    driver = OpenCRDriver(str(tmp_path / "nothing"))
    async with running(driver):
        await wait_for(lambda: driver.counters.connect_failures >= 3, timeout=5)
        status = driver.status()
        assert not status["connected"] and "no such serial port" in status["last_error"]
        # backoff 0.2, 0.4, 0.8 ... : not a busy loop
        assert driver.counters.connect_failures < 10


SQUARE = [(0.2, 0.0, 0.5), (0.0, 2.5, math.pi / 2 / 2.5)] * 4  # 10 cm sides
# radius 8.3 cm; the outer wheel (0.196 m/s) stays under the factory XL430 Velocity Limit
# (265 units, 0.2098 m/s), beyond which a motor refuses a goal.
CIRCLE = [(0.1, 1.2, 2 * math.pi / 1.2)]
ARC = [(0.15, 1.0, 1.5)]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("use_imu", [False, True])
async def test_odometry_follows_the_true_pose_across_int32_wrap(
    board: FakeOpenCR, use_imu: bool
) -> None:
    board.imu_from_robot = use_imu
    board.tick_offset = (2**31 - 3000, -(2**31) + 3000)  # both encoders wrap during the drive
    odoms: list[OdometrySample] = []
    driver = OpenCRDriver(str(board.pty.link_path), use_imu=use_imu, on_odometry=odoms.append)
    async with running(driver):
        await wait_for(lambda: len(odoms) >= 2)
        start = board.robot.pose
        await drive_script(driver, ARC)
        await wait_for(lambda: board.robot.wheel_velocity_rad_s == (0.0, 0.0))
        n = len(odoms)
        await wait_for(lambda: len(odoms) >= n + 2)
        truth = relative_pose(start, board.robot.pose)
    assert math.hypot(truth[0], truth[1]) > 0.1
    assert_pose_close(odoms[-1], truth)
    assert driver.latest is not None
    assert abs(driver.latest.encoders.left_ticks) > 3000  # cumulative across the wrap


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["garbage", "bad_crc", "truncated", "silent"])
async def test_damaged_replies_are_counted_and_odometry_stays_right(
    board: FakeOpenCR, kind: str
) -> None:
    n_reply = 0

    def damage(reply: bytes) -> bytes:
        nonlocal n_reply
        n_reply += 1
        if n_reply % 3:
            return reply
        if kind == "garbage":
            return bytes([0x55, 0xFF, 0xFF, 0xFD, 0x00, 0x13]) + reply[:9] + b"\xa5" * 20
        if kind == "bad_crc":
            return reply[:-1] + bytes([reply[-1] ^ 0xFF])
        if kind == "truncated":
            return reply[: len(reply) // 2]
        return b""

    odoms: list[OdometrySample] = []
    driver = OpenCRDriver(str(board.pty.link_path), on_odometry=odoms.append)
    async with running(driver):
        await wait_for(lambda: len(odoms) >= 2)
        board.fault = damage
        start = board.robot.pose
        await drive_script(driver, [(0.15, 0.8, 1.2)])
        await wait_for(lambda: board.robot.wheel_velocity_rad_s == (0.0, 0.0))
        board.fault = None
        n = len(odoms)
        await wait_for(lambda: len(odoms) >= n + 2)
        truth = relative_pose(start, board.robot.pose)
        status = driver.status()
    link = status["link"]
    # every third reply was damaged: the client saw it and retried; the driver kept going
    assert n_reply > 15 and status["connected"] and link["retries"] > 0
    noticed = {
        "garbage": link["garbage_bytes"] + link["crc_errors"] + link["header_errors"],
        "bad_crc": link["crc_errors"],
        "truncated": link["timeouts"],
        "silent": link["timeouts"],
    }[kind]
    assert noticed > 0, link
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_board_going_silent_reconnects_and_resumes(board: FakeOpenCR) -> None:
    samples: list[OpenCRSample] = []
    driver = OpenCRDriver(str(board.pty.link_path), on_sample=samples.append)
    async with running(driver):
        await wait_for(lambda: len(samples) >= 5)
        board.mute = True
        await wait_for(lambda: driver.counters.silences >= 1, timeout=10)
        assert not driver.connected
        assert "no valid reply" in driver.status()["last_error"] or driver.counters.timeouts > 0
        board.mute = False
        n = len(samples)
        await wait_for(lambda: len(samples) >= n + 5, timeout=10)
        assert driver.connected and driver.counters.reconnects >= 1


@pytest.mark.timeout(60)
async def test_port_unplugged_and_plugged_back_recovers_odometry(board: FakeOpenCR) -> None:
    odoms: list[OdometrySample] = []
    driver = OpenCRDriver(str(board.pty.link_path), on_odometry=odoms.append)
    async with running(driver):
        await wait_for(lambda: len(odoms) >= 3)
        start = board.robot.pose
        board.robot.set_body_velocity(0.1, 0.3)  # the robot moves while the cable is out
        board.pty.unplug()
        await wait_for(lambda: driver.counters.losses >= 1, timeout=10)
        status = driver.status()
        assert status["state"] in ("disconnected", "connecting") and not status["connected"]
        await asyncio.sleep(0.5)
        board.robot.set_body_velocity(0.0, 0.0)
        board.pty.plug()
        n = len(odoms)
        await wait_for(lambda: len(odoms) >= n + 3, timeout=10)
        truth = relative_pose(start, board.robot.pose)
        assert driver.status()["reconnects"] >= 1 and driver.connected
    assert math.hypot(truth[0], truth[1]) > 0.02  # it did move while unplugged
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(30)
async def test_board_reboot_does_not_make_odometry_jump(board: FakeOpenCR) -> None:
    odoms: list[OdometrySample] = []
    driver = OpenCRDriver(str(board.pty.link_path), on_odometry=odoms.append)
    async with running(driver):
        await wait_for(lambda: len(odoms) >= 3)
        board.t0 = time.time()  # millis restart ...
        board.tick_offset = (123456, -98765)  # ... and the encoders restart elsewhere
        n = len(odoms)
        await wait_for(lambda: len(odoms) >= n + 3)
    assert math.hypot(odoms[-1].x, odoms[-1].y) < 1e-6 and abs(odoms[-1].yaw) < 1e-6


@pytest.mark.timeout(30)
async def test_a_failing_callback_is_counted_not_fatal(board: FakeOpenCR) -> None:
    def broken(_: OdometrySample) -> None:
        raise RuntimeError("user bug")

    driver = OpenCRDriver(str(board.pty.link_path), on_odometry=broken)
    async with running(driver):
        await wait_for(lambda: driver.counters.callback_errors >= 3)
        assert driver.connected and driver.counters.samples >= 3


def test_items_used_by_the_driver_sit_where_the_spec_says() -> None:
    assert OPENCR_ITEMS["heartbeat"].address == 19
    assert OPENCR_ITEMS["motor_torque_enable"].address == 149
    assert OPENCR_ITEMS["sound"].address == 50
    assert OPENCR_ITEMS["imu_re_calibration"].address == 59


# ---- acceptance: against the project's byte-level emulator (firmware_sim) ----------------------


@contextlib.asynccontextmanager
async def emulated(tmp_path: Path, **config: object) -> AsyncIterator[EmulatedRobot]:
    cfg = EmulatorConfig(opencr_link=tmp_path / "opencr", **config)  # type: ignore[arg-type]
    async with EmulatedRobot(cfg) as emu:
        yield emu


@pytest.mark.slow
@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    ("script", "use_imu"),
    [(SQUARE, False), (CIRCLE, False), (SQUARE, True)],
    ids=["square", "circle", "square-imu"],
)
async def test_emulator_scripted_drive_odometry_matches_true_pose(
    tmp_path: Path, script: list[tuple[float, float, float]], use_imu: bool
) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path) as emu:
        driver = OpenCRDriver(str(tmp_path / "opencr"), use_imu=use_imu, on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(emu, driver, odoms, script)
            status = driver.status()
    assert status["model"] == "burger" and status["counters"]["losses"] == 0
    assert max(math.hypot(o.x, o.y) for o in odoms) > 0.1  # it really went somewhere
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(90)
async def test_emulator_faulty_link_driver_recovers_and_odometry_holds(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    faults = "drop=11,corrupt=7,truncate=13,garbage=5"
    async with emulated(tmp_path, faults=faults) as emu:
        driver = OpenCRDriver(str(tmp_path / "opencr"), on_odometry=odoms.append)
        async with running(driver):
            truth = await drive_and_compare(
                emu, driver, odoms, [(0.15, 1.0, 2.0), (0.1, -1.5, 1.0)]
            )
            status = driver.status()
    link = status["link"]
    assert link["crc_errors"] > 0 and link["retries"] > 0 and link["garbage_bytes"] > 0
    assert status["connected"] and status["counters"]["samples"] > 20
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(90)
async def test_emulator_port_vanishes_mid_run_and_comes_back(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path) as emu:
        driver = OpenCRDriver(str(tmp_path / "opencr"), on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: len(odoms) >= 3)
            emu.unplug("opencr")
            await wait_for(lambda: driver.counters.losses >= 1, timeout=10)
            assert not driver.status()["connected"]
            await asyncio.sleep(0.7)  # a few failed reconnects with backoff
            failures = driver.counters.connect_failures
            emu.plug("opencr")
            n = len(odoms)
            await wait_for(lambda: len(odoms) >= n + 3, timeout=10)
            truth = await drive_and_compare(emu, driver, odoms, [(0.1, 0.5, 1.5)])
            assert driver.status()["reconnects"] >= 1 and failures >= 1
    assert_pose_close(odoms[-1], truth)


@pytest.mark.timeout(60)
async def test_silence_shorter_than_the_deadman_is_tolerated_longer_is_a_stall(
    tmp_path: Path,
) -> None:
    muting = Muting()
    async with emulated(tmp_path):
        driver = OpenCRDriver(str(tmp_path / "opencr"), client_factory=muting)
        async with running(driver):
            await check_stall_and_jitter(driver, muting)
