"""What seeing the other robots costs an emulated lidar: CPU time per LDS-01 packet in a fleet.

    .venv/bin/python benchmarks/bench_fleet_lidar.py [--rounds 5] [--robots 1,2,4,8,16]

For each fleet size N (spread start poses in the TurtleBot3 World, robots standing still) every
robot's LDS-01 emulator builds its packets in due-time order, interleaved as in the emulator
process, with readings in the past (no PTY, no event loop: ``_emit`` only). Baseline, in the
same run: the same N lidars casting against the static world alone. Figures: process CPU time
per packet, median over rounds of 1 s of sensor time each (300 packets per lidar).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from _machine import command_line, machine_line

from firmware_sim.fleet import EmulatedFleet, FleetConfig
from firmware_sim.lds01_sim import LDS01Sim


def lidars(n: int, see_robots: bool, link_dir: Path) -> list[LDS01Sim]:
    fleet = EmulatedFleet(FleetConfig(link_dir, robots=n, opencr=False, lidar=False))
    start = time.time() - 30.0  # every reading of every round lies in the past
    out = []
    for i, emu in enumerate(fleet.robots.values()):
        world = emu.world if see_robots else fleet.world.base
        lidar = LDS01Sim(emu.robot, world, link_dir / f"unused{i}", model=emu.model)
        lidar._anchor(start)
        out.append(lidar)
    return out


def one_round(group: list[LDS01Sim]) -> float:
    """CPU µs per packet over 1 s of sensor time of every lidar in ``group``."""
    end = group[0]._rev_start + 1.0
    packets, cpu = 0, time.process_time()
    while True:
        lidar = min(group, key=lambda x: x._next_due())
        if lidar._next_due() > end:
            break
        lidar._emit()
        packets += 1
    return (time.process_time() - cpu) / packets * 1e6


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--robots", default="1,2,4,8,16", help="fleet sizes, comma-separated")
    args = p.parse_args()
    print(machine_line(python=True, numpy=True, load=True))
    print(command_line())
    print("robots | static world only µs/packet | fleet world µs/packet | extra")
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(v) for v in args.robots.split(",")):
            static = lidars(n, False, Path(tmp) / f"s{n}")
            fleet = lidars(n, True, Path(tmp) / f"f{n}")
            base, seen = [], []
            for _ in range(args.rounds):  # interleaved, so both see the same machine load
                base.append(one_round(static))
                seen.append(one_round(fleet))
            b, s = statistics.median(base), statistics.median(seen)
            print(f"{n:6d} | {b:26.0f} | {s:21.0f} | {s - b:+.0f}")


if __name__ == "__main__":
    main()
