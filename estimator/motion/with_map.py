"""Motion with a map (Probabilistic Robotics §5.5; docs/estimator-models.md §6.3).

p(x_t | u_t, x_{t−1}, m) ≈ η · p(x_t | u_t, x_{t−1}) · p(x_t | m): the free-space motion model
times a map prior that is zero where the robot cannot be. The sampler draws from the free-space
model and redraws every pose whose prior is zero, up to a bounded number of tries (the lecture's
do … until π > 0 loop has no bound; a pose boxed in by walls would loop forever).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

__all__ = [
    "FreeSpaceGrid",
    "free_space_prior",
    "motion_model_with_map",
    "sample_motion_model_with_map",
]

Sampler = Callable[[Any, np.ndarray, np.random.Generator], np.ndarray]
MapPrior = Callable[[np.ndarray], np.ndarray]


class FreeSpaceGrid(Protocol):
    """Anything that answers "is (x, y) free?" element-wise (estimator.maps.OccupancyGrid does)."""

    def is_free(self, x: Any, y: Any) -> np.ndarray: ...


def free_space_prior(grid: FreeSpaceGrid) -> MapPrior:
    """p(x | m) ∝ 1 in free cells, 0 in occupied, unknown or off-map ones.

    Returns a function poses (K, 3) → (K,) float64 in {0, 1} (unnormalised: η absorbs it).
    """

    def prior(poses: np.ndarray) -> np.ndarray:
        p = np.asarray(poses, dtype=np.float64)
        return np.asarray(grid.is_free(p[:, 0], p[:, 1]), dtype=np.float64)

    return prior


def sample_motion_model_with_map(
    u: Any,
    particles: np.ndarray,
    sample_motion_model: Sampler,
    map_prior: MapPrior,
    rng: np.random.Generator,
    *,
    max_tries: int = 100,
) -> tuple[np.ndarray, np.ndarray]:
    """The lecture's sample_motion_model_with_map for all particles at once.

    u: the control, passed through to ``sample_motion_model(u, particles, rng)`` (e.g. a
    ``functools.partial`` of :func:`sample_motion_model_odometry` with its alphas).
    particles: (M, 3) [x, y, θ] at t−1; map_prior: poses (K, 3) → π (K,) ≥ 0.
    Each round redraws only the particles whose π is still 0, from their own x_{t−1}.
    Returns (x_t (M, 3), π (M,)); after ``max_tries`` rounds a particle that never reached
    free space keeps its last draw with π = 0 (the caller may drop or down-weight it).
    """
    if max_tries < 1:
        raise ValueError("max_tries must be >= 1")
    x_prev = np.asarray(particles, dtype=np.float64)
    x_t = np.asarray(sample_motion_model(u, x_prev, rng), dtype=np.float64)
    pi = np.asarray(map_prior(x_t), dtype=np.float64)
    for _ in range(max_tries - 1):
        bad = np.flatnonzero(pi <= 0.0)
        if bad.size == 0:
            break
        x_t[bad] = sample_motion_model(u, x_prev[bad], rng)  # line 3, only where π = 0
        pi[bad] = map_prior(x_t[bad])  # line 4
    return x_t, pi


def motion_model_with_map(
    x_t: np.ndarray,
    u: Any,
    x_prev: np.ndarray,
    motion_model: Callable[[np.ndarray, Any, np.ndarray], np.ndarray],
    map_prior: MapPrior,
) -> np.ndarray:
    """The lecture's motion_model_with_map: p(x_t | u_t, x_{t−1}) · p(x_t | m), unnormalised.

    x_t: (K, 3) hypotheses; x_prev: (3,) or (K, 3); motion_model(x_t, u, x_prev) → (K,)
    (e.g. a partial of :func:`motion_model_odometry`). Returns (K,) float64.
    """
    x_t = np.atleast_2d(np.asarray(x_t, dtype=np.float64))
    return np.asarray(motion_model(x_t, u, x_prev), dtype=np.float64) * map_prior(x_t)
