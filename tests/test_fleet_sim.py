"""Many emulated robots in one world: ``python -m firmware_sim --robots N --link-dir DIR``.

The process tests run one 3-robot emulator (lidar noise off) and talk to it the way clients
do: the ROBOTIS DYNAMIXEL SDK on each OpenCR link, raw LDS-01 bytes on each lidar link,
ground truth over Zenoh on loopback with scouting off. The rest checks the shared world,
the start-pose rules and the per-robot CAN rule in-process.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import dynamixel_sdk as sdk
import numpy as np
import pytest
import serial
import zenoh
from bridge_helpers import free_port
from procs import Proc

from drivers import lds01
from firmware_sim.__main__ import main
from firmware_sim.emulator import EmulatorConfig
from firmware_sim.fleet import (
    EmulatedFleet,
    FleetConfig,
    robot_can_spec,
    robot_names,
    robot_seed,
)
from firmware_sim.fleet_world import (
    FOOTPRINTS,
    POSE_SLOT_S,
    FleetWorld,
    Footprint,
    RobotBody,
)
from firmware_sim.lidar_noise import LidarNoise
from firmware_sim.start_poses import (
    DEFAULT_GAP_M,
    WALL_MARGIN_M,
    check_start_poses,
    spread_start_poses,
)
from firmware_sim.world import GeometryWorld, load_world

ROOT = Path(__file__).resolve().parents[1]
# tb3_1 looks along +x at tb3_2, which faces it 1 m away; tb3_3 stands far off.
POSES = {"tb3_1": (-2.0, -0.5, 0.0), "tb3_2": (-1.0, -0.5, math.pi), "tb3_3": (1.5, 1.5, 0.0)}


@dataclass
class FleetProcess:
    proc: Proc
    link_dir: Path
    endpoint: str


@pytest.fixture(scope="module")
def fleet_process(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FleetProcess]:
    link_dir = tmp_path_factory.mktemp("fleet")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    poses = ";".join(",".join(str(v) for v in p) for p in POSES.values())
    proc = Proc([
        sys.executable, "-m", "firmware_sim", "--link-dir", str(link_dir), "--robots", "3",
        f"--start-poses={poses}", "--lidar-noise", "off", "--seed", "3",
        "--zenoh-listen", endpoint, "--zenoh-multicast", "off",
    ])  # fmt: skip
    links = [link_dir / n / d for n in POSES for d in ("opencr", "lidar")]
    try:
        proc.wait_paths(links, 60)
        yield FleetProcess(proc, link_dir, endpoint)
    finally:
        proc.stop(signal.SIGTERM, timeout=30)
    assert not any(p.exists() for p in links), "links left behind"


def open_opencr(path: Path) -> tuple[sdk.PortHandler, sdk.PacketHandler]:
    port = sdk.PortHandler(str(path))
    assert port.openPort() and port.setBaudRate(1_000_000)
    return port, sdk.PacketHandler(2.0)


def sdk_call(call, *args, patience_s: float = 1.0):  # type: ignore[no-untyped-def]
    """An SDK request, asked again while its reply times out, for up to ``patience_s``.

    The SDK waits about 34 ms for a reply (its USB latency timer allowance). On this 2-core
    host shared by many jobs, the emulator process is sometimes not scheduled for 100-200 ms,
    mostly just after it has streamed a lidar (the kernel's fair scheduler then lets the
    others catch up), so a request that timed out is repeated, as the TurtleBot3 node and
    drivers/dynamixel/client.py do. Every request used here is idempotent; what the tests
    check is what the devices answer, not how fast.
    """
    deadline = time.monotonic() + patience_s
    while True:
        out = call(*args)
        result = out[1] if call.__name__ == "ping" else out[0]
        if result != sdk.COMM_RX_TIMEOUT or time.monotonic() > deadline:
            return out


def read_revolution(path: Path, timeout_s: float = 30.0) -> np.ndarray:
    """(360,) ranges in metres by ROS angle (degrees), from packets of any revolution."""
    codec = lds01.LDS01Codec(checksum="strict")
    ranges = np.full(lds01.READINGS_PER_REVOLUTION, np.nan)
    seen: set[int] = set()
    with serial.Serial(str(path), lds01.BAUDRATE, timeout=0.2) as port:
        port.write(lds01.CMD_START)
        deadline = time.monotonic() + timeout_s
        while len(seen) < lds01.PACKETS_PER_REVOLUTION:
            assert time.monotonic() < deadline, f"only {len(seen)} of 60 packets from {path}"
            codec.feed(port.read(4096))
            for packet in codec:
                seen.add(packet.index)
                for j, mm in enumerate(packet.ranges_mm):
                    k = lds01.READINGS_PER_PACKET * packet.index + j
                    ranges[lds01.reading_angle_deg(k)] = mm / 1000.0
        port.write(lds01.CMD_STOP)
    assert codec.counters.checksum_errors == 0
    return ranges


class GroundTruth:
    """The latest ``*/sim/ground_truth`` of every robot, over Zenoh (client of the emulator)."""

    def __init__(self, endpoint: str) -> None:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps("client"))
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        self.latest: dict[str, tuple[float, float, float]] = {}
        self._lock = threading.Lock()
        self.session = zenoh.open(cfg)
        self.sub = self.session.declare_subscriber("*/sim/ground_truth", self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).split("/")[0]
        doc = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.latest[name] = (doc["x"], doc["y"], doc["yaw"])

    def poses(
        self, names: list[str], timeout_s: float = 30.0
    ) -> dict[str, tuple[float, float, float]]:
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if all(n in self.latest for n in names):
                    return {n: self.latest[n] for n in names}
            assert time.monotonic() < deadline, (
                f"no ground truth for {names} (have {list(self.latest)})"
            )
            time.sleep(0.02)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@contextmanager
def ground_truth(endpoint: str) -> Iterator[GroundTruth]:
    truth = GroundTruth(endpoint)
    try:
        yield truth
    finally:
        truth.close()


# -- the emulator process ------------------------------------------------------------------------
@pytest.mark.timeout(120)
def test_every_robot_has_its_own_links_and_they_answer(fleet_process: FleetProcess) -> None:
    for name in POSES:
        port, packets = open_opencr(fleet_process.link_dir / name / "opencr")
        try:
            model, result, _ = sdk_call(packets.ping, port, 200)
        finally:
            port.closePort()
        assert (model, result) == (0x5000, sdk.COMM_SUCCESS), name
        assert not (fleet_process.link_dir / name / "motors").exists()  # no --motors
    for name in POSES:
        ranges = read_revolution(fleet_process.link_dir / name / "lidar")
        assert np.isfinite(ranges).all() and (ranges > 0).sum() > 100, name


def same_pose(a: tuple[float, float, float], b: tuple[float, float, float]) -> bool:
    turn = math.remainder(a[2] - b[2], 2 * math.pi)
    return math.dist(a[:2], b[:2]) < 1e-9 and abs(turn) < 1e-9


@pytest.mark.timeout(120)
def test_commanding_one_robot_moves_only_that_robot(fleet_process: FleetProcess) -> None:
    with ground_truth(fleet_process.endpoint) as truth:
        before = truth.poses(list(POSES))
        for name, pose in POSES.items():
            assert same_pose(before[name], pose), (name, before[name])
        port, packets = open_opencr(fleet_process.link_dir / "tb3_3" / "opencr")
        try:
            # debug_mode keeps the ROS link up without a heartbeat; then 0.10 m/s ahead
            assert sdk_call(packets.write1ByteTxRx, port, 200, 14, 1)[0] == sdk.COMM_SUCCESS
            time.sleep(0.1)
            assert sdk_call(packets.write4ByteTxRx, port, 200, 150, 10)[0] == sdk.COMM_SUCCESS
            deadline = time.monotonic() + 30.0
            while math.dist(truth.poses(["tb3_3"])["tb3_3"][:2], POSES["tb3_3"][:2]) < 0.05:
                assert time.monotonic() < deadline, "tb3_3 never moved"
                time.sleep(0.05)
        finally:
            sdk_call(packets.write4ByteTxRx, port, 200, 150, 0)
            sdk_call(packets.write1ByteTxRx, port, 200, 14, 0)
            port.closePort()
        after = truth.poses(list(POSES))
    assert after["tb3_3"][0] > POSES["tb3_3"][0] + 0.05  # ahead along +x
    for name in ("tb3_1", "tb3_2"):
        assert same_pose(after[name], POSES[name]), (name, after[name])


@pytest.mark.timeout(120)
def test_a_robots_scan_shows_the_other_robot_where_it_stands(fleet_process: FleetProcess) -> None:
    with ground_truth(fleet_process.endpoint) as truth:
        poses = truth.poses(["tb3_1", "tb3_2"])
    ranges = read_revolution(fleet_process.link_dir / "tb3_1" / "lidar")
    (x1, y1, yaw1), (x2, y2, yaw2) = poses["tb3_1"], poses["tb3_2"]
    burger = FOOTPRINTS["burger"]
    lx, ly = x1 + burger.centre_x_m * math.cos(yaw1), y1 + burger.centre_x_m * math.sin(yaw1)
    # tb3_2 faces tb3_1: its near face is its rear, length/2 behind its body centre
    face_x = x2 + burger.centre_x_m * math.cos(yaw2) - burger.length_m / 2
    hits = 0
    for deg in range(-8, 9):
        beam = math.radians(deg) + yaw1
        along = (face_x - lx) / math.cos(beam)
        lateral = ly + along * math.sin(beam) - y2
        r = ranges[deg % 360]
        if abs(lateral) < burger.width_m / 2 - 0.005:  # the beam meets tb3_2's rear face
            assert r == pytest.approx(along, abs=0.002), deg
            hits += 1
        elif abs(lateral) > burger.width_m / 2 + 0.005:  # beside it: the arena, ≥ 3 m away
            assert r == 0 or r > 3.0, deg
    assert hits >= 9  # ±4°: tb3_2 is 0.178 m wide at 1 m


# -- the shared world, in-process ----------------------------------------------------------------
def _fleet(tmp_path: Path, **kw: object) -> EmulatedFleet:
    return EmulatedFleet(FleetConfig(tmp_path, lidar=False, opencr=False, **kw))  # type: ignore[arg-type]


@pytest.mark.timeout(60)
def test_own_body_is_absent_from_its_own_view_and_others_follow_their_robots(
    tmp_path: Path,
) -> None:
    fleet = _fleet(
        tmp_path,
        models=["waffle", "burger"],  # a Waffle's sides are beyond the LDS minimum range
        start_poses=[(-2.0, -0.5, 0.3), (1.5, 1.5, 0.0)],
    )
    waffle, burger = fleet.robots["tb3_1"], fleet.robots["tb3_2"]
    angles = np.radians(np.arange(360.0))
    x, y, yaw = waffle.robot.pose
    off = waffle.model.lidar_offset_x_m
    lx, ly = x + off * math.cos(yaw), y + off * math.sin(yaw)
    now = time.time()
    own = fleet.world.seen_by(0).raycast(lx, ly, yaw + angles, 4.5, now)
    static = fleet.world.base.raycast(lx, ly, yaw + angles, 4.5)
    np.testing.assert_array_equal(own, static)
    # move the Burger in front of the Waffle: the Waffle sees it there, the Burger not itself
    burger.robot.teleport((lx + math.cos(yaw), ly + math.sin(yaw), yaw + math.pi))
    time.sleep(2 * POSE_SLOT_S)  # bodies are placed per 2 ms slot: look in a later one
    now = time.time()
    seen = fleet.world.seen_by(0).raycast(lx, ly, np.array([yaw]), 4.5, now)[0]
    fp = FOOTPRINTS["burger"]
    bx, by, byaw = burger.robot.pose
    centre = (bx + fp.centre_x_m * math.cos(byaw), by + fp.centre_x_m * math.sin(byaw))
    assert seen == pytest.approx(math.dist((lx, ly), centre) - fp.length_m / 2, abs=1e-9)
    bl = (
        bx + burger.model.lidar_offset_x_m * math.cos(byaw),
        by + burger.model.lidar_offset_x_m * math.sin(byaw),
    )
    mine = fleet.world.seen_by(1).raycast(bl[0], bl[1], byaw + angles, 4.5, now)
    only_the_waffle = FleetWorld(fleet.world.base, [RobotBody(waffle.robot, FOOTPRINTS["waffle"])])
    np.testing.assert_array_equal(
        mine, only_the_waffle.raycast(bl[0], bl[1], byaw + angles, 4.5, now)
    )


def _discs_apart(poses: list[tuple[float, float, float]], radii: list[float]) -> float:
    return min(
        math.dist(poses[i][:2], poses[j][:2]) - radii[i] - radii[j]
        for i in range(len(poses))
        for j in range(i)
    )


def _inside_arena(world: object, x: float, y: float) -> bool:
    """Walls all around: every ray of 36 meets something within 10 m."""
    r = world.raycast(x, y, np.radians(np.arange(0.0, 360.0, 10.0)), 10.0)  # type: ignore[attr-defined]
    return bool(np.isfinite(r).all())


@pytest.mark.timeout(60)
@pytest.mark.parametrize("n", [2, 5, 12])
def test_spread_start_poses_are_apart_free_and_deterministic(n: int) -> None:
    world = load_world("turtlebot3_world")
    assert isinstance(world, GeometryWorld)
    footprints: list[Footprint] = [FOOTPRINTS["burger"], FOOTPRINTS["waffle"]] * (n // 2) + [
        FOOTPRINTS["burger"]
    ] * (n % 2)
    poses = spread_start_poses(world, footprints, seed=4)
    radii = [f.circumradius_m for f in footprints]
    assert _discs_apart(poses, radii) >= DEFAULT_GAP_M - 1e-9
    for (x, y, _), r in zip(poses, radii, strict=True):
        assert world.static_clearance(np.array([x]), np.array([y]))[0] >= r + WALL_MARGIN_M - 1e-9
        assert _inside_arena(world, x, y)
    check_start_poses(world, poses, footprints, [f"r{i}" for i in range(n)])  # no overlap
    assert spread_start_poses(world, footprints, seed=4) == poses
    assert spread_start_poses(world, footprints, seed=5) != poses


@pytest.mark.timeout(60)
def test_spread_start_poses_on_a_map_stay_in_known_free_space() -> None:
    world = load_world(ROOT / "data/maps/turtlebot3_world/map.yaml")
    footprints = [FOOTPRINTS["burger"]] * 4
    poses = spread_start_poses(world, footprints, seed=1)
    r = footprints[0].circumradius_m
    arena = load_world("turtlebot3_world")  # the geometry the map was made of
    for x, y, _ in poses:
        assert not world.collides(x, y, r + WALL_MARGIN_M - 0.01)
        assert _inside_arena(arena, x, y)
    assert _discs_apart(poses, [r] * 4) >= DEFAULT_GAP_M


@pytest.mark.timeout(60)
def test_too_many_robots_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    world = load_world("turtlebot3_world")
    with pytest.raises(ValueError, match="do not fit"):
        spread_start_poses(world, [FOOTPRINTS["waffle"]] * 200)
    with pytest.raises(SystemExit) as exc:
        main(["--link-dir", "/tmp/tb3-never", "--robots", "200", "--model", "waffle"])
    assert exc.value.code == 2 and "do not fit" in capsys.readouterr().err


@pytest.mark.timeout(60)
def test_given_start_poses_may_not_overlap_each_other_or_the_world(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="tb3_1 and tb3_2 overlap"):
        _fleet(tmp_path, start_poses=[(-2.0, -0.5, 0.0), (-1.9, -0.5, 0.0)])
    with pytest.raises(ValueError, match="tb3_1 .* overlaps an obstacle"):
        _fleet(tmp_path, start_poses=[(0.0, 0.0, 0.0)])  # the centre cylinder
    fleet = _fleet(tmp_path, start_poses=[(-2.0, -0.5, 0.0), (-2.0, -0.3, 0.0)])  # 2 cm apart
    assert list(fleet.start_poses) == ["tb3_1", "tb3_2"]


@pytest.mark.timeout(60)
def test_walking_people_keep_clear_of_every_robot(tmp_path: Path) -> None:
    template = EmulatorConfig(moving_obstacles=3, lidar_noise=LidarNoise.parse("off"))
    fleet = _fleet(tmp_path, robots=4, seed=2, template=template)
    assert len(fleet.world.base.moving) == 3
    for person in fleet.world.base.moving:
        for x, y, _ in fleet.start_poses.values():
            s = np.linspace(0.0, 1.0, 50)[:, None] * (np.subtract(person.end, person.start))
            d = np.hypot(person.start[0] + s[:, 0] - x, person.start[1] + s[:, 1] - y).min()
            assert d >= 0.6 + person.radius - 1e-6


def test_each_robot_gets_its_own_can_bus() -> None:
    assert [robot_can_spec("virtual:fleet", i, f"tb3_{i + 1}") for i in range(2)] == [
        "virtual:fleet-tb3_1",
        "virtual:fleet-tb3_2",
    ]
    assert (
        robot_can_spec("socketcand:127.0.0.1:29536", 2, "c") == "socketcand:127.0.0.1:29538:vcan0"
    )
    assert robot_can_spec("socketcand:127.0.0.1:0:can1", 5, "c") == "socketcand:127.0.0.1:0:can1"
    assert robot_can_spec("socketcan:vcan0", 3, "d") == "socketcan:vcan3"
    assert (
        robot_can_spec("pcan:PCAN_USBBUS1,bitrate=500000", 1, "b")
        == "pcan:PCAN_USBBUS2,bitrate=500000"
    )
    with pytest.raises(ValueError, match="ending in a number"):
        robot_can_spec("socketcan:can", 1, "b")
    with pytest.raises(ValueError, match="65535"):
        robot_can_spec("socketcand:127.0.0.1:65535", 1, "b")


def test_names_and_seeds() -> None:
    assert robot_names(3) == ["tb3_1", "tb3_2", "tb3_3"]
    assert robot_names(None, ["alpha", "b-2"]) == ["alpha", "b-2"]
    for bad in (["a", "a"], ["a/b"], ["*"], [""]):
        with pytest.raises(ValueError):
            robot_names(None, bad)
    with pytest.raises(ValueError):
        robot_names(2, ["a"])
    assert len({robot_seed(0, i) for i in range(8)} | {robot_seed(1, i) for i in range(8)}) == 16


@pytest.mark.timeout(120)
def test_motors_and_can_per_robot_and_a_clean_stop(tmp_path: Path) -> None:
    link_dir = tmp_path / "fleet"
    argv = [
        sys.executable, "-m", "firmware_sim", "--link-dir", str(link_dir),
        "--robot-names", "alpha,beta", "--robot-models", "burger,waffle", "--motors",
        "--can", "socketcand:127.0.0.1:0", "--seed", "5",
    ]  # fmt: skip
    with Proc(argv) as proc:
        files = [
            link_dir / n / d
            for n in ("alpha", "beta")
            for d in ("opencr", "lidar", "motors", "can")
        ]
        proc.wait_paths(files, 60)
        ports = set()
        for name, motor_model in (("alpha", 1060), ("beta", 1030)):  # XL430-W250 / XM430-W210
            port, packets = open_opencr(link_dir / name / "motors")
            try:
                assert sdk_call(packets.ping, port, 1)[:2] == (motor_model, sdk.COMM_SUCCESS)
            finally:
                port.closePort()
            spec = (link_dir / name / "can").read_text().strip()
            host, port_number = spec.split(":")[1:3]
            ports.add(int(port_number))
            with socket.create_connection((host, int(port_number)), timeout=10) as s:
                assert s.recv(64).startswith(b"< hi >")  # a socketcand server greets
        assert len(ports) == 2  # one bus per robot
        code = proc.stop(signal.SIGTERM, timeout=30)
    assert code == 0, proc.output()
    assert link_dir.exists() and not any(link_dir.iterdir())  # robot dirs and links gone
    assert "alpha burger at" in proc.text() and "beta waffle at" in proc.text()
