"""Feature-based measurement model with known correspondence (PR Table 6.4;
docs/estimator-models.md §6.4).

A feature f = (r, φ, s): range, bearing (robot frame) and signature of a landmark. With the
correspondence c = j the predicted feature of pose x = (x, y, θ) is
r̂ = √((m_jx − x)² + (m_jy − y)²), φ̂ = atan2(m_jy − y, m_jx − x) − θ, ŝ = s_j and
q = prob(r − r̂, σ_r²) · prob(φ − φ̂, σ_φ²) · prob(s − s_j, σ_s²).
Correspondences are 0-based here: c ∈ 0..N−1 names a landmark; c = N (the book's N+1) or
c < 0 means "no landmark in the map" and the feature contributes a factor 1.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from estimator.maps import FeatureMap
from tb3_common.angles import wrap_angle

__all__ = ["landmark_log_likelihood", "landmark_model_known_correspondence", "predict_feature"]


def _log_prob(a: Any, b2: float) -> np.ndarray:
    return -0.5 * np.asarray(a) ** 2 / b2 - 0.5 * math.log(2.0 * math.pi * b2)


def predict_feature(x: Any, j: int, feature_map: FeatureMap) -> np.ndarray:
    """(r̂, φ̂, ŝ) of landmark j seen from poses x (M, 3) (or (3,)) → (M, 3) (or (3,))."""
    x = np.asarray(x, dtype=np.float64)
    mx, my = feature_map.positions[j]
    dx, dy = mx - x[..., 0], my - x[..., 1]
    r = np.hypot(dx, dy)
    phi = wrap_angle(np.arctan2(dy, dx) - x[..., 2])
    s = np.broadcast_to(feature_map.signatures[j], r.shape)
    return np.stack([r, phi, s], axis=-1)


def landmark_model_known_correspondence(
    f: Any, c: int, x: Any, feature_map: FeatureMap, sigmas: tuple[float, float, float]
) -> np.ndarray:
    """q = p(f | c, x, m) for one feature f = (r, φ, s) and poses x (M, 3) or (3,).

    sigmas: (σ_r m, σ_φ rad, σ_s). The bearing difference is wrapped to [−π, π).
    Returns (M,) (or a scalar array for one pose); 1 when c names no landmark.
    """
    x = np.asarray(x, dtype=np.float64)
    if c < 0 or c >= len(feature_map):
        return np.ones(x.shape[:-1])
    r, phi, s = (float(v) for v in np.asarray(f, dtype=np.float64).reshape(3))
    pred = predict_feature(x, c, feature_map)
    sr, sp, ss = sigmas
    log_q = (
        _log_prob(r - pred[..., 0], sr**2)
        + _log_prob(wrap_angle(phi - pred[..., 1]), sp**2)
        + _log_prob(s - pred[..., 2], ss**2)
    )
    return np.exp(log_q)


def landmark_log_likelihood(
    features: Any,
    correspondences: Any,
    particles: Any,
    feature_map: FeatureMap,
    sigmas: tuple[float, float, float],
) -> np.ndarray:
    """log Π_i p(f_i | c_i, x, m): features (F, 3), correspondences (F,), particles (M, 3) → (M,)."""
    particles = np.asarray(particles, dtype=np.float64).reshape(-1, 3)
    features = np.asarray(features, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(particles.shape[0])
    sr, sp, ss = sigmas
    for (r, phi, s), c in zip(features, np.asarray(correspondences).reshape(-1), strict=True):
        if c < 0 or c >= len(feature_map):
            continue
        pred = predict_feature(particles, int(c), feature_map)
        out += _log_prob(r - pred[:, 0], sr**2)
        out += _log_prob(wrap_angle(phi - pred[:, 1]), sp**2)
        out += _log_prob(s - pred[:, 2], ss**2)
    return out
