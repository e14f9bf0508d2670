"""Wheel encoders on a CAN bus: a DBC-defined profile with E2E checks, and an asyncio driver.

    driver = CanWheelDriver("socketcand:127.0.0.1:29536:vcan0", on_odometry=print)
    task = asyncio.create_task(driver.run())
    driver.set_velocity(0.1, 0.0)
    ...
    await driver.stop()

See docs/can.md for the frames (drivers/can/tb3_wheels.dbc) and the spec strings.
"""

from drivers.can.assembler import EncoderAssembler, EncoderPair
from drivers.can.bus import BusSpec, open_bus, parse_bus_spec, probe_tcp, run_in_thread
from drivers.can.driver import (
    CanDriverCounters,
    CanRobotStatus,
    CanWheelDriver,
    CanWheelSample,
    GroundTruth,
)
from drivers.can.profile import (
    DEFAULT_DBC,
    CanCodec,
    CanCodecCounters,
    CanFrame,
    CanProfile,
    CanProtocolError,
    ChecksumError,
    CounterError,
    DlcError,
    crc8_j1850,
    physical_limits,
    unwrap_signed,
)

__all__ = [
    "DEFAULT_DBC",
    "BusSpec",
    "CanCodec",
    "CanCodecCounters",
    "CanDriverCounters",
    "CanFrame",
    "CanProfile",
    "CanProtocolError",
    "CanRobotStatus",
    "CanWheelDriver",
    "CanWheelSample",
    "ChecksumError",
    "CounterError",
    "DlcError",
    "EncoderAssembler",
    "EncoderPair",
    "GroundTruth",
    "crc8_j1850",
    "open_bus",
    "parse_bus_spec",
    "physical_limits",
    "probe_tcp",
    "run_in_thread",
    "unwrap_signed",
]
