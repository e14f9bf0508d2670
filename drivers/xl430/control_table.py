"""Control tables of the TurtleBot3 wheel motors: XL430-W250 (Burger), XM430-W210 (Waffle).

docs/protocols/xl430.md §5. Both motors share one layout; the XM430 adds Current Limit
(38) and Goal Current (102), and its address 126 is Present Current where the XL430 has
Present Load. ``XL430_DEFAULTS`` / ``XM430_DEFAULTS`` hold the factory values the e-Manual gives
(an emulator starts from them); items without a documented default are left out (read 0).

Unit conversions (docs/protocols/xl430.md §7): 1 velocity unit = 0.229 rpm; 4096 position
ticks per revolution.
"""

from __future__ import annotations

from drivers.opencr.control_table import VELOCITY_UNIT_RAD_S, VELOCITY_UNIT_RPM, ControlItem

__all__ = [
    "BAUD_RATES",
    "DRIVE_MODE_REVERSE",
    "EEPROM_END",
    "LEFT_ID",
    "OPERATING_MODE_VELOCITY",
    "RIGHT_ID",
    "TICKS_PER_REV",
    "VELOCITY_UNIT_RAD_S",
    "VELOCITY_UNIT_RPM",
    "XL430_DEFAULTS",
    "XL430_ITEMS",
    "XL430_MODEL_NUMBER",
    "XL430_TABLE",
    "XM430_DEFAULTS",
    "XM430_ITEMS",
    "XM430_MODEL_NUMBER",
    "XM430_TABLE",
    "items_for_model",
    "raw_to_rad_s",
    "rad_s_to_raw",
]

XL430_MODEL_NUMBER = 1060  # XL430-W250, 0x0424
XM430_MODEL_NUMBER = 1030  # XM430-W210, 0x0406

# FW-SETUP: how TurtleBot3 configures its wheels.
LEFT_ID = 1
RIGHT_ID = 2
OPERATING_MODE_VELOCITY = 1
DRIVE_MODE_REVERSE = 0x01  # bit 0 inverts direction, Present Position included (xl430.md §4)

TICKS_PER_REV = 4096

# Addresses 0..63 are EEPROM: writable only while Torque Enable is 0 (ERR 7 otherwise).
EEPROM_END = 64

# docs/protocols/xl430.md §3: baud code (address 8) -> bits per second.
BAUD_RATES: dict[int, int] = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}


_i = ControlItem.of


def _table(xm: bool) -> tuple[ControlItem, ...]:
    items = [
        _i("model_number", 0, "u16", "R"),
        _i("model_information", 2, "u32", "R"),
        _i("firmware_version", 6, "u8", "R"),
        _i("id", 7, "u8", "RW"),
        _i("baud_rate", 8, "u8", "RW"),
        _i("return_delay_time", 9, "u8", "RW", "us", 2.0),
        _i("drive_mode", 10, "u8", "RW"),
        _i("operating_mode", 11, "u8", "RW"),
        _i("secondary_id", 12, "u8", "RW"),
        _i("protocol_type", 13, "u8", "RW"),
        _i("homing_offset", 20, "i32", "RW", "tick"),
        _i("moving_threshold", 24, "u32", "RW", "rpm", VELOCITY_UNIT_RPM),
        _i("temperature_limit", 31, "u8", "RW", "degC"),
        _i("max_voltage_limit", 32, "u16", "RW", "V", 0.1),
        _i("min_voltage_limit", 34, "u16", "RW", "V", 0.1),
        _i("pwm_limit", 36, "u16", "RW", "%", 0.113),
    ]
    if xm:
        items.append(_i("current_limit", 38, "u16", "RW", "mA", 2.69))
    items += [
        _i("velocity_limit", 44, "u32", "RW", "rpm", VELOCITY_UNIT_RPM),
        _i("max_position_limit", 48, "u32", "RW", "tick"),
        _i("min_position_limit", 52, "u32", "RW", "tick"),
        _i("startup_configuration", 60, "u8", "RW"),
        _i("shutdown", 63, "u8", "RW"),
        _i("torque_enable", 64, "u8", "RW"),
        _i("led", 65, "u8", "RW"),
        _i("status_return_level", 68, "u8", "RW"),
        _i("registered_instruction", 69, "u8", "R"),
        _i("hardware_error_status", 70, "u8", "R"),
        _i("velocity_i_gain", 76, "u16", "RW"),
        _i("velocity_p_gain", 78, "u16", "RW"),
        _i("position_d_gain", 80, "u16", "RW"),
        _i("position_i_gain", 82, "u16", "RW"),
        _i("position_p_gain", 84, "u16", "RW"),
        _i("feedforward_2nd_gain", 88, "u16", "RW"),
        _i("feedforward_1st_gain", 90, "u16", "RW"),
        _i("bus_watchdog", 98, "i8", "RW", "ms", 20.0),
        _i("goal_pwm", 100, "i16", "RW", "%", 0.113),
    ]
    if xm:
        items.append(_i("goal_current", 102, "i16", "RW", "mA", 2.69))
    items += [
        _i("goal_velocity", 104, "i32", "RW", "rpm", VELOCITY_UNIT_RPM),
        _i("profile_acceleration", 108, "u32", "RW", "rev/min^2", 214.577),
        _i("profile_velocity", 112, "u32", "RW", "rpm", VELOCITY_UNIT_RPM),
        _i("goal_position", 116, "i32", "RW", "tick"),
        _i("realtime_tick", 120, "u16", "R", "ms"),
        _i("moving", 122, "u8", "R"),
        _i("moving_status", 123, "u8", "R"),
        _i("present_pwm", 124, "i16", "R", "%", 0.113),
        _i("present_current", 126, "i16", "R", "mA", 2.69)
        if xm
        else _i("present_load", 126, "i16", "R", "%", 0.1),
        _i("present_velocity", 128, "i32", "R", "rpm", VELOCITY_UNIT_RPM),
        _i("present_position", 132, "i32", "R", "tick"),
        _i("velocity_trajectory", 136, "i32", "R", "rpm", VELOCITY_UNIT_RPM),
        _i("position_trajectory", 140, "i32", "R", "tick"),
        _i("present_input_voltage", 144, "u16", "R", "V", 0.1),
        _i("present_temperature", 146, "u8", "R", "degC"),
        _i("backup_ready", 147, "u8", "R"),
    ]
    # Indirect Address n (2 bytes) maps Indirect Data n (1 byte) onto any address.
    items += [_i(f"indirect_address_{n}", 168 + 2 * (n - 1), "u16", "RW") for n in range(1, 29)]
    items += [_i(f"indirect_data_{n}", 224 + (n - 1), "u8", "RW") for n in range(1, 29)]
    items += [_i(f"indirect_address_{n}", 578 + 2 * (n - 29), "u16", "RW") for n in range(29, 57)]
    items += [_i(f"indirect_data_{n}", 634 + (n - 29), "u8", "RW") for n in range(29, 57)]
    return tuple(items)


XL430_TABLE: tuple[ControlItem, ...] = _table(xm=False)
XL430_ITEMS: dict[str, ControlItem] = {item.name: item for item in XL430_TABLE}
XM430_TABLE: tuple[ControlItem, ...] = _table(xm=True)
XM430_ITEMS: dict[str, ControlItem] = {item.name: item for item in XM430_TABLE}

_COMMON_DEFAULTS: dict[str, int] = {
    "id": 1,
    "baud_rate": 1,  # 57600
    "return_delay_time": 250,  # × 2 µs = 500 µs
    "drive_mode": 0,
    "operating_mode": 3,  # position control
    "secondary_id": 255,
    "protocol_type": 2,
    "moving_threshold": 10,
    "pwm_limit": 885,
    "max_position_limit": 4095,
    "min_position_limit": 0,
    "shutdown": 0x34,
    "torque_enable": 0,
    "status_return_level": 2,
}
XL430_DEFAULTS: dict[str, int] = {
    **_COMMON_DEFAULTS,
    "model_number": XL430_MODEL_NUMBER,
    "temperature_limit": 72,
    "max_voltage_limit": 140,
    "min_voltage_limit": 60,
    "velocity_limit": 265,
    "velocity_i_gain": 1000,
    "velocity_p_gain": 100,
    "position_d_gain": 4000,
    "position_i_gain": 0,
    "position_p_gain": 640,
}
XM430_DEFAULTS: dict[str, int] = {
    **_COMMON_DEFAULTS,
    "model_number": XM430_MODEL_NUMBER,
    "temperature_limit": 80,
    "max_voltage_limit": 160,
    "min_voltage_limit": 95,
    "current_limit": 1193,
    "velocity_limit": 330,
    "velocity_i_gain": 1920,
    "velocity_p_gain": 100,
    "position_d_gain": 0,
    "position_i_gain": 0,
    "position_p_gain": 800,
}


def items_for_model(model_number: int) -> dict[str, ControlItem]:
    """The control table of a motor model number; ValueError for a motor we do not drive."""
    if model_number == XL430_MODEL_NUMBER:
        return XL430_ITEMS
    if model_number == XM430_MODEL_NUMBER:
        return XM430_ITEMS
    raise ValueError(
        f"model number {model_number} is not a TurtleBot3 wheel motor "
        f"(XL430-W250 = {XL430_MODEL_NUMBER}, XM430-W210 = {XM430_MODEL_NUMBER})"
    )


def raw_to_rad_s(raw: int) -> float:
    """Goal/Present Velocity units (0.229 rpm) to rad/s."""
    return raw * VELOCITY_UNIT_RAD_S


def rad_s_to_raw(rad_s: float) -> int:
    """rad/s to velocity units, truncated toward zero as the firmware's int32 cast does."""
    return int(rad_s / VELOCITY_UNIT_RAD_S)
