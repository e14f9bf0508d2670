"""MCL benchmark: ms per full update (predict + weight + resample), today's path against the
path before the fast kernels, timed in turns in the same run.

    .venv/bin/python benchmarks/bench_mcl.py [--maps turtlebot3_world office aces]
        [--particles 2000 10000] [--beams 60] [--repeats 15] [--max-range 3.5]
        [--profile]

One update = sample_motion_model_odometry for every particle, the beam model on B beams
(the service's sensor model: ``build_beam_model`` over ``make_ray_caster(..., "auto")``),
normalisation, low-variance resampling (forced every update: resample_threshold 1.0). The
pose estimate (clustering) is timed separately. Particles are a tracking cloud (σ 0.2 m,
0.1 rad) around a free pose; the scan is ray-cast exactly from that pose.

Baseline ("before"): the same filter with the beam model's weighting as it was before the
fast kernels — the pick's first query (LutRayCaster._pick_block_reference, float64, int64
indices) and the float64 table lookup (BeamModel.log_likelihood_reference's arithmetic),
copied here as ``BeforeBeamModel``. Both paths run on the same particles in alternating
turns, so a change in the machine's load hits both alike; the figure is the median of the
CPU time of the process (time.process_time) per round, and the wall time beside it.
``--profile``: also the median CPU ms of each stage of the fast path (motion sampling,
casting, the mixture density lookup, normalisation, resampling). Maps as in
bench_raycast.py (``office``: generated 1000 × 1000; ``aces``: from the shipped log).
Single thread (OMP/BLAS = 1).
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
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
from _machine import machine_line  # noqa: E402
from bench_raycast import load_bench_map  # noqa: E402

from bridge.service.localizer import build_beam_model  # noqa: E402
from estimator.mcl import MCLConfig, MonteCarloLocalization  # noqa: E402
from estimator.mcl.resampling import low_variance_resample, normalize_log_weights  # noqa: E402
from estimator.motion.odometry import sample_motion_model_odometry  # noqa: E402
from estimator.raycast import LutRayCaster, make_ray_caster  # noqa: E402
from estimator.sensors import BeamModel  # noqa: E402
from estimator.sensors.beam import sensor_poses  # noqa: E402

LASER = (-0.032, 0.0, 0.0)  # TurtleBot3 burger


class BeforeBeamModel:
    """The beam model's weighting before the fast kernels (the baseline): float64 z* from the
    pick's first query, np.rint bins and int64 indices into the log-density table."""

    def __init__(self, model: BeamModel) -> None:
        self.model = model

    def log_likelihood(self, particles: np.ndarray, ranges: Any, angles: Any) -> np.ndarray:
        m = self.model
        z, a = m.select(ranges, angles)
        caster, table = m.caster, m._table
        assert table is not None and isinstance(caster, LutRayCaster)
        offsets = table.row_offsets(z, m.params.max_range)[None, :]
        poses = sensor_poses(particles, m.laser_pose)
        out = np.zeros(particles.shape[0])
        block = max(1, (1 << 17) // z.size)
        for start in range(0, poses.shape[0], block):
            p = poses[start : start + block]
            u, v = caster.grid.world_to_grid(p[:, 0], p[:, 1])
            if caster.pick:
                phi = p[:, 2] - caster.grid.origin[2]
                z_star = caster._pick_block_reference(u + 1.0, v + 1.0, phi, a)
            else:
                z_star = caster._cast_poses_block(p, a)
            out[start : start + block] = table.lookup(offsets, z_star).sum(axis=1, dtype=np.float64)
        return out


def _filter(grid: Any, model: Any, m: int, pose: np.ndarray) -> MonteCarloLocalization:
    cfg = MCLConfig(particles=m, resample_threshold=1.0, alphas=(0.05,) * 4, seed=1)
    mcl = MonteCarloLocalization(grid, model, cfg)
    mcl.initialize_gaussian(pose, np.diag([0.2**2, 0.2**2, 0.1**2]))
    return mcl


def _update(mcl: MonteCarloLocalization, k: int, scan: np.ndarray, angles: np.ndarray) -> None:
    odom = np.zeros(3)
    step = np.array([0.02 if k % 2 else -0.02, 0.0, 0.01])
    mcl.predict(odom, odom + step)
    mcl.update(scan, angles)
    mcl.resample()


def _timed(fn: Any) -> tuple[float, float]:
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - w0


def stage_profile(
    model: BeamModel, mcl: MonteCarloLocalization, scan: np.ndarray, angles: np.ndarray, n: int
) -> str:
    """Median CPU ms of each stage, on the filter's current particles: motion sampling, the
    beam selection and sensor poses, casting alone (before: the pick's first query; now: the
    compiled one), the mixture density (before: the float64 table lookup and sum; now fused
    into the cast: "weight" is both), normalisation, resampling, the estimate."""
    rng = np.random.default_rng(3)
    p = mcl.particles.copy()
    m = p.shape[0]
    z, a = model.select(scan, angles)
    poses = sensor_poses(p, model.laser_pose)
    table, caster = model._table, model.caster
    assert table is not None and isinstance(caster, LutRayCaster)
    offsets = table.row_offsets(z, model.params.max_range)[None, :]
    u, v = caster.grid.world_to_grid(poses[:, 0], poses[:, 1])
    grid_args = (u + 1.0, v + 1.0, poses[:, 2] - caster.grid.origin[2], a)
    z_before = caster._pick_block_reference(*grid_args)
    log_w = rng.standard_normal(m)
    stages = {
        "motion": lambda: sample_motion_model_odometry(
            (np.zeros(3), np.array([0.02, 0.0, 0.01])), p, (0.05,) * 4, rng
        ),
        "select+poses": lambda: (model.select(scan, angles), sensor_poses(p, model.laser_pose)),
        "before: cast": lambda: caster._pick_block_reference(*grid_args),
        "before: density": lambda: table.lookup(offsets, z_before).sum(axis=1),
        "now: cast only": lambda: caster.cast_poses(poses, a),
        "now: weight (cast+density)": lambda: model.log_likelihood(p, scan, angles),
        "normalise": lambda: normalize_log_weights(log_w),
        "resample": lambda: low_variance_resample(np.full(m, 1.0 / m), rng),
        "estimate": mcl.estimate,
    }
    med = {k: 1e3 * float(np.median([_timed(f)[0] for _ in range(n)])) for k, f in stages.items()}
    return ", ".join(f"{k} {v:.2f}" for k, v in med.items())


def bench_map(name: str, args: argparse.Namespace) -> list[tuple]:
    grid = load_bench_map(name)
    caster = make_ray_caster(grid, args.max_range, "auto")
    exact = make_ray_caster(grid, args.max_range, "exact")
    rng = np.random.default_rng(0)
    free = grid.free_cell_centers()
    pose = np.array([*free[len(free) // 2], 0.3])
    print(f"  {name}: {caster.summary()}")
    rows = []
    for n_beams in args.beams:
        angles = np.arange(n_beams) * (2 * math.pi / n_beams)
        scan = exact.cast_poses(pose[None], angles)[0] + 0.01 * rng.standard_normal(n_beams)
        model = build_beam_model(
            grid,
            caster,
            laser_pose=LASER,
            range_min=0.0,
            max_range=args.max_range,
            max_beams=n_beams,
        )
        for m in args.particles:
            fast, before = (
                _filter(grid, model, m, pose),
                _filter(grid, BeforeBeamModel(model), m, pose),
            )
            t: dict[str, list[tuple[float, float]]] = {"fast": [], "before": []}
            est: list[float] = []
            for k in range(args.repeats + 1):
                order = [("fast", fast), ("before", before)]
                for label, mcl in order if k % 2 else order[::-1]:
                    cpu_wall = _timed(lambda f=mcl, k=k, s=scan, a=angles: _update(f, k, s, a))
                    if k:  # the first round warms caches
                        t[label].append(cpu_wall)
                if k:
                    est.append(_timed(fast.estimate)[0])
            med = {lab: np.median(np.array(v), axis=0) * 1e3 for lab, v in t.items()}
            rows.append(
                (name, m, n_beams, *med["fast"], *med["before"], 1e3 * float(np.median(est)))
            )
            r = rows[-1]
            print(
                f"  {name} {m:>6} × {n_beams:>3}: {r[3]:7.2f} ms CPU ({r[4]:.2f} wall) vs before "
                f"{r[5]:7.2f} ({r[6]:.2f} wall): {r[5] / r[3]:.2f}× — load {os.getloadavg()[0]:.1f}",
                flush=True,
            )
            if args.profile:
                print(
                    f"    stages (CPU ms): {stage_profile(model, fast, scan, angles, args.repeats)}"
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--maps", nargs="+", default=["turtlebot3_world", "office", "aces"])
    parser.add_argument("--particles", nargs="+", type=int, default=[2000, 10_000])
    parser.add_argument("--beams", nargs="+", type=int, default=[60])
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--max-range", type=float, default=3.5)
    parser.add_argument(
        "--profile", action="store_true", help="per-stage CPU time of the fast path"
    )
    args = parser.parse_args(argv)
    print(f"command: {shlex.join([sys.executable, *sys.argv])}")
    print(machine_line(python=True, numpy=True, load=True))
    rows = []
    for name in args.maps:
        rows += bench_map(name, args)
    print()
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (2 cores shared)")
    print(
        "| map | particles | beams | ms / update, CPU (wall) | before, CPU (wall) | speed-up (CPU) | estimate ms |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name, m, b, fc, fw, bc, bw, est in rows:
        print(
            f"| {name} | {m} | {b} | {fc:.2f} ({fw:.2f}) | {bc:.2f} ({bw:.2f}) | {bc / fc:.2f}× | {est:.2f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
