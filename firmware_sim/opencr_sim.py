"""The OpenCR board running the TurtleBot3 ROS 2 firmware, byte for byte on a PTY.

What the host sees (docs/protocols/opencr.md): DYNAMIXEL ID 200, model 0x5000, firmware 5, the
Dynamixel2Arduino slave rules (firmware_sim.dxl_slave) over the §3 control table, and
the firmware's reactions (§5, §6; bare §N are sections of docs/protocols/opencr.md):

- write callbacks: cmd_vel linear x (150) and angular z (170) are clamped to the model's
  firmware limits; torque (149) is sync-written to motor address 64; profile acceleration
  (174, 178) to motor address 108; a sound (50) is recorded as played; IMU recalibration
  (59) runs and reads back 0; a write to model information (2) is refused with ERR 7;
- the heartbeat watchdog: a change of the byte at 19 (or debug_mode = 1) marks the ROS
  link connected (15); 500 ms without a change marks it down and zeroes the cmd_vel
  contribution (the registers keep what was written);
- every 20 ms: (v, w) -> left/right wheel speed v ∓ w·sep/2 -> Goal Velocity
  × 1263.632956882, clamped to ±337, truncated to int -> one Sync Write to address 104 of
  the two emulated motors, over an internal Protocol 2.0 bus (firmware_sim.xl430_sim);
  then the motors' position, velocity and current are sync-read back into 120..143 and the
  rest of the table is refreshed: millis, IMU, battery, torque state.

Emulation choices (documented in docs/firmware_sim.md): the IMU is exact (no noise) and
its yaw starts at 0 at power-up, as a real IMU's fused heading does; the battery is a 3S
pack starting at 12.0 V and draining slowly; buttons, bumpers and analog inputs read 0;
the goal velocity is sync-written only when it changes, so a client on the direct motor
link can drive the same motors while the OpenCR sits idle.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from drivers.dynamixel.protocol import Instruction, Packet, ping, sync_read, sync_write
from drivers.opencr.control_table import (
    OPENCR_FIRMWARE_VERSION,
    OPENCR_ID,
    OPENCR_ITEMS,
    OPENCR_MODEL_NUMBER,
    OPENCR_TABLE,
    ItemValue,
)
from drivers.tb3_models import TB3Model, model_by_name
from drivers.xl430.control_table import LEFT_ID, RIGHT_ID
from firmware_sim.dxl_slave import ERR_ACCESS, DxlSlave, FaultSpec, Periodic, ReplyFaults, SlaveItem
from firmware_sim.pty import PtyDevice
from firmware_sim.robot import SimRobot
from firmware_sim.xl430_sim import MotorBus, MotorBusPort, WheelMotors

__all__ = [
    "CONTROL_PERIOD_S",
    "GOAL_VELOCITY_LIMIT",
    "HEARTBEAT_TIMEOUT_S",
    "VELOCITY_CONSTANT",
    "Battery",
    "OpenCRSim",
    "wheel_goal_velocities",
]

CONTROL_PERIOD_S = 0.020  # FW INTERVAL_MS_TO_CONTROL_MOTOR / ..._UPDATE_CONTROL_ITEM: 20 ms
HEARTBEAT_TIMEOUT_S = 0.500  # FW HEARTBEAT_TIMEOUT_MS
VELOCITY_CONSTANT = 1263.632956882  # FW: m/s of wheel rim -> 0.229 rpm units (§5)
GOAL_VELOCITY_LIMIT = 337  # FW LIMIT_X_MAX_VELOCITY
_WHEELS = (LEFT_ID, RIGHT_ID)
_GRAVITY = 9.80665
# Earth's field in tesla (the firmware's magnetic unit is presumably tesla, §8), world
# frame x east, y north, z up: 20 µT horizontal pointing north, 45 µT downward.
_MAG_NORTH_T, _MAG_DOWN_T = 20e-6, 45e-6


@dataclass(frozen=True, slots=True)
class Battery:
    """A slowly draining 3S Li-Po: ``start_v`` at power-up, ``drain_v_per_h`` volts an hour."""

    start_v: float = 12.0
    drain_v_per_h: float = 0.3
    floor_v: float = 10.0

    def voltage(self, elapsed_s: float) -> float:
        return max(self.floor_v, self.start_v - self.drain_v_per_h * elapsed_s / 3600.0)

    @staticmethod
    def percentage(voltage: float) -> float:
        """FW: 10.5 V -> 0 %, 12.3 V -> 100 %, linearly (§3)."""
        return (voltage - 10.5) / (12.3 - 10.5) * 100.0


def wheel_goal_velocities(v: float, w: float, separation_m: float) -> tuple[int, int]:
    """The firmware's 20 ms step: body (v, w) -> left/right Goal Velocity (0.229 rpm units)."""
    wheels = (v - w * separation_m / 2, v + w * separation_m / 2)
    # C: (int32_t)constrain(speed * VELOCITY_CONSTANT_VALUE, -337, 337), i.e. truncation.
    return tuple(  # type: ignore[return-value]
        int(max(-GOAL_VELOCITY_LIMIT, min(GOAL_VELOCITY_LIMIT, s * VELOCITY_CONSTANT)))
        for s in wheels
    )


class OpenCRSim:
    """The OpenCR of one emulated robot (module docstring). ``link_path=None``: no PTY.

    ``motors`` are the robot's wheel motors (shared with a direct motor link); by default
    the board gets its own pair on ``robot``. ``start()``/``close()`` must be called from
    the running event loop; :meth:`feed` and :meth:`step` are the sans-I/O core.
    """

    def __init__(
        self,
        robot: SimRobot,
        link_path: str | Path | None = None,
        model: TB3Model | str | None = None,
        *,
        motors: WheelMotors | None = None,
        faults: FaultSpec | None = None,
        seed: int = 0,
        battery: Battery | None = None,
        period_s: float = CONTROL_PERIOD_S,
        heartbeat_timeout_s: float = HEARTBEAT_TIMEOUT_S,
    ) -> None:
        self.robot = robot
        self.model = model_by_name(model) if isinstance(model, str) else model or robot.model
        self.clock: Callable[[], float] = robot.clock
        self.battery = battery or Battery()
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.boot_time = self.clock()
        self.slave = DxlSlave(
            OPENCR_ID, OPENCR_MODEL_NUMBER, OPENCR_FIRMWARE_VERSION, on_write=self._on_write
        )
        for item in OPENCR_TABLE:
            if item.name not in self.slave.table:
                self.slave.table.add(item.name, item.address, item.size)
        self.motors = motors or WheelMotors(robot, seed=seed)
        self.motors.supply_voltage = self.battery_voltage
        self.port = MotorBusPort(MotorBus(self.motors))
        self.faults = ReplyFaults(faults, seed)
        self.device = PtyDevice(link_path, self._on_data) if link_path is not None else None
        self.ticker = Periodic(period_s, self.step)
        # Firmware state behind the table.
        self.cmd_velocity = (0.0, 0.0)  # the cmd_vel contribution (v m/s, w rad/s)
        self.goal_velocity: tuple[int, int] | None = None  # last sync-written, motor units
        self.ros2_connected = False
        self._pre_state = False
        self._pre_time = self.boot_time
        self._pre_heartbeat = 0
        self._last_v = 0.0
        self._imu_t = self.boot_time
        # the last sounds a client asked for (bounded: a client may write the item forever)
        self.sounds: deque[int] = deque(maxlen=64)
        self.imu_calibrations = 0
        self._yaw0 = robot.pose[2]
        self._boot()

    # -- typed table access ------------------------------------------------------------------
    def get(self, name: str) -> ItemValue:
        return OPENCR_ITEMS[name].decode(self.slave.table.get(name))

    def set(self, name: str, value: ItemValue) -> None:
        self.slave.table.set(name, OPENCR_ITEMS[name].encode(value))

    def battery_voltage(self) -> float:
        return self.battery.voltage(self.clock() - self.boot_time)

    @property
    def link_path(self) -> Path | None:
        return self.device.link_path if self.device is not None else None

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        """Open the PTY (if any) and start the 20 ms firmware loop."""
        if self.device is not None:
            self.device.open()
        self.ticker.start()

    def close(self) -> None:
        self.ticker.stop()
        if self.device is not None:
            self.device.close()

    async def __aenter__(self) -> OpenCRSim:
        self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def unplug(self) -> None:
        """USB cable out: the link vanishes; the board runs on (its heartbeat times out)."""
        if self.device is not None:
            self.device.unplug()
        self.slave.stream.reset()

    def plug(self) -> None:
        if self.device is not None:
            self.device.plug()

    # -- host side ---------------------------------------------------------------------------
    def feed(self, data: bytes, now: float | None = None) -> bytes:
        """Received bytes -> the bytes the board puts on the wire in reply (faults applied)."""
        replies = self.slave.feed(data)
        self._update_connection(self.clock() if now is None else now)
        return self.faults.apply(replies)

    def _on_data(self, data: bytes) -> None:
        out = self.feed(data)
        if out and self.device is not None:
            self.device.write(out)

    def _on_write(self, item: SlaveItem, old: bytes) -> int:
        """The firmware's write callback (§5), once per item a Write updated."""
        name = item.name
        if name == "model_information":
            return ERR_ACCESS
        value = self.get(name)
        v, w = self.cmd_velocity
        if name == "cmd_velocity_linear_x":
            lim = self.model.firmware_max_linear_m_s
            self.cmd_velocity = (max(-lim, min(lim, int(value) * 0.01)), w)
        elif name == "cmd_velocity_angular_z":
            lim = self.model.firmware_max_angular_rad_s
            self.cmd_velocity = (v, max(-lim, min(lim, int(value) * 0.01)))
        elif name == "motor_torque_enable":
            self._motor_write(64, 1, {id: bytes((int(value),)) for id in _WHEELS})
        elif name in ("profile_acceleration_left", "profile_acceleration_right"):
            accel = (
                self.slave.table.get("profile_acceleration_left"),
                self.slave.table.get("profile_acceleration_right"),
            )
            self._motor_write(108, 4, dict(zip(_WHEELS, accel, strict=True)))
        elif name == "sound":
            self.sounds.append(int(value))
        elif name == "imu_re_calibration" and value:
            # The firmware calibrates the gyro inside the callback, then clears the flag. The
            # emulated gyro has no bias to learn, so only the count and the reset remain.
            self.imu_calibrations += 1
            self.set("imu_re_calibration", False)
        return 0

    def _update_connection(self, now: float) -> None:
        """FW update_connection_state_with_ros2_node (§6)."""
        if self._pre_state != self.ros2_connected:
            self._pre_state = (
                self.ros2_connected
            )  # the first run after a change only restarts the timer
            self._pre_time = now
            return
        heartbeat = self.slave.table.get("heartbeat")[0]
        if heartbeat != self._pre_heartbeat or self.get("debug_mode"):
            self._pre_time = now
            self._pre_heartbeat = heartbeat
            self.ros2_connected = True
        elif now - self._pre_time >= self.heartbeat_timeout_s:
            self._pre_time = now
            self.ros2_connected = False

    # -- the motor side ----------------------------------------------------------------------
    def _motor_write(
        self, address: int, length: int, data: dict[int, bytes], now: float | None = None
    ) -> None:
        self.port.transact(sync_write(address, length, data), now)

    def _motor_read(self, address: int, length: int, now: float | None = None) -> dict[int, bytes]:
        replies = self.port.transact(sync_read(address, length, _WHEELS), now)
        return {
            p.id: p.data for p in replies if p.is_status and p.error == 0 and len(p.data) == length
        }

    def _boot(self) -> None:
        """FW begin(): ping both motors; if both answer, device running and torque on."""
        answered = {p.id for id in _WHEELS for p in self.port.transact(ping(id)) if _is_ok(p)}
        connected = answered == set(_WHEELS)
        self.set("model_information", self.model.model_information)
        self.set("motor_connect", connected)
        self.set("device_status", 0 if connected else -1)
        if connected:
            self._motor_write(64, 1, {id: b"\x01" for id in _WHEELS})
        self._refresh(self.boot_time)

    def step(self, now: float | None = None) -> None:
        """One 20 ms pass of the firmware loop: watchdog, motor control, table refresh."""
        now = self.clock() if now is None else now
        self._update_connection(now)
        if not self.ros2_connected:
            self.cmd_velocity = (0.0, 0.0)
        goal = wheel_goal_velocities(*self.cmd_velocity, self.model.wheel_separation_m)
        if goal != self.goal_velocity:
            data = {
                id: g.to_bytes(4, "little", signed=True)
                for id, g in zip(_WHEELS, goal, strict=True)
            }
            self._motor_write(104, 4, data, now)
            self.goal_velocity = goal
        self._refresh(now)

    def _refresh(self, now: float) -> None:
        # present current (126, 2 bytes), velocity (128, 4) and position (132, 4) in one Sync
        # Read of 126..135: the same values as three reads at this instant, half the cost
        present = self._motor_read(126, 10, now)
        torque = self._motor_read(64, 1, now)
        for side, id in (("left", LEFT_ID), ("right", RIGHT_ID)):
            if id in present:
                data = present[id]
                self.set(
                    f"present_position_{side}", int.from_bytes(data[6:10], "little", signed=True)
                )
                self.set(
                    f"present_velocity_{side}", int.from_bytes(data[2:6], "little", signed=True)
                )
                # the motor's int16, sign-extended (§3)
                self.set(
                    f"present_current_{side}", int.from_bytes(data[0:2], "little", signed=True)
                )
        self.set("motor_torque_enable", all(torque.get(id) == b"\x01" for id in _WHEELS))
        self.set("millis", int((now - self.boot_time) * 1000) & 0xFFFFFFFF)
        self.set("connect_ros2", self.ros2_connected)
        for n in range(1, 5):
            self.set(f"led_{n}", False)  # FW: digitalRead of the LED pins every 20 ms
        voltage = self.battery_voltage()
        self.set("battery_voltage", int(voltage * 100))
        if voltage >= 10.5:  # FW updates the percentage only above the empty mark
            self.set("battery_percentage", int(Battery.percentage(voltage) * 100))
        self._refresh_imu(now)

    def _refresh_imu(self, now: float) -> None:
        v, w = self.robot.body_velocity
        dt, self._imu_t = now - self._imu_t, now
        ax = (v - self._last_v) / dt if dt > 1e-6 else 0.0
        self._last_v = v
        yaw_world = self.robot.pose[2]
        yaw = yaw_world - self._yaw0  # the fused heading starts at 0 at power-up
        values = {
            "imu_angular_velocity_x": 0.0,
            "imu_angular_velocity_y": 0.0,
            "imu_angular_velocity_z": w,
            "imu_linear_acceleration_x": ax,
            "imu_linear_acceleration_y": v * w,  # centripetal
            "imu_linear_acceleration_z": _GRAVITY,
            "imu_magnetic_x": _MAG_NORTH_T * math.sin(yaw_world),
            "imu_magnetic_y": _MAG_NORTH_T * math.cos(yaw_world),
            "imu_magnetic_z": -_MAG_DOWN_T,
            "imu_orientation_w": math.cos(yaw / 2),
            "imu_orientation_x": 0.0,
            "imu_orientation_y": 0.0,
            "imu_orientation_z": math.sin(yaw / 2),
        }
        for name, value in values.items():
            self.set(name, value)


def _is_ok(packet: Packet) -> bool:
    return packet.is_status and packet.error == 0 and packet.instruction == Instruction.STATUS
