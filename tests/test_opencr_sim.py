"""The OpenCR emulator, sans-I/O on a fake clock: the slave rules of docs/protocols/opencr.md
§2, the firmware's callbacks (§5), the heartbeat watchdog (§6) and the 20 ms wheel loop.

Every request is built and every reply decoded with the project's codec, so these are the
bytes a client would see on the wire.
"""

from __future__ import annotations

import math
import struct
import time
from typing import Any

import pytest
from fake_clock import FakeClock
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.dynamixel import protocol as P
from drivers.opencr.control_table import OPENCR_TABLE, OPENCR_UNREGISTERED_GAPS, decode_block
from drivers.tb3_models import MODELS
from firmware_sim.dxl_slave import DxlSlave, FaultSpec, ItemTable, ReplyFaults
from firmware_sim.opencr_sim import Battery, OpenCRSim, wheel_goal_velocities
from firmware_sim.robot import SimRobot

TICKS_PER_M = 4096 / (2 * math.pi * 0.033)



class Node:
    """The host side as turtlebot3_node behaves: a 10 Hz heartbeat while the firmware runs."""

    def __init__(self, board: OpenCRSim, clock: FakeClock) -> None:
        self.board, self.clock = board, clock
        self.counter = 0
        self.steps = 0

    def run(self, seconds: float, heartbeat: bool = True) -> None:
        """Advance the fake clock in 20 ms firmware steps, writing the heartbeat every 100 ms."""
        for _ in range(round(seconds / 0.02)):
            self.clock.now += 0.02
            self.steps += 1
            if heartbeat and self.steps % 5 == 0:
                self.counter = (self.counter + 1) % 256
                assert request(self.board, P.write(200, 19, bytes((self.counter,)))) is not None
            self.board.step()


def make_board(model: str = "burger") -> tuple[OpenCRSim, SimRobot, Node]:
    clock = FakeClock(1_700_000_000.0)
    robot = SimRobot(MODELS[model], (0.0, 0.0, 0.0), clock=clock)
    board = OpenCRSim(robot)
    return board, robot, Node(board, clock)


def request(board: OpenCRSim, wire: bytes) -> P.Packet | None:
    """Send one instruction; the decoded reply, or None if the board stayed silent."""
    out = board.feed(wire)
    if not out:
        return None
    return P.decode_packet(out)


def read_items(board: OpenCRSim, start: int = 10, length: int = 172) -> dict[str, Any]:
    reply = request(board, P.read(200, start, length))
    assert reply is not None and reply.error == 0 and len(reply.data) == length
    return decode_block(start, reply.data)


def cmd_vel(v: float, w: float) -> bytes:
    # §4 step 6: six int32, x100, truncated toward zero
    return P.write(200, 150, struct.pack("<6i", int(v * 100), 0, 0, 0, 0, int(w * 100)))


# -- identity and the slave rules ---------------------------------------------------------
def test_ping_and_write_replies_are_the_computed_vectors() -> None:
    board, _, _ = make_board()
    assert board.feed(bytes.fromhex("FF FF FD 00 C8 03 00 01 3B FA")) == bytes.fromhex(
        "FF FF FD 00 C8 07 00 55 00 00 50 05 4C B7"
    )
    # §4 step 5: heartbeat value 5, and the empty status of §2
    assert board.feed(bytes.fromhex("FF FF FD 00 C8 06 00 03 13 00 05 2C 27")) == bytes.fromhex(
        "FF FF FD 00 C8 04 00 55 00 19 2D"
    )


def test_silence_on_bad_crc_broadcast_other_ids_and_other_instructions() -> None:
    board, _, _ = make_board()
    good = P.ping(200)
    assert board.feed(good[:-1] + bytes((good[-1] ^ 1,))) == b""
    for wire in (
        P.ping(P.BROADCAST_ID),
        P.read(P.BROADCAST_ID, 0, 2),
        P.write(P.BROADCAST_ID, 19, b"\x01"),
        P.ping(1),
        P.read(201, 0, 2),
        P.sync_read(0, 2, [200]),
        P.bulk_read([(200, 0, 2)]),
        P.sync_write(19, 1, {200: b"\x02"}),
        P.reg_write(200, 19, b"\x03"),
        P.action(200),
        P.reboot(200),
        P.factory_reset(200),
        P.clear(200),
        P.encode_status(200, 0, b"\x00\x50\x05"),
        P.encode_packet(200, P.Instruction.READ, b"\x00\x00\x02"),  # Read needs exactly 4 params
        P.encode_packet(200, P.Instruction.WRITE, b"\x13\x00"),  # Write needs data
    ):
        assert board.feed(wire) == b"", P.decode_packet(wire)
    assert board.get("heartbeat") == 0  # nothing above was executed
    c = board.slave.counters
    assert c.broadcast == 6 and c.unsupported == 5 and c.malformed == 2 and c.status_packets == 1
    assert request(board, P.ping(200)) is not None


def test_read_is_zero_filled_and_copies_only_wholly_inside_items() -> None:
    board, _, _ = make_board()
    reply = request(board, P.read(200, 0, 200))
    assert reply is not None and reply.error == 0
    data = reply.data
    for lo, hi in OPENCR_UNREGISTERED_GAPS:
        assert data[lo : hi + 1] == bytes(hi + 1 - lo)
    assert data[182:200] == bytes(18)
    assert data[0:2] == b"\x00\x50" and data[6] == 5 and data[7] == 200 and data[9] == 2
    # partly covered items read 0: model number split, battery voltage cut in half
    assert request(board, P.read(200, 1, 2)).data == b"\x00\x00"  # type: ignore[union-attr]
    assert request(board, P.read(200, 42, 2)).data == b"\x00\x00"  # type: ignore[union-attr]
    assert request(board, P.read(200, 42, 4)).data == (1200).to_bytes(4, "little")  # type: ignore[union-attr]
    # beyond the table: still ERR 0 and the exact length (§2)
    reply = request(board, P.read(200, 1000, 300))
    assert reply is not None and reply.error == 0 and reply.data == bytes(300)
    assert request(board, P.read(200, 0, 8097)) is None  # more than the D2A buffer holds


def test_the_whole_block_read_is_consistent() -> None:
    board, _, node = make_board()
    node.run(1.0)
    items = read_items(board)
    assert set(items) == {i.name for i in OPENCR_TABLE if i.address >= 10 and i.end <= 182}
    assert 980 <= items["millis"] <= 1020  # type: ignore[operator]
    assert items["connect_ros2"] is True and items["device_status"] == 0
    assert items["motor_connect"] is True and items["motor_torque_enable"] is True
    assert items["battery_voltage"] == 1199 or items["battery_voltage"] == 1200
    assert items["battery_percentage"] == pytest.approx(8333, abs=2)
    q = [items[f"imu_orientation_{c}"] for c in "wxyz"]
    assert math.fsum(float(v) ** 2 for v in q) == pytest.approx(1.0)  # type: ignore[arg-type]
    assert items["imu_linear_acceleration_z"] == pytest.approx(9.80665, abs=1e-4)


def test_writes_update_only_wholly_covered_items_and_accept_unstuffed_params() -> None:
    board, _, _ = make_board()
    assert request(board, P.write(200, 150, b"\x0a\x00")).error == 0  # type: ignore[union-attr]
    assert board.get("cmd_velocity_linear_x") == 0 and board.cmd_velocity == (0.0, 0.0)
    # a span covering 19 fully and 20..21 (LEDs) fully, starting mid-gap at 17
    assert request(board, P.write(200, 17, b"\x09\x00\x07\x01\x01")).error == 0  # type: ignore[union-attr]
    assert board.get("heartbeat") == 7 and board.get("device_status") == 0
    # FF FF FD inside the data, sent unstuffed as the Python SDK does
    # (docs/protocols/dynamixel.md §4), read back stuffed
    pattern = b"\xff\xff\xfd\x00"
    wire = P.encode_packet(
        200, P.Instruction.WRITE, (154).to_bytes(2, "little") + pattern, stuff=False
    )
    assert request(board, wire).error == 0  # type: ignore[union-attr]
    out = board.feed(P.read(200, 154, 4))
    assert b"\xff\xff\xfd\xfd" in out and P.decode_packet(out).data == pattern


def test_firmware_callbacks() -> None:
    board, robot, node = make_board()
    # model information is refused with ERR 7 and keeps its value
    assert request(board, P.write(200, 2, (3).to_bytes(4, "little"))).error == 7  # type: ignore[union-attr]
    assert board.get("model_information") == 1
    # ID >= 0xFD: ERR 4, old ID kept; a valid new ID takes effect at once (§2)
    assert request(board, P.write(200, 7, b"\xfd")).error == 4  # type: ignore[union-attr]
    assert request(board, P.ping(200)) is not None
    assert request(board, P.write(200, 7, b"\x05")).id == 5  # type: ignore[union-attr]
    assert request(board, P.ping(200)) is None and request(board, P.ping(5)) is not None
    assert request(board, P.write(5, 7, bytes((200,)))) is not None
    # sound and IMU recalibration
    assert request(board, P.write(200, 50, b"\x02")).error == 0  # type: ignore[union-attr]
    assert list(board.sounds) == [2]
    assert request(board, P.write(200, 59, b"\x01")).error == 0  # type: ignore[union-attr]
    assert board.imu_calibrations == 1 and board.get("imu_re_calibration") is False
    # cmd_vel is clamped to the firmware limits (§5: Burger 0.2108 m/s, 2.635 rad/s)
    assert request(board, cmd_vel(1.0, -9.0)) is not None
    v, w = board.cmd_velocity
    assert v == pytest.approx(0.2108, abs=1e-4) and w == pytest.approx(-2.635, abs=1e-3)
    # torque off reaches both motors, 149 reads back 0 and the wheels stay still
    assert request(board, P.write(200, 149, b"\x00")).error == 0  # type: ignore[union-attr]
    node.run(0.5)
    assert board.get("motor_torque_enable") is False
    assert not board.motors.left.torque_enabled and not board.motors.right.torque_enabled
    assert robot.pose == (0.0, 0.0, 0.0)
    # profile acceleration is forwarded to motor address 108
    assert request(board, P.write(200, 174, struct.pack("<II", 10, 20))).error == 0  # type: ignore[union-attr]
    assert board.motors.left.get("profile_acceleration") == 10
    assert board.motors.right.get("profile_acceleration") == 20


def test_wheel_loop_math() -> None:
    assert wheel_goal_velocities(0.10, 0.0, 0.160) == (126, 126)
    assert wheel_goal_velocities(-0.10, 0.0, 0.160) == (-126, -126)  # truncation toward zero
    assert wheel_goal_velocities(0.0, 1.0, 0.160) == (-101, 101)
    assert wheel_goal_velocities(0.5, 0.0, 0.160) == (337, 337)
    assert wheel_goal_velocities(0.0, -9.0, 0.287) == (337, -337)


def test_encoders_advance_at_the_commanded_rate_and_the_robot_follows() -> None:
    board, robot, node = make_board()
    node.run(0.3)
    p0 = (board.get("present_position_left"), board.get("present_position_right"))
    assert request(board, cmd_vel(0.10, 0.0)) is not None
    node.run(0.02)
    t0 = node.clock.now
    a = (board.get("present_position_left"), board.get("present_position_right"))
    node.run(2.0)
    b = (board.get("present_position_left"), board.get("present_position_right"))
    rate = [(b[k] - a[k]) / (node.clock.now - t0) for k in range(2)]  # type: ignore[operator]
    # 126 units x 0.229 rpm = 1969.7 ticks/s; the spec's 1976 is the unquantised figure
    for r in rate:
        assert r == pytest.approx(126 * 0.229 / 60 * 4096, rel=2e-3)
        assert r == pytest.approx(0.10 * TICKS_PER_M, rel=0.05)
    assert board.get("present_velocity_left") == board.get("present_velocity_right") == 126
    x, y, yaw = robot.pose
    assert x == pytest.approx((b[0] - p0[0]) / TICKS_PER_M, abs=1e-3) and abs(y) < 1e-9  # type: ignore[operator]


def test_heartbeat_watchdog_zeroes_cmd_vel_and_does_not_resume_by_itself() -> None:
    board, robot, node = make_board()
    # the node's counter starts at 0, which is no change: not connected yet
    assert request(board, P.write(200, 19, b"\x00")) is not None
    board.step()
    assert board.get("connect_ros2") is False
    node.run(0.3)
    assert board.get("connect_ros2") is True
    assert request(board, cmd_vel(0.1, 0.0)) is not None
    node.run(0.5)
    moving_since = robot.pose[0]
    assert moving_since > 0.04
    stopped_at = None
    for k in range(60):  # heartbeat stops
        node.run(0.02, heartbeat=False)
        if board.goal_velocity == (0, 0) and stopped_at is None:
            stopped_at = (k + 1) * 0.02
    assert stopped_at is not None and 0.48 <= stopped_at <= 0.54
    assert board.get("connect_ros2") is False and board.cmd_velocity == (0.0, 0.0)
    assert board.get("cmd_velocity_linear_x") == 10  # the register keeps what was written
    x_stop = robot.pose[0]
    node.run(1.0)  # heartbeat back, but no new cmd_vel
    assert board.get("connect_ros2") is True and robot.pose[0] == x_stop
    # debug_mode keeps the link up without a heartbeat
    assert request(board, P.write(200, 14, b"\x01")) is not None
    node.run(1.0, heartbeat=False)
    assert board.get("connect_ros2") is True


def test_imu_reports_the_true_yaw_rate_and_yaw_since_power_up() -> None:
    clock = FakeClock(1_700_000_000.0)
    robot = SimRobot(MODELS["waffle"], (1.0, 2.0, 0.7), clock=clock)
    board = OpenCRSim(robot)
    node = Node(board, clock)
    node.run(0.2)
    assert request(board, cmd_vel(0.0, 0.5)) is not None
    node.run(2.0)
    items = read_items(board)
    # Waffle: w = 0.5 -> wheels ±0.07175 m/s -> ±90 units; the yaw rate follows the motors
    w_true = 2 * 90 * 0.229 * 2 * math.pi / 60 * 0.033 / 0.287
    assert items["imu_angular_velocity_z"] == pytest.approx(w_true, rel=1e-5)
    yaw = 2 * math.atan2(items["imu_orientation_z"], items["imu_orientation_w"])  # type: ignore[arg-type]
    assert yaw == pytest.approx(robot.pose[2] - 0.7, abs=1e-5)
    assert board.get("model_information") == 2


def test_battery_drains_slowly_and_percentage_follows_the_firmware_map() -> None:
    battery = Battery()
    assert battery.voltage(0) == 12.0 and battery.voltage(3600) == pytest.approx(11.7)
    assert Battery.percentage(10.5) == 0.0 and Battery.percentage(12.3) == pytest.approx(100.0)
    board, _, node = make_board()
    node.clock.now += 3600
    board.step()
    assert board.get("battery_voltage") == 1170 and board.get("battery_percentage") == 6666


# -- faults ------------------------------------------------------------------------------
def test_fault_spec_parsing() -> None:
    assert FaultSpec.parse("drop=10, corrupt=7,garbage=5,garbage_bytes=3") == FaultSpec(
        drop=10, corrupt=7, garbage=5, garbage_bytes=3
    )
    assert not FaultSpec.parse(None).active
    for bad in ("drop", "explode=3", "drop=x", "drop=-1"):
        with pytest.raises(ValueError):
            FaultSpec.parse(bad)


def test_faulty_replies_are_dropped_corrupted_truncated_and_prefixed() -> None:
    faults = ReplyFaults(FaultSpec(drop=2, corrupt=3, truncate=5, garbage=7, garbage_bytes=4))
    reply = P.encode_status(200, 0, b"\x00\x50\x05")
    out = [faults.apply([reply]) for _ in range(7)]
    assert out[0] == reply and out[1] == b"" and out[3] == b""
    assert out[2] == reply[:-1] + bytes((reply[-1] ^ 0xFF,))
    assert out[4] == reply[: len(reply) // 2] and out[5] == b""  # 6 = drop beats corrupt
    assert len(out[6]) == len(reply) + 4 and out[6].endswith(reply)
    decoder = P.PacketDecoder()
    decoder.feed(out[2])
    assert decoder.next() is None and decoder.counters.crc_errors == 1


# -- the engine on its own, and fuzz ----------------------------------------------------
def test_item_table_refuses_duplicates_and_reads_partial_spans_as_zero() -> None:
    table = ItemTable()
    table.add("a", 10, 4, b"\x01\x02\x03\x04")
    with pytest.raises(ValueError):
        table.add("a", 20, 1)
    assert table.read_span(10, 4) == b"\x01\x02\x03\x04"
    assert table.read_span(11, 4) == bytes(4)
    assert [i.name for i in table.covered_by(9, 6)] == ["a"]


def test_write_callbacks_run_in_registration_order_and_stop_at_an_error() -> None:
    seen: list[str] = []

    def on_write(item, old):  # type: ignore[no-untyped-def]
        seen.append(item.name)
        return 6 if item.name == "refuses" else 0

    slave = DxlSlave(1, 0x1234, 9, on_write=on_write)
    slave.table.add("late", 30, 1)
    slave.table.add("early", 20, 1)
    slave.table.add("refuses", 25, 1)
    out = slave.feed(P.write(1, 20, bytes(range(1, 12))), now=0.0)
    reply = P.decode_packet(out[0])
    assert seen == ["late", "early", "refuses"] and reply.error == 6
    assert slave.table.get("late") == bytes((11,)) and slave.table.get("early") == b"\x01"
    assert slave.table.get("refuses") == b"\x00"  # restored


def test_a_half_packet_is_dropped_after_a_gap_so_the_next_request_is_answered() -> None:
    slave = DxlSlave(200, 0x5000, 5)
    assert slave.feed(b"\xff\xff\xfd\x00\xc8\xff\x00\x02", now=0.0) == []  # LEN 255: waits
    assert slave.feed(P.ping(200), now=0.005) == []  # swallowed: still inside that packet
    assert len(slave.feed(P.ping(200), now=0.100)) == 1  # the gap resets the parser
    assert slave.stream.stale_resets == 1


_odd_packets = st.builds(
    lambda id, inst, params, stuff: P.encode_packet(id, inst, params, stuff=stuff),
    st.sampled_from([200, 200, 200, 0, 1, 0xFC, P.BROADCAST_ID]),
    st.sampled_from([int(i) for i in P.Instruction] + [0x00, 0x07, 0x7F, 0xFF]),
    st.one_of(
        st.binary(max_size=40),
        st.builds(
            lambda a, n: a.to_bytes(2, "little") + n.to_bytes(2, "little"),
            st.integers(0, 0xFFFF),
            st.integers(0, 0xFFFF),
        ),
        st.builds(
            lambda a, d: a.to_bytes(2, "little") + d,
            st.integers(0, 250),
            st.binary(min_size=1, max_size=60),
        ),
    ),
    st.booleans(),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.binary(max_size=64), _odd_packets), max_size=12))
def test_the_board_never_crashes_and_still_answers_a_ping(chunks: list[bytes]) -> None:
    board, _, node = make_board()
    for chunk in chunks:
        board.feed(chunk)
        node.clock.now += 0.003
        board.step()
    # a silence on the line longer than the byte gap, then a ping
    reply = P.decode_packet(board.slave.feed(P.ping(board.slave.id), now=time.monotonic() + 1.0)[0])
    assert reply.id == board.slave.id and reply.error == 0


def test_full_speed_goals_reach_the_motors() -> None:
    board, robot, node = make_board()
    node.run(0.3)
    assert request(board, cmd_vel(0.22, 0.0)) is not None  # clamped to 0.2108 m/s -> 266 units
    node.run(0.1)
    assert board.goal_velocity == (266, 266)
    assert board.motors.left.get("goal_velocity") == board.motors.right.get("goal_velocity") == 266
    assert board.get("present_velocity_left") == 266


def test_a_client_writing_the_sound_item_forever_keeps_memory_bounded() -> None:
    board, _, _ = make_board()
    for i in range(1000):
        assert request(board, P.write(200, 50, bytes((i % 4,)))) is not None
    assert len(board.sounds) == 64 and board.sounds[-1] == 999 % 4
