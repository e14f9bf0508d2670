"""The beam model of range finders (Probabilistic Robotics Table 6.1;
docs/estimator-models.md §1.5; every "§N" below is a section of that page).

p(z^k | x, m) = z_hit·p_hit + z_short·p_short + z_max·p_max + z_rand·p_rand, with z* the range
the map predicts (ray casting), and p(z | x, m) = Π_k p(z^k | x, m), computed as Σ_k log p.

Readings as a LaserScan carries them (``BeamModel.log_likelihood``): 0.0 (and anything at or
below ``range_min``, or ≥ max_range, or +inf) means "no return" and is scored as z = z_max,
not as an obstacle at 0 m; NaN means "no data" and the beam is skipped (§2.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimator.maps import OccupancyGrid
from estimator.raycast import LutRayCaster, RayCaster, make_ray_caster

__all__ = [
    "BeamModel",
    "BeamModelParams",
    "beam_component_densities",
    "beam_range_finder_model",
    "beam_range_finder_model_reference",
    "normal_cdf",
    "preprocess_ranges",
    "sample_beam_range_finder_model",
    "select_beams",
    "sensor_poses",
]

_TINY = 1e-300  # floor on a beam's density so one impossible reading gives a finite log
_BLOCK_RAYS = 1 << 17  # rays per block of particles (about 1 MB per float64 temporary)


@dataclass(frozen=True)
class BeamModelParams:
    """Intrinsic parameters Θ of the beam model. z_hit + z_short + z_max + z_rand = 1.

    sigma_hit: m, std of p_hit; lambda_short: 1/m, rate of p_short; max_range: z_max in m
    (3.5 m for the LDS-01, §2.5). Defaults: nav2's σ_hit and λ_short (§2.1) with
    mixture weights that sum to one.
    """

    z_hit: float = 0.8
    z_short: float = 0.1
    z_max: float = 0.05
    z_rand: float = 0.05
    sigma_hit: float = 0.2
    lambda_short: float = 0.1
    max_range: float = 3.5

    def __post_init__(self) -> None:
        weights = (self.z_hit, self.z_short, self.z_max, self.z_rand)
        if not all(math.isfinite(w) and w >= 0 for w in weights):
            raise ValueError(f"mixture weights must be finite and ≥ 0, got {weights}")
        if abs(sum(weights) - 1.0) > 1e-6:
            raise ValueError(f"z_hit + z_short + z_max + z_rand must be 1, got {sum(weights)}")
        for name in ("sigma_hit", "lambda_short", "max_range"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number, got {value!r}")


def normal_cdf(x: Any) -> np.ndarray:
    """Φ(x) of the standard normal, |error| < 1.5e-7 (Abramowitz & Stegun 7.1.26 for erf)."""
    x = np.asarray(x, dtype=np.float64)
    a = np.abs(x) / math.sqrt(2.0)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (
        0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))
    )
    erf = 1.0 - poly * np.exp(-a * a)
    return 0.5 * (1.0 + np.copysign(erf, x))


def beam_component_densities(
    z: Any, z_star: Any, params: BeamModelParams
) -> tuple[np.ndarray, ...]:
    """(p_hit, p_short, p_max, p_rand) for readings z and expected ranges z* (broadcast shapes).

    z* is clipped to [0, z_max] (a ray cast never reports more than z_max).

    Eq. 6.4–6.11: p_hit is N(z; z*, σ²) renormalised over [0, z_max]; p_short is λe^{−λz}
    on [0, z*] renormalised by 1/(1 − e^{−λz*}); p_max = 1 at z = z_max; p_rand = 1/z_max on
    [0, z_max).
    """
    z = np.asarray(z, dtype=np.float64)
    zmax, sigma, lam = params.max_range, params.sigma_hit, params.lambda_short
    z_star = np.clip(np.asarray(z_star, dtype=np.float64), 0.0, zmax)  # ray casts end at z_max
    inside = (z >= 0.0) & (z <= zmax)
    # Eq. 6.6: η = 1 / ∫₀^{z_max} N(z; z*, σ²) dz (a reciprocal, not a product: §1.5)
    mass = normal_cdf((zmax - z_star) / sigma) - normal_cdf(-z_star / sigma)
    gauss = np.exp(-0.5 * ((z - z_star) / sigma) ** 2) / (math.sqrt(2.0 * math.pi) * sigma)
    p_hit = np.where(inside, gauss / np.maximum(mass, _TINY), 0.0)
    # Eq. 6.7–6.9; z* = 0 leaves no room for an earlier obstacle, so p_short is 0 there.
    with np.errstate(divide="ignore", invalid="ignore"):
        eta_short = 1.0 / -np.expm1(-lam * z_star)
        p_short = np.where(
            (z >= 0.0) & (z <= z_star) & (z_star > 0), eta_short * lam * np.exp(-lam * z), 0.0
        )
    p_max = (z >= zmax).astype(np.float64)  # eq. 6.10, the point mass at z_max
    p_rand = np.where((z >= 0.0) & (z < zmax), 1.0 / zmax, 0.0)  # eq. 6.11
    return p_hit, p_short, p_max, p_rand


def beam_range_finder_model(z: Any, z_star: Any, params: BeamModelParams) -> np.ndarray:
    """log p(z | x, m) for M poses: z (B,) readings in [0, z_max], z_star (M, B) → (M,).

    Table 6.1 lines 4–7 with q = Π p as Σ log p. NaN readings are skipped. A reading
    ≥ z_max counts as the max-range reading.
    """
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    z_star = np.atleast_2d(np.asarray(z_star, dtype=np.float64))
    keep = ~np.isnan(z)
    z = np.minimum(z[keep], params.max_range)
    p_hit, p_short, p_max, p_rand = beam_component_densities(z[None, :], z_star[:, keep], params)
    p = (
        params.z_hit * p_hit
        + params.z_short * p_short
        + params.z_max * p_max
        + params.z_rand * p_rand
    )
    return np.log(np.maximum(p, _TINY)).sum(axis=1)


def _cdf(s: float) -> float:
    return 0.5 * (1.0 + math.erf(s / math.sqrt(2.0)))


def beam_range_finder_model_reference(z: Any, z_star: Any, params: BeamModelParams) -> np.ndarray:
    """Table 6.1 as a loop over poses and beams, with math.erf; same contract as the fast one."""
    z = np.asarray(z, dtype=np.float64).reshape(-1)
    z_star = np.atleast_2d(np.asarray(z_star, dtype=np.float64))
    zmax, sigma, lam = params.max_range, params.sigma_hit, params.lambda_short
    out = np.zeros(z_star.shape[0])
    for m in range(z_star.shape[0]):
        log_q = 0.0
        for k in range(z.shape[0]):
            zk = float(z[k])
            if math.isnan(zk):
                continue
            zk = min(zk, zmax)
            zs = min(max(float(z_star[m, k]), 0.0), zmax)
            p_hit = 0.0
            if 0.0 <= zk <= zmax:
                eta = 1.0 / (_cdf((zmax - zs) / sigma) - _cdf(-zs / sigma))
                p_hit = (
                    eta
                    * math.exp(-0.5 * ((zk - zs) / sigma) ** 2)
                    / math.sqrt(2.0 * math.pi * sigma**2)
                )
            p_short = 0.0
            if zs > 0 and 0.0 <= zk <= zs:
                p_short = lam * math.exp(-lam * zk) / (1.0 - math.exp(-lam * zs))
            p_max = 1.0 if zk >= zmax else 0.0
            p_rand = 1.0 / zmax if 0.0 <= zk < zmax else 0.0
            p = (
                params.z_hit * p_hit
                + params.z_short * p_short
                + params.z_max * p_max
                + params.z_rand * p_rand
            )
            log_q += math.log(max(p, _TINY))
        out[m] = log_q
    return out


def sample_beam_range_finder_model(
    z_star: Any, params: BeamModelParams, rng: np.random.Generator
) -> np.ndarray:
    """Draw readings z ~ p(z | z*) from the four-part mixture, one per entry of z_star (any shape)."""
    z_star = np.asarray(z_star, dtype=np.float64)
    n = z_star.size
    zs = np.minimum(z_star.reshape(-1), params.max_range)
    weights = np.array([params.z_hit, params.z_short, params.z_max, params.z_rand])
    kind = rng.choice(4, size=n, p=weights / weights.sum())
    z = np.empty(n)
    # hit: a normal truncated to [0, z_max], by redrawing the draws that fall outside
    # (at least half the mass is inside for 0 ≤ z* ≤ z_max, so this ends quickly)
    z_hit = zs + params.sigma_hit * rng.standard_normal(n)
    out = (z_hit < 0) | (z_hit > params.max_range)
    while out.any():
        z_hit[out] = zs[out] + params.sigma_hit * rng.standard_normal(int(out.sum()))
        out = (z_hit < 0) | (z_hit > params.max_range)
    # short: an exponential truncated to [0, z*], by inverse CDF
    lam = params.lambda_short
    z_short = -np.log1p(rng.uniform(size=n) * np.expm1(-lam * zs)) / lam
    z[:] = np.where(kind == 0, z_hit, z_short)
    z[kind == 2] = params.max_range
    rand = kind == 3
    z[rand] = rng.uniform(0.0, params.max_range, size=int(rand.sum()))
    short_impossible = (kind == 1) & (zs <= 0)
    z[short_impossible] = 0.0
    return z.reshape(z_star.shape)


def preprocess_ranges(ranges: Any, max_range: float, range_min: float = 0.0) -> np.ndarray:
    """LaserScan ranges → readings z for the beam model, (B,) float64.

    0.0 and anything ≤ range_min, ≥ max_range or +inf → max_range (no return); NaN stays NaN
    (no data: skipped). nav2 rewrites ≤ range_min to range_max the same way (§2.2).
    """
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    z = np.where((r <= range_min) | (r >= max_range), max_range, r)
    return np.where(np.isnan(r), np.nan, z)


def select_beams(z: np.ndarray, max_beams: int | None) -> np.ndarray:
    """Indices of at most max_beams beams spread evenly over the beams with data (non-NaN).

    Subsampling after dropping NaN keeps max_beams usable beams (the §2.6 pitfall).
    """
    idx = np.nonzero(~np.isnan(z))[0]
    if max_beams is None or idx.size <= max_beams:
        return idx
    pick = np.rint(np.linspace(0, idx.size - 1, max_beams)).astype(np.int64)
    return idx[np.unique(pick)]


def sensor_poses(particles: np.ndarray, laser_pose: tuple[float, float, float]) -> np.ndarray:
    """Sensor poses in the map frame: particles (M, 3) [x, y, θ] ⊕ laser_pose (x_s, y_s, θ_s) → (M, 3)."""
    particles = np.asarray(particles, dtype=np.float64).reshape(-1, 3)
    bad = ~np.isfinite(particles).all(axis=1)
    if bad.any():
        # a non-finite particle is scored as one far off the map, never as an index error
        particles = particles.copy()
        particles[bad] = (-1e9, -1e9, 0.0)
    xs, ys, ths = laser_pose
    if xs == 0.0 and ys == 0.0 and ths == 0.0:
        return particles
    c, s = np.cos(particles[:, 2]), np.sin(particles[:, 2])
    out = np.empty_like(particles)
    out[:, 0] = particles[:, 0] + xs * c - ys * s
    out[:, 1] = particles[:, 1] + xs * s + ys * c
    out[:, 2] = particles[:, 2] + ths
    return out


class _LogTable:
    """log p(z | z*) on a (z, z*) grid of step h, for fast lookup; the last z row is z = z_max."""

    def __init__(self, params: BeamModelParams, step: float):
        n = int(math.ceil(params.max_range / step))
        self.step = step
        self.n = n
        zs = np.minimum(np.arange(n + 1) * step, params.max_range)
        zr = zs.copy()
        zr[n] = params.max_range
        p_hit, p_short, p_max, p_rand = beam_component_densities(zr[:, None], zs[None, :], params)
        p = (
            params.z_hit * p_hit
            + params.z_short * p_short
            + params.z_max * p_max
            + params.z_rand * p_rand
        )
        self.flat = np.log(np.maximum(p, _TINY)).astype(np.float32).ravel()

    def row_offsets(self, z: np.ndarray, max_range: float) -> np.ndarray:
        """Flat offset of each reading's row: max readings use the last row, others round to < n."""
        iz = np.minimum(np.rint(z / self.step).astype(np.int64), self.n - 1)
        iz[z >= max_range] = self.n
        return iz * (self.n + 1)

    def lookup(self, offsets: np.ndarray, z_star: np.ndarray) -> np.ndarray:
        j = np.rint(z_star * (1.0 / self.step)).astype(np.int64)
        j += offsets
        return self.flat.take(j)

    def log_sum(self, offsets: np.ndarray, bins: np.ndarray) -> np.ndarray:
        """Σ_beams log p per row: bins (M, B) float32 = z*/h + ½ ≥ 0, offsets (1, B) int32.

        The fast form of ``lookup(...).sum(axis=1)``: the bin is floor(z*/h + ½) (a tie
        rounds up, where np.rint rounds to even), with int32 indices."""
        j = bins.astype(np.int32)
        j += offsets
        return self.flat.take(j).sum(axis=1, dtype=np.float64)


class BeamModel:
    """p(z_t | x_t, m) of a scan for many particles, with the sensor mounted at laser_pose.

    grid: the map; params: BeamModelParams; caster: z* source (default: a LUT RayCaster with
    params.max_range); laser_pose: (x, y, yaw) of the sensor in the robot frame (TurtleBot3
    burger: (−0.032, 0, 0), §2.5); max_beams: beams used per scan (evenly spread over the
    beams with data; None = all); range_min: readings at or below it are no-returns;
    table_step: m, quantisation of the fast log-density table (None = evaluate exactly).
    """

    def __init__(
        self,
        grid: OccupancyGrid,
        params: BeamModelParams | None = None,
        caster: RayCaster | None = None,
        laser_pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        *,
        max_beams: int | None = 60,
        range_min: float = 0.0,
        table_step: float | None = 0.005,
    ):
        self.grid = grid
        self.params = params if params is not None else BeamModelParams()
        self.caster = (
            caster if caster is not None else make_ray_caster(grid, self.params.max_range, "lut")
        )
        if abs(self.caster.max_range - self.params.max_range) > 1e-9:
            raise ValueError(
                f"ray caster max_range {self.caster.max_range} differs from the model's {self.params.max_range}"
            )
        self.laser_pose = (float(laser_pose[0]), float(laser_pose[1]), float(laser_pose[2]))
        self.max_beams = max_beams
        self.range_min = float(range_min)
        self._table = _LogTable(self.params, table_step) if table_step else None

    def select(self, ranges: Any, angles: Any) -> tuple[np.ndarray, np.ndarray]:
        """The readings z and beam angles actually used: (B',) each, after preprocessing and subsampling."""
        z = preprocess_ranges(ranges, self.params.max_range, self.range_min)
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        if angles.shape != z.shape:
            raise ValueError(f"{z.shape[0]} ranges but {angles.shape[0]} angles")
        idx = select_beams(z, self.max_beams)
        return z[idx], angles[idx]

    def expected_ranges(self, particles: np.ndarray, angles: Any) -> np.ndarray:
        """z* for particles (M, 3) and beam angles (B,) in the sensor frame → (M, B)."""
        return self.caster.cast_poses(
            sensor_poses(particles, self.laser_pose), np.asarray(angles, float)
        )

    def log_likelihood(self, particles: np.ndarray, ranges: Any, angles: Any) -> np.ndarray:
        """log p(z_t | x_t, m) per particle: particles (M, 3), ranges (B,), angles (B,) → (M,)."""
        z, a = self.select(ranges, angles)
        particles = np.asarray(particles, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(particles.shape[0])
        if z.size == 0:
            return out
        if self._table is None:
            return beam_range_finder_model(z, self.expected_ranges(particles, a), self.params)
        table = self._table
        offsets = table.row_offsets(z, self.params.max_range).astype(np.int32)
        poses = sensor_poses(particles, self.laser_pose)
        # Blocks of about 2^17 rays keep every (block, B) temporary in the CPU cache.
        block = max(1, _BLOCK_RAYS // z.size)
        for start in range(0, particles.shape[0], block):
            p = poses[start : start + block]
            if isinstance(self.caster, LutRayCaster):  # the bins z*/h + ½ in the caster's pass
                s = self.caster.sum_table_poses(p, a, 1.0 / table.step, 0.5, table.flat, offsets)
            else:
                s = table.log_sum(offsets[None, :], self._bins(p, a))
            out[start : start + block] = s
        return out

    def log_likelihood_reference(
        self, particles: np.ndarray, ranges: Any, angles: Any
    ) -> np.ndarray:
        """:meth:`log_likelihood` the plain way (float64 z*, np.rint bins, int64 indices):
        the slow reference the fast path is tested against (tests/test_beam_fast.py)."""
        z, a = self.select(ranges, angles)
        particles = np.asarray(particles, dtype=np.float64).reshape(-1, 3)
        if z.size == 0:
            return np.zeros(particles.shape[0])
        z_star = self.expected_ranges(particles, a)
        if self._table is None:
            return beam_range_finder_model(z, z_star, self.params)
        offsets = self._table.row_offsets(z, self.params.max_range)[None, :]
        return self._table.lookup(offsets, z_star).sum(axis=1, dtype=np.float64)

    def _bins(self, poses: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """z*/h + ½ (M, B) float32 of sensor poses, h the table's step."""
        assert self._table is not None
        z = self.caster.cast_poses(poses, angles) * (1.0 / self._table.step) + 0.5
        return z.astype(np.float32)
