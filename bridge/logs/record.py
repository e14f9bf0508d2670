"""Recording what the bridge sees: ROS 2 messages in a rosbag2 (MCAP), and raw device bytes.

:class:`Recorder` writes scans (``/scan`` sensor_msgs/LaserScan), odometry (``/odom``
nav_msgs/Odometry), IMU (``/imu`` sensor_msgs/Imu), poses (``/amcl_pose``
geometry_msgs/PoseWithCovarianceStamped) and the laser mounting (``/tf_static``) as ROS 2 CDR
(docs/protocols/zenoh-ros2.md §3, the same encoders as the bridge's ROS 2 output) into a
rosbag2 directory with one MCAP file, so that ``tb3-bridge replay``, ``ros2 bag play`` and
Foxglove read it. Each
message is logged at its own stamp (the time the data describes), not at its arrival.

:class:`ServiceRecording` also keeps the raw device bytes (``--record-raw DIR``): a
:class:`drivers.rawlog.RawLogWriter` that the service hands to every serial port as its tap
(drivers/rawlog.py documents the format; firmware_sim/raw_replay.py plays it back onto PTYs).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from bridge.logs.readers import DESKEW_TYPE, ODOM_UPDATE_TOPIC, SCAN_DESKEW_TOPIC, SCAN_ODOM_TOPIC
from bridge.net.ros2 import (
    LASER_SCAN,
    ODOMETRY,
    POSE_WITH_COVARIANCE_STAMPED,
    encode_laser_scan,
    encode_odometry,
    encode_pose_with_covariance_stamped,
    stamp_to_time,
    typestore,
    yaw_to_quaternion,
)
from drivers.opencr.driver import ImuSample
from drivers.rawlog import RawLogWriter
from drivers.samples import OdometrySample
from drivers.scan import Scan
from estimator.mcl import PoseEstimate

__all__ = [
    "Recorder",
    "RecorderError",
    "ServiceRecording",
    "encode_imu",
    "encode_static_transform",
]

IMU = "sensor_msgs/msg/Imu"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TOPICS = {
    "scan": "/scan",
    "odom": "/odom",
    "imu": "/imu",
    "pose": "/amcl_pose",
    "scan_odom": "/" + SCAN_ODOM_TOPIC,  # the odometry pose the estimator used, per scan
    "odom_update": "/" + ODOM_UPDATE_TOPIC,  # odometry-only estimator updates (lidar down)
    "scan_deskew": "/" + SCAN_DESKEW_TOPIC,  # what the estimator deskewed each scan with
}
DESKEW_LABEL = "t_ref_s,v_mps,w_radps,first_beam"


class RecorderError(Exception):
    """The recording cannot be written (path exists, disk error...)."""


def _ns(stamp: float) -> int:
    sec, nanosec = stamp_to_time(stamp)
    return sec * 1_000_000_000 + nanosec


class Recorder:
    """A rosbag2 (MCAP, or sqlite3) being written; thread-safe, usable as a context manager.

    path: the bag directory to create (it must not exist; rosbag2's layout: ``path/`` with
    ``metadata.yaml`` and ``<name>.mcap``). namespace: prefix of the topics (``"tb3"`` →
    ``/tb3/scan``). laser_pose: (x, y, yaw) of ``scan_frame`` in ``base_frame``; when given,
    a ``/tf_static`` message is written, from which ``replay`` takes the mounting pose.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        storage: str = "mcap",
        namespace: str = "",
        laser_pose: tuple[float, float, float] | None = None,
        base_frame: str = "base_footprint",
        scan_frame: str = "base_scan",
    ) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise RecorderError(f"{self.path} already exists; choose a new recording name")
        plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}.get(storage)
        if plugin is None:
            raise RecorderError(f"storage must be mcap or sqlite3, not {storage!r}")
        prefix = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.topics = {k: prefix + v for k, v in TOPICS.items()}
        self.counts: dict[str, int] = {k: 0 for k in TOPICS}
        self._lock = threading.Lock()
        # rosbag2 metadata version 8 (Iron and later read it; rosbags writes 8 or 9)
        self._writer = Writer(self.path, version=8, storage_plugin=plugin)
        try:
            self._writer.open()
        except Exception as exc:
            raise RecorderError(f"{self.path}: cannot create the bag: {exc}") from exc
        self._connections: dict[str, Any] = {}
        self._closed = False
        self.base_frame, self.scan_frame = base_frame, scan_frame
        if laser_pose is not None:
            self.write_static_transform(base_frame, scan_frame, laser_pose, stamp=time.time())

    # -- writing ---------------------------------------------------------------------------
    def _write(
        self, topic: str, msgtype: str, stamp: float, data: bytes, log_time: float | None = None
    ) -> None:
        """One message, logged at ``log_time`` (default: its own stamp)."""
        with self._lock:
            if self._closed:
                return  # late samples from a stopping service are dropped, not an error
            conn = self._connections.get(topic)
            if conn is None:
                conn = self._writer.add_connection(topic, msgtype, typestore=typestore())
                self._connections[topic] = conn
            self._writer.write(conn, _ns(stamp if log_time is None else log_time), data)

    def write_scan(self, scan: Scan) -> None:
        self._write(self.topics["scan"], LASER_SCAN, scan.stamp, encode_laser_scan(scan))
        self.counts["scan"] += 1

    def write_odometry(self, sample: OdometrySample) -> None:
        data = encode_odometry(sample.stamp, sample.x, sample.y, sample.yaw, sample.v, sample.w)
        self._write(self.topics["odom"], ODOMETRY, sample.stamp, data)
        self.counts["odom"] += 1

    def write_scan_odometry(
        self, stamp: float, odom: tuple[float, float, float], log_time: float | None = None
    ) -> None:
        """The odometry pose (odom frame) the estimator used for the scan it timed at
        ``stamp``: with it, ``replay`` feeds MCL exactly what the service fed it. ``log_time``:
        when the estimator took it (orders it against :meth:`write_odometry_update`)."""
        data = encode_odometry(stamp, odom[0], odom[1], odom[2], 0.0, 0.0)
        self._write(self.topics["scan_odom"], ODOMETRY, stamp, data, log_time)
        self.counts["scan_odom"] += 1

    def write_scan_deskew(
        self,
        stamp: float,
        v: float,
        w: float,
        first_beam: int | None,
        log_time: float | None = None,
    ) -> None:
        """What the estimator deskewed the scan it timed at ``stamp`` with: the body twist (v,
        w) over the revolution and the beam of its first reading (None: LaserScan order), as
        float64 [stamp, v, w, first_beam or -1], so replay rebuilds the very same beam poses."""
        t = typestore().types
        dim = t["std_msgs/msg/MultiArrayDimension"](label=DESKEW_LABEL, size=4, stride=4)
        msg = t[DESKEW_TYPE](
            layout=t["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0),
            data=np.array(
                [stamp, v, w, -1 if first_beam is None else first_beam], dtype=np.float64
            ),
        )
        data = bytes(typestore().serialize_cdr(msg, DESKEW_TYPE))
        self._write(self.topics["scan_deskew"], DESKEW_TYPE, stamp, data, log_time)
        self.counts["scan_deskew"] += 1

    def write_odometry_update(
        self, stamp: float, odom: tuple[float, float, float], log_time: float | None = None
    ) -> None:
        """An odometry-only estimator update (the lidar was down): the particles moved."""
        data = encode_odometry(stamp, odom[0], odom[1], odom[2], 0.0, 0.0)
        self._write(self.topics["odom_update"], ODOMETRY, stamp, data, log_time)
        self.counts["odom_update"] += 1

    def write_imu(self, sample: ImuSample, frame_id: str = "imu_link") -> None:
        self._write(self.topics["imu"], IMU, sample.stamp, encode_imu(sample, frame_id))
        self.counts["imu"] += 1

    def write_pose(self, stamp: float, estimate: PoseEstimate, frame_id: str = "map") -> None:
        data = encode_pose_with_covariance_stamped(
            stamp, estimate.x, estimate.y, estimate.yaw, estimate.covariance_6x6(), frame_id
        )
        self._write(self.topics["pose"], POSE_WITH_COVARIANCE_STAMPED, stamp, data)
        self.counts["pose"] += 1

    def write_pose_result(self, result: Any, frame_id: str = "map") -> None:
        """A service pose (bridge.service.localizer.PoseResult: stamp, x, y, yaw, 36 covariance values)."""
        data = encode_pose_with_covariance_stamped(
            result.stamp, result.x, result.y, result.yaw, result.covariance, frame_id
        )
        self._write(self.topics["pose"], POSE_WITH_COVARIANCE_STAMPED, result.stamp, data)
        self.counts["pose"] += 1

    def write_pose_values(
        self, stamp: float, pose: np.ndarray, covariance: np.ndarray | None = None
    ) -> None:
        """A pose (3,) [x, y, yaw] with an optional (3, 3) covariance over [x, y, yaw]."""
        cov36 = [0.0] * 36
        if covariance is not None:
            for i, a in enumerate((0, 1, 5)):
                for j, b in enumerate((0, 1, 5)):
                    cov36[6 * a + b] = float(covariance[i, j])
        x, y, yaw = (float(v) for v in pose)
        data = encode_pose_with_covariance_stamped(stamp, x, y, yaw, cov36)
        self._write(self.topics["pose"], POSE_WITH_COVARIANCE_STAMPED, stamp, data)
        self.counts["pose"] += 1

    def write_static_transform(
        self, parent: str, child: str, pose: tuple[float, float, float], stamp: float
    ) -> None:
        self._write(
            "/tf_static", TF_MESSAGE, stamp, encode_static_transform(parent, child, pose, stamp)
        )

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._writer.close()

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _header(stamp: float, frame_id: str) -> Any:
    t = typestore().types
    sec, nanosec = stamp_to_time(stamp)
    return t["std_msgs/msg/Header"](
        stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def encode_imu(sample: ImuSample, frame_id: str = "imu_link") -> bytes:
    """sensor_msgs/Imu; covariances zero ("unknown"), as turtlebot3_node leaves them."""
    t = typestore().types
    w, x, y, z = sample.orientation
    vec = t["geometry_msgs/msg/Vector3"]
    msg = t[IMU](
        header=_header(sample.stamp, frame_id),
        orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w),
        orientation_covariance=np.zeros(9),
        angular_velocity=vec(*map(float, sample.angular_velocity)),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec(*map(float, sample.linear_acceleration)),
        linear_acceleration_covariance=np.zeros(9),
    )
    return bytes(typestore().serialize_cdr(msg, IMU))


def encode_static_transform(
    parent: str, child: str, pose: tuple[float, float, float], stamp: float
) -> bytes:
    """tf2_msgs/TFMessage with one planar transform parent → child."""
    t = typestore().types
    qx, qy, qz, qw = yaw_to_quaternion(pose[2])
    tf = t["geometry_msgs/msg/TransformStamped"](
        header=_header(stamp, parent),
        child_frame_id=child,
        transform=t["geometry_msgs/msg/Transform"](
            translation=t["geometry_msgs/msg/Vector3"](x=float(pose[0]), y=float(pose[1]), z=0.0),
            rotation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
        ),
    )
    return bytes(typestore().serialize_cdr(t[TF_MESSAGE](transforms=[tf]), TF_MESSAGE))


class ServiceRecording:
    """What ``tb3-bridge sim|run --record OUT --record-raw DIR`` records (bridge/service/core.py).

    The service calls :meth:`odometry` for every odometry sample, :meth:`opencr_sample` for
    every OpenCR cycle (its IMU), :meth:`scan` for every scan the estimator takes, with the
    time and odometry pose the estimator used, :meth:`odometry_update` for every
    odometry-only update, and :meth:`pose` (a service pose listener) for every published
    pose; :meth:`close` at shutdown. ``raw`` (with ``raw_dir``) is the tap the service gives
    every serial port it opens.
    """

    def __init__(self, bag: str | Path | None, raw_dir: str | Path | None = None) -> None:
        self.raw = RawLogWriter(raw_dir) if raw_dir is not None else None
        try:
            self.bag = Recorder(bag) if bag is not None else None
        except BaseException:
            if self.raw is not None:
                self.raw.close()
            raise
        self._laser_frame_written = False

    def odometry(self, sample: OdometrySample) -> None:
        if self.bag is not None:
            self.bag.write_odometry(sample)

    def opencr_sample(self, sample: Any) -> None:
        """An OpenCR cycle (drivers.opencr.driver.OpenCRSample): its IMU reading."""
        if self.bag is not None and getattr(sample, "imu", None) is not None:
            self.bag.write_imu(sample.imu)

    def scan(
        self,
        scan: Scan,
        stamp: float,
        odom: tuple[float, float, float],
        lidar_offset_x_m: float | None = None,
        motion: Any = None,
    ) -> None:
        """A scan the estimator takes, timed at ``stamp`` with odometry pose ``odom``, and
        deskewed with ``motion`` (bridge.service.localizer.RevolutionMotion: .v, .w) when not
        None; the lidar's mounting (x offset from base_footprint) goes to /tf_static once known."""
        if self.bag is None:
            return
        if lidar_offset_x_m is not None and not self._laser_frame_written:
            self.bag.write_static_transform(
                self.bag.base_frame, scan.frame_id, (lidar_offset_x_m, 0.0, 0.0), scan.stamp
            )
            self._laser_frame_written = True
        self.bag.write_scan(scan)
        now = time.time()
        self.bag.write_scan_odometry(stamp, odom, now)
        if motion is not None:
            self.bag.write_scan_deskew(stamp, motion.v, motion.w, scan.first_beam, now)

    def odometry_update(self, stamp: float, odom: tuple[float, float, float]) -> None:
        """An odometry-only estimator update (the lidar is down), in the same order as scans."""
        if self.bag is not None:
            self.bag.write_odometry_update(stamp, odom, time.time())

    def pose(self, event: Any) -> None:
        """A service pose listener (bridge.service.core.PoseEvent: ``.result`` is the PoseResult)."""
        if self.bag is not None:
            self.bag.write_pose_result(event.result)

    def close(self) -> None:
        if self.bag is not None:
            self.bag.close()
        if self.raw is not None:
            self.raw.close()
