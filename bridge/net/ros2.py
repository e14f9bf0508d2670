"""ROS 2 messages over Zenoh: CDR encodings (via ``rosbags``) and the zenoh-bridge-ros2dds layout.

Encodings (docs/protocols/zenoh-ros2.md §3; a bare §N in this module is a section of that page):
each ``encode_*`` returns the CDR bytes a ROS 2 node would put on the
wire, including the 4-byte encapsulation header ``00 01 00 00``. ``rosbags``' typestore does the
serialization, so the layouts follow the ROS message definitions exactly; the ROS 2 Humble store is
used (these message types are identical in Jazzy, and so are their RIHS01 hashes, §2.2).

Two key layouts carry the same bytes (§2):

- ``--ros2 bridge`` (this module, :class:`BridgeOutput`): the keys a ``zenoh-bridge-ros2dds`` sees,
  i.e. the ROS topic name without its leading ``/`` under the namespace (§2.1). ``NS/odom``,
  ``NS/scan``, ``NS/cmd_vel`` and ``NS/initialpose`` already carry the JSON payloads of the README,
  so those four ROS topics get a ``_ros`` suffix (:data:`TOPICS`); the others keep their names.
- ``--ros2 rmw_zenoh`` (bridge/net/rmw_zenoh.py): rmw_zenoh's keys, attachment and tokens (§2.2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any, Protocol

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh import ext

from bridge.net.payloads import (
    CmdVel,
    InitialPoseCommand,
    PayloadError,
    ScanLike,
    validate_cmd_vel,
    validate_initialpose,
)

__all__ = [
    "CMD_VEL",
    "INITIALPOSE",
    "LASER_SCAN",
    "MAP",
    "OCCUPANCY_GRID",
    "ODOM",
    "ODOMETRY",
    "PARTICLES",
    "POSE",
    "POSE_ARRAY",
    "POSE_WITH_COVARIANCE_STAMPED",
    "QOS_DEFAULT",
    "QOS_LATCHED",
    "QOS_SENSOR",
    "SCAN",
    "TOPICS",
    "TWIST",
    "TWIST_STAMPED",
    "BridgeOutput",
    "Deliver",
    "declare_cdr_publisher",
    "GridLike",
    "Qos",
    "Ros2Output",
    "Ros2Topic",
    "decode_initialpose",
    "decode_twist",
    "decode_twist_stamped",
    "encode_laser_scan",
    "encode_occupancy_grid",
    "encode_odometry",
    "encode_pose_array",
    "encode_pose_with_covariance_stamped",
    "encode_twist",
    "quaternion_to_yaw",
    "stamp_to_time",
    "typestore",
    "yaw_to_quaternion",
]


POSE_WITH_COVARIANCE_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
LASER_SCAN = "sensor_msgs/msg/LaserScan"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"

# TurtleBot3 frame ids (§4)
MAP_FRAME, ODOM_FRAME, BASE_FRAME = "map", "odom", "base_footprint"

_MAX_INBOUND_CDR = 64 * 1024  # an initialpose is ~370 bytes; a twist 52


@cache
def typestore() -> Any:
    """The rosbags typestore (built once; building it parses every bundled message definition)."""
    return get_typestore(Stores.ROS2_HUMBLE)


def _t(name: str) -> Any:
    return typestore().types[name]


def _serialize(msg: Any, typename: str) -> bytes:
    # serialize_cdr returns a memoryview, which Zenoh refuses (§1.2)
    return bytes(typestore().serialize_cdr(msg, typename))


# ---------------------------------------------------------------------------------------------
# small conversions


def stamp_to_time(stamp: float) -> tuple[int, int]:
    """Epoch seconds → builtin_interfaces/Time (sec, nanosec), rounded to the nanosecond."""
    sec = math.floor(stamp)
    nanosec = round((stamp - sec) * 1e9)  # the subtraction is exact; stamp * 1e9 would not be
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return int(sec), int(nanosec)


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """A rotation about z → (x, y, z, w)."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def quaternion_to_yaw(x: float, y: float, z: float, w: float) -> float:
    """The z-rotation (yaw) of a quaternion (REP-103: counter-clockwise positive)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _header(stamp: float, frame_id: str) -> Any:
    sec, nanosec = stamp_to_time(stamp)
    return _t("std_msgs/msg/Header")(
        stamp=_t("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec), frame_id=frame_id
    )


def _pose(x: float, y: float, yaw: float) -> Any:
    qx, qy, qz, qw = yaw_to_quaternion(yaw)
    return _t("geometry_msgs/msg/Pose")(
        position=_t("geometry_msgs/msg/Point")(x=float(x), y=float(y), z=0.0),
        orientation=_t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw),
    )


def _vector3(x: float, y: float, z: float) -> Any:
    return _t("geometry_msgs/msg/Vector3")(x=float(x), y=float(y), z=float(z))


def _cov36(covariance: Sequence[float] | np.ndarray | None) -> np.ndarray:
    cov = np.zeros(36) if covariance is None else np.asarray(covariance, dtype=np.float64).ravel()
    if cov.shape != (36,):
        raise ValueError(f"covariance must have 36 entries, got {cov.size}")
    return cov


# ---------------------------------------------------------------------------------------------
# encoders


def encode_pose_with_covariance_stamped(
    stamp: float,
    x: float,
    y: float,
    yaw: float,
    covariance: Sequence[float] | np.ndarray,
    frame_id: str = MAP_FRAME,
) -> bytes:
    """geometry_msgs/PoseWithCovarianceStamped (``/amcl_pose``): 364 bytes with ``map``."""
    pwc = _t("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(x, y, yaw), covariance=_cov36(covariance)
    )
    msg = _t(POSE_WITH_COVARIANCE_STAMPED)(header=_header(stamp, frame_id), pose=pwc)
    return _serialize(msg, POSE_WITH_COVARIANCE_STAMPED)


def encode_odometry(
    stamp: float,
    x: float,
    y: float,
    yaw: float,
    v: float,
    w: float,
    *,
    frame_id: str = ODOM_FRAME,
    child_frame_id: str = BASE_FRAME,
    pose_covariance: Sequence[float] | None = None,
    twist_covariance: Sequence[float] | None = None,
) -> bytes:
    """nav_msgs/Odometry (``/odom``): odom → base_footprint; covariances zero as turtlebot3_node."""
    pose = _t("geometry_msgs/msg/PoseWithCovariance")(
        pose=_pose(x, y, yaw), covariance=_cov36(pose_covariance)
    )
    twist = _t("geometry_msgs/msg/TwistWithCovariance")(
        twist=_t(TWIST)(linear=_vector3(v, 0, 0), angular=_vector3(0, 0, w)),
        covariance=_cov36(twist_covariance),
    )
    msg = _t(ODOMETRY)(
        header=_header(stamp, frame_id), child_frame_id=child_frame_id, pose=pose, twist=twist
    )
    return _serialize(msg, ODOMETRY)


def encode_laser_scan(scan: ScanLike) -> bytes:
    """sensor_msgs/LaserScan (``/scan``); the header stamp is the first beam's time (LaserScan.msg)."""
    ranges = np.asarray(scan.ranges, dtype=np.float32).ravel()
    intensities = np.asarray(scan.intensities, dtype=np.float32).ravel()
    msg = _t(LASER_SCAN)(
        header=_header(scan.stamp, scan.frame_id),
        angle_min=float(scan.angle_min),
        angle_max=float(scan.angle_min + (len(ranges) - 1) * scan.angle_increment),
        angle_increment=float(scan.angle_increment),
        time_increment=float(scan.time_increment),
        scan_time=float(scan.scan_time),
        range_min=float(scan.range_min),
        range_max=float(scan.range_max),
        ranges=ranges,
        intensities=intensities,
    )
    return _serialize(msg, LASER_SCAN)


def encode_pose_array(stamp: float, poses: np.ndarray, frame_id: str = MAP_FRAME) -> bytes:
    """geometry_msgs/PoseArray (``/particlecloud``): poses (N, 3) [x, y, yaw]."""
    arr = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    msg = _t(POSE_ARRAY)(
        header=_header(stamp, frame_id), poses=[_pose(x, y, yaw) for x, y, yaw in arr]
    )
    return _serialize(msg, POSE_ARRAY)


class GridLike(Protocol):
    """What the map encoder needs (estimator.maps.OccupancyGrid has it); read-only."""

    @property
    def data(
        self,
    ) -> np.ndarray: ...  # (H, W) int8, -1 unknown / 0 free / 100 occupied, row 0 = lowest y
    @property
    def resolution(self) -> float: ...
    @property
    def origin(self) -> tuple[float, float, float]: ...


def encode_occupancy_grid(grid: GridLike, stamp: float, frame_id: str = MAP_FRAME) -> bytes:
    """nav_msgs/OccupancyGrid (``/map``): row-major from the bottom row, as map_server (§5)."""
    data = np.ascontiguousarray(grid.data, dtype=np.int8)
    height, width = data.shape
    sec, nanosec = stamp_to_time(stamp)
    info = _t("nav_msgs/msg/MapMetaData")(
        map_load_time=_t("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec),
        resolution=float(grid.resolution),
        width=width,
        height=height,
        origin=_pose(*grid.origin),
    )
    msg = _t(OCCUPANCY_GRID)(header=_header(stamp, frame_id), info=info, data=data.ravel())
    return _serialize(msg, OCCUPANCY_GRID)


def encode_twist(linear: float, angular: float) -> bytes:
    """geometry_msgs/Twist (52 bytes), for clients and tests."""
    return _serialize(
        _t(TWIST)(linear=_vector3(linear, 0, 0), angular=_vector3(0, 0, angular)), TWIST
    )


# ---------------------------------------------------------------------------------------------
# decoders of untrusted input: a validated value or PayloadError, nothing else


def _deserialize(data: bytes, typename: str) -> Any:
    if len(data) > _MAX_INBOUND_CDR:
        raise PayloadError("too_large", f"{typename} of {len(data)} bytes is implausibly large")
    if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):  # CDR_BE / CDR_LE header (§3)
        raise PayloadError("bad_cdr", f"not a plain-CDR {typename} (header {data[:4].hex()})")
    try:
        return typestore().deserialize_cdr(data, typename)
    except Exception as exc:  # rosbags raises SerdeError, struct/Unicode/Index errors on garbage
        raise PayloadError("bad_cdr", f"cannot decode {typename}: {exc}") from None


def _twist_to_cmd(twist: Any) -> CmdVel:
    # a TurtleBot3 can only use linear.x and angular.z (turtlebot3_node does the same)
    return validate_cmd_vel(float(twist.linear.x), float(twist.angular.z))


def decode_twist(data: bytes) -> CmdVel:
    """geometry_msgs/Twist (Humble ``/cmd_vel``) → CmdVel."""
    return _twist_to_cmd(_deserialize(bytes(data), TWIST))


def decode_twist_stamped(data: bytes) -> CmdVel:
    """geometry_msgs/TwistStamped (Jazzy ``/cmd_vel``, ``enable_stamped_cmd_vel``) → CmdVel."""
    return _twist_to_cmd(_deserialize(bytes(data), TWIST_STAMPED).twist)


def decode_initialpose(data: bytes) -> InitialPoseCommand:
    """geometry_msgs/PoseWithCovarianceStamped (RViz "2D Pose Estimate") → InitialPoseCommand."""
    msg = _deserialize(bytes(data), POSE_WITH_COVARIANCE_STAMPED)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    if (
        not all(math.isfinite(v) for v in (q.x, q.y, q.z, q.w))
        or (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w) < 1e-12
    ):
        raise PayloadError("non_finite", "initialpose orientation is not a valid quaternion")
    yaw = quaternion_to_yaw(q.x, q.y, q.z, q.w)
    return validate_initialpose(
        float(p.x), float(p.y), yaw, [float(c) for c in msg.pose.covariance]
    )


# ---------------------------------------------------------------------------------------------
# topics and the zenoh-bridge-ros2dds layout


@dataclass(frozen=True, slots=True)
class Qos:
    """The ROS QoS that matters here (rmw enum numbers, §2.2)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10


QOS_LATCHED = Qos(reliable=True, transient_local=True, depth=1)  # /amcl_pose, /map (nav2)
QOS_SENSOR = Qos(reliable=False, transient_local=False, depth=5)  # SensorDataQoS: /scan
QOS_DEFAULT = Qos(reliable=True, transient_local=False, depth=10)  # KeepLast(10): /odom, /cmd_vel


@dataclass(frozen=True, slots=True)
class Ros2Topic:
    name: str  # the ROS topic without the leading "/" (rmw_zenoh keys, TurtleBot3 names §4)
    bridge_key: str  # the key under NS with --ros2 bridge (renamed where NS/<name> is JSON)
    typename: str
    qos: Qos


POSE = Ros2Topic("amcl_pose", "amcl_pose", POSE_WITH_COVARIANCE_STAMPED, QOS_LATCHED)
ODOM = Ros2Topic("odom", "odom_ros", ODOMETRY, QOS_DEFAULT)
SCAN = Ros2Topic("scan", "scan_ros", LASER_SCAN, QOS_SENSOR)
# "particlecloud" was AMCL's PoseArray topic; Nav2's /particle_cloud is a different type (§4)
PARTICLES = Ros2Topic("particlecloud", "particlecloud", POSE_ARRAY, QOS_SENSOR)
MAP = Ros2Topic("map", "map", OCCUPANCY_GRID, QOS_LATCHED)
CMD_VEL = Ros2Topic("cmd_vel", "cmd_vel_ros", TWIST, QOS_DEFAULT)
INITIALPOSE = Ros2Topic("initialpose", "initialpose_ros", POSE_WITH_COVARIANCE_STAMPED, QOS_DEFAULT)
TOPICS = (POSE, ODOM, SCAN, PARTICLES, MAP, CMD_VEL, INITIALPOSE)
OUTBOUND = (POSE, ODOM, SCAN, PARTICLES, MAP)

# Zenoh thread → loop hand-off: (source name, decoder, payload bytes)
# (source, decoder, payload): ZenohIO's inbound gate, called on a Zenoh thread
Deliver = Callable[[str, Callable[[bytes], Any], "bytes | zenoh.ZBytes", "str | None"], None]


class _Put(Protocol):
    def put(self, payload: bytes, stamp: float) -> None: ...

    def undeclare(self) -> None: ...


class Ros2Output:
    """Encode each datum once and put it on the key layout of a subclass.

    Subclasses provide ``_declare_publisher(topic)`` and ``_declare_subscribers()``; the inbound
    callbacks only hand the raw bytes to ``deliver`` (decoding happens on the asyncio loop).
    """

    def __init__(self, session: zenoh.Session, deliver: Deliver) -> None:
        self._session = session
        self._deliver = deliver
        self._pubs: dict[str, _Put] = {t.name: self._declare_publisher(t) for t in OUTBOUND}
        self._subs: list[Any] = self._declare_subscribers()

    def _declare_publisher(self, topic: Ros2Topic) -> _Put:
        raise NotImplementedError

    def _declare_subscribers(self) -> list[Any]:
        raise NotImplementedError

    def publish_pose(
        self, stamp: float, x: float, y: float, yaw: float, covariance: Sequence[float]
    ) -> None:
        self._pubs[POSE.name].put(
            encode_pose_with_covariance_stamped(stamp, x, y, yaw, covariance), stamp
        )

    def publish_odom(
        self, stamp: float, x: float, y: float, yaw: float, v: float, w: float
    ) -> None:
        self._pubs[ODOM.name].put(encode_odometry(stamp, x, y, yaw, v, w), stamp)

    def publish_scan(self, scan: ScanLike) -> None:
        self._pubs[SCAN.name].put(encode_laser_scan(scan), scan.stamp)

    def publish_particles(self, stamp: float, poses: np.ndarray) -> None:
        self._pubs[PARTICLES.name].put(encode_pose_array(stamp, poses), stamp)

    def publish_map(self, grid: GridLike, stamp: float) -> None:
        self._pubs[MAP.name].put(encode_occupancy_grid(grid, stamp), stamp)

    def close(self) -> None:
        """Undeclare everything (before the session closes: §1.8)."""
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        self._subs, self._pubs = [], {}


def declare_cdr_publisher(
    session: zenoh.Session, key: str, topic: Ros2Topic, *, express: bool = False
) -> Any:
    """A Zenoh publisher for ``topic``'s CDR samples; TRANSIENT_LOCAL topics get an advanced
    publisher with a cache of ``depth`` (what zenoh-bridge-ros2dds (§2.1) and rmw_zenoh's
    rmw_publisher_data.cpp both do; sample-miss detection with a 500 ms sporadic heartbeat makes
    the cache work without timestamping, §1.6)."""
    enc = zenoh.Encoding.APPLICATION_CDR.with_schema(topic.typename)
    if topic.qos.transient_local:
        return ext.declare_advanced_publisher(
            session,
            key,
            encoding=enc,
            cache=ext.CacheConfig(max_samples=topic.qos.depth),
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
            publisher_detection=True,
        )
    return session.declare_publisher(key, encoding=enc, express=express)


class _ZenohPut:
    """A (possibly advanced) Zenoh publisher carrying CDR bytes."""

    def __init__(self, session: zenoh.Session, key: str, topic: Ros2Topic) -> None:
        self._pub: Any = declare_cdr_publisher(session, key, topic, express=True)

    def put(self, payload: bytes, stamp: float) -> None:
        self._pub.put(payload)

    def undeclare(self) -> None:
        self._pub.undeclare()


class BridgeOutput(Ros2Output):
    """``--ros2 bridge``: the keys of zenoh-bridge-ros2dds under ``namespace`` (§2.1)."""

    def __init__(self, session: zenoh.Session, namespace: str, deliver: Deliver) -> None:
        self.namespace = namespace
        super().__init__(session, deliver)

    def key(self, topic: Ros2Topic) -> str:
        return f"{self.namespace}/{topic.bridge_key}"

    def _declare_publisher(self, topic: Ros2Topic) -> _Put:
        return _ZenohPut(self._session, self.key(topic), topic)

    def _declare_subscribers(self) -> list[Any]:
        def on(source: str, decoder: Callable[[bytes], Any]) -> Callable[[zenoh.Sample], None]:
            return lambda sample: self._deliver(
                source, decoder, sample.payload, str(sample.key_expr)
            )

        return [
            self._session.declare_subscriber(self.key(CMD_VEL), on("ros2_cmd_vel", decode_twist)),
            self._session.declare_subscriber(
                self.key(INITIALPOSE), on("ros2_initialpose", decode_initialpose)
            ),
        ]
