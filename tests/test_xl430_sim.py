"""The wheel-motor emulator: an XL430's write checks (docs/protocols/xl430.md §6), the bus
instructions (docs/protocols/dynamixel.md §5, §7, §9), velocity mode and drive-mode
reversal on the robot."""

from __future__ import annotations

import math

import pytest
from fake_clock import FakeClock
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dynamixel import protocol as P
from drivers.tb3_models import MODELS
from drivers.xl430.control_table import XL430_ITEMS
from firmware_sim.robot import SimRobot
from firmware_sim.xl430_sim import MotorBus, MotorBusPort, WheelMotors, XL430Sim


def i32(value: int) -> bytes:
    return value.to_bytes(4, "little", signed=True)


def make_bus(model: str = "burger") -> tuple[MotorBusPort, WheelMotors, SimRobot, FakeClock]:
    clock = FakeClock(1_700_000_000.0)
    robot = SimRobot(MODELS[model], clock=clock)
    wheels = WheelMotors(robot, seed=3)
    return MotorBusPort(MotorBus(wheels)), wheels, robot, clock


def one(port: MotorBusPort, wire: bytes) -> P.Packet:
    replies = port.transact(wire)
    assert len(replies) == 1, replies
    return replies[0]


# -- one motor's rules -------------------------------------------------------------------
def test_power_up_state_is_the_turtlebot3_setup() -> None:
    motor = XL430Sim(2, drive_mode=1)
    assert motor.get("model_number") == 1060 and motor.get("id") == 2
    assert motor.get("baud_rate") == 3 and motor.get("operating_mode") == 1
    assert motor.get("drive_mode") == 1 and motor.get("torque_enable") == 0
    assert motor.get("velocity_limit") == 265 and motor.get("status_return_level") == 2
    assert XL430Sim(1, model_number=1030).get("velocity_limit") == 330
    _, wheels, _, _ = make_bus()
    assert wheels.left.get("velocity_limit") == wheels.right.get("velocity_limit") == 337


def test_write_checks_refuse_without_changing_anything() -> None:
    motor = XL430Sim(1)
    before = bytes(motor.memory)
    assert motor.write(104, i32(100)[:2]) == 5  # half of Goal Velocity: Data Length Error
    assert (
        motor.write(106, i32(0)) == 5
    )  # Goal Velocity's upper half + Profile Acceleration's lower
    assert motor.write(102, i32(0)) == 7  # 102..103 (Goal Current) is reserved on an XL430
    assert motor.write(132, i32(5)) == 7  # Present Position is read-only
    assert motor.write(14, b"\x00") == 7  # reserved byte
    assert motor.write(700, b"\x00") == 7  # past the table
    assert motor.write(104, i32(266)) == 6  # beyond the factory Velocity Limit 265
    assert motor.write(7, b"\xfd") == 4  # ID out of range
    assert motor.write(8, b"\x09") == 4  # no such baud code
    assert motor.write(11, b"\x02") == 4  # no such operating mode on an XL430
    assert bytes(motor.memory) == before
    assert motor.write(64, b"\x01") == 0
    assert motor.write(11, b"\x03") == 7  # EEPROM locked while torque is on
    assert motor.write(104, i32(-265)) == 0 and motor.get("goal_velocity") == -265


def test_operating_mode_change_resets_the_profile() -> None:
    motor = XL430Sim(1)
    assert motor.write(108, i32(50)) == 0 and motor.write(11, b"\x03") == 0
    assert motor.get("profile_acceleration") == 0 and motor.get("goal_pwm") == 885


def test_ping_read_write_reg_write_action_reboot_on_the_wire() -> None:
    port, wheels, _, _ = make_bus()
    reply = one(port, P.ping(1))
    assert reply.id == 1 and reply.data == b"\x24\x04\x2e"  # 1060, firmware 46
    assert one(port, P.read(2, 10, 2)).data == b"\x01\x01"  # reverse drive mode, velocity mode
    assert one(port, P.read(1, 660, 10)).error == 7 and one(port, P.read(1, 660, 10)).data == b""
    assert one(port, P.write(1, 64, b"\x01")).error == 0 and wheels.left.torque_enabled
    assert one(port, P.write(1, 11, b"\x03")).error == 7
    assert one(port, P.reg_write(1, 104, i32(50))).error == 0
    assert wheels.left.get("goal_velocity") == 0 and wheels.left.get("registered_instruction") == 1
    assert port.transact(P.action(P.BROADCAST_ID)) == []
    assert wheels.left.get("goal_velocity") == 50 and wheels.left.get("registered_instruction") == 0
    assert one(port, P.action(1)).error == 2  # nothing registered
    assert one(port, P.encode_packet(1, 0x7F)).error == 2  # no such instruction
    assert one(port, P.reboot(1)).error == 0
    assert not wheels.left.torque_enabled and wheels.left.get("goal_velocity") == 0
    assert (
        wheels.left.get("drive_mode") == 0 and wheels.left.get("operating_mode") == 1
    )  # EEPROM kept
    assert port.transact(P.ping(7)) == []  # nobody there


def test_status_return_level_decides_what_is_answered() -> None:
    port, wheels, _, _ = make_bus()
    assert port.transact(P.write(1, 68, b"\x01")) == []  # the new level already applies
    assert port.transact(P.write(1, 65, b"\x01")) == [] and wheels.left.get("led") == 1
    assert one(port, P.read(1, 65, 1)).data == b"\x01"
    port.transact(P.write(1, 68, b"\x00"))
    assert port.transact(P.read(1, 65, 1)) == [] and one(port, P.ping(1)).id == 1


# -- bus instructions --------------------------------------------------------------------
def test_sync_and_bulk_instructions() -> None:
    port, wheels, _, _ = make_bus()
    assert port.transact(P.sync_write(64, 1, {1: b"\x01", 2: b"\x01"})) == []
    assert wheels.left.torque_enabled and wheels.right.torque_enabled
    assert port.transact(P.bulk_write([(1, 104, i32(10)), (2, 65, b"\x01")])) == []
    assert wheels.left.get("goal_velocity") == 10 and wheels.right.get("led") == 1
    replies = port.transact(P.sync_read(104, 4, [2, 1, 9]))  # in request order, absent ID silent
    assert [(r.id, r.data) for r in replies] == [(2, i32(0)), (1, i32(10))]
    replies = port.transact(P.bulk_read([(1, 0, 2), (2, 65, 1)]))
    assert [(r.id, r.data) for r in replies] == [(1, b"\x24\x04"), (2, b"\x01")]
    (fast,) = port.transact(P.fast_sync_read(7, 1, [1, 2]))
    assert P.decode_fast_sync_read(fast, 1) == {1: (0, b"\x01"), 2: (0, b"\x02")}
    assert [r.id for r in port.transact(P.ping(P.BROADCAST_ID))] == [1, 2]
    assert port.transact(P.write(P.BROADCAST_ID, 65, b"\x00")) == []
    assert wheels.left.get("led") == 0 and wheels.right.get("led") == 0


def test_a_fast_sync_read_too_long_for_one_reply_is_ignored() -> None:
    # found by benchmarks/fuzz_all.py: the padded reply overflowed LEN and the bus raised
    port, _, _, _ = make_bus()
    assert port.transact(P.fast_sync_read(0, 40_000, [1, 2])) == []
    assert port.transact(P.fast_sync_read(0, 0xFFFF, [1])) == []
    (fast,) = port.transact(P.fast_sync_read(7, 1, [1, 2]))  # the bus still answers
    assert P.decode_fast_sync_read(fast, 1) == {1: (0, b"\x01"), 2: (0, b"\x02")}


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.binary(max_size=48), max_size=8), st.sampled_from([int(i) for i in P.Instruction])
)
def test_the_bus_never_crashes_on_odd_packets(chunks: list[bytes], inst: int) -> None:
    port, _, _, _ = make_bus()
    for chunk in chunks:
        port.transact(P.encode_packet(P.BROADCAST_ID, inst, chunk))
        port.transact(P.encode_packet(1, inst, chunk))
        port.transact(chunk)
    ids = sorted(m.id for m in port.bus.motors.values())
    assert [r.id for r in port.transact(P.ping(P.BROADCAST_ID))] == ids


# -- motion ------------------------------------------------------------------------------
def test_velocity_mode_drives_both_wheels_forward_and_both_encoders_count_up() -> None:
    port, wheels, robot, clock = make_bus()
    p0 = {
        r.id: int.from_bytes(r.data, "little", signed=True)
        for r in port.transact(P.sync_read(132, 4, [1, 2]))
    }
    # goal given while torque is off: nothing moves
    port.transact(P.sync_write(104, 4, {1: i32(100), 2: i32(100)}))
    clock.now += 1.0
    wheels.update()
    assert robot.pose[0] == robot.pose[1] == 0.0
    port.transact(P.sync_write(64, 1, {1: b"\x01", 2: b"\x01"}))
    clock.now += 2.0
    wheels.update()
    replies = {
        r.id: int.from_bytes(r.data, "little", signed=True)
        for r in port.transact(P.sync_read(132, 4, [1, 2]))
    }
    rate = 100 * 0.229 / 60 * 4096  # ticks/s at 100 units
    assert replies[1] - p0[1] == pytest.approx(2 * rate, abs=1)
    assert replies[2] - p0[2] == pytest.approx(2 * rate, abs=1)  # reverse mode: counts up too
    assert robot.pose[0] == pytest.approx(2 * 100 * 0.229 * 2 * math.pi / 60 * 0.033, rel=1e-9)
    assert abs(robot.pose[2]) < 1e-12
    vel = {
        r.id: int.from_bytes(r.data, "little", signed=True)
        for r in port.transact(P.sync_read(128, 4, [1, 2]))
    }
    assert vel == {1: 100, 2: 100}
    assert one(port, P.read(1, 122, 1)).data == b"\x01"  # moving
    # torque off: the wheels stop at once
    port.transact(P.write(2, 64, b"\x00"))
    x = robot.pose[0]
    clock.now += 1.0
    wheels.update()
    # only the left wheel turned: the robot pivoted about the right wheel, yawing right
    assert robot.pose[2] == pytest.approx(-100 * 0.229 * 2 * math.pi / 60 * 0.033 / 0.160, rel=1e-9)
    assert robot.pose[0] > x


def test_profile_acceleration_ramps_the_speed() -> None:
    port, wheels, _, clock = make_bus()
    port.transact(P.write(1, 108, i32(10)))
    port.transact(P.write(1, 64, b"\x01"))
    port.transact(P.write(1, 104, i32(200)))
    # 10 x 214.577 rev/min² = 35.8 rpm/s = 156 units/s: a quarter second later, ~39 units
    clock.now += 0.25
    wheels.update()
    assert wheels.left.velocity_raw == pytest.approx(10 * 214.577 / 60 / 0.229 * 0.25, rel=1e-6)
    clock.now += 2.0
    wheels.update()
    assert wheels.left.velocity_raw == 200.0


def test_int32_position_wraps_around() -> None:
    port, wheels, robot, clock = make_bus()
    robot.wheel_angle_rad[0] = (2**31 - 10) * 2 * math.pi / 4096
    wheels.update(clock.now, changed=True)
    assert wheels.left.get("present_position") < 0  # wrapped past INT32_MAX
    assert XL430_ITEMS["present_position"].size == 4
