"""End to end: ``python -m firmware_sim`` and ``tb3-bridge run`` as two processes
(the same bytes a real robot would send, over PTYs), and a plain Zenoh client on 127.0.0.1.

The emulated lidar senses the built-in TurtleBot3 World *map* (``--world MAP.yaml``), the map
the bridge localizes on, so the accuracy check measures the bridge (drivers, timing, MCL), not
the map: the ROBOTIS map itself is 1-8 cm off the Gazebo geometry of the default world (the
beam model's best pose, measured at six places; docs/bridge.md), which would swamp a 5 cm bound.

The two-process tests share one start-up (the module fixture ``two``) and run in file order,
each checking one behaviour: rates, motion on cmd_vel, accuracy, stopping, malformed input,
the rmw_zenoh layout, the emulator dying and coming back, and the ordered Ctrl-C.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from bridge_helpers import free_port
from procs import Proc, procs
from rosbags.typesys import Stores, get_typestore
from waiting import wait_for_sync

from bridge.net.rmw_zenoh import Attachment
from bridge.net.ros2 import encode_twist
from estimator.maps import builtin_map_path
from firmware_sim.patrol import default_patrol

pytestmark = [pytest.mark.slow]
TS = get_typestore(Stores.ROS2_HUMBLE)
BIN = Path(sys.executable).parent
MAP = str(builtin_map_path("turtlebot3_world"))


class Client:
    def __init__(self, endpoints: list[str]) -> None:
        doc = {
            "mode": "peer",
            "connect": {"endpoints": endpoints},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[float, bytes, bytes | None]]] = {}
        self.subs = [self.session.declare_subscriber(k, self._on) for k in ("tb3/**", "0/**")]

    def _on(self, s: zenoh.Sample) -> None:
        att = s.attachment.to_bytes() if s.attachment is not None else None
        with self.lock:
            self.samples.setdefault(str(s.key_expr), []).append(
                (time.monotonic(), s.payload.to_bytes(), att)
            )

    def json(self, key: str, since: float = 0.0) -> list[Any]:
        with self.lock:
            return [json.loads(p) for t, p, _ in self.samples.get(key, []) if t >= since]

    def raw(self, key_part: str) -> list[tuple[str, bytes, bytes | None]]:
        with self.lock:
            return [(k, p, a) for k, v in self.samples.items() if key_part in k for _, p, a in v]

    def rate(self, key: str, window: float) -> float:
        now = time.monotonic()
        with self.lock:
            return sum(1 for t, _, _ in self.samples.get(key, []) if t > now - window) / window

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _firmware(links: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "firmware_sim",
        "--opencr-link",
        str(links / "opencr"),
        "--lidar-link",
        str(links / "lidar"),
        "--world",
        MAP,
        *extra,
    ]


def _bridge(links: Path, port: int, *extra: str) -> list[str]:
    return [
        str(BIN / "tb3-bridge"),
        "run",
        "--opencr",
        str(links / "opencr"),
        "--lidar",
        str(links / "lidar"),
        "--initial-pose=-2.0,-0.5,0.0",
        "--zenoh-listen",
        f"tcp/127.0.0.1:{port}",
        "--zenoh-multicast",
        "off",
        *extra,
    ]


def _truth_at(gt: list[dict[str, float]], t: float) -> tuple[float, float, float] | None:
    stamps = np.array([g["stamp"] for g in gt])
    i = int(np.searchsorted(stamps, t))
    if i == 0 or i >= len(gt):
        return None
    a, b = gt[i - 1], gt[i]
    f = (t - a["stamp"]) / (b["stamp"] - a["stamp"])
    dyaw = math.remainder(b["yaw"] - a["yaw"], 2 * math.pi)
    return a["x"] + f * (b["x"] - a["x"]), a["y"] + f * (b["y"] - a["y"]), a["yaw"] + f * dyaw


def _drive(
    client: Client, seconds: float, command: Callable[[dict[str, float]], tuple[float, float]]
) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        gt = client.json("tb3/sim/ground_truth")
        if gt:
            v, w = command(gt[-1])
            client.session.put("tb3/cmd_vel", json.dumps({"linear": v, "angular": w}))
        time.sleep(0.1)


@dataclass
class TwoProcesses:
    """``python -m firmware_sim`` and ``tb3-bridge run`` as two processes, and a plain client
    of both on 127.0.0.1."""

    links: Path
    running: list[Proc]
    fw: Proc
    br: Proc
    client: Client


@pytest.fixture(scope="module")
def two(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TwoProcesses]:
    """Started once for the tests below, in their order (the start-up takes up to a minute on a
    loaded machine; the last test stops the bridge)."""
    links = tmp_path_factory.mktemp("links")
    fw_port, br_port = free_port(), free_port()
    with procs() as running:
        fw = Proc(
            _firmware(
                links, "--zenoh-listen", f"tcp/127.0.0.1:{fw_port}", "--zenoh-multicast", "off"
            )
        )
        running.append(fw)
        fw.wait_line("ready")
        zenoh_args = ["--zenoh-connect", f"tcp/127.0.0.1:{fw_port}", "--ros2", "rmw_zenoh"]
        br = Proc(_bridge(links, br_port, *zenoh_args, "--log-level", "info"))
        running.append(br)
        client = Client([f"tcp/127.0.0.1:{br_port}", f"tcp/127.0.0.1:{fw_port}"])
        try:
            wait_for_sync(lambda: client.rate("tb3/pose", 2.0) > 0, 60, "the first poses")
            yield TwoProcesses(links, running, fw, br, client)
        finally:
            client.close()


@dataclass(frozen=True)
class PatrolRun:
    """35 s of pure-pursuit patrol on the true pose, commanded over NS/cmd_vel."""

    start: dict[str, float]  # the true pose before
    driving_since: float  # time.monotonic()
    truth: list[dict[str, float]]  # every NS/sim/ground_truth sample so far
    progress_m: float  # along the patrol path


@pytest.fixture(scope="module")
def patrol_run(two: TwoProcesses) -> PatrolRun:
    patrol = default_patrol()
    start = two.client.json("tb3/sim/ground_truth")[-1]
    since = time.monotonic()
    _drive(two.client, 35.0, lambda g: patrol.command((g["x"], g["y"], g["yaw"])))
    return PatrolRun(start, since, two.client.json("tb3/sim/ground_truth"), patrol.progress_m)


@pytest.mark.timeout(120)
def test_a_pose_per_lidar_revolution_and_the_truth_at_25_hz(two: TwoProcesses) -> None:
    time.sleep(4.0)
    assert two.client.rate("tb3/pose", 4.0) >= 4.5, two.br.output()  # LDS-01: 5 revolutions/s
    assert two.client.rate("tb3/sim/ground_truth", 4.0) >= 20


@pytest.mark.timeout(150)
def test_cmd_vel_over_zenoh_moves_the_emulated_robot(patrol_run: PatrolRun) -> None:
    end, start = patrol_run.truth[-1], patrol_run.start
    moved = math.hypot(end["x"] - start["x"], end["y"] - start["y"])
    assert moved > 0.5 or patrol_run.progress_m > 3, (moved, patrol_run.progress_m)


@pytest.mark.timeout(150)
def test_after_convergence_the_pose_follows_the_truth(
    two: TwoProcesses, patrol_run: PatrolRun
) -> None:
    errors = []  # after the first 15 s of driving: convergence is not tracking
    for pose in two.client.json("tb3/pose", since=patrol_run.driving_since + 15.0):
        truth = _truth_at(patrol_run.truth, pose["stamp"])
        if truth is not None:
            errors.append(
                (
                    math.hypot(pose["x"] - truth[0], pose["y"] - truth[1]),
                    abs(math.remainder(pose["yaw"] - truth[2], 2 * math.pi)),
                )
            )
    err = np.array(errors)
    assert len(err) >= 80
    pos90, yaw90 = np.percentile(err[:, 0], 90), math.degrees(np.percentile(err[:, 1], 90))
    print(
        f"after convergence: position p50 {100 * np.median(err[:, 0]):.1f} cm, p90 {100 * pos90:.1f} cm, "
        f"max {100 * err[:, 0].max():.1f} cm; yaw p90 {yaw90:.2f} deg ({len(err)} poses)"
    )
    assert pos90 < 0.05 and yaw90 < 2.0
    assert err[:, 0].max() < 0.10


@pytest.mark.timeout(120)
def test_a_zero_cmd_vel_stops_the_robot_within_0_6_s(two: TwoProcesses) -> None:
    client = two.client
    _drive(client, 1.5, lambda _: (0.1, 0.3))  # moving first
    client.session.put("tb3/cmd_vel", '{"linear": 0.0, "angular": 0.0}')
    asked = time.time()
    time.sleep(2.0)
    gt = client.json("tb3/sim/ground_truth")
    final = gt[-1]
    moving = [
        g["stamp"]
        for g in gt
        if math.hypot(g["x"] - final["x"], g["y"] - final["y"]) > 1e-3
        or abs(math.remainder(g["yaw"] - final["yaw"], 2 * math.pi)) > 1e-3
    ]
    assert moving and moving[-1] - asked < 0.6


@pytest.mark.timeout(120)
def test_malformed_cmd_vel_is_rejected_and_counted(two: TwoProcesses) -> None:
    client = two.client
    before = _rejected(client)
    for bad in (
        b"{",
        b'{"linear": "x", "angular": 0}',
        b'{"linear": NaN, "angular": 0}',
        b'{"linear": 1e300, "angular": 0}',
    ):
        client.session.put("tb3/cmd_vel", bad)
    wait_for_sync(lambda: _rejected(client) >= before + 4, 5, "4 more rejections in NS/status")


@pytest.mark.timeout(120)
def test_rmw_zenoh_keys_attachments_frames_and_tokens(two: TwoProcesses) -> None:
    _check_rmw_zenoh(two.client)


@pytest.mark.timeout(120)
def test_a_dead_emulator_is_reported_and_odometry_poses_go_on(two: TwoProcesses) -> None:
    client = two.client
    assert two.fw.stop(signal.SIGTERM) == 0
    wait_for_sync(
        lambda: not _device(client, "lidar").get("connected", True), 10, "lidar reported down"
    )
    wait_for_sync(lambda: _last_pose_source(client) == "odometry", 10, "odometry-only poses")
    time.sleep(1.5)
    assert client.rate("tb3/pose", 1.0) >= 3.0  # the stream goes on, from odometry alone


@pytest.mark.timeout(150)
def test_a_restarted_emulator_is_reconnected_and_scan_poses_resume(two: TwoProcesses) -> None:
    client = two.client
    if two.fw.p.poll() is None:  # run on its own: the emulator has not died yet
        two.fw.stop(signal.SIGTERM)
    two.fw = Proc(_firmware(two.links))
    two.running.append(two.fw)
    two.fw.wait_line("ready")
    wait_for_sync(
        lambda: (
            _device(client, "lidar").get("connected") and _device(client, "wheels").get("connected")
        ),
        30,
        "devices reconnected",
    )
    wait_for_sync(lambda: _last_pose_source(client) == "mcl", 15, "scan-based poses again")
    time.sleep(3.0)
    assert client.rate("tb3/pose", 2.0) >= 4.5
    assert (
        _device(client, "lidar")["reconnects"] >= 1 and _device(client, "wheels")["reconnects"] >= 1
    )


@pytest.mark.timeout(120)
def test_ctrl_c_stops_the_bridge_in_order_with_status_0(two: TwoProcesses) -> None:
    assert two.br.p.poll() is None, two.br.output()  # the bridge never exits on its own
    assert two.br.stop(signal.SIGINT) == 0, two.br.output()
    lines = two.br.lines
    motors = [i for i, ln in enumerate(lines) if "wheels stopped (cmd_vel 0)" in ln]
    lidar = [i for i, ln in enumerate(lines) if "lidar stopped ('e' sent)" in ln]
    assert motors and lidar and motors[-1] < lidar[-1], two.br.output()
    assert any("stopped (motors at 0, lidar stopped, Zenoh closed)" in ln for ln in lines)


def _status(client: Client) -> dict[str, Any]:
    got = client.json("tb3/status")
    return got[-1] if got else {}


def _device(client: Client, name: str) -> dict[str, Any]:
    return _status(client).get("devices", {}).get(name, {})


def _last_pose_source(client: Client) -> str | None:
    return _status(client).get("estimator", {}).get("pose_source")


def _rejected(client: Client) -> int:
    inbound = _status(client).get("zenoh", {}).get("inbound", {}).get("cmd_vel", {})
    return sum(inbound.get("rejected", {}).values())


def _check_rmw_zenoh(client: Client) -> None:
    poses = client.raw("0/amcl_pose/geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_")
    assert len(poses) >= 10
    json_stamps = {round(p["stamp"], 6) for p in client.json("tb3/pose")}
    seqs = []
    for _, payload, att in poses[-20:]:
        msg = TS.deserialize_cdr(payload, "geometry_msgs/msg/PoseWithCovarianceStamped")
        assert msg.header.frame_id == "map"
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        assert round(stamp, 6) in json_stamps  # the same pose, the same stamp, both encodings
        assert att is not None
        seqs.append(Attachment.decode(att).sequence_number)
    assert all(
        b > a for a, b in zip(seqs, seqs[1:], strict=False)
    )  # increasing (DROP may skip one)
    _, odom, _ = client.raw("0/odom/nav_msgs::msg::dds_::Odometry_/")[-1]
    msg = TS.deserialize_cdr(odom, "nav_msgs/msg/Odometry")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_footprint")
    _, scan, _ = client.raw("0/scan/sensor_msgs::msg::dds_::LaserScan_/")[-1]
    msg = TS.deserialize_cdr(scan, "sensor_msgs/msg/LaserScan")
    assert (
        msg.header.frame_id == "base_scan"
        and len(msg.ranges) == 360
        and msg.range_max == pytest.approx(3.5)
    )
    tokens = [
        str(r.ok.key_expr)
        for r in client.session.liveliness().get("@ros2_lv/0/**", timeout=3.0)
        if r.ok
    ]
    assert any("/NN/%/%/tb3_bridge" in t for t in tokens)
    for topic in ("amcl_pose", "odom", "scan", "particlecloud", "map"):
        assert any(f"/MP/%/%/tb3_bridge/%{topic}/" in t for t in tokens), topic


@pytest.mark.timeout(180)
def test_ros2_bridge_layout_between_two_processes(tmp_path: Path) -> None:
    br_port = free_port()
    with procs() as running:
        fw = Proc(_firmware(tmp_path))
        running.append(fw)
        fw.wait_line("ready")
        br = Proc(_bridge(tmp_path, br_port, "--ros2", "bridge"))
        running.append(br)
        client = Client([f"tcp/127.0.0.1:{br_port}"])
        try:
            wait_for_sync(lambda: len(client.raw("tb3/amcl_pose")) >= 5, 60, "CDR poses")
            wait_for_sync(lambda: _device(client, "wheels").get("connected"), 10, "OpenCR")
            time.sleep(1.0)
            odom_before = client.json("tb3/odom")[-1]
            end = time.monotonic() + 2.0
            while time.monotonic() < end:  # a ROS 2 Twist on the zenoh-bridge-ros2dds key moves it
                client.session.put("tb3/cmd_vel_ros", encode_twist(0.1, 0.0))
                time.sleep(0.1)
            odom_after = client.json("tb3/odom")[-1]
            assert odom_after["x"] - odom_before["x"] > 0.05
            json_stamps = {round(p["stamp"], 6) for p in client.json("tb3/pose")}
            for _, payload, _ in client.raw("tb3/amcl_pose")[-5:]:
                msg = TS.deserialize_cdr(payload, "geometry_msgs/msg/PoseWithCovarianceStamped")
                assert msg.header.frame_id == "map"
                assert (
                    round(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, 6) in json_stamps
                )
            # the map is latched: a late joiner pulls it from the publisher's cache
            replies = client.session.get(
                "tb3/map/@adv/**", accept_replies=zenoh.ReplyKeyExpr.ANY, timeout=5.0
            )
            maps = [r.ok.payload.to_bytes() for r in replies if r.ok is not None]
            assert len(maps) == 1
            grid = TS.deserialize_cdr(maps[0], "nav_msgs/msg/OccupancyGrid")
            assert grid.header.frame_id == "map" and (grid.info.width, grid.info.height) == (
                384,
                384,
            )
            assert grid.info.resolution == pytest.approx(0.05)
            checks = {
                "tb3/odom_ros": ("nav_msgs/msg/Odometry", "odom"),
                "tb3/scan_ros": ("sensor_msgs/msg/LaserScan", "base_scan"),
                "tb3/particlecloud": ("geometry_msgs/msg/PoseArray", "map"),
            }
            wait_for_sync(lambda: all(client.raw(k) for k in checks), 10, "every ROS key")
            for key, (typename, frame) in checks.items():
                _, payload, _ = client.raw(key)[-1]
                assert TS.deserialize_cdr(payload, typename).header.frame_id == frame, key
        finally:
            client.close()
        assert br.stop() == 0


@pytest.mark.timeout(120)
def test_sim_command_duration_json_summary(tmp_path: Path) -> None:
    out = subprocess.run(
        [
            str(BIN / "tb3-bridge"),
            "sim",
            "--view",
            "off",  # the default web view's port may be taken on this machine
            "--duration",
            "12",
            "--json",
            "--zenoh-multicast",
            "off",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        capture_output=True,
        text=True,
        timeout=100,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    lines = [json.loads(ln) for ln in out.stdout.splitlines() if ln.startswith("{")]
    summary = lines[-1]["summary"]
    assert summary["poses"] >= 45 and summary["pose_rate_hz"] >= 4.0
    assert summary["rms_position_error_m"] is not None and summary["latency_ms"]["p50"] is not None
    status = [ln for ln in lines[:-1] if "t" in ln]
    assert status and {"true", "estimate", "error"} <= set(status[-1])


@pytest.mark.timeout(120)
def test_sim_ends_cleanly_on_ctrl_c(tmp_path: Path) -> None:
    argv = [
        str(BIN / "tb3-bridge"),
        "sim",
        "--view",
        "off",
        "--zenoh-multicast",
        "off",
        "--zenoh-listen",
        f"tcp/127.0.0.1:{free_port()}",
    ]
    # the sim's own temporary directory, so other sims on the machine cannot be mistaken for it
    tmp_root = tmp_path / "tmp"
    tmp_root.mkdir()
    before = set(tmp_root.glob("tb3-sim-*"))
    with procs() as running:
        sim = Proc(argv, env={**os.environ, "TMPDIR": str(tmp_root)})
        running.append(sim)
        sim.wait_line("tb3-bridge sim:")
        wait_for_sync(
            lambda: any(" err " in ln for ln in sim.lines), 60, "a status line with the error"
        )
        links = set(tmp_root.glob("tb3-sim-*")) - before  # the PTY links of this run
        assert links and all((d / "opencr").is_symlink() for d in links)
        assert sim.stop(signal.SIGINT, timeout=30) == 0, sim.output()
        assert any(ln.startswith("Ran ") for ln in sim.lines), sim.output()
        assert not [d for d in links if d.exists()]  # links removed on the way out
