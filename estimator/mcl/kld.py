"""KLD-sampling: an adaptive particle count (Probabilistic Robotics Table 8.4; Fox 2003).

Sources and nav2_amcl's variant: docs/estimator-models.md §1.10.

Particles are counted into a histogram over (x, y, θ); with k occupied bins, drawing
M_χ = (k−1)/(2ε) · [1 − 2/(9(k−1)) + √(2/(9(k−1)))·z_{1−δ}]³ samples keeps the KL divergence
between the sample-based and the true posterior below ε with probability 1 − δ
(Wilson–Hilferty approximation of the χ² quantile).

Two deliberate departures from nav2_amcl: z is the normal quantile z_{1−δ}
(AMCL's pf_z = 0.99 is fed in directly as z, which means δ ≈ 0.16), and k ≤ 1 gives the
minimum count as in the book (AMCL returns max_particles there).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "AMCL_BIN_SIZE",
    "bin_keys",
    "kld_prefix_count",
    "kld_sample_bound",
    "kld_sample_bound_reference",
]

AMCL_BIN_SIZE = (0.5, 0.5, math.radians(10.0))  # nav2 pf_kdtree.c: 0.50 m × 0.50 m × 10°

BIN_INDEX_OFFSET = 1 << 20  # cell indices are shifted non-negative before packing into an int64 key


def bin_keys(poses: np.ndarray, bin_size: tuple[float, float, float] = AMCL_BIN_SIZE) -> np.ndarray:
    """Histogram bin of each pose, packed into one int64 (equal keys = same bin).

    poses: (M, 3) [x, y, θ]; bin_size: (m, m, rad). θ bins wrap at ±π (bin count
    round(2π / bin θ)). Returns (M,) int64.
    """
    p = np.asarray(poses, dtype=np.float64)
    n_theta = max(1, round(2 * math.pi / bin_size[2]))
    ix = np.floor(p[:, 0] / bin_size[0]).astype(np.int64) + BIN_INDEX_OFFSET
    iy = np.floor(p[:, 1] / bin_size[1]).astype(np.int64) + BIN_INDEX_OFFSET
    it = np.floor((p[:, 2] + math.pi) / (2 * math.pi) * n_theta).astype(np.int64) % n_theta
    return (ix * (2 * BIN_INDEX_OFFSET) + iy) * n_theta + it


def kld_sample_bound(k: np.ndarray | int, epsilon: float, z: float) -> np.ndarray:
    """M_χ for k occupied bins (vectorised; 0 for k ≤ 1). Table 8.4 line 15."""
    k = np.asarray(k, dtype=np.float64)
    km1 = np.maximum(k - 1.0, 1.0)
    a = 2.0 / (9.0 * km1)
    m = km1 / (2.0 * epsilon) * (1.0 - a + np.sqrt(a) * z) ** 3
    return np.where(k <= 1, 0.0, np.ceil(m))


def kld_sample_bound_reference(k: int, epsilon: float, z: float) -> float:
    """Scalar M_χ straight from the formula, for tests."""
    if k <= 1:
        return 0.0
    a = 2.0 / (9.0 * (k - 1))
    return math.ceil((k - 1) / (2.0 * epsilon) * (1.0 - a + math.sqrt(a) * z) ** 3)


def kld_prefix_count(
    keys: np.ndarray, min_particles: int, max_particles: int, epsilon: float, z: float
) -> int:
    """How many of the draws ``keys`` (in draw order) KLD-sampling keeps.

    keys: (N,) int64 bin of each successive draw, N ≥ max_particles or all there is.
    Table 8.4 draws until M ≥ max(M_χ(k_M), M_min); this finds that M for the whole
    sequence at once: k_M = number of distinct keys among the first M draws. Returns
    a count in [min(min_particles, N), min(max_particles, N)].
    """
    keys = np.asarray(keys)
    n = min(int(max_particles), keys.size)
    head = keys[:n]
    _, first = np.unique(head, return_index=True)
    new_bin = np.zeros(n, dtype=np.int64)
    new_bin[first] = 1
    k = np.cumsum(new_bin)
    count = np.arange(1, n + 1)
    limit = np.maximum(kld_sample_bound(k, epsilon, z), min_particles)
    done = np.flatnonzero(count >= limit)
    return int(done[0] + 1) if done.size else n
