"""Lidar emulators → PTY → drivers: exact ranges at the right angles (noise off), the real
pace, per-reading timing while moving, the beam model's error mixture, and robustness."""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from waiting import wait_for

from drivers.lds01 import LDS01Driver
from drivers.lds02 import LDS02Driver
from drivers.scan import Scan
from drivers.serial_io import open_serial
from drivers.tb3_models import MODELS
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.lds01_sim import LDS01Sim
from firmware_sim.lds02_sim import LDS02Sim
from firmware_sim.lidar_noise import HIT, MAX, RAND, SHORT, LidarNoise
from firmware_sim.robot import SimRobot
from firmware_sim.world import load_world

BURGER = MODELS["burger"]


class CircleRoom:
    """A round room with an exact, analytic ray cast (the emulator's world interface)."""

    def __init__(self, cx: float = 0.0, cy: float = 0.0, radius: float = 2.0) -> None:
        self.cx, self.cy, self.radius = cx, cy, radius

    def raycast(self, ox, oy, angles, max_range, t=None) -> np.ndarray:  # type: ignore[no-untyped-def]
        ox, oy, a = np.broadcast_arrays(
            *(np.asarray(v, dtype=np.float64) for v in (ox, oy, angles))
        )
        px, py = ox - self.cx, oy - self.cy
        b = px * np.cos(a) + py * np.sin(a)
        d = -b + np.sqrt(b * b - (px * px + py * py - self.radius**2))
        return np.where(d <= max_range, d, np.inf)


def sensor_origin(pose: tuple[float, float, float]) -> tuple[float, float, float]:
    x, y, yaw = pose
    return (
        x + BURGER.lidar_offset_x_m * math.cos(yaw),
        y + BURGER.lidar_offset_x_m * math.sin(yaw),
        yaw,
    )


@contextlib.asynccontextmanager
async def lidar(
    kind: str, tmp_path: Path, robot: SimRobot, world: object, **sim_kw: object
) -> AsyncIterator[tuple]:
    """A started emulator and a running driver; yields (sim, driver, scans, arrival times)."""
    path = tmp_path / kind
    Sim = LDS01Sim if kind == "lds01" else LDS02Sim
    sim = Sim(robot, world, path, **sim_kw)  # type: ignore[arg-type]
    sim.start()
    scans: list[Scan] = []
    arrivals: list[float] = []

    def on_scan(scan: Scan) -> None:
        scans.append(scan)
        arrivals.append(time.monotonic())

    Driver = LDS01Driver if kind == "lds01" else LDS02Driver
    driver = Driver(str(path), on_scan=on_scan, backoff_s=(0.05, 0.2))
    task = asyncio.create_task(driver.run())
    try:
        yield sim, driver, scans, arrivals
    finally:
        await driver.stop()
        await task
        sim.close()


def rate(arrivals: list[float]) -> float:
    return (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])


# -- acceptance: exact ranges, right angles, real pace -----------------------------------------------
@pytest.mark.timeout(40)
async def test_lds01_noise_off_every_reading_is_the_true_range_at_its_angle(tmp_path: Path) -> None:
    pose = (0.4, -0.3, 0.6)
    robot = SimRobot(BURGER, pose)
    room = CircleRoom()
    async with lidar("lds01", tmp_path, robot, room, noise=LidarNoise.off()) as (
        sim,
        driver,
        scans,
        arrivals,
    ):
        await wait_for(lambda: len(scans) >= 14, timeout=15)
        status = driver.status()
    ox, oy, yaw = sensor_origin(pose)
    for s in scans:
        truth = room.raycast(ox, oy, yaw + s.angles(), 10.0)
        assert s.valid.all()  # nothing lost, everything within 0.12-3.5 m
        assert np.abs(s.ranges - truth).max() <= 0.0005 + 1e-6  # 1 mm quantisation
    # without the mounting offset the same readings would be off by up to 3.2 cm
    naive = room.raycast(pose[0], pose[1], yaw + scans[-1].angles(), 10.0)
    assert np.abs(scans[-1].ranges - naive).max() > 0.025
    r = rate(arrivals[1:])
    assert 3.5 <= r <= 6.5, r
    assert status["missing_packets"] == 0 and status["checksum_errors"] == 0
    assert all(295 <= s.rpm <= 305 for s in scans)
    # the scan stamp is reading 0's emulated time (to the pace of the host)
    starts = np.array(sim.revolution_starts)
    assert min(abs(starts - scans[-1].stamp)) < 0.05


@pytest.mark.timeout(40)
async def test_lds02_noise_off_points_are_true_ranges_at_their_angles(tmp_path: Path) -> None:
    pose = (-0.5, 0.2, -2.0)
    robot = SimRobot(BURGER, pose)
    room = CircleRoom(0.1, 0.0, 2.5)
    async with lidar("lds02", tmp_path, robot, room, noise=LidarNoise.off()) as (
        sim,
        driver,
        scans,
        arrivals,
    ):
        await wait_for(lambda: len(scans) >= 14, timeout=15)
        status = driver.status()
    ox, oy, yaw = sensor_origin(pose)
    for s in scans:
        p = s.points
        assert p is not None and 380 <= len(p) <= 386
        truth = room.raycast(ox, oy, yaw + p.angles, 10.0)
        assert np.abs(p.ranges - truth).max() <= 0.001  # the ld08 transform undone to 1 mm
        # binned beams: each is a point within half a degree of it
        b = np.rint(np.degrees(p.angles)).astype(int) % 360
        for beam in np.flatnonzero(np.isfinite(s.ranges))[::7]:
            assert s.ranges[beam] == p.ranges[b == beam].min()
        assert np.isfinite(s.ranges).sum() >= 330
    r = rate(arrivals[1:])
    assert 4.0 <= r <= 7.5, r
    assert status["crc_errors"] == 0 and status["missing_points"] == 0
    assert all(s.rpm == pytest.approx(2162 / 6, rel=1e-4) for s in scans)
    assert np.diff([s.stamp for s in scans]) == pytest.approx(360 / 2162, abs=0.02)


@pytest.mark.timeout(30)
async def test_lds01_stream_is_paced_packet_by_packet(tmp_path: Path) -> None:
    robot = SimRobot(BURGER, (0.0, 0.0, 0.0))
    sim = LDS01Sim(robot, CircleRoom(), tmp_path / "lds", noise=LidarNoise.off())
    sim.start()
    link = await open_serial(str(tmp_path / "lds"), 230400)
    try:
        link.write(b"b")
        chunks: list[int] = []
        t_end = time.monotonic() + 2.0
        got = 0
        while time.monotonic() < t_end:
            data = await link.read(0.1)
            if data:
                if got:  # the first read may hold what arrived while we were starting up
                    chunks.append(len(data))
                got += len(data)
        link.write(b"e")
        await asyncio.sleep(0.1)
        assert not sim.streaming
    finally:
        await link.aclose()
        sim.close()
    # 60 × 42 bytes, 5 times a second, in small pieces rather than whole revolutions
    assert 0.7 * 12600 <= sum(chunks) / 2.0 <= 1.3 * 12600
    assert np.median(chunks) <= 2 * 42


@pytest.mark.timeout(60)
@pytest.mark.parametrize("kind", ["lds01", "lds02"])
async def test_turtlebot3_world_noise_off(tmp_path: Path, kind: str) -> None:
    world = load_world("turtlebot3_world")
    pose = (-2.0, -0.5, 0.0)  # the spawn pose
    robot = SimRobot(BURGER, pose)
    async with lidar(kind, tmp_path, robot, world, noise=LidarNoise.off()) as (_, _, scans, _):
        await wait_for(lambda: len(scans) >= 3, timeout=15)
    ox, oy, yaw = sensor_origin(pose)
    s = scans[-1]
    if kind == "lds01":
        truth = world.raycast(ox, oy, yaw + s.angles(), 10.0)
        expected = np.where((truth >= 0.12) & (truth <= 3.5), truth, 0.0)  # 0 = no return
        assert np.abs(s.ranges - expected).max() <= 0.0005 + 1e-6
        assert (s.ranges == 0).sum() > 0 and s.valid.sum() > 200
    else:
        p = s.points
        assert p is not None
        truth = world.raycast(ox, oy, yaw + p.angles, 10.0)
        err = np.abs(p.ranges - truth)
        # the optics sit 2 cm off the centre, so at a few silhouette edges the centre's ray
        # sees a different surface than the emitter's did: allow those, nothing else
        assert (err <= 0.001).mean() >= 0.98
        assert np.all(
            (err <= 0.001)
            | (np.abs(np.diff(truth, prepend=truth[-1])) > 0.05)
            | (np.abs(np.diff(truth, append=truth[0])) > 0.05)
        )


@pytest.mark.timeout(40)
async def test_each_reading_is_taken_at_its_own_time_while_the_robot_moves(tmp_path: Path) -> None:
    robot = SimRobot(BURGER, (0.5, 0.3, 0.0))
    robot.set_body_velocity(0.2, 1.5)
    room = CircleRoom(0.0, 0.0, 2.5)  # it turns on a 13 cm circle: every wall within 3.5 m
    async with lidar("lds01", tmp_path, robot, room, noise=LidarNoise.off()) as (_, _, scans, _):
        await wait_for(lambda: len(scans) >= 4, timeout=15)
    s = scans[-1]
    assert s.valid.all()
    times = s.beam_times()
    poses = np.array([sensor_origin(robot.pose_at(float(t))) for t in times])
    truth = room.raycast(poses[:, 0], poses[:, 1], poses[:, 2] + s.angles(), 10.0)
    assert np.abs(s.ranges - truth).max() < 0.01
    # one pose for the whole revolution would be wrong by several centimetres
    x0, y0, yaw0 = sensor_origin(robot.pose_at(s.stamp))
    frozen = room.raycast(x0, y0, yaw0 + s.angles(), 10.0)
    assert np.abs(s.ranges - frozen).max() > 0.03


# -- the noise model -----------------------------------------------------------------------------------
def mixture_cdf(
    x: np.ndarray, z_star: float, n: LidarNoise, rmin: float, rmax: float
) -> tuple[np.ndarray, float]:
    """CDF of the reported non-zero readings, and the probability of a non-zero reading."""

    def raw(v: np.ndarray) -> np.ndarray:  # unnormalised mass of the mixture on [rmin, v]
        top = min(z_star, rmax)

        def g(u: np.ndarray | float) -> np.ndarray:  # truncated exponential CDF (p_short)
            return (1 - np.exp(-n.lambda_short * np.minimum(u, top))) / (
                1 - np.exp(-n.lambda_short * top)
            )

        hit = stats.norm.cdf(v, z_star, n.sigma_hit) - stats.norm.cdf(rmin, z_star, n.sigma_hit)
        return n.p_hit * hit + n.p_short * (g(v) - g(rmin)) + n.p_rand * (v - rmin) / rmax

    mass = float(raw(np.array(rmax)))
    return raw(np.asarray(x)) / mass, mass


@pytest.mark.parametrize("z_star", [0.4, 2.0, 3.47])
def test_noise_matches_the_configured_mixture(z_star: float) -> None:
    noise = LidarNoise(sigma_hit=0.02, lambda_short=1.5, p_short=0.1, p_max=0.05, p_rand=0.05)
    rng = np.random.default_rng(42)
    n = 100_000
    z, kind = noise.sample(np.full(n, z_star), rng, 3.5)
    fractions = np.bincount(kind, minlength=4) / n
    expected = np.array([noise.p_hit, noise.p_short, noise.p_max, noise.p_rand])
    assert np.all(np.abs(fractions - expected) < 5 * np.sqrt(expected * (1 - expected) / n))
    # components: Gaussian hits around z*, exponential shorts below it, uniform randoms
    hit = z[kind == HIT] - z_star
    assert abs(hit.mean()) < 5 * 0.02 / np.sqrt(hit.size) and hit.std() == pytest.approx(
        0.02, rel=0.02
    )
    short = z[kind == SHORT]
    assert (
        short.max() <= z_star
        and stats.kstest(
            short, lambda u: (1 - np.exp(-1.5 * u)) / (1 - np.exp(-1.5 * z_star))
        ).pvalue
        > 1e-3
    )
    assert np.all(z[kind == MAX] == 3.5)
    assert stats.kstest(z[kind == RAND], stats.uniform(0, 3.5).cdf).pvalue > 1e-3
    # what the device reports: 0 for failures and out-of-range, the rest as the mixture says
    reported = noise.apply(
        np.full(n, z_star), np.random.default_rng(43), range_min=0.12, range_max=3.5
    )
    cdf = lambda x: mixture_cdf(x, z_star, noise, 0.12, 3.5)[0]  # noqa: E731
    _, mass = mixture_cdf(np.array(3.5), z_star, noise, 0.12, 3.5)
    nonzero = reported[reported > 0]
    assert abs(nonzero.size / n - mass) < 5 * np.sqrt(mass * (1 - mass) / n)
    assert stats.kstest(nonzero, cdf).pvalue > 1e-3


def test_noise_is_seeded_and_off_is_exact() -> None:
    z = np.linspace(0.2, 3.0, 360)
    a = LidarNoise().apply(z, np.random.default_rng(5), range_min=0.12, range_max=3.5)
    b = LidarNoise().apply(z, np.random.default_rng(5), range_min=0.12, range_max=3.5)
    assert np.array_equal(a, b) and not np.array_equal(a, z)
    exact = LidarNoise.off().apply(
        np.array([0.05, 1.0, 3.6, np.inf]), np.random.default_rng(5), range_min=0.12, range_max=3.5
    )
    assert exact.tolist() == [0.0, 1.0, 0.0, 0.0]


def test_noise_parse_and_validation() -> None:
    assert LidarNoise.parse("off").is_off and LidarNoise.parse("default") == LidarNoise()
    n = LidarNoise.parse("sigma_hit=0.05, p_short=0.1")
    assert n.sigma_hit == 0.05 and n.p_short == 0.1 and n.p_max == LidarNoise().p_max
    assert LidarNoise.parse(n.describe()) == n
    for bad in ("sigma=1", "p_short", "p_short=x", "p_short=0.6,p_max=0.6"):
        with pytest.raises(ValueError):
            LidarNoise.parse(bad)


@pytest.mark.timeout(40)
async def test_default_noise_through_the_wire(tmp_path: Path) -> None:
    pose = (0.2, 0.1, 0.3)
    robot = SimRobot(BURGER, pose)
    room = CircleRoom()
    noise = LidarNoise()
    async with lidar("lds01", tmp_path, robot, room, noise=noise, rng=np.random.default_rng(9)) as (
        _,
        _,
        scans,
        _,
    ):
        await wait_for(lambda: len(scans) >= 10, timeout=15)
    ox, oy, yaw = sensor_origin(pose)
    r = np.concatenate([s.ranges for s in scans])
    truth = np.concatenate([room.raycast(ox, oy, yaw + s.angles(), 10.0) for s in scans])
    err = (r - truth)[r > 0]
    zero = (r == 0).mean()
    assert zero == pytest.approx(noise.p_max, abs=0.015)  # all true ranges are within limits
    core = np.abs(err) < 5 * noise.sigma_hit
    assert core.mean() == pytest.approx(noise.p_hit / (1 - noise.p_max), abs=0.02)
    assert np.std(err[core]) == pytest.approx(noise.sigma_hit, rel=0.15)
    assert (err < -5 * noise.sigma_hit).mean() > 0.01  # short and random readings


# -- emulator behaviour and robustness -----------------------------------------------------------------
async def read_for(link, seconds: float) -> bytes:  # type: ignore[no-untyped-def]
    out = bytearray()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        out += await link.read(0.05)
    return bytes(out)


@pytest.mark.timeout(30)
async def test_lds01_sim_waits_for_b_stops_on_e_and_survives_any_bytes(tmp_path: Path) -> None:
    robot = SimRobot(BURGER, (0.0, 0.0, 0.0))
    sim = LDS01Sim(robot, CircleRoom(), tmp_path / "lds")
    sim.start()
    link = await open_serial(str(tmp_path / "lds"), 230400)
    try:
        assert await read_for(link, 0.3) == b""  # silent until 'b'
        junk = bytes(np.random.default_rng(1).integers(0, 256, 20000, dtype=np.uint8)).replace(
            b"b", b""
        )
        link.write(
            junk.replace(b"e", b"") + bytes(range(256))
        )  # ends with ...'b'...'e'... in order
        await asyncio.sleep(0.2)
        assert sim.commands["start"] == 1 and sim.commands["stop"] == 1 and not sim.streaming
        link.write(b"b")
        assert len(await read_for(link, 0.5)) > 2000 and sim.streaming
        link.write(b"e")
        await asyncio.sleep(0.1)
        link.discard_input()
        await asyncio.sleep(0.05)
        assert await read_for(link, 0.3) == b""
    finally:
        await link.aclose()
        sim.close()


@pytest.mark.timeout(30)
async def test_autostart_and_lds02_streams_from_power_up_and_ignores_input(tmp_path: Path) -> None:
    robot = SimRobot(BURGER, (0.0, 0.0, 0.0))
    for sim, baud in (
        (LDS01Sim(robot, CircleRoom(), tmp_path / "a", autostart=True), 230400),
        (LDS02Sim(robot, CircleRoom(), tmp_path / "b"), 115200),
    ):
        sim.start()
        link = await open_serial(str(sim.link_path), baud)
        try:
            link.write(bytes(range(256)).replace(b"e", b"") * 8)
            data = await read_for(link, 0.5)
            assert len(data) > 2000 and sim.streaming
        finally:
            await link.aclose()
            sim.close()


@pytest.mark.timeout(40)
async def test_driver_restarts_a_halted_unit_and_follows_a_replug(tmp_path: Path) -> None:
    robot = SimRobot(BURGER, (0.0, 0.0, 0.0))
    async with lidar("lds01", tmp_path, robot, CircleRoom()) as (sim, driver, scans, _):
        await wait_for(lambda: len(scans) >= 2, timeout=15)
        sim.halt()  # the unit stops streaming: after ~1 s the driver sends 'b' again
        n = len(scans)
        await wait_for(lambda: driver.status()["stalls"] >= 1 and len(scans) >= n + 2, timeout=15)
        assert sim.commands["start"] >= 2
        sim.unplug()  # the USB cable: the unit loses power and waits for 'b' again
        await wait_for(lambda: not driver.connected, timeout=15)
        n = len(scans)
        sim.plug()
        await wait_for(lambda: len(scans) >= n + 2, timeout=15)
        status = driver.status()
    assert status["reconnects"] >= 1 and status["start_commands"] >= 3
    assert sim.commands["stop"] >= 1  # 'e' on stop


# -- composition ---------------------------------------------------------------------------------
@pytest.mark.timeout(40)
@pytest.mark.parametrize("kind", ["lds01", "lds02"])
async def test_emulated_robot_carries_the_lidar(tmp_path: Path, kind: str) -> None:
    from firmware_sim.__main__ import build_parser, config_from_args

    args = build_parser().parse_args(
        [
            "--lidar-link",
            str(tmp_path / "lidar"),
            "--lidar",
            kind,
            "--lidar-noise",
            "off",
            "--start-pose=-2,-0.5,0",
        ]
    )
    cfg = config_from_args(args)
    assert cfg.lidar == kind and cfg.lidar_noise.is_off and isinstance(cfg, EmulatorConfig)
    scans: list[Scan] = []
    async with EmulatedRobot(cfg) as emu:
        assert type(emu.devices["lidar"]) is (LDS01Sim if kind == "lds01" else LDS02Sim)
        Driver = LDS01Driver if kind == "lds01" else LDS02Driver
        driver = Driver(str(tmp_path / "lidar"), on_scan=scans.append)
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(lambda: len(scans) >= 2, timeout=15)
        finally:
            await driver.stop()
            await task
        ox, oy, yaw = sensor_origin(emu.robot.pose)
        s = scans[-1]
        if kind == "lds01":
            truth = emu.world.raycast(ox, oy, yaw + s.angles(), 10.0)
            ok = s.valid
            assert ok.sum() > 200 and np.abs(s.ranges[ok] - truth[ok]).max() <= 0.0005 + 1e-6
        else:
            assert s.points is not None and np.isfinite(s.ranges).sum() > 300
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--lidar-noise", "bogus=1"])
