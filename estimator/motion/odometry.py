"""The odometry motion model (Probabilistic Robotics §5.4; docs/estimator-models.md §1.2, §1.3,
§2.3).

The relative motion between two odometry poses is read as a rotation δrot1, a translation
δtrans and a second rotation δrot2. The sampler perturbs the three with zero-mean normals of
the book's *variances* (α1 rot-from-rot, α2 rot-from-trans, α3 trans-from-trans, α4
trans-from-rot) and applies them to every particle; the density scores a hypothesised pair.

Two practical guards from nav2_amcl's DifferentialMotionModel (§2.3), on by default:
- in-place rotation: below 1 cm of translation δrot1 is 0 (atan2 of a tiny step is noise);
- reverse driving: the rotation *noise* uses min(|δrot|, |δrot − π|), so backing up is as
  certain as driving forward (the kinematics still use the true δrot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .noise import angle_diff, log_prob, wrap_angle

__all__ = [
    "MIN_TRANS_FOR_ROT1_M",
    "log_motion_model_odometry",
    "motion_model_odometry",
    "motion_model_odometry_reference",
    "odometry_deltas",
    "sample_motion_model_odometry",
    "sample_motion_model_odometry_reference",
]

MIN_TRANS_FOR_ROT1_M = 0.01  # nav2_amcl differential_motion_model.cpp: 0.01 m

Alphas = Sequence[float] | np.ndarray


def _alphas4(alphas: Alphas) -> tuple[float, float, float, float]:
    a = [float(v) for v in alphas]
    if len(a) != 4 or any(not math.isfinite(v) or v < 0 for v in a):
        raise ValueError(f"alphas must be four finite values >= 0, got {alphas!r}")
    return a[0], a[1], a[2], a[3]


def odometry_deltas(
    pose_prev: Any, pose_now: Any, *, guards: bool = True
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(δrot1, δtrans, δrot2) from ``pose_prev`` to ``pose_now`` (Table 5.6 lines 2–4).

    pose_prev, pose_now: (..., 3) [x, y, θ], broadcast against each other.
    Returns three arrays of the broadcast shape (...). With ``guards`` δrot1 = 0 below
    :data:`MIN_TRANS_FOR_ROT1_M` of translation (nav2's in-place rotation guard).
    """
    p0 = np.asarray(pose_prev, dtype=np.float64)
    p1 = np.asarray(pose_now, dtype=np.float64)
    dx = p1[..., 0] - p0[..., 0]
    dy = p1[..., 1] - p0[..., 1]
    d_trans = np.hypot(dx, dy)
    d_rot1 = angle_diff(np.arctan2(dy, dx), p0[..., 2])
    if guards:
        d_rot1 = np.where(d_trans < MIN_TRANS_FOR_ROT1_M, 0.0, d_rot1)
    d_rot2 = angle_diff(p1[..., 2] - p0[..., 2], d_rot1)
    return d_rot1, d_trans, d_rot2


def _rot_noise(d_rot: Any, guards: bool) -> Any:
    """The rotation that sets the noise: min(|δ|, |δ − π|) under nav2's reverse guard (§2.3)."""
    if not guards:
        return d_rot
    return np.minimum(np.abs(wrap_angle(d_rot)), np.abs(angle_diff(d_rot, np.pi)))


def _variances(
    d_rot1: Any, d_trans: Any, d_rot2: Any, alphas: Alphas, guards: bool
) -> tuple[Any, Any, Any]:
    a1, a2, a3, a4 = _alphas4(alphas)
    r1 = _rot_noise(d_rot1, guards)
    r2 = _rot_noise(d_rot2, guards)
    t2 = np.square(d_trans)
    # Table 5.6 lines 5–7: variances α1δrot1² + α2δtrans², α3δtrans² + α4(δrot1² + δrot2²), …
    var_rot1 = a1 * np.square(r1) + a2 * t2
    var_trans = a3 * t2 + a4 * (np.square(r1) + np.square(r2))
    var_rot2 = a1 * np.square(r2) + a2 * t2
    return var_rot1, var_trans, var_rot2


def sample_motion_model_odometry(
    u: tuple[Any, Any],
    particles: np.ndarray,
    alphas: Alphas,
    rng: np.random.Generator,
    *,
    guards: bool = True,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Table 5.6 for all particles at once.

    u: (odom_prev (3,), odom_now (3,)) — two odometry poses [x, y, θ] (odom frame).
    particles: (M, 3) float64 [x, y, θ] at t−1 (map frame).
    alphas: (α1, α2, α3, α4), variances per squared motion (docs/estimator-models.md §1.2).
    rng: the only source of randomness; draws one (3, M) standard-normal block
    (rows: rot1, trans, rot2) so :func:`sample_motion_model_odometry_reference` agrees.
    out: optional (M, 3) buffer for the result (may be ``particles`` itself).
    Returns (M, 3) float64, θ wrapped to [−π, π).
    """
    particles = np.asarray(particles, dtype=np.float64)
    m = particles.shape[0]
    d_rot1, d_trans, d_rot2 = (float(v) for v in odometry_deltas(u[0], u[1], guards=guards))
    var_rot1, var_trans, var_rot2 = _variances(d_rot1, d_trans, d_rot2, alphas, guards)
    eps = rng.standard_normal((3, m))
    # Table 5.6 lines 5–7: δ̂ = δ − sample(variance)
    rot1 = d_rot1 - math.sqrt(var_rot1) * eps[0]
    trans = d_trans - math.sqrt(var_trans) * eps[1]
    rot2 = d_rot2 - math.sqrt(var_rot2) * eps[2]
    heading = particles[:, 2] + rot1
    if out is None:
        out = np.empty_like(particles)
    # lines 8–10, written so that out may alias particles (θ is read first, into heading)
    out[:, 0] = particles[:, 0] + trans * np.cos(heading)
    out[:, 1] = particles[:, 1] + trans * np.sin(heading)
    out[:, 2] = wrap_angle(heading + rot2)
    return out


def sample_motion_model_odometry_reference(
    u: tuple[Any, Any],
    particles: np.ndarray,
    alphas: Alphas,
    rng: np.random.Generator,
    *,
    guards: bool = True,
) -> np.ndarray:
    """Loop reference of :func:`sample_motion_model_odometry`, line by line from Table 5.6.

    Consumes the same (3, M) standard-normal block, so a shared seed gives equal results.
    """
    a1, a2, a3, a4 = _alphas4(alphas)
    (xb, yb, thb), (xb2, yb2, thb2) = (tuple(map(float, p)) for p in u)
    d_trans = math.hypot(xb2 - xb, yb2 - yb)
    d_rot1 = wrap_angle(math.atan2(yb2 - yb, xb2 - xb) - thb)
    if guards and d_trans < MIN_TRANS_FOR_ROT1_M:
        d_rot1 = 0.0
    d_rot2 = wrap_angle(thb2 - thb - d_rot1)

    def noise_rot(d: float) -> float:
        return min(abs(wrap_angle(d)), abs(wrap_angle(d - math.pi))) if guards else d

    n1, n2 = noise_rot(d_rot1), noise_rot(d_rot2)
    eps = rng.standard_normal((3, len(particles)))
    out = np.empty((len(particles), 3))
    for m, (x, y, th) in enumerate(np.asarray(particles, dtype=np.float64)):
        rot1 = d_rot1 - math.sqrt(a1 * n1**2 + a2 * d_trans**2) * eps[0, m]
        trans = d_trans - math.sqrt(a3 * d_trans**2 + a4 * (n1**2 + n2**2)) * eps[1, m]
        rot2 = d_rot2 - math.sqrt(a1 * n2**2 + a2 * d_trans**2) * eps[2, m]
        th2 = th + rot1 + rot2
        out[m] = (
            x + trans * math.cos(th + rot1),
            y + trans * math.sin(th + rot1),
            wrap_angle(th2),
        )
    return out


def log_motion_model_odometry(
    x_t: Any, u: tuple[Any, Any], x_prev: Any, alphas: Alphas, *, guards: bool = True
) -> np.ndarray:
    """log p(x_t | u_t, x_{t−1}) of Table 5.5, vectorised.

    x_t, x_prev: (..., 3) hypothesised poses (broadcast); u: (odom_prev (3,), odom_now (3,)).
    The density lives in (δrot1, δtrans, δrot2) space, as in the book (no Jacobian to x, y, θ);
    the variances use the hypothesised δ̂, as Table 5.5 does. Returns (...) float64.
    """
    d_rot1, d_trans, d_rot2 = odometry_deltas(u[0], u[1], guards=guards)
    h_rot1, h_trans, h_rot2 = odometry_deltas(x_prev, x_t, guards=guards)
    var_rot1, var_trans, var_rot2 = _variances(h_rot1, h_trans, h_rot2, alphas, guards)
    # Table 5.5 lines 5–7, angle differences wrapped
    lp1 = log_prob(angle_diff(d_rot1, h_rot1), var_rot1)
    lp2 = log_prob(d_trans - h_trans, var_trans)
    lp3 = log_prob(angle_diff(d_rot2, h_rot2), var_rot2)
    return lp1 + lp2 + lp3


def motion_model_odometry(
    x_t: Any, u: tuple[Any, Any], x_prev: Any, alphas: Alphas, *, guards: bool = True
) -> np.ndarray:
    """p(x_t | u_t, x_{t−1}) of Table 5.5 (p1·p2·p3); see :func:`log_motion_model_odometry`."""
    return np.exp(log_motion_model_odometry(x_t, u, x_prev, alphas, guards=guards))


def motion_model_odometry_reference(
    x_t: Sequence[float], u: tuple[Any, Any], x_prev: Sequence[float], alphas: Alphas
) -> float:
    """Scalar loop-free reference of Table 5.5 with nav2's guards, in plain ``math``."""
    a1, a2, a3, a4 = _alphas4(alphas)

    def deltas(p: Sequence[float], q: Sequence[float]) -> tuple[float, float, float]:
        trans = math.hypot(q[0] - p[0], q[1] - p[1])
        rot1 = (
            0.0
            if trans < MIN_TRANS_FOR_ROT1_M
            else wrap_angle(math.atan2(q[1] - p[1], q[0] - p[0]) - p[2])
        )
        return rot1, trans, wrap_angle(q[2] - p[2] - rot1)

    def noise(d: float) -> float:
        return min(abs(wrap_angle(d)), abs(wrap_angle(d - math.pi)))

    def prob(a: float, b2: float) -> float:
        if b2 <= 0.0:
            return 1.0 if a == 0.0 else 0.0
        return math.exp(-0.5 * a * a / b2) / math.sqrt(2 * math.pi * b2)

    r1, t, r2 = deltas(u[0], u[1])
    h1, ht, h2 = deltas(x_prev, x_t)
    n1, n2 = noise(h1), noise(h2)
    p1 = prob(wrap_angle(r1 - h1), a1 * n1**2 + a2 * ht**2)
    p2 = prob(t - ht, a3 * ht**2 + a4 * (n1**2 + n2**2))
    p3 = prob(wrap_angle(r2 - h2), a1 * n2**2 + a2 * ht**2)
    return p1 * p2 * p3
