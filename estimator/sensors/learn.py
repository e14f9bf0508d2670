"""Learning the beam model's intrinsic parameters from data (PR Table 6.2;
docs/estimator-models.md §1.6).

Given readings z_i and the ranges z_i* the map predicts at the true poses, alternate
  E: e_i,c = η_i · z_c · p_c(z_i | z_i*)   with η_i = 1 / Σ_c z_c p_c   (c ∈ hit, short, max, rand)
  M: z_c = Σ_i e_i,c / |Z|;  σ_hit² = Σ e_i,hit (z_i − z_i*)² / Σ e_i,hit;
     λ_short = Σ e_i,short / Σ e_i,short z_i
until the parameters stop changing. ``book_form=True`` uses the table's E-step as printed
(η_i = 1 / Σ_c p_c, without the current z_c; probably an erratum, docs/estimator-models.md §1.6).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from estimator.sensors.beam import BeamModelParams, beam_component_densities

__all__ = ["learn_intrinsic_parameters"]


def learn_intrinsic_parameters(
    z: Any,
    z_star: Any,
    params0: BeamModelParams | None = None,
    iterations: int = 200,
    *,
    tol: float = 1e-7,
    book_form: bool = False,
) -> BeamModelParams:
    """Fit z_hit, z_short, z_max, z_rand, σ_hit, λ_short to readings z (K,) with z* (K,).

    max_range is kept from params0 (readings ≥ it count as max-range readings). NaN pairs
    are dropped. Returns the fitted BeamModelParams.
    """
    p = params0 if params0 is not None else BeamModelParams()
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    z_star = np.asarray(z_star, dtype=np.float64).reshape(-1)
    if z.shape != z_star.shape:
        raise ValueError(f"z has {z.size} readings but z_star {z_star.size}")
    keep = ~(np.isnan(z) | np.isnan(z_star))
    z = np.minimum(z[keep], p.max_range)
    z_star = np.clip(z_star[keep], 0.0, p.max_range)
    if z.size == 0:
        raise ValueError("no readings to learn from")
    for _ in range(iterations):
        dens = np.stack(beam_component_densities(z, z_star, p))  # (4, K)
        weights = np.array([p.z_hit, p.z_short, p.z_max, p.z_rand])[:, None]
        joint = dens if book_form else weights * dens
        e = joint / np.maximum(joint.sum(axis=0), 1e-300)
        mix = e.mean(axis=1)
        e_hit, e_short = e[0].sum(), e[1].sum()
        sigma = np.sqrt((e[0] * (z - z_star) ** 2).sum() / e_hit) if e_hit > 0 else p.sigma_hit
        lam = e_short / (e[1] * z).sum() if e_short > 0 and (e[1] * z).sum() > 0 else p.lambda_short
        mix = mix / mix.sum()
        new = replace(
            p,
            z_hit=float(mix[0]),
            z_short=float(mix[1]),
            z_max=float(mix[2]),
            z_rand=float(mix[3]),
            sigma_hit=float(max(sigma, 1e-6)),
            lambda_short=float(max(lam, 1e-9)),
        )
        change = max(
            abs(new.z_hit - p.z_hit),
            abs(new.z_short - p.z_short),
            abs(new.z_max - p.z_max),
            abs(new.z_rand - p.z_rand),
            abs(new.sigma_hit - p.sigma_hit) / p.sigma_hit,
            abs(new.lambda_short - p.lambda_short) / p.lambda_short,
        )
        p = new
        if change < tol:
            break
    return p
