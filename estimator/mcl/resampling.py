"""Importance weights and resampling (Probabilistic Robotics §4.3, Table 4.4;
docs/estimator-models.md §1.8).

Weights live in log space until they are normalised (a product of 60 beam densities
underflows a float64 long before it means anything); normalising subtracts the maximum first.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "effective_sample_size",
    "log_mean_exp",
    "low_variance_resample",
    "low_variance_resample_reference",
    "normalize_log_weights",
]


def log_mean_exp(log_w: np.ndarray, weights: np.ndarray | None = None) -> float:
    """log(Σ_m w_m · exp(log_w[m])) with w = 1/M if ``weights`` is None; −inf if all are −inf.

    log_w: (M,) float64; weights: optional (M,) normalised prior weights.
    """
    log_w = np.asarray(log_w, dtype=np.float64)
    top = float(np.max(log_w)) if log_w.size else -math.inf
    if not math.isfinite(top):
        return top
    e = np.exp(log_w - top)
    total = float(np.einsum("i,i->", e, weights)) if weights is not None else float(e.mean())
    return top + math.log(total)


def normalize_log_weights(log_w: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """exp(log_w) / Σ exp(log_w), computed stably; uniform if every entry is −inf or NaN.

    log_w: (M,) float64 (NaN counts as −inf). out: optional (M,) buffer. Returns (M,) float64.
    """
    log_w = np.asarray(log_w, dtype=np.float64)
    out = np.empty_like(log_w) if out is None else out
    finite = np.isfinite(log_w)
    if not finite.any():  # nothing explains the data: keep the set, forget the weights (AMCL too)
        out.fill(1.0 / max(log_w.size, 1))
        return out
    top = float(np.max(log_w[finite])) if not finite.all() else float(np.max(log_w))
    np.subtract(log_w, top, out=out)
    np.exp(out, out=out)
    if not finite.all():
        out[~finite] = 0.0
    out /= out.sum()
    return out


def effective_sample_size(weights: np.ndarray) -> float:
    """ESS = 1 / Σ w² of normalised weights (M for uniform weights, 1 for a single survivor)."""
    w = np.asarray(weights, dtype=np.float64)
    return float(1.0 / np.einsum("i,i->", w, w))  # not np.dot: no BLAS threads (estimate.py)


def low_variance_resample(
    weights: np.ndarray, rng: np.random.Generator, n: int | None = None
) -> np.ndarray:
    """Table 4.4 (systematic resampling) as a vectorised search: indices (n,) int64.

    weights: (M,) normalised. One draw r ~ U(0, 1/n); sample j takes the particle whose
    cumulative-weight interval contains U_j = r + j/n. n defaults to M.
    """
    w = np.asarray(weights, dtype=np.float64)
    n = w.size if n is None else int(n)
    r = rng.uniform(0.0, 1.0 / n)
    c = np.cumsum(w)
    c[-1] = max(c[-1], 1.0)  # round-off: the last interval must reach U = 1 − ε
    u = r + np.arange(n) / n
    return np.searchsorted(c, u, side="left").astype(np.int64)


def low_variance_resample_reference(
    weights: np.ndarray, rng: np.random.Generator, n: int | None = None
) -> np.ndarray:
    """Table 4.4 line by line (loop): r ~ U(0, 1/M); c = w₁; while U > c: i += 1, c += w_i."""
    w = np.asarray(weights, dtype=np.float64)
    n = w.size if n is None else int(n)
    r = rng.uniform(0.0, 1.0 / n)
    c = float(w[0])
    i = 0
    out = np.empty(n, dtype=np.int64)
    for m in range(n):
        u = r + m / n
        while u > c and i < w.size - 1:
            i += 1
            c += float(w[i])
        out[m] = i
    return out
