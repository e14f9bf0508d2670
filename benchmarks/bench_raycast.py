"""Ray-casting benchmark: rays/s, build time, memory and error of each method.

    .venv/bin/python benchmarks/bench_raycast.py [--maps turtlebot3_world office aces]
        [--poses 2000] [--beams 60] [--repeats 7] [--max-range 3.5] [--budget-mb 256]

Maps: a built-in map by name; ``office`` — estimator.raycast.office_map(seed 0), a 1000 × 1000
office floor at 5 cm generated here (``office:SEED:SIZE`` for others); ``aces`` — the ACES
building map made from the shipped log by ``tb3-bridge map-from-log`` (built once into the
ray-casting cache folder, then reused); or a MAP.yaml path.

Rays are cast the way the beam model casts them (casters timed in turns, one call each per
round, medians of the rounds): M poses at uniformly random points of
free cells × B beams evenly spaced over 360°. Build times are measured without the disk
cache (a fresh build) and with it (a second construction loads the cached table).
The error columns compare each method with ``raycast_reference`` on 20 000 random rays.
Baselines in the same run: the loop reference, the exact traversal, marching, and the LUT
as the service built it before "auto" (``"lut"`` defaults: 64 MiB, 16-bit entries).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the targets are stated
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line  # noqa: E402

from estimator.maps import OccupancyGrid, builtin_map_path, load_map  # noqa: E402
from estimator.raycast import (  # noqa: E402
    LutRayCaster,
    RayCaster,
    choose_ray_caster,
    default_cache_dir,
    make_ray_caster,
    office_map,
    raycast_reference,
)
from estimator.sensors import BeamModel, BeamModelParams, LikelihoodFieldModel  # noqa: E402


def random_poses(grid: OccupancyGrid, n: int, rng: np.random.Generator) -> np.ndarray:
    centres = grid.free_cell_centers()
    half = grid.resolution / 2
    p = centres[rng.integers(len(centres), size=n)] + rng.uniform(-half, half, (n, 2))
    return np.column_stack([p, rng.uniform(-math.pi, math.pi, n)])


def median_time(fn, repeats: int) -> float:  # type: ignore[no-untyped-def]
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def error_rays(grid: OccupancyGrid, max_range: float) -> tuple[np.ndarray, np.ndarray]:
    """20 000 random rays (poses (N, 3)) and their ranges by ``raycast_reference``, once per map."""
    p = random_poses(grid, 20_000, np.random.default_rng(1))
    return p, raycast_reference(grid, p[:, 0], p[:, 1], p[:, 2], max_range)


def error_stats(grid: OccupancyGrid, caster: RayCaster, rays: tuple[np.ndarray, np.ndarray]) -> str:
    p, want = rays
    err = np.abs(caster.cast(p[:, 0], p[:, 1], p[:, 2]) - want)
    res = grid.resolution
    return f"{100 * np.mean(err <= res):5.1f} % | {100 * np.mean(err <= 2 * res):5.1f} % | {1000 * np.median(err):6.2f}"


def load_bench_map(name: str) -> OccupancyGrid:
    """A built-in map, ``office[:SEED[:SIZE]]``, ``aces`` (map-from-log, cached) or a MAP.yaml."""
    if name.startswith("office"):
        _, seed, size = (name.split(":") + ["0", "1000"])[:3] if ":" in name else ("", "0", "1000")
        return office_map(int(seed), int(size))
    if name == "aces":
        path = default_cache_dir() / "maps" / "aces.yaml"
        if not path.is_file():
            from bridge.cli import main as tb3_bridge  # the benchmark builds it as a user would

            path.parent.mkdir(parents=True, exist_ok=True)
            log = Path(__file__).resolve().parents[1] / "data/logs/aces/aces-corrected.log.gz"
            print(f"building the ACES map: tb3-bridge map-from-log {log} --out {path}")
            if tb3_bridge(["map-from-log", str(log), "--out", str(path)]) != 0:
                raise SystemExit("map-from-log failed")
        return load_map(path)
    if name.endswith(".yaml"):
        return load_map(name)
    return load_map(builtin_map_path(name))


def variants(args: argparse.Namespace, cache: Path) -> list[tuple[str, str, dict[str, Any]]]:
    """(label, method, keywords) of each caster measured on every map, baselines first."""
    budget = int(args.budget_mb * 2**20)
    return [
        ("exact", "exact", {}),
        ("march", "march", {}),
        (
            "lut, the service's before (64 MiB, 16-bit)",
            "lut",
            {"entry_bits": 16, "cache_dir": cache},
        ),
        (
            f"auto ({args.budget_mb:g} MiB)",
            "auto",
            {"memory_budget_bytes": budget, "cache_dir": cache},
        ),
    ]


def bench_map(name: str, args: argparse.Namespace, cache: Path) -> list[str]:
    grid = load_bench_map(name)
    chosen, layout = choose_ray_caster(grid, args.max_range, int(args.budget_mb * 2**20))
    extra = []
    if chosen == "lut":  # what the pick and the refinement buy and cost: auto's layout without
        if layout["refine"]:
            label = "auto's layout without the refinement"
            extra.append((label, "lut", {**layout, "refine": False, "cache_dir": cache}))
        flipped = not layout["pick"]
        label = f"auto's layout {'with' if flipped else 'without'} the pick"
        extra.append(
            (label, "lut", {**layout, "pick": flipped, "refine": False, "cache_dir": cache})
        )
    free = int(grid.free_mask.sum())
    label_map = f"{name} ({grid.width}×{grid.height}, {free} free)"
    rng = np.random.default_rng(0)
    poses = random_poses(grid, args.poses, rng)
    angles = np.arange(args.beams) * (2 * math.pi / args.beams)
    n_rays = args.poses * args.beams
    rows = []
    ref_poses = poses[: max(1, 20_000 // args.beams)]
    t_ref = median_time(lambda: _cast_reference(grid, ref_poses, angles, args.max_range), 1)
    ref_rate = ref_poses.shape[0] * args.beams / t_ref
    rows.append(
        f"| {label_map} | reference (loop) | – | – | – | {ref_rate / 1e6:7.3f} (wall) | {1e3 * n_rays / ref_rate:8.1f} "
        "| 100.0 % | 100.0 % |   0.00 |"
    )
    print(rows[-1], flush=True)
    built = []
    for label, method, kw in variants(args, cache) + extra:
        t0, c0 = time.perf_counter(), time.process_time()
        # the cache folder is new for this run: a table's first construction builds it
        caster = make_ray_caster(grid, args.max_range, method, **kw)
        build = f"{time.perf_counter() - t0:.2f} / {time.process_time() - c0:.2f}"
        cached = "–"
        if isinstance(caster, LutRayCaster):
            t0 = time.perf_counter()
            again = make_ray_caster(grid, args.max_range, method, **kw)
            cached = f"{time.perf_counter() - t0:.3f}" if again.from_cache else "not cached"
            label += (
                f": s={caster.subdivisions}, {caster.theta_bins} θ bins, {caster.entry_bits}-bit"
            )
            label += ", pick" if caster.pick else ""
            label += ", refined" if caster.refine else ""
        elif method == "auto":
            label += f": {caster.method}"
        built.append((label, caster, build, cached))
        print(f"  built {label} in {build} s (wall / CPU)", flush=True)
    # timed in turns (one call of each caster per round), so a load change on this shared
    # machine hits every method alike; the median of the rounds per caster, by the wall
    # clock and by this process's CPU time (what the cast cost, without waiting for a core)
    rays = error_rays(grid, args.max_range)
    times: list[list[tuple[float, float]]] = [[] for _ in built]
    for _ in range(args.repeats):
        for n, (_, caster, _, _) in enumerate(built):
            t0, c0 = time.perf_counter(), time.process_time()
            caster.cast_poses(poses, angles)
            times[n].append((time.perf_counter() - t0, time.process_time() - c0))
    for label, caster, _, _ in built:
        if isinstance(caster, LutRayCaster) and caster.refine:
            before = caster.rays_marched
            caster.cast_poses(poses, angles)
            share = (caster.rays_marched - before) / n_rays
            print(
                f"  {label}: {100 * share:.1f} % of the rays marched (the two bins did not settle them)"
            )
    for (label, caster, build, cached), ts in zip(built, times, strict=True):
        t = float(np.median([w for w, _ in ts]))
        cpu = float(np.median([c for _, c in ts]))
        rows.append(
            f"| {label_map} | {label} | {build} | {cached} | {caster.nbytes / 2**20:.1f} "
            f"| {n_rays / t / 1e6:6.2f} / {n_rays / max(cpu, 1e-9) / 1e6:6.2f} "
            f"| {1e3 * t:8.2f} | {error_stats(grid, caster, rays)} |"
        )
        print(rows[-1], flush=True)
    return rows


def _cast_reference(
    grid: OccupancyGrid, poses: np.ndarray, angles: np.ndarray, max_range: float
) -> np.ndarray:
    th = (poses[:, 2:3] + angles[None, :]).ravel()
    b = angles.size
    return raycast_reference(
        grid, np.repeat(poses[:, 0], b), np.repeat(poses[:, 1], b), th, max_range
    )


def bench_sensor_models(args: argparse.Namespace, cache: Path) -> list[str]:
    """ms per weighting step (z* + densities + sum of logs) of each sensor model on the TB3 map."""
    grid = load_map(builtin_map_path("turtlebot3_world"))
    rng = np.random.default_rng(2)
    params = BeamModelParams(max_range=args.max_range)
    caster = make_ray_caster(grid, args.max_range, "lut", cache_dir=cache)
    scan_angles = np.arange(360) * (2 * math.pi / 360)
    truth = random_poses(grid, 1, rng)
    ranges = caster.cast_poses(truth, scan_angles)[0]
    ranges[ranges >= args.max_range] = 0.0  # as the LDS reports no return
    rows = []
    for m in (500, 2000, 10000):
        poses = random_poses(grid, m, rng)
        for beams in (60, 180):
            models = {
                "beam (LUT z*, 5 mm log table)": BeamModel(
                    grid, params, caster, (-0.032, 0, 0), max_beams=beams
                ),
                "beam (LUT z*, exact densities)": BeamModel(
                    grid, params, caster, (-0.032, 0, 0), max_beams=beams, table_step=None
                ),
                "likelihood field": LikelihoodFieldModel(
                    grid, params, (-0.032, 0, 0), max_beams=beams
                ),
            }
            for name, model in models.items():
                t = median_time(
                    lambda mo=model, ps=poses: mo.log_likelihood(ps, ranges, scan_angles),
                    args.repeats,
                )
                rows.append(f"| {name} | {m} | {beams} | {1e3 * t:8.2f} |")
                print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--maps", nargs="+", default=["turtlebot3_world", "office", "aces"])
    ap.add_argument("--budget-mb", type=float, default=256.0, help="memory budget of 'auto'")
    ap.add_argument("--skip-sensor-models", action="store_true")
    ap.add_argument("--poses", type=int, default=2000)
    ap.add_argument("--beams", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--max-range", type=float, default=3.5)
    args = ap.parse_args()
    print(machine_line(numpy=True, load=True))
    print(f"command: {' '.join(shlex.quote(a) for a in [sys.executable, *sys.argv])}")
    print(
        f"rays: {args.poses} poses × {args.beams} beams, max range {args.max_range} m, median of {args.repeats}\n"
    )
    header = (
        "| map | method | build s fresh (wall / CPU) | build s (cached) | memory MiB | Mrays/s (wall / CPU) | ms per "
        f"{args.poses}×{args.beams} | within 1 cell | within 2 cells | median error mm |"
    )
    print(header)
    print("|" + "---|" * 10)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-raycast-") as cache:
        for name in args.maps:
            rows += bench_map(name, args, Path(cache))
        sensor_header = "| sensor model | particles | beams | ms per weighting |\n|---|---|---|---|"
        sensor_rows = []
        if not args.skip_sensor_models:
            print("\n" + sensor_header)
            sensor_rows = bench_sensor_models(args, Path(cache))
    print(f"\nload average at the end: {os.getloadavg()[0]:.2f} (the machine is shared)")
    print("\n" + header + "\n" + "|" + "---|" * 10 + "\n" + "\n".join(rows))
    if sensor_rows:
        print("\n" + sensor_header + "\n" + "\n".join(sensor_rows))


if __name__ == "__main__":
    main()
