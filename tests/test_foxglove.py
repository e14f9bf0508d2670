"""--foxglove: a Foxglove WebSocket client subscribes to every channel and decodes each message
with the schema the server advertised (tests/foxglove_client.py speaks the documented protocol).

The first test feeds the views the JSON payloads the bridge publishes (bridge/net/payloads.py)
in-process; the second runs ``tb3-bridge sim --foxglove`` as a user would.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import sys
import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="the Foxglove SDK (pip install 'tb3-bridge[foxglove]')")
pytest.importorskip("google.protobuf", reason="protobuf decodes the advertised schemas")

from bridge.config import ViewSettings  # noqa: E402
from bridge.net import payloads  # noqa: E402
from bridge.view.feed import Feed  # noqa: E402
from bridge.view.foxglove import TOPICS  # noqa: E402
from tests.bridge_helpers import free_port  # noqa: E402
from tests.foxglove_client import collect  # noqa: E402
from tests.procs import Proc  # noqa: E402
from tests.view_helpers import standalone_view  # noqa: E402

LIVE_TOPICS = {"/scan", "/amcl_pose", "/particlecloud", "/tf", "/ground_truth", "/status", "/map"}


def _feed_bridge_payloads(feed: Feed, stop: float) -> None:
    """What a bridge at (1, 2, 90°) publishes, on the view's loop."""
    t = time.time()
    scan = SimpleNamespace(
        stamp=t, frame_id="base_scan", angle_min=0.0, angle_increment=math.radians(1),
        time_increment=1e-3, scan_time=0.2, range_min=0.12, range_max=3.5,
        ranges=np.r_[np.full(359, 1.25), np.nan], intensities=np.zeros(360),
    )  # fmt: skip
    cov = np.diag([0.01, 0.01, 0, 0, 0, 0.02]).ravel()
    parts = np.tile([1.0, 2.0, math.pi / 2], (50, 1))
    feed.robot("tb3", True)
    feed.push("tb3", "status", payloads.encode_status({"model": "burger", "devices": {}}))
    feed.push("tb3", "odom", payloads.encode_odom(t, 0.5, 0.0, 0.0, 0.0, 0.0))
    feed.push("tb3", "scan", payloads.encode_scan(scan))
    feed.push("tb3", "pose", payloads.encode_pose(t, 1.0, 2.0, math.pi / 2, cov, 1))
    feed.push("tb3", "particles", payloads.encode_particles(t, parts, np.ones(50)))
    feed.push("tb3", "truth", payloads.encode_ground_truth(t, 1.01, 2.0, math.pi / 2))
    if time.monotonic() < stop:
        asyncio.get_running_loop().call_later(0.1, _feed_bridge_payloads, feed, stop)


def test_every_channel_decodes_with_its_advertised_schema() -> None:
    port = free_port()
    settings = ViewSettings(web="off", foxglove=f"127.0.0.1:{port}")
    with standalone_view(settings, mode="sim") as (hub, lines):
        assert any(f"ws://127.0.0.1:{port}" in line for line in lines)
        assert hub.feed is not None
        hub.call(_feed_bridge_payloads, hub.feed, time.monotonic() + 20)
        got = asyncio.run(
            collect(f"ws://127.0.0.1:{port}", dict.fromkeys(LIVE_TOPICS, 1), timeout=20)
        )
    schemas = {ch["topic"]: ch["schemaName"] for ch in got.channels.values()}
    assert schemas["/scan"] == "foxglove.LaserScan"
    assert schemas["/map"] == "foxglove.Grid"
    assert schemas["/particlecloud"] == "foxglove.PosesInFrame"
    assert schemas["/amcl_pose"] == "foxglove.PoseInFrame"
    assert schemas["/tf"] == "foxglove.FrameTransforms"
    scan = got.by_topic["/scan"][0][1]
    assert scan.frame_id == "base_scan" and len(scan.ranges) == 360
    assert scan.ranges[0] == pytest.approx(1.25) and math.isinf(scan.ranges[-1])
    pose = got.by_topic["/amcl_pose"][0][1]
    assert pose.frame_id == "map" and (pose.pose.position.x, pose.pose.position.y) == (1.0, 2.0)
    assert pose.pose.orientation.z == pytest.approx(math.sin(math.pi / 4))
    assert len(got.by_topic["/particlecloud"][0][1].poses) == 50
    grid = got.by_topic["/map"][0][1]
    assert grid.frame_id == "map" and grid.cell_stride == 4
    assert [f.name for f in grid.fields] == ["red", "green", "blue", "alpha"]
    assert len(grid.data) == grid.row_stride * (len(grid.data) // grid.row_stride)
    links = {
        (t.parent_frame_id, t.child_frame_id): t
        for _, msg in got.by_topic["/tf"]
        for t in msg.transforms
    }
    assert {("map", "odom"), ("odom", "base_footprint"), ("base_footprint", "base_scan")} <= set(
        links
    )
    # map → odom ∘ odom → base_footprint is the estimate: (0.5, 0) in odom is (1, 2) in map
    m_o = links[("map", "odom")]
    assert m_o.translation.x == pytest.approx(1.0) and m_o.translation.y == pytest.approx(1.5)
    assert links[("base_footprint", "base_scan")].translation.x == pytest.approx(-0.032)
    assert got.by_topic["/status"][0][1]["model"] == "burger"
    assert set(TOPICS.values()) == LIVE_TOPICS | {"/tf"}


@pytest.mark.timeout(120)
def test_sim_serves_foxglove_with_the_recordings_topics(tmp_path: Any) -> None:
    port = free_port()
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    argv = [sys.executable, "-m", "bridge.cli", "sim", "--view", "off",
            "--foxglove", f"127.0.0.1:{port}", "--zenoh-multicast", "off", "--duration", "60"]  # fmt: skip
    with Proc(argv, env=env) as sim:
        sim.wait_line(f"ws://127.0.0.1:{port}", 30)
        wanted = dict.fromkeys(LIVE_TOPICS, 3) | {"/map": 1}  # the map: once, to who subscribes
        started = time.monotonic()
        got = asyncio.run(collect(f"ws://127.0.0.1:{port}", wanted, timeout=60))
        print(f"all topics after {time.monotonic() - started:.1f} s")
    est = got.by_topic["/amcl_pose"][-1][1].pose.position
    truth = got.by_topic["/ground_truth"][-1][1].pose.position
    assert math.hypot(est.x - truth.x, est.y - truth.y) < 0.5  # the sim localizes
    frames = {t.child_frame_id for _, m in got.by_topic["/tf"] for t in m.transforms}
    assert frames == {"odom", "base_footprint", "base_scan"}


def test_the_shipped_layout_opens_every_topic_in_a_3d_panel() -> None:
    from pathlib import Path

    from bridge.view.foxglove import layout_json

    shipped = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
    assert shipped.read_text() == layout_json(), "regenerate: python -m bridge.view.foxglove"
    doc = json.loads(layout_json())
    three_d = doc["configById"][doc["layout"]["first"]]
    assert set(three_d["topics"]) == {
        "/map",
        "/scan",
        "/particlecloud",
        "/amcl_pose",
        "/ground_truth",
    }
    assert three_d["followTf"] == "map"
    assert doc["configById"][doc["layout"]["second"]]["topicPath"] == "/status"
