"""Every setting of the MCL cycle, written once (the TOML section ``[mcl]`` passes its keys here).

The cycle these settings steer is :meth:`estimator.mcl.filter.MonteCarloLocalization.cycle`;
docs/estimator.md ("One filter cycle") describes it step by step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .kld import AMCL_BIN_SIZE

__all__ = ["ESTIMATE_FROM", "MCLConfig"]

# which particle set the published estimate is taken from
ESTIMATE_FROM = ("weighted", "resampled")


@dataclass(frozen=True)
class MCLConfig:
    """Defaults: nav2_amcl's where it has one (docs/estimator.md), else this project's measured choice.

    Set and sampling: particles: set size without KLD (and the size after initialize_*).
    kld: adapt the size between min_particles and max_particles (starts at max_particles);
    kld_err ε and kld_z = z_{1−δ} (2.326 ⇒ δ = 0.01; nav2's pf_z 0.99 is a z of 0.99, see
    estimator.mcl.kld); kld_bin_size (m, m, rad). alphas: odometry α1..α4 (book variances);
    motion_guards: AMCL's in-place-rotation and reverse-driving guards. seed: for the
    generator when none is passed.

    Measurement: max_beams: if > 0, MCL first keeps that many beams, spread over the valid
    returns (0 = leave the choice to the sensor model, e.g. BeamModel's own max_beams).
    likelihood_power: tempering exponent on p(z|x): 1 is the book's product over beams, which
    treats 60 neighbouring beams as independent and is so peaked that one scan wipes out every
    hypothesis but a few. 0.03 — as if about two of 60 beams were independent — is what the
    acceptance runs use (tracking, global localisation, kidnapping; docs/estimator.md).

    The cycle's policy: update_min_d (m) / update_min_a (rad): weight a scan only after that
    much motion (Euclidean distance / |Δyaw|) since the last weighted one (0 = every scan after
    any motion; nav2 uses 0.25 / 0.2). The first scan after an initialisation is always
    weighted. still_roughening (m, m, rad std): a robot that has not moved since the previous
    scan while the set is not converged — after a global start or a rough initial pose — keeps
    localizing: the set is roughened by this spread and the scan weighted (all zero: never;
    it then waits for motion, as AMCL does). converged_std (m, rad): the set counts as
    converged when its position spread and circular yaw spread are both below these.
    estimate_from: "weighted" publishes the estimate of the weighted set (the posterior;
    resampling only adds noise and random particles), "resampled" that of the set after
    resampling. resample_threshold: resample when ESS < threshold · M (1.0 = every update).
    alpha_slow/alpha_fast: Augmented MCL (0 = off; ROS suggests 0.001 / 0.1; 0.05 / 0.5
    recovers from kidnapping in this project's tests).
    """

    particles: int = 2000
    kld: bool = False
    min_particles: int = 500
    max_particles: int = 2000
    kld_err: float = 0.05
    kld_z: float = 2.326
    kld_bin_size: tuple[float, float, float] = AMCL_BIN_SIZE
    alphas: tuple[float, float, float, float] = (0.2, 0.2, 0.2, 0.2)
    max_beams: int = 0
    resample_threshold: float = 0.5
    alpha_slow: float = 0.0
    alpha_fast: float = 0.0
    update_min_d: float = 0.0
    update_min_a: float = 0.0
    still_roughening: tuple[float, float, float] = (0.02, 0.02, 0.02)
    converged_std: tuple[float, float] = (0.10, 0.10)
    estimate_from: str = "weighted"
    likelihood_power: float = 0.03
    motion_guards: bool = True
    seed: int | None = None

    def __post_init__(self) -> None:
        if self.particles < 1 or self.min_particles < 1 or self.max_particles < self.min_particles:
            raise ValueError("need particles >= 1 and 1 <= min_particles <= max_particles")
        if not 0.0 <= self.resample_threshold <= 1.0:
            raise ValueError("resample_threshold must be in [0, 1]")
        if not (0.0 <= self.alpha_slow <= 1.0 and 0.0 <= self.alpha_fast <= 1.0):
            raise ValueError("alpha_slow and alpha_fast must be in [0, 1]")
        if self.alpha_slow > 0 and self.alpha_fast <= self.alpha_slow:
            raise ValueError("Augmented MCL needs 0 <= alpha_slow << alpha_fast")
        if len(self.alphas) != 4 or min(self.alphas) < 0:
            raise ValueError("alphas must be four values >= 0")
        if self.kld_err <= 0 or self.likelihood_power <= 0 or self.max_beams < 0:
            raise ValueError("kld_err and likelihood_power must be > 0, max_beams >= 0")
        _check_spread("update_min_d/update_min_a", (self.update_min_d, self.update_min_a))
        _check_spread("still_roughening", self.still_roughening, 3)
        _check_spread("converged_std", self.converged_std, 2)
        if self.estimate_from not in ESTIMATE_FROM:
            raise ValueError(
                f"estimate_from must be one of {ESTIMATE_FROM}, not {self.estimate_from!r}"
            )

    @property
    def augmented(self) -> bool:
        return self.alpha_slow > 0.0

    @property
    def searches_when_still(self) -> bool:
        return any(s > 0 for s in self.still_roughening)


def _check_spread(name: str, values: tuple[float, ...], n: int | None = None) -> None:
    if n is not None and len(values) != n:
        raise ValueError(f"{name} must be {n} values, not {values!r}")
    if not all(isinstance(v, int | float) and math.isfinite(v) and v >= 0 for v in values):
        raise ValueError(f"{name} must be finite values >= 0, not {values!r}")
