"""The refined table query (estimator/raycast/refine.py, pick_kernel.py): two bracketing θ
bins, exact marching from just before where they hit; its cache, and what "auto" picks with it."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from estimator.maps import OccupancyGrid
from estimator.raycast import (
    DEFAULT_MEMORY_BUDGET,
    LutRayCaster,
    choose_ray_caster,
    make_ray_caster,
    mean_reach,
    office_map,
    pick_query,
    raycast_reference,
    sample_rays,
)
from estimator.raycast.refine import REFINE_VERSION

pytestmark = pytest.mark.skipif(
    not pick_query.KERNEL_AVAILABLE, reason="the refined query is compiled (numba)"
)
RANGE = 20.0  # m: long rays, so the θ bin's rounding matters


@pytest.fixture(scope="module")
def floor() -> OccupancyGrid:
    """A 300 × 300 office floor (15 m square at 5 cm), rotated walls and all."""
    return office_map(seed=3, size=300)


@pytest.fixture(scope="module")
def casters(
    floor: OccupancyGrid, tmp_path_factory: pytest.TempPathFactory
) -> dict[bool, LutRayCaster]:
    cache = tmp_path_factory.mktemp("refine")
    out = {}
    for refine in (False, True):
        c = make_ray_caster(
            floor, RANGE, "lut", subdivisions=1, theta_bins=64, entry_bits=16, pick=True,
            refine=refine, max_bytes=2**30, cache_dir=cache,
        )  # fmt: skip
        assert isinstance(c, LutRayCaster)
        out[refine] = c
    return out


@pytest.mark.timeout(300)
def test_refined_rays_are_within_one_cell_where_the_bins_alone_are_not(
    floor: OccupancyGrid, casters: dict[bool, LutRayCaster]
) -> None:
    """64 bins (5.6°) over 20 m: the plain table is far off; refined, ≥ 99 % within a cell."""
    x, y, th = sample_rays(floor, 8000, seed=21)
    want = raycast_reference(floor, x, y, th, RANGE)
    share = {}
    for refine, caster in casters.items():
        before = caster.rays_marched
        err = np.abs(caster.cast(x, y, th) - want)
        share[refine] = float(np.mean(err <= floor.resolution))
        if refine:
            marched = (caster.rays_marched - before) / x.size
            assert 0.0 < marched < 0.5, marched  # the rest were interpolated
            assert np.mean(err <= 2 * floor.resolution) >= 0.995
    assert share[True] >= 0.99 and share[True] >= share[False] + 0.05, share
    assert abs(casters[True].accuracy - share[True]) < 0.01  # its own 4000-ray figure
    assert casters[True].describe()["parameters"]["refine"] is True


@pytest.mark.timeout(120)
def test_refined_query_paths_agree(floor: OccupancyGrid, casters: dict[bool, LutRayCaster]) -> None:
    """cast, cast_poses, the scaled ranges and the fused log-density sum are one computation."""
    caster = casters[True]
    rng = np.random.default_rng(4)
    x, y, th = sample_rays(floor, 300, seed=5)
    poses = np.column_stack([x, y, th])
    poses[:3, :2] = -500.0  # off the map: range 0
    poses[3, 0] = math.nan
    angles = np.linspace(-math.pi, math.pi, 37)
    z = caster.cast_poses(poses, angles)
    flat = caster.cast(np.repeat(poses[:, 0], 37), np.repeat(poses[:, 1], 37),
                       (poses[:, 2:3] + angles).ravel())  # fmt: skip
    np.testing.assert_allclose(z.ravel(), flat, atol=1e-9)
    assert np.all(z[:4] == 0.0) and np.all((z >= 0) & (z <= RANGE))
    scaled = caster.cast_poses_scaled(poses, angles, 200.0, 0.5)
    np.testing.assert_allclose(scaled, z * 200.0 + 0.5, rtol=1e-6, atol=1e-3)
    bins = int(RANGE * 200.0) + 2
    table = rng.standard_normal(bins * angles.size).astype(np.float32)
    offsets = (np.arange(angles.size) * bins).astype(np.int32)
    sums = caster.sum_table_poses(poses, angles, 200.0, 0.5, table, offsets)
    idx = (z * 200.0 + 0.5).astype(np.int64) + offsets
    # a bin boundary may fall between the float64 paths' last bits: compare by the count
    close = np.isclose(sums, table[idx].sum(axis=1, dtype=np.float64), atol=1e-4)
    assert close.mean() >= 0.98


def test_the_table_is_shared_and_each_query_keeps_its_own_figure(
    floor: OccupancyGrid, casters: dict[bool, LutRayCaster]
) -> None:
    plain, refined = casters[False], casters[True]
    assert plain.cache_path == refined.cache_path and plain.cache_path is not None
    assert refined._accuracy_file(plain.cache_path).name.endswith(f"-f{REFINE_VERSION}.json")
    assert refined.from_cache  # built by the first, loaded by the second
    path = refined.cache_path
    figures = {
        False: json.loads(path.with_suffix(".json").read_text())["accuracy"],
        True: json.loads(refined._accuracy_file(path).read_text())["accuracy"],
    }
    assert figures == {False: plain.accuracy, True: refined.accuracy}
    assert refined.nbytes > plain.nbytes  # the mask and the safe radii


def test_refine_needs_the_pick(floor: OccupancyGrid) -> None:
    with pytest.raises(ValueError, match="refine needs pick"):
        LutRayCaster(floor, 3.5, theta_bins=8, pick=False, refine=True, use_cache=False)


def test_auto_gives_a_long_range_lidar_a_refined_16_bit_table(tmp_path: Path) -> None:
    """A building floor with a 50 m lidar: 16-bit entries, fewer bins, refined — no longer
    marching; the build estimate follows how far the map's rays go (mean_reach)."""
    big = office_map(seed=0, size=1000)
    method, kw = choose_ray_caster(big, 50.0)
    assert method == "lut" and kw["entry_bits"] == 16 and kw["refine"] and kw["pick"]
    assert (kw["subdivisions"], kw["theta_bins"]) == (1, 256)
    assert kw["max_bytes"] == DEFAULT_MEMORY_BUDGET
    assert 0 < mean_reach(big, 3.5) <= 3.5 / big.resolution
    assert mean_reach(big, 3.5) < mean_reach(big, 50.0)
    assert choose_ray_caster(big, 50.0, refine=False)[1]["refine"] is False
