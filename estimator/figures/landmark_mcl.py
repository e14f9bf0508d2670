"""MCL with six landmarks (the lecture's landmark-based MCL example, docs/estimator-models.md §6.5).

The robot is commanded around a loop with (v, ω); its true motion is the book's velocity model
with noise, so the commanded path (what odometry believes) drifts away from the true one. Each
step it measures range, bearing and signature of all six landmarks; MCL with the odometry
motion model and the landmark model follows the true path.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..maps import FeatureMap, OccupancyGrid
from ..mcl import LandmarkSensorModel, MCLConfig, MonteCarloLocalization
from ..motion import sample_motion_model_velocity
from ._plot import pyplot, save

__all__ = ["SIX_LANDMARKS", "landmark_mcl_run", "plot_landmark_mcl"]

SIX_LANDMARKS = FeatureMap.from_landmarks(
    [
        (0.0, 0.0, 1.0),
        (4.0, 0.0, 2.0),
        (8.0, 0.0, 3.0),
        (8.0, 5.0, 4.0),
        (4.0, 5.0, 5.0),
        (0.0, 5.0, 6.0),
    ]
)
SIGMAS = (0.2, 0.05, 0.1)  # range m, bearing rad, signature
VELOCITY_ALPHAS = (0.02, 0.005, 0.005, 0.02, 0.002, 0.002)
DT, STEPS = 0.5, 80


def _commands() -> list[tuple[float, float]]:
    """A rounded rectangle through the landmark field: straights and left turns."""
    straight, turn = [(0.4, 0.0)] * 12, [(0.4, math.pi / 2 / 5 / DT)] * 5
    return (straight + turn) * 4 + straight[: STEPS - 68]


def landmark_mcl_run(rng: np.random.Generator, particles: int = 1000) -> dict[str, np.ndarray]:
    """{"commanded", "true", "mcl"}: (STEPS + 1, 3) paths, and "landmarks" (6, 2)."""
    area = OccupancyGrid(np.zeros((70, 110), dtype=np.int8), 0.1, (-1.5, -1.0, 0.0))
    sensor = LandmarkSensorModel(SIX_LANDMARKS, SIGMAS)
    cfg = MCLConfig(particles=particles, alphas=(0.05, 0.05, 0.05, 0.05), likelihood_power=1.0)
    mcl = MonteCarloLocalization(area, sensor, cfg, rng)
    x0 = np.array([2.0, 1.0, 0.0])
    mcl.initialize_gaussian(x0, np.diag([0.05**2, 0.05**2, 0.02**2]))
    commanded, true, est = [x0], [x0], [x0]
    for u in _commands()[:STEPS]:
        # odometry reports the commanded motion; the robot really does a noisy version of it
        commanded.append(sample_motion_model_velocity(u, commanded[-1][None], DT, [0] * 6, rng)[0])
        true.append(sample_motion_model_velocity(u, true[-1][None], DT, VELOCITY_ALPHAS, rng)[0])
        features, ids = sensor.observe(true[-1], rng)
        e = mcl.step(commanded[-1], features, ids)
        est.append(np.array(e.pose))
    return {
        "commanded": np.array(commanded),
        "true": np.array(true),
        "mcl": np.array(est),
        "landmarks": np.array(SIX_LANDMARKS.positions),
    }


def plot_landmark_mcl(outdir: Path, seed: int = 0) -> Path:
    plt = pyplot()
    run = landmark_mcl_run(np.random.default_rng(seed))
    fig, ax = plt.subplots(figsize=(9, 6))
    lm = run["landmarks"]
    ax.plot(lm[:, 0], lm[:, 1], "k*", ms=14, label="landmarks")
    for i, (x, y) in enumerate(lm, start=1):
        ax.annotate(str(i), (x, y), textcoords="offset points", xytext=(6, 6))
    ax.plot(
        run["commanded"][:, 0],
        run["commanded"][:, 1],
        ":",
        color="gray",
        label="path from commanded control",
    )
    ax.plot(run["true"][:, 0], run["true"][:, 1], "-", color="tab:blue", label="true trajectory")
    ax.plot(run["mcl"][:, 0], run["mcl"][:, 1], "-", color="tab:red", label="MCL mean path")
    ax.set_aspect("equal")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="center", fontsize=8)
    ax.set_title("MCL with six landmarks (range, bearing, signature)")
    return save(fig, outdir, "mcl_landmarks")
