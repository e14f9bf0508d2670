"""The emulated lidars' compiled kernels (firmware_sim/lidar_kernels.py) against the numpy
passes they replaced: the same ranges from the same geometry, the same readings from the same
random numbers, and the same distribution of the noise."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from drivers import lds01
from firmware_sim import lidar_kernels as kernels
from firmware_sim.fleet import EmulatedFleet, FleetConfig
from firmware_sim.lidar_noise import HIT, MAX, RAND, SHORT, LidarNoise, lds01_intensity
from firmware_sim.world import GeometryWorld, GridWorld, load_world, raycast_reference


@pytest.fixture(scope="module")
def tb3() -> GeometryWorld:
    world = load_world("turtlebot3_world")
    assert isinstance(world, GeometryWorld)
    return world


def _same(fast: np.ndarray, slow: np.ndarray, atol: float = 1e-9) -> None:
    assert np.array_equal(np.isinf(fast), np.isinf(slow))
    finite = np.isfinite(fast)
    np.testing.assert_allclose(fast[finite], slow[finite], rtol=0, atol=atol)


def test_geometry_compiled_matches_numpy_and_the_loop(tb3: GeometryWorld) -> None:
    world = tb3.with_moving_obstacles(5, seed=4)
    rng = np.random.default_rng(11)
    n = 4000
    ox, oy = rng.uniform(-3.5, 4.8, n), rng.uniform(-3.5, 3.5, n)
    ang, t = rng.uniform(-math.pi, math.pi, n), rng.uniform(0, 100, n)
    ang[:400] = np.round(ang[:400] / (math.pi / 2)) * (math.pi / 2)  # axis-parallel rays too
    for times in (t, None, 42.0):
        fast = world.raycast(ox, oy, ang, 4.5, times)
        _same(fast, world.raycast_numpy(ox, oy, ang, 4.5, times))
        assert np.isfinite(fast).sum() > n / 3
    few = slice(0, 300)
    loop = [raycast_reference(world, ox[i], oy[i], ang[i], 4.5, t[i]) for i in range(300)]
    _same(world.raycast(ox[few], oy[few], ang[few], 4.5, t[few]), np.array(loop))
    # scalars and strided views broadcast as before
    _same(world.raycast(-2.0, -0.5, ang[::7], 4.5), world.raycast_numpy(-2.0, -0.5, ang[::7], 4.5))


def test_moving_obstacles_changed_after_a_cast_are_seen(tb3: GeometryWorld) -> None:
    world = tb3.with_moving_obstacles(1, seed=2)
    ang = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    before = world.raycast(-2.0, -0.5, ang, 4.5, 10.0)
    world.moving.clear()
    _same(world.raycast(-2.0, -0.5, ang, 4.5, 10.0), tb3.raycast(-2.0, -0.5, ang, 4.5))
    assert (before <= world.raycast(-2.0, -0.5, ang, 4.5, 10.0)).all()


def test_grid_compiled_matches_numpy() -> None:
    from estimator.maps import builtin_map_path

    grid = load_world(str(builtin_map_path("turtlebot3_world")))
    assert isinstance(grid, GridWorld)
    rng = np.random.default_rng(5)
    n = 3000
    ox, oy = rng.uniform(-3.0, 3.0, n), rng.uniform(-3.0, 3.0, n)
    ang = rng.uniform(-math.pi, math.pi, n)
    ang[:500] = np.round(ang[:500] / (math.pi / 2)) * (math.pi / 2)
    ox[500:800] = np.round(ox[500:800] / 0.05) * 0.05  # origins on cell boundaries
    oy[500:800] = np.round(oy[500:800] / 0.05) * 0.05
    ox[-50:] = rng.uniform(-40.0, 40.0, 50)  # origins off the map
    for max_range in (3.5, 20.0):
        fast = grid.raycast(ox, oy, ang, max_range)
        _same(fast, grid.raycast_numpy(ox, oy, ang, max_range))
        assert np.isfinite(fast).sum() > n / 3


def test_fleet_boxes_compiled_match_numpy(tmp_path: Path) -> None:
    poses = [(-2.0, -0.5, 0.0), (-1.4, -0.5, math.pi / 2), (-2.0, 0.3, 0.7), (-1.6, -1.3, -2.0)]
    fleet = EmulatedFleet(FleetConfig(tmp_path, start_poses=poses, opencr=False, lidar=False))
    world = fleet.world
    rng = np.random.default_rng(3)
    n = 3000
    now = time.time()
    ox, oy = rng.uniform(-3.0, -1.0, n), rng.uniform(-1.5, 0.7, n)
    ang = rng.uniform(-math.pi, math.pi, n)
    ang[:300] = np.round(ang[:300] / (math.pi / 2)) * (math.pi / 2)
    # rays grazing robot 1's box faces exactly (x half-length 0.069 about its centre)
    ox[300:340], oy[300:340], ang[300:340] = -1.4 + 0.069, -1.0, math.pi / 2
    hit_boxes = 0
    for times in (now - rng.uniform(0.0, 0.003, n), now - 0.5, now - rng.uniform(0, 0.2, n)):
        for exclude in (None, 0, 1, 2, 3):
            fast = world.raycast(ox, oy, ang, 4.5, times, exclude=exclude)
            _same(fast, world.raycast_numpy(ox, oy, ang, 4.5, times, exclude=exclude))
            hit_boxes += int((fast < world.base.raycast(ox, oy, ang, 4.5) - 1e-6).sum())
    assert hit_boxes > 1000  # the bodies are in the way of many rays
    view = world.seen_by(0)
    _same(view.raycast(ox, oy, ang, 4.5, now), view.raycast_numpy(ox, oy, ang, 4.5, now))


def test_noise_draws_give_the_mixture_weights() -> None:
    noise = LidarNoise(sigma_hit=0.02, lambda_short=1.5, p_short=0.1, p_max=0.05, p_rand=0.05)
    n = 200_000
    d = noise.draw(np.random.default_rng(8), n)
    shares = np.bincount(d.kind, minlength=4) / n
    for kind, p in ((HIT, noise.p_hit), (SHORT, 0.1), (MAX, 0.05), (RAND, 0.05)):
        assert abs(shares[kind] - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert abs(d.normal.mean()) < 0.01 and abs(d.normal.std() - 1.0) < 0.01
    assert d.aux.min() >= 0.0 and d.aux.max() < 1.0
    off = LidarNoise.off().draw(np.random.default_rng(8), 5)
    assert (off.kind == HIT).all() and (off.normal == 0).all()


def test_lds01_packet_kernel_matches_the_numpy_composition() -> None:
    """lds01_readings = the mixture, the range limits, millimetres and lds01_intensity's
    formula, from the same random numbers."""
    noise = LidarNoise(p_short=0.2, p_max=0.1, p_rand=0.1)
    rng = np.random.default_rng(21)
    n = 5000
    z_star = rng.uniform(0.0, 4.5, n)
    z_star[:200] = np.inf
    z_star[200:300] = rng.uniform(0.1, 0.13, 100)  # about range_min
    d = noise.draw(rng, n)
    inten_n = rng.standard_normal(n)
    args = np.array([noise.sigma_hit, noise.lambda_short, 3.5, lds01.RANGE_MIN_M, 3.5])
    mm, inten = np.empty(n, np.int64), np.empty(n, np.int64)
    kernels.lds01_readings(z_star, d.kind, d.normal, d.aux, inten_n, args, mm, inten)
    z = noise.sample_drawn(z_star, d, 3.5)
    with np.errstate(invalid="ignore"):
        z[~((z >= lds01.RANGE_MIN_M) & (z <= 3.5)) | (d.kind == MAX)] = 0.0
    want_mm = np.clip(np.rint(z * 1000.0), 0, 0xFFFF).astype(np.int64)
    np.testing.assert_array_equal(mm, want_mm)
    r = want_mm / 1000.0
    value = (4000.0 * np.exp(-r / 1.5) + 200.0) * (1.0 + 0.05 * inten_n)
    want = np.where(r > 0, np.clip(np.rint(value), 1, 0xFFFF), 0).astype(np.int64)
    np.testing.assert_array_equal(inten, want)
    assert (mm == 0).sum() > n * 0.1 and (mm > 0).sum() > n / 2
    # lds01_intensity draws its normals itself: the same shape of values
    again = lds01_intensity(r, np.random.default_rng(1))
    assert ((again > 0) == (want > 0)).all()


def test_sampled_short_readings_follow_the_truncated_exponential() -> None:
    noise = LidarNoise(lambda_short=1.2, p_short=1.0, p_max=0.0, p_rand=0.0)
    z, kind = noise.sample(np.full(100_000, 2.0), np.random.default_rng(4), 3.5)
    assert (kind == SHORT).all() and (z >= 0).all() and (z <= 2.0).all()
    lam = 1.2
    # mean of Exp(λ) truncated to [0, a]: 1/λ − a/(e^{λa} − 1)
    want = 1 / lam - 2.0 / math.expm1(lam * 2.0)
    assert abs(z.mean() - want) < 0.01


def test_sensor_rays_follow_the_robot_like_pose_at() -> None:
    """The compiled rays start where SimRobot.pose_at puts the sensor, at each reading's time,
    across the robot's arcs (commands and wheel noise change them every 20 ms)."""
    from drivers.tb3_models import model_by_name
    from firmware_sim.robot import SimRobot, WheelNoise

    now = [1000.0]
    model = model_by_name("waffle")
    robot = SimRobot(model, (0.5, -0.2, 3.0), WheelNoise(0.05, 0.01, 0.01, 0.05),
                     np.random.default_rng(1), clock=lambda: now[0])  # fmt: skip
    for i in range(60):  # 3 s of driving: straight, turning, spinning on the spot
        robot.set_body_velocity([0.2, 0.15, 0.0][i % 3], [0.0, 1.5, -2.5][i % 3], now[0])
        now[0] += 0.05
        robot.advance(now[0])
    rng = np.random.default_rng(2)
    for _ in range(50):
        t0 = rng.uniform(1000.0, now[0] - 0.01)
        times = np.sort(t0 + rng.uniform(0, 0.01, 12))
        local = rng.uniform(-math.pi, math.pi, 12)
        lx, ly = rng.uniform(-0.02, 0.02, 12), rng.uniform(-0.02, 0.02, 12)
        arcs = robot.arcs_between(times[0], times[-1])
        assert arcs is not None
        ox, oy, ang = np.empty(12), np.empty(12), np.empty(12)
        kernels.sensor_rays(arcs, times, model.lidar_offset_x_m, local, lx, ly, ox, oy, ang)
        for i, t in enumerate(times):
            x, y, yaw = robot.pose_at(float(t))
            c, s = math.cos(yaw), math.sin(yaw)
            want_x = x + model.lidar_offset_x_m * c + c * lx[i] - s * ly[i]
            want_y = y + model.lidar_offset_x_m * s + s * lx[i] + c * ly[i]
            assert abs(ox[i] - want_x) < 1e-12 and abs(oy[i] - want_y) < 1e-12
            assert abs(math.remainder(ang[i] - (yaw + local[i]), math.tau)) < 1e-12
    assert robot.arcs_between(now[0] - 0.01, now[0]) is None  # not in the past: pose_at's
