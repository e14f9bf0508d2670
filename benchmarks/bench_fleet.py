"""How far a fleet scales on this machine: N robots through one Zenoh router.

    .venv/bin/python benchmarks/bench_fleet.py [--robots 1,2,4,8,12,16] [--window 10]
        [--modes processes,sim] [--particles N]
    .venv/bin/python benchmarks/bench_fleet.py --key-bytes   # bytes/s per key of one robot

For each N, in a fresh set of processes on loopback (multicast scouting off):

- ``processes``: ``tb3-bridge router``, one ``python -m firmware_sim --robots N`` (N robots in
  one world), N ``tb3-bridge run --zenoh-mode client`` bridges (each starting from its robot's
  true pose);
- ``sim``: ``tb3-bridge router`` and one ``tb3-bridge sim --robots N`` (the patrol drives).

This script is itself a client of the router subscribed on ``*/pose``: once every robot's poses
arrive it measures ``--window`` seconds: poses per second per robot (min and median over the
robots), CPU per robot (bridges and emulator apart; ``sim`` has both in one process), the
router's CPU, and the latency from the revolution's last byte to this subscriber, p50 / p99
over every pose of every robot. The last byte is taken as the pose's stamp (the middle of its
revolution) plus half an LDS-01 revolution (0.1 s at 5 Hz); every process shares this host's
clock. CPU is utime + stime from /proc (all threads) over the window. Each mode ends with the
first N at which some robot fell below 4.5 Hz. The N = 1 row is the baseline of the same run.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import os
import re
import signal
import socket
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import zenoh
from _machine import command_line, machine_line

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))  # tests/procs.py
from procs import Proc, procs  # noqa: E402

BIN = Path(sys.executable).parent
FULL_RATE_HZ = 4.5
HALF_REVOLUTION_S = 0.1  # LDS-01 at 300 rpm
START_TIMEOUT_S = 240.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """utime + stime of every thread of ``pid`` (0 once it has gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class PoseCounter:
    """This script's client of the router: arrival times, latencies, poses and true poses
    (``NS/sim/ground_truth``) per robot."""

    def __init__(self, endpoint: str) -> None:
        doc = {
            "mode": "client",
            "connect": {"endpoints": [endpoint]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
        self.lock = threading.Lock()
        self.arrivals: dict[str, list[tuple[float, float]]] = {}  # ns -> (monotonic, latency s)
        self.poses: dict[str, list[tuple[float, float, float, float]]] = {}  # t, stamp, x, y
        self.truths: dict[str, list[tuple[float, float, float]]] = {}  # stamp, x, y
        self.subs = [
            self.session.declare_subscriber("*/pose", self._on),
            self.session.declare_subscriber("*/sim/ground_truth", self._on_truth),
        ]

    def _on(self, sample: zenoh.Sample) -> None:
        now_wall, now = time.time(), time.monotonic()
        ns = str(sample.key_expr).rsplit("/", 1)[0]
        doc = json.loads(sample.payload.to_bytes())
        stamp = doc["stamp"]
        with self.lock:
            self.arrivals.setdefault(ns, []).append((now, now_wall - stamp - HALF_REVOLUTION_S))
            self.poses.setdefault(ns, []).append((now, stamp, doc["x"], doc["y"]))

    def _on_truth(self, sample: zenoh.Sample) -> None:
        ns = str(sample.key_expr).removesuffix("/sim/ground_truth")
        doc = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.truths.setdefault(ns, []).append((doc["stamp"], doc["x"], doc["y"]))

    def since(self, t0: float) -> dict[str, list[float]]:
        with self.lock:
            return {ns: [lat for t, lat in v if t >= t0] for ns, v in self.arrivals.items()}

    def errors(self, t0: float) -> list[float]:
        """Position error (m) of every pose that arrived since t0, against the truth
        interpolated at the pose's stamp (poses with no truth on both sides left out)."""
        with self.lock:
            poses = {ns: [p for p in v if p[0] >= t0] for ns, v in self.poses.items()}
            truths = {ns: sorted(v) for ns, v in self.truths.items()}
        out = []
        for ns, got in poses.items():
            truth = truths.get(ns, [])
            stamps = [t[0] for t in truth]
            for _, stamp, x, y in got:
                i = bisect.bisect_left(stamps, stamp)
                if 0 < i < len(truth):
                    (s0, x0, y0), (s1, x1, y1) = truth[i - 1], truth[i]
                    f = (stamp - s0) / (s1 - s0) if s1 > s0 else 0.0
                    out.append(math.hypot(x - (x0 + f * (x1 - x0)), y - (y0 + f * (y1 - y0))))
        return out

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


@dataclass
class Row:
    mode: str
    robots: int
    rate_min: float
    rate_median: float
    bridge_cpu: float  # % of one core per robot (sim: bridge + emulator)
    emulator_cpu: float | None  # % per robot
    router_cpu: float
    p50_ms: float
    p99_ms: float
    err_rms_cm: float  # position error of every pose against the truth at its stamp
    err_max_cm: float


def _start_processes(
    n: int, endpoint: str, links: Path, kids: list[Proc], particles: str | None
) -> tuple[list[Proc], Proc]:
    emu = Proc(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "--link-dir",
            str(links),
            "--robots",
            str(n),
            "--world",
            _map(),
            "--zenoh-connect",
            endpoint,
            "--zenoh-multicast",
            "off",
        ]  # fmt: skip
    )
    kids.append(emu)
    emu.wait_line("ready (Ctrl-C", START_TIMEOUT_S)
    poses = {
        m.group(1): m.group(2)
        for line in emu.lines
        if (m := re.search(r"firmware_sim: (\S+) \w+ at \(([^)]*)\)", line))
    }
    bridges = []
    for name, pose in poses.items():
        argv = [
            str(BIN / "tb3-bridge"), "run", "--namespace", name,
            "--opencr", str(links / name / "opencr"), "--lidar", str(links / name / "lidar"),
            f"--initial-pose={pose.replace(' ', '')}", "--zenoh-mode", "client",
            "--zenoh-connect", endpoint, "--zenoh-multicast", "off",
        ]  # fmt: skip
        if particles:
            argv += ["--particles", particles]
        bridges.append(Proc(argv))
    kids.extend(bridges)
    return bridges, emu


def _map() -> str:
    from estimator.maps import builtin_map_path

    return str(builtin_map_path("turtlebot3_world"))


def measure(mode: str, n: int, window: float, particles: str | None) -> Row:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        procs(signal.SIGINT, timeout=30) as kids,
        tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp,
    ):
        router = Proc(
            [str(BIN / "tb3-bridge"), "router", "--listen", endpoint, "--zenoh-multicast", "off"]
        )
        kids.append(router)
        router.wait_line("listening on", START_TIMEOUT_S)
        if mode == "processes":
            bridges, emu = _start_processes(n, endpoint, Path(tmp), kids, particles)
            emulators: list[Proc] = [emu]
        else:
            argv = [
                str(BIN / "tb3-bridge"), "sim", "--robots", str(n), "--view", "off", "--json",
                "--zenoh-mode", "client", "--zenoh-connect", endpoint, "--zenoh-multicast", "off",
            ]  # fmt: skip
            if particles:
                argv += ["--particles", particles]
            bridges, emulators = [Proc(argv)], []
            kids.extend(bridges)
        counter = PoseCounter(endpoint)
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            while len([v for v in counter.since(0).values() if len(v) >= 5]) < n:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{mode} N={n}: not every robot posed in time")
                for b in bridges:
                    if b.p.poll() is not None:
                        raise RuntimeError(f"{mode} N={n}: {b.p.args!r} exited: {b.lines[-5:]}")
                time.sleep(0.2)
            time.sleep(2.0)  # past the start-up of the last ones
            watched = [router, *bridges, *emulators]
            cpu0 = {c.p.pid: cpu_seconds(c.p.pid) for c in watched}
            t0 = time.monotonic()
            time.sleep(window)
            elapsed = time.monotonic() - t0
            cpu = {c.p.pid: 100 * (cpu_seconds(c.p.pid) - cpu0[c.p.pid]) / elapsed for c in watched}
            time.sleep(0.5)  # the truths after the last poses' stamps
            lat = counter.since(t0)
            errors = counter.errors(t0)
        finally:
            counter.close()
    rates = [len(lat.get(f"tb3_{i}", [])) / elapsed for i in range(1, n + 1)]
    every = sorted(x for v in lat.values() for x in v)
    return Row(
        mode,
        n,
        min(rates),
        statistics.median(rates),
        sum(cpu[b.p.pid] for b in bridges) / n,
        sum(cpu[e.p.pid] for e in emulators) / n if emulators else None,
        cpu[router.p.pid],
        1000 * _pct(every, 50),
        1000 * _pct(every, 99),
        100 * math.sqrt(statistics.fmean(e * e for e in errors)) if errors else math.nan,
        100 * max(errors, default=math.nan),
    )


def key_bytes(window: float) -> None:
    """Bytes per second per key of one robot (``tb3-bridge sim``, patrol, defaults) as this
    client of the router receives them: payload bytes, Zenoh's framing aside."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with procs(signal.SIGINT, timeout=30) as kids:
        router = Proc(
            [str(BIN / "tb3-bridge"), "router", "--listen", endpoint, "--zenoh-multicast", "off"]
        )
        kids.append(router)
        router.wait_line("listening on", START_TIMEOUT_S)
        kids.append(
            Proc(
                [
                    str(BIN / "tb3-bridge"),
                    "sim",
                    "--robots",
                    "1",
                    "--view",
                    "off",
                    "--zenoh-mode",
                    "client",
                    "--zenoh-connect",
                    endpoint,
                    "--zenoh-multicast",
                    "off",
                ]  # fmt: skip
            )
        )
        counter = PoseCounter(endpoint)
        sizes: dict[str, list[int]] = {}
        lock = threading.Lock()

        def on(sample: zenoh.Sample) -> None:
            with lock:
                sizes.setdefault(str(sample.key_expr), []).append(len(sample.payload))

        sub = counter.session.declare_subscriber("tb3_1/**", on)
        try:
            deadline = time.monotonic() + START_TIMEOUT_S
            while len(counter.since(0).get("tb3_1", [])) < 10 and time.monotonic() < deadline:
                time.sleep(0.2)
            with lock:
                sizes.clear()
            time.sleep(window)
            with lock:
                got = {k: list(v) for k, v in sizes.items()}
        finally:
            sub.undeclare()
            counter.close()
    print("| key | messages/s | bytes/message (median) | bytes/s |")
    print("|---|---|---|---|")
    total = 0.0
    for key, v in sorted(got.items()):
        rate = sum(v) / window
        total += rate
        print(f"| {key} | {len(v) / window:.1f} | {statistics.median(v):.0f} | {rate:,.0f} |")
    print(f"| all | | | {total:,.0f} |")


def _pct(values: list[float], p: float) -> float:
    if not values:
        return float("nan")
    return values[min(len(values) - 1, int(round((len(values) - 1) * p / 100)))]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--robots", default="1,2,4,8,12,16")
    ap.add_argument("--window", type=float, default=10.0)
    ap.add_argument("--modes", default="processes,sim")
    ap.add_argument("--particles", help="--particles of every bridge (default: the estimator's)")
    ap.add_argument(
        "--key-bytes", action="store_true", help="only: bytes per second per key of one robot"
    )
    args = ap.parse_args()
    print(machine_line(python=True, load=True))
    print(command_line())
    if args.key_bytes:
        key_bytes(args.window)
        return
    print(
        "| mode | N | pose rate min / median (Hz) | position error RMS / max (cm) "
        "| bridge CPU per robot | emulator CPU per robot "
        "| router CPU | latency to the router's subscriber p50 / p99 (ms) | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for mode in args.modes.split(","):
        first_below: int | None = None
        for n in (int(v) for v in args.robots.split(",")):
            try:
                r = measure(mode, n, args.window, args.particles)
            except (RuntimeError, AssertionError) as exc:  # AssertionError: tests/procs.py
                print(f"| {mode} | {n} | failed: {exc} |", flush=True)
                break
            emu = "in the sim process" if r.emulator_cpu is None else f"{r.emulator_cpu:.1f} %"
            print(
                f"| {mode} | {n} | {r.rate_min:.2f} / {r.rate_median:.2f} "
                f"| {r.err_rms_cm:.1f} / {r.err_max_cm:.1f} | {r.bridge_cpu:.1f} % "
                f"| {emu} | {r.router_cpu:.1f} % | {r.p50_ms:.0f} / {r.p99_ms:.0f} "
                f"| {os.getloadavg()[0]:.1f} |",
                flush=True,
            )
            if r.rate_min < FULL_RATE_HZ and first_below is None:
                first_below = n
        print(f"({mode}: first N with a robot below {FULL_RATE_HZ} Hz: {first_below or 'none'})")


if __name__ == "__main__":
    main()
