"""Replay speed on the ACES log: scans per second for N particles × B beams, median of repeats.

    .venv/bin/python benchmarks/bench_replay.py [--particles 2000] [--beams 60] [--scans 150]
        [--repeats 3] [--casters auto march] [--jobs-study 4]

The map is built from the SLAM-corrected CARMEN log (as ``tb3-bridge map-from-log`` does:
0.05 m, 15 m usable range); each repeat replays the same ``--scans`` scans of the raw bag from
the first corrected pose with the replay's MCL (tb3-bridge replay's defaults: beam model with
z_max = the scan's 50 m range_max). ``--casters``: the ray casters to compare, timed in turns
within each repeat, so a change in the shared machine's load hits all of them alike —
"auto" (what replay uses) against "march" (exact distance-transform marching, what "auto"
chose for a 50 m lidar on this map before the refined table). Set-up (reading the bag,
building the map and the ray caster, or loading it from the disk cache) is timed apart; the
CPU rate counts this process's CPU time from the first scan's end to the last's.

``--jobs-study N``: N seeds replayed as one parameter study (bridge/offline/replay_jobs.py)
with --jobs 1 and then --jobs 2 (in turns, ``--repeats`` times): the study's wall time and
the speed-up of two processes on this machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from dataclasses import replace
from pathlib import Path

from _machine import command_line, machine_line

from bridge.logs.readers import read_log
from bridge.offline.replay import ReplayOptions, replay_log
from bridge.offline.replay_jobs import job_specs, run_jobs
from estimator.mapping import occupancy_grid_mapping
from estimator.maps import OccupancyGrid

ACES = Path(__file__).resolve().parents[1] / "data" / "logs" / "aces"
FIRST_CORRECTED_POSE = (0.89706, -0.180771, -0.454003)  # aces-corrected.log.gz, first FLASER
START_S = 20.9  # that pose's scan, seconds after the bag's first scan (NOTICE: +70.18 s)


def aces_map() -> OccupancyGrid:
    log = read_log(ACES / "aces-corrected.log.gz")
    assert log.scan_poses is not None
    m = occupancy_grid_mapping(
        log.scan_poses,
        [s.ranges for s in log.scans],
        [s.angles() for s in log.scans],
        max_range=50.0,
        usable_range=15.0,
        resolution=0.05,
    )
    return OccupancyGrid(m.trinary(), m.resolution, (m.origin[0], m.origin[1], 0.0))


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def bench_casters(
    log: object, grid: OccupancyGrid, opts: ReplayOptions, args: argparse.Namespace
) -> None:
    rates: dict[str, list[float]] = {c: [] for c in args.casters}
    rtfs: dict[str, list[float]] = {c: [] for c in args.casters}
    cpu_rates: dict[str, list[float]] = {c: [] for c in args.casters}
    summaries: dict[str, str] = {}
    for k in range(args.repeats):
        order = args.casters if k % 2 == 0 else args.casters[::-1]
        for caster in order:
            t = time.perf_counter()
            cpu_at: list[float] = []  # CPU time after the first and the last scan

            def mark(done: int, total: int, _log_s: float, at: list[float] = cpu_at) -> None:
                if done in (1, total):
                    at.append(time.process_time())

            res = replay_log(log, grid, replace(opts, seed=k, ray_caster=caster), mark)  # type: ignore[arg-type]
            setup = time.perf_counter() - t - res.wall_time_s
            rates[caster].append(res.scans_per_s)
            rtfs[caster].append(res.real_time_factor)
            cpu_rates[caster].append((res.scans_used - 1) / max(cpu_at[-1] - cpu_at[0], 1e-9))
            summaries[caster] = res.ray_caster
            print(
                f"  repeat {k} {caster}: {res.scans_used} scans in {res.wall_time_s:.2f} s = "
                f"{res.scans_per_s:.1f} scans/s ({res.real_time_factor:.2f}x real time; set-up "
                f"{setup:.2f} s); CPU {cpu_rates[caster][-1]:.1f} scans/s — load {_load()}",
                flush=True,
            )
    print(f"\nload average at the end: {_load()} (2 cores shared)")
    print(
        f"| ray caster | scans/s, wall | scans/s, CPU | × real time | (ACES, {args.particles} × {args.beams}) |"
    )
    print("|---|---:|---:|---:|---|")
    for caster in args.casters:
        wall = statistics.median(rates[caster])
        print(
            f"| {caster} | {wall:.1f} | {statistics.median(cpu_rates[caster]):.1f} | "
            f"{statistics.median(rtfs[caster]):.2f} | {summaries[caster]} |"
        )


def bench_jobs(
    log: object, grid: OccupancyGrid, opts: ReplayOptions, args: argparse.Namespace
) -> None:
    specs = job_specs(list(range(args.jobs_study)), [])
    walls: dict[int, list[float]] = {1: [], 2: []}
    for k in range(args.repeats):
        for jobs in (1, 2) if k % 2 == 0 else (2, 1):
            t = time.perf_counter()
            results = run_jobs(log, grid, opts, specs, jobs)  # type: ignore[arg-type]
            walls[jobs].append(time.perf_counter() - t)
            rates = [r.result.scans_per_s for r in results if r.result is not None]
            print(
                f"  repeat {k}, --jobs {jobs}: {len(specs)} replays in {walls[jobs][-1]:.1f} s "
                f"(each {min(rates):.1f}-{max(rates):.1f} scans/s) — load {_load()}",
                flush=True,
            )
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    print(
        f"study of {len(specs)} seeds × {opts.duration:.0f} s of log: --jobs 1 {one:.1f} s, "
        f"--jobs 2 {two:.1f} s: {one / two:.2f}× faster on {os.cpu_count()} CPUs — load {_load()}"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--beams", type=int, default=60)
    ap.add_argument("--scans", type=int, default=150, help="scans per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-range", type=float, default=None, help="z_max (default: range_max)")
    ap.add_argument("--casters", nargs="+", default=["auto", "march"])
    ap.add_argument("--jobs-study", type=int, default=0, metavar="N", help="N seeds, --jobs 1 vs 2")
    args = ap.parse_args()
    print(machine_line(load=True))
    print(command_line())
    t0 = time.perf_counter()
    log = read_log(ACES / "aces.orig.bag")
    t1 = time.perf_counter()
    grid = aces_map()
    t2 = time.perf_counter()
    print(
        f"set-up: bag {t1 - t0:.2f} s ({len(log.scans)} scans), map {t2 - t1:.2f} s "
        f"({grid.width}×{grid.height}, {int(grid.free_mask.sum())} free cells)"
    )
    args.scan_period = (log.scans[-1].stamp - log.scans[0].stamp) / (len(log.scans) - 1)
    print(f"the log's scans come at {1 / args.scan_period:.2f} Hz")
    opts = ReplayOptions(
        initial_pose=FIRST_CORRECTED_POSE,
        particles=args.particles,
        beams=args.beams,
        start=START_S,
        duration=args.scans * args.scan_period,
        max_range=args.max_range,
    )
    if args.jobs_study:
        bench_jobs(log, grid, opts, args)
    else:
        bench_casters(log, grid, opts, args)


if __name__ == "__main__":
    main()
