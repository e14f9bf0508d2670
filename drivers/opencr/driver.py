"""Asyncio driver of the OpenCR board with the TurtleBot3 ROS 2 firmware.

It does what turtlebot3_node does on the wire (docs/protocols/opencr.md §4; every §N in
this module is a section of that page), all unicast to ID 200:

- connection check: one Read of 0..9 (model number, model information, firmware version)
  → :class:`WrongDeviceError` unless 0x5000, :class:`FirmwareMismatchError` unless 5;
- every 50 ms (20 Hz): Read 10..181 (172 bytes) → one :class:`OpenCRSample` with
  encoders, wheel odometry, IMU, battery, buttons, bumpers, torque;
- every 100 ms (10 Hz): Write heartbeat counter at 19 (the firmware zeroes cmd_vel after
  500 ms without it, §6);
- cmd_vel: Write 150 (``cmd_velocity_linear_x`` .. ``cmd_velocity_angular_z``), 24 bytes = int32 × 6 [int(v·100), 0, 0, 0, 0, int(w·100)],
  truncated toward zero, whenever the commanded value (clamped, 0.5 s deadman) changes, and
  again after every heartbeat: the firmware ignores cmd_vel while its ROS link is down (before
  the first heartbeat change, and after any 500 ms gap), so a steady command must be repeated,
  as turtlebot3_node repeats it with every cmd_vel message;
- services: torque (149), sound (50), IMU recalibration (59).

Every address comes from the control table (drivers/opencr/control_table.py, OPENCR_ITEMS).
A failed read keeps the last sample (as the node keeps its cache); a port that disappears
or a board that stops answering makes it reconnect with backoff, and a board whose samples
stop is reported as stalled (drivers/wheels/supervised.py). The driver is *ready* for
velocity commands once the board reports ``connect_ros2``: before that the firmware ignores
them.
"""

from __future__ import annotations

import asyncio
import math
import struct
from collections import deque
from dataclasses import dataclass
from typing import Any, Unpack

from drivers.clock import DeviceClock, unwrap_counter
from drivers.dynamixel.errors import DynamixelError, ProtocolError
from drivers.health import percentiles
from drivers.odometry import unwrap_int32
from drivers.opencr.control_table import (
    OPENCR_FIRMWARE_VERSION,
    OPENCR_ID,
    OPENCR_ITEMS,
    OPENCR_MODEL_NUMBER,
    READ_BLOCK_LENGTH,
    READ_BLOCK_START,
    VELOCITY_UNIT_RAD_S,
    ItemValue,
    decode_block,
)
from drivers.samples import EncoderSample, OdometrySample
from drivers.tb3_models import model_by_information
from drivers.wheels.dynamixel import DynamixelClientAPI, DynamixelOptions, DynamixelWheelSource
from drivers.wheels.supervised import next_deadline

__all__ = [
    "BatterySample",
    "FirmwareMismatchError",
    "ImuSample",
    "NotConnectedError",
    "OpenCRDriver",
    "OpenCRError",
    "OpenCRSample",
    "WrongDeviceError",
    "encode_cmd_vel",
    "quaternion_yaw",
]

READ_PERIOD_S = 0.05  # turtlebot3_node: control table read every 50 ms (§4)
HEARTBEAT_PERIOD_S = 0.1  # turtlebot3_node: heartbeat every 100 ms (§4)
_NOT_TB3_ROS2 = "this is not an OpenCR with the TurtleBot3 ROS 2 firmware"
IDENTITY_START = OPENCR_ITEMS["model_number"].address  # 0..9: model, model info, firmware
IDENTITY_LENGTH = READ_BLOCK_START - IDENTITY_START
HEARTBEAT = OPENCR_ITEMS["heartbeat"]
CMD_VEL_START = OPENCR_ITEMS["cmd_velocity_linear_x"].address
CMD_VEL_LENGTH = OPENCR_ITEMS["cmd_velocity_angular_z"].end - CMD_VEL_START  # 6 × i32

Vec3 = tuple[float, float, float]


class OpenCRError(DynamixelError):
    """Root of the OpenCR driver's own errors."""


class WrongDeviceError(OpenCRError):
    """The device on the port is not a TurtleBot3 OpenCR (fatal: retrying cannot help)."""


class FirmwareMismatchError(OpenCRError):
    """An OpenCR, but not running the TurtleBot3 ROS 2 firmware version 5 (fatal)."""


class NotConnectedError(OpenCRError):
    """A service call (torque, sound, ...) while no session is up."""


@dataclass(frozen=True, slots=True)
class ImuSample:
    """OpenCR IMU (control table 60..111): rad/s, m/s², raw magnetic, quaternion w,x,y,z."""

    stamp: float
    angular_velocity: Vec3
    linear_acceleration: Vec3
    magnetic: Vec3  # ADC × 15e-8, unit UNCONFIRMED (docs/protocols/opencr.md §8)
    orientation: tuple[float, float, float, float]  # w, x, y, z

    @property
    def yaw(self) -> float:
        return quaternion_yaw(*self.orientation)


@dataclass(frozen=True, slots=True)
class BatterySample:
    stamp: float
    voltage_v: float
    percentage: float  # 0..100

    @property
    def present(self) -> bool:
        return self.voltage_v > 7.0  # turtlebot3_node's battery "present" test (§7)


@dataclass(frozen=True, slots=True)
class OpenCRSample:
    """One 20 Hz read of the OpenCR table, stamped with the board's own time of the values
    (its ``millis`` item, mapped to host time by drivers/clock.py; docs/clock.md)."""

    stamp: float
    encoders: EncoderSample
    odometry: OdometrySample
    imu: ImuSample
    battery: BatterySample
    buttons: tuple[bool, bool]
    bumpers: tuple[bool, bool]
    torque_enabled: bool
    millis: int
    ros2_connected: bool
    device_status: int = 0  # 0 running, -1 motors not connected
    present_current: tuple[int, int] = (0, 0)  # XM430 2.69 mA units / XL430 load 0.1 %


def quaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    """Yaw (rad) of a unit quaternion, as tf2's getRPY gives it."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def encode_cmd_vel(v: float, w: float) -> bytes:
    """The 24 bytes written at ``cmd_velocity_linear_x`` (150): linear x, y, z, angular x, y,
    z as int32 in 0.01 units, truncated toward zero: int(v·100), 0, 0, 0, 0, int(w·100)."""
    data = struct.pack("<6i", int(v * 100), 0, 0, 0, 0, int(w * 100))
    assert len(data) == CMD_VEL_LENGTH
    return data


class OpenCRDriver(DynamixelWheelSource[OpenCRSample]):
    """The OpenCR as a wheel source: samples and odometry out, velocity commands in."""

    fatal_errors = (WrongDeviceError, FirmwareMismatchError)

    def __init__(
        self,
        path: str,
        *,
        use_imu: bool = False,
        read_period_s: float = READ_PERIOD_S,
        heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
        **options: Unpack[DynamixelOptions[OpenCRSample]],
    ) -> None:
        super().__init__(path, **options)
        self.use_imu = use_imu
        self._read_period_s = read_period_s
        self._heartbeat_period_s = heartbeat_period_s
        self._heartbeat = 0
        self._sent_cmd: bytes | None = None
        self._raw_ticks: tuple[int, int] | None = None
        self._ticks = (0, 0)
        self._millis: int | None = None
        self.device_clock = DeviceClock()  # the board's millis → host time
        self._device_ms: int | None = None  # millis, unwrapped at 2^32
        self.firmware_version: int | None = None
        self.read_latencies_s: deque[float] = deque(maxlen=2000)
        self.heartbeats = 0
        self.cmd_vel_writes = 0

    # -- commands ---------------------------------------------------------------------------
    def _client_or_raise(self) -> DynamixelClientAPI:
        if self._client is None or not self.connected:
            raise NotConnectedError(f"{self.path}: OpenCR not connected ({self._last_error})")
        return self._client

    async def _write_item(self, name: str, value: ItemValue) -> None:
        item = OPENCR_ITEMS[name]
        await self._client_or_raise().write(OPENCR_ID, item.address, item.encode(value))

    async def set_torque(self, on: bool) -> None:
        """Wheel motor torque on/off (address 149; the firmware sync-writes motor address 64)."""
        await self._write_item("motor_torque_enable", bool(on))

    async def play_sound(self, n: int) -> None:
        """Play melody n: 0 off, 1 on, 2 low battery, 3 error, 4 button 1, 5 button 2 (§3)."""
        if not 0 <= n <= 5:
            raise ValueError(f"sound must be 0..5, got {n}")
        await self._write_item("sound", n)

    async def recalibrate_imu(self) -> None:
        """Start gyro calibration (address 59 = 1); the node then waits 5 s, keep still."""
        await self._write_item("imu_re_calibration", True)

    # -- session ----------------------------------------------------------------------------
    def _ready(self) -> bool:
        # the firmware obeys cmd_vel only while it sees our heartbeat (connect_ros2)
        return self.latest is not None and self.latest.ros2_connected

    async def _connected(self, client: DynamixelClientAPI) -> None:
        data = await client.read(OPENCR_ID, IDENTITY_START, IDENTITY_LENGTH)
        if len(data) != IDENTITY_LENGTH:
            raise ProtocolError(
                f"identity read returned {len(data)} bytes, expected {IDENTITY_LENGTH}"
            )
        ident = decode_block(IDENTITY_START, data)
        model_number = int(ident["model_number"])
        firmware = int(ident["firmware_version"])
        if model_number != OPENCR_MODEL_NUMBER:
            raise WrongDeviceError(
                f"{self.path}: ID {OPENCR_ID} reports model number 0x{model_number:04X}, "
                f"expected 0x{OPENCR_MODEL_NUMBER:04X}: {_NOT_TB3_ROS2}"
            )
        if firmware != OPENCR_FIRMWARE_VERSION:
            hint = " (version 4 is the older ROS 1 noetic firmware)" if firmware == 4 else ""
            raise FirmwareMismatchError(
                f"{self.path}: OpenCR firmware version {firmware}{hint}, expected "
                f"{OPENCR_FIRMWARE_VERSION}: {_NOT_TB3_ROS2}; flash the TurtleBot3 ROS 2 firmware"
            )
        self.firmware_version = firmware
        if not self._model_override:
            info = int(ident["model_information"])
            try:
                self.model = model_by_information(info)
            except ValueError as exc:
                raise WrongDeviceError(f"{self.path}: {exc}; pass the model explicitly") from exc
        self._model_known(use_imu=self.use_imu)
        self._sent_cmd = None  # the board may have restarted: send the command afresh

    async def _session(self, client: DynamixelClientAPI) -> None:
        loop = asyncio.get_running_loop()
        next_read = next_beat = loop.time()
        while not self._stopping.is_set():
            self._clear_wake()
            now = loop.time()
            if now >= next_beat:
                await self._send_heartbeat(client)
                next_beat = next_deadline(next_beat, self._heartbeat_period_s, now)
                self._sent_cmd = None  # repeat the command after each heartbeat (docstring)
            await self._send_velocity(client)
            if loop.time() >= next_read:
                await self._read_cycle(client)
                next_read = next_deadline(next_read, self._read_period_s, now)
            self._watch()
            await self._wait(min(next_read, next_beat) - loop.time())

    async def _on_stop(self, client: DynamixelClientAPI) -> None:
        self._command.stop()
        await client.write(OPENCR_ID, CMD_VEL_START, encode_cmd_vel(0.0, 0.0))

    async def _send_heartbeat(self, client: DynamixelClientAPI) -> None:
        # §4 step 5: a uint8 counter that starts at 0 and wraps; any change feeds the watchdog.
        beat = HEARTBEAT.encode(self._heartbeat)
        ok, _ = await self._call(client.write(OPENCR_ID, HEARTBEAT.address, beat))
        self._heartbeat = (self._heartbeat + 1) & 0xFF
        self.heartbeats += ok

    async def _send_velocity(self, client: DynamixelClientAPI) -> None:
        # the command is clamped to the model's limits when read (drivers/velocity.py)
        payload = encode_cmd_vel(*self._command.current())
        if payload == self._sent_cmd:
            return
        ok, _ = await self._call(client.write(OPENCR_ID, CMD_VEL_START, payload))
        # On failure the command goes out again on the next pass of the cycle.
        self._sent_cmd = payload if ok else None
        self.cmd_vel_writes += ok

    async def _read_cycle(self, client: DynamixelClientAPI) -> None:
        started = asyncio.get_running_loop().time()
        ok, data = await self._call(client.read(OPENCR_ID, READ_BLOCK_START, READ_BLOCK_LENGTH))
        if not ok or data is None:
            return
        arrival = self._clock()  # when we got round to the reply; the board's time says more
        self.read_latencies_s.append(asyncio.get_running_loop().time() - started)
        if len(data) != READ_BLOCK_LENGTH:
            self.counters.protocol_errors += 1
            self._note_error(ProtocolError(f"read returned {len(data)} bytes"))
            return
        table = decode_block(READ_BLOCK_START, data)
        stamp = self._device_stamp(int(table["millis"]), arrival)
        self._publish(self._make_sample(stamp, table))

    def _device_stamp(self, millis: int, arrival: float) -> float:
        """Host time of the board's ``millis`` (the firmware refreshes the table's encoder and
        IMU values with it): a read that waited on a busy host keeps the values' own time."""
        step = None if self._device_ms is None else unwrap_counter(self._device_ms, millis, 1 << 32)
        # a reboot (millis went back) restarts the count; the filter then resets itself
        self._device_ms = (
            millis if step is None or self._device_ms is None else self._device_ms + step
        )
        return self.device_clock.observe(self._device_ms / 1000.0, arrival)

    def _encoder_ticks(self, raw: tuple[int, int], millis: int) -> tuple[int, int]:
        """Cumulative ticks: int32 wrap-around unwrapped; a board reboot does not jump."""
        rebooted = self._millis is not None and millis < self._millis
        self._millis = millis
        if self._raw_ticks is not None and not rebooted:
            self._ticks = (
                self._ticks[0] + unwrap_int32(self._raw_ticks[0], raw[0]) - self._raw_ticks[0],
                self._ticks[1] + unwrap_int32(self._raw_ticks[1], raw[1]) - self._raw_ticks[1],
            )
        elif self._raw_ticks is None:
            self._ticks = raw
        self._raw_ticks = raw
        return self._ticks

    def _make_sample(self, stamp: float, t: dict[str, ItemValue]) -> OpenCRSample:
        assert self._odometry is not None
        millis = int(t["millis"])
        if self._millis is not None and millis < self._millis:
            # a reboot: the IMU's fused heading restarts at 0 with the board; without this the
            # odometry (with --use-imu) would turn by the heading the robot had reached
            self._odometry.rebase_imu()
        left, right = self._encoder_ticks(
            (int(t["present_position_left"]), int(t["present_position_right"])), millis
        )
        encoders = EncoderSample(
            stamp,
            left,
            right,
            int(t["present_velocity_left"]) * VELOCITY_UNIT_RAD_S,
            int(t["present_velocity_right"]) * VELOCITY_UNIT_RAD_S,
        )
        imu = ImuSample(
            stamp,
            _vec3(t, "imu_angular_velocity"),
            _vec3(t, "imu_linear_acceleration"),
            _vec3(t, "imu_magnetic"),
            (
                float(t["imu_orientation_w"]),
                float(t["imu_orientation_x"]),
                float(t["imu_orientation_y"]),
                float(t["imu_orientation_z"]),
            ),
        )
        imu_yaw = imu.yaw if self.use_imu and math.isfinite(imu.yaw) else None
        odometry = self._odometry.update(encoders, imu_yaw)
        battery = BatterySample(
            stamp,
            OPENCR_ITEMS["battery_voltage"].physical(t["battery_voltage"]),
            OPENCR_ITEMS["battery_percentage"].physical(t["battery_percentage"]),
        )
        return OpenCRSample(
            stamp=stamp,
            encoders=encoders,
            odometry=odometry,
            imu=imu,
            battery=battery,
            buttons=(bool(t["button_1"]), bool(t["button_2"])),
            bumpers=(bool(t["bumper_1"]), bool(t["bumper_2"])),
            torque_enabled=bool(t["motor_torque_enable"]),
            millis=millis,
            ros2_connected=bool(t["connect_ros2"]),
            device_status=int(t["device_status"]),
            present_current=(int(t["present_current_left"]), int(t["present_current_right"])),
        )

    def _status_extra(self) -> dict[str, Any]:
        return {
            "firmware_version": self.firmware_version,
            "use_imu": self.use_imu,
            "ros2_connected": self.latest.ros2_connected if self.latest else False,
            "heartbeats": self.heartbeats,
            "cmd_vel_writes": self.cmd_vel_writes,
            "read_rtt_ms": percentiles(list(self.read_latencies_s)[-200:], scale=1000),
            "device_clock": self.device_clock.status(),
        }


def _vec3(t: dict[str, ItemValue], group: str) -> Vec3:
    return (float(t[f"{group}_x"]), float(t[f"{group}_y"]), float(t[f"{group}_z"]))
