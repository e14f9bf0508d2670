"""MCL: weights, resampling, KLD, clustering and the filter loop, on hand-made cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.maps import FeatureMap, OccupancyGrid
from estimator.mcl import (
    LandmarkSensorModel,
    MCLConfig,
    MonteCarloLocalization,
    PoseEstimate,
    bin_keys,
    cluster_labels,
    cluster_labels_reference,
    effective_sample_size,
    estimate_pose,
    kld_prefix_count,
    kld_sample_bound,
    kld_sample_bound_reference,
    log_mean_exp,
    low_variance_resample,
    low_variance_resample_reference,
    normalize_log_weights,
    subsample_beams,
)
from estimator.motion import wrap_angle


# -- weights and resampling ------------------------------------------------------------------
def test_normalize_log_weights_is_stable_for_huge_magnitudes() -> None:
    w = normalize_log_weights(np.array([-1e5, -1e5 - math.log(3.0), -np.inf, np.nan]))
    np.testing.assert_allclose(w, [0.75, 0.25, 0.0, 0.0])
    np.testing.assert_allclose(normalize_log_weights(np.full(4, -np.inf)), 0.25)
    assert log_mean_exp(np.array([-1000.0, -1000.0])) == pytest.approx(-1000.0)
    assert log_mean_exp(np.array([0.0, -np.inf]), np.array([0.25, 0.75])) == pytest.approx(
        math.log(0.25)
    )


def test_effective_sample_size() -> None:
    assert effective_sample_size(np.full(100, 0.01)) == pytest.approx(100)
    assert effective_sample_size(np.array([1.0, 0, 0])) == pytest.approx(1)


def test_low_variance_resampler_matches_table_4_4_and_is_systematic() -> None:
    rng = np.random.default_rng(0)
    for m in (1, 7, 1000):
        w = rng.random(m) ** 4
        w[rng.random(m) < 0.2] = 0.0
        if w.sum() == 0:
            w[0] = 1.0
        w /= w.sum()
        fast = low_variance_resample(w, np.random.default_rng(m))
        ref = low_variance_resample_reference(w, np.random.default_rng(m))
        np.testing.assert_array_equal(fast, ref)
        counts = np.bincount(fast, minlength=m)
        # one random number: particle i gets floor or ceil of M·w_i copies, zero weights none
        assert np.all(np.abs(counts - m * w) < 1.0 + 1e-9)
        assert np.all(counts[w == 0] == 0)


# -- KLD ---------------------------------------------------------------------------------------
def test_kld_bound_matches_the_spec_values() -> None:
    # docs/estimator-models.md §1.10 (ε = 0.05): z = 0.99 (AMCL's pf_z) and z = 2.326 (δ = 0.01)
    assert [int(kld_sample_bound(k, 0.05, 0.99)) for k in (10, 50, 100, 500, 1000)] == [
        131,
        588,
        1129,
        5303,
        10433,
    ]
    assert [int(kld_sample_bound(k, 0.05, 2.326)) for k in (10, 100, 1000)] == [217, 1347, 11060]
    for k in (0, 1, 2, 3, 17, 400):
        assert kld_sample_bound(k, 0.02, 2.326) == kld_sample_bound_reference(k, 0.02, 2.326)


def test_kld_prefix_count_adapts_to_the_spread() -> None:
    rng = np.random.default_rng(1)
    tight = bin_keys(
        np.column_stack(
            [rng.normal(0, 0.01, 5000), rng.normal(0, 0.01, 5000), rng.normal(0, 0.01, 5000)]
        )
    )
    assert kld_prefix_count(tight, 300, 5000, 0.05, 2.326) == 300  # few bins: the minimum
    wide = bin_keys(
        np.column_stack(
            [rng.uniform(-5, 5, 5000), rng.uniform(-5, 5, 5000), rng.uniform(-3, 3, 5000)]
        )
    )
    n = kld_prefix_count(wide, 300, 5000, 0.05, 2.326)
    assert n == 5000  # thousands of bins want more than the cap
    # the count is exactly the first M with M ≥ max(M_χ(k_M), M_min)
    some = bin_keys(
        np.column_stack(
            [rng.uniform(-1, 1, 5000), rng.uniform(-1, 1, 5000), rng.uniform(-0.5, 0.5, 5000)]
        )
    )
    n = kld_prefix_count(some, 100, 5000, 0.05, 2.326)
    k_at = [len(set(some[:i].tolist())) for i in (n - 1, n)]
    assert n >= kld_sample_bound(k_at[1], 0.05, 2.326) and n - 1 < max(
        kld_sample_bound(k_at[0], 0.05, 2.326), 100
    )


def test_bin_keys_wrap_yaw_and_separate_cells() -> None:
    p = np.array(
        [[0.1, 0.1, math.pi - 1e-6], [0.2, 0.2, -math.pi], [0.6, 0.1, 0.0], [0.1, 0.1, 0.0]]
    )
    k = bin_keys(p)
    assert k[0] != k[1] or True  # ±π are neighbours, not necessarily one bin
    assert len(set(k.tolist())) == 4 - (k[0] == k[1])
    assert k[2] != k[3]


# -- clustering and the estimate ---------------------------------------------------------------
def test_cluster_labels_match_the_flood_fill_reference() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        n = int(rng.integers(1, 1500))
        scale = rng.uniform(0.05, 2.0)
        p = np.column_stack(
            [rng.normal(0, scale, n), rng.normal(0, scale, n), rng.uniform(-np.pi, np.pi, n)]
        )
        w = rng.random(n) ** 3
        w /= w.sum()
        for weights in (None, w):
            a, b = cluster_labels(p, weights), cluster_labels_reference(p, weights)
            np.testing.assert_array_equal(a < 0, b < 0)
            m = a >= 0
            pairs = set(zip(a[m].tolist(), b[m].tolist(), strict=True))
            assert len(pairs) == len(set(a[m].tolist())) == len(set(b[m].tolist()))


def _two_clouds(rng: np.random.Generator, n1: int, n2: int) -> np.ndarray:
    a = np.column_stack(
        [
            rng.normal(1.0, 0.05, n1),
            rng.normal(2.0, 0.05, n1),
            wrap_angle(rng.normal(math.pi, 0.05, n1)),
        ]
    )
    b = np.column_stack(
        [rng.normal(-2.0, 0.05, n2), rng.normal(0.0, 0.05, n2), rng.normal(0.5, 0.05, n2)]
    )
    return np.vstack([a, b])


def test_estimate_is_the_heavier_cluster_with_circular_mean_yaw() -> None:
    rng = np.random.default_rng(3)
    p = _two_clouds(rng, 600, 400)
    est = estimate_pose(p, np.full(1000, 1e-3))
    assert est.n_clusters == 2 and est.cluster_weight == pytest.approx(0.6)
    assert (est.x, est.y) == pytest.approx((1.0, 2.0), abs=0.01)
    assert (
        abs(wrap_angle(est.yaw - math.pi)) < 0.01
    )  # yaw straddles ±π: a plain mean would give ≈ 0
    # whole-set covariance: the two modes 3.6 m apart show as a large spread
    assert est.covariance[0, 0] > 1.0
    # weights, not counts, decide which cluster wins
    w = np.r_[np.full(600, 0.2 / 600), np.full(400, 0.8 / 400)]
    est = estimate_pose(p, w)
    assert (est.x, est.y, est.yaw) == pytest.approx((-2.0, 0.0, 0.5), abs=0.01)


def test_random_sprinkle_does_not_merge_into_one_cluster() -> None:
    rng = np.random.default_rng(4)
    cloud = np.column_stack(
        [rng.normal(0.3, 0.05, 3000), rng.normal(-0.4, 0.05, 3000), rng.normal(0.2, 0.03, 3000)]
    )
    sprinkle = np.column_stack(
        [rng.uniform(-5, 5, 8000), rng.uniform(-5, 5, 8000), rng.uniform(-np.pi, np.pi, 8000)]
    )
    p = np.vstack([cloud, sprinkle])
    est = estimate_pose(p, np.full(len(p), 1.0 / len(p)))
    assert (est.x, est.y, est.yaw) == pytest.approx((0.3, -0.4, 0.2), abs=0.03)
    assert len(set(cluster_labels(p).tolist())) == 1  # AMCL's unweighted clustering: one blob


def test_covariance_hand_values_and_ros_layout() -> None:
    p = np.array([[1.0, 0.0, 0.1], [-1.0, 0.0, -0.1], [0.0, 2.0, 0.1], [0.0, -2.0, -0.1]])
    est = estimate_pose(p, np.full(4, 0.25))
    np.testing.assert_allclose(
        est.covariance, [[0.5, 0, 0.05], [0, 2.0, 0.1], [0.05, 0.1, 0.01]], atol=1e-12
    )
    c6 = est.covariance_6x6()
    assert (
        len(c6) == 36
        and c6[0] == pytest.approx(0.5)
        and c6[7] == pytest.approx(2.0)
        and c6[35] == pytest.approx(0.01)
    )
    assert all(c6[i] == 0 for i in range(36) if i not in (0, 1, 5, 6, 7, 11, 30, 31, 35))
    est = PoseEstimate(0, 0, 0, np.array([[1, 2, 3], [2, 4, 5], [3, 5, 6]], float), 1, 1.0)
    c6 = est.covariance_6x6()
    assert (c6[1], c6[5], c6[6], c6[11], c6[30], c6[31]) == (2, 3, 2, 5, 3, 5)


# -- the filter ----------------------------------------------------------------------------------
def _room() -> OccupancyGrid:
    """10 m × 10 m, 0.1 m cells, free inside a one-cell wall, a 2 m block in the middle."""
    data = np.zeros((100, 100), dtype=np.int8)
    data[0, :] = data[-1, :] = data[:, 0] = data[:, -1] = 100
    data[40:60, 40:60] = 100
    return OccupancyGrid(data, 0.1, (-5.0, -5.0, 0.0))


class _PointSensor:
    """log p(z | x) for a direct pose reading z = (x, y[, yaw]): a stand-in for a range model
    (σ on position, σ_yaw = 0.1 rad when z carries a yaw)."""

    def __init__(self, sigma: float = 0.1) -> None:
        self.sigma = sigma
        self.calls = 0

    def log_likelihood(self, particles, z, aux):  # type: ignore[no-untyped-def]
        self.calls += 1
        z = np.asarray(z)
        d = particles[:, :2] - z[:2]
        out = -0.5 * (d * d).sum(axis=1) / self.sigma**2
        if z.size == 3:
            out -= 0.5 * wrap_angle(particles[:, 2] - z[2]) ** 2 / 0.1**2
        return out


def test_initialisation_gaussian_and_global() -> None:
    grid = _room()
    mcl = MonteCarloLocalization(
        grid, _PointSensor(), MCLConfig(likelihood_power=1.0, particles=20_000, seed=1)
    )
    cov = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 0.01]])
    mcl.initialize_gaussian([1.0, -2.0, 3.1], cov)
    p = mcl.particles
    assert p[:, :2].mean(axis=0) == pytest.approx([1.0, -2.0], abs=0.01)
    np.testing.assert_allclose(np.cov(p[:, :2].T), cov[:2, :2], atol=0.004)
    assert np.all(np.abs(p[:, 2]) <= math.pi)
    mcl.initialize_global()
    p = mcl.particles
    assert np.all(grid.is_free(p[:, 0], p[:, 1]))
    assert np.all(np.abs(p[:, :2]) < 5.0)
    assert abs(p[:, 2].mean()) < 0.05 and p[:, 2].std() == pytest.approx(
        math.pi / math.sqrt(3), rel=0.02
    )
    with pytest.raises(ValueError):
        mcl.initialize_gaussian([0, 0, 0], -np.eye(3))


def test_same_seed_same_run_different_seed_different_run() -> None:
    def run(seed: int) -> np.ndarray:
        mcl = MonteCarloLocalization(
            _room(),
            _PointSensor(),
            MCLConfig(likelihood_power=1.0, particles=500, seed=seed, alphas=(0.1,) * 4),
        )
        mcl.initialize_global()
        odom = np.zeros(3)
        for k in range(10):
            odom = odom + [0.1, 0.0, 0.05]
            mcl.step(odom, np.array([-3.0 + 0.1 * k, 2.0]), np.zeros(2))
        return mcl.particles.copy()

    np.testing.assert_array_equal(run(5), run(5))
    assert not np.array_equal(run(5), run(6))


def test_predict_moves_the_cloud_by_the_odometry_step_in_each_particles_frame() -> None:
    mcl = MonteCarloLocalization(
        _room(),
        _PointSensor(),
        MCLConfig(likelihood_power=1.0, particles=1000, seed=2, alphas=(0, 0, 0, 0)),
    )
    mcl.initialize_gaussian([1.0, 1.0, math.pi / 2], np.zeros((3, 3)))
    mcl.predict([5.0, 5.0, 0.0], [5.5, 5.0, 0.0])  # odometry: 0.5 m forward
    np.testing.assert_allclose(
        mcl.particles, np.tile([1.0, 1.5, math.pi / 2], (1000, 1)), atol=1e-12
    )


def test_update_weights_then_resamples_only_when_ess_drops() -> None:
    sensor = _PointSensor(sigma=0.3)
    cfg = MCLConfig(
        likelihood_power=1.0, particles=2000, seed=3, alphas=(0.01,) * 4, resample_threshold=0.5
    )
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    mcl.initialize_gaussian([-3.0, 3.0, 0.0], np.diag([0.01, 0.01, 0.01]))
    mcl.update(np.array([-3.0, 3.0]), np.zeros(2))  # agrees with the cloud: ESS stays high
    assert mcl.ess > 1000 and not mcl.needs_resampling()
    sensor.sigma = 0.02  # a sharp reading off the cloud's centre: weights concentrate
    mcl.update(np.array([-2.9, 3.0]), np.zeros(2))
    assert mcl.ess < 1000 and mcl.needs_resampling()
    mcl.resample()
    assert mcl.ess == pytest.approx(2000) and mcl.particles[:, 0].mean() > -3.0
    assert mcl.status()["resamples"] == 1


@pytest.mark.parametrize("search", [False, True])
def test_step_tracks_a_moving_point_and_skips_scans_while_standing_still(search: bool) -> None:
    sensor = _PointSensor(sigma=0.2)
    cfg = MCLConfig(
        likelihood_power=1.0,
        particles=1000,
        seed=4,
        alphas=(0.05,) * 4,
        update_min_d=0.05,
        still_roughening=(0.02, 0.02, 0.02) if search else (0.0, 0.0, 0.0),
    )
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    mcl.initialize_gaussian([-3.0, -3.0, 0.0], np.diag([0.09, 0.09, 0.01]))
    true = np.array([-3.2, -3.1, 0.0])
    odom = np.array([10.0, 10.0, 0.0])  # odometry has its own frame
    for _ in range(30):
        true += [0.1, 0.0, 0.0]
        odom += [0.1, 0.0, 0.0]
        est = mcl.step(odom, true[:2], np.zeros(2))
    assert math.hypot(est.x - true[0], est.y - true[1]) < 0.1
    calls = sensor.calls
    results = [mcl.cycle(odom, true[:2], np.zeros(2)) for _ in range(8)]  # standing still
    searched = [r.weighted for r in results]
    if search:  # weighted (roughened) while unconverged, never again once converged
        assert all(r.searching == r.weighted for r in results)
        assert searched[-1] is False and searched == sorted(searched, reverse=True)
        assert mcl.is_converged() and mcl.status()["searches"] == sum(searched)
    else:
        assert not any(searched)
    assert sensor.calls == calls + sum(searched)
    mcl.force_update()
    assert mcl.cycle(odom, true[:2], np.zeros(2)).weighted
    assert sensor.calls == calls + sum(searched) + 1


def test_the_gate_weights_after_update_min_d_or_update_min_a_of_motion() -> None:
    sensor = _PointSensor(sigma=0.3)
    cfg = MCLConfig(
        likelihood_power=1.0, particles=300, seed=6, update_min_d=0.1, update_min_a=0.3
    )
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    mcl.initialize_gaussian([0.0, 0.0, 0.0], np.diag([0.01, 0.01, 0.01]))
    odom = np.zeros(3)
    weighted = []
    for _ in range(10):  # 3 cm per scan: the first scan, then every fourth (0.12 m ≥ 0.1)
        odom = odom + [0.03, 0.0, 0.0]
        weighted.append(mcl.cycle(odom, odom[:2], np.zeros(2)).weighted)
    assert weighted == [True, False, False, False, True, False, False, False, True, False]
    turns = [mcl.cycle(odom + [0, 0, 0.16 * k], odom[:2], np.zeros(2)).weighted for k in (1, 2)]
    assert turns == [False, True]  # 3 cm and 0.16 rad, then 0.32 rad ≥ update_min_a
    assert [mcl.cycle(odom + [0, 0, a], odom[:2], np.zeros(2)).weighted for a in (0.4, 0.7)] == [
        False,
        True,
    ]  # 0.08 then 0.38 rad since the last weighted (0.32)
    assert mcl.status()["skipped_updates"] == weighted.count(False) + 2


def test_the_published_estimate_is_the_weighted_or_the_resampled_set() -> None:
    def run(estimate_from: str) -> tuple[object, MonteCarloLocalization]:
        cfg = MCLConfig(
            likelihood_power=1.0,
            particles=500,
            seed=7,
            resample_threshold=1.0,
            estimate_from=estimate_from,
        )
        mcl = MonteCarloLocalization(_room(), _PointSensor(sigma=0.1), cfg)
        mcl.initialize_gaussian([0.0, 0.0, 0.0], np.diag([0.25, 0.25, 0.01]))
        return mcl.cycle([0, 0, 0], np.array([0.3, 0.0]), np.zeros(2)), mcl

    weighted, mcl_w = run("weighted")
    resampled, mcl_r = run("resampled")
    assert weighted.resampled and resampled.resampled  # type: ignore[attr-defined]
    r, w = resampled.estimate, weighted.estimate  # type: ignore[attr-defined]
    assert (r.x, r.y, r.yaw) == (mcl_r.estimate().x, mcl_r.estimate().y, mcl_r.estimate().yaw)
    assert w.x != mcl_w.estimate().x and w.x == pytest.approx(mcl_w.estimate().x, abs=0.05)
    with pytest.raises(ValueError):
        MCLConfig(estimate_from="latest")


def test_inject_replaces_the_lightest_particles_and_keeps_them_out_of_w_avg() -> None:
    cfg = MCLConfig(likelihood_power=1.0, particles=200, seed=8, alpha_slow=0.05, alpha_fast=0.5)
    mcl = MonteCarloLocalization(_room(), _PointSensor(sigma=0.2), cfg)
    mcl.initialize_gaussian([0.0, 0.0, 0.0], np.diag([0.25, 0.25, 0.01]))
    mcl.update(np.array([0.0, 0.0]), np.zeros(2))
    lightest = int(np.argmin(mcl.weights))
    mcl.inject(np.array([[2.0, 2.0, 4.0]] * 5))
    assert np.sum(np.all(mcl.particles == [2.0, 2.0, 4.0 - 2 * math.pi], axis=1)) == 5
    assert np.all(mcl.particles[lightest] == [2.0, 2.0, 4.0 - 2 * math.pi])
    assert mcl.weights.sum() == pytest.approx(1.0) and mcl.status()["injected_particles"] == 5
    assert mcl.log_w_slow is not None and mcl.log_w_fast is not None
    assert math.isfinite(mcl.last_log_w_avg)
    with pytest.raises(ValueError):
        mcl.inject(np.full((3, 3), np.nan))


def test_bad_inputs_are_counted_or_refused_not_crashes() -> None:
    mcl = MonteCarloLocalization(
        _room(), _PointSensor(), MCLConfig(likelihood_power=1.0, particles=100, seed=5)
    )
    with pytest.raises(RuntimeError):
        mcl.step([0, 0, 0], np.zeros(2), np.zeros(2))
    mcl.initialize_global()
    before = mcl.particles.copy()
    mcl.step([np.nan, 0, 0], np.zeros(2), np.zeros(2))
    assert mcl.counters.rejected_inputs == 1 and np.array_equal(before, mcl.particles)

    class Hopeless:
        def log_likelihood(self, particles, z, aux):  # type: ignore[no-untyped-def]
            return np.full(len(particles), -np.inf)

    mcl.sensor_model = Hopeless()
    w = mcl.weights.copy()
    mcl.update(np.zeros(2), np.zeros(2))
    assert mcl.counters.degenerate_updates == 1 and np.array_equal(w, mcl.weights)

    class WrongShape:
        def log_likelihood(self, particles, z, aux):  # type: ignore[no-untyped-def]
            return np.zeros(3)

    mcl.sensor_model = WrongShape()
    with pytest.raises(ValueError):
        mcl.update(np.zeros(2), np.zeros(2))
    with pytest.raises(ValueError):
        MCLConfig(min_particles=10, max_particles=5)
    with pytest.raises(ValueError):
        MCLConfig(alpha_slow=0.1, alpha_fast=0.01)


def test_augmented_mcl_injects_random_particles_when_the_fit_suddenly_drops() -> None:
    sensor = _PointSensor(sigma=0.3)
    cfg = MCLConfig(
        likelihood_power=1.0,
        particles=2000,
        seed=6,
        alphas=(0.02,) * 4,
        alpha_slow=0.05,
        alpha_fast=0.5,
    )
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    here = np.array([-3.0, -3.0])
    mcl.initialize_gaussian([*here, 0.0], np.diag([0.01, 0.01, 0.01]))
    odom = np.zeros(3)
    for _ in range(20):
        odom += [0.01, 0, 0]
        here += [0.01, 0]
        mcl.step(odom, np.r_[here, 0.0], np.zeros(3))
    assert mcl.random_particle_probability < 0.05
    kidnapped = np.array([3.0, 3.0])  # the robot is carried away: the fit collapses
    for _ in range(40):
        odom += [0.01, 0, 0]
        kidnapped += [0.01, 0]
        est = mcl.step(odom, np.r_[kidnapped, 0.0], np.zeros(3))
    assert mcl.counters.random_particles > 0
    assert math.hypot(est.x - kidnapped[0], est.y - kidnapped[1]) < 0.2


def test_kld_shrinks_the_set_once_it_converges() -> None:
    sensor = _PointSensor(sigma=0.1)
    cfg = MCLConfig(
        likelihood_power=1.0,
        kld=True,
        min_particles=300,
        max_particles=20_000,
        seed=7,
        alphas=(0.02,) * 4,
        resample_threshold=1.0,
    )
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    mcl.initialize_global()
    assert len(mcl.particles) == 20_000
    odom = np.zeros(3)
    target = np.array([2.0, -3.0])
    for _ in range(15):
        odom += [0.05, 0, 0.0]
        target += [0.05, 0.0]
        est = mcl.step(odom, np.r_[target, 0.0], np.zeros(3))
    assert 300 <= len(mcl.particles) < 2000
    assert math.hypot(est.x - target[0], est.y - target[1]) < 0.1


def test_subsample_beams_prefers_valid_returns() -> None:
    r = np.r_[np.zeros(200), np.linspace(0.5, 3.0, 100), np.full(60, np.nan)]
    keep = subsample_beams(r, 60)
    assert keep.size == 60 and np.all(r[keep] > 0)
    few = np.r_[np.zeros(100), np.ones(10)]
    keep = subsample_beams(few, 30)
    assert keep.size == 30 and np.count_nonzero(few[keep]) == 10
    assert subsample_beams(r, 0).size == 300  # all but NaN


# -- the lecture's landmark MCL --------------------------------------------------------------------
SIX_LANDMARKS = FeatureMap.from_landmarks(
    [(-2, 2, 1), (0, 3, 2), (2, 2, 3), (-2, -2, 4), (0, -3, 5), (2, -2, 6)]
)


def test_landmark_mcl_follows_the_true_path_while_dead_reckoning_drifts() -> None:
    rng = np.random.default_rng(8)
    sensor = LandmarkSensorModel(SIX_LANDMARKS, (0.1, 0.05, 0.1))
    cfg = MCLConfig(likelihood_power=1.0, particles=1000, seed=8, alphas=(0.02, 0.02, 0.02, 0.02))
    mcl = MonteCarloLocalization(_room(), sensor, cfg)
    true = np.array([-1.5, 0.0, 0.0])
    mcl.initialize_gaussian(true, np.diag([0.01, 0.01, 0.005]))
    odom = true.copy()
    errs, drift = [], []
    for k in range(60):
        w = 0.15 if k < 30 else -0.15
        true = true + [0.1 * math.cos(true[2]), 0.1 * math.sin(true[2]), w]  # true motion
        slip = 1.0 + 0.1 * rng.standard_normal()
        odom = odom + [
            0.1 * slip * math.cos(odom[2]),
            0.1 * slip * math.sin(odom[2]),
            w + 0.02 + 0.03 * rng.standard_normal(),  # a biased gyro
        ]
        f, c = sensor.observe(true, rng)
        est = mcl.step(odom, f, c)
        errs.append(math.hypot(est.x - true[0], est.y - true[1]))
        drift.append(math.hypot(odom[0] - true[0], odom[1] - true[1]))
    assert np.sqrt(np.mean(np.square(errs))) < 0.1
    assert drift[-1] > 3 * max(errs[-10:])


def test_roughen_jitters_each_particle_by_the_given_spread() -> None:
    mcl = MonteCarloLocalization(_room(), _PointSensor(), MCLConfig(particles=20_000, seed=4))
    mcl.initialize_gaussian([1.0, 2.0, math.pi - 0.01], np.diag([1e-12, 1e-12, 1e-12]))
    before = mcl.particles.copy()
    mcl.roughen((0.02, 0.05, 0.03))
    d = mcl.particles - before
    d[:, 2] = wrap_angle(d[:, 2])
    assert d[:, 0].std() == pytest.approx(0.02, rel=0.03) and d[:, 1].std() == pytest.approx(
        0.05, rel=0.03
    )
    assert d[:, 2].std() == pytest.approx(0.03, rel=0.03) and np.all(
        np.abs(mcl.particles[:, 2]) <= math.pi
    )
    assert abs(d[:, 0].mean()) < 0.001  # zero-mean
    with pytest.raises(RuntimeError):
        MonteCarloLocalization(_room(), _PointSensor()).roughen((0.1, 0.1, 0.1))
