"""A soak with faults: the emulator failing on a seeded timetable, the bridge driven through it.

    .venv/bin/python benchmarks/soak.py --minutes 60 [--mode run|can|sim] [--seed 0] [--json OUT.json]

Starts ``python -m firmware_sim`` (OpenCR + LDS-01 on PTYs, the true pose on Zenoh) with
scheduled faults (docs/firmware_sim.md, "Faults") and ``tb3-bridge run`` against its links, then
drives the robot over Zenoh (NS/cmd_vel from the TurtleBot3 World patrol, steered by the true
pose). Every minute it prints a progress line; at the end: faults injected per kind, recoveries
and time to recover, poses lost outside fault windows, the bridge's and the emulator's RSS / fds /
threads (from /proc) and the bridge's asyncio tasks (NS/status) at start and end, and the pose
error outside fault windows. ``--mode can`` uses CAN encoders instead of the OpenCR, ``--mode sim``
runs ``tb3-bridge sim`` with the same faults. docs/reliability.md ("Soak") says how each figure is
computed.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import machine_line  # noqa: E402
from soak_figures import (  # noqa: E402
    GRACE_S,
    device_counters,
    excluded,
    healthy,
    lost_outside,
    pose_errors,
    read_windows,
    recoveries,
    ttr_summary,
)

from firmware_sim.patrol import default_patrol  # noqa: E402

START_POSE = (-2.0, -0.5, 0.0)
SETTLE_S = 20.0  # before the first fault: MCL converging, left out of the error figures
WINDOW_GAP_S = GRACE_S + 5.0  # between two windows: the grace, then 5 s of clean tracking
# default fault timetable for a run of M minutes: each kind a few times an hour, at least once
# in a 1-minute run (the scheduler runs windows one after another, WINDOW_GAP_S apart)
KINDS_EVERY_S = {
    "lidar_stall": 300,
    "lidar_corrupt": 270,
    "unplug": 360,
    "reboot": 420,
    "slow_lidar": 330,
    "time_jump": 390,
    "bus_off": 240,  # mode can only
}
KINDS_FOR_S = {
    "lidar_stall": 3,
    "lidar_corrupt": 2,
    "unplug": 3,
    "reboot": 2,
    "slow_lidar": 8,
    "time_jump": 5,
    "bus_off": 1,
}
# mode can: CAN encoders and the lidar, no OpenCR (no reboot, no DYNAMIXEL replies, and an
# LDS-01 has no clock to step)
CAN_LESS = {"reboot", "time_jump"}
KINDS_FOR_S_SHORT = {
    **KINDS_FOR_S,
    "lidar_stall": 2,
    "lidar_corrupt": 1,
    "unplug": 2,
    "slow_lidar": 3,
}


def default_faults(minutes: float, after_s: float, mode: str = "run") -> str:
    """Per-reply CRC damage all the time (not in mode can: no DYNAMIXEL device), and every
    scheduled kind the mode's devices allow: a run of 10 minutes or more
    meets each kind every 4.5-7 minutes; a shorter one gets the periods shrunk (and short
    windows), so that a 1-minute run still meets most kinds once, in whatever order the seed."""
    scale = min(1.0, minutes / 10.0)
    durations = KINDS_FOR_S if scale == 1.0 else KINDS_FOR_S_SHORT
    parts = [f"after={after_s:g}", f"gap={WINDOW_GAP_S:g}"]
    if mode != "can":
        parts.insert(0, "corrupt=400")
    for kind, every in KINDS_EVERY_S.items():
        if (kind in CAN_LESS) if mode == "can" else kind == "bus_off":
            continue
        parts.append(f"{kind}={max(every * scale, 10.0):g}:{durations[kind]:g}")
    return ",".join(parts)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def proc_figures(pid: int) -> dict[str, float | None]:
    """RSS (MB), open fds and threads of a process, from /proc (None once it is gone)."""
    out: dict[str, float | None] = {"rss_mb": None, "fds": None, "threads": None}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                out["rss_mb"] = round(int(line.split()[1]) / 1024.0, 1)
            elif line.startswith("Threads:"):
                out["threads"] = int(line.split()[1])
        out["fds"] = len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        pass
    return out


@dataclass
class Watch:
    """Everything the client sees: poses, the truth, NS/status (all appended by Zenoh threads)."""

    poses: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)
    status: dict[str, Any] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def on_pose(self, sample: zenoh.Sample) -> None:
        d = json.loads(sample.payload.to_bytes())
        row = (time.time(), float(d["stamp"]), float(d["x"]), float(d["y"]), float(d["yaw"]))
        with self.lock:
            self.poses.append(row)

    def on_truth(self, sample: zenoh.Sample) -> None:
        d = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.truth.append((float(d["stamp"]), float(d["x"]), float(d["y"]), float(d["yaw"])))

    def on_status(self, sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.status = doc

    def latest_truth(self) -> tuple[float, float, float] | None:
        with self.lock:
            return self.truth[-1][1:] if self.truth else None


class Soak:
    """The processes and the driving client (``close()`` stops all). ``mode`` "run": the emulator
    and ``tb3-bridge run`` as two processes; "sim": ``tb3-bridge sim`` (both in one process)."""

    def __init__(self, workdir: Path, faults: str, seed: int, mode: str = "run") -> None:
        self.dir = workdir
        self.fault_log = workdir / "faults.jsonl"
        emu_ep, bridge_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
        py = sys.executable
        zenoh_flags = ["--zenoh-multicast", "off"]
        fault_flags = ["--faults", faults, "--fault-log", str(self.fault_log), "--seed", str(seed)]
        self.argv: dict[str, list[str]] = {}
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        can = f"socketcand:127.0.0.1:{free_port()}"
        if mode == "can":
            self.argv["emulator"] = [py, "-m", "firmware_sim", "--can", can,
                                     "--lidar-link", str(workdir / "lidar"), *fault_flags,
                                     "--zenoh-listen", emu_ep, *zenoh_flags]  # fmt: skip
            self.argv["bridge"] = [py, "-m", "bridge.cli", "run", "--can", can, "--model", "burger",
                                   "--lidar", str(workdir / "lidar"),
                                   "--initial-pose=" + ",".join(f"{v:g}" for v in START_POSE),
                                   "--zenoh-listen", bridge_ep, *zenoh_flags, "--view", "off", "--json"]  # fmt: skip
            self.procs["emulator"] = self._spawn("emulator")
            self._wait_path(workdir / "lidar", 60.0)
        elif mode == "run":
            self.argv["emulator"] = [py, "-m", "firmware_sim", "--opencr-link", str(workdir / "opencr"),
                                     "--lidar-link", str(workdir / "lidar"), *fault_flags,
                                     "--zenoh-listen", emu_ep, *zenoh_flags]  # fmt: skip
            self.argv["bridge"] = [py, "-m", "bridge.cli", "run", "--opencr", str(workdir / "opencr"),
                                   "--lidar", str(workdir / "lidar"),
                                   "--initial-pose=" + ",".join(f"{v:g}" for v in START_POSE),
                                   "--zenoh-listen", bridge_ep, *zenoh_flags, "--view", "off", "--json"]  # fmt: skip
            self.procs["emulator"] = self._spawn("emulator")
            self._wait_path(workdir / "lidar", 60.0)
        elif mode == "sim":
            self.argv["bridge"] = [py, "-m", "bridge.cli", "sim", "--drive", "zenoh", *fault_flags,
                                   "--zenoh-listen", bridge_ep, *zenoh_flags, "--view", "off", "--json"]  # fmt: skip
        else:
            raise ValueError(f"mode {mode!r}: run, can or sim")
        self.procs["bridge"] = self._spawn("bridge")
        self.bridge = self.procs["bridge"]
        self.watch = Watch()
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        endpoints = [bridge_ep] if mode == "sim" else [emu_ep, bridge_ep]
        cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(cfg)
        self._subs = [
            self.session.declare_subscriber("tb3/pose", self.watch.on_pose),
            self.session.declare_subscriber("tb3/sim/ground_truth", self.watch.on_truth),
            self.session.declare_subscriber("tb3/status", self.watch.on_status),
        ]
        self.cmd = self.session.declare_publisher("tb3/cmd_vel")
        self.patrol = default_patrol("turtlebot3_world")
        self.stop = threading.Event()
        self.commands_sent = 0
        self._driver = threading.Thread(target=self._drive, name="soak-driver", daemon=True)

    def _spawn(self, name: str) -> subprocess.Popen[bytes]:
        with (self.dir / f"{name}.err").open("wb") as err:
            return subprocess.Popen(
                self.argv[name], cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err
            )

    def _wait_path(self, path: Path, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not path.exists():
            if self.procs["emulator"].poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("emulator did not start: " + self.stderr("emulator"))
            time.sleep(0.1)

    def stderr(self, name: str) -> str:
        path = self.dir / f"{name}.err"
        return path.read_text(errors="replace")[-2000:] if path.exists() else ""

    def start_driving(self) -> None:
        self._driver.start()

    def _drive(self) -> None:
        """10 Hz cmd_vel from the patrol, steered by the true pose (well inside the deadman)."""
        while not self.stop.wait(0.1):
            pose = self.watch.latest_truth()
            if pose is None:
                continue
            v, w = self.patrol.command(pose)
            self.cmd.put(json.dumps({"linear": v, "angular": w}))
            self.commands_sent += 1

    def wait_poses(self, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.watch.lock:
                recent = [p for p in self.watch.poses if p[0] > time.time() - 2.0]
            if len(recent) >= 5:
                return
            self.check_alive()
            time.sleep(0.2)
        raise RuntimeError("no poses from the bridge: " + self.stderr("bridge"))

    def check_alive(self) -> None:
        for name, proc in self.procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f"the {name} exited ({proc.returncode}): {self.stderr(name)}")

    def figures(self) -> dict[str, Any]:
        with self.watch.lock:
            tasks = self.watch.status.get("asyncio_tasks")
        out: dict[str, Any] = {name: proc_figures(proc.pid) for name, proc in self.procs.items()}
        out["bridge"]["asyncio_tasks"] = tasks
        return out

    def windows(self) -> list[dict[str, Any]]:
        return read_windows(self.fault_log)

    def close(self) -> None:
        self.stop.set()
        if self._driver.is_alive():
            self._driver.join(2.0)
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        self.session.close()


def analyse(soak: Soak, since: float, health: list[tuple[float, bool]]) -> dict[str, Any]:
    now = time.time()
    windows = soak.windows()
    with soak.watch.lock:
        poses = np.array(soak.watch.poses, dtype=float).reshape(-1, 5)
        truth = np.array(soak.watch.truth, dtype=float).reshape(-1, 4)
    order = np.argsort(poses[:, 1], kind="stable")
    poses = poses[order]
    stamps = poses[:, 1]
    spans = excluded(windows, now)
    lost, gaps = lost_outside(stamps, spans, since)
    per_kind: dict[str, int] = {}
    for w in windows:
        per_kind[w["kind"]] = per_kind.get(w["kind"], 0) + 1
    rec = recoveries(stamps, windows, health, now)
    return {
        "faults": per_kind,
        "windows": windows,
        "recoveries": rec,
        "poses": int(len(poses)),
        "lost_outside": lost,
        "gaps_outside": gaps[:50],
        "errors_outside": pose_errors(poses, truth, spans, since),
    }


def _progress(
    minute: float, total: float, a: dict[str, Any], fig: dict[str, Any], fig0: dict[str, Any]
) -> str:
    b, b0 = fig["bridge"], fig0["bridge"]
    e = a["errors_outside"]
    err = (f"err p50 {e['position_cm']['p50']} cm p95 {e['position_cm']['p95']} cm"
           if e.get("n") else "err -")  # fmt: skip
    return (f"[soak] {minute:.0f}/{total:g} min: faults {json.dumps(a['faults'], sort_keys=True)} "
            f"poses {a['poses']} lost-outside {a['lost_outside']} {err} | bridge rss {b0['rss_mb']}→{b['rss_mb']} MB "
            f"fds {b0['fds']}→{b['fds']} threads {b0['threads']}→{b['threads']} tasks {b0['asyncio_tasks']}→{b['asyncio_tasks']} "
            + (f" | emulator rss {fig0['emulator']['rss_mb']}→{fig['emulator']['rss_mb']} MB"
               if "emulator" in fig else "")
            + f" | recovered {_recovered_text(ttr_summary(a['recoveries']))}")  # fmt: skip


def _recovered_text(by: dict[str, Any]) -> str:
    return " ".join(f"{k} {d['recovered']}/{d['ended']} (ttr max {d['ttr_max_s']} s)"
                    for k, d in sorted(by.items()))  # fmt: skip


def run_soak(
    minutes: float, seed: int = 0, faults: str | None = None, out=print, mode: str = "run"
) -> dict[str, Any]:
    """The whole soak (also called in-process by tests/test_soak.py); returns the report."""
    workdir = Path(tempfile.mkdtemp(prefix="tb3-soak-"))
    after_s = 60.0  # the bridge's start-up on a loaded machine, then SETTLE_S of clean tracking
    spec = faults or default_faults(minutes, after_s, mode)
    out(f"faults: {spec}")
    soak = Soak(workdir, spec, seed, mode)
    t_emu = time.time()
    health: list[tuple[float, bool]] = []
    try:
        soak.wait_poses(after_s - 5.0)
        soak.start_driving()
        since = time.time() + SETTLE_S
        time.sleep(max(0.0, since - time.time()))
        fig0 = soak.figures()
        if time.time() > t_emu + after_s:
            out("warning: the first fault came before the bridge had settled")
        end = t_emu + after_s + minutes * 60.0
        next_line = time.time() + 60.0
        while time.time() < end:
            time.sleep(1.0)
            with soak.watch.lock:
                health.append((time.time(), healthy(soak.watch.status)))
            soak.check_alive()
            if time.time() >= next_line:
                next_line += 60.0
                a = analyse(soak, since, health)
                out(
                    _progress(
                        (time.time() - t_emu - after_s) / 60.0, minutes, a, soak.figures(), fig0
                    )
                )
        time.sleep(GRACE_S)  # the last window's recovery
        a = analyse(soak, since, health)
        fig1 = soak.figures()
        with soak.watch.lock:
            status = dict(soak.watch.status)
        report = {**a, "recovery": ttr_summary(a["recoveries"]), "start": fig0, "end": fig1,
                  "counters": device_counters(status), "commands_sent": soak.commands_sent,
                  "faults_spec": spec, "minutes": minutes, "workdir": str(workdir),
                  "mode": mode, "argv": soak.argv}  # fmt: skip
        return report
    finally:
        soak.close()


def print_report(r: dict[str, Any], out=print) -> None:
    out(
        f"\nsoak: {r['minutes']:g} min of faults, {r['poses']} poses, {r['commands_sent']} cmd_vel sent"
    )
    out(f"faults injected: {json.dumps(r['faults'], sort_keys=True)}")
    for kind, d in sorted(r["recovery"].items()):
        out(f"  {kind}: {d['recovered']}/{d['ended']} recovered, time to recover median "
            f"{d['ttr_median_s']} s, max {d['ttr_max_s']} s")  # fmt: skip
    out(f"poses lost outside fault windows (+{GRACE_S:g} s grace): {r['lost_outside']}"
        + (f"  gaps (stamp, s): {r['gaps_outside'][:10]}" if r["gaps_outside"] else ""))  # fmt: skip
    out(f"pose error outside fault windows: {json.dumps(r['errors_outside'])}")
    for who in r["start"]:
        s, e = r["start"][who], r["end"][who]
        out(f"{who}: " + ", ".join(f"{k} {s.get(k)} → {e.get(k)}" for k in s))
    out(f"bridge counters at the end: {json.dumps(r['counters'])}")


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--minutes", type=float, default=1.0, help="length of the faulted run (default 1)"
    )
    ap.add_argument(
        "--seed", type=int, default=0, help="the emulator's seed: its faults' timetable too"
    )
    ap.add_argument(
        "--faults", help="the emulator's --faults (default: every kind, scaled to --minutes)"
    )
    ap.add_argument("--mode", choices=("run", "can", "sim"), default="run",
                    help="run: python -m firmware_sim + tb3-bridge run (default); can: the same with CAN encoders instead of the OpenCR; sim: tb3-bridge sim")  # fmt: skip
    ap.add_argument("--json", type=Path, metavar="OUT", help="write the whole report as JSON")
    args = ap.parse_args()

    def out(line: str) -> None:
        print(line, flush=True)

    out(machine_line())
    out("command: " + shlex.join([Path(sys.executable).name, *sys.argv]))
    out(f"started {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    report = run_soak(args.minutes, args.seed, args.faults, out, args.mode)
    print_report(report, out)
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
