"""bridge.net.ros2 / bridge.net.rmw_zenoh: CDR layouts, key and token formats.

The layouts and formats: docs/protocols/zenoh-ros2.md §3 and §2."""

from __future__ import annotations

import contextlib
import math
import struct
from dataclasses import dataclass, field

import numpy as np
import pytest
from bridge_helpers import FakeScan
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_serialize

from bridge.net import ros2
from bridge.net.payloads import CmdVel, PayloadError
from bridge.net.rmw_zenoh import (
    ATTACHMENT_SIZE,
    HASH_NOT_SUPPORTED,
    Attachment,
    dds_type_name,
    entity_token,
    fully_qualified,
    make_gid,
    mangle,
    node_token,
    qos_to_keyexpr,
    topic_key,
    type_hash,
)
from bridge.net.ros2 import (
    QOS_DEFAULT,
    QOS_LATCHED,
    QOS_SENSOR,
    Qos,
    decode_initialpose,
    decode_twist,
    decode_twist_stamped,
    encode_laser_scan,
    encode_occupancy_grid,
    encode_odometry,
    encode_pose_array,
    encode_pose_with_covariance_stamped,
    encode_twist,
    quaternion_to_yaw,
    stamp_to_time,
    yaw_to_quaternion,
)

pytestmark = pytest.mark.timeout(60)
TS = get_typestore(Stores.ROS2_HUMBLE)
STAMP = 1_700_000_123.456789
COV = [float(i) for i in range(36)]


@dataclass
class Grid:
    data: np.ndarray = field(default_factory=lambda: np.arange(12, dtype=np.int8).reshape(3, 4))
    resolution: float = 0.05
    origin: tuple[float, float, float] = (-10.0, -10.0, 0.0)


# --- encodings, decoded independently with rosbags ----------------------------------------


def test_stamp_conversion_is_exact_to_the_nanosecond() -> None:
    assert stamp_to_time(1_700_000_000.25) == (1_700_000_000, 250_000_000)
    assert stamp_to_time(0.0) == (0, 0)
    sec, nsec = stamp_to_time(STAMP)
    assert (
        sec == 1_700_000_123 and abs(nsec - 456_789_000) < 300
    )  # float64 epoch resolution ~240 ns
    assert stamp_to_time(1.9999999999) == (2, 0)


@pytest.mark.parametrize("yaw", [0.0, 0.5, -2.0, math.pi - 1e-9, -math.pi + 1e-9])
def test_quaternion_round_trip(yaw: float) -> None:
    q = yaw_to_quaternion(yaw)
    assert math.isclose(sum(c * c for c in q), 1.0)
    assert quaternion_to_yaw(*q) == pytest.approx(yaw)


def test_pose_with_covariance_stamped_layout_and_bytes() -> None:
    raw = encode_pose_with_covariance_stamped(STAMP, 1.0, 2.0, 0.5, COV)
    assert len(raw) == 364 and raw[:4] == b"\x00\x01\x00\x00"  # §3
    msg = TS.deserialize_cdr(raw, "geometry_msgs/msg/PoseWithCovarianceStamped")
    assert msg.header.frame_id == "map" and (
        msg.header.stamp.sec,
        msg.header.stamp.nanosec,
    ) == stamp_to_time(STAMP)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    assert (p.x, p.y, p.z) == (1.0, 2.0, 0.0) and quaternion_to_yaw(
        q.x, q.y, q.z, q.w
    ) == pytest.approx(0.5)
    assert list(msg.pose.covariance) == COV
    # the layout of §3 written out by hand: header, string "map" (8 bytes), pose @16, covariance @72
    sec, nsec = stamp_to_time(STAMP)
    hand = b"\x00\x01\x00\x00" + struct.pack("<iI", sec, nsec) + struct.pack("<I", 4) + b"map\x00"
    hand += struct.pack("<7d", 1.0, 2.0, 0.0, *yaw_to_quaternion(0.5)) + struct.pack("<36d", *COV)
    assert raw == hand


def test_odometry_layout() -> None:
    raw = encode_odometry(STAMP, 1.0, -1.0, 1.0, 0.2, -0.3)
    assert len(raw) == 724  # §3 with odom / base_footprint
    msg = TS.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_footprint")
    assert (msg.twist.twist.linear.x, msg.twist.twist.angular.z) == (0.2, -0.3)
    assert (
        msg.pose.pose.position.y == -1.0 and not msg.pose.covariance.any()
    )  # zero, as turtlebot3_node


def test_laser_scan_layout() -> None:
    scan = FakeScan(stamp=STAMP, intensities=np.arange(360, dtype=np.float32))
    raw = encode_laser_scan(scan)
    assert len(raw) == 2944  # §3: 360 ranges + 360 intensities with base_scan
    msg = TS.deserialize_cdr(raw, "sensor_msgs/msg/LaserScan")
    assert msg.header.frame_id == "base_scan" and msg.header.stamp.sec == 1_700_000_123
    assert msg.angle_max == pytest.approx(359 * scan.angle_increment)
    assert np.array_equal(msg.ranges, scan.ranges) and np.array_equal(
        msg.intensities, scan.intensities
    )
    scan.intensities = np.zeros(0, dtype=np.float32)
    assert len(encode_laser_scan(scan)) == 1504


@pytest.mark.parametrize(("n", "size"), [(0, 24), (1, 84), (3, 196)])
def test_pose_array_layout(n: int, size: int) -> None:
    poses = np.array([[i, -i, 0.1 * i] for i in range(n)], dtype=float).reshape(-1, 3)
    raw = encode_pose_array(STAMP, poses)
    assert len(raw) == size  # 28 + 56 N, 24 for N = 0 (§3)
    msg = TS.deserialize_cdr(raw, "geometry_msgs/msg/PoseArray")
    assert msg.header.frame_id == "map" and len(msg.poses) == n
    for got, want in zip(msg.poses, poses, strict=True):
        o = got.orientation
        assert (got.position.x, got.position.y) == (want[0], want[1])
        assert quaternion_to_yaw(o.x, o.y, o.z, o.w) == pytest.approx(want[2])


def test_occupancy_grid_layout() -> None:
    grid = Grid()
    raw = encode_occupancy_grid(grid, STAMP)
    assert len(raw) == 104 + 12  # §3
    msg = TS.deserialize_cdr(raw, "nav_msgs/msg/OccupancyGrid")
    assert (msg.info.width, msg.info.height, msg.info.resolution) == (4, 3, pytest.approx(0.05))
    assert (msg.info.origin.position.x, msg.info.origin.position.y) == (-10.0, -10.0)
    assert list(msg.data) == list(range(12))  # row 0 (lowest y) first, as map_server


def test_twist_layout() -> None:
    raw = encode_twist(0.2, -1.0)
    assert len(raw) == 52
    assert decode_twist(raw) == CmdVel(0.2, -1.0)


# --- decoding untrusted CDR --------------------------------------------------------------------


def _twist_stamped(v: float, w: float, *, little_endian: bool = True) -> bytes:
    T = TS.types
    msg = T["geometry_msgs/msg/TwistStamped"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="base_link"
        ),
        twist=T["geometry_msgs/msg/Twist"](
            linear=T["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=w),
        ),
    )
    return bytes(
        TS.serialize_cdr(msg, "geometry_msgs/msg/TwistStamped", little_endian=little_endian)
    )


def test_twist_decoders_accept_both_endiannesses() -> None:
    T = TS.types
    be = bytes(
        TS.serialize_cdr(
            T["geometry_msgs/msg/Twist"](
                linear=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.2),
            ),
            "geometry_msgs/msg/Twist",
            little_endian=False,
        )
    )
    assert be[:2] == b"\x00\x00" and decode_twist(be) == CmdVel(0.1, 0.2)
    assert decode_twist_stamped(_twist_stamped(0.3, -0.4)) == CmdVel(0.3, -0.4)
    assert decode_twist_stamped(_twist_stamped(0.3, -0.4, little_endian=False)) == CmdVel(0.3, -0.4)


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"", "bad_cdr"),
        (b"\x00\x01\x00", "bad_cdr"),
        (encode_twist(0.1, 0.1)[:30], "bad_cdr"),
        (b"\x07\x01\x00\x00" + bytes(48), "bad_cdr"),
        (b"\x00\x01\x00\x00" + struct.pack("<6d", float("nan"), 0, 0, 0, 0, 0), "non_finite"),
        (b"\x00\x01\x00\x00" + struct.pack("<6d", 0, 0, 0, 0, 0, float("inf")), "non_finite"),
        (b"\x00\x01\x00\x00" + struct.pack("<6d", 1e9, 0, 0, 0, 0, 0), "out_of_range"),
        (bytes(100_000), "too_large"),
    ],
)
def test_bad_twists_are_payload_errors(raw: bytes, reason: str) -> None:
    with pytest.raises(PayloadError) as err:
        decode_twist(raw)
    assert err.value.reason == reason


def test_initialpose_decoding() -> None:
    cov = [0.0] * 36
    cov[0] = cov[7] = 0.25
    p = decode_initialpose(encode_pose_with_covariance_stamped(1.0, -1.5, 2.5, -3.0, cov))
    assert (p.x, p.y, p.yaw, p.covariance) == (-1.5, 2.5, pytest.approx(-3.0), tuple(cov))
    zero_q = bytearray(encode_pose_with_covariance_stamped(1.0, 0, 0, 0, cov))
    zero_q[16 + 24 + 4 : 16 + 56 + 4] = bytes(32)  # orientation (x, y, z, w) = 0
    with pytest.raises(PayloadError):
        decode_initialpose(bytes(zero_q))


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=420))
def test_arbitrary_bytes_never_escape_as_other_errors(data: bytes) -> None:
    for decode in (decode_twist, decode_twist_stamped, decode_initialpose):
        for raw in (b"\x00\x01\x00\x00" + data, data):
            with contextlib.suppress(PayloadError):  # anything else fails the test
                decode(raw)


# --- type hashes and rmw_zenoh formats ----------------------------------------------------------

HASHES = {  # docs/protocols/zenoh-ros2.md §2.2
    "geometry_msgs/msg/PoseWithCovarianceStamped": "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    "nav_msgs/msg/Odometry": "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "sensor_msgs/msg/LaserScan": "RIHS01_64c191398013af96509d518dac71d5164f9382553fce5c1f8cca5be7924bd828",
    "geometry_msgs/msg/PoseArray": "RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0",
    "geometry_msgs/msg/Twist": "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "geometry_msgs/msg/TwistStamped": "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    "nav_msgs/msg/OccupancyGrid": "RIHS01_8d348150c12913a31ee0ec170fbf25089e4745d17035792a1ba94d6f0bc0cfc7",
}


@pytest.mark.parametrize(("typename", "expected"), HASHES.items())
def test_type_hashes_match_the_spec(typename: str, expected: str) -> None:
    assert type_hash(typename, "jazzy") == expected
    assert type_hash(typename, "humble") == HASH_NOT_SUPPORTED


def test_every_topic_type_has_a_hash() -> None:
    for topic in ros2.TOPICS:
        assert type_hash(topic.typename).startswith("RIHS01_")


def test_dds_names_keys_and_mangling() -> None:
    assert dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"
    assert fully_qualified("", "amcl_pose") == "/amcl_pose"
    assert fully_qualified("/robot1/", "amcl_pose") == "/robot1/amcl_pose"
    assert mangle("/robot1/amcl_pose") == "%robot1%amcl_pose" and mangle("") == "%"
    # design.md example
    assert topic_key(
        0,
        "/chatter",
        "std_msgs/msg/String",
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    ) == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert (
        type_hash("std_msgs/msg/String")
        == "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert topic_key(3, "/robot1/odom", "nav_msgs/msg/Odometry", "TypeHashNotSupported") == (
        "3/robot1/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"
    )


@pytest.mark.parametrize(
    ("qos", "chunk"),
    [
        (
            Qos(reliable=True, transient_local=False, depth=42),
            "::,:,:,:,,",
        ),  # all rmw_zenoh defaults
        (Qos(reliable=True, transient_local=False, depth=7), "::,7:,:,:,,"),  # the talker
        (QOS_LATCHED, ":1:,1:,:,:,,"),  # /amcl_pose, /map
        (QOS_SENSOR, "2::,5:,:,:,,"),  # SensorDataQoS
        (QOS_DEFAULT, "::,10:,:,:,,"),
    ],
)
def test_qos_chunks_match_rmw_zenoh(qos: Qos, chunk: str) -> None:
    assert qos_to_keyexpr(qos) == chunk


def test_tokens_match_the_spec_example() -> None:
    zid = "0123456789abcdef0123456789abcdef"
    h = HASHES["geometry_msgs/msg/PoseWithCovarianceStamped"]
    assert (
        node_token(0, zid, 0, "", "", "pose_bridge") == f"@ros2_lv/0/{zid}/0/0/NN/%/%/pose_bridge"
    )
    assert entity_token(
        "MP",
        0,
        zid,
        0,
        1,
        "",
        "",
        "pose_bridge",
        "/amcl_pose",
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        h,
        QOS_LATCHED,
    ) == (
        f"@ros2_lv/0/{zid}/0/1/MP/%/%/pose_bridge/%amcl_pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/{h}/:1:,1:,:,:,,"
    )
    with pytest.raises(ValueError):
        entity_token("XX", 0, zid, 0, 1, "", "", "n", "/t", "std_msgs/msg/String", h, QOS_DEFAULT)


def test_attachment_is_33_bytes_as_zenoh_ext_serializes_it() -> None:
    gid = make_gid("@ros2_lv/0/x/0/1/MP/...")
    assert len(gid) == 16 and gid == make_gid("@ros2_lv/0/x/0/1/MP/...")  # stable
    att = Attachment(7, 1_700_000_000_123_456_789, gid)
    raw = att.encode()
    assert len(raw) == ATTACHMENT_SIZE
    assert raw == z_serialize((Int64(7), Int64(1_700_000_000_123_456_789), gid)).to_bytes()  # §1.7
    assert Attachment.decode(raw) == att
    with pytest.raises(ValueError):
        Attachment.decode(raw[:-1])
    with pytest.raises(ValueError):
        Attachment(1, 1, b"short")
