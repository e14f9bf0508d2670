"""estimator.sensors: beam model, likelihood field, landmarks, EM — hand values and loop references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from estimator.maps import FeatureMap, OccupancyGrid
from estimator.raycast import make_ray_caster
from estimator.sensors import (
    BeamModel,
    BeamModelParams,
    LikelihoodFieldModel,
    beam_component_densities,
    beam_range_finder_model,
    beam_range_finder_model_reference,
    landmark_log_likelihood,
    landmark_model_known_correspondence,
    learn_intrinsic_parameters,
    likelihood_field_range_finder_model_reference,
    normal_cdf,
    preprocess_ranges,
    sample_beam_range_finder_model,
    select_beams,
    sensor_poses,
)

P = BeamModelParams(
    z_hit=0.8, z_short=0.1, z_max=0.05, z_rand=0.05, sigma_hit=0.2, lambda_short=1.0, max_range=3.5
)


@pytest.fixture(scope="module")
def room() -> OccupancyGrid:
    """A 4 m × 3 m walled room of 5 cm cells with a 0.4 m box inside, origin (−2, −1.5)."""
    data = np.zeros((60, 80), dtype=np.int8)
    data[[0, -1], :] = 100
    data[:, [0, -1]] = 100
    data[35:43, 50:58] = 100
    return OccupancyGrid(data, 0.05, (-2.0, -1.5, 0.0))


@pytest.fixture(scope="module")
def caster(room: OccupancyGrid, tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    # whole cells, 256 bins: a quick table (the LUT's own accuracy is tests/test_raycast.py's)
    cache = tmp_path_factory.mktemp("lut")
    return make_ray_caster(
        room, P.max_range, "lut", subdivisions=1, theta_bins=256, cache_dir=cache
    )


# ------------------------------------------------------------------------------ beam model


def test_params_are_validated() -> None:
    with pytest.raises(ValueError, match="must be 1"):
        BeamModelParams(z_hit=0.9, z_short=0.1, z_max=0.1, z_rand=0.1)
    with pytest.raises(ValueError, match="≥ 0"):
        BeamModelParams(z_hit=1.1, z_short=-0.1, z_max=0.0, z_rand=0.0)
    with pytest.raises(ValueError, match="sigma_hit"):
        BeamModelParams(sigma_hit=0.0)
    with pytest.raises(ValueError, match="max_range"):
        BeamModelParams(max_range=math.inf)


def test_normal_cdf_against_math_erf() -> None:
    x = np.linspace(-9, 9, 2001)
    want = np.array([0.5 * (1 + math.erf(v / math.sqrt(2))) for v in x])
    np.testing.assert_allclose(normal_cdf(x), want, atol=2e-7)


def test_beam_densities_hand_derived() -> None:
    # z = 1.0 m, z* = 1.5 m, σ = 0.2, λ = 1, z_max = 3.5 (eq. 6.4–6.11 evaluated by hand):
    # N(1; 1.5, 0.04) = e^{−3.125}/(0.2√(2π)) = 0.087642; its mass on [0, 3.5] is 1 − 3e-14.
    # p_short = e^{−1}/(1 − e^{−1.5}) = 0.473540; p_rand = 1/3.5; p_max = 0.
    hit = math.exp(-3.125) / (0.2 * math.sqrt(2 * math.pi))
    short = math.exp(-1.0) / (1 - math.exp(-1.5))
    assert (hit, short) == pytest.approx((0.087642, 0.473540), abs=1e-6)
    p_hit, p_short, p_max, p_rand = (float(v) for v in beam_component_densities(1.0, 1.5, P))
    assert p_hit == pytest.approx(hit, rel=1e-6)
    assert p_short == pytest.approx(short, rel=1e-9)
    assert p_max == 0.0 and p_rand == pytest.approx(1 / 3.5)
    q = 0.8 * hit + 0.1 * short + 0.05 / 3.5
    assert float(beam_range_finder_model([1.0], [[1.5]], P)[0]) == pytest.approx(
        math.log(q), rel=1e-6
    )
    # z* = 0.1 m: a third of the Gaussian lies below 0, so η = 1/(1 − Φ(−0.5)) = 1/0.691462
    p_hit0 = float(beam_component_densities(0.1, 0.1, P)[0])
    assert p_hit0 == pytest.approx(1 / (0.2 * math.sqrt(2 * math.pi)) / 0.691462, rel=1e-5)
    # beyond z*: no short reading; at z_max: the point mass and no p_rand
    assert float(beam_component_densities(2.0, 1.5, P)[1]) == 0.0
    _, _, p_max, p_rand = beam_component_densities(3.5, 1.5, P)
    assert (float(p_max), float(p_rand)) == (1.0, 0.0)


@pytest.mark.parametrize("z_star", [0.05, 0.7, 2.0, 3.4, 3.5])
def test_mixture_integrates_to_one_over_the_range_plus_the_point_mass(z_star: float) -> None:
    def part(a: float, b: float) -> float:
        z = np.linspace(a, b, 200_001)
        ph, ps, _, pr = beam_component_densities(z, z_star, P)
        dens = P.z_hit * ph + P.z_short * ps + P.z_rand * pr
        return float(np.sum((dens[1:] + dens[:-1]) / 2 * np.diff(z)))

    # p_short is 0 beyond z*: integrate either side of that edge (the point mass has weight z_max)
    total = part(0.0, z_star) + part(z_star + 1e-12, P.max_range - 1e-12) + P.z_max
    assert total == pytest.approx(1.0, abs=1e-5)


def test_fast_beam_model_agrees_with_the_loop() -> None:
    rng = np.random.default_rng(11)
    z = rng.uniform(0, 3.6, 40)
    z[[2, 9]] = np.nan
    z[[4, 5]] = 3.5
    z[6] = 0.0
    z_star = rng.uniform(0, 3.5, (25, 40))
    z_star[:, 7] = 0.0
    z_star[3] = 3.5
    z_star[:, 8] = 5.0  # beyond z_max: clipped, as a ray cast would be
    params = BeamModelParams(
        z_hit=0.6, z_short=0.2, z_max=0.1, z_rand=0.1, sigma_hit=0.15, lambda_short=0.8
    )
    fast = beam_range_finder_model(z, z_star, params)
    loop = beam_range_finder_model_reference(z, z_star, params)
    np.testing.assert_allclose(fast, loop, rtol=1e-6)


def test_nan_beams_are_skipped_and_readings_beyond_range_are_max() -> None:
    z_star = np.array([[1.0, 2.0, 3.0]])
    with_nan = beam_range_finder_model([1.1, np.nan, 2.9], z_star, P)
    without = beam_range_finder_model([1.1, 2.9], z_star[:, [0, 2]], P)
    np.testing.assert_allclose(with_nan, without)
    np.testing.assert_allclose(
        beam_range_finder_model([9.0], [[1.0]], P), beam_range_finder_model([3.5], [[1.0]], P)
    )


def test_preprocess_and_select_beams() -> None:
    z = preprocess_ranges([0.0, 0.05, 1.0, 3.5, 7.0, np.inf, np.nan, -1.0], 3.5, range_min=0.12)
    np.testing.assert_array_equal(z, [3.5, 3.5, 1.0, 3.5, 3.5, 3.5, np.nan, 3.5])
    ranges = np.full(360, 1.0)
    ranges[::2] = np.nan  # half the beams carry no data
    ranges[1:40] = np.nan
    idx = select_beams(ranges, 60)
    assert idx.size == 60 and not np.isnan(ranges[idx]).any()
    assert np.all(np.diff(idx) > 0) and idx[0] == 41 and idx[-1] == 359
    assert select_beams(np.array([1.0, np.nan, 2.0]), None).tolist() == [0, 2]


def _scan(
    model: BeamModel, pose: np.ndarray, rng: np.random.Generator, n: int = 360
) -> tuple[np.ndarray, np.ndarray]:
    angles = np.arange(n) * (2 * math.pi / n)
    z_star = make_ray_caster(model.grid, P.max_range, "march").cast_poses(
        sensor_poses(pose[None], model.laser_pose), angles
    )
    ranges = sample_beam_range_finder_model(z_star[0], model.params, rng)
    return np.where(ranges >= P.max_range, 0.0, ranges), angles  # the LDS reports no return as 0


def test_beam_model_handles_lds_zeros_nan_and_subsampling(room: OccupancyGrid, caster) -> None:  # type: ignore[no-untyped-def]
    model = BeamModel(room, P, caster, max_beams=None, table_step=None)
    rng = np.random.default_rng(12)
    particles = np.array([[0.0, 0.0, 0.0], [0.5, -0.3, 1.0], [-1.2, 0.8, -2.0]])
    ranges = np.array([0.0, 1.0, np.nan, 2.5, 0.0])
    angles = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    got = model.log_likelihood(particles, ranges, angles)
    keep = [0, 1, 3, 4]
    z_star = caster.cast_poses(particles, angles[keep])
    want = beam_range_finder_model(
        np.array([3.5, 1.0, 2.5, 3.5]), z_star, P
    )  # 0 → z_max, NaN dropped
    np.testing.assert_allclose(got, want)
    ranges, angles = _scan(model, particles[0], rng)
    sub = BeamModel(room, P, caster, max_beams=30, table_step=None)
    z, a = sub.select(ranges, angles)
    assert z.size == 30 and np.all(z > 0)
    with pytest.raises(ValueError, match="angles"):
        model.log_likelihood(particles, ranges, angles[:-1])
    assert np.all(model.log_likelihood(particles, np.full(5, np.nan), np.zeros(5)) == 0)


def test_mounting_pose_is_applied(room: OccupancyGrid, caster) -> None:  # type: ignore[no-untyped-def]
    laser = (-0.032, 0.01, 0.2)
    mounted = BeamModel(room, P, caster, laser, table_step=None)
    centred = BeamModel(room, P, caster, table_step=None)
    rng = np.random.default_rng(13)
    particles = np.column_stack(
        [rng.uniform(-1.5, 1.5, 20), rng.uniform(-1, 1, 20), rng.uniform(-3, 3, 20)]
    )
    ranges, angles = _scan(mounted, particles[0], rng)
    shifted = sensor_poses(particles, laser)
    np.testing.assert_allclose(
        mounted.log_likelihood(particles, ranges, angles),
        centred.log_likelihood(shifted, ranges, angles),
    )
    x, y, th = particles[0]
    np.testing.assert_allclose(
        shifted[0],
        [
            x - 0.032 * math.cos(th) - 0.01 * math.sin(th),
            y - 0.032 * math.sin(th) + 0.01 * math.cos(th),
            th + 0.2,
        ],
    )


def test_fast_table_agrees_with_exact_evaluation(room: OccupancyGrid, caster) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(14)
    fast = BeamModel(room, P, caster)
    exact = BeamModel(room, P, caster, table_step=None)
    particles = np.column_stack(
        [rng.uniform(-1.8, 1.8, 300), rng.uniform(-1.3, 1.3, 300), rng.uniform(-3, 3, 300)]
    )
    ranges, angles = _scan(fast, np.array([0.2, 0.1, 0.3]), rng)
    diff = np.abs(
        fast.log_likelihood(particles, ranges, angles)
        - exact.log_likelihood(particles, ranges, angles)
    )
    assert diff.max() < 0.02 * 60  # 5 mm quantisation of z and z*, 60 beams


def test_true_pose_scores_best(room: OccupancyGrid, caster) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(15)
    model = BeamModel(room, P, caster, (-0.032, 0.0, 0.0))
    truth = np.array([-0.6, 0.2, 0.4])
    ranges, angles = _scan(model, truth, rng)
    offsets = [(0, 0, 0), (0.1, 0, 0), (0, -0.1, 0), (0, 0, 0.09), (0.05, 0.05, -0.05)]
    ll = model.log_likelihood(truth + np.array(offsets), ranges, angles)
    assert np.argmax(ll) == 0 and np.all(ll[1:] < ll[0] - 1)


def test_caster_range_must_match_the_model(room: OccupancyGrid) -> None:
    with pytest.raises(ValueError, match="max_range"):
        BeamModel(room, P, make_ray_caster(room, 2.0, "march"))


def test_sampler_follows_the_mixture_density() -> None:
    rng = np.random.default_rng(16)
    z_star = 2.0
    z = sample_beam_range_finder_model(np.full(200_000, z_star), P, rng)
    assert np.all((z >= 0) & (z <= P.max_range))
    assert np.mean(z == P.max_range) == pytest.approx(P.z_max, abs=0.003)
    edges = np.linspace(0, P.max_range, 36)
    counts, _ = np.histogram(z[z < P.max_range], bins=edges)
    fine = np.linspace(0, P.max_range - 1e-9, 350_001)
    ph, ps, _, pr = beam_component_densities(fine, z_star, P)
    dens = P.z_hit * ph + P.z_short * ps + P.z_rand * pr
    cdf = np.concatenate([[0], np.cumsum((dens[1:] + dens[:-1]) / 2 * np.diff(fine))])
    expected = np.diff(np.interp(edges, fine, cdf)) * z.size
    chi2 = float(np.sum((counts - expected) ** 2 / expected))
    assert chi2 < stats.chi2.ppf(0.999, len(counts) - 1)


# ------------------------------------------------------------------------ likelihood field


def test_likelihood_field_matches_the_loop(room: OccupancyGrid) -> None:
    rng = np.random.default_rng(17)
    laser = (-0.032, 0.0, 0.1)
    lf = LikelihoodFieldModel(room, P, laser, max_beams=None, max_dist=0.5)
    particles = np.column_stack(
        [rng.uniform(-2.5, 2.5, 12), rng.uniform(-2, 2, 12), rng.uniform(-3, 3, 12)]
    )
    angles = np.linspace(-math.pi, math.pi, 25, endpoint=False)
    ranges = rng.uniform(0.1, 3.4, 25)
    ranges[[3, 4]] = [0.0, 3.5]  # no return and max range: both dropped
    ranges[5] = np.nan
    got = lf.log_likelihood(particles, ranges, angles)
    want = likelihood_field_range_finder_model_reference(
        preprocess_ranges(ranges, P.max_range), particles, angles, room, P, laser, max_dist=0.5
    )
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # a scan of nothing but no-returns carries no information
    assert np.all(lf.log_likelihood(particles, np.zeros(25), angles) == 0)


def test_likelihood_field_values(room: OccupancyGrid) -> None:
    lf = LikelihoodFieldModel(room, P, max_dist=2.0)
    # an end point on the wall: dist 0 → log(z_hit·N(0; 0, σ²) + z_rand/z_max)
    at_wall = lf.log_likelihood(np.array([[0.0, 0.0, 0.0]]), [1.975], [0.0])[0]
    assert at_wall == pytest.approx(math.log(0.8 / (0.2 * math.sqrt(2 * math.pi)) + 0.05 / 3.5))
    # off the map: dist = max_dist
    off = lf.log_likelihood(np.array([[0.0, 0.0, 0.0]]), [3.0], [0.0])[0]
    assert off == pytest.approx(math.log(0.8 * stats.norm.pdf(2.0, scale=0.2) + 0.05 / 3.5))


# ------------------------------------------------------------------------------- landmarks


def test_landmark_model_hand_derived() -> None:
    fm = FeatureMap.from_landmarks([(3.0, 4.0, 1.0), (-1.0, 0.0, 2.0)])
    sig = (0.1, 0.05, 0.5)
    # from (0, 0, 0): landmark 0 at r = 5, φ = atan2(4, 3); a perfect feature scores the peak
    peak = 1 / ((2 * math.pi) ** 1.5 * 0.1 * 0.05 * 0.5)
    q = landmark_model_known_correspondence(
        (5.0, math.atan2(4, 3), 1.0), 0, (0.0, 0.0, 0.0), fm, sig
    )
    assert float(q) == pytest.approx(peak)
    # errors of one σ in each of r, φ, s multiply by e^{−1/2} each
    q1 = landmark_model_known_correspondence(
        (5.1, math.atan2(4, 3) + 0.05, 1.5), 0, (0.0, 0.0, 0.0), fm, sig
    )
    assert float(q1) == pytest.approx(peak * math.exp(-1.5))
    # bearing wraps: landmark 1 straight behind a robot facing +x is at φ = ±π
    qa = landmark_model_known_correspondence(
        (1.0, math.pi - 1e-9, 2.0), 1, (0.0, 0.0, 0.0), fm, sig
    )
    qb = landmark_model_known_correspondence(
        (1.0, -math.pi + 1e-9, 2.0), 1, (0.0, 0.0, 0.0), fm, sig
    )
    assert float(qa) == pytest.approx(peak, rel=1e-6) and float(qb) == pytest.approx(peak, rel=1e-6)
    # c = N (the book's N + 1): no landmark, a factor of 1
    assert (
        float(landmark_model_known_correspondence((1.0, 0.0, 0.0), 2, (0.0, 0.0, 0.0), fm, sig))
        == 1.0
    )


def test_landmark_log_likelihood_is_the_log_of_the_product() -> None:
    rng = np.random.default_rng(18)
    fm = FeatureMap.from_landmarks([(rng.uniform(-5, 5), rng.uniform(-5, 5), k) for k in range(6)])
    particles = np.column_stack(
        [rng.uniform(-2, 2, 50), rng.uniform(-2, 2, 50), rng.uniform(-3, 3, 50)]
    )
    features = np.column_stack([rng.uniform(0, 6, 4), rng.uniform(-3, 3, 4), [0, 2, 5, 9]])
    c = np.array([0, 2, 5, 6])  # the last one names no landmark
    sig = (0.3, 0.1, 0.4)
    got = landmark_log_likelihood(features, c, particles, fm, sig)
    want = sum(
        np.log(landmark_model_known_correspondence(f, int(ci), particles, fm, sig))
        for f, ci in zip(features, c, strict=True)
    )
    np.testing.assert_allclose(got, want, rtol=1e-9)


# -------------------------------------------------------------------------------------- EM


def test_learn_intrinsic_parameters_recovers_a_known_mixture() -> None:
    rng = np.random.default_rng(19)
    truth = BeamModelParams(
        z_hit=0.7, z_short=0.15, z_max=0.05, z_rand=0.1, sigma_hit=0.08, lambda_short=2.0
    )
    z_star = rng.uniform(2.0, 3.3, 100_000)
    z = sample_beam_range_finder_model(z_star, truth, rng)
    start = BeamModelParams(
        z_hit=0.25, z_short=0.25, z_max=0.25, z_rand=0.25, sigma_hit=0.3, lambda_short=0.5
    )
    fit = learn_intrinsic_parameters(z, z_star, start, iterations=500)
    for name in ("z_hit", "z_short", "z_max", "z_rand"):
        assert getattr(fit, name) == pytest.approx(getattr(truth, name), abs=0.01), name
    assert fit.sigma_hit == pytest.approx(truth.sigma_hit, rel=0.05)
    assert fit.lambda_short == pytest.approx(truth.lambda_short, rel=0.1)
    assert fit.max_range == truth.max_range
    book = learn_intrinsic_parameters(z, z_star, start, iterations=50, book_form=True)
    assert abs(sum((book.z_hit, book.z_short, book.z_max, book.z_rand)) - 1) < 1e-9


def test_learn_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        learn_intrinsic_parameters([1.0, 2.0], [1.0])
    with pytest.raises(ValueError):
        learn_intrinsic_parameters([np.nan], [1.0])


def test_many_particles_are_scored_in_blocks_with_the_same_result(
    room: OccupancyGrid, caster
) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(20)
    m = 5000  # more than one block of 2^17 rays at 60 beams
    particles = np.column_stack(
        [rng.uniform(-1.9, 1.9, m), rng.uniform(-1.4, 1.4, m), rng.uniform(-3, 3, m)]
    )
    ranges, angles = _scan(BeamModel(room, P, caster), np.array([0.3, -0.2, 1.0]), rng)
    for model in (BeamModel(room, P, caster, table_step=None), LikelihoodFieldModel(room, P)):
        got = model.log_likelihood(particles, ranges, angles)
        parts = np.concatenate(
            [model.log_likelihood(particles[i : i + 7], ranges, angles) for i in range(0, m, 7)]
        )
        np.testing.assert_allclose(got, parts, rtol=1e-12)
    model = BeamModel(room, P, caster, table_step=None)
    z, a = model.select(ranges, angles)
    np.testing.assert_allclose(
        model.log_likelihood(particles, ranges, angles),
        beam_range_finder_model(z, caster.cast_poses(particles, a), P),
        rtol=1e-12,
    )


def test_non_finite_particles_get_a_finite_score(room: OccupancyGrid, caster) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(21)
    particles = np.array(
        [[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.0, np.inf, 1.0], [0.1, 0.2, np.nan]]
    )
    ranges, angles = _scan(BeamModel(room, P, caster), particles[0], rng)
    for model in (BeamModel(room, P, caster), LikelihoodFieldModel(room, P)):
        ll = model.log_likelihood(particles, ranges, angles)
        assert np.all(np.isfinite(ll)) and np.all(ll[1:] < ll[0])
    assert np.all(caster.cast([np.nan, 0.0], [0.0, np.inf], [0.0, 0.0]) == 0.0)
