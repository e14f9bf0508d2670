"""CPU time per emulated LDS-01 packet in a fleet: the compiled path against the numpy one.

    .venv/bin/python benchmarks/bench_fleet_lidar.py [--rounds 5] [--robots 1,2,4,8,16]

For each fleet size N (spread start poses in the TurtleBot3 World, robots standing still) every
robot's LDS-01 emulator builds its packets in due-time order, interleaved as in the emulator
process, with readings in the past (no PTY, no event loop: ``_emit`` only, which is where a
profile of the emulator puts its time). Four ways, in the same run and interleaved round by
round so that all four see the same machine load:

- ``old``: the emulator as it was before firmware_sim/lidar_kernels.py — per packet, numpy casts
  (the worlds' ``raycast_numpy``) and the noise drawn with ``rng.choice`` (``OldPathLDS01``
  below keeps that code);
- ``new``: ``LDS01Sim`` as it is (compiled casts and noise, a revolution's random numbers drawn
  at its start);

each against the static world alone and against the fleet world (the other robots' bodies).
Figures: process CPU time per packet, median over rounds of 1 s of sensor time each (300 packets
per lidar), and what that is per robot at 300 packets/s (% of one core).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from _machine import command_line, machine_line

from drivers import lds01
from firmware_sim import lidar_kernels
from firmware_sim.fleet import EmulatedFleet, FleetConfig
from firmware_sim.lds01_sim import LDS01Sim
from firmware_sim.lidar_noise import MAX, SHORT, LidarNoise, lds01_intensity

PACKETS_PER_S = 300  # 60 packets a revolution at 5 revolutions a second


def _old_apply(
    noise: LidarNoise, z_star: np.ndarray, rng: np.random.Generator, z_max: float, z_min: float
) -> np.ndarray:
    """LidarNoise.apply as it was: the component by rng.choice, per call."""
    n = z_star.shape[0]
    if noise.is_off:
        z, kind = z_star.copy(), np.zeros(n, dtype=np.int64)
    else:
        p = [noise.p_hit, noise.p_short, noise.p_max, noise.p_rand]
        kind = rng.choice(4, size=n, p=p)
        z = z_star + noise.sigma_hit * rng.standard_normal(n)
        short = kind == SHORT
        if short.any():
            top = np.minimum(z_star[short], z_max)
            u = rng.random(short.sum())
            lam = noise.lambda_short
            z[short] = -np.log1p(-u * -np.expm1(-lam * top)) / lam
        z[kind == MAX] = z_max
        rand = kind == 3
        z[rand] = rng.uniform(0.0, z_max, rand.sum())
    with np.errstate(invalid="ignore"):
        out_of_range = ~((z >= z_min) & (z <= z_max))
    z[out_of_range | (kind == MAX)] = 0.0
    return z


class OldPathLDS01(LDS01Sim):
    """The emulated LDS-01's packet as it was built before the compiled kernels."""

    def _new_revolution(self, start: float) -> None:
        self._rev_start = start
        jitter = self.rpm_jitter * float(self.rng.standard_normal()) if self.rpm_jitter else 0.0
        self._rev_rpm = min(max(self.rpm + jitter, self.rpm - 10.0), self.rpm + 10.0)
        self.revolution_starts = [*self.revolution_starts[-9:], start]

    def _emit(self) -> bytes:
        n, dt = self._packet, self._reading_dt
        k = lds01.READINGS_PER_PACKET * n + np.arange(lds01.READINGS_PER_PACKET)
        times = self._rev_start + k * dt
        angles = np.radians(lds01.READINGS_PER_REVOLUTION - 1 - k)
        poses = np.array([self.robot.pose_at(float(t)) for t in times])
        x, y, yaw = poses[:, 0], poses[:, 1], poses[:, 2]
        c, s = np.cos(yaw), np.sin(yaw)
        ox = x + self.model.lidar_offset_x_m * c
        oy = y + self.model.lidar_offset_x_m * s
        cast = self.world.raycast_numpy  # type: ignore[attr-defined]
        z_star = np.asarray(cast(ox, oy, yaw + angles, lds01.RANGE_MAX_M + 1.0, times))
        z = _old_apply(self.noise, z_star, self.rng, lds01.RANGE_MAX_M, lds01.RANGE_MIN_M)
        mm = np.clip(np.rint(z * 1000.0), 0, 0xFFFF).astype(np.int64)
        packet = lds01.encode_packet(
            n,
            round(self._rev_rpm * 10),
            mm.tolist(),
            lds01_intensity(mm / 1000.0, self.rng).tolist(),
        )
        self._packet += 1
        if self._packet == lds01.PACKETS_PER_REVOLUTION:
            self._packet = 0
            self.revolutions += 1
            self._new_revolution(self._rev_start + 60.0 / self._rev_rpm)
        return packet


def lidars(n: int, see_robots: bool, old: bool, link_dir: Path) -> list[LDS01Sim]:
    fleet = EmulatedFleet(FleetConfig(link_dir, robots=n, opencr=False, lidar=False))
    start = time.time() - 30.0  # every reading of every round lies in the past
    kind = OldPathLDS01 if old else LDS01Sim
    out = []
    for i, emu in enumerate(fleet.robots.values()):
        world = emu.world if see_robots else fleet.world.base
        lidar = kind(emu.robot, world, link_dir / f"unused{i}", model=emu.model)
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
    lidar_kernels.warm_up()
    ways = [("old", "static"), ("new", "static"), ("old", "fleet"), ("new", "fleet")]
    print(
        "robots | µs/packet static world: old / new | fleet world: old / new | speed-up (fleet)"
        " | CPU per robot at 300 packets/s (fleet): old / new"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(v) for v in args.robots.split(",")):
            groups = {
                (o, w): lidars(n, w == "fleet", o == "old", Path(tmp) / f"{o}{w}{n}")
                for o, w in ways
            }
            times: dict[tuple[str, str], list[float]] = {key: [] for key in ways}
            for _ in range(args.rounds):
                for key in ways:
                    times[key].append(one_round(groups[key]))
            med = {key: statistics.median(v) for key, v in times.items()}
            old, new = med["old", "fleet"], med["new", "fleet"]
            print(
                f"{n:6d} | {med['old', 'static']:9.0f} / {med['new', 'static']:4.0f} "
                f"| {old:7.0f} / {new:4.0f} | {old / new:5.1f}x "
                f"| {old * PACKETS_PER_S / 1e4:5.1f} % / {new * PACKETS_PER_S / 1e4:4.1f} %"
            )
    print(f"load after: {machine_line(load=True).rsplit('load ', 1)[1]}")


if __name__ == "__main__":
    main()
