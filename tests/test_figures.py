"""The lecture's figures: the statistics behind each one, and the script writing the PNGs."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from estimator.figures import (
    diff_drive_clouds,
    landmark_mcl_run,
    motion_with_map_samples,
    range_mcl_run,
)
from estimator.figures.diff_drive import CASES, DT, STEPS, WHEEL_RADIUS, WHEEL_SEPARATION, X0
from estimator.figures.motion_map import corridor_map
from estimator.motion import wrap_angle


def _principal_angle(xy: np.ndarray) -> float:
    vals, vecs = np.linalg.eigh(np.cov(xy.T))
    v = vecs[:, np.argmax(vals)]
    return math.atan2(v[1], v[0]) % math.pi


def test_straight_command_moves_the_cloud_along_the_heading_and_spreads_sideways_later() -> None:
    clouds = diff_drive_clouds(CASES[0], np.random.default_rng(0), n=20_000)
    v = WHEEL_RADIUS * 3.0  # r (u_l + u_r) / 2 = 0.15 m/s
    for k in range(1, STEPS + 1):
        mean = clouds[k, :, :2].mean(axis=0)
        along = mean @ [math.cos(X0[2]), math.sin(X0[2])]
        assert along == pytest.approx(v * k * DT, rel=0.05)  # heading noise shortens it a little
    # after one step every robot moved along the initial heading: the cloud is a segment at π/4
    first = clouds[1, :, :2]
    assert _principal_angle(first) == pytest.approx(math.pi / 4, abs=1e-6)
    across = first @ [-math.sin(X0[2]), math.cos(X0[2])]
    assert np.abs(across).max() < 1e-12
    # the translation spread: var(r/2 (ε_l + ε_r) Δt) with variances α(|u_l| + |u_r|) = 0.3
    along = first @ [math.cos(X0[2]), math.sin(X0[2])]
    assert along.std() == pytest.approx(WHEEL_RADIUS / 2 * math.sqrt(0.6) * DT, rel=0.03)
    # later the heading noise bends the paths: spread across the heading grows
    assert clouds[STEPS, :, :2].dot([-math.sin(X0[2]), math.cos(X0[2])]).std() > 0.03
    heading_std = wrap_angle(clouds[1, :, 2] - X0[2]).std()
    assert heading_std == pytest.approx(
        WHEEL_RADIUS / WHEEL_SEPARATION * math.sqrt(0.6) * DT, rel=0.03
    )


def test_spinning_command_turns_in_place_clockwise_with_the_noisier_right_wheel_spreading_more() -> (
    None
):
    rng = np.random.default_rng(1)
    even = diff_drive_clouds(CASES[1], rng, n=20_000)
    uneven = diff_drive_clouds(CASES[2], rng, n=20_000)
    w = WHEEL_RADIUS / WHEEL_SEPARATION * (-3.0 - 3.0)  # (r/L)(u_r − u_l) = −1 rad/s: clockwise
    for clouds, var_sum in ((even, 0.3 + 0.3), (uneven, 0.3 + 0.9)):
        mean_heading = math.atan2(np.sin(clouds[1, :, 2]).mean(), np.cos(clouds[1, :, 2]).mean())
        assert mean_heading == pytest.approx(X0[2] + w * DT, abs=0.02)
        assert np.abs(clouds[1, :, :2].mean(axis=0)).max() < 0.002  # no net translation
        # each step moves r/2 (ε_l + ε_r) Δt along the current heading: E|p|² adds up per step
        spread2 = (clouds[STEPS, :, :2] ** 2).sum(axis=1).mean()
        assert spread2 == pytest.approx(STEPS * (WHEEL_RADIUS / 2 * DT) ** 2 * var_sum, rel=0.05)
        # one step: the small translation noise acts along the initial heading only
        assert _principal_angle(clouds[1, :, :2]) == pytest.approx(math.pi / 4, abs=1e-6)
    # α3,4 = 0.15: var(ε_r − ε_l) goes from 0.3 + 0.3 to 0.3 + 0.9 — twice the heading variance
    ratio = (
        wrap_angle(uneven[1, :, 2] - X0[2] - w * DT).std()
        / wrap_angle(even[1, :, 2] - X0[2] - w * DT).std()
    )
    assert ratio == pytest.approx(math.sqrt(2.0), rel=0.04)


def test_motion_with_map_keeps_the_samples_in_free_space() -> None:
    s = motion_with_map_samples(np.random.default_rng(2), n=5000)
    grid = corridor_map()
    free_in = grid.is_free(s["free"][:, 0], s["free"][:, 1])
    assert 0.1 < 1 - free_in.mean() < 0.6  # the free-space model reaches into the walls
    assert np.all(grid.is_free(s["with_map"][:, 0], s["with_map"][:, 1]))
    assert np.all(s["pi"] == 1.0)
    # inside free space both clouds are the same distribution: similar means where they overlap
    kept = s["free"][free_in]
    assert np.abs(kept[:, :2].mean(axis=0) - s["with_map"][:, :2].mean(axis=0)).max() < 0.05


def test_landmark_mcl_mean_path_follows_the_true_path_not_the_commanded_one() -> None:
    run = landmark_mcl_run(np.random.default_rng(3))
    err = np.hypot(*(run["mcl"][:, :2] - run["true"][:, :2]).T)
    drift = np.hypot(*(run["commanded"][:, :2] - run["true"][:, :2]).T)
    assert math.sqrt(np.mean(err**2)) < 0.1
    assert drift[-1] > 0.5 and drift[-1] > 5 * err[-1]


def test_range_finder_mcl_converges_from_a_uniform_start() -> None:
    run = range_mcl_run(np.random.default_rng(4))
    truth, est, snaps = run["true"], run["mcl"], run["snapshots"]
    assert isinstance(snaps, dict) and isinstance(truth, np.ndarray) and isinstance(est, np.ndarray)
    spread = {k: float(np.linalg.norm(p[:, :2].std(axis=0))) for k, p in snaps.items()}
    assert spread[0] > 1.0  # uniform over the arena
    assert spread[max(spread)] < 0.2  # one tight cloud at the end
    err = np.hypot(*(est[-15:, :2] - truth[-15:, :2]).T)
    assert err.max() < 0.15


@pytest.mark.timeout(120)
def test_figure_script_writes_the_pngs(tmp_path: Path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "estimator.figures", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=110,
    )
    assert out.returncode == 0, out.stderr
    names = {"diff_drive_samples", "motion_with_map", "mcl_landmarks", "mcl_range_finder"}
    assert {p.stem for p in tmp_path.glob("*.png")} == names
    for p in tmp_path.glob("*.png"):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    assert len(out.stdout.split()) == 4
