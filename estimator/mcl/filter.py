"""Monte Carlo Localization: the MCL loop with Augmented MCL and KLD-sampling.

:meth:`MonteCarloLocalization.cycle` is the one filter cycle every user runs (the bridge's
service and replay through bridge/service/localizer.py, the acceptance tests, the figures);
its policy is configuration (:class:`~estimator.mcl.config.MCLConfig`). Per measurement
(docs/estimator-models.md §6.5 and §1.9–§1.10; Probabilistic Robotics Tables 8.2–8.4):
1. predict — every particle through sample_motion_model_odometry with the odometry step;
2. gate    — weight only after enough motion (or the first time after an initialisation);
   a robot standing still with an unconverged set roughens it and weights anyway;
3. weight  — log-likelihoods from the sensor model, added to the log weights and
   normalised stably (any model with ``log_likelihood(particles, z, aux) -> (M,)``: the beam
   or likelihood-field model with (ranges, angles), a landmark model with (features, ids));
4. resample — low-variance, only when the effective sample size falls below
   ``resample_threshold · M`` (or when Augmented MCL wants random particles); with KLD on,
   the number of particles drawn adapts to the spread of the set.

Deliberate choices (and where they differ from nav2_amcl, docs/estimator.md):
- the measurement gate is Euclidean distance / |Δyaw| since the last weighted scan (AMCL
  tests |Δx| and |Δy| separately); predict runs on every call, so the pose follows odometry;
- w_slow, w_fast live in log space; they are *not* reset after an injection (AMCL resets
  them, which allows one small burst per drop: the first resample after a kidnapping
  comes when w_fast has moved only α_fast of the way down);
- the average likelihood w_avg is the weighted mean Σ w_prev · p(z|x) over the particles
  that came from the belief, not over those injected at random by the last resampling.
  (With ESS-gated resampling the previous weights are not uniform; and counting the random
  particles would keep w_avg low exactly while they search, so that once 1 − w_fast/w_slow
  is large it stays large and replaces every new cluster before it can grow.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..motion.noise import angle_diff, wrap_angle
from ..motion.odometry import sample_motion_model_odometry
from .beams import subsample_beams
from .config import MCLConfig
from .estimate import PoseEstimate, estimate_pose
from .kld import bin_keys, kld_prefix_count
from .resampling import (
    effective_sample_size,
    log_mean_exp,
    low_variance_resample,
    normalize_log_weights,
)

__all__ = [
    "CycleResult",
    "FreeSpaceMap",
    "MCLConfig",
    "MonteCarloLocalization",
    "SensorModel",
    "subsample_beams",
]


class SensorModel(Protocol):
    """What MCL needs from a measurement model: log p(z | x) for every particle."""

    def log_likelihood(
        self, particles: np.ndarray, z: np.ndarray, aux: np.ndarray, /
    ) -> np.ndarray: ...


class FreeSpaceMap(Protocol):
    """What MCL needs from a map: free cells to place uniform particles in (OccupancyGrid)."""

    @property
    def resolution(self) -> float: ...

    @property
    def origin(self) -> tuple[float, float, float]: ...

    def free_cell_centers(self) -> np.ndarray: ...


@dataclass
class _Counters:
    predictions: int = 0
    updates: int = 0
    resamples: int = 0
    random_particles: int = 0
    rejected_inputs: int = 0
    degenerate_updates: int = 0
    skipped_updates: int = 0  # the gate was closed: predicted only
    searches: int = 0  # weighted without motion, unconverged (roughened first)
    injected_particles: int = 0


@dataclass(frozen=True, slots=True)
class CycleResult:
    """What one :meth:`MonteCarloLocalization.cycle` did, and the estimate it gives.

    log_w_avg: log of the average likelihood p(z|x) (tempered) of this measurement over the
    particles drawn from the belief (the w_avg of Augmented MCL), NaN when not weighted.
    """

    estimate: PoseEstimate
    weighted: bool
    searching: bool
    resampled: bool
    log_w_avg: float


class MonteCarloLocalization:
    """Particle filter over (x, y, yaw) in the map frame.

    grid: the map (free cells for global initialisation and random particles);
    sensor_model: :class:`SensorModel`; config: :class:`MCLConfig`; rng: the only source of
    randomness (default: ``np.random.default_rng(config.seed)``), so a seed fixes every run.
    """

    def __init__(
        self,
        grid: FreeSpaceMap,
        sensor_model: SensorModel,
        config: MCLConfig | None = None,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.grid = grid
        self.sensor_model = sensor_model
        self.config = config or MCLConfig()
        self.rng = rng if rng is not None else np.random.default_rng(self.config.seed)
        self.counters = _Counters()
        self._free_xy = np.asarray(grid.free_cell_centers(), dtype=np.float64).reshape(-1, 2)
        self._particles = np.zeros((0, 3))
        self._weights = np.zeros(0)
        self._log_w_slow: float | None = None
        self._log_w_fast: float | None = None
        self._injected: np.ndarray | None = None  # (M,) bool: drawn at random by the last resample
        self._last_odom: np.ndarray | None = None
        self._odom_at_update: np.ndarray | None = None
        self._force_update = True
        self._log_w_avg = math.nan  # of the last update

    # -- state -----------------------------------------------------------------------
    @property
    def particles(self) -> np.ndarray:
        """(M, 3) float64 [x, y, yaw] (a view; do not modify)."""
        return self._particles

    @property
    def weights(self) -> np.ndarray:
        """(M,) float64, normalised."""
        return self._weights

    @property
    def initialized(self) -> bool:
        return self._particles.shape[0] > 0

    def _initial_count(self) -> int:
        return self.config.max_particles if self.config.kld else self.config.particles

    def _set(self, particles: np.ndarray) -> None:
        self._particles = np.ascontiguousarray(particles, dtype=np.float64)
        self._weights = np.full(self._particles.shape[0], 1.0 / self._particles.shape[0])
        self._log_w_slow = self._log_w_fast = None
        self._injected = None
        self._force_update = True

    # -- initialisation --------------------------------------------------------------
    def initialize_gaussian(self, mean: Sequence[float] | np.ndarray, cov: np.ndarray) -> None:
        """Particles ~ N(mean (3,), cov (3, 3)), yaw wrapped (AMCL's pf_init)."""
        mean = np.asarray(mean, dtype=np.float64).reshape(3)
        cov = np.asarray(cov, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError("initial pose and covariance must be finite")
        cov = 0.5 * (cov + cov.T)
        vals, vecs = np.linalg.eigh(cov)
        if vals.min() < -1e-9 * max(1.0, float(vals.max())):
            raise ValueError("initial covariance is not positive semi-definite")
        std = np.sqrt(np.clip(vals, 0.0, None))
        eps = self.rng.standard_normal((self._initial_count(), 3))
        p = mean + (eps * std) @ vecs.T
        p[:, 2] = wrap_angle(p[:, 2])
        self._set(p)

    def initialize_global(self) -> None:
        """Particles uniform over the map's free cells, yaw uniform (AMCL's uniform pose generator)."""
        self._set(self.random_poses(self._initial_count()))

    def random_poses(self, n: int) -> np.ndarray:
        """(n, 3) poses uniform over free space: a random free cell, a uniform point in it, any yaw."""
        if self._free_xy.shape[0] == 0:
            raise ValueError("the map has no free cells to place particles in")
        res = float(self.grid.resolution)
        cells = self._free_xy[self.rng.integers(0, self._free_xy.shape[0], n)]
        jitter = self.rng.uniform(-0.5 * res, 0.5 * res, (n, 2))
        yaw0 = float(self.grid.origin[2])
        if yaw0:  # cells are squares in the map image's frame
            c, s = math.cos(yaw0), math.sin(yaw0)
            jitter = jitter @ np.array([[c, s], [-s, c]])
        out = np.empty((n, 3))
        out[:, :2] = cells + jitter
        out[:, 2] = self.rng.uniform(-math.pi, math.pi, n)
        return out

    # -- the three steps -------------------------------------------------------------
    def predict(
        self, odom_prev: Sequence[float] | np.ndarray, odom_now: Sequence[float] | np.ndarray
    ) -> None:
        """Move every particle by the odometry step odom_prev → odom_now (odom frame, (3,) each)."""
        if not self.initialized:
            raise RuntimeError(
                "initialise the filter (initialize_gaussian / initialize_global) first"
            )
        sample_motion_model_odometry(
            (odom_prev, odom_now),
            self._particles,
            self.config.alphas,
            self.rng,
            guards=self.config.motion_guards,
            out=self._particles,
        )
        self.counters.predictions += 1

    def update(self, ranges: np.ndarray, angles: np.ndarray) -> None:
        """Weight by the sensor model: log w += power · log p(z | x), then normalise.

        For a range model ranges/angles are (B,) (beams picked by :func:`subsample_beams`); for
        any other model both are handed to it unchanged (e.g. landmark features and ids).
        """
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        z, aux = np.asarray(ranges), np.asarray(angles)
        if self.config.max_beams and z.ndim == 1 and aux.shape == z.shape:
            keep = subsample_beams(z, self.config.max_beams)
            z, aux = z[keep], aux[keep]
        log_lik = np.asarray(
            self.sensor_model.log_likelihood(self._particles, z, aux), dtype=np.float64
        )
        if log_lik.shape != self._weights.shape:
            raise ValueError(
                f"sensor model returned shape {log_lik.shape}, expected {self._weights.shape}"
            )
        if self.config.likelihood_power != 1.0:
            log_lik = log_lik * self.config.likelihood_power
        log_lik = np.where(np.isnan(log_lik), -np.inf, log_lik)
        if not np.any(np.isfinite(log_lik)):  # nothing explains the scan: keep the prior weights
            self.counters.degenerate_updates += 1
            return
        self._log_w_avg = self._log_average_likelihood(log_lik)
        if self.config.augmented:
            self._track_average(self._log_w_avg)
        with np.errstate(divide="ignore"):
            log_w = np.log(self._weights) + log_lik
        normalize_log_weights(log_w, out=self._weights)
        self._injected = None
        self.counters.updates += 1

    def _log_average_likelihood(self, log_lik: np.ndarray) -> float:
        """log w_avg = log Σ w_prev p(z|x) over the particles drawn from the belief (module doc)."""
        w = self._weights
        if self._injected is not None and not self._injected.all():
            w = np.where(self._injected, 0.0, w)
            w = w / w.sum()
        return log_mean_exp(log_lik, w)

    def _track_average(self, log_w_avg: float) -> None:
        """Table 8.3 lines 9–10 in log space: w_slow += α_slow (w_avg − w_slow), same for fast."""
        cfg = self.config
        if not cfg.augmented:
            return
        if not math.isfinite(log_w_avg):
            return
        if self._log_w_slow is None or self._log_w_fast is None:  # AMCL: start at the first w_avg
            self._log_w_slow = self._log_w_fast = log_w_avg
            return
        self._log_w_slow = float(
            np.logaddexp(
                math.log1p(-cfg.alpha_slow) + self._log_w_slow, math.log(cfg.alpha_slow) + log_w_avg
            )
        )
        self._log_w_fast = float(
            np.logaddexp(
                math.log1p(-cfg.alpha_fast) + self._log_w_fast, math.log(cfg.alpha_fast) + log_w_avg
            )
        )

    @property
    def log_w_slow(self) -> float | None:
        """Augmented MCL's long-term average likelihood, in log (None before the first update)."""
        return self._log_w_slow

    @property
    def log_w_fast(self) -> float | None:
        """Augmented MCL's short-term average likelihood, in log (None before the first update)."""
        return self._log_w_fast

    @property
    def last_log_w_avg(self) -> float:
        """log w_avg of the last weighted measurement (NaN before any)."""
        return self._log_w_avg

    def inject(self, poses: np.ndarray) -> None:
        """Replace the lowest-weight particles by ``poses`` (K, 3) [x, y, yaw], each given the
        set's mean weight (recovery: poses consistent with a scan, or uniform ones from
        :meth:`random_poses`); they count as injected, so the next update's w_avg leaves them
        out as it does the random particles of a resampling."""
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        new = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
        m = self._particles.shape[0]
        if new.shape[0] == 0:
            return
        if new.shape[0] > m or not np.all(np.isfinite(new)):
            raise ValueError(f"inject takes at most {m} finite poses")
        idx = np.argsort(self._weights, kind="stable")[: new.shape[0]]
        p = self._particles.copy()
        p[idx] = new
        p[idx, 2] = wrap_angle(p[idx, 2])
        w = self._weights.copy()
        w[idx] = 1.0 / m
        injected = np.zeros(m, dtype=bool) if self._injected is None else self._injected.copy()
        injected[idx] = True
        self._particles, self._weights = np.ascontiguousarray(p), w / w.sum()
        self._injected = injected
        self.counters.injected_particles += new.shape[0]

    @property
    def random_particle_probability(self) -> float:
        """max(0, 1 − w_fast / w_slow) (Table 8.3 line 12); 0 while Augmented MCL is off."""
        if self._log_w_slow is None or self._log_w_fast is None:
            return 0.0
        return max(0.0, -math.expm1(self._log_w_fast - self._log_w_slow))

    @property
    def ess(self) -> float:
        return effective_sample_size(self._weights) if self.initialized else 0.0

    def needs_resampling(self) -> bool:
        n = self._particles.shape[0]
        return (
            self.ess < self.config.resample_threshold * n or self.random_particle_probability > 0.0
        )

    def resample(self) -> None:
        """Low-variance resampling (Table 4.4), random poses with probability max(0, 1 − w_fast/w_slow)
        (Table 8.3), and with KLD on a particle count from the bins the draws fill (Table 8.4)."""
        cfg = self.config
        p_random = self.random_particle_probability
        n_draw = cfg.max_particles if cfg.kld else self._particles.shape[0]
        idx = low_variance_resample(self._weights, self.rng, n_draw)
        if cfg.kld:  # draw order must be random, or a prefix would cover only part of the CDF
            self.rng.shuffle(idx)
        new = self._particles[idx]
        injected = None
        if p_random > 0.0:
            injected = self.rng.random(n_draw) < p_random
            new[injected] = self.random_poses(int(injected.sum()))
            self.counters.random_particles += int(injected.sum())
        if cfg.kld:
            keys = bin_keys(new, cfg.kld_bin_size)
            n = kld_prefix_count(keys, cfg.min_particles, cfg.max_particles, cfg.kld_err, cfg.kld_z)
            new = new[:n]
            injected = None if injected is None else injected[:n]
        self._particles = np.ascontiguousarray(new)
        self._injected = injected
        self._weights = np.full(new.shape[0], 1.0 / new.shape[0])
        self.counters.resamples += 1

    # -- one cycle -------------------------------------------------------------------
    def cycle(
        self, odom_pose: Sequence[float] | np.ndarray, ranges: np.ndarray, angles: np.ndarray
    ) -> CycleResult:
        """The one filter cycle for one measurement (module docstring; docs/estimator.md).

        1. predict: move the set by the odometry step since the previous call (none when
           the odometry pose has not changed);
        2. decide: weight when the first measurement after an initialisation (or
           :meth:`force_update`), or when the robot moved ``update_min_d`` / turned
           ``update_min_a`` since the last weighted one; when it has not moved at all and the
           set is not converged, roughen the set by ``still_roughening`` and weight it anyway
           (it searches instead of waiting for motion);
        3. weight, take the estimate (``estimate_from`` "weighted"), resample when the ESS is
           low (or Augmented MCL wants random particles), and for "resampled" take it now.

        odom_pose: (3,) [x, y, yaw] odometry (odom frame) at the measurement's time; ranges,
        angles: the measurement (see :meth:`update`). A non-finite odometry pose is counted
        and the measurement skipped.
        """
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        odom = np.array(odom_pose, dtype=np.float64).reshape(3)  # a copy: callers reuse buffers
        if not np.all(np.isfinite(odom)):
            self.counters.rejected_inputs += 1
            return CycleResult(self.estimate(), False, False, False, math.nan)
        moved = self.predict_to(odom)
        searching = False
        if not self._gate_open(odom):
            cfg = self.config
            searching = not moved and cfg.searches_when_still and not self.is_converged()
            if not searching:
                self.counters.skipped_updates += 1
                return CycleResult(self.estimate(), False, False, False, math.nan)
            self.roughen(cfg.still_roughening)
            self.counters.searches += 1
        self.update(ranges, angles)
        self._odom_at_update = odom
        self._force_update = False
        weighted_estimate = self.config.estimate_from == "weighted"
        est = self.estimate() if weighted_estimate else None
        resampled = self.needs_resampling()
        if resampled:
            self.resample()
        return CycleResult(
            est if est is not None else self.estimate(), True, searching, resampled, self._log_w_avg
        )

    def step(
        self, odom_pose: Sequence[float] | np.ndarray, ranges: np.ndarray, angles: np.ndarray
    ) -> PoseEstimate:
        """:meth:`cycle`, returning only its estimate."""
        return self.cycle(odom_pose, ranges, angles).estimate

    def predict_to(self, odom_pose: Sequence[float] | np.ndarray) -> bool:
        """Move the set by the odometry step from the previous pose given (to :meth:`cycle` or
        here) to ``odom_pose`` (3,); whether the robot moved. The first call only records it;
        a non-finite pose is counted and ignored. With a lidar that is down, calling this
        alone follows odometry, and the spread grows with the motion model's noise."""
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        odom = np.array(odom_pose, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(odom)):
            self.counters.rejected_inputs += 1
            return False
        prev, self._last_odom = self._last_odom, odom
        if prev is None or np.array_equal(prev, odom):
            return False
        self.predict(prev, odom)
        return True

    def _gate_open(self, odom: np.ndarray) -> bool:
        if self._force_update or self._odom_at_update is None:
            return True
        ref = self._odom_at_update
        moved = math.hypot(odom[0] - ref[0], odom[1] - ref[1])
        turned = abs(float(angle_diff(odom[2], ref[2])))
        # a converged robot standing still is never re-weighted: the same scan again and
        # again would collapse the set onto a few particles while no motion noise spreads it
        cfg = self.config
        return (moved > 0 and moved >= cfg.update_min_d) or (
            turned > 0 and turned >= cfg.update_min_a
        )

    def is_converged(self) -> bool:
        """Whether the whole set is tight (``converged_std``): weighted position spread, and
        the circular spread of yaw, std = sqrt(-2 ln R) with R the mean resultant length."""
        p, w = self._particles, self._weights
        mx, my = float(w @ p[:, 0]), float(w @ p[:, 1])
        var_xy = float(w @ ((p[:, 0] - mx) ** 2 + (p[:, 1] - my) ** 2))
        r = math.hypot(float(w @ np.cos(p[:, 2])), float(w @ np.sin(p[:, 2])))
        pos_std, yaw_std = self.config.converged_std
        return var_xy < pos_std**2 and r > math.exp(-(yaw_std**2) / 2)

    def roughen(self, std: tuple[float, float, float]) -> None:
        """Jitter every particle by N(0, diag(std²)) [x m, y m, yaw rad] (roughening, Gordon,
        Salmond & Smith 1993): a set that is weighted again without motion — so without the
        motion model's noise — keeps exploring around its hypotheses instead of collapsing
        onto copies of one particle."""
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        p = self._particles + self.rng.standard_normal(self._particles.shape) * np.asarray(std)
        p[:, 2] = wrap_angle(p[:, 2])
        self._particles = np.ascontiguousarray(p)

    def force_update(self) -> None:
        """Weight the next scan even without motion (nav2's request_nomotion_update)."""
        self._force_update = True

    def estimate(self) -> PoseEstimate:
        """Mean of the heaviest cluster, circular-mean yaw, whole-set covariance (estimate.py)."""
        if not self.initialized:
            raise RuntimeError("initialise the filter first")
        return estimate_pose(self._particles, self._weights, self.config.kld_bin_size)

    def status(self) -> dict[str, Any]:
        """Counters and the current set size, for NS/status."""
        c = self.counters
        return {
            "particles": int(self._particles.shape[0]),
            "ess": self.ess,
            "predictions": c.predictions,
            "updates": c.updates,
            "resamples": c.resamples,
            "random_particles": c.random_particles,
            "rejected_inputs": c.rejected_inputs,
            "degenerate_updates": c.degenerate_updates,
            "skipped_updates": c.skipped_updates,
            "searches": c.searches,
            "injected_particles": c.injected_particles,
        }
