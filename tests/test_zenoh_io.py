"""bridge.net.zenoh_io over real Zenoh on 127.0.0.1 (multicast and gossip off, a fresh port per test)."""

from __future__ import annotations

import asyncio
import json
import math
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import zenoh
from bridge_helpers import FakeScan, free_port, session_pair
from rosbags.typesys import Stores, get_typestore
from waiting import wait_for, wait_for_sync
from zenoh import ext

from bridge.config import Ros2Settings, ZenohSettings
from bridge.net.payloads import CmdVel, InitialPoseCommand
from bridge.net.rmw_zenoh import ATTACHMENT_SIZE, Attachment
from bridge.net.ros2 import encode_pose_with_covariance_stamped, encode_twist
from bridge.net.zenoh_io import (
    Keys,
    ZenohIO,
    close_session,
    loopback_config,
    open_session,
    zenoh_config,
)

pytestmark = pytest.mark.timeout(60)

ROOT = Path(__file__).resolve().parents[1]
COV = [0.0] * 36
COV[0], COV[7], COV[35] = 0.01, 0.02, 0.003
TS = get_typestore(Stores.ROS2_HUMBLE)


@dataclass
class FakeGrid:
    data: np.ndarray = field(
        default_factory=lambda: np.array([[0, 100, -1], [0, 0, 100]], dtype=np.int8)
    )
    resolution: float = 0.05
    origin: tuple[float, float, float] = (-10.0, -10.0, 0.0)


class Collector:
    """A subscriber callback that records (key, payload, attachment, encoding)."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, bytes, bytes | None, str]] = []
        self.lock = threading.Lock()

    def __call__(self, s: zenoh.Sample) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self.lock:
            self.samples.append((str(s.key_expr), s.payload.to_bytes(), att, str(s.encoding)))

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, *_ in self.samples}

    def by_key(self, key: str) -> list[tuple[str, bytes, bytes | None, str]]:
        with self.lock:
            return [s for s in self.samples if s[0] == key]


# --- sessions and config ---------------------------------------------------------------------


def test_zenoh_config_passes_the_file_through_and_flags_win(tmp_path: Path) -> None:
    conf = tmp_path / "z.json5"
    conf.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] }, /* json5 */ }')
    settings = ZenohSettings(
        config_file=conf, connect=("tcp/127.0.0.1:2",), multicast_scouting=False
    )
    cfg = zenoh_config(settings)
    assert json.loads(cfg.get_json("mode")) == "client"  # from the file, no flag
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:2"]  # flag wins
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
    defaults = zenoh_config(ZenohSettings())
    assert json.loads(defaults.get_json("mode")) is None  # unset: Zenoh decides (peer)


def test_peer_from_settings_talks_to_a_plain_client() -> None:
    port = free_port()
    settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), multicast_scouting=False)
    a = open_session(settings)
    try:
        with open_session(loopback_config(connect=[f"tcp/127.0.0.1:{port}"])) as b:
            got = Collector()
            sub = b.declare_subscriber("t/x", got)
            wait_for_sync(lambda: bool(list(b.info.peers_zid())), what="peer link")
            wait_for_sync(lambda: (a.put("t/x", b"hi"), bool(got.samples))[1], what="sample")
            sub.undeclare()
    finally:
        close_session(a)


def test_keys_follow_the_namespace() -> None:
    k = Keys("fleet/tb3_1")
    assert (k.pose, k.cmd_vel, k.ground_truth) == (
        "fleet/tb3_1/pose",
        "fleet/tb3_1/cmd_vel",
        "fleet/tb3_1/sim/ground_truth",
    )
    with pytest.raises(ValueError):
        Keys("tb3/*")


# --- outbound --------------------------------------------------------------------------------


async def test_every_json_key_reaches_a_plain_subscriber() -> None:
    with session_pair() as (a, b, _):
        io = ZenohIO(a, "tb3", loop=asyncio.get_running_loop())
        got = Collector()
        sub = b.declare_subscriber("tb3/**", got)
        try:
            wanted = {
                f"tb3/{k}"
                for k in ("pose", "odom", "scan", "particles", "status", "sim/ground_truth")
            }

            def publish_all() -> bool:
                io.publish_pose(1_700_000_000.5, 1.0, 2.0, 7.0, COV)
                io.publish_odom(1_700_000_000.5, 0.1, 0.2, 0.3, 0.22, -1.0)
                io.publish_scan(FakeScan())
                io.publish_particles(1_700_000_000.5, np.zeros((10, 3)), np.ones(10))
                io.publish_status({"uptime_s": 1.5, "nan": float("nan")})
                io.publish_ground_truth(1_700_000_000.5, -2.0, -0.5, 0.0)
                return wanted <= got.keys()

            await wait_for(publish_all, what="all keys")
        finally:
            sub.undeclare()
            io.close()
    _, payload, _, enc = got.by_key("tb3/pose")[0]
    pose = json.loads(payload)
    assert enc == "application/json"
    assert set(pose) == {"stamp", "frame_id", "x", "y", "yaw", "covariance", "seq"}
    assert pose["frame_id"] == "map" and pose["covariance"] == COV
    assert pose["yaw"] == pytest.approx(7.0 - 2 * math.pi)  # normalised to (-π, π]
    odom = json.loads(got.by_key("tb3/odom")[0][1])
    assert odom == {
        "stamp": 1_700_000_000.5,
        "frame_id": "odom",
        "x": 0.1,
        "y": 0.2,
        "yaw": 0.3,
        "v": 0.22,
        "w": -1.0,
    }
    assert len(json.loads(got.by_key("tb3/scan")[0][1])["ranges"]) == 360
    assert json.loads(got.by_key("tb3/status")[0][1])["nan"] is None
    assert json.loads(got.by_key("tb3/sim/ground_truth")[0][1]) == {
        "stamp": 1_700_000_000.5,
        "x": -2.0,
        "y": -0.5,
        "yaw": 0.0,
    }


async def test_pose_seq_increases_by_one() -> None:
    with open_session(loopback_config()) as s:  # local delivery inside one session
        io = ZenohIO(s, "tb3", loop=asyncio.get_running_loop())
        got = Collector()
        sub = s.declare_subscriber("tb3/pose", got)
        seqs = [io.publish_pose(float(i), 0, 0, 0, COV) for i in range(5)]
        wait_for_sync(lambda: len(got.samples) == 5, what="5 poses")
        sub.undeclare()
        io.close()
    assert seqs == [1, 2, 3, 4, 5]
    assert [json.loads(p)["seq"] for _, p, _, _ in got.samples] == seqs


async def test_late_joiner_gets_the_last_pose() -> None:
    with session_pair() as (a, b, _):
        io = ZenohIO(a, "tb3", loop=asyncio.get_running_loop())
        for i in range(3):
            io.publish_pose(100.0 + i, float(i), 0.0, 0.0, COV)
        # created after the publishes: an advanced subscriber asks the publisher's cache
        got = Collector()
        sub = ext.declare_advanced_subscriber(
            b, "tb3/pose", got, history=ext.HistoryConfig(detect_late_publishers=True)
        )
        plain = Collector()
        plain_sub = b.declare_subscriber("tb3/pose", plain)
        try:
            await wait_for(lambda: bool(got.samples), what="the cached pose")
            await asyncio.sleep(0.3)  # nothing else should trickle in
            # a plain client can also pull the cache (docs/protocols/zenoh-ros2.md §1.6)
            replies = list(
                b.get("tb3/pose/@adv/**", accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=3.0)
            )
        finally:
            sub.undeclare()
            plain_sub.undeclare()
            io.close()
    assert [json.loads(p)["seq"] for _, p, _, _ in got.samples] == [3]
    assert plain.samples == []  # a plain late subscriber gets nothing (hence the cache)
    oks = [r.ok for r in replies if r.ok is not None]
    assert [json.loads(s.payload.to_bytes())["x"] for s in oks] == [2.0]


async def test_liveliness_token_announces_the_bridge() -> None:
    with session_pair() as (a, b, _):
        io = ZenohIO(a, "tb3", loop=asyncio.get_running_loop())
        events: list[tuple[str, str]] = []
        lsub = b.liveliness().declare_subscriber(
            "tb3/alive/**", lambda s: events.append((str(s.key_expr), str(s.kind))), history=True
        )
        try:
            await wait_for(lambda: bool(events), what="token")
            io.close()
            await wait_for(lambda: len(events) >= 2, what="token removal")
        finally:
            lsub.undeclare()
            io.close()
    assert events[0] == ("tb3/alive/bridge", "SampleKind.PUT")
    assert events[1] == ("tb3/alive/bridge", "SampleKind.DELETE")


# --- inbound ---------------------------------------------------------------------------------


async def test_cmd_vel_is_handed_to_the_loop_thread_and_malformed_input_is_counted() -> None:
    loop_thread = threading.current_thread()
    got: list[tuple[CmdVel, threading.Thread]] = []
    with session_pair() as (a, b, _):
        io = ZenohIO(
            a,
            "tb3",
            loop=asyncio.get_running_loop(),
            on_cmd_vel=lambda c: got.append((c, threading.current_thread())),
        )
        try:
            bad = [
                b"{",
                b"[1,2]",
                b'{"linear": "fast", "angular": 0}',
                b'{"linear": 0.1}',
                b'{"linear": NaN, "angular": 0}',
                b'{"linear": 1e999, "angular": 0}',
                b'{"linear": 1e6, "angular": 0}',
                b"\xff\xfe",
                b'{"linear": true, "angular": 0}',
            ]
            await asyncio.sleep(0.2)  # let the subscription propagate to b
            for payload in bad:
                b.put("tb3/cmd_vel", payload)
            b.put("tb3/cmd_vel", b'{"linear": 0.1, "angular": -0.5}')
            await wait_for(
                lambda: bool(got) and io.counters.rejected_total("cmd_vel") == len(bad),
                what="all inputs",
            )
        finally:
            io.close()
    assert [c for c, _ in got] == [CmdVel(0.1, -0.5)]
    assert got[0][1] is loop_thread
    rejected = io.status()["inbound"]["cmd_vel"]["rejected"]
    assert rejected == {
        "not_json": 2,
        "not_object": 1,
        "wrong_type": 2,
        "missing_field": 1,
        "non_finite": 2,
        "out_of_range": 1,
    }


async def test_initialpose_pose_and_global() -> None:
    got: list[InitialPoseCommand] = []
    with open_session(loopback_config()) as s:
        io = ZenohIO(s, "tb3", loop=asyncio.get_running_loop(), on_initialpose=got.append)
        s.put("tb3/initialpose", json.dumps({"x": 1.0, "y": -2.0, "yaw": 0.5, "covariance": COV}))
        # one at a time: a pose that a newer one replaces before the loop reads it is only
        # counted as superseded (the inbound gate's latest-value hand-off)
        await wait_for(lambda: len(got) == 1, what="the first initial pose")
        s.put("tb3/initialpose", b'{"global": true}')
        s.put("tb3/initialpose", b'{"x": 1.0, "y": 2.0}')
        await wait_for(
            lambda: len(got) == 2 and io.counters.rejected_total() == 1, what="initial poses"
        )
        io.close()
    assert got[0] == InitialPoseCommand(1.0, -2.0, 0.5, tuple(COV))
    assert got[1].global_localization


async def test_a_handler_refusing_a_command_is_counted_not_raised() -> None:
    def refuse(c: CmdVel) -> None:
        raise ValueError("torque is off")

    with open_session(loopback_config()) as s:
        io = ZenohIO(s, "tb3", loop=asyncio.get_running_loop(), on_cmd_vel=refuse)
        s.put("tb3/cmd_vel", b'{"linear": 0.1, "angular": 0}')
        await wait_for(lambda: io.counters.rejected_total() == 1, what="refusal")
        io.close()
    assert io.counters.last_error["cmd_vel"] == "torque is off"


async def test_closed_io_ignores_input() -> None:
    got: list[CmdVel] = []
    with open_session(loopback_config()) as s:
        io = ZenohIO(s, "tb3", loop=asyncio.get_running_loop(), on_cmd_vel=got.append)
        io.close()
        s.put("tb3/cmd_vel", b'{"linear": 0.1, "angular": 0}')
        await asyncio.sleep(0.2)
    assert got == []


# --- ROS 2 layouts ---------------------------------------------------------------------------


def _ros2_io(
    a: zenoh.Session, ros2: Ros2Settings, cmds: list[CmdVel], b: zenoh.Session, keys: str
) -> tuple[ZenohIO, Collector, zenoh.Subscriber[None]]:
    """The bridge's I/O on ``a`` with a ROS 2 layout, its commands into ``cmds``, and what
    ``b`` receives of ``keys`` (the subscriber, to undeclare)."""
    loop = asyncio.get_running_loop()
    io = ZenohIO(a, "tb3", loop=loop, on_cmd_vel=cmds.append, ros2=ros2)
    got = Collector()
    return io, got, b.declare_subscriber(keys, got)


async def test_ros2_bridge_layout_decodes_with_rosbags() -> None:
    cmds: list[CmdVel] = []
    with session_pair() as (a, b, _):
        io, got, sub = _ros2_io(a, Ros2Settings(mode="bridge"), cmds, b, "tb3/**")
        try:
            wanted = {
                "tb3/pose",  # the JSON key beside its ROS twin (checked below)
                "tb3/amcl_pose",
                "tb3/odom_ros",
                "tb3/scan_ros",
                "tb3/particlecloud",
                "tb3/map",
            }

            def publish_all() -> bool:
                io.publish_pose(1_700_000_000.5, 1.0, 2.0, 0.5, COV)
                io.publish_odom(1_700_000_000.25, 0.1, 0.2, 0.3, 0.2, 0.1)
                io.publish_scan(FakeScan())
                io.publish_particles(1_700_000_000.5, np.ones((3, 3)), np.ones(3))
                io.publish_map(FakeGrid(), 1_700_000_000.0)
                return wanted <= got.keys()

            await wait_for(publish_all, what="ROS keys")
            b.put("tb3/cmd_vel_ros", encode_twist(0.2, 0.4))
            b.put("tb3/cmd_vel_ros", b"\x00\x01\x00\x00garbage")
            await wait_for(
                lambda: bool(cmds) and io.counters.rejected_total("ros2_cmd_vel") == 1, what="twist"
            )
        finally:
            sub.undeclare()
            io.close()
    pose = TS.deserialize_cdr(
        got.by_key("tb3/amcl_pose")[0][1], "geometry_msgs/msg/PoseWithCovarianceStamped"
    )
    assert (pose.header.frame_id, pose.header.stamp.sec, pose.header.stamp.nanosec) == (
        "map",
        1_700_000_000,
        500_000_000,
    )
    assert list(pose.pose.covariance) == COV
    odom = TS.deserialize_cdr(got.by_key("tb3/odom_ros")[0][1], "nav_msgs/msg/Odometry")
    assert (odom.header.frame_id, odom.child_frame_id, odom.header.stamp.nanosec) == (
        "odom",
        "base_footprint",
        250_000_000,
    )
    scan = TS.deserialize_cdr(got.by_key("tb3/scan_ros")[0][1], "sensor_msgs/msg/LaserScan")
    assert scan.header.frame_id == "base_scan" and len(scan.ranges) == 360
    cloud = TS.deserialize_cdr(got.by_key("tb3/particlecloud")[0][1], "geometry_msgs/msg/PoseArray")
    assert cloud.header.frame_id == "map" and len(cloud.poses) == 3
    grid = TS.deserialize_cdr(got.by_key("tb3/map")[0][1], "nav_msgs/msg/OccupancyGrid")
    assert (grid.info.width, grid.info.height, list(grid.data)) == (3, 2, [0, 100, -1, 0, 0, 100])
    assert (
        got.by_key("tb3/amcl_pose")[0][3]
        == "application/cdr;geometry_msgs/msg/PoseWithCovarianceStamped"
    )
    assert cmds == [CmdVel(0.2, 0.4)]
    # the JSON keys are untouched by the ROS layout
    assert json.loads(got.by_key("tb3/pose")[0][1])["x"] == 1.0


async def test_rmw_zenoh_layout_keys_attachments_and_tokens() -> None:
    cmds: list[CmdVel] = []
    with session_pair() as (a, b, _):
        io, got, sub = _ros2_io(a, Ros2Settings(mode="rmw_zenoh"), cmds, b, "0/**")
        try:
            await wait_for(
                lambda: (
                    io.publish_pose(1_700_000_000.5, 1.0, 2.0, 0.5, COV),
                    len(got.samples) >= 3,
                )[1],
                what="poses",
            )
            tokens = [
                str(r.ok.key_expr)
                for r in b.liveliness().get("@ros2_lv/0/**", timeout=3.0)
                if r.ok is not None
            ]
            twist_stamped = TS.serialize_cdr(
                TS.types["geometry_msgs/msg/TwistStamped"](
                    header=TS.types["std_msgs/msg/Header"](
                        stamp=TS.types["builtin_interfaces/msg/Time"](sec=1, nanosec=2), frame_id=""
                    ),
                    twist=TS.types["geometry_msgs/msg/Twist"](
                        linear=TS.types["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                        angular=TS.types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.3),
                    ),
                ),
                "geometry_msgs/msg/TwistStamped",
            )
            stamped_key = "0/cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64"
            b.put(stamped_key, bytes(twist_stamped))
            # one at a time: a command replaced before the loop read it is only superseded
            await wait_for(lambda: len(cmds) == 1, what="the stamped cmd_vel over rmw keys")
            b.put(
                "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported",
                encode_twist(-0.1, 0.0),
            )
            await wait_for(lambda: len(cmds) == 2, what="cmd_vel over rmw keys")
        finally:
            sub.undeclare()
            io.close()
    pose_key = "0/amcl_pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e"
    poses = got.by_key(pose_key)
    assert len(poses) >= 3
    atts = [Attachment.decode(att) for _, _, att, _ in poses if att is not None]
    assert len(atts) == len(poses) and all(
        len(att) == ATTACHMENT_SIZE for _, _, att, _ in poses if att
    )
    seqs = [x.sequence_number for x in atts]
    # numbered from 1 and consecutive; the first put or two may race the subscription's
    # propagation between the two sessions on a loaded machine, so the received run may start later
    assert 1 <= seqs[0] <= 3 and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert len({x.gid for x in atts}) == 1
    assert all(abs(x.source_timestamp_ns / 1e9 - time.time()) < 60 for x in atts)
    msg = TS.deserialize_cdr(poses[0][1], "geometry_msgs/msg/PoseWithCovarianceStamped")
    assert msg.header.frame_id == "map" and msg.header.stamp.sec == 1_700_000_000
    zid = str(a.zid())
    assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/tb3_bridge" in tokens
    for topic in ("amcl_pose", "odom", "scan", "particlecloud", "map"):
        assert any(
            re.fullmatch(
                rf"@ros2_lv/0/{zid}/0/\d+/MP/%/%/tb3_bridge/%{topic}/[^/]+/RIHS01_[0-9a-f]{{64}}/[^/]+",
                t,
            )
            for t in tokens
        ), topic
    assert any(
        "/MS/%/%/tb3_bridge/%cmd_vel/geometry_msgs::msg::dds_::TwistStamped_/" in t for t in tokens
    )
    assert any("/MS/%/%/tb3_bridge/%initialpose/" in t for t in tokens)
    assert cmds == [CmdVel(0.1, 0.3), CmdVel(-0.1, 0.0)]


async def test_rmw_zenoh_humble_hashes_namespace_and_latched_map() -> None:
    settings = Ros2Settings(mode="rmw_zenoh", distro="humble", namespace="robot1", domain_id=7)
    inits: list[InitialPoseCommand] = []
    with session_pair() as (a, b, _):
        io = ZenohIO(
            a, "tb3", loop=asyncio.get_running_loop(), on_initialpose=inits.append, ros2=settings
        )
        io.publish_map(FakeGrid(), 1_700_000_000.0)
        got = Collector()
        # a TRANSIENT_LOCAL subscriber (as RViz's /map) created after the publish
        sub = ext.declare_advanced_subscriber(
            b, "7/robot1/map/**", got, history=ext.HistoryConfig(detect_late_publishers=True)
        )
        try:
            await wait_for(lambda: bool(got.samples), what="latched map")
            tokens = [
                str(r.ok.key_expr)
                for r in b.liveliness().get("@ros2_lv/7/**", timeout=3.0)
                if r.ok is not None
            ]
            b.put(
                "7/robot1/initialpose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/TypeHashNotSupported",
                encode_pose_with_covariance_stamped(5.0, 1.0, 2.0, -0.5, COV),
            )
            await wait_for(lambda: bool(inits), what="initialpose")
        finally:
            sub.undeclare()
            io.close()
    assert (
        got.samples[0][0] == "7/robot1/map/nav_msgs::msg::dds_::OccupancyGrid_/TypeHashNotSupported"
    )
    assert Attachment.decode(got.samples[0][2] or b"").sequence_number == 1
    assert any(t.endswith("/NN/%/%robot1/tb3_bridge") for t in tokens)
    assert any(
        "/MP/%/%robot1/tb3_bridge/%robot1%map/nav_msgs::msg::dds_::OccupancyGrid_/TypeHashNotSupported/:1:,1:,:,:,,"
        in t
        for t in tokens
    )
    assert any(
        "/MS/%/%robot1/tb3_bridge/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/TypeHashNotSupported/"
        in t
        for t in tokens
    )
    assert inits[0].x == 1.0 and inits[0].yaw == pytest.approx(-0.5)


# --- the documented subscriber example -------------------------------------------------------


def _doc_example() -> str:
    text = (ROOT / "README.md").read_text()
    match = re.search(r"<!-- example:subscriber -->\s*```python\n(.*?)```", text, re.S)
    assert match, "README.md lost its subscriber example"
    return match.group(1)


@pytest.mark.timeout(60)
async def test_the_documented_subscriber_example_runs() -> None:
    code = _doc_example()
    assert len(code.strip().splitlines()) <= 12
    port = free_port()
    # the one line a reader would also change: where the bridge is (plus isolation for the test)
    code = code.replace(
        "conf = zenoh.Config()",
        f'conf = zenoh.Config.from_json5(\'{{connect: {{endpoints: ["tcp/127.0.0.1:{port}"]}}, '
        "scouting: {multicast: {enabled: false}, gossip: {enabled: false}}}')",
    )
    assert "from_json5" in code
    with open_session(loopback_config(listen=[f"tcp/127.0.0.1:{port}"])) as s:
        io = ZenohIO(s, "tb3", loop=asyncio.get_running_loop())
        proc = subprocess.Popen(
            [sys.executable, "-u", "-c", code],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            lines: list[str] = []

            async def read_line() -> None:
                assert proc.stdout is not None
                lines.append(await asyncio.to_thread(proc.stdout.readline))

            reader = asyncio.ensure_future(read_line())
            deadline = time.monotonic() + 30
            while not reader.done() and time.monotonic() < deadline:
                io.publish_pose(1_700_000_000.5, 1.25, -0.5, 0.75, COV)
                await asyncio.sleep(0.2)
        finally:
            proc.kill()
            _, err = proc.communicate()
            await asyncio.wait_for(reader, 5)
            io.close()
    assert lines and "x=1.25" in lines[0], err
    assert "y=-0.50" in lines[0] and "yaw=0.75" in lines[0]
