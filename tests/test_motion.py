"""Motion models: hand-derived values, fast kernels vs loop references, samplers vs densities."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from scipy import stats

from estimator.motion import (
    action_noise_scales,
    angle_diff,
    diff_drive_model,
    free_space_prior,
    log_motion_model_odometry,
    log_motion_model_velocity,
    log_prob,
    motion_model_odometry,
    motion_model_odometry_reference,
    motion_model_velocity,
    motion_model_with_map,
    odometry_deltas,
    prob,
    sample,
    sample_diff_drive,
    sample_diff_drive_reference,
    sample_diff_drive_tr_rot,
    sample_motion_model_odometry,
    sample_motion_model_odometry_reference,
    sample_motion_model_velocity,
    sample_motion_model_velocity_reference,
    sample_motion_model_with_map,
    sample_normal_book,
    sample_simple_car_v1,
    sample_simple_car_v2,
    sample_simple_car_v3,
    simple_car_v1,
    simple_car_v2,
    simple_car_v3,
    tr_rot_to_wheels,
    velocity_from_poses,
    wheels_to_tr_rot,
    wrap_angle,
)

KS_P_MIN = 1e-3  # fixed seeds: a correct sampler passes with a wide margin


def _ks_normal(residual: np.ndarray, std: float) -> float:
    return float(stats.kstest(residual / std, "norm").pvalue)


def _random_particles(rng: np.random.Generator, m: int) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(-5, 5, m), rng.uniform(-5, 5, m), rng.uniform(-np.pi, np.pi, m)]
    )


# -- noise primitives ------------------------------------------------------------------------
def test_prob_is_the_zero_mean_normal_density() -> None:
    assert prob(0.0, 1.0) == pytest.approx(1 / math.sqrt(2 * math.pi))
    assert prob(1.0, 4.0) == pytest.approx(math.exp(-1 / 8) / math.sqrt(8 * math.pi))
    assert log_prob(0.0, 0.0) == 0.0 and log_prob(0.1, 0.0) == -np.inf  # point mass


def test_sample_and_book_sampler_have_the_requested_variance() -> None:
    rng = np.random.default_rng(1)
    b2 = np.full(200_000, 0.25)
    for draw in (sample(b2, rng), sample_normal_book(b2, rng)):
        assert abs(draw.mean()) < 0.005
        assert draw.var() == pytest.approx(0.25, rel=0.02)


def test_wrap_angle_range() -> None:
    a = wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi, 0.5]))
    assert np.all(a >= -np.pi) and np.all(a < np.pi)
    assert angle_diff(0.1, 2 * np.pi - 0.1) == pytest.approx(0.2)


# -- odometry model --------------------------------------------------------------------------
def test_odometry_deltas_hand_values() -> None:
    r1, t, r2 = odometry_deltas([0, 0, 0], [1, 1, np.pi / 2])
    assert (r1, t, r2) == pytest.approx((np.pi / 4, math.sqrt(2), np.pi / 4))
    # in-place guard: 5 mm of travel does not define a direction (nav2: below 1 cm)
    r1, t, r2 = odometry_deltas([0, 0, 0], [0.0, 0.005, 1.0])
    assert (r1, t, r2) == pytest.approx((0.0, 0.005, 1.0))
    r1, _, r2 = odometry_deltas([0, 0, 0], [0.0, 0.005, 1.0], guards=False)
    assert r1 == pytest.approx(np.pi / 2) and r2 == pytest.approx(1.0 - np.pi / 2)


def test_odometry_sampler_noise_free_moves_each_particle_by_the_odometry_step() -> None:
    rng = np.random.default_rng(0)
    u = (np.array([2.0, 1.0, np.pi / 2]), np.array([2.0, 2.0, np.pi / 2]))  # 1 m straight ahead
    particles = np.array([[0.0, 0.0, 0.0], [1.0, 2.0, np.pi / 2]])
    out = sample_motion_model_odometry(u, particles, [0, 0, 0, 0], rng)
    np.testing.assert_allclose(out, [[1.0, 0.0, 0.0], [1.0, 3.0, np.pi / 2]], atol=1e-12)


def test_odometry_sampler_matches_loop_reference_and_may_work_in_place() -> None:
    particles = _random_particles(np.random.default_rng(3), 500)
    alphas = [0.1, 0.05, 0.2, 0.02]
    for u in [
        ([0, 0, 0.3], [0.4, -0.2, 1.0]),
        ([0, 0, 0.0], [-0.5, 0.0, 0.0]),  # reverse
        ([1, 1, 0.0], [1.001, 1.0, 0.7]),  # in place
    ]:
        fast = sample_motion_model_odometry(u, particles, alphas, np.random.default_rng(9))
        ref = sample_motion_model_odometry_reference(u, particles, alphas, np.random.default_rng(9))
        np.testing.assert_allclose(fast, ref, atol=1e-12)
        buf = particles.copy()
        sample_motion_model_odometry(u, buf, alphas, np.random.default_rng(9), out=buf)
        np.testing.assert_allclose(buf, fast, atol=1e-12)


def _odometry_residuals(u, x0, samples):  # type: ignore[no-untyped-def]
    d = odometry_deltas(u[0], u[1])
    h = odometry_deltas(x0, samples)
    return [angle_diff(d[0], h[0]), d[1] - h[1], angle_diff(d[2], h[2])]


@pytest.mark.parametrize(
    "u",
    [
        ([0.0, 0.0, 0.0], [0.8, 0.3, 0.9]),  # forward, turning left
        ([0.0, 0.0, 0.0], [-0.6, 0.0, 0.0]),  # reversing straight back
    ],
)
def test_odometry_sampler_against_book_variances_moments_and_ks(u) -> None:  # type: ignore[no-untyped-def]
    alphas = (0.02, 0.01, 0.03, 0.01)
    m = 40_000
    x0 = np.array([1.0, -2.0, 0.4])
    samples = sample_motion_model_odometry(
        u, np.tile(x0, (m, 1)), alphas, np.random.default_rng(42)
    )
    r1, t, r2 = odometry_deltas(u[0], u[1])
    n1 = min(abs(r1), abs(float(angle_diff(r1, np.pi))))  # nav2 reverse guard
    n2 = min(abs(r2), abs(float(angle_diff(r2, np.pi))))
    stds = [
        math.sqrt(alphas[0] * n1**2 + alphas[1] * t**2),
        math.sqrt(alphas[2] * t**2 + alphas[3] * (n1**2 + n2**2)),
        math.sqrt(alphas[0] * n2**2 + alphas[1] * t**2),
    ]
    for resid, std in zip(_odometry_residuals(u, x0, samples), stds, strict=True):
        assert abs(resid.mean()) < 4 * std / math.sqrt(m)
        assert resid.std() == pytest.approx(std, rel=0.03)
        assert _ks_normal(resid, std) > KS_P_MIN


def test_reverse_driving_is_as_certain_as_forward() -> None:
    alphas = (0.05, 0.01, 0.05, 0.01)
    x0 = np.zeros((20_000, 3))
    fwd = sample_motion_model_odometry(
        ([0, 0, 0], [0.5, 0, 0]), x0, alphas, np.random.default_rng(1)
    )
    back = sample_motion_model_odometry(
        ([0, 0, 0], [-0.5, 0, 0]), x0, alphas, np.random.default_rng(1)
    )
    assert back[:, 1].std() == pytest.approx(fwd[:, 1].std(), rel=0.05)
    assert back[:, 2].std() == pytest.approx(fwd[:, 2].std(), rel=0.05)
    # without the guard δrot1 = π would feed π² into the rotation noise
    naive = sample_motion_model_odometry(
        ([0, 0, 0], [-0.5, 0, 0]), x0, alphas, np.random.default_rng(1), guards=False
    )
    assert naive[:, 2].std() > 5 * fwd[:, 2].std()


def test_odometry_density_hand_value_and_reference() -> None:
    alphas = (0.1, 0.1, 0.1, 0.1)
    u = ([0, 0, 0], [1, 0, 0])
    # δ = δ̂ = (0, 1, 0): every variance is 0.1·1² → (2π·0.1)^(−3/2)
    expected = (2 * math.pi * 0.1) ** -1.5
    assert motion_model_odometry([1, 0, 0], u, [0, 0, 0], alphas) == pytest.approx(expected)
    rng = np.random.default_rng(5)
    x_prev = _random_particles(rng, 200)
    x_t = x_prev + rng.normal(0, 0.3, x_prev.shape)
    u = ([0.2, 0.1, 0.3], [0.5, 0.4, 0.6])
    fast = motion_model_odometry(x_t, u, x_prev, alphas)
    ref = [
        motion_model_odometry_reference(a, u, b, alphas) for a, b in zip(x_t, x_prev, strict=True)
    ]
    np.testing.assert_allclose(fast, ref, rtol=1e-9, atol=1e-300)


def test_odometry_density_peaks_at_the_odometry_step_and_scores_samples_as_their_own_density() -> (
    None
):
    alphas = (0.02, 0.01, 0.03, 0.01)
    u = ([0.0, 0.0, 0.0], [0.8, 0.3, 0.9])
    x0 = np.array([0.0, 0.0, 0.0])
    mode = np.array([0.8, 0.3, 0.9])
    # Table 5.5 takes its variances from the hypothesis, so the peak is only near the mode:
    # compare with poses a few standard deviations away
    offsets = np.array(
        [
            [dx, dy, dth]
            for dx in (-0.15, 0, 0.15)
            for dy in (-0.15, 0, 0.15)
            for dth in (-0.3, 0, 0.3)
        ]
    )
    nearby = mode + offsets[np.any(offsets != 0, axis=1)]
    assert np.all(
        log_motion_model_odometry(nearby, u, x0, alphas)
        < log_motion_model_odometry(mode, u, x0, alphas)
    )
    # E[log p] over the sampler's own draws = −3/2 − Σ ½ log(2π σ²) (Gaussian entropy in δ space);
    # exact only as α → 0, because Table 5.5 takes variances at δ̂ and Table 5.6 at δ
    alphas = (0.002, 0.001, 0.003, 0.001)
    samples = sample_motion_model_odometry(
        u, np.tile(x0, (40_000, 1)), alphas, np.random.default_rng(3)
    )
    r1, t, r2 = odometry_deltas(u[0], u[1])
    var = [
        alphas[0] * r1**2 + alphas[1] * t**2,
        alphas[2] * t**2 + alphas[3] * (r1**2 + r2**2),
        alphas[0] * r2**2 + alphas[1] * t**2,
    ]
    expected = -1.5 - sum(0.5 * math.log(2 * math.pi * v) for v in var)
    assert log_motion_model_odometry(samples, u, x0, alphas).mean() == pytest.approx(
        expected, abs=0.05
    )


# -- velocity model (Table 5.1 / 5.3) --------------------------------------------------------
def test_velocity_sampler_noise_free_arcs() -> None:
    rng = np.random.default_rng(0)
    x0 = np.zeros((1, 3))
    straight = sample_motion_model_velocity((1.0, 0.0), x0, 1.0, [0] * 6, rng)
    np.testing.assert_allclose(straight, [[1.0, 0.0, 0.0]], atol=1e-12)
    quarter = sample_motion_model_velocity((1.0, np.pi / 2), x0, 1.0, [0] * 6, rng)
    np.testing.assert_allclose(quarter, [[2 / np.pi, 2 / np.pi, np.pi / 2]], atol=1e-12)


def test_velocity_sampler_matches_loop_reference() -> None:
    particles = _random_particles(np.random.default_rng(4), 300)
    alphas = (0.1, 0.02, 0.05, 0.1, 0.01, 0.01)
    for u in [(0.3, 0.8), (0.2, -1.0), (0.25, 0.0)]:
        fast = sample_motion_model_velocity(u, particles, 0.5, alphas, np.random.default_rng(8))
        ref = sample_motion_model_velocity_reference(
            u, particles, 0.5, alphas, np.random.default_rng(8)
        )
        np.testing.assert_allclose(fast, ref, atol=1e-9)


@pytest.mark.parametrize("u", [(0.5, 0.8), (0.5, -0.8), (0.3, 0.0)])
def test_velocity_sampler_against_its_density(u) -> None:  # type: ignore[no-untyped-def]
    alphas = (0.02, 0.01, 0.01, 0.02, 0.005, 0.005)
    dt, m = 0.5, 30_000
    x0 = np.array([0.3, -0.1, 1.0])
    samples = sample_motion_model_velocity(
        u, np.tile(x0, (m, 1)), dt, alphas, np.random.default_rng(11)
    )
    v, w = u
    v_hat, w_hat, g_hat = velocity_from_poses(x0, samples, dt)
    stds = [
        math.sqrt(alphas[0] * v * v + alphas[1] * w * w),
        math.sqrt(alphas[2] * v * v + alphas[3] * w * w),
        math.sqrt(alphas[4] * v * v + alphas[5] * w * w),
    ]
    for resid, std in zip([v_hat - v, w_hat - w, g_hat], stds, strict=True):
        assert resid.std() == pytest.approx(std, rel=0.03)
        assert _ks_normal(resid, std) > KS_P_MIN


def test_velocity_density_recovers_right_turns_with_positive_speed() -> None:
    # Table 5.1 as printed gives v̂ = Δθ/Δt·r* < 0 here; the signed radius fixes it
    end = sample_motion_model_velocity(
        (1.0, -1.0), np.zeros((1, 3)), 1.0, [0] * 6, np.random.default_rng()
    )
    v_hat, w_hat, g_hat = velocity_from_poses(np.zeros(3), end[0], 1.0)
    assert (float(v_hat), float(w_hat), float(g_hat)) == pytest.approx((1.0, -1.0, 0.0), abs=1e-9)
    alphas = (0.1,) * 6
    var = 0.1 * 1 + 0.1 * 1
    assert motion_model_velocity(end[0], (1.0, -1.0), np.zeros(3), 1.0, alphas) == pytest.approx(
        (2 * math.pi * var) ** -1.5
    )
    assert log_motion_model_velocity(end[0], (-1.0, -1.0), np.zeros(3), 1.0, alphas) < -5


# -- the lecture's differential drive --------------------------------------------------------
R, L = 0.05, 0.3  # the lecture's example robot (docs/estimator-models.md §6.1)


def test_diff_drive_hand_values_and_physical_sign() -> None:
    x0 = np.array([[0.0, 0.0, np.pi / 4]])
    fwd = diff_drive_model(x0, 3.0, 3.0, 1.0, R, L)
    np.testing.assert_allclose(
        fwd, [[0.15 * math.cos(np.pi / 4), 0.15 * math.sin(np.pi / 4), np.pi / 4]]
    )
    spin = diff_drive_model(x0, 3.0, -3.0, 1.0, R, L)  # right wheel backwards: turn right
    np.testing.assert_allclose(spin, [[0.0, 0.0, np.pi / 4 - 1.0]])
    left = diff_drive_model(x0, 1.0, 2.0, 1.0, R, L)  # faster right wheel turns left (ROS frame)
    assert left[0, 2] > np.pi / 4


def test_diff_drive_tr_rot_form_is_the_same_motion() -> None:
    assert wheels_to_tr_rot(1.0, 3.0) == (2.0, 2.0)
    assert tr_rot_to_wheels(*wheels_to_tr_rot(1.5, -0.5)) == (1.5, -0.5)
    particles = _random_particles(np.random.default_rng(1), 50)
    alphas = (0.05, 0.05, 0.1, 0.1)
    a = sample_diff_drive((1.0, 3.0), particles, 0.2, R, L, alphas, np.random.default_rng(3))
    b = sample_diff_drive_tr_rot((2.0, 2.0), particles, 0.2, R, L, alphas, np.random.default_rng(3))
    c = sample_diff_drive_reference(
        (1.0, 3.0), particles, 0.2, R, L, alphas, np.random.default_rng(3)
    )
    np.testing.assert_allclose(a, b, atol=1e-12)
    np.testing.assert_allclose(a, c, atol=1e-12)


@pytest.mark.parametrize("noise", ["variance", "std"])
def test_diff_drive_wheel_noise_against_the_seed(noise) -> None:  # type: ignore[no-untyped-def]
    u, alphas, dt, m = (3.0, -3.0), (0.05, 0.05, 0.15, 0.15), 0.1, 40_000
    x0 = np.array([0.0, 0.0, np.pi / 4])
    out = sample_diff_drive(
        u, np.tile(x0, (m, 1)), dt, R, L, alphas, np.random.default_rng(6), noise=noise
    )
    # invert one step: forward travel gives û_l + û_r, the heading change û_r − û_l
    along = (out[:, 0] - x0[0]) * math.cos(x0[2]) + (out[:, 1] - x0[1]) * math.sin(x0[2])
    s = 2 * along / (R * dt)
    d = angle_diff(out[:, 2], x0[2]) * L / (R * dt)
    eps_l, eps_r = (s - d) / 2 - u[0], (s + d) / 2 - u[1]
    sl, sr = action_noise_scales(*u, alphas, noise)
    expected = (math.sqrt(0.05 * 6), math.sqrt(0.15 * 6)) if noise == "variance" else (0.3, 0.9)
    assert (sl, sr) == pytest.approx(expected)
    for eps, std in ((eps_l, sl), (eps_r, sr)):
        assert eps.std() == pytest.approx(std, rel=0.03)
        assert _ks_normal(eps, std) > KS_P_MIN
    assert abs(np.corrcoef(eps_l, eps_r)[0, 1]) < 0.03  # independent wheels


# -- simple car models -----------------------------------------------------------------------
def test_simple_car_versions_hand_values() -> None:
    s1 = simple_car_v1(np.array([[0.0, 0.0, 0.0]]), (2.0, math.atan(0.5)), 0.1, 1.0)
    np.testing.assert_allclose(s1, [[0.2, 0.0, 2.0 * 0.5 * 0.1]])
    s2 = simple_car_v2(np.array([[0.0, 0.0, 0.0, 0.0]]), (1.0, 0.3), 0.5, 2.0)
    np.testing.assert_allclose(s2, [[0.5, 0.0, 0.0, 0.15]])  # φ starts at 0: no turn yet
    s2b = simple_car_v2(s2, (1.0, 0.0), 0.5, 2.0)
    assert s2b[0, 2] == pytest.approx(1.0 / 2.0 * math.tan(0.15) * 0.5)
    s3 = simple_car_v3(np.array([[0.0, 0.0, np.pi / 2, 0.0, 1.0]]), (2.0, 0.0), 0.5, 1.0)
    np.testing.assert_allclose(s3, [[0.0, 0.5, np.pi / 2, 0.0, 2.0]], atol=1e-12)


def test_simple_car_samplers_spread_as_their_action_noise() -> None:
    m, alphas = 40_000, (0.02, 0.0, 0.0, 0.01)
    rng = np.random.default_rng(12)
    s1 = sample_simple_car_v1((1.0, 0.2), np.zeros((m, 3)), 1.0, 1.0, alphas, rng)
    assert s1[:, 0].std() == pytest.approx(math.sqrt(0.02), rel=0.05)  # v̂ noise, θ = 0
    s2 = sample_simple_car_v2((1.0, 0.5), np.zeros((m, 4)), 1.0, 1.0, alphas, rng)
    assert s2[:, 3].std() == pytest.approx(math.sqrt(0.01 * 0.5), rel=0.05)  # ω̂ → φ
    s3 = sample_simple_car_v3((1.0, 0.5), np.zeros((m, 5)), 1.0, 1.0, alphas, rng)
    assert s3[:, 4].mean() == pytest.approx(1.0, abs=0.005)
    assert s3[:, 4].std() == pytest.approx(math.sqrt(0.02), rel=0.05)  # â → v


# -- motion with a map -----------------------------------------------------------------------
class _WallAt:
    """Free for x < wall_x, a wall beyond (a stand-in for an occupancy grid)."""

    def __init__(self, wall_x: float) -> None:
        self.wall_x = wall_x

    def is_free(self, x, y):  # type: ignore[no-untyped-def]
        return np.asarray(x) < self.wall_x


def test_sample_motion_model_with_map_is_the_free_space_model_truncated_to_free_space() -> None:
    alphas = (0.05, 0.05, 0.1, 0.05)
    u = ([0, 0, 0], [1.0, 0, 0])
    sampler = functools.partial(_odo_sampler, alphas=alphas)
    prior = free_space_prior(_WallAt(1.0))
    m = 20_000
    x_t, pi = sample_motion_model_with_map(
        u, np.zeros((m, 3)), sampler, prior, np.random.default_rng(3)
    )
    assert np.all(pi == 1.0) and np.all(x_t[:, 0] < 1.0)
    free = sample_motion_model_odometry(u, np.zeros((4 * m, 3)), alphas, np.random.default_rng(4))
    truncated = free[free[:, 0] < 1.0]
    assert 0.3 < len(truncated) / len(free) < 0.7  # the wall cuts the cloud roughly in half
    assert stats.ks_2samp(x_t[:, 0], truncated[:, 0]).pvalue > KS_P_MIN
    assert stats.ks_2samp(x_t[:, 1], truncated[:, 1]).pvalue > KS_P_MIN


def _odo_sampler(u, particles, rng, *, alphas):  # type: ignore[no-untyped-def]
    return sample_motion_model_odometry(u, particles, alphas, rng)


def test_sample_motion_model_with_map_gives_up_after_max_tries() -> None:
    calls = []

    def sampler(u, particles, rng):  # type: ignore[no-untyped-def]
        calls.append(len(particles))
        return particles + 1.0

    x_t, pi = sample_motion_model_with_map(
        None,
        np.zeros((4, 3)),
        sampler,
        free_space_prior(_WallAt(-10)),
        np.random.default_rng(),
        max_tries=5,
    )
    assert calls == [4] * 5 and np.all(pi == 0.0)
    np.testing.assert_allclose(x_t, 1.0)


def test_motion_model_with_map_zeroes_poses_inside_obstacles() -> None:
    alphas = (0.1, 0.1, 0.1, 0.1)
    u = ([0, 0, 0], [1.0, 0, 0])
    x_t = np.array([[0.95, 0.0, 0.0], [1.05, 0.0, 0.0]])
    free_p = motion_model_odometry(x_t, u, np.zeros(3), alphas)
    with_map = motion_model_with_map(
        x_t,
        u,
        np.zeros(3),
        functools.partial(motion_model_odometry, alphas=alphas),
        free_space_prior(_WallAt(1.0)),
    )
    assert with_map[0] == pytest.approx(free_p[0]) and with_map[1] == 0.0 and free_p[1] > 0.0
