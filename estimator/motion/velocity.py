"""The book's velocity motion model (Probabilistic Robotics §5.3; docs/estimator-models.md §1.4).

Control u = (v, ω): translational and rotational velocity held for Δt. The noisy velocities
v̂, ω̂ and the final extra rotation γ̂ are zero-mean normals of the book's variances
(α1v² + α2ω², α3v² + α4ω², α5v² + α6ω²). The robot drives along a circle of radius v̂/ω̂;
the straight-line limit ω̂ → 0 is taken without a branch through sin(s)/s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .noise import angle_diff, log_prob, wrap_angle

__all__ = [
    "log_motion_model_velocity",
    "motion_model_velocity",
    "sample_motion_model_velocity",
    "sample_motion_model_velocity_reference",
    "velocity_from_poses",
]


def _alphas6(alphas: Sequence[float] | np.ndarray) -> tuple[float, ...]:
    a = tuple(float(v) for v in alphas)
    if len(a) != 6 or any(not math.isfinite(v) or v < 0 for v in a):
        raise ValueError(f"alphas must be six finite values >= 0, got {alphas!r}")
    return a


def _arc(x: Any, y: Any, th: Any, v: Any, w: Any, dt: float) -> tuple[Any, Any]:
    """Position after driving the arc (v, ω) for dt: the chord has length v·dt·sinc(ωdt/2)
    and points at θ + ωdt/2 (equal to Table 5.3 lines 5–6, finite at ω = 0)."""
    half = 0.5 * np.asarray(w) * dt
    chord = np.asarray(v) * dt * np.sinc(half / np.pi)  # np.sinc(t) = sin(πt)/(πt)
    return x + chord * np.cos(th + half), y + chord * np.sin(th + half)


def sample_motion_model_velocity(
    u: tuple[float, float],
    particles: np.ndarray,
    dt: float,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Table 5.3 for all particles at once.

    u: (v m/s, ω rad/s); particles: (M, 3) float64 [x, y, θ]; dt: seconds;
    alphas: (α1..α6) variances per squared velocity. rng draws one (3, M) standard-normal
    block (rows v̂, ω̂, γ̂). Returns (M, 3) float64.
    """
    a1, a2, a3, a4, a5, a6 = _alphas6(alphas)
    v, w = float(u[0]), float(u[1])
    p = np.asarray(particles, dtype=np.float64)
    eps = rng.standard_normal((3, p.shape[0]))
    v_hat = v + math.sqrt(a1 * v * v + a2 * w * w) * eps[0]  # line 2
    w_hat = w + math.sqrt(a3 * v * v + a4 * w * w) * eps[1]  # line 3
    g_hat = math.sqrt(a5 * v * v + a6 * w * w) * eps[2]  # line 4
    out = np.empty_like(p)
    out[:, 0], out[:, 1] = _arc(p[:, 0], p[:, 1], p[:, 2], v_hat, w_hat, dt)
    out[:, 2] = wrap_angle(p[:, 2] + (w_hat + g_hat) * dt)  # line 7
    return out


def sample_motion_model_velocity_reference(
    u: tuple[float, float],
    particles: np.ndarray,
    dt: float,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """Loop reference of :func:`sample_motion_model_velocity`: Table 5.3 as printed
    (x' = x − v̂/ω̂ sinθ + v̂/ω̂ sin(θ + ω̂Δt), …), straight line when |ω̂| < 1e-9."""
    a1, a2, a3, a4, a5, a6 = _alphas6(alphas)
    v, w = float(u[0]), float(u[1])
    eps = rng.standard_normal((3, len(particles)))
    out = np.empty((len(particles), 3))
    for m, (x, y, th) in enumerate(np.asarray(particles, dtype=np.float64)):
        vh = v + math.sqrt(a1 * v * v + a2 * w * w) * eps[0, m]
        wh = w + math.sqrt(a3 * v * v + a4 * w * w) * eps[1, m]
        gh = math.sqrt(a5 * v * v + a6 * w * w) * eps[2, m]
        if abs(wh) < 1e-9:
            x2, y2 = x + vh * dt * math.cos(th), y + vh * dt * math.sin(th)
        else:
            rad = vh / wh
            x2 = x - rad * math.sin(th) + rad * math.sin(th + wh * dt)
            y2 = y + rad * math.cos(th) - rad * math.cos(th + wh * dt)
        th2 = wrap_angle(th + wh * dt + gh * dt)
        out[m] = (x2, y2, th2)
    return out


def velocity_from_poses(
    x_prev: Any, x_t: Any, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(v̂, ω̂, γ̂) that carry x_{t−1} to x_t in dt (Table 5.1 lines 2–8), vectorised.

    x_prev, x_t: (..., 3) [x, y, θ], broadcast. The circle through both positions, tangent to
    the heading at x_{t−1}, gives ω̂ = Δθ/Δt and v̂ = ω̂·ρ. ρ is the *signed* radius (centre on
    the left positive): Table 5.1 writes v̂ = Δθ/Δt·r* with r* ≥ 0, which gets the sign of v̂
    wrong on right turns. Collinear motion (|μ| → ∞) is the straight-line limit: ω̂ = 0,
    v̂ = forward distance / Δt.
    """
    p0 = np.asarray(x_prev, dtype=np.float64)
    p1 = np.asarray(x_t, dtype=np.float64)
    x, y, th = p0[..., 0], p0[..., 1], p0[..., 2]
    xp, yp, thp = p1[..., 0], p1[..., 1], p1[..., 2]
    c, s = np.cos(th), np.sin(th)
    # line 2: μ = ½ [(x−x')cosθ + (y−y')sinθ] / [(y−y')cosθ − (x−x')sinθ]
    num = (x - xp) * c + (y - yp) * s
    den = (y - yp) * c - (x - xp) * s
    straight = np.abs(den) < 1e-12 * np.maximum(1.0, np.abs(num))
    with np.errstate(divide="ignore", invalid="ignore"):
        mu = 0.5 * num / np.where(straight, 1.0, den)
        xc = 0.5 * (x + xp) + mu * (y - yp)  # line 3
        yc = 0.5 * (y + yp) + mu * (xp - x)
        rho = -(xc - x) * s + (yc - y) * c  # signed radius (line 4, with sign)
        d_th = angle_diff(np.arctan2(yp - yc, xp - xc), np.arctan2(y - yc, x - xc))  # line 5
    w_hat = np.where(straight, 0.0, d_th / dt)  # line 7
    v_hat = np.where(straight, -num / dt, w_hat * rho)  # line 6
    g_hat = angle_diff(thp, th) / dt - w_hat  # line 8
    return v_hat, w_hat, g_hat


def log_motion_model_velocity(
    x_t: Any,
    u: tuple[float, float],
    x_prev: Any,
    dt: float,
    alphas: Sequence[float] | np.ndarray,
) -> np.ndarray:
    """log p(x_t | u_t, x_{t−1}) of Table 5.1, vectorised over (..., 3) pose arrays.

    (v̂, ω̂, γ̂) from :func:`velocity_from_poses`; as in the book the density is over
    (v̂, ω̂, γ̂), not x, y, θ. Returns (...) float64.
    """
    a1, a2, a3, a4, a5, a6 = _alphas6(alphas)
    v, w = float(u[0]), float(u[1])
    v_hat, w_hat, g_hat = velocity_from_poses(x_prev, x_t, dt)
    # line 9: prob(v − v̂, α1v² + α2ω²) · prob(ω − ω̂, α3v² + α4ω²) · prob(γ̂, α5v² + α6ω²)
    return (
        log_prob(v - v_hat, a1 * v * v + a2 * w * w)
        + log_prob(w - w_hat, a3 * v * v + a4 * w * w)
        + log_prob(g_hat, a5 * v * v + a6 * w * w)
    )


def motion_model_velocity(
    x_t: Any,
    u: tuple[float, float],
    x_prev: Any,
    dt: float,
    alphas: Sequence[float] | np.ndarray,
) -> np.ndarray:
    """p(x_t | u_t, x_{t−1}) of Table 5.1 (see :func:`log_motion_model_velocity`)."""
    return np.exp(log_motion_model_velocity(x_t, u, x_prev, dt, alphas))
