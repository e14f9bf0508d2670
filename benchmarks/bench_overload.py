"""N ``tb3-bridge sim`` processes side by side: pose rate, error, latency and unlocalized
revolutions per N, for this checkout and for older trees measured in the same run.

    .venv/bin/python benchmarks/bench_overload.py [--n 1,2,4,6,8,12] [--duration 45]
        [--tree LABEL=DIR ...] [--json OUT]

Without ``--tree`` this checkout is run (label ``this``).

Each sim runs ``--view off --json`` under its own namespace (r1..rN), seed (1..N) and Zenoh
port (``tcp/127.0.0.1:0``, multicast off, so they do not see each other), with the tree first on
``sys.path`` (an older commit: ``git worktree add /tmp/before COMMIT``, same venv). Figures come
from each sim's closing summary: pose rate, RMS position and heading error against the
emulator's truth (from 10 s on), latency p50/p99, and the revolutions that gave no pose
(received minus MCL poses: dropped by the queue, by stale odometry, or mistimed). Trees are
run in turns for each N, so a change in the machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from _machine import command_line, machine_line

ROOT = Path(__file__).resolve().parents[1]


def _sim_argv(i: int, duration: float) -> list[str]:
    return [
        sys.executable,
        "-m",
        "bridge.cli",
        "sim",
        "--duration",
        str(duration),
        "--view",
        "off",
        "--json",
        "--namespace",
        f"r{i}",
        "--seed",
        str(i),
        "--zenoh-multicast",
        "off",
        "--zenoh-listen",
        "tcp/127.0.0.1:0",
        "--log-level",
        "error",
    ]


def run_side_by_side(tree: Path, n: int, duration: float) -> list[dict[str, Any] | None]:
    """Start n sims at once from ``tree``; each one's summary (None if it gave none)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    procs = [
        subprocess.Popen(
            _sim_argv(i, duration),
            cwd=tree,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        for i in range(1, n + 1)
    ]
    out: list[dict[str, Any] | None] = []
    for p in procs:
        try:
            stdout, _ = p.communicate(timeout=duration + 120)
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, _ = p.communicate()
        out.append(_summary(stdout))
    return out


def _summary(stdout: str) -> dict[str, Any] | None:
    for line in reversed(stdout.splitlines()):
        if line.startswith('{"summary"'):
            summary: dict[str, Any] = json.loads(line)["summary"]
            return summary
    return None


def row(label: str, n: int, sims: list[dict[str, Any] | None]) -> dict[str, Any]:
    ok = [s for s in sims if s is not None and s["rms_position_error_m"] is not None]

    def med(f: Any) -> float:
        vals = [f(s) for s in ok]
        return statistics.median(vals) if vals else math.nan

    def worst(f: Any) -> float:
        return max((f(s) for s in ok), default=math.nan)

    return {
        "tree": label,
        "n": n,
        "sims_ok": len(ok),
        "pose_rate_hz": med(lambda s: s["pose_rate_hz"]),
        "revolutions_hz": med(lambda s: s["scans"] / s["duration_s"]),
        "rms_pos_cm_median": med(lambda s: 100 * s["rms_position_error_m"]),
        "rms_pos_cm_worst": worst(lambda s: 100 * s["rms_position_error_m"]),
        "rms_yaw_deg_median": med(lambda s: math.degrees(s["rms_yaw_error_rad"])),
        "rms_yaw_deg_worst": worst(lambda s: math.degrees(s["rms_yaw_error_rad"])),
        "latency_p50_ms": med(lambda s: s["latency_ms"]["p50"] or math.nan),
        "latency_p99_ms": med(lambda s: s["latency_ms"]["p99"] or math.nan),
        "unlocalized_pct": med(
            lambda s: (
                100 * (s["scans"] - s["poses"] + s["odometry_only_poses"]) / max(s["scans"], 1)
            )
        ),
        "within_6cm_2deg": sum(
            1
            for s in ok
            if s["rms_position_error_m"] <= 0.06 and math.degrees(s["rms_yaw_error_rad"]) <= 2.0
        ),
    }


HEADER = (
    f"{'tree':8} {'N':>3} {'ok':>3} {'pose Hz':>8} {'rev/s':>6} {'pos cm med/worst':>17} "
    f"{'yaw ° med/worst':>16} {'lat p50':>8} {'lat p99':>8} {'no pose %':>9} {'≤6cm,2°':>8}"
)


def fmt(r: dict[str, Any]) -> str:
    return (
        f"{r['tree']:8} {r['n']:>3} {r['sims_ok']:>3} {r['pose_rate_hz']:8.2f} "
        f"{r['revolutions_hz']:6.2f} {r['rms_pos_cm_median']:8.1f}/{r['rms_pos_cm_worst']:<8.1f} "
        f"{r['rms_yaw_deg_median']:7.2f}/{r['rms_yaw_deg_worst']:<8.2f} {r['latency_p50_ms']:8.0f} "
        f"{r['latency_p99_ms']:8.0f} {r['unlocalized_pct']:9.1f} {r['within_6cm_2deg']:>5}/{r['n']}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", default="1,2,4,6,8,12", help="comma-separated numbers of sims")
    ap.add_argument("--duration", type=float, default=45.0, help="each sim's --duration, s")
    ap.add_argument(
        "--tree", action="append", default=[], help="LABEL=DIR: a source tree to run (repeatable)"
    )
    ap.add_argument("--json", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()
    trees = [(label, Path(path)) for label, path in (t.split("=", 1) for t in args.tree)]
    trees = trees or [("this", ROOT)]
    print(machine_line(python=True, load=True))
    print(command_line())
    print("(a shared machine: the other engineers' work runs beside these sims)")
    print(HEADER, flush=True)
    rows = []
    for n in (int(x) for x in args.n.split(",")):
        for label, tree in trees:
            started = time.monotonic()
            r = row(label, n, run_side_by_side(tree, n, args.duration))
            r["load_1min"] = round(os.getloadavg()[0], 2)
            r["wall_s"] = round(time.monotonic() - started, 1)
            rows.append(r)
            print(fmt(r) + f"  (load {r['load_1min']:.1f})", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
