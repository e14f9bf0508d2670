"""MCL with a range finder (the lecture's sonar-array example), on the TurtleBot3 World map.

The example: docs/estimator-models.md §6.5.

Global localisation: the particles start uniform over free space; the robot drives a path
through the cylinder field; 60-beam scans are simulated with the estimator's exact ray caster
on the same map (plus 1 cm noise) and weighted with the beam model. The figure shows the cloud
at a few moments, the true path and the MCL mean path.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..maps import builtin_map_path, load_map
from ..mcl import MCLConfig, MonteCarloLocalization
from ..raycast import make_ray_caster
from ..sensors import BeamModel, BeamModelParams
from ._plot import draw_grid, pyplot, save

__all__ = ["PATH_CORNERS", "plot_range_mcl", "range_mcl_run", "true_path"]

PATH_CORNERS = (
    (-2.0, -0.5),
    (-2.0, -1.0),
    (-1.6, -1.6),
    (-0.55, -1.6),
    (-0.55, -0.55),
    (0.55, -0.55),
    (0.55, 0.55),
)
STEP_M = 0.1
MAX_RANGE = 3.5
BEAMS = np.arange(0, 360, 6) * (math.pi / 180)  # 60 beams over the full circle
SNAPSHOTS = (0, 3, 10)


def true_path(
    corners: tuple[tuple[float, float], ...] = PATH_CORNERS, step: float = STEP_M
) -> np.ndarray:
    """Poses (K, 3) every ``step`` metres along the corners, heading along each leg."""
    poses = []
    for (x0, y0), (x1, y1) in zip(corners[:-1], corners[1:], strict=True):
        length = math.hypot(x1 - x0, y1 - y0)
        heading = math.atan2(y1 - y0, x1 - x0)
        for s in np.arange(0.0, length, step):
            poses.append((x0 + s * math.cos(heading), y0 + s * math.sin(heading), heading))
    return np.array(poses)


def range_mcl_run(rng: np.random.Generator) -> dict[str, object]:
    """{"grid", "true" (K, 3), "mcl" (K, 3), "snapshots": {step: particles (M, 3)}}."""
    grid = load_map(builtin_map_path())
    params = BeamModelParams(max_range=MAX_RANGE)
    beam = BeamModel(grid, params, make_ray_caster(grid, MAX_RANGE, "lut"), max_beams=60)
    truth_caster = make_ray_caster(grid, MAX_RANGE, "exact")
    cfg = MCLConfig(kld=True, min_particles=1000, max_particles=20_000, alphas=(0.05,) * 4)
    mcl = MonteCarloLocalization(grid, beam, cfg, rng)
    mcl.initialize_global()
    truth = true_path()
    odom = truth[0].copy()
    est, snaps = [], {}
    for k, pose in enumerate(truth):
        if k:  # odometry: the true step with 3 % scale error and a little heading noise
            prev = truth[k - 1]
            d = pose[:2] - prev[:2]
            scale = 1.0 + 0.03 * rng.standard_normal()
            c, s = math.cos(odom[2] - prev[2]), math.sin(odom[2] - prev[2])
            odom = odom + [scale * (c * d[0] - s * d[1]), scale * (s * d[0] + c * d[1]), 0.0]
            odom[2] += (pose[2] - prev[2]) + 0.01 * rng.standard_normal()
        z = truth_caster.cast_poses(pose[None], BEAMS)[0] + 0.01 * rng.standard_normal(BEAMS.size)
        z = np.where(z >= MAX_RANGE, 0.0, z)
        if k in SNAPSHOTS:
            snaps[k] = mcl.particles.copy()
        e = mcl.step(odom, z, BEAMS)
        est.append(e.pose)
    snaps[len(truth) - 1] = mcl.particles.copy()
    return {"grid": grid, "true": truth, "mcl": np.array(est), "snapshots": snaps}


def plot_range_mcl(outdir: Path, seed: int = 0) -> Path:
    plt = pyplot()
    run = range_mcl_run(np.random.default_rng(seed))
    snaps: dict[int, np.ndarray] = run["snapshots"]  # type: ignore[assignment]
    truth: np.ndarray = run["true"]  # type: ignore[assignment]
    est: np.ndarray = run["mcl"]  # type: ignore[assignment]
    fig, axes = plt.subplots(1, len(snaps), figsize=(4.5 * len(snaps), 4.5))
    for ax, (k, particles) in zip(axes, sorted(snaps.items()), strict=True):
        draw_grid(ax, run["grid"])
        sub = particles[:: max(1, len(particles) // 3000)]
        ax.plot(
            sub[:, 0], sub[:, 1], ".", ms=1, color="tab:orange", label=f"{len(particles)} particles"
        )
        ax.plot(truth[: k + 1, 0], truth[: k + 1, 1], "-", color="tab:blue", label="true path")
        # from step 1: the mean of the uniform start cloud is no estimate of anything
        ax.plot(est[1 : k + 1, 0], est[1 : k + 1, 1], ".-", ms=3, color="tab:red", label="MCL mean")
        ax.set_xlim(-3.2, 3.0)
        ax.set_ylim(-2.9, 2.9)
        ax.set_title(f"step {k}")
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle("MCL with a range finder (beam model, 60 beams) — global localisation")
    return save(fig, outdir, "mcl_range_finder")
