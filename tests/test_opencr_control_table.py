"""The OpenCR and XL430/XM430 control tables as typed data (docs/protocols/opencr.md §3,
docs/protocols/xl430.md §5)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.opencr.control_table import (
    OPENCR_ITEMS,
    OPENCR_TABLE,
    OPENCR_UNREGISTERED_GAPS,
    READ_BLOCK_LENGTH,
    READ_BLOCK_START,
    ControlItem,
    decode_block,
    encode_block,
    unregistered_gaps,
)
from drivers.xl430.control_table import (
    VELOCITY_UNIT_RAD_S,
    XL430_DEFAULTS,
    XL430_ITEMS,
    XL430_TABLE,
    XM430_DEFAULTS,
    XM430_ITEMS,
    XM430_TABLE,
    items_for_model,
    rad_s_to_raw,
    raw_to_rad_s,
)

# docs/protocols/opencr.md §3, address -> (size, type) for every registered item.
SPEC_OPENCR = {
    0: (2, "u16"), 2: (4, "u32"), 6: (1, "u8"), 7: (1, "u8"), 9: (1, "u8"), 10: (4, "u32"),
    14: (1, "bool"), 15: (1, "bool"), 16: (1, "bool"), 18: (1, "i8"), 19: (1, "u8"),
    20: (1, "bool"), 21: (1, "bool"), 22: (1, "bool"), 23: (1, "bool"),
    26: (1, "bool"), 27: (1, "bool"), 28: (1, "bool"), 29: (1, "bool"),
    30: (2, "u16"), 34: (4, "u32"), 38: (4, "f32"), 42: (4, "u32"), 46: (4, "u32"),
    50: (1, "u8"), 59: (1, "bool"),
    **{a: (4, "f32") for a in range(60, 112, 4)},
    **{a: (4, "i32") for a in range(120, 144, 4)},
    148: (1, "bool"), 149: (1, "bool"),
    **{a: (4, "i32") for a in range(150, 174, 4)},
    174: (4, "u32"), 178: (4, "u32"),
}  # fmt: skip


def test_table_matches_spec_addresses_sizes_types() -> None:
    got = {item.address: (item.size, item.type) for item in OPENCR_TABLE}
    assert got == SPEC_OPENCR
    assert len(OPENCR_ITEMS) == len(OPENCR_TABLE)  # names unique


def test_gaps_are_exactly_the_unregistered_bytes_of_the_spec() -> None:
    assert unregistered_gaps(OPENCR_TABLE, 199) == OPENCR_UNREGISTERED_GAPS


def test_registration_order_starts_with_the_library_items() -> None:
    # Dynamixel2Arduino's Slave registers these before the firmware's own items
    # (docs/protocols/opencr.md §2).
    assert [i.name for i in OPENCR_TABLE[:4]] == [
        "model_number",
        "firmware_version",
        "id",
        "protocol_version",
    ]


def test_named_items_of_the_contract_exist() -> None:
    names = {
        "model_number", "model_information", "firmware_version", "id", "protocol_version", "millis",
        "debug_mode", "connect_ros2", "connect_manipulator", "device_status", "heartbeat",
        "led_1", "led_4", "button_1", "button_2", "bumper_1", "bumper_2", "illumination", "ir",
        "sonar", "battery_voltage", "battery_percentage", "sound", "imu_re_calibration",
        "imu_angular_velocity_z", "imu_linear_acceleration_x", "imu_magnetic_y",
        "imu_orientation_w", "imu_orientation_z", "present_current_left", "present_velocity_right",
        "present_position_left", "present_position_right", "motor_connect", "motor_torque_enable",
        "cmd_velocity_linear_x", "cmd_velocity_angular_z", "profile_acceleration_right",
    }  # fmt: skip
    assert names <= OPENCR_ITEMS.keys()
    assert OPENCR_ITEMS["cmd_velocity_linear_x"].address == 150
    assert OPENCR_ITEMS["cmd_velocity_angular_z"].address == 170
    assert OPENCR_ITEMS["imu_orientation_w"].address == 96
    assert OPENCR_ITEMS["heartbeat"].access == "RW"
    assert OPENCR_ITEMS["present_position_left"].access == "R"


def test_encode_decode_are_little_endian_c_types() -> None:
    assert OPENCR_ITEMS["model_number"].encode(0x5000) == b"\x00\x50"
    assert OPENCR_ITEMS["cmd_velocity_linear_x"].encode(-10) == struct.pack("<i", -10)
    assert OPENCR_ITEMS["device_status"].decode(b"\xff") == -1
    assert OPENCR_ITEMS["button_1"].decode(b"\x02") is True
    assert OPENCR_ITEMS["motor_torque_enable"].encode(True) == b"\x01"
    assert OPENCR_ITEMS["imu_orientation_w"].decode(struct.pack("<f", 1.0)) == 1.0
    assert OPENCR_ITEMS["battery_voltage"].physical(1180) == pytest.approx(11.80)


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("heartbeat", 256),
        ("heartbeat", -1),
        ("cmd_velocity_linear_x", 2**31),
        ("sound", 1.5),
        ("sonar", "x"),
    ],
)
def test_encode_rejects_values_that_do_not_fit(name: str, value: object) -> None:
    with pytest.raises(ValueError):
        OPENCR_ITEMS[name].encode(value)  # type: ignore[arg-type]


def test_decode_rejects_wrong_length() -> None:
    with pytest.raises(ValueError):
        OPENCR_ITEMS["millis"].decode(b"\x00\x01")


def test_item_validates_itself() -> None:
    with pytest.raises(ValueError):
        ControlItem("x", 0, 2, "u8", "R")
    with pytest.raises(ValueError):
        ControlItem("x", 0, 1, "u8", "W")
    with pytest.raises(ValueError):
        ControlItem.of("x", 0, "u64", "R")


def test_block_round_trip_of_the_20hz_read() -> None:
    values = {
        "millis": 123456,
        "heartbeat": 7,
        "device_status": -1,
        "battery_voltage": 1180,
        "imu_orientation_w": 0.5,
        "present_position_left": -5,
        "present_position_right": 2**31 - 1,
        "cmd_velocity_angular_z": -284,
        "profile_acceleration_right": 42,
    }
    block = encode_block(READ_BLOCK_START, READ_BLOCK_LENGTH, values)
    assert len(block) == 172
    decoded = decode_block(READ_BLOCK_START, block)
    for name, value in values.items():
        assert decoded[name] == value
    assert "model_number" not in decoded  # outside 10..181
    assert decoded["sonar"] == 0.0
    # every item from millis to profile_acceleration_right is wholly inside 10..181
    assert len(decoded) == sum(1 for i in OPENCR_TABLE if i.address >= 10 and i.end <= 182)


def test_decode_block_leaves_out_partly_covered_items() -> None:
    decoded = decode_block(12, bytes(8))  # 12..19: millis (10..13) only partly
    assert "millis" not in decoded
    assert set(decoded) == {
        "debug_mode",
        "connect_ros2",
        "connect_manipulator",
        "device_status",
        "heartbeat",
    }


def test_encode_block_rejects_unknown_or_outside_items() -> None:
    with pytest.raises(ValueError):
        encode_block(10, 4, {"nope": 1})
    with pytest.raises(ValueError):
        encode_block(150, 4, {"cmd_velocity_angular_z": 1})


@given(st.integers(0, 198), st.binary(max_size=200))
def test_decode_block_never_fails_on_any_bytes(start: int, data: bytes) -> None:
    decoded = decode_block(start, data)
    for name in decoded:
        item = OPENCR_ITEMS[name]
        assert start <= item.address and item.end <= start + len(data)
        value = decoded[name]
        assert isinstance(value, bool | int | float)
        if isinstance(value, float) and item.type != "f32":
            pytest.fail("integer item decoded to float")


# ---- XL430 / XM430 (docs/protocols/xl430.md §5) -----------------------------------------


def test_motor_tables_key_addresses() -> None:
    for items in (XL430_ITEMS, XM430_ITEMS):
        assert (items["torque_enable"].address, items["torque_enable"].size) == (64, 1)
        assert (items["goal_velocity"].address, items["goal_velocity"].type) == (104, "i32")
        assert (items["present_velocity"].address, items["present_velocity"].type) == (128, "i32")
        assert (items["present_position"].address, items["present_position"].type) == (132, "i32")
        assert (items["drive_mode"].address, items["operating_mode"].address) == (10, 11)
        assert items["velocity_limit"].address == 44
    assert "present_load" in XL430_ITEMS and "present_current" not in XL430_ITEMS
    assert XM430_ITEMS["present_current"].address == 126
    assert "current_limit" in XM430_ITEMS and "current_limit" not in XL430_ITEMS


def test_motor_tables_do_not_overlap() -> None:
    for table in (XL430_TABLE, XM430_TABLE):
        spans = sorted((i.address, i.end) for i in table)
        for (_, end), (start, _) in zip(spans, spans[1:], strict=False):
            assert end <= start


def test_motor_defaults_from_the_spec() -> None:
    assert XL430_DEFAULTS["model_number"] == 1060 and XM430_DEFAULTS["model_number"] == 1030
    assert XL430_DEFAULTS["velocity_limit"] == 265 and XM430_DEFAULTS["velocity_limit"] == 330
    assert XL430_DEFAULTS["baud_rate"] == 1 and XL430_DEFAULTS["operating_mode"] == 3
    for name, value in XM430_DEFAULTS.items():
        XM430_ITEMS[name].encode(value)  # every default fits its item


def test_items_for_model() -> None:
    assert items_for_model(1060) is XL430_ITEMS
    assert items_for_model(1030) is XM430_ITEMS
    with pytest.raises(ValueError, match="not a TurtleBot3 wheel motor"):
        items_for_model(1020)


def test_velocity_units() -> None:
    unit = VELOCITY_UNIT_RAD_S
    assert unit == pytest.approx(0.229 * 2 * math.pi / 60)
    assert raw_to_rad_s(100) == pytest.approx(2.398, abs=1e-3)
    assert rad_s_to_raw(raw_to_rad_s(100) + 1e-6) == 100
    assert rad_s_to_raw(-raw_to_rad_s(100) - 1e-6) == -100  # toward zero
    # firmware factor (docs/protocols/opencr.md §5): 1 m/s at r = 0.033 -> 1263.63 units
    assert 1 / 0.033 / unit == pytest.approx(1263.632956882, rel=1e-4)
