"""The bridge at real time: pose latency percentiles and the bridge process's CPU use.

    .venv/bin/python benchmarks/bench_bridge.py [--seconds 60] [--particles N] [--ros2 off|bridge|rmw_zenoh]
        [--gil-ms 5,0.5 --rounds 3] [--trees /tmp/old-checkout,. --rounds 3]

Two processes, as with a real robot: ``python -m firmware_sim`` (OpenCR + LDS-01 on PTYs, the
TurtleBot3 World geometry) and ``tb3-bridge run`` against its links. This script drives the
robot around the patrol loop over ``NS/cmd_vel`` (pure pursuit on ``NS/sim/ground_truth``), so
every revolution is a full MCL update, and reads the bridge's own measurements from
``NS/status``: the latency from a revolution's last byte to its pose on Zenoh, and the
estimator's update time. CPU: the bridge process's user+system time over the measured window
(/proc), as a share of one core. Prints the machine, the command, and the figures.

``--trees A,B`` runs the bridge (and the emulator) from each source tree in turns through
PYTHONPATH, with this venv: a before/after of a change in one run, e.g. with an old commit
checked out by ``git worktree add --detach /tmp/before COMMIT`` (``.`` is this tree).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shlex
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import zenoh
from _machine import machine_line

from firmware_sim.patrol import default_patrol

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (and its threads), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wait_for(pred: Any, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise SystemExit(f"bench_bridge: timed out waiting for {what}")
        time.sleep(0.05)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured window (default 60)")
    ap.add_argument(
        "--warmup", type=float, default=10.0, help="driving before measuring (default 10)"
    )
    ap.add_argument(
        "--particles", type=int, default=None, help="particle count (default: MCLConfig's)"
    )
    ap.add_argument("--ros2", choices=("off", "bridge", "rmw_zenoh"), default="off")
    ap.add_argument(
        "--gil-ms",
        default="",
        help="comma-separated GIL switch intervals (ms) for the bridge, run in turns "
        "(TB3_GIL_SWITCH_INTERVAL_MS; default: the bridge's own, bridge/service/app.py)",
    )
    ap.add_argument(
        "--trees",
        default="",
        help="comma-separated source trees to run the bridge from, in turns (PYTHONPATH; "
        "default: the installed one)",
    )
    ap.add_argument(
        "--rounds", type=int, default=1, help="turns over --gil-ms / --trees (default 1)"
    )
    args = ap.parse_args()
    print(machine_line(python=True))
    gils = [v for v in args.gil_ms.split(",") if v] or [""]
    trees = [v for v in args.trees.split(",") if v] or [""]
    turns = [(g, t) for t in trees for g in gils]
    rows: dict[tuple[str, str], list[dict[str, float]]] = {v: [] for v in turns}
    many = len(turns) > 1 or args.rounds > 1
    for _ in range(args.rounds):
        for g, t in turns:
            if many:
                print(
                    f"\n--- GIL switch interval {g or 'default'} ms, tree {t or 'installed'}, "
                    f"load {os.getloadavg()[0]:.1f}"
                )
            rows[(g, t)].append(run_once(args, g, t))
    if many:
        print("\nmedians over the rounds (GIL ms, tree: rate Hz, latency p50 / p99 ms, CPU %):")
        for (g, t), rs in rows.items():
            med = {k: statistics.median(r[k] for r in rs) for k in rs[0]}
            print(
                f"  {g or 'default':>7}, {t or 'installed'}: {med['rate']:.2f} Hz, "
                f"{med['p50']:.1f} / {med['p99']:.1f} ms, {med['cpu']:.1f} %"
            )


def run_once(args: argparse.Namespace, gil_ms: str, tree: str = "") -> dict[str, float]:
    links = Path(tempfile.mkdtemp(prefix="tb3-bench-"))
    fw_port, br_port = free_port(), free_port()
    firmware = [
        sys.executable,
        "-m",
        "firmware_sim",
        "--opencr-link",
        str(links / "opencr"),
        "--lidar-link",
        str(links / "lidar"),
        "--zenoh-listen",
        f"tcp/127.0.0.1:{fw_port}",
        "--zenoh-multicast",
        "off",
    ]
    bridge = [
        str(BIN / "tb3-bridge"),
        "run",
        "--opencr",
        str(links / "opencr"),
        "--lidar",
        str(links / "lidar"),
        "--initial-pose=-2.0,-0.5,0.0",
        "--zenoh-listen",
        f"tcp/127.0.0.1:{br_port}",
        "--zenoh-multicast",
        "off",
        "--ros2",
        args.ros2,
        "--json",
    ]
    if args.particles:
        bridge += ["--particles", str(args.particles)]
    print(f"command: {shlex.join(firmware)}")
    print(f"         {shlex.join(bridge)}")
    code = {"PYTHONPATH": str(Path(tree).resolve())} if tree else {}
    fw = subprocess.Popen(
        firmware,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, **code},
    )
    br = None
    session = None
    try:
        assert fw.stdout is not None
        for line in fw.stdout:
            if "ready" in line:
                break
        env = {**os.environ, **code, **({"TB3_GIL_SWITCH_INTERVAL_MS": gil_ms} if gil_ms else {})}
        br = subprocess.Popen(bridge, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        conf = {
            "mode": "peer",
            "connect": {"endpoints": [f"tcp/127.0.0.1:{br_port}", f"tcp/127.0.0.1:{fw_port}"]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
        latest: dict[str, Any] = {}
        lock = threading.Lock()

        def keep(sample: zenoh.Sample) -> None:
            with lock:
                latest[str(sample.key_expr)] = json.loads(sample.payload.to_bytes())

        subs = [session.declare_subscriber(k, keep) for k in ("tb3/status", "tb3/sim/ground_truth")]
        wait_for(
            lambda: "tb3/status" in latest and latest["tb3/status"]["pose"]["published"] > 0,
            60,
            "poses",
        )
        patrol = default_patrol()

        def drive(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                with lock:
                    g = latest.get("tb3/sim/ground_truth")
                if g:
                    v, w = patrol.command((g["x"], g["y"], g["yaw"]))
                    session.put("tb3/cmd_vel", json.dumps({"linear": v, "angular": w}))
                time.sleep(0.1)

        drive(args.warmup)
        with lock:
            published0 = latest["tb3/status"]["pose"]["published"]
        t0 = time.monotonic()
        shares = []  # CPU share of one core per 10 s slice of the window
        while time.monotonic() - t0 < args.seconds - 1e-6:
            c, t = cpu_seconds(br.pid), time.monotonic()
            drive(min(10.0, args.seconds - (t - t0)))
            shares.append((cpu_seconds(br.pid) - c) / (time.monotonic() - t))
        t1 = time.monotonic()
        with lock:
            status = latest["tb3/status"]
        for s in subs:
            s.undeclare()
        lat, upd = status["pose"]["latency_ms"], status["estimator"]["update_ms"]
        rate = (status["pose"]["published"] - published0) / (t1 - t0)
        print(
            f"window: {t1 - t0:.0f} s driving the patrol loop, {status['estimator'].get('particles')} particles, "
            f"ros2 {args.ros2}"
        )
        print(f"pose rate: {rate:.2f} Hz (scans dropped: {status['estimator']['scans_dropped']})")
        print(
            f"pose latency (last byte of the revolution -> put on Zenoh), last {min(3000, status['pose']['published'])} "
            f"poses: median {lat['p50']} ms, p95 {lat['p95']} ms, p99 {lat['p99']} ms, max {lat['max']} ms"
        )
        print(f"estimator update: median {upd['p50']} ms, p95 {upd['p95']} ms")
        shares.sort()
        print(
            f"bridge CPU: median {100 * shares[len(shares) // 2]:.1f} % of one core over {len(shares)} slices "
            f"of 10 s (min {100 * shares[0]:.1f} %, max {100 * shares[-1]:.1f} %)"
        )
        return {
            "rate": rate,
            "p50": float(lat["p50"]),
            "p99": float(lat["p99"]),
            "cpu": 100 * shares[len(shares) // 2],
        }
    finally:
        if session is not None:
            session.close()
        for p in (br, fw):
            if p is not None and p.poll() is None:
                p.send_signal(2)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(15)
                if p.poll() is None:
                    p.kill()
        with contextlib.suppress(OSError):
            links.rmdir()


if __name__ == "__main__":
    main()
