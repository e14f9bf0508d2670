"""Range-finder errors for the lidar emulators: the beam model's four error types.

The error types: docs/estimator-models.md §1.5, §6.4.

Seed, "Beam models of range finders": a reading is drawn from a mixture of
  (1) measurement noise, Gaussian N(z*, σ_hit²) around the true range z*,
  (2) unexpected objects (people, crosstalk): exponential λ_short·e^(−λ_short z) on [0, z*],
  (3) failures to detect: the maximum-range reading z_max,
  (4) random readings, uniform on [0, z_max),
with weights (1 − p_short − p_max − p_rand, p_short, p_max, p_rand).

The devices report "no return" as 0 (docs/protocols/lds.md §3), so the emulators send 0 for a
failure and for anything outside the sensor's range limits (0.12-3.5 m on the LDS-01).
A beam with nothing within range (z* = ∞) is a failure too, unless a short or random
reading puts something in front of it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from firmware_sim import lidar_kernels as kernels
from firmware_sim.lidar_kernels import HIT, MAX, RAND, SHORT

__all__ = [
    "HIT",
    "MAX",
    "RAND",
    "SHORT",
    "LidarNoise",
    "NoiseDraws",
    "lds01_intensity",
    "lds02_confidence",
]

# a sample's mixture component: HIT, SHORT, MAX, RAND (0..3)


@dataclass(frozen=True, slots=True)
class NoiseDraws:
    """The random numbers of n readings, drawn ahead (:meth:`LidarNoise.draw`): each one's
    mixture component, a N(0, 1) draw for the hit's noise and a U[0, 1) draw that places a
    short or random reading (a reading is one component only, so one uniform serves both)."""

    kind: np.ndarray  # (n,) int64, HIT..RAND
    normal: np.ndarray  # (n,) float64
    aux: np.ndarray  # (n,) float64


@dataclass(frozen=True, slots=True)
class LidarNoise:
    """Mixture weights and parameters of the four error types (seeded through ``rng``).

    The defaults are plausible for an LDS-01 indoors: σ_hit 1 cm (the Gazebo TurtleBot3
    model's lidar noise, docs/estimator-models.md §2.5), 2 % short readings with λ_short = 1/m, 2 %
    failures, 1 % random readings. ``LidarNoise.off()`` gives exact ranges.
    """

    sigma_hit: float = 0.01  # m
    lambda_short: float = 1.0  # 1/m
    p_short: float = 0.02
    p_max: float = 0.02
    p_rand: float = 0.01

    def __post_init__(self) -> None:
        if self.sigma_hit < 0 or self.lambda_short <= 0:
            raise ValueError(f"need sigma_hit >= 0 and lambda_short > 0: {self}")
        probs = (self.p_short, self.p_max, self.p_rand)
        if any(p < 0 for p in probs) or sum(probs) > 1.0:
            raise ValueError(f"p_short, p_max, p_rand must be >= 0 and sum to <= 1: {self}")

    @classmethod
    def off(cls) -> LidarNoise:
        return cls(sigma_hit=0.0, p_short=0.0, p_max=0.0, p_rand=0.0)

    @classmethod
    def parse(cls, text: str) -> LidarNoise:
        """``"default"``, ``"off"``, or ``"sigma_hit=0.02,p_short=0.05"`` (others default)."""
        text = text.strip()
        if text in ("", "default", "on"):
            return cls()
        if text in ("off", "none", "0"):
            return cls.off()
        names = {f.name for f in fields(cls)}
        values: dict[str, float] = {}
        for item in text.split(","):
            key, sep, value = item.partition("=")
            key = key.strip()
            if not sep or key not in names:
                raise ValueError(
                    f"bad lidar noise item {item!r}; use off, default or {sorted(names)}=VALUE"
                )
            try:
                values[key] = float(value)
            except ValueError:
                raise ValueError(f"bad number in lidar noise item {item!r}") from None
        return replace(cls(), **values)

    def describe(self) -> str:
        return ",".join(f"{k}={v:g}" for k, v in asdict(self).items())

    @property
    def p_hit(self) -> float:
        return 1.0 - self.p_short - self.p_max - self.p_rand

    @property
    def is_off(self) -> bool:
        return self.sigma_hit == 0 and self.p_short == self.p_max == self.p_rand == 0

    def draw(self, rng: np.random.Generator, n: int) -> NoiseDraws:
        """The random numbers of ``n`` readings. The component is drawn by inverse CDF, a
        uniform looked up in the cumulative weights: what ``rng.choice(4, p=…)`` does, without
        its cost per call. With the noise off, nothing is drawn (every reading a hit)."""
        if self.is_off:
            zeros = np.zeros(n)
            return NoiseDraws(np.zeros(n, dtype=np.int64), zeros, zeros)
        cdf = np.cumsum([max(self.p_hit, 0.0), self.p_short, self.p_max, self.p_rand])
        cdf /= cdf[-1]
        kind = np.searchsorted(cdf, rng.random(n), side="right").astype(np.int64)
        return NoiseDraws(kind, rng.standard_normal(n), rng.random(n))

    def sample(
        self, z_star: np.ndarray, rng: np.random.Generator, z_max: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Draw from the mixture: (readings (N,) m, component (N,) int of HIT..RAND).

        A failure reads exactly ``z_max``; z* = ∞ (no object) gives ∞ for a hit.
        """
        z_star = np.array(z_star, dtype=np.float64).reshape(-1)
        n = z_star.shape[0]
        if self.is_off:
            return z_star, np.full(n, HIT)
        d = self.draw(rng, n)
        return self.sample_drawn(z_star, d, z_max), d.kind

    def sample_drawn(self, z_star: np.ndarray, draws: NoiseDraws, z_max: float) -> np.ndarray:
        """The readings for true ranges z* (N,) from random numbers drawn ahead (N,):
        hit z* + σ_hit·normal; short by the inverse CDF of the exponential truncated to
        [0, min(z*, z_max)] (seed eq. p_short); failure z_max; random aux·z_max
        (firmware_sim/lidar_kernels.py)."""
        out = np.empty(z_star.shape[0])
        kernels.mixture(
            kernels.f64_vector(z_star), draws.kind, draws.normal, draws.aux,
            self.sigma_hit, self.lambda_short, float(z_max), out,
        )  # fmt: skip
        return out

    def apply(
        self,
        z_star: np.ndarray,
        rng: np.random.Generator,
        *,
        range_min: float,
        range_max: float,
    ) -> np.ndarray:
        """What the device reports for true ranges z* (m): noisy ranges, 0.0 = no return."""
        z, kind = self.sample(z_star, rng, range_max)
        with np.errstate(invalid="ignore"):
            out_of_range = ~((z >= range_min) & (z <= range_max))
        z[out_of_range | (kind == MAX)] = 0.0
        return z


def lds01_intensity(ranges_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Plausible LDS-01 intensities (u16): strong up close, fading with range; 0 for no return.

    The unit is not documented (docs/protocols/lds.md §2 only gives the field); the shape, not
    the scale, is what a consumer may rely on. The emulated LDS-01 computes the same formula in
    its compiled packet kernel (firmware_sim/lidar_kernels.py, ``lds01_readings``).
    """
    r = np.asarray(ranges_m, dtype=np.float64)
    base = 4000.0 * np.exp(-r / 1.5) + 200.0
    value = base * (1.0 + 0.05 * rng.standard_normal(r.shape))
    return np.where(r > 0, np.clip(np.rint(value), 1, 0xFFFF), 0).astype(np.int64)


def lds02_confidence(ranges_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Plausible LD08 confidence bytes: about 228 at 0.22 m (the e-Manual's example points,
    docs/protocols/lds.md §6), falling with range; 0 for no return."""
    r = np.asarray(ranges_m, dtype=np.float64)
    value = 232.0 - 12.0 * r + 3.0 * rng.standard_normal(r.shape)
    return np.where(r > 0, np.clip(np.rint(value), 1, 255), 0).astype(np.int64)
