"""Motion with a map: free-space samples vs samples that respect the map (the lecture's figure;
docs/estimator-models.md §6.3).

A robot drives 1.6 m forward along a corridor and turns left; the odometry model's cloud
reaches into the walls. sample_motion_model_with_map redraws every sample that lands in an
occupied (or unknown) cell, so the map-aware cloud stays in free space.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..maps import OccupancyGrid
from ..motion import free_space_prior, sample_motion_model_odometry, sample_motion_model_with_map
from ._plot import draw_grid, pyplot, save

__all__ = ["corridor_map", "motion_with_map_samples", "plot_motion_with_map"]

ALPHAS = (0.1, 0.05, 0.1, 0.05)
X0 = np.array([0.5, 1.0, 0.0])
ODOMETRY = (np.array([0.0, 0.0, 0.0]), np.array([1.6, 0.3, 0.8]))


def corridor_map() -> OccupancyGrid:
    """4 m × 3 m at 5 cm: a 1 m wide corridor along x that opens into a room at its far end."""
    data = np.full((60, 80), 100, dtype=np.int8)
    data[10:30, 0:45] = 0  # corridor y ∈ [0.5, 1.5), x < 2.25
    data[5:55, 45:78] = 0  # room x ∈ [2.25, 3.9), y ∈ [0.25, 2.75)
    return OccupancyGrid(data, 0.05, (0.0, 0.0, 0.0))


def motion_with_map_samples(rng: np.random.Generator, n: int = 500) -> dict[str, np.ndarray]:
    """{"free": (n, 3), "with_map": (n, 3), "pi": (n,)} after the odometry step from X0."""
    grid = corridor_map()
    start = np.tile(X0, (n, 1))
    free = sample_motion_model_odometry(ODOMETRY, start, ALPHAS, rng)

    def sampler(u, particles, g):  # type: ignore[no-untyped-def]
        return sample_motion_model_odometry(u, particles, ALPHAS, g)

    with_map, pi = sample_motion_model_with_map(
        ODOMETRY, start, sampler, free_space_prior(grid), rng
    )
    return {"free": free, "with_map": with_map, "pi": pi}


def plot_motion_with_map(outdir: Path, seed: int = 0) -> Path:
    plt = pyplot()
    s = motion_with_map_samples(np.random.default_rng(seed))
    grid = corridor_map()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, key, title in (
        (axes[0], "free", "(a) p(x_t | u_t, x_t−1)"),
        (axes[1], "with_map", "(b) p(x_t | u_t, x_t−1, m)"),
    ):
        draw_grid(ax, grid)
        ax.plot(s[key][:, 0], s[key][:, 1], ".", ms=2, color="tab:blue")
        ax.plot(*X0[:2], "o", color="red")
        ax.set_title(title)
        ax.set_aspect("equal")
    return save(fig, outdir, "motion_with_map")
