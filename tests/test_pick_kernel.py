"""The fast kernels of the pick's query and of the beam model's weighting against their slow
references, on a fixed seed (estimator/raycast/pick_query.py, pick_kernel.py;
estimator/sensors/beam.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimator.maps import OccupancyGrid, builtin_map_path, load_map
from estimator.raycast import LutRayCaster, make_ray_caster, pick_query
from estimator.raycast import lut as lut_module
from estimator.sensors import BeamModel, BeamModelParams


@pytest.fixture(scope="module")
def tb3() -> OccupancyGrid:
    return load_map(builtin_map_path("turtlebot3_world"))


@pytest.fixture(scope="module")
def auto(tb3: OccupancyGrid) -> LutRayCaster:
    caster = make_ray_caster(tb3, 3.5, "auto")  # the suite's warmed cache (conftest)
    assert isinstance(caster, LutRayCaster) and caster.pick
    return caster


def _poses(grid: OccupancyGrid, n: int, seed: int) -> np.ndarray:
    """Tracking-cloud and anywhere-on-the-map poses, some off the map, one NaN."""
    rng = np.random.default_rng(seed)
    free = grid.free_cell_centers()
    p = np.column_stack(
        [
            free[rng.integers(len(free), size=n)] + rng.normal(0.0, 0.1, (n, 2)),
            rng.uniform(-7.0, 7.0, n),
        ]
    )
    p[:5, :2] = -100.0  # off the map
    p[5, 0] = math.nan
    return p


def _grid_args(caster: LutRayCaster, poses: np.ndarray) -> tuple[np.ndarray, ...]:
    u, v = caster.grid.world_to_grid(poses[:, 0], poses[:, 1])
    return u + 1.0, v + 1.0, poses[:, 2] - caster.grid.origin[2]


@pytest.mark.timeout(300)
def test_the_pick_query_kernels_equal_the_first_query(
    tb3: OccupancyGrid, auto: LutRayCaster
) -> None:
    poses = _poses(tb3, 700, seed=11)
    angles = np.arange(-30, 30) * (2 * math.pi / 60)  # negative angles too
    u, v, phi = _grid_args(auto, poses)
    ref = auto._pick_block_reference(u, v, phi, angles)
    np.testing.assert_allclose(auto._query(u, v, phi, angles), ref, atol=2e-6)  # float32
    if pick_query.KERNEL_AVAILABLE:
        np.testing.assert_allclose(auto._query.compiled(u, v, phi, angles), ref, atol=1e-7)
    assert np.all(ref[:6] == 0.0)  # off the map and NaN: range 0
    scaled = auto._query(u, v, phi, angles, 200.0, 0.5)
    np.testing.assert_allclose(scaled, 200.0 * ref + 0.5, atol=4e-4)


@pytest.mark.timeout(300)
def test_the_beam_model_fast_path_equals_its_reference(
    tb3: OccupancyGrid, auto: LutRayCaster, monkeypatch: pytest.MonkeyPatch
) -> None:
    model = BeamModel(tb3, BeamModelParams(max_range=3.5), auto, (-0.032, 0.0, 0.0))
    poses = _poses(tb3, 3000, seed=12)  # more than one block of rays
    rng = np.random.default_rng(13)
    angles = np.arange(360) * (2 * math.pi / 360)
    ranges = np.clip(auto.cast_poses(poses[100:101], angles)[0] + rng.normal(0, 0.02, 360), 0, 4)
    ranges[::17] = 0.0  # no returns
    ranges[3] = math.nan
    ref = model.log_likelihood_reference(poses, ranges, angles)
    fast = model.log_likelihood(poses, ranges, angles)
    # bins are floor(z/h + ½) against np.rint: only exact ties (or a float64 rounding at a
    # bin edge) may differ, by one 5 mm bin of one beam
    close = np.isclose(fast, ref, rtol=0, atol=1e-9)
    assert close.mean() >= 0.995
    assert np.all(np.abs(fast - ref) < 0.5)
    monkeypatch.setattr(pick_query, "KERNEL_AVAILABLE", False)
    monkeypatch.setattr(lut_module, "KERNEL_AVAILABLE", False)
    numpy_path = model.log_likelihood(poses, ranges, angles)
    assert np.isclose(numpy_path, ref, rtol=0, atol=1e-9).mean() >= 0.99
    assert np.all(np.abs(numpy_path - ref) < 0.5)


@pytest.mark.timeout(300)
def test_the_compiled_march_equals_the_numpy_march(tb3: OccupancyGrid) -> None:
    from estimator.raycast import march as march_module
    from estimator.raycast.base import sample_rays

    assert march_module.KERNEL_AVAILABLE  # numba is a dependency (pyproject.toml)
    from estimator.raycast.march_kernel import march

    caster = make_ray_caster(tb3, 20.0, "march")
    x, y, th = sample_rays(tb3, 3000, seed=5)
    x[:3] = (math.nan, -50.0, 50.0)  # no data, off the map both sides
    u, v = tb3.world_to_grid(x, y)
    for phi in (th, np.float64(0.7)):  # one heading per ray, or one for all
        args = (caster._blocked, caster._safe, u + 1.0, v + 1.0, phi, 20.0 / tb3.resolution)
        with np.errstate(invalid="ignore"):  # the numpy march casts the NaN start's floor
            expected = march_module._march(*args)
        np.testing.assert_array_equal(march(*args), expected)
