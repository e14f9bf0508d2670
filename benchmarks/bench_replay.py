"""Replay speed on the ACES log: scans per second for N particles × B beams, median of repeats.

    .venv/bin/python benchmarks/bench_replay.py [--particles 2000] [--beams 60] [--scans 150]
        [--repeats 3]

The map is built from the SLAM-corrected CARMEN log (as ``tb3-bridge map-from-log`` does:
0.05 m, 15 m usable range); each repeat replays the same ``--scans`` scans of the raw bag from
the first corrected pose with the replay's MCL (tb3-bridge replay's defaults: beam model with
z_max = the scan's 50 m range_max, distance-transform ray marching on this 300k-free-cell
map). Set-up (reading the bag, building the map and the ray caster) is timed apart.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--particles", type=int, default=2000)
    ap.add_argument("--beams", type=int, default=60)
    ap.add_argument("--scans", type=int, default=150, help="scans per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--max-range", type=float, default=None, help="z_max (default: range_max)")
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
    scan_period = (log.scans[-1].stamp - log.scans[0].stamp) / (len(log.scans) - 1)
    opts = ReplayOptions(
        initial_pose=FIRST_CORRECTED_POSE,
        particles=args.particles,
        beams=args.beams,
        start=START_S,
        duration=args.scans * scan_period,
        max_range=args.max_range,
    )
    rates, rtfs, cpu_rates = [], [], []
    for k in range(args.repeats):
        t, c = time.perf_counter(), time.process_time()
        res = replay_log(log, grid, replace(opts, seed=k))
        cpu = time.process_time() - c
        setup = time.perf_counter() - t - res.wall_time_s
        rates.append(res.scans_per_s)
        rtfs.append(res.real_time_factor)
        cpu_rates.append(res.scans_used / cpu)
        print(
            f"  repeat {k}: {res.scans_used} scans in {res.wall_time_s:.2f} s = "
            f"{res.scans_per_s:.1f} scans/s ({res.real_time_factor:.2f}x real time; "
            f"filter set-up {setup:.2f} s); by CPU time incl. set-up {cpu_rates[-1]:.1f} "
            f"scans/s — load {os.getloadavg()[0]:.1f}"
        )
    print(
        f"ACES replay, {args.particles} particles × {args.beams} beams: median "
        f"{statistics.median(rates):.1f} scans/s, {statistics.median(rtfs):.2f}x real time "
        f"(the log's scans come at {1 / scan_period:.2f} Hz); by CPU time "
        f"{statistics.median(cpu_rates):.1f} scans/s"
    )


if __name__ == "__main__":
    main()
