"""Deskewing on vs off in ``tb3-bridge sim``: the burger spinning in place and driving arcs.

Each run starts ``tb3-bridge sim --drive zenoh --json --deskew on|off`` in its own process and
drives it from here over Zenoh (``NS/cmd_vel`` at 10 Hz, loopback only); the position and
heading errors are the sim's own summary (every published pose against the emulator's true
pose at the pose's stamp, from 10 s on). Usage::

    python benchmarks/bench_deskew.py [--duration 40] [--seeds 0] [--drives spin:1.0,arc:0.2:1.5,...]
        [--world data/maps/turtlebot3_world/map.yaml]

``spin:0`` is the robot standing still: the floor the map itself sets at the start pose.

The machine is shared: a loaded CPU delays scans (the summary's dropped scans say so).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from _machine import command_line, machine_line

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DRIVES = "spin:1.0,spin:2.0,spin:2.8,arc:0.2:1.5"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _command(drive: str) -> tuple[float, float]:
    """(v m/s, w rad/s) of ``spin:W`` or ``arc:V:W``."""
    kind, *values = drive.split(":")
    if kind == "spin" and len(values) == 1:
        return 0.0, float(values[0])
    if kind == "arc" and len(values) == 2:
        return float(values[0]), float(values[1])
    raise ValueError(f"drive {drive!r}: spin:W or arc:V:W")


def run_once(
    drive: str, deskew: str, duration: float, seed: int, world: str | None = None
) -> dict[str, object]:
    """One sim run, driven with a constant (v, w); its JSON summary."""
    v, w = _command(drive)
    port = _free_port()
    cmd = [
        sys.executable, "-m", "bridge.cli", "sim", "--drive", "zenoh", "--json",
        "--duration", str(duration), "--seed", str(seed), "--deskew", deskew,
        "--namespace", "bench", "--zenoh-multicast", "off",
        "--zenoh-listen", f"tcp/127.0.0.1:{port}",
    ]  # fmt: skip
    if world is not None:
        cmd += ["--world", world]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = threading.Event()
    streams: dict[str, list[tuple[float, float, float, float]]] = {
        "pose": [],
        "sim/ground_truth": [],
        "odom": [],
    }
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")

    def drive_robot() -> None:
        session = None
        while session is None and not done.is_set():
            try:
                session = zenoh.open(conf)
            except zenoh.ZError:
                time.sleep(0.2)  # the sim is still starting its router
        if session is None:
            return
        for key, rows in streams.items():
            session.declare_subscriber(f"bench/{key}", functools.partial(_keep, rows))
        pub = session.declare_publisher("bench/cmd_vel")
        payload = json.dumps({"linear": v, "angular": w})
        while not done.is_set():
            pub.put(payload)
            time.sleep(0.1)
        pub.put(json.dumps({"linear": 0.0, "angular": 0.0}))
        session.close()

    driver = threading.Thread(target=drive_robot, daemon=True)
    driver.start()
    try:
        out, err = proc.communicate(timeout=duration + 120)
    finally:
        done.set()
        driver.join(5)
    if proc.returncode != 0:
        raise RuntimeError(f"sim exited {proc.returncode}: {err[-1500:]}")
    for line in reversed(out.splitlines()):
        if line.startswith('{"summary"'):
            summary: dict[str, object] = json.loads(line)["summary"]
            summary["bias"] = _biases(streams)
            return summary
    raise RuntimeError(f"no summary in the sim's output: {out[-1500:]}")


def _keep(rows: list[tuple[float, float, float, float]], sample: zenoh.Sample) -> None:
    doc = json.loads(sample.payload.to_bytes())
    rows.append((doc["stamp"], doc["x"], doc["y"], doc["yaw"]))


def _biases(streams: dict[str, list[tuple[float, float, float, float]]]) -> dict[str, float]:
    """Mean signed heading error of the poses against the truth at their stamps (after 10 s),
    and how far the odometry's heading trails the truth, in ms of the turn rate."""
    truth = np.array(sorted(streams["sim/ground_truth"]))
    out = {"yaw_bias_deg": math.nan, "odom_lag_ms": math.nan}
    if len(truth) < 10:
        return out
    t_yaw = np.unwrap(truth[:, 3])
    for key in ("pose", "odom"):
        rows = np.array(sorted(streams[key]))
        if len(rows) < 10:
            continue
        rows = rows[(rows[:, 0] > truth[0, 0] + 10.0) & (rows[:, 0] < truth[-1, 0])]
        if len(rows) == 0:
            continue
        err = np.angle(np.exp(1j * (rows[:, 3] - np.interp(rows[:, 0], truth[:, 0], t_yaw))))
        if key == "pose":
            out["yaw_bias_deg"] = math.degrees(float(np.mean(err)))
        else:  # heading trails by err / w; the rate from the truth itself
            rate = np.gradient(t_yaw, truth[:, 0])
            w = np.interp(rows[:, 0], truth[:, 0], rate)
            turning = np.abs(w) > 0.3
            if turning.any():
                lag = -err[turning] / w[turning]
                out["odom_lag_ms"] = 1000.0 * float(np.median(lag))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="s per run (default 40)")
    ap.add_argument("--seeds", default="0", help="comma-separated sim seeds (default 0)")
    ap.add_argument("--drives", default=DEFAULT_DRIVES, help=f"default {DEFAULT_DRIVES}")
    ap.add_argument(
        "--world",
        help="what the emulated lidar senses (sim --world; default: the TurtleBot3 World geometry)",
    )
    args = ap.parse_args()
    print(machine_line(python=True, numpy=True, load=True))
    print(command_line())
    print(
        f"{'drive':<14} {'deskew':<6} {'seed':>4} {'pos RMS cm':>10} {'pos max cm':>10} "
        f"{'yaw RMS °':>9} {'yaw bias °':>10} {'odom lag ms':>11} {'poses':>5} {'dropped':>7}"
    )
    for drive in args.drives.split(","):
        for deskew in ("on", "off"):
            for seed in (int(s) for s in args.seeds.split(",")):
                s = run_once(drive, deskew, args.duration, seed, args.world)
                pos, mx, yaw = (
                    s["rms_position_error_m"],
                    s["max_position_error_m"],
                    s["rms_yaw_error_rad"],
                )
                print(
                    f"{drive:<14} {deskew:<6} {seed:>4} {100 * float(pos):>10.1f} "  # type: ignore[arg-type]
                    f"{100 * float(mx):>10.1f} {math.degrees(float(yaw)):>9.2f} "  # type: ignore[arg-type]
                    f"{s['bias']['yaw_bias_deg']:>10.2f} {s['bias']['odom_lag_ms']:>11.1f} "  # type: ignore[index]
                    f"{s['poses']:>5} {s['scans_dropped']:>7}",
                    flush=True,
                )
    print(f"load after: {machine_line(load=True).rsplit(', ', 1)[-1]}")


if __name__ == "__main__":
    main()
