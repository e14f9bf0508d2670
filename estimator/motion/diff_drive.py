"""The lecture's velocity-based differential drive (wheel angular velocities as the action).

State x = (x, y, θ); action u = (u_l, u_r), wheel angular velocities in rad/s; r the wheel
radius, L the wheel separation. The discretised model over Δt (docs/estimator-models.md §6.1):

    x' = x + (r/2)(u_l + u_r) cosθ Δt
    y' = y + (r/2)(u_l + u_r) sinθ Δt
    θ' = θ + (r/L)(u_r − u_l) Δt

Sign note: the lecture writes θ̇ = (r/L)(u_l − u_r). In the ROS frame used everywhere in this
project (x forward, y left, yaw counter-clockwise) a faster right wheel turns the robot left,
i.e. increases θ, so the physical sign is (u_r − u_l) (the same as firmware_sim/robot.py).
With the lecture's sign every heading change is mirrored; positions for a given heading agree.

The lecture's "real motion model": û_l = u_l + ε1, û_r = u_r + ε2 with
ε1 ~ N(0, α1|u_l| + α2|u_r|), ε2 ~ N(0, α3|u_l| + α4|u_r|). The lecture writes N(μ, σ²), so
these are *variances* by default; ``noise="std"`` reads them as standard deviations instead
(the form firmware_sim's WheelNoise uses — docs/estimator-models.md §1.1: do not mix the two).

The (u_tr, u_rot) form: u_tr = (u_l + u_r)/2, u_rot = u_r − u_l (physical sign), and
ẋ = r·u_tr cosθ, ẏ = r·u_tr sinθ, θ̇ = (r/L)·u_rot. The seed omits the factor r in ẋ, ẏ
although u_tr is an angular velocity; it is kept here so both forms give the same motion.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from .noise import wrap_angle

__all__ = [
    "NoiseForm",
    "action_noise_scales",
    "diff_drive_model",
    "sample_diff_drive",
    "sample_diff_drive_reference",
    "sample_diff_drive_tr_rot",
    "tr_rot_to_wheels",
    "wheels_to_tr_rot",
]

NoiseForm = Literal["variance", "std"]


def action_noise_scales(
    u1: float, u2: float, alphas: Sequence[float] | np.ndarray, noise: NoiseForm = "variance"
) -> tuple[float, float]:
    """Standard deviations of the two action noises: from α1|u1| + α2|u2| and α3|u1| + α4|u2|.

    noise="variance": those sums are variances (the lecture's N(0, ·)); "std": they are std.
    """
    a = [float(v) for v in alphas]
    if len(a) != 4 or any(not math.isfinite(v) or v < 0 for v in a):
        raise ValueError(f"alphas must be four finite values >= 0, got {alphas!r}")
    b1 = a[0] * abs(u1) + a[1] * abs(u2)
    b2 = a[2] * abs(u1) + a[3] * abs(u2)
    if noise == "variance":
        return math.sqrt(b1), math.sqrt(b2)
    if noise == "std":
        return b1, b2
    raise ValueError(f"noise must be 'variance' or 'std', got {noise!r}")


def _noisy_action(
    u: tuple[float, float],
    m: int,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    noise: NoiseForm,
) -> tuple[np.ndarray, np.ndarray]:
    """(û1, û2), each (m,): u1 + ε1, u2 + ε2 with the scales of :func:`action_noise_scales`.

    rng draws one (2, m) standard-normal block (rows ε1, ε2); shared by the diff-drive and
    the simple-car samplers, which add the same action noise (the lecture's last step).
    """
    u1, u2 = float(u[0]), float(u[1])
    s1, s2 = action_noise_scales(u1, u2, alphas, noise)
    eps = rng.standard_normal((2, m))
    return u1 + s1 * eps[0], u2 + s2 * eps[1]


def wheels_to_tr_rot(u_l: float, u_r: float) -> tuple[float, float]:
    """(u_l, u_r) → (u_tr, u_rot) = ((u_l + u_r)/2, u_r − u_l) (physical sign, see module doc)."""
    return 0.5 * (u_l + u_r), u_r - u_l


def tr_rot_to_wheels(u_tr: float, u_rot: float) -> tuple[float, float]:
    """(u_tr, u_rot) → (u_l, u_r); inverse of :func:`wheels_to_tr_rot`."""
    return u_tr - 0.5 * u_rot, u_tr + 0.5 * u_rot


def diff_drive_model(
    state: np.ndarray,
    u_l: np.ndarray | float,
    u_r: np.ndarray | float,
    dt: float,
    wheel_radius: float,
    wheel_separation: float,
) -> np.ndarray:
    """The lecture's discretised model (noise-free, or with û given per particle).

    state: (M, 3) [x, y, θ]; u_l, u_r: scalars or (M,) rad/s. Returns (M, 3).
    """
    s = np.asarray(state, dtype=np.float64)
    lin = 0.5 * wheel_radius * (np.asarray(u_l) + np.asarray(u_r)) * dt
    out = np.empty_like(s)
    out[..., 0] = s[..., 0] + lin * np.cos(s[..., 2])
    out[..., 1] = s[..., 1] + lin * np.sin(s[..., 2])
    out[..., 2] = wrap_angle(
        s[..., 2] + wheel_radius / wheel_separation * (np.asarray(u_r) - np.asarray(u_l)) * dt
    )
    return out


def sample_diff_drive(
    u: tuple[float, float],
    particles: np.ndarray,
    dt: float,
    wheel_radius: float,
    wheel_separation: float,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    *,
    noise: NoiseForm = "variance",
) -> np.ndarray:
    """The lecture's "sample differential drive" for all particles at once.

    u: (u_l, u_r) rad/s; particles: (M, 3) [x, y, θ]; dt s; r, L m; alphas (α1..α4).
    rng draws one (2, M) standard-normal block (rows ε1, ε2). Returns (M, 3).
    """
    # lines 2–3: û = u + sample(...)
    ul_hat, ur_hat = _noisy_action(u, np.shape(particles)[0], alphas, rng, noise)
    return diff_drive_model(particles, ul_hat, ur_hat, dt, wheel_radius, wheel_separation)


def sample_diff_drive_reference(
    u: tuple[float, float],
    particles: np.ndarray,
    dt: float,
    wheel_radius: float,
    wheel_separation: float,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    *,
    noise: NoiseForm = "variance",
) -> np.ndarray:
    """Loop reference of :func:`sample_diff_drive`, the lecture's seven lines per particle."""
    u_l, u_r = float(u[0]), float(u[1])
    s1, s2 = action_noise_scales(u_l, u_r, alphas, noise)
    eps = rng.standard_normal((2, len(particles)))
    r, big_l = wheel_radius, wheel_separation
    out = np.empty((len(particles), 3))
    for m, (x, y, th) in enumerate(np.asarray(particles, dtype=np.float64)):
        ul_hat = u_l + s1 * eps[0, m]
        ur_hat = u_r + s2 * eps[1, m]
        x2 = x + r / 2 * (ul_hat + ur_hat) * math.cos(th) * dt
        y2 = y + r / 2 * (ul_hat + ur_hat) * math.sin(th) * dt
        th2 = th + r / big_l * (ur_hat - ul_hat) * dt  # physical sign (module doc)
        out[m] = (x2, y2, wrap_angle(th2))
    return out


def sample_diff_drive_tr_rot(
    u: tuple[float, float],
    particles: np.ndarray,
    dt: float,
    wheel_radius: float,
    wheel_separation: float,
    alphas: Sequence[float] | np.ndarray,
    rng: np.random.Generator,
    *,
    noise: NoiseForm = "variance",
) -> np.ndarray:
    """The same sampler driven by (u_tr, u_rot): the noise stays on the wheels (the lecture adds
    it to the wheel velocities), so this converts and calls :func:`sample_diff_drive`."""
    u_l, u_r = tr_rot_to_wheels(float(u[0]), float(u[1]))
    return sample_diff_drive(
        (u_l, u_r), particles, dt, wheel_radius, wheel_separation, alphas, rng, noise=noise
    )
