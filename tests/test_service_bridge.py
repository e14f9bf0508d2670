"""The service in one process against the byte-level emulator on real PTYs, over real Zenoh.

EmulatedRobot (OpenCR + LDS-01 on PTYs) ↔ the real serial drivers ↔ BridgeService ↔ Zenoh on
127.0.0.1 ↔ a plain client session. What a user would notice: a pose per scan at the scan
rate, health on NS/status, velocity commands obeyed and stopped in time, a lidar or OpenCR
pulled out and plugged back in, an ordered shutdown.
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import zenoh
from bridge_helpers import free_port
from waiting import wait_for

from bridge.config import load_config
from bridge.net.payloads import InitialPoseCommand
from bridge.net.zenoh_io import close_session, loopback_config, open_session
from bridge.service.core import BridgeService
from estimator.maps import builtin_map_path, load_map
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig

pytestmark = pytest.mark.timeout(90)


@dataclass
class Client:
    """A plain Zenoh client of the bridge: records every sample per key."""

    session: zenoh.Session
    samples: dict[str, list[tuple[float, Any]]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self.lock:
            self.samples.setdefault(key, []).append(
                (time.monotonic(), json.loads(sample.payload.to_bytes()))
            )

    def get(self, key: str) -> list[tuple[float, Any]]:
        with self.lock:
            return list(self.samples.get(key, []))

    def last(self, key: str) -> Any:
        got = self.get(key)
        return got[-1][1] if got else None

    def rate(self, key: str, window_s: float) -> float:
        now = time.monotonic()
        return sum(1 for t, _ in self.get(key) if t > now - window_s) / window_s


@dataclass
class Rig:
    emu: EmulatedRobot
    service: BridgeService
    client: Client
    stop: asyncio.Event
    task: asyncio.Task[None]


@asynccontextmanager
async def rig(tmp_path: Path, **overrides: Any) -> AsyncIterator[Rig]:
    grid = load_map(builtin_map_path("turtlebot3_world"))
    ecfg = EmulatorConfig(
        opencr_link=tmp_path / "opencr",
        lidar_link=tmp_path / "lidar",
        world=str(builtin_map_path()),
    )
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    async with EmulatedRobot(ecfg) as emu:
        bridge_session = open_session(loopback_config(listen=[endpoint]))
        client_session = open_session(loopback_config(connect=[endpoint]))
        sub = None
        try:
            cfg = load_config(
                "run",
                {
                    "devices.opencr": str(tmp_path / "opencr"),
                    "devices.lidar": str(tmp_path / "lidar"),
                    **overrides,
                },
            )
            service = BridgeService(
                cfg, bridge_session, grid, initial_pose=InitialPoseCommand(-2.0, -0.5, 0.0)
            )
            client = Client(client_session)
            sub = client_session.declare_subscriber("tb3/**", client.on)
            stop = asyncio.Event()
            task = asyncio.create_task(service.run(stop))
            try:
                await wait_for(
                    lambda: client.rate("tb3/pose", 1.0) > 0, timeout=30, what="the first poses"
                )
                yield Rig(emu, service, client, stop, task)
            finally:
                stop.set()
                await asyncio.wait_for(task, 20)
        finally:
            if sub is not None:
                sub.undeclare()
            close_session(client_session)
            close_session(bridge_session)


async def _keep_sending(
    session: zenoh.Session, payload: str, seconds: float, rate_hz: float = 10.0
) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.put("tb3/cmd_vel", payload)
        await asyncio.sleep(1.0 / rate_hz)


async def test_a_pose_per_scan_status_latency_and_ordered_shutdown(tmp_path: Path) -> None:
    async with rig(tmp_path) as r:
        await asyncio.sleep(3.0)
        assert r.client.rate("tb3/pose", 2.0) >= 4.5  # LDS-01: 5 revolutions a second
        seqs = [p["seq"] for _, p in r.client.get("tb3/pose")]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        assert (
            r.client.rate("tb3/odom", 2.0) >= 12
        )  # OpenCR read at 20 Hz (margin for a loaded machine)
        assert r.client.rate("tb3/scan", 2.0) >= 4.5
        pose = r.client.last("tb3/pose")
        truth = r.emu.ground_truth()
        assert abs(pose["stamp"] - truth[0]) < 1.0 and pose["frame_id"] == "map"
        # malformed commands are refused and counted, the service keeps going
        for bad in ('{"linear": NaN, "angular": 0}', "not json", '{"linear": 99, "angular": 0}'):
            r.client.session.put("tb3/cmd_vel", bad)
        await wait_for(
            lambda: _rejected(r.client.last("tb3/status")) >= 3,
            timeout=5,
            what="rejections in status",
        )
        status = r.client.last("tb3/status")
        assert status["devices"]["wheels"]["connected"] and status["devices"]["lidar"]["connected"]
        assert status["model"] == "burger"  # from the OpenCR's model information (address 2)
        assert status["estimator"]["ready"] and status["estimator"]["pose_source"] == "mcl"
        assert status["pose"]["latency_ms"]["p50"] < 200
        assert status["pose"]["rate_hz"] >= 4.5
        lidar = r.emu.devices["lidar"]
        opencr = r.emu.devices["opencr"]
        r.stop.set()
        await asyncio.wait_for(r.task, 20)
        # ordered shutdown: motors at zero (as turtlebot3_node does), the lidar told 'e'
        assert opencr.cmd_velocity == (0.0, 0.0)
        assert lidar.commands["stop"] >= 1 and not lidar.streaming
        # the bridge's token is gone: its undeclaration reaches the other session asynchronously
        # (a liveliness query right after the shutdown may still find it on a loaded machine)
        def token_gone() -> bool:
            alive = r.client.session.liveliness().get("tb3/alive/**", timeout=1.0)
            return not [x for x in alive if x.ok is not None]

        await wait_for(token_gone, timeout=10, what="the bridge's liveliness token to go")


def _rejected(status: dict[str, Any] | None) -> int:
    if not status:
        return 0
    inbound = status["zenoh"]["inbound"].get("cmd_vel", {})
    return sum(inbound.get("rejected", {}).values())


async def test_cmd_vel_moves_the_robot_and_stopping_stops_it_in_time(tmp_path: Path) -> None:
    async with rig(tmp_path) as r:
        await wait_for(r.service.wheels_ready, timeout=10, what="OpenCR ready")
        start = r.emu.ground_truth()
        await _keep_sending(r.client.session, '{"linear": 0.1, "angular": 0.0}', 1.5)
        moving = r.emu.robot.body_velocity
        assert moving[0] == pytest.approx(0.1, abs=0.02)
        r.client.session.put("tb3/cmd_vel", '{"linear": 0.0, "angular": 0.0}')
        asked = time.monotonic()
        await wait_for(
            lambda: r.emu.robot.body_velocity == (0.0, 0.0), timeout=2.0, what="the robot to stop"
        )
        assert time.monotonic() - asked < 0.6
        end = r.emu.ground_truth()
        assert end[1] - start[1] > 0.1  # it drove forward (yaw 0: along +x)
        # silence is a stop too: the 0.5 s velocity deadman
        await _keep_sending(r.client.session, '{"linear": 0.0, "angular": 1.0}', 0.5)
        assert r.emu.robot.body_velocity[1] > 0.5
        went_quiet = time.monotonic()
        await wait_for(
            lambda: r.emu.robot.body_velocity == (0.0, 0.0), timeout=3.0, what="the deadman"
        )
        assert time.monotonic() - went_quiet < 1.0


@pytest.mark.slow
async def test_lidar_pulled_out_poses_from_odometry_then_recovery(tmp_path: Path) -> None:
    async with rig(tmp_path) as r:
        await asyncio.sleep(1.0)
        r.emu.unplug("lidar")
        await wait_for(
            lambda: r.service.last_pose is not None and r.service.last_pose.source == "odometry",
            timeout=5,
            what="odometry-only poses",
        )
        await asyncio.sleep(1.5)
        assert r.client.rate("tb3/pose", 1.0) >= 3.0  # the pose stream goes on, from odometry alone
        await wait_for(
            lambda: (
                not (r.client.last("tb3/status") or {})
                .get("devices", {})
                .get("lidar", {})
                .get("connected", True)
            ),
            timeout=5,
            what="the lidar reported down",
        )
        assert r.client.last("tb3/status")["estimator"]["pose_source"] == "odometry"
        r.emu.plug("lidar")
        await wait_for(
            lambda: r.service.last_pose is not None and r.service.last_pose.source == "mcl",
            timeout=15,
            what="scans again",
        )
        await wait_for(
            lambda: (r.client.last("tb3/status") or {})["devices"]["lidar"]["reconnects"] >= 1,
            timeout=5,
            what="reconnect count",
        )
        await asyncio.sleep(1.5)
        assert r.client.rate("tb3/pose", 1.0) >= 4.0


@pytest.mark.slow
async def test_opencr_pulled_out_is_reported_and_reconnects(tmp_path: Path) -> None:
    async with rig(tmp_path) as r:
        r.emu.unplug("opencr")
        await wait_for(
            lambda: (
                not (r.client.last("tb3/status") or {})
                .get("devices", {})
                .get("wheels", {})
                .get("connected", True)
            ),
            timeout=10,
            what="the OpenCR reported down",
        )
        assert r.client.rate("tb3/pose", 1.0) >= 3.0  # scans still give poses (odometry frozen)
        r.emu.plug("opencr")
        await wait_for(
            lambda: (r.client.last("tb3/status") or {})["devices"]["wheels"]["connected"],
            timeout=15,
            what="reconnected",
        )
        assert r.client.last("tb3/status")["devices"]["wheels"]["reconnects"] >= 1
        await wait_for(
            lambda: r.client.rate("tb3/odom", 1.0) >= 15, timeout=5, what="odometry again"
        )


async def test_initialpose_over_zenoh_reinitialises_the_filter(tmp_path: Path) -> None:
    async with rig(tmp_path, **{"estimator.particles": 800}) as r:
        assert r.service.localizer is not None
        before = r.service.localizer.initializations
        r.client.session.put("tb3/initialpose", '{"global": true}')
        await wait_for(
            lambda: (
                r.service.localizer is not None
                and r.service.localizer.initializations == before + 1
            ),
            timeout=5,
            what="global initialisation",
        )
        pose = r.client.last("tb3/pose")
        await wait_for(
            lambda: r.client.last("tb3/pose")["seq"] > pose["seq"] + 1,
            timeout=5,
            what="poses after",
        )
        r.client.session.put("tb3/initialpose", json.dumps({"x": -2.0, "y": -0.5, "yaw": 0.0}))
        await wait_for(
            lambda: (
                r.service.localizer is not None
                and r.service.localizer.initializations == before + 2
            ),
            timeout=5,
            what="pose initialisation",
        )
        seq = r.client.last("tb3/pose")["seq"]
        await wait_for(
            lambda: r.client.last("tb3/pose")["seq"] > seq + 2, timeout=5, what="poses after"
        )
        pose = r.client.last("tb3/pose")
        assert abs(pose["x"] + 2.0) < 0.5 and abs(pose["y"] + 0.5) < 0.5  # around the given pose
