"""Noise primitives of Probabilistic Robotics §5.2 (docs/estimator-models.md §1.1).

The book writes ``sample(b²)`` for a zero-mean draw of variance b² and ``prob(a, b²)`` for
the zero-mean normal density of variance b² at a. Every model in this package passes a
*variance* to these functions (the published book's parameterisation, §1.1); the
diff-drive and car samplers can be switched to the older "α gives the standard deviation"
form explicitly.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tb3_common.angles import wrap_angle

__all__ = ["angle_diff", "log_prob", "prob", "sample", "sample_normal_book", "wrap_angle"]

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def angle_diff(a: Any, b: Any) -> Any:
    """Smallest signed difference a − b, in [−π, π)."""
    return wrap_angle(np.asarray(a) - np.asarray(b))


def sample(b2: Any, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean normal draw(s) of variance ``b2`` (any shape; Table 5.4 "sample(b²)")."""
    b2 = np.asarray(b2, dtype=np.float64)
    return np.sqrt(np.maximum(b2, 0.0)) * rng.standard_normal(b2.shape)


def sample_normal_book(b2: Any, rng: np.random.Generator) -> np.ndarray:
    """The book's normal sampler: ½·Σ₁¹² U(−b, b), variance b² (Table 5.4, first algorithm).

    Kept as the literal algorithm; the models use :func:`sample` (exactly normal, faster).
    """
    b2 = np.asarray(b2, dtype=np.float64)
    b = np.sqrt(np.maximum(b2, 0.0))
    u = rng.uniform(-1.0, 1.0, size=(12, *b2.shape))
    return 0.5 * b * u.sum(axis=0)


def prob(a: Any, b2: Any) -> np.ndarray:
    """N(a; 0, b²): the zero-mean normal density of variance ``b2`` at ``a`` (Table 5.2)."""
    return np.exp(log_prob(a, b2))


def log_prob(a: Any, b2: Any) -> np.ndarray:
    """log N(a; 0, b²). A zero variance is a point mass: 0 → +inf is avoided, log 1 = 0 at a = 0
    and −inf elsewhere, so noise-free models still evaluate."""
    a = np.asarray(a, dtype=np.float64)
    b2 = np.asarray(b2, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -0.5 * a * a / b2 - 0.5 * np.log(b2) - _LOG_SQRT_2PI
    degenerate = b2 <= 0.0
    if np.any(degenerate):
        out = np.where(degenerate, np.where(a == 0.0, 0.0, -np.inf), out)
    return out
