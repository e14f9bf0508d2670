"""bridge.service.localizer: odometry at any time, deskewing, and the per-scan MCL cycle."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from bridge.service.localizer import (
    INITIAL_POSE_COVARIANCE,
    Localizer,
    OdometryHistory,
    RevolutionMotion,
    beam_time_offsets,
    cov3_from_ros,
    deskew,
)
from drivers.samples import OdometrySample
from estimator.maps import builtin_map_path, load_map
from estimator.mcl import MCLConfig
from estimator.raycast import make_ray_caster

pytestmark = pytest.mark.timeout(60)
LASER = (-0.032, 0.0, 0.0)  # burger base_scan (docs/estimator-models.md §2.5)


def _history(samples: list[tuple[float, float, float, float, float, float]]) -> OdometryHistory:
    h = OdometryHistory()
    for s in samples:
        h.add(OdometrySample(*s))
    return h


def test_interpolates_between_samples_and_wraps_yaw() -> None:
    h = _history([(10.0, 0.0, 0.0, 3.0, 0.0, 0.0), (10.1, 1.0, 2.0, -3.0, 0.0, 0.0)])
    x, y, yaw = h.at(10.05) or (0, 0, 0)
    assert (x, y) == pytest.approx((0.5, 1.0))
    assert abs(yaw) == pytest.approx(math.pi)  # halfway from 3.0 to -3.0 the short way round, not 0
    assert h.at(9.0) == (0.0, 0.0, 3.0)  # before the oldest: clamped
    assert OdometryHistory().at(1.0) is None


def test_extrapolates_a_little_along_the_newest_arc() -> None:
    h = _history([(0.0, 0.0, 0.0, 0.0, 0.2, 0.0)])
    assert h.at(0.1) == pytest.approx((0.02, 0.0, 0.0))
    assert h.at(5.0) == pytest.approx((0.05, 0.0, 0.0))  # capped at 0.25 s
    turning = _history([(0.0, 0.0, 0.0, 0.0, 0.0, 1.0)])
    assert turning.at(0.2) == pytest.approx((0.0, 0.0, 0.2))


def test_rejects_out_of_order_and_non_finite_samples_and_trims_the_horizon() -> None:
    h = OdometryHistory(horizon_s=1.0)
    h.add(OdometrySample(1.0, 0, 0, 0, 0, 0))
    h.add(OdometrySample(0.5, 9, 9, 0, 0, 0))  # older than the newest
    h.add(OdometrySample(1.5, float("nan"), 0, 0, 0, 0))
    assert h.out_of_order == 2
    for t in np.arange(2.0, 5.0, 0.05):
        h.add(OdometrySample(float(t), float(t), 0, 0, 1, 0))
    assert h.at(0.0) == pytest.approx((3.95, 0.0, 0.0), abs=0.051)  # older samples dropped


def test_vectorised_lookup_agrees_with_the_scalar_one() -> None:
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.03, 0.07, 40))
    yaw = np.cumsum(rng.normal(0, 0.4, 40))
    h = _history(
        [
            (
                ti,
                float(i) * 0.01,
                -float(i) * 0.02,
                float((y + math.pi) % (2 * math.pi) - math.pi),
                0.2,
                0.5,
            )
            for i, (ti, y) in enumerate(zip(t, yaw, strict=True))
        ]
    )
    q = np.concatenate(
        [rng.uniform(t[0], t[-1], 50), t[-1] + np.array([0.01, 0.1, 1.0]), [t[0] - 1]]
    )
    got = h.poses_at(q)
    assert got is not None
    for qi, row in zip(q, got, strict=True):
        want = h.at(float(qi))
        assert want is not None
        assert row[:2] == pytest.approx(want[:2], abs=1e-9)
        assert math.isclose(math.remainder(row[2] - want[2], 2 * math.pi), 0.0, abs_tol=1e-9)


def _beam(sensor: tuple[float, float, float], target: np.ndarray) -> tuple[float, float]:
    dx, dy = target[0] - sensor[0], target[1] - sensor[1]
    return math.hypot(dx, dy), math.remainder(math.atan2(dy, dx) - sensor[2], 2 * math.pi)


def _sensor(odom: np.ndarray) -> tuple[float, float, float]:
    c, s = math.cos(odom[2]), math.sin(odom[2])
    return (odom[0] + c * LASER[0], odom[1] + s * LASER[0], odom[2])


def test_deskew_reexpresses_each_beam_from_the_reference_pose() -> None:
    rng = np.random.default_rng(0)
    targets = rng.uniform(-3, 3, (100, 2))
    # a robot driving 0.2 m/s while turning 1.5 rad/s over one 0.2 s revolution
    times = np.linspace(0.0, 0.2, 100)
    beam_odom = np.column_stack([0.2 * times, 0.01 * times, 1.5 * times])
    ref = np.array([0.02, 0.001, 0.15])
    measured = np.array([_beam(_sensor(o), p) for o, p in zip(beam_odom, targets, strict=True)])
    expected = np.array([_beam(_sensor(ref), p) for p in targets])
    r, a = deskew(measured[:, 0], measured[:, 1], beam_odom, ref, LASER)
    assert r == pytest.approx(expected[:, 0], abs=1e-9)
    assert np.allclose(
        np.remainder(a - expected[:, 1] + math.pi, 2 * math.pi) - math.pi, 0.0, atol=1e-9
    )


def test_deskew_keeps_missing_readings_and_is_the_identity_when_still() -> None:
    ranges = np.array([1.0, 0.0, np.nan, 2.0])
    angles = np.array([0.0, 1.0, 2.0, 3.0])
    still = np.zeros((4, 3))
    r, a = deskew(ranges, angles, still, (0, 0, 0), LASER)
    assert r[0] == pytest.approx(1.0) and r[1] == 0.0 and math.isnan(r[2])
    assert a == pytest.approx(angles)
    turned = np.array([[0, 0, 0.1]] * 4)
    _, a2 = deskew(ranges, angles, turned, (0, 0, 0), LASER)
    assert a2[1] == pytest.approx(1.1) and a2[2] == pytest.approx(2.1)  # direction corrected


# --- the MCL cycle on the built-in map --------------------------------------------------------


@pytest.fixture(scope="module")
def world_map() -> object:
    return load_map(builtin_map_path("turtlebot3_world"))


def _localizer(world_map: object, config: MCLConfig, **kwargs: Any) -> Localizer:
    """A Localizer for an LDS-01 (0.12..3.5 m) at LASER on ``world_map``."""
    return Localizer(
        world_map,  # type: ignore[arg-type]
        laser_pose=LASER,
        range_min=0.12,
        range_max=3.5,
        config=config,
        **kwargs,
    )


def _scan_at(caster: object, pose: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    angles = np.arange(360) * (2 * math.pi / 360)
    sx, sy, syaw = _sensor(np.array(pose))
    z = caster.cast(np.full(360, sx), np.full(360, sy), syaw + angles)  # type: ignore[attr-defined]
    z = np.where(z >= 3.5, 0.0, z)  # LDS-01: nothing within range → 0.0 (no return)
    return z.astype(np.float32), angles


def test_tracks_a_robot_on_the_real_map(world_map: object) -> None:
    caster = make_ray_caster(world_map, 3.5, "exact")  # type: ignore[arg-type]
    loc = _localizer(world_map, MCLConfig(particles=1000, seed=3))
    loc.initialize_pose((-2.0, -0.5, 0.0))  # AMCL's spread: σ 0.5 m, 15°
    truth = np.array([-2.1, -0.45, 0.05])
    odom = np.zeros(3)
    for _ in range(40):  # forward 2 cm and a little turn per scan, odometry exact
        step = np.array([0.02, 0.0, 0.01])
        c, s = math.cos(truth[2]), math.sin(truth[2])
        truth = truth + [c * step[0], s * step[0], step[2]]
        c, s = math.cos(odom[2]), math.sin(odom[2])
        odom = odom + [c * step[0], s * step[0], step[2]]
        ranges, angles = _scan_at(caster, tuple(truth))
        result = loc.scan_update(0.0, tuple(odom), ranges, angles)
    assert result.source == "mcl" and result.weighted
    assert math.hypot(result.x - truth[0], result.y - truth[1]) < 0.05
    assert abs(math.remainder(result.yaw - truth[2], 2 * math.pi)) < math.radians(2)
    assert (
        cov3_from_ros(result.covariance)[0, 0] < INITIAL_POSE_COVARIANCE[0, 0] / 10
    )  # it converged


def test_standing_still_weights_once_and_odometry_alone_grows_the_covariance(
    world_map: object,
) -> None:
    caster = make_ray_caster(world_map, 3.5, "exact")  # type: ignore[arg-type]
    loc = _localizer(world_map, MCLConfig(particles=500, seed=1))
    loc.initialize_pose((-2.0, -0.5, 0.0), np.diag([0.01**2, 0.01**2, math.radians(1) ** 2]))
    ranges, angles = _scan_at(caster, (-2.0, -0.5, 0.0))
    first = loc.scan_update(1.0, (0.0, 0.0, 0.0), ranges, angles, with_particles=True)
    second = loc.scan_update(1.2, (0.0, 0.0, 0.0), ranges, angles)
    assert first.weighted and not second.weighted
    assert (
        first.particles is not None
        and first.particles.shape == (500, 3)
        and second.particles is None
    )
    spread = [cov3_from_ros(first.covariance)[0, 0]]
    for i in range(1, 11):  # the lidar is gone; 1 m of odometry
        r = loc.odometry_update(1.2 + i, (0.1 * i, 0.0, 0.0))
        spread.append(cov3_from_ros(r.covariance)[0, 0] + cov3_from_ros(r.covariance)[1, 1])
    assert r.source == "odometry" and r.x == pytest.approx(-1.0, abs=0.1)
    assert spread[-1] > 4 * spread[1] and all(
        b >= a * 0.8 for a, b in zip(spread[1:], spread[2:], strict=False)
    )
    assert loc.status()["odometry_only_updates"] == 10


def test_global_initialisation_spreads_over_the_free_map(world_map: object) -> None:
    loc = _localizer(world_map, MCLConfig(particles=500, seed=0))
    assert not loc.initialized
    loc.initialize_global()
    p = loc.mcl.particles
    assert loc.initialized and p[:, 0].std() > 0.8 and p[:, 1].std() > 0.8


@pytest.mark.parametrize("start", ["global", "rough"])
def test_standing_unconverged_keeps_localizing_until_it_converges(
    world_map: object, start: str
) -> None:
    """A robot that stands still after a global start (or a rough initial pose) still finds
    itself: unconverged, each scan is weighted after roughening the set; converged, no more."""
    caster = make_ray_caster(world_map, 3.5, "exact")  # type: ignore[arg-type]
    loc = _localizer(world_map, MCLConfig(particles=2000, seed=3))
    truth = (-2.0, -0.5, 0.0)
    if start == "global":
        loc.initialize_global()
    else:  # nav2's default spread around a guess 30 cm and 10° off
        loc.initialize_pose((-1.75, -0.35, math.radians(10)))
    ranges, angles = _scan_at(caster, truth)
    results = [loc.scan_update(1.0 + 0.2 * i, (0.0, 0.0, 0.0), ranges, angles) for i in range(150)]
    last = results[-1]
    assert math.hypot(last.x - truth[0], last.y - truth[1]) < 0.10 and abs(last.yaw) < math.radians(
        3
    )
    assert loc.searching_scans > 5
    # once converged it stops re-weighting the same scan
    assert not results[-1].weighted and loc.status()["searching_scans"] == loc.searching_scans


# --- deskewing in the cycle: a robot spinning in place at the burger's top speed ---------------


def _spinning_scan(
    caster: object, pose_at: object, t0: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """An LDS-01 revolution of a robot moving during it: reading k is taken at t0 + k·dt, from
    the sensor pose at that time, and lands in beam 359 - k (drivers/scan.py)."""
    k = np.arange(360)
    beams = 359 - k
    poses = np.array([pose_at(t0 + i * dt) for i in k])  # type: ignore[operator]
    sx = poses[:, 0] + np.cos(poses[:, 2]) * LASER[0]
    sy = poses[:, 1] + np.sin(poses[:, 2]) * LASER[0]
    angles = np.arange(360) * (2 * math.pi / 360)
    z = caster.cast(sx, sy, poses[:, 2] + angles[beams])  # type: ignore[attr-defined]
    ranges = np.zeros(360, dtype=np.float32)
    ranges[beams] = np.where(z >= 3.5, 0.0, z)
    return ranges, angles


@pytest.mark.parametrize("deskewed", [True, False])
def test_deskewing_keeps_a_fast_spinning_robot_localized(world_map: object, deskewed: bool) -> None:
    """2.8 rad/s: one 0.2 s revolution spans 32°. Deskewed, the filter holds the pose within
    2 cm / 1°; fed the skewed scans as they are, it does not (measured: see the asserts)."""
    caster = make_ray_caster(world_map, 3.5, "exact")  # type: ignore[arg-type]
    loc = _localizer(world_map, MCLConfig(particles=1000, alphas=(0.05,) * 4, seed=5))
    w, dt = 2.8, 0.2 / 360
    truth = lambda t: (-2.0, -0.5, w * t)  # noqa: E731
    loc.initialize_pose(truth(0.1), np.diag([0.02**2, 0.02**2, math.radians(2) ** 2]))
    errors = []
    for i in range(25):  # 5 s, 14 turns
        t0 = 0.2 * i
        ranges, angles = _spinning_scan(caster, truth, t0, dt)
        mid = t0 + 179.5 * dt
        x, y, yaw = truth(mid)
        motion = RevolutionMotion(0.0, w, beam_time_offsets(t0, dt, 360, 359, mid))
        r = loc.scan_update(mid, (x, y, yaw), ranges, angles, motion=motion if deskewed else None)
        errors.append((math.hypot(r.x - x, r.y - y), abs(math.remainder(r.yaw - yaw, 2 * math.pi))))
    e = np.array(errors[5:])
    rms_pos, rms_yaw = np.sqrt(np.mean(e**2, axis=0))
    print(f"deskew {deskewed}: {100 * rms_pos:.1f} cm, {math.degrees(rms_yaw):.2f}°")
    assert loc.deskewed_scans == (25 if deskewed else 0)
    if deskewed:
        assert rms_pos < 0.02 and rms_yaw < math.radians(1.0)
    else:
        assert rms_pos > 0.02 or rms_yaw > math.radians(1.0)


def test_mcl_settings_steer_the_cycle_the_localizer_runs(world_map: object) -> None:
    """[mcl] update_min_d reaches the one cycle: 2 cm per scan with a 5 cm gate weights the
    first scan, then every third (6 cm); without still_roughening a robot standing still
    unconverged waits instead of searching."""
    caster = make_ray_caster(world_map, 3.5, "exact")  # type: ignore[arg-type]
    cfg = MCLConfig(particles=300, seed=2, update_min_d=0.05, still_roughening=(0.0, 0.0, 0.0))
    loc = _localizer(world_map, cfg, caster=caster)
    assert loc.mcl.config is cfg
    loc.initialize_pose((-2.0, -0.5, 0.0))
    weighted = []
    for i in range(7):
        ranges, angles = _scan_at(caster, (-2.0 + 0.02 * i, -0.5, 0.0))
        weighted.append(loc.scan_update(0.2 * i, (0.02 * i, 0.0, 0.0), ranges, angles).weighted)
    assert weighted == [True, False, False, True, False, False, True]
    still = [loc.scan_update(2.0 + i, (0.12, 0.0, 0.0), ranges, angles).weighted for i in range(3)]
    assert still == [False, False, False] and loc.searching_scans == 0
