"""How well the estimate explains the scan, and the ``lost`` state derived from it.

Two figures per weighted scan (docs/estimator.md, "Knowing when it is lost"):

- ``fit``: the share of the scan's beams the map explains at the estimate — a beam is explained
  when its reading lies within ``k_sigma`` · σ_hit of the range ray-cast from the estimate
  (a no-return counts as explained when the ray cast also reaches z_max). It is the beam
  model's p_hit term read as a yes/no per beam, free of the tempering and of the beam count.
- ``ratio``: w_fast / w_slow, the short- over the long-term average of the measurement
  likelihood (Augmented MCL, Probabilistic Robotics Table 8.3), tracked here with this
  module's own smoothing factors whether or not the filter's Augmented MCL is on. It falls
  when the scans become less likely than they used to be.

``lost`` has hysteresis: it is entered when the mean fit of the last ``window`` scans falls
below ``lost_fit`` and left when that mean reaches ``found_fit``; between the two thresholds the
state is kept. (A single bad scan — a person in front of the lidar, a glass door — does not
switch it, and a wrong place that explains half the scan, as a parallel corridor does, is not
taken for found.) The ratio is published beside it but does not
decide it: on the ACES log the tempered likelihood swings by a factor of ten along corridors of
a tracking filter, while the fit of a tracking filter stays above 0.6 (figures in
docs/estimator.md).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ..sensors import BeamModel

__all__ = ["LocalizationQuality", "QualityConfig", "QualityMonitor", "beam_fit"]


@dataclass(frozen=True)
class QualityConfig:
    """Thresholds of the ``lost`` state (their measurement: docs/estimator.md).

    k_sigma: a beam is explained within k_sigma · σ_hit of its expected range; window: the
    scans the fit is averaged over; lost_fit / found_fit: the mean fit below which ``lost`` is
    entered, and at or above which it is left; alpha_slow / alpha_fast: the smoothing of
    w_slow / w_fast (per weighted scan).
    """

    k_sigma: float = 2.0
    window: int = 10
    lost_fit: float = 0.5
    found_fit: float = 0.7
    alpha_slow: float = 0.01
    alpha_fast: float = 0.2

    def __post_init__(self) -> None:
        if not 0.0 <= self.lost_fit <= self.found_fit <= 1.0:
            raise ValueError("need 0 <= lost_fit <= found_fit <= 1")
        if self.window < 1 or self.k_sigma <= 0:
            raise ValueError("window must be >= 1, k_sigma > 0")
        if not 0.0 < self.alpha_slow < self.alpha_fast <= 1.0:
            raise ValueError("need 0 < alpha_slow < alpha_fast <= 1")


@dataclass(frozen=True, slots=True)
class LocalizationQuality:
    """The quality figures published with a pose (NaN before the first weighted scan)."""

    fit: float  # this scan's
    mean_fit: float  # over the last ``window`` scans, what decides ``lost``
    ratio: float
    lost: bool
    lost_scans: int  # weighted scans since ``lost`` was entered (0 while not lost)


def beam_fit(
    model: BeamModel, pose: np.ndarray, ranges: np.ndarray, angles: np.ndarray, k_sigma: float
) -> float:
    """Share of the beams ``model`` uses that the map explains at ``pose`` (3,) (module doc);
    NaN when the scan has no usable beam."""
    z, a = model.select(ranges, angles)
    if z.size == 0:
        return math.nan
    z_star = model.expected_ranges(np.asarray(pose, dtype=np.float64).reshape(1, 3), a)[0]
    tol = k_sigma * model.params.sigma_hit
    z_max = model.params.max_range
    explained = np.where(z >= z_max, z_star >= z_max - tol, np.abs(z - z_star) <= tol)
    return float(explained.mean())


class QualityMonitor:
    """Keeps w_slow / w_fast and the ``lost`` state across scans (one per filter)."""

    def __init__(self, config: QualityConfig | None = None) -> None:
        self.config = config or QualityConfig()
        self._log_slow: float | None = None
        self._log_fast: float | None = None
        self._fits: deque[float] = deque(maxlen=self.config.window)
        self.lost = False
        self.lost_scans = 0
        self.fit = math.nan
        self.times_lost = 0

    def reset(self) -> None:
        """A new initialisation: forget the averages and the state."""
        self.__init__(self.config)  # type: ignore[misc]

    @property
    def ratio(self) -> float:
        if self._log_slow is None or self._log_fast is None:
            return math.nan
        return math.exp(self._log_fast - self._log_slow)

    def quality(self) -> LocalizationQuality:
        return LocalizationQuality(self.fit, self.mean_fit, self.ratio, self.lost, self.lost_scans)

    @property
    def mean_fit(self) -> float:
        return sum(self._fits) / len(self._fits) if self._fits else math.nan

    def observe(self, fit: float, log_w_avg: float) -> LocalizationQuality:
        """One scan: its fit at the estimate and the cycle's log w_avg (NaN: not weighted)."""
        self._average(log_w_avg)
        if math.isfinite(fit):
            self.fit = fit
            self._step(fit)
        if self.lost:
            self.lost_scans += 1
        return self.quality()

    def _average(self, log_w_avg: float) -> None:
        if not math.isfinite(log_w_avg):
            return
        if self._log_slow is None or self._log_fast is None:
            self._log_slow = self._log_fast = log_w_avg
            return
        a_s, a_f = self.config.alpha_slow, self.config.alpha_fast
        self._log_slow = float(
            np.logaddexp(math.log1p(-a_s) + self._log_slow, math.log(a_s) + log_w_avg)
        )
        self._log_fast = float(
            np.logaddexp(math.log1p(-a_f) + self._log_fast, math.log(a_f) + log_w_avg)
            if a_f < 1.0
            else log_w_avg
        )

    def _step(self, fit: float) -> None:
        self._fits.append(fit)
        if len(self._fits) < self.config.window:
            return
        mean = self.mean_fit
        if self.lost and mean >= self.config.found_fit:
            self.lost, self.lost_scans = False, 0
        elif not self.lost and mean < self.config.lost_fit:
            self.lost, self.lost_scans = True, 0
            self.times_lost += 1
