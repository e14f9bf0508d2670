"""The simulated body: exact arcs with noise off, the lecture's noise statistics with it on."""

from __future__ import annotations

import math

import numpy as np
import pytest
from fake_clock import FakeClock

from drivers.tb3_models import MODELS
from firmware_sim.robot import SimRobot, WheelNoise


def test_straight_line_and_circle_are_exact_without_noise() -> None:
    clock = FakeClock()
    robot = SimRobot(MODELS["burger"], clock=clock)
    robot.set_body_velocity(0.1, 0.0)
    robot.advance(clock.now + 2.0)
    x, y, yaw = robot.pose
    assert x == pytest.approx(0.2, abs=1e-9) and y == pytest.approx(0.0, abs=1e-12)
    # a full circle of radius 0.5 m returns to the start
    robot2 = SimRobot(MODELS["burger"], clock=clock)
    robot2.set_body_velocity(0.1, 0.2)
    robot2.advance(clock.now + 2 * math.pi / 0.2)
    x, y, yaw = robot2.pose
    assert math.hypot(x, y) < 1e-9 and abs(yaw) < 1e-9


def test_pose_at_interpolates_along_the_arc() -> None:
    clock = FakeClock()
    robot = SimRobot(MODELS["burger"], clock=clock)
    t0 = clock.now
    robot.set_body_velocity(0.2, 0.0)
    robot.advance(t0 + 1.0)
    assert robot.pose_at(t0 + 0.5)[0] == pytest.approx(0.1, abs=1e-9)
    assert robot.pose_at(t0 - 5.0)[0] == pytest.approx(0.0)


def test_right_wheel_faster_turns_left() -> None:
    clock = FakeClock()
    robot = SimRobot(MODELS["burger"], clock=clock)
    robot.set_wheel_velocity(1.0, 2.0)
    robot.advance(clock.now + 0.5)
    assert robot.pose[2] > 0 and robot.pose[1] > 0


def test_wheel_noise_has_the_seed_standard_deviation() -> None:
    clock = FakeClock()
    noise = WheelNoise(0.05, 0.0, 0.0, 0.15)
    robot = SimRobot(MODELS["burger"], noise=noise, rng=np.random.default_rng(1), clock=clock)
    robot.set_wheel_velocity(3.0, 3.0)
    left, right = [], []
    for k in range(1, 4001):
        robot.advance(clock.now + k * 0.02 - 0.01)
        ul, ur = robot.ground_wheel_velocity_rad_s
        left.append(ul)
        right.append(ur)
    assert np.mean(left) == pytest.approx(3.0, abs=0.02)
    assert np.std(left) == pytest.approx(0.05 * 3, rel=0.06)
    assert np.std(right) == pytest.approx(0.15 * 3, rel=0.06)


def test_encoders_count_the_commanded_rotation_and_noise_moves_the_truth() -> None:
    clock = FakeClock()
    robot = SimRobot(
        MODELS["burger"],
        noise=WheelNoise(0.1, 0.1, 0.1, 0.1),
        rng=np.random.default_rng(3),
        clock=clock,
    )
    robot.set_wheel_velocity(2.0, 2.0)
    robot.advance(clock.now + 10.0)
    assert robot.wheel_angle_rad == pytest.approx([20.0, 20.0])
    assert robot.wheel_velocity_rad_s == (2.0, 2.0)
    x, y, yaw = robot.pose
    # odometry from the encoders says 20 rad * r straight ahead; the truth has drifted
    assert abs(x - 20.0 * 0.033) > 1e-4 or abs(yaw) > 1e-3
