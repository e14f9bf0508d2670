"""estimator.raycast: hand-computed ranges, every method against the loop reference, LUT error."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from estimator.maps import OccupancyGrid, builtin_map_path, load_map
from estimator.raycast import (
    DEFAULT_MEMORY_BUDGET,
    LutRayCaster,
    MarchRayCaster,
    RayCaster,
    choose_ray_caster,
    default_cache_dir,
    distance_transform,
    entry_bits_for,
    make_ray_caster,
    office_map,
    raycast_reference,
    sample_rays,
)
from estimator.raycast.pick import PICK_CLASSES, pick_reference, pick_table
from estimator.raycast.sweep import free_runs, range_steps, range_steps_reference, traversal_pattern

METHODS = ["exact", "march", "lut"]


def _caster(
    grid: OccupancyGrid, max_range: float, method: str, cache: Path, **kw: object
) -> RayCaster:
    if method == "lut":
        kw.setdefault("cache_dir", cache)
    return make_ray_caster(grid, max_range, method, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def tb3() -> OccupancyGrid:
    return load_map(builtin_map_path("turtlebot3_world"))


@pytest.fixture(scope="module")
def tb3_lut(tb3: OccupancyGrid, tmp_path_factory: pytest.TempPathFactory) -> LutRayCaster:
    caster = make_ray_caster(tb3, 3.5, "lut", cache_dir=tmp_path_factory.mktemp("lut"))
    assert isinstance(caster, LutRayCaster)
    return caster


def _random_rays(
    grid: OccupancyGrid, n: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rays from uniformly random points of uniformly random free cells, uniform headings."""
    rng = np.random.default_rng(seed)
    centres = grid.free_cell_centers()
    half = grid.resolution / 2
    p = centres[rng.integers(len(centres), size=n)] + rng.uniform(-half, half, (n, 2))
    return p[:, 0], p[:, 1], rng.uniform(-math.pi, math.pi, n)


# ------------------------------------------------------------------------ hand-computed


@pytest.fixture()
def room() -> OccupancyGrid:
    """10 × 6 cells of 0.1 m from (0, 0): a wall in column 7 (x ∈ [0.7, 0.8)), unknown cell (2, 4)."""
    data = np.zeros((6, 10), dtype=np.int8)
    data[:, 7] = 100
    data[4, 2] = -1
    return OccupancyGrid(data, 0.1, (0.0, 0.0, 0.0))


HAND = [
    # (x, y, theta, max_range, expected with unknown blocking, expected with unknown free)
    (0.25, 0.35, 0.0, 1.0, 0.45, 0.45),  # to the wall face at x = 0.7
    (0.25, 0.35, math.pi, 1.0, 0.25, 0.25),  # to the map's left edge
    (0.25, 0.35, math.pi / 2, 1.0, 0.05, 0.25),  # unknown cell at y = 0.4, else the top edge
    (0.25, 0.35, -math.pi / 2, 1.0, 0.35, 0.35),  # the bottom edge
    (0.05, 0.03, math.pi / 4, 1.0, 0.57 * math.sqrt(2), 0.57 * math.sqrt(2)),  # top edge at x=0.62
    (0.25, 0.35, 0.0, 0.3, 0.3, 0.3),  # clipped to max_range
    (0.75, 0.35, 0.0, 1.0, 0.0, 0.0),  # starts inside the wall
    (-1.0, 0.35, 0.0, 1.0, 0.0, 0.0),  # starts off the map
    (0.95, 0.15, math.pi, 1.0, 0.15, 0.15),  # from the right of the wall back onto its face at 0.8
]


def _lut_tol(grid: OccupancyGrid, max_range: float, off_centre: bool, bits: int = 16) -> float:
    """Half a table entry's step ("lut" defaults to uint16), or a cell off a cell centre."""
    step = (max_range + 2 * grid.resolution) / (255 if bits == 8 else 65535)
    return grid.resolution if off_centre else max(1e-4, step / 2 + 1e-9)


@pytest.mark.parametrize("method", ["reference", *METHODS])
@pytest.mark.parametrize("unknown", [True, False])
def test_hand_computed_ranges(
    room: OccupancyGrid, method: str, unknown: bool, tmp_path: Path
) -> None:
    for x, y, th, max_range, want_blocking, want_free in HAND:
        want = want_blocking if unknown else want_free
        if method == "reference":
            got = raycast_reference(room, [x], [y], [th], max_range, unknown_is_obstacle=unknown)[0]
        else:
            caster = _caster(room, max_range, method, tmp_path, unknown_is_obstacle=unknown)
            got = caster.cast([x], [y], [th])[0]
        # The LUT reads at the cell centre and corrects along the ray: to half its entry step
        # for rays through a cell centre, within a cell for the one that is not (row 5).
        tol = 1e-4 if method != "lut" else _lut_tol(room, max_range, (x, y) == (0.05, 0.03))
        assert got == pytest.approx(want, abs=tol), (method, x, y, th)


# ------------------------------------------------------------------- against the reference


@pytest.mark.parametrize("method", ["exact", "march"])
def test_exact_methods_match_the_reference_on_the_tb3_map(
    tb3: OccupancyGrid, method: str, tmp_path: Path
) -> None:
    x, y, th = _random_rays(tb3, 3000, seed=1)
    # also rays from anywhere (unknown, occupied, off-map starts)
    rng = np.random.default_rng(2)
    x = np.concatenate([x, rng.uniform(-11, 11, 500)])
    y = np.concatenate([y, rng.uniform(-11, 11, 500)])
    th = np.concatenate([th, rng.uniform(-4, 4, 500)])
    want = raycast_reference(tb3, x, y, th, 3.5)
    got = _caster(tb3, 3.5, method, tmp_path).cast(x, y, th)
    np.testing.assert_allclose(got, want, atol=1e-6)


@pytest.mark.parametrize("method", METHODS)
def test_methods_match_the_reference_on_a_rotated_random_map(method: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    data = np.where(rng.uniform(size=(40, 50)) < 0.08, 100, 0).astype(np.int8)
    grid = OccupancyGrid(data, 0.1, (1.0, -2.0, 0.3))
    caster = _caster(grid, 2.0, method, tmp_path)
    if method == "lut":
        # at sub-cell centres and bin headings the table is exact
        assert isinstance(caster, LutRayCaster)
        sub = caster.subdivisions
        col = (caster._sub_u + 0.5) / sub - 1.5  # padded sub-cell → cell index (centre at +0.5)
        row = (caster._sub_v + 0.5) / sub - 1.5
        x, y = grid.cell_to_world(col, row)
        bins = caster.theta_bins
        k = rng.integers(0, bins, size=x.size)
        # Exact diagonals from a centre pass through cell corners, where the reference's
        # tie rule (x first) and the marcher's diagonal step part ways: a measure-zero case.
        k[k % (bins // 4) == bins // 8] += 1
        th = k * (2 * math.pi / bins) + grid.origin[2]
    else:
        x, y, th = _random_rays(grid, 2000, seed=6)
    want = raycast_reference(grid, x, y, th, 2.0)
    tol = _lut_tol(grid, 2.0, False) if method == "lut" else 1e-4
    np.testing.assert_allclose(caster.cast(x, y, th), want, atol=tol)


def test_lut_error_against_the_reference(tb3: OccupancyGrid, tb3_lut: LutRayCaster) -> None:
    """The LUT's stated accuracy on the TurtleBot3 World map (rays from random free points).

    Measured here (2 × 2 sub-cells, 512 θ bins): 95.7 % within one cell (5 cm), 98.1 % within
    two, median 2.4 mm. The residual is the offset across the ray (≤ 0.71 sub-cell) on the
    grid's jagged walls and at obstacle silhouettes; "march" is exact when that matters.
    """
    x, y, th = _random_rays(tb3, 20000, seed=7)
    err = np.abs(tb3_lut.cast(x, y, th) - raycast_reference(tb3, x, y, th, 3.5))
    assert np.mean(err <= 0.05) >= 0.94
    assert np.mean(err <= 0.10) >= 0.97
    assert np.median(err) < 0.005


def test_lut_memory_bound_and_bins(
    tb3: OccupancyGrid, tb3_lut: LutRayCaster, tmp_path: Path
) -> None:
    assert (tb3_lut.theta_bins, tb3_lut.subdivisions) == (512, 2)
    assert tb3_lut.nbytes <= 64 * 2**20
    small = make_ray_caster(
        tb3, 3.5, "lut", max_bytes=4 * 2**20, cache_dir=tmp_path, theta_bins=1024
    )
    assert isinstance(small, LutRayCaster)
    # 2 × 2 sub-cells do not fit in 4 MiB; whole cells do once the bins are halved to 128:
    # (7939 + 1) × 128 × 2 B + the 386² int32 index = 2.6 MB
    assert (small.theta_bins, small.subdivisions, small.entry_bits) == (128, 1, 16)
    eight = make_ray_caster(tb3, 3.5, "lut", max_bytes=4 * 2**20, cache_dir=tmp_path, entry_bits=8)
    assert isinstance(eight, LutRayCaster)
    # uint8 entries (entry_bits_for: a 14 mm step at 3.5 m) fit twice the bins
    assert (eight.theta_bins, eight.subdivisions, entry_bits_for(tb3, 3.5)) == (256, 1, 8)
    assert small.nbytes <= 4 * 2**20
    with pytest.raises(ValueError):
        make_ray_caster(tb3, 3.5, "lut", theta_bins=1000)


def test_cast_poses_equals_cast(tb3: OccupancyGrid, tb3_lut: LutRayCaster, tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    x, y, th = _random_rays(tb3, 50, seed=9)
    poses = np.column_stack([x, y, th])
    angles = np.sort(rng.uniform(-math.pi, math.pi, 37))
    for caster in (tb3_lut, make_ray_caster(tb3, 3.5, "march")):
        grid_z = caster.cast_poses(poses, angles)
        flat = caster.cast(
            np.repeat(x, 37), np.repeat(y, 37), (th[:, None] + angles[None, :]).ravel()
        )
        assert grid_z.shape == (50, 37)
        np.testing.assert_allclose(grid_z.ravel(), flat, atol=1e-9)


# ------------------------------------------------------------------------------- LUT cache


def test_lut_cache_is_written_reused_and_rebuilt_when_corrupt(
    room: OccupancyGrid, tmp_path: Path
) -> None:
    first = make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path)
    assert isinstance(first, LutRayCaster)
    assert first.cache_path is not None and first.cache_path.parent == tmp_path
    files = sorted(tmp_path.iterdir())
    assert files == [first.cache_path.with_suffix(".json"), first.cache_path]
    second = make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path)
    assert isinstance(second, LutRayCaster)
    np.testing.assert_array_equal(second._table, first._table)
    first.cache_path.write_bytes(b"not a numpy file")
    third = make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path)
    assert isinstance(third, LutRayCaster)
    np.testing.assert_array_equal(third._table, first._table)
    assert np.load(first.cache_path).shape == first._table.shape
    info = json.loads(first.cache_path.with_suffix(".json").read_text())
    assert info["accuracy"] == first.accuracy and info["accuracy_rays"] == 4000
    # a table whose accuracy file is lost is rebuilt, not trusted
    first.cache_path.with_suffix(".json").unlink()
    fourth = make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path)
    assert isinstance(fourth, LutRayCaster) and not fourth.from_cache
    # a different map, range or flag gets its own file
    make_ray_caster(room, 0.9, "lut", cache_dir=tmp_path)
    make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path, unknown_is_obstacle=False)
    assert len(list(tmp_path.glob("*.npy"))) == 3


def test_lut_without_cache_writes_nothing(room: OccupancyGrid, tmp_path: Path) -> None:
    caster = make_ray_caster(room, 1.0, "lut", cache_dir=tmp_path, use_cache=False)
    assert isinstance(caster, LutRayCaster) and caster.cache_path is None
    assert list(tmp_path.iterdir()) == []


def test_default_cache_dir_is_outside_the_repo(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    repo = Path(__file__).resolve().parents[1]
    monkeypatch.delenv("TB3_BRIDGE_CACHE", raising=False)
    assert repo not in default_cache_dir().resolve().parents
    assert default_cache_dir().parts[-2:] == ("tb3-bridge", "raycast")
    monkeypatch.setenv("TB3_BRIDGE_CACHE", str(tmp_path))
    assert default_cache_dir() == tmp_path


def test_unwritable_cache_still_gives_a_working_lut(room: OccupancyGrid, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    caster = make_ray_caster(room, 1.0, "lut", cache_dir=blocker / "sub")
    assert caster.cast([0.25], [0.35], [0.0])[0] == pytest.approx(
        0.45, abs=_lut_tol(room, 1.0, False)
    )


def test_bad_arguments(room: OccupancyGrid) -> None:
    with pytest.raises(ValueError, match="method"):
        make_ray_caster(room, 1.0, "bresenham")
    with pytest.raises(ValueError, match="max_range"):
        make_ray_caster(room, 0.0, "exact")
    with pytest.raises(ValueError, match="max_range"):
        make_ray_caster(room, math.nan, "march")


# ---------------------------------------------------------------------- distance transform


@pytest.mark.parametrize("shape", [(1, 1), (1, 17), (13, 1), (31, 29), (64, 80)])
@pytest.mark.parametrize("density", [0.005, 0.1, 0.6])
def test_distance_transform_matches_scipy(shape: tuple[int, int], density: float) -> None:
    rng = np.random.default_rng(hash((shape, density)) % 2**32)
    mask = rng.uniform(size=shape) < density
    if not mask.any():
        mask.flat[rng.integers(mask.size)] = True
    np.testing.assert_allclose(
        distance_transform(mask), ndimage.distance_transform_edt(~mask), atol=1e-12
    )


def test_distance_transform_edge_cases(tb3: OccupancyGrid) -> None:
    assert np.all(np.isinf(distance_transform(np.zeros((4, 5), dtype=bool))))
    assert np.all(distance_transform(np.ones((4, 5), dtype=bool)) == 0)
    occ = tb3.occupied_mask
    np.testing.assert_allclose(
        distance_transform(occ), ndimage.distance_transform_edt(~occ), atol=1e-12
    )


# ------------------------------------------------------------------ sweep builder, pick, auto


def test_sweep_matches_the_step_by_step_reference() -> None:
    """range_steps (all cells at once, runs + gathers) equals walking each pattern per cell."""
    rng = np.random.default_rng(11)
    blocked = np.pad(rng.uniform(size=(30, 40)) < 0.15, 1, constant_values=True)
    reach = 14
    runs = np.pad(free_runs(blocked), ((0, 0), (reach, reach), (reach, reach)))
    width = runs.shape[2]
    rows, cols = np.nonzero(~blocked)
    cells = (rows + reach) * width + (cols + reach)
    for _ in range(40):
        fx, fy = rng.uniform(0.01, 0.99, 2)
        theta = float(rng.uniform(0, 2 * math.pi))
        if rng.uniform() < 0.2:
            theta = float(rng.integers(8)) * math.pi / 4  # axis and diagonal headings
        pattern = traversal_pattern(fx, fy, theta, 12.0)
        fast = range_steps(runs, cells, width, pattern, theta)
        slow = [
            range_steps_reference(blocked, r, c, pattern) for r, c in zip(rows, cols, strict=True)
        ]
        np.testing.assert_array_equal(fast, slow)


def test_pick_table_matches_the_reference() -> None:
    rng = np.random.default_rng(12)
    for s, bins in ((1, 64), (2, 128)):
        table = pick_table(s, bins)
        q = PICK_CLASSES
        for _ in range(500):
            mask, cls, k = int(rng.integers(256)), int(rng.integers(q * q)), int(rng.integers(bins))
            fx, fy = (cls % q + 0.5) / q, (cls // q + 0.5) / q
            assert table[mask, cls, k] == pick_reference(s, bins, mask, fx, fy, k)


@pytest.fixture(scope="module")
def tb3_auto(tb3: OccupancyGrid, tmp_path_factory: pytest.TempPathFactory) -> LutRayCaster:
    caster = make_ray_caster(tb3, 3.5, "auto", cache_dir=tmp_path_factory.mktemp("auto"))
    assert isinstance(caster, LutRayCaster)
    return caster


@pytest.mark.timeout(300)
def test_auto_on_the_tb3_map_is_within_one_cell_for_98_percent(
    tb3: OccupancyGrid, tb3_auto: LutRayCaster
) -> None:
    """Measured here: 98.3 % within one cell of the reference (the "lut" default: 95.7 %)."""
    assert (tb3_auto.subdivisions, tb3_auto.theta_bins, tb3_auto.pick) == (2, 1024, True)
    x, y, th = sample_rays(tb3, 20000, seed=7)
    err = np.abs(tb3_auto.cast(x, y, th) - raycast_reference(tb3, x, y, th, 3.5))
    assert np.mean(err <= 0.05) >= 0.98
    assert np.mean(err <= 0.10) >= 0.99
    assert abs(tb3_auto.accuracy - np.mean(err <= 0.05)) < 0.01  # its own 4000-ray figure
    poses = np.column_stack([x[:40], y[:40], th[:40]])
    angles = np.linspace(-math.pi, math.pi, 33)
    flat = tb3_auto.cast(
        np.repeat(x[:40], 33), np.repeat(y[:40], 33), (th[:40, None] + angles).ravel()
    )
    np.testing.assert_allclose(tb3_auto.cast_poses(poses, angles).ravel(), flat, atol=1e-9)


@pytest.mark.timeout(300)
def test_pick_on_a_generated_800_by_800_office(tmp_path: Path) -> None:
    """Whole cells (what a building floor gets), 128 θ bins to keep the build short here; the
    pick lifts the share within one cell by a margin the benchmark shows at 512 bins too."""
    grid = office_map(seed=1, size=800)
    assert grid.free_mask.sum() > 250_000
    x, y, th = sample_rays(grid, 6000, seed=8)
    want = raycast_reference(grid, x, y, th, 3.5)
    share = {}
    for pick in (False, True):
        caster = make_ray_caster(
            grid,
            3.5,
            "lut",
            subdivisions=1,
            theta_bins=128,
            pick=pick,
            max_bytes=2**30,
            use_cache=False,
        )
        share[pick] = np.mean(np.abs(caster.cast(x, y, th) - want) <= grid.resolution)
    assert share[True] >= share[False] + 0.02, share
    assert share[True] >= 0.90, share


def test_auto_picks_by_map_size_and_budget(tb3: OccupancyGrid) -> None:
    big = office_map(seed=0, size=1000)
    assert big.free_mask.sum() >= 300_000
    assert choose_ray_caster(tb3, 3.5) == (
        "lut",
        {
            "subdivisions": 2,
            "theta_bins": 1024,
            "entry_bits": 8,
            "pick": True,
            "refine": False,  # 70 cells · π / 1024 < 1: the bin's rounding is small here
            "max_bytes": DEFAULT_MEMORY_BUDGET,
        },
    )
    method, kw = choose_ray_caster(big, 3.5)
    # 226 MiB of the 256 MiB default with the pick's tables
    assert (method, kw["subdivisions"], kw["theta_bins"], kw["pick"]) == ("lut", 1, 512, True)
    # the same map in 64 MiB: 128 bins would take 68 MB with the pick, 58 MB without it
    assert choose_ray_caster(big, 3.5, 64 * 2**20)[1]["theta_bins"] == 64
    assert choose_ray_caster(big, 3.5, 64 * 2**20, pick=False)[1]["theta_bins"] == 128
    small = choose_ray_caster(tb3, 3.5, 8 * 2**20)[1]
    assert (small["subdivisions"], small["theta_bins"]) == (1, 256)
    assert choose_ray_caster(tb3, 3.5, 2**20) == ("march", {})
    caster = make_ray_caster(tb3, 3.5, "auto", memory_budget_bytes=2**20)
    assert isinstance(caster, MarchRayCaster)
    assert caster.describe()["method"] == "march" and caster.accuracy == 1.0
    # a long-range lidar needs 16-bit entries (8 bits would round by more than half a cell);
    # a building floor with it: tests/test_raycast_refine.py
    assert choose_ray_caster(tb3, 30.0)[1]["entry_bits"] == 16


def test_auto_table_cache_round_trip(room: OccupancyGrid, tmp_path: Path) -> None:
    first = make_ray_caster(room, 1.0, "auto", cache_dir=tmp_path)
    assert isinstance(first, LutRayCaster) and not first.from_cache
    assert first.cache_path is not None and first.cache_path.suffix == ".npy"
    second = make_ray_caster(room, 1.0, "auto", cache_dir=tmp_path)
    assert isinstance(second, LutRayCaster) and second.from_cache
    np.testing.assert_array_equal(second._table, first._table)
    assert second.accuracy == first.accuracy
    info = second.describe()
    assert set(info) == {
        "method",
        "parameters",
        "memory_bytes",
        "build_time_s",
        "from_cache",
        "accuracy_within_one_cell",
    }
    assert info["method"] == "lut" and info["from_cache"] is True
    assert info["parameters"]["pick"] is True and info["memory_bytes"] == second.nbytes
    assert "within one cell" in second.summary()
