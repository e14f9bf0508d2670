"""Finding itself again: poses consistent with the current scan, injected while ``lost``.

Sensor resetting (Lenser & Veloso 2000, "Sensor resetting localization for poorly modelled
mobile robots"), done with the beam model itself: each scan while the filter is lost,
``candidates`` poses are drawn — a share ``local_share`` of them uniform over the free cells
within ``radius`` of the last pose the filter trusted (odometry that failed for a few seconds
leaves the robot near it; the radius grows with the time lost), the rest uniform over the
whole map's free space (a robot carried anywhere) — scored against the scan by the filter's
own sensor model, and the best ``inject`` of them replace the lowest-weight particles
(:meth:`MonteCarloLocalization.inject`). A coarse pass over many candidates is what makes
this work on a building map where uniform random particles alone (Augmented MCL) would need
hundreds of thousands of draws to land near the robot; the filter's next weightings decide
between the injected hypotheses. Nothing is injected while the filter is not lost.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .filter import MonteCarloLocalization

__all__ = ["RecoveryConfig", "ScanResetting"]


@dataclass(frozen=True)
class RecoveryConfig:
    """candidates: poses scored per lost scan; inject: how many of the best enter the set
    (at most half the set); radius_m / radius_growth_m_per_scan: the local search disk
    around the last trusted pose and how fast it widens; local_share: the share of
    candidates drawn in that disk. enabled: False never injects (the state is still told)."""

    enabled: bool = True
    candidates: int = 4000
    inject: int = 100
    radius_m: float = 4.0
    radius_growth_m_per_scan: float = 0.1
    local_share: float = 0.75

    def __post_init__(self) -> None:
        if self.candidates < 1 or self.inject < 1 or self.inject > self.candidates:
            raise ValueError("need 1 <= inject <= candidates")
        if not (self.radius_m > 0 and self.radius_growth_m_per_scan >= 0):
            raise ValueError("radius_m must be > 0, radius_growth_m_per_scan >= 0")
        if not 0.0 <= self.local_share <= 1.0:
            raise ValueError("local_share must be in [0, 1]")


class ScanResetting:
    """Draws, scores and injects scan-consistent poses into one filter (module doc)."""

    def __init__(self, mcl: MonteCarloLocalization, config: RecoveryConfig | None = None) -> None:
        self.mcl = mcl
        self.config = config or RecoveryConfig()
        self._free = np.asarray(mcl.grid.free_cell_centers(), dtype=np.float64).reshape(-1, 2)
        self.anchor: np.ndarray | None = None  # the last pose the filter trusted
        self.injections = 0
        self.injected_particles = 0

    def trust(self, pose: np.ndarray) -> None:
        """The filter is tracking at ``pose`` (3,): the centre of a later local search."""
        self.anchor = np.array(pose, dtype=np.float64).reshape(3)

    def candidates(self, lost_scans: int) -> np.ndarray:
        """(N, 3) candidate poses for the ``lost_scans``-th scan while lost."""
        cfg, rng = self.config, self.mcl.rng
        n_local = round(cfg.candidates * cfg.local_share) if self.anchor is not None else 0
        parts = (
            [self.mcl.random_poses(cfg.candidates - n_local)] if n_local < cfg.candidates else []
        )
        if n_local and self._free.shape[0]:
            assert self.anchor is not None
            radius = cfg.radius_m + cfg.radius_growth_m_per_scan * lost_scans
            d2 = (self._free[:, 0] - self.anchor[0]) ** 2 + (self._free[:, 1] - self.anchor[1]) ** 2
            near = self._free[d2 <= radius * radius]
            if near.shape[0] == 0:
                near = self._free
            res = float(self.mcl.grid.resolution)
            xy = near[rng.integers(0, near.shape[0], n_local)]
            xy = xy + rng.uniform(-0.5 * res, 0.5 * res, xy.shape)
            parts.append(np.column_stack([xy, rng.uniform(-math.pi, math.pi, n_local)]))
        return np.concatenate(parts) if parts else np.zeros((0, 3))

    def inject(self, ranges: np.ndarray, angles: np.ndarray, lost_scans: int) -> int:
        """Score candidates against this scan and inject the best; how many went in."""
        cfg = self.config
        if not cfg.enabled or not self.mcl.initialized:
            return 0
        cand = self.candidates(lost_scans)
        if cand.shape[0] == 0:
            return 0
        log_lik = np.asarray(
            self.mcl.sensor_model.log_likelihood(cand, ranges, angles), dtype=np.float64
        )
        log_lik = np.where(np.isfinite(log_lik), log_lik, -np.inf)
        k = min(cfg.inject, cand.shape[0], self.mcl.particles.shape[0] // 2)
        if k < 1:
            return 0
        best = np.argpartition(-log_lik, k - 1)[:k]
        self.mcl.inject(cand[best])
        self.injections += 1
        self.injected_particles += k
        return k
