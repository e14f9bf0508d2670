"""The lecture's simple car models (kinematic bicycle), discretised like the diff drive.

The models: docs/estimator-models.md §6.2.

Common kinematics: ẋ = v cosθ, ẏ = v sinθ, θ̇ = (v/L) tanφ, L the car's length (axle
distance) and φ the steering angle (ds = ρ dθ with ρ = L / tanφ).
- version 1: state (x, y, θ),       action (v, φ)
- version 2: state (x, y, θ, φ),    action (v, ω),  φ̇ = ω
- version 3: state (x, y, θ, φ, v), action (a, ω),  φ̇ = ω, v̇ = a
One explicit Euler step of Δt each; the samplers add the lecture's action noise (the last step
of its recipe): û1 = u1 + ε1, û2 = u2 + ε2 with ε1 ~ N(0, α1|u1| + α2|u2|),
ε2 ~ N(0, α3|u1| + α4|u2|) — variances by default, standard deviations with noise="std".
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from .diff_drive import NoiseForm, _noisy_action
from .noise import wrap_angle

__all__ = [
    "sample_simple_car_v1",
    "sample_simple_car_v2",
    "sample_simple_car_v3",
    "simple_car_v1",
    "simple_car_v2",
    "simple_car_v3",
]


def _planar(
    state: np.ndarray, v: np.ndarray | float, phi: np.ndarray | float, dt: float, length: float
) -> np.ndarray:
    s = np.array(
        state, dtype=np.float64
    )  # a copy: the extra state columns are updated by the caller
    th = s[..., 2].copy()
    s[..., 0] = s[..., 0] + v * np.cos(th) * dt
    s[..., 1] = s[..., 1] + v * np.sin(th) * dt
    s[..., 2] = wrap_angle(th + np.asarray(v) / length * np.tan(phi) * dt)
    return s


def simple_car_v1(state: np.ndarray, u: Sequence[Any], dt: float, length: float) -> np.ndarray:
    """Version 1. state: (M, 3) [x, y, θ]; u: (v m/s, φ rad) — or (2, M). Returns (M, 3)."""
    v, phi = np.asarray(u[0]), np.asarray(u[1])
    return _planar(state, v, phi, dt, length)


def simple_car_v2(state: np.ndarray, u: Sequence[Any], dt: float, length: float) -> np.ndarray:
    """Version 2. state: (M, 4) [x, y, θ, φ]; u: (v m/s, ω rad/s). Returns (M, 4)."""
    s = np.asarray(state, dtype=np.float64)
    v, w = np.asarray(u[0]), np.asarray(u[1])
    out = _planar(s, v, s[..., 3], dt, length)
    out[..., 3] = s[..., 3] + w * dt
    return out


def simple_car_v3(state: np.ndarray, u: Sequence[Any], dt: float, length: float) -> np.ndarray:
    """Version 3. state: (M, 5) [x, y, θ, φ, v]; u: (a m/s², ω rad/s). Returns (M, 5)."""
    s = np.asarray(state, dtype=np.float64)
    a, w = np.asarray(u[0]), np.asarray(u[1])
    out = _planar(s, s[..., 4], s[..., 3], dt, length)
    out[..., 3] = s[..., 3] + w * dt
    out[..., 4] = s[..., 4] + a * dt
    return out


def _with_action_noise(model: Callable[..., np.ndarray], doc: str) -> Callable[..., np.ndarray]:
    """``model`` driven by a noisy action: rng draws one (2, M) block (rows ε1, ε2)."""

    def sample(
        u: tuple[float, float],
        state: np.ndarray,
        dt: float,
        length: float,
        alphas: Sequence[float] | np.ndarray,
        rng: np.random.Generator,
        *,
        noise: NoiseForm = "variance",
    ) -> np.ndarray:
        return model(state, _noisy_action(u, np.shape(state)[0], alphas, rng, noise), dt, length)

    sample.__doc__ = doc
    return sample


sample_simple_car_v1 = _with_action_noise(
    simple_car_v1, "Version 1 with noisy (v̂, φ̂). state: (M, 3). Returns (M, 3)."
)
sample_simple_car_v2 = _with_action_noise(
    simple_car_v2, "Version 2 with noisy (v̂, ω̂). state: (M, 4). Returns (M, 4)."
)
sample_simple_car_v3 = _with_action_noise(
    simple_car_v3, "Version 3 with noisy (â, ω̂). state: (M, 5). Returns (M, 5)."
)
