"""Hostile Zenoh input against ``tb3-bridge sim``: every attack at once, with a quiet baseline.

    .venv/bin/python benchmarks/hostile.py [--seconds 60] [--attacker-nice 19]

Starts ``tb3-bridge sim --drive zenoh --ros2 bridge`` on a loopback endpoint, measures a quiet
window of the same length (the baseline), then runs together: two peers flooding NS/cmd_vel at
10 kHz, 8 kB and 1 MB payloads at 1 kHz, malformed CDR at 1 kHz on every ROS 2 input, initialpose
spam at 100 Hz, and a subscriber that never reads (tests/hostile_peers.py). Prints, per window:
pose rate and largest gap, the bridge's own latency p99 (last byte → put, NS/status), the sim's
resident memory at start and end, the robot's largest true speed and turn rate, and every
inbound message counted by what became of it.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' helpers import each other by module name

from _machine import machine_line  # noqa: E402

from tests.hostile_harness import AttackedSim, Window  # noqa: E402

ALL = [
    "cmd_vel_flood",
    "cmd_vel_flood",
    "big_payloads",
    "bad_cdr",
    "initialpose_spam",
    "sleepy_subscriber",
]


def _print(name: str, w: Window) -> None:
    print(f"\n{name}: {w.seconds:.0f} s")
    print(f"  poses {w.pose_rate_hz:.2f} Hz, largest gap {w.pose_gap_max_s:.2f} s, "
          f"latency p99 {w.latency_p99_ms} ms (bridge, whole run)")  # fmt: skip
    print(f"  RSS {w.rss_start_mb:.1f} → {w.rss_mid_mb:.1f} (half-way) → {w.rss_end_mb:.1f} MB; robot max {w.max_speed_m_s:.3f} m/s, "
          f"{w.max_turn_rad_s:.2f} rad/s")  # fmt: skip
    for p in w.peers:
        print(f"  peer {p.get('kind')}: sent {p.get('sent')} at {p.get('rate_hz')} Hz")
    for src in sorted({*w.accepted, *w.rejected}):
        print(f"  {src}: accepted {w.accepted.get(src, 0)}, superseded {w.superseded.get(src, 0)}, "
              f"rejected {json.dumps(w.rejected.get(src, {}), sort_keys=True)}")  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--seconds", type=float, default=60.0, help="length of each window (default 60)"
    )
    ap.add_argument(
        "--attacker-nice",
        type=int,
        default=0,
        help="scheduling priority of the attacking peers (default 0; 19: they get only the CPU "
        "the sim leaves, as attackers on other machines would)",
    )
    args = ap.parse_args()
    print(machine_line())
    print("command:", shlex.join([Path(sys.executable).name, *sys.argv]))
    sim = AttackedSim(Path(tempfile.mkdtemp(prefix="tb3-hostile-")))
    try:
        sim.wait_ready()
        _print("baseline (no attack)", sim.attack([], args.seconds))
        attacked = sim.attack(ALL, args.seconds, nice=args.attacker_nice)
        _print("every attack at once", attacked)
        time.sleep(1.0)
        print(
            f"\n  1 s after the flood: robot turn rate {sim.still_after(0.4):.3f} rad/s (deadman)"
        )
    finally:
        sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
