"""MCL acceptance on the TurtleBot3 World: tracking, global localisation, kidnapping.

The truth comes from firmware_sim: a SimRobot (noisy wheels) driven around the world's default
patrol, scans ray-cast on the exact world geometry from the laser's pose (LDS-01: 360 beams,
0.12–3.5 m, σ 1 cm as in the Gazebo model, 2 % lost returns reported as 0), odometry from the
true motion with scale and heading errors. The filter sees only odometry and scans and
localises on the ROS map of the same world (data/maps/turtlebot3_world). Simulated time runs as
fast as the CPU allows.

Every run goes through the production cycle: the bridge's Localizer (the object the service and
``tb3-bridge replay`` feed) with its beam model and the ray caster ``make_ray_caster(...,
"auto")`` chooses, and so ``MonteCarloLocalization.cycle`` with the run's MCLConfig.

Known floor: that map is offset from the Gazebo geometry by about 3 cm in x (occupied cells fit
the world best shifted by −3 cm), so even a perfect filter shows ~3 cm of position error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest

from bridge.service.localizer import Localizer, PoseResult
from drivers.tb3_models import MODELS
from estimator.maps import builtin_map_path, load_map
from estimator.mcl import MCLConfig, PoseEstimate
from estimator.raycast import RayCaster, make_ray_caster
from firmware_sim.patrol import default_patrol
from firmware_sim.robot import SimRobot, WheelNoise
from firmware_sim.world import load_world
from tb3_common.angles import wrap_angle

pytestmark = pytest.mark.slow

MODEL = MODELS["burger"]
LASER_POSE = (MODEL.lidar_offset_x_m, 0.0, 0.0)
BEAM_ANGLES = np.arange(360) * (2 * math.pi / 360)  # LDS-01: angle_min 0, 1° increment
SCAN_DT = 0.2  # 5 Hz
CONTROL_DT = 0.1
MAX_RANGE, RANGE_MIN = 3.5, 0.12

# The configuration for global localisation and kidnapping: KLD from 30 000 particles down to
# 2000, Augmented MCL (estimator.mcl.filter documents the choices).
GLOBAL = MCLConfig(
    kld=True,
    min_particles=2000,
    max_particles=30_000,
    alphas=(0.05,) * 4,
    alpha_slow=0.05,
    alpha_fast=0.5,
)


class PatrolSim:
    """Truth, odometry and scans for one run, in simulated time."""

    def __init__(self, world, seed: int, odom_noise=(0.02, 0.02, 0.01)) -> None:  # type: ignore[no-untyped-def]
        self.rng = np.random.default_rng(seed)
        self.t = 1.0e9
        self.world = world
        self.robot = SimRobot(
            MODEL,
            world.spawn,
            noise=WheelNoise(0.01, 0.0, 0.0, 0.01),
            rng=np.random.default_rng(seed + 1000),
            clock=lambda: self.t,
        )
        self.patrol = default_patrol("turtlebot3_world", MODEL)
        self.odom = np.zeros(3)
        self._prev = np.array(self.robot.pose)
        self.k_trans, self.k_rot, self.k_rot_per_m = odom_noise

    @property
    def pose(self) -> np.ndarray:
        return np.array(self.robot.pose)

    def drive(self, seconds: float) -> None:
        """Patrol for ``seconds``, integrating noisy odometry from the true motion."""
        for _ in range(round(seconds / CONTROL_DT)):
            v, w = self.patrol.command(self.robot.pose)
            self.robot.set_body_velocity(v, w, now=self.t)
            self.t += CONTROL_DT
            self.robot.advance(self.t)
            self._integrate_odometry()

    def _integrate_odometry(self) -> None:
        cur = self.pose
        d = cur[:2] - self._prev[:2]
        c, s = math.cos(self._prev[2]), math.sin(self._prev[2])
        fwd, left = c * d[0] + s * d[1], -s * d[0] + c * d[1]  # motion in the robot's frame
        turn = wrap_angle(cur[2] - self._prev[2])
        trans = math.hypot(fwd, left)
        scale = 1.0 + self.k_trans * self.rng.standard_normal()
        fwd, left = fwd * scale, left * scale
        turn += (
            self.k_rot * abs(turn) * self.rng.standard_normal()
            + self.k_rot_per_m * trans * self.rng.standard_normal()
        )
        c, s = math.cos(self.odom[2]), math.sin(self.odom[2])
        self.odom = self.odom + [c * fwd - s * left, s * fwd + c * left, 0.0]
        self.odom[2] = wrap_angle(self.odom[2] + turn)
        self._prev = cur

    def teleport(self, pose: tuple[float, float, float]) -> None:
        self.robot.teleport(pose, now=self.t)
        self._prev = self.pose  # the wheels do not notice a kidnapping
        self.patrol = default_patrol("turtlebot3_world", MODEL)

    def scan(self) -> np.ndarray:
        x, y, th = self.robot.pose
        lx = x + LASER_POSE[0] * math.cos(th)
        ly = y + LASER_POSE[0] * math.sin(th)
        r = self.world.raycast(np.full(360, lx), np.full(360, ly), th + BEAM_ANGLES, MAX_RANGE)
        r = r + 0.01 * self.rng.standard_normal(360)
        lost = self.rng.random(360) < 0.02
        r[~np.isfinite(r) | (r > MAX_RANGE) | (r < RANGE_MIN) | lost] = (
            0.0  # as the LDS driver reports
        )
        return r.astype(np.float32)

    def step(self, loc: Localizer) -> PoseResult:
        self.drive(SCAN_DT)
        x, y, yaw = (float(v) for v in self.odom)
        return loc.scan_update(self.t, (x, y, yaw), self.scan(), BEAM_ANGLES)

    def error(self, est: PoseEstimate | PoseResult) -> tuple[float, float]:
        x, y, th = self.robot.pose
        return math.hypot(est.x - x, est.y - y), abs(wrap_angle(est.yaw - th))


@dataclass
class Setup:
    grid: object
    caster: RayCaster
    world: object

    def localizer(self, config: MCLConfig) -> Localizer:
        """The service's Localizer for a burger's LDS-01 (60 beams, as the service uses)."""
        return Localizer(
            self.grid,  # type: ignore[arg-type]
            laser_pose=LASER_POSE,
            range_min=RANGE_MIN,
            range_max=MAX_RANGE,
            config=config,
            caster=self.caster,
        )


@pytest.fixture(scope="module")
def setup() -> Setup:
    grid = load_map(builtin_map_path())
    caster = make_ray_caster(grid, MAX_RANGE, "auto")  # the service's and replay's choice
    return Setup(grid, caster, load_world("turtlebot3_world"))


def _converged_at(errors: list[float], threshold: float, hold_steps: int) -> int | None:
    """First step from which the error stays below threshold for hold_steps steps."""
    run = 0
    for k, e in enumerate(errors):
        run = run + 1 if e < threshold else 0
        if run >= hold_steps:
            return k - hold_steps + 1
    return None


@pytest.mark.timeout(240)
def test_tracking_three_minute_patrol_beam_model_2000_particles_60_beams(setup: Setup) -> None:
    sim = PatrolSim(setup.world, seed=11)
    rng = np.random.default_rng(12)
    cfg = MCLConfig(particles=2000, alphas=(0.05,) * 4, seed=13)
    loc = setup.localizer(cfg)
    # start from the true pose ± 0.3 m / 15°, with a covariance that admits that error
    bearing = rng.uniform(-math.pi, math.pi)
    start = sim.pose + [
        0.3 * math.cos(bearing),
        0.3 * math.sin(bearing),
        math.radians(15) * rng.choice([-1, 1]),
    ]
    loc.initialize_pose(start, np.diag([0.3**2, 0.3**2, math.radians(15) ** 2]))
    pos, yaw = [], []
    for _ in range(round(180 / SCAN_DT)):  # 3 minutes of patrol, 900 scans
        e_pos, e_yaw = sim.error(sim.step(loc))
        pos.append(e_pos)
        yaw.append(e_yaw)
    assert sim.patrol.progress_m > 25.0  # it really drove the loop
    settle = round(5.0 / SCAN_DT)  # the first 5 s pull the cloud in from 0.3 m / 15°
    rms_pos = math.sqrt(np.mean(np.square(pos[settle:])))
    rms_yaw = math.degrees(math.sqrt(np.mean(np.square(yaw[settle:]))))
    print(
        f"tracking: position RMS {rms_pos * 100:.2f} cm, yaw RMS {rms_yaw:.2f}°, max {max(pos[settle:]) * 100:.1f} cm"
    )
    assert max(pos[settle:]) < 0.15
    assert rms_pos < 0.05, f"position RMS {rms_pos * 100:.1f} cm"
    assert rms_yaw < 2.0, f"yaw RMS {rms_yaw:.2f}°"
    assert math.sqrt(np.mean(np.square(pos))) < 0.05  # even counting the first seconds


@pytest.mark.timeout(300)
def test_global_localisation_converges_in_18_of_20_seeded_runs_within_30_s(setup: Setup) -> None:
    hold = round(3.0 / SCAN_DT)
    converged = []
    for seed in range(20):
        sim = PatrolSim(setup.world, seed=100 + seed)
        sim.drive(float(np.random.default_rng(seed).uniform(0, 150)))  # start anywhere on the loop
        loc = setup.localizer(replace(GLOBAL, seed=seed))
        loc.initialize_global()
        errors: list[float] = []
        k_c = None
        while len(errors) < round(30.0 / SCAN_DT) + hold and k_c is None:
            errors.append(sim.error(sim.step(loc))[0])
            k_c = _converged_at(errors, 0.10, hold)
        converged.append(k_c is not None and k_c * SCAN_DT <= 30.0)
        print(f"global seed {seed}: converged at {None if k_c is None else k_c * SCAN_DT} s")
    assert sum(converged) >= 18, f"converged: {converged}"


@pytest.mark.timeout(300)
def test_kidnapped_robot_is_recovered_within_15_s(setup: Setup) -> None:
    hold = round(3.0 / SCAN_DT)
    for seed in range(3):
        sim = PatrolSim(setup.world, seed=200 + seed)
        sim.drive(float(np.random.default_rng(seed).uniform(0, 150)))
        loc = setup.localizer(replace(GLOBAL, seed=seed))
        loc.initialize_pose(sim.pose, np.diag([0.05**2, 0.05**2, 0.05**2]))
        for _ in range(round(10.0 / SCAN_DT)):
            last = sim.step(loc)
        assert sim.error(last)[0] < 0.1
        # carry it 2 m away, onto the patrol loop, keeping its heading
        x, y, th = sim.robot.pose
        loop = sim.patrol.waypoints
        d = np.hypot(loop[:, 0] - x, loop[:, 1] - y)
        j = int(np.argmin(np.abs(d - 2.0)))
        assert abs(d[j] - 2.0) < 0.1
        sim.teleport((float(loop[j, 0]), float(loop[j, 1]), th))
        errors: list[float] = []
        k_c = None
        while len(errors) < round(15.0 / SCAN_DT) + hold and k_c is None:
            errors.append(sim.error(sim.step(loc))[0])
            k_c = _converged_at(errors, 0.10, hold)
        print(f"kidnap seed {seed}: recovered after {None if k_c is None else k_c * SCAN_DT} s")
        assert errors[0] > 1.0  # the estimate really was lost
        assert k_c is not None and k_c * SCAN_DT <= 15.0, f"seed {seed}: not recovered in 15 s"
