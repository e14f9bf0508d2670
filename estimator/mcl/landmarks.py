"""MCL with a feature map: the landmark model as a :class:`~estimator.mcl.filter.SensorModel`.

The lecture's landmark-based MCL (docs/estimator-models.md §6.5) weights with
landmark_model_known_correspondence;
this adapter gives it the (particles, z, aux) call of the range models, with z the features
(F, 3) [range m, bearing rad, signature] and aux their correspondences (F,) (−1 or N = none).
"""

from __future__ import annotations

import numpy as np

from tb3_common.angles import wrap_angle

from ..maps import FeatureMap
from ..sensors.landmark import landmark_log_likelihood

__all__ = ["LandmarkSensorModel"]


class LandmarkSensorModel:
    """log Π_i p(f_i | c_i, x, m) for every particle.

    feature_map: the landmarks; sigmas: (σ_r m, σ_φ rad, σ_s) of the measurement noise.
    """

    def __init__(self, feature_map: FeatureMap, sigmas: tuple[float, float, float]) -> None:
        if min(sigmas) <= 0:
            raise ValueError("landmark sigmas must be > 0")
        self.feature_map = feature_map
        self.sigmas = (float(sigmas[0]), float(sigmas[1]), float(sigmas[2]))

    def log_likelihood(
        self, particles: np.ndarray, features: np.ndarray, correspondences: np.ndarray
    ) -> np.ndarray:
        """particles (M, 3), features (F, 3), correspondences (F,) → (M,) float64."""
        return landmark_log_likelihood(
            features, correspondences, particles, self.feature_map, self.sigmas
        )

    def observe(
        self, pose: np.ndarray, rng: np.random.Generator, max_range: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Simulated features of every landmark within max_range of ``pose`` (3,), with the
        model's noise: returns (features (F, 3), correspondences (F,)) — for examples and tests."""
        x, y, th = (float(v) for v in pose)
        d = self.feature_map.positions - np.array([x, y])
        r = np.hypot(d[:, 0], d[:, 1])
        seen = np.flatnonzero(r <= max_range)
        phi = np.arctan2(d[seen, 1], d[seen, 0]) - th
        sr, sp, ss = self.sigmas
        f = np.column_stack(
            [
                r[seen] + sr * rng.standard_normal(seen.size),
                wrap_angle(phi + sp * rng.standard_normal(seen.size)),
                self.feature_map.signatures[seen] + ss * rng.standard_normal(seen.size),
            ]
        )
        return f, seen.astype(np.int64)
