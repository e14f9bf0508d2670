"""A fleet as separate processes through one router, on loopback with scouting off:
``tb3-bridge router``, one ``python -m firmware_sim --robots 3`` (three robots in one world),
three ``tb3-bridge run --zenoh-mode client`` bridges, ``tb3-bridge fleet --json``, and this
test's own Zenoh client (also a client of the router) subscribed on ``*/pose`` and friends.

One module-scoped start-up; the tests run in file order, each checking one behaviour: rates and
accuracy per robot, a robot's scan showing another robot, cmd_vel staying with its robot (and
wildcard puts refused), the router restarting under running robots, and a killed bridge leaving
the fleet table. The emulated lidar senses the built-in TurtleBot3 World map (the map the
bridges localize on), as in tests/test_sim_e2e.py.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from bridge_helpers import free_port
from procs import Proc
from waiting import wait_for_sync

from drivers.tb3_models import model_by_name
from estimator.maps import builtin_map_path
from firmware_sim.fleet_world import FOOTPRINTS

pytestmark = [pytest.mark.slow]
BIN = Path(sys.executable).parent
MAP = str(builtin_map_path("turtlebot3_world"))
# tb3_1 looks along +x at tb3_2, which faces it 1 m away; tb3_3 stands far off. Along tb3_1's
# heading the map itself has nothing within the LDS-01's 3.5 m (its ray leaves the arena).
POSES = {"tb3_1": (-2.0, -0.5, 0.0), "tb3_2": (-1.0, -0.5, math.pi), "tb3_3": (1.5, 1.5, 0.0)}
NAMES = list(POSES)


class FleetClient:
    """This test's Zenoh client: every robot's pose, truth, scan and status, timestamped."""

    # one robot's scans only: decoding every robot's 5 Hz scans would load the test itself
    KEYS = ("*/pose", "*/sim/ground_truth", "tb3_1/scan", "*/status")

    def __init__(self, endpoint: str) -> None:
        doc = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[float, dict[str, Any]]]] = {}
        self.subs = [self.session.declare_subscriber(k, self._on) for k in self.KEYS]

    def _on(self, sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.samples.setdefault(str(sample.key_expr), []).append((time.monotonic(), doc))

    def docs(self, key: str, since: float = 0.0) -> list[dict[str, Any]]:
        with self.lock:
            return [d for t, d in self.samples.get(key, []) if t >= since]

    def last(self, key: str) -> dict[str, Any] | None:
        with self.lock:
            got = self.samples.get(key)
            return got[-1][1] if got else None

    def put(self, key: str, doc: dict[str, Any]) -> None:
        self.session.put(key, json.dumps(doc))

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


@dataclass
class Fleet:
    endpoint: str
    router: Proc
    emulator: Proc
    bridges: dict[str, Proc]
    client: FleetClient
    procs: list[Proc]

    def start_router(self) -> Proc:
        self.router = _start(self.procs, _router(self.endpoint), "listening on")
        return self.router


def _router(endpoint: str) -> list[str]:
    return [str(BIN / "tb3-bridge"), "router", "--listen", endpoint, "--zenoh-multicast", "off"]


def _client_flags(endpoint: str) -> list[str]:
    return ["--zenoh-mode", "client", "--zenoh-connect", endpoint, "--zenoh-multicast", "off"]


def _start(procs: list[Proc], argv: list[str], ready: str, timeout: float = 60.0) -> Proc:
    proc = Proc(argv)
    procs.append(proc)
    proc.wait_line(ready, timeout)
    return proc


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    links = tmp_path_factory.mktemp("fleet-links")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    procs: list[Proc] = []
    client: FleetClient | None = None
    try:
        router = _start(procs, _router(endpoint), "listening on")
        poses = ";".join(",".join(str(v) for v in p) for p in POSES.values())
        emulator = _start(
            procs,
            [
                sys.executable,
                "-m",
                "firmware_sim",
                "--link-dir",
                str(links),
                "--robots",
                "3",
                f"--start-poses={poses}",
                "--world",
                MAP,
                "--zenoh-connect",
                endpoint,
                "--zenoh-multicast",
                "off",
            ],  # fmt: skip
            "true pose on tb3_3/sim/ground_truth",
        )
        bridges = {}
        for name, (x, y, yaw) in POSES.items():
            argv = [
                str(BIN / "tb3-bridge"), "run", "--namespace", name,
                "--opencr", str(links / name / "opencr"), "--lidar", str(links / name / "lidar"),
                f"--initial-pose={x},{y},{yaw}", "--json", *_client_flags(endpoint),
            ]  # fmt: skip
            bridges[name] = Proc(argv)
            procs.append(bridges[name])
        client = FleetClient(endpoint)
        yield Fleet(endpoint, router, emulator, bridges, client, procs)
    finally:
        if client is not None:
            client.close()
        for p in reversed(procs):
            p.stop(signal.SIGINT if p.p.poll() is None else signal.SIGKILL, timeout=20)


def _truth_at(client: FleetClient, name: str, stamp: float) -> dict[str, Any]:
    truths = client.docs(f"{name}/sim/ground_truth")
    assert truths, f"no ground truth of {name}"
    return min(truths, key=lambda d: abs(d["stamp"] - stamp))


def _wait_all_posing(fleet: Fleet, timeout: float) -> None:
    start = time.monotonic()
    try:
        wait_for_sync(
            lambda: all(len(fleet.client.docs(f"{n}/pose", since=start)) >= 5 for n in NAMES),
            timeout,
            "poses from every robot",
        )
    except AssertionError as exc:
        got = {n: len(fleet.client.docs(f"{n}/pose", since=start)) for n in NAMES}
        logs = "\n".join(f"--- {n}:\n{p.output()}" for n, p in fleet.bridges.items())
        emulator = fleet.emulator.output()
        raise AssertionError(f"{exc}: {got}\n{logs}\n--- emulator:\n{emulator}") from None


@pytest.mark.timeout(240)
def test_every_robot_poses_at_full_rate_near_its_own_truth(fleet: Fleet) -> None:
    _wait_all_posing(fleet, 120)
    time.sleep(3.0)  # past the start-up: five processes importing at once on two cores
    window = 6.0
    start = time.monotonic()
    time.sleep(window)
    for name in NAMES:
        poses = fleet.client.docs(f"{name}/pose", since=start)
        status = fleet.client.last(f"{name}/status") or {}
        lidar = status.get("devices", {}).get("lidar", {})
        seen = f"lidar {lidar.get('rate_hz')} Hz, estimator {status.get('estimator', {})}"
        assert len(poses) / window >= 4.5, f"{name}: {len(poses) / window:.1f} Hz ({seen[:400]})"
        for pose in poses:
            truth = _truth_at(fleet.client, name, pose["stamp"])
            err = math.hypot(pose["x"] - truth["x"], pose["y"] - truth["y"])
            assert err < 0.10, f"{name} at {pose['stamp']}: {100 * err:.1f} cm from its truth"


def test_a_robots_scan_shows_the_other_robot_where_it_is(fleet: Fleet) -> None:
    scan = fleet.client.last("tb3_1/scan")
    assert scan is not None
    # tb3_1's laser (base_scan on its centre line) to tb3_2's front face, straight ahead
    laser_x = POSES["tb3_1"][0] + model_by_name("burger").laser_pose[0]
    face_x = FOOTPRINTS["burger"].corners(POSES["tb3_2"])[:, 0].min()
    expected = face_x - laser_x
    ahead = [
        r
        for i, r in enumerate(scan["ranges"])
        if r is not None
        and abs(math.remainder(scan["angle_min"] + i * scan["angle_increment"], math.tau)) < 0.05
    ]
    assert ahead, "no valid beam straight ahead of tb3_1"
    ahead.sort()
    assert abs(ahead[len(ahead) // 2] - expected) < 0.05, (ahead, expected)


def _yaw(client: FleetClient, name: str) -> float:
    truth = client.last(f"{name}/sim/ground_truth")
    assert truth is not None
    return float(truth["yaw"])


def _wait_standing(client: FleetClient, name: str) -> None:
    """Stop the robot until its true heading holds still over half a second of the emulator's
    time (a starved emulator's truth does not move either: its stamps must advance)."""

    def standing() -> bool:
        client.put(f"{name}/cmd_vel", {"linear": 0.0, "angular": 0.0})
        first = client.last(f"{name}/sim/ground_truth")
        time.sleep(0.5)
        last = client.last(f"{name}/sim/ground_truth")
        if first is None or last is None or last["stamp"] - first["stamp"] < 0.4:
            return False
        return abs(math.remainder(last["yaw"] - first["yaw"], math.tau)) < 0.002

    wait_for_sync(standing, 10, f"{name} to stand still")


def _inbound(client: FleetClient, name: str) -> dict[str, Any]:
    status = client.last(f"{name}/status")
    assert status is not None
    return dict(status["zenoh"]["inbound"].get("cmd_vel", {}))


def test_cmd_vel_moves_only_its_own_robot_and_wildcards_are_refused(fleet: Fleet) -> None:
    c = fleet.client

    def wheels_ready() -> bool:  # a stalled wheel link refuses commands (docs/wheel_sources.md)
        status = c.last("tb3_2/status")
        return bool(status and status["devices"]["wheels"].get("ready"))

    wait_for_sync(wheels_ready, 30, "tb3_2's wheels to take commands")
    before = {n: _yaw(c, n) for n in NAMES}
    deadline = time.monotonic() + 3.0  # about 3 rad at 1 rad/s, ramps and losses aside
    while time.monotonic() < deadline:  # 10 Hz, inside the OpenCR's 0.5 s velocity deadman
        c.put("tb3_2/cmd_vel", {"linear": 0.0, "angular": 1.0})
        time.sleep(0.1)
    c.put("tb3_2/cmd_vel", {"linear": 0.0, "angular": 0.0})
    _wait_standing(c, "tb3_2")
    turned = {n: abs(math.remainder(_yaw(c, n) - before[n], math.tau)) for n in NAMES}
    assert turned["tb3_2"] > 0.5, (turned, _inbound(c, "tb3_2"))
    assert turned["tb3_1"] < 0.01 and turned["tb3_3"] < 0.01, turned

    still = {n: _yaw(c, n) for n in NAMES}
    for key in ("*/cmd_vel", "**", "tb3_$*/cmd_vel"):
        for _ in range(5):
            c.put(key, {"linear": 0.0, "angular": 1.0})
            time.sleep(0.1)
    wait_for_sync(
        lambda: all(_inbound(c, n).get("rejected", {}).get("wildcard", 0) >= 15 for n in NAMES),
        10,
        "every bridge to count the 15 wildcard puts",
    )
    time.sleep(0.5)
    _wait_standing(c, "tb3_2")  # a wildcard that got through would have kept it turning
    moved = {n: abs(math.remainder(_yaw(c, n) - still[n], math.tau)) for n in NAMES}
    assert all(m < 0.01 for m in moved.values()), moved


@pytest.mark.timeout(120)
def test_router_restart_every_robot_reconnects_by_itself(fleet: Fleet) -> None:
    pids = {n: p.p.pid for n, p in fleet.bridges.items()}
    fleet.router.stop(signal.SIGKILL, timeout=5)
    time.sleep(1.0)
    fleet.start_router()
    back = time.monotonic()
    wait_for_sync(
        lambda: all(fleet.client.docs(f"{n}/pose", since=back) for n in NAMES),
        5.0,
        "poses from every robot through the new router",
    )
    assert {n: p.p.pid for n, p in fleet.bridges.items()} == pids
    assert all(p.p.poll() is None for p in fleet.bridges.values())


@pytest.mark.timeout(120)
def test_a_killed_bridge_leaves_the_fleet_table_within_2s(fleet: Fleet) -> None:
    view = _start(
        fleet.procs,
        [
            str(BIN / "tb3-bridge"),
            "fleet",
            "--json",
            "--period",
            "0.1",
            *_client_flags(fleet.endpoint),
        ],  # fmt: skip
        '"robots"',
    )

    def rows() -> list[dict[str, Any]]:
        for line in reversed(view.lines):
            if line.startswith("{"):
                return list(json.loads(line)["robots"])
        return []

    def listed() -> list[str]:
        return [r["name"] for r in rows()]

    wait_for_sync(
        lambda: listed() == NAMES and all(r["devices"] and r["pose"] for r in rows()),
        20,
        "the fleet table to list the three robots with their poses and devices",
    )
    fleet.bridges["tb3_3"].stop(signal.SIGKILL, timeout=5)
    killed = time.monotonic()
    wait_for_sync(lambda: listed() == ["tb3_1", "tb3_2"], 5, "tb3_3 to leave the table")
    assert time.monotonic() - killed < 2.0
    assert all(set(r["devices"]) == {"wheels", "lidar"} for r in rows()), rows()
    # the others carry on: new poses keep coming, and they stay in the table
    since = time.monotonic()
    wait_for_sync(
        lambda: all(len(fleet.client.docs(f"{n}/pose", since=since)) >= 5 for n in NAMES[:2]),
        5,
        "poses from tb3_1 and tb3_2 after tb3_3 died",
    )
    assert listed() == ["tb3_1", "tb3_2"]
