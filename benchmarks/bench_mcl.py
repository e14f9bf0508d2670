"""MCL benchmark: median ms per full update (predict + weight + resample).

    .venv/bin/python benchmarks/bench_mcl.py [--maps turtlebot3_world office_rplidar]
        [--particles 500 2000 10000 50000] [--beams 60 180 360] [--repeats 9] [--max-range 3.5]

One update = sample_motion_model_odometry for every particle, the beam model (LUT ray caster)
on B beams, normalisation, low-variance resampling (forced every update: resample_threshold
1.0). Particles are a tracking cloud (σ 0.2 m, 0.1 rad) around a free pose; the scan is
ray-cast exactly from that pose. The pose estimate (clustering) is timed separately. The LUT
is loaded from its disk cache (built on the first run). Single thread (OMP/BLAS = 1).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core, as the targets are stated
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import math  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line  # noqa: E402

from estimator.maps import builtin_map_path, load_map  # noqa: E402
from estimator.mcl import MCLConfig, MonteCarloLocalization  # noqa: E402
from estimator.raycast import make_ray_caster  # noqa: E402
from estimator.sensors import BeamModel, BeamModelParams  # noqa: E402


def bench_map(
    name: str, particle_counts: list[int], beam_counts: list[int], repeats: int, max_range: float
) -> list[tuple]:
    grid = load_map(builtin_map_path(name))
    t0 = time.perf_counter()
    caster = make_ray_caster(grid, max_range, "lut")
    load_s = time.perf_counter() - t0
    exact = make_ray_caster(grid, max_range, "exact")
    rng = np.random.default_rng(0)
    free = grid.free_cell_centers()
    # a pose with room around it: the free cell farthest from the map's occupied cells is overkill;
    # the median free cell is a fair, reproducible choice
    pose = np.array([*free[len(free) // 2], 0.3])
    rows = []
    for n_beams in beam_counts:
        angles = np.arange(n_beams) * (2 * math.pi / n_beams)
        scan = exact.cast_poses(pose[None], angles)[0] + 0.01 * rng.standard_normal(n_beams)
        beam = BeamModel(grid, BeamModelParams(max_range=max_range), caster, max_beams=None)
        for m in particle_counts:
            cfg = MCLConfig(particles=m, resample_threshold=1.0, alphas=(0.05,) * 4, seed=1)
            mcl = MonteCarloLocalization(grid, beam, cfg)
            mcl.initialize_gaussian(pose, np.diag([0.2**2, 0.2**2, 0.1**2]))
            odom = np.zeros(3)
            times, est_times = [], []
            n_rep = max(3, repeats if m * n_beams <= 2_000_000 else repeats // 3)
            for k in range(n_rep + 1):
                step = np.array([0.02 if k % 2 else -0.02, 0.0, 0.01])
                t0 = time.perf_counter()
                mcl.predict(odom, odom + step)
                mcl.update(scan, angles)
                mcl.resample()
                t1 = time.perf_counter()
                mcl.estimate()
                t2 = time.perf_counter()
                if k:  # the first round warms caches
                    times.append(t1 - t0)
                    est_times.append(t2 - t1)
            rows.append(
                (name, m, n_beams, 1e3 * float(np.median(times)), 1e3 * float(np.median(est_times)))
            )
            print(
                f"  {name} {m:>6} × {n_beams:>3}: {rows[-1][3]:8.2f} ms/update (estimate {rows[-1][4]:.2f} ms)",
                flush=True,
            )
    print(f"  {name}: LUT ready in {load_s:.2f} s ({caster!r})")
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--maps", nargs="+", default=["turtlebot3_world", "office_rplidar"])
    parser.add_argument("--particles", nargs="+", type=int, default=[500, 2000, 10_000, 50_000])
    parser.add_argument("--beams", nargs="+", type=int, default=[60, 180, 360])
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--max-range", type=float, default=3.5)
    args = parser.parse_args(argv)
    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(machine_line(python=True, numpy=True))
    rows = []
    for name in args.maps:
        rows += bench_map(name, args.particles, args.beams, args.repeats, args.max_range)
    print()
    print("| map | particles | beams | ms / update (median) | estimate ms |")
    print("|---|---:|---:|---:|---:|")
    for name, m, b, ms, est in rows:
        print(f"| {name} | {m} | {b} | {ms:.2f} | {est:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
