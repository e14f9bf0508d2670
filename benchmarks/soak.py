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

It cannot end silently: ``--json`` is rewritten every minute (``"complete": false`` until the
end), SIGTERM, SIGHUP and Ctrl-C end the run with the figures so far (printed and written), a
process that dies ends it the same way with its last stderr, and the children get SIGTERM if
the soak itself is killed (PR_SET_PDEATHSIG).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import machine_line  # noqa: E402
from soak_figures import GRACE_S, device_counters, healthy, read_windows, ttr_summary  # noqa: E402
from soak_report import analyse, print_report, progress_line, write_json  # noqa: E402

from firmware_sim.patrol import default_patrol  # noqa: E402

START_POSE = (-2.0, -0.5, 0.0)
SETTLE_S = 20.0  # before the first fault: MCL converging, left out of the error figures
WINDOW_GAP_S = GRACE_S + 5.0  # between two windows: the grace, then 5 s of clean tracking
STATUS_HZ = 5.0  # NS/status this often: times to recover to 0.2 s (the bridge's default is 1 Hz)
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
    """Everything the client sees: poses, the truth, NS/status (all appended by Zenoh threads);
    per status: its health (soak_figures.healthy) and the counters lost revolutions are
    attributed with (scans received, revolutions dropped, lidar packets missing, poses
    published; benchmarks/soak_report.py)."""

    poses: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)
    status: dict[str, Any] = field(default_factory=dict)
    health: list[tuple[float, bool]] = field(default_factory=list)
    counts: list[tuple[float, int, int, int, int]] = field(default_factory=list)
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
        now = time.time()
        est, over = doc.get("estimator") or {}, doc.get("overload") or {}
        lidar = (doc.get("devices") or {}).get("lidar") or {}
        published = (doc.get("pose") or {}).get("published") or 0
        counts = (now, int(est.get("scans_received") or 0),
                  int(over.get("dropped_revolutions") or 0), int(lidar.get("missing_packets") or 0),
                  int(published))  # fmt: skip
        with self.lock:
            self.status = doc
            self.health.append((now, healthy(doc)))
            self.counts.append(counts)

    def latest_truth(self) -> tuple[float, float, float] | None:
        with self.lock:
            return self.truth[-1][1:] if self.truth else None

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, list[Any], list[Any]]:
        with self.lock:
            poses = np.array(self.poses, dtype=float).reshape(-1, 5)
            truth = np.array(self.truth, dtype=float).reshape(-1, 4)
            return poses, truth, list(self.health), list(self.counts)


_LIBC = ctypes.CDLL(None) if sys.platform == "linux" else None  # looked up before any fork
_PR_SET_PDEATHSIG = 1  # prctl(2)


def _die_with_parent() -> None:
    """In a child before exec: SIGTERM it when the soak (the thread that started it) dies,
    however it dies — a killed soak leaves no emulator or bridge behind."""
    if _LIBC is not None:
        _LIBC.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


class Soak:
    """The processes and the driving client (``close()`` stops all). ``mode`` "run": the emulator
    and ``tb3-bridge run`` as two processes; "sim": ``tb3-bridge sim`` (both in one process)."""

    def __init__(self, workdir: Path, faults: str, seed: int, mode: str = "run") -> None:
        self.dir = workdir
        self.fault_log = workdir / "faults.jsonl"
        emu_ep, bridge_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
        py = sys.executable
        zenoh_flags = ["--zenoh-multicast", "off"]
        config = workdir / "bridge.toml"
        config.write_text(f"[estimator]\nstatus_hz = {STATUS_HZ:g}\n")
        zenoh_flags_bridge = [*zenoh_flags, "--config", str(config)]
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
                                   "--zenoh-listen", bridge_ep, *zenoh_flags_bridge, "--view", "off", "--json"]  # fmt: skip
            self.procs["emulator"] = self._spawn("emulator")
            self._wait_path(workdir / "lidar", 60.0)
        elif mode == "run":
            self.argv["emulator"] = [py, "-m", "firmware_sim", "--opencr-link", str(workdir / "opencr"),
                                     "--lidar-link", str(workdir / "lidar"), *fault_flags,
                                     "--zenoh-listen", emu_ep, *zenoh_flags]  # fmt: skip
            self.argv["bridge"] = [py, "-m", "bridge.cli", "run", "--opencr", str(workdir / "opencr"),
                                   "--lidar", str(workdir / "lidar"),
                                   "--initial-pose=" + ",".join(f"{v:g}" for v in START_POSE),
                                   "--zenoh-listen", bridge_ep, *zenoh_flags_bridge, "--view", "off", "--json"]  # fmt: skip
            self.procs["emulator"] = self._spawn("emulator")
            self._wait_path(workdir / "lidar", 60.0)
        elif mode == "sim":
            self.argv["bridge"] = [py, "-m", "bridge.cli", "sim", "--drive", "zenoh", *fault_flags,
                                   "--zenoh-listen", bridge_ep, *zenoh_flags_bridge, "--view", "off", "--json"]  # fmt: skip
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
                self.argv[name],
                cwd=ROOT,
                stdout=subprocess.DEVNULL,
                stderr=err,
                preexec_fn=_die_with_parent,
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


class SoakStopped(Exception):
    """The soak was asked to stop (a signal) before its end."""


def _figures_now(soak: Soak, since: float) -> dict[str, Any]:
    poses, truth, health, counts = soak.watch.snapshot()
    return analyse(soak.windows(), poses, truth, health, counts, since, time.time())


def _report(
    soak: Soak, a: dict[str, Any], fig0: dict[str, Any], trend: list[dict[str, Any]], **about: Any
) -> dict[str, Any]:
    with soak.watch.lock:
        status = dict(soak.watch.status)
    return {**a, "recovery": ttr_summary(a["recoveries"]), "start": fig0, "end": soak.figures(),
            "trend": trend, "counters": device_counters(status),
            "commands_sent": soak.commands_sent, "workdir": str(soak.dir), "argv": soak.argv,
            **about}  # fmt: skip


def run_soak(
    minutes: float,
    seed: int = 0,
    faults: str | None = None,
    out: Callable[[str], None] = print,
    mode: str = "run",
    checkpoint: Callable[[dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """The whole soak (also called in-process by tests/test_soak.py); returns the report.

    ``checkpoint`` gets the report so far every minute, and once more if the run ends early
    (with ``stopped``: why) before the exception goes on."""
    workdir = Path(tempfile.mkdtemp(prefix="tb3-soak-"))
    after_s = 60.0  # the bridge's start-up on a loaded machine, then SETTLE_S of clean tracking
    spec = faults or default_faults(minutes, after_s, mode)
    out(f"faults: {spec}")
    soak = Soak(workdir, spec, seed, mode)
    t_emu = time.time()
    about: dict[str, Any] = {"faults_spec": spec, "minutes": minutes, "mode": mode,
                             "minutes_done": 0.0, "complete": False}  # fmt: skip
    fig0: dict[str, Any] | None = None
    trend: list[dict[str, Any]] = []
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
            soak.check_alive()
            if time.time() >= next_line:
                next_line += 60.0
                about["minutes_done"] = round((time.time() - t_emu - after_s) / 60.0, 2)
                a, fig = _figures_now(soak, since), soak.figures()
                trend.append({"minute": about["minutes_done"], "load": os.getloadavg()[0], **fig})
                out(progress_line(about["minutes_done"], minutes, a, fig, fig0))
                if checkpoint is not None:
                    checkpoint(_report(soak, a, fig0, trend, **about))
        time.sleep(GRACE_S)  # the last window's recovery
        about.update(minutes_done=float(minutes), complete=True)
        return _report(soak, _figures_now(soak, since), fig0, trend, **about)
    except BaseException as exc:
        if checkpoint is not None and fig0 is not None:
            about["stopped"] = f"{type(exc).__name__}: {exc}"
            about["minutes_done"] = round(max(0.0, time.time() - t_emu - after_s) / 60.0, 2)
            checkpoint(_report(soak, _figures_now(soak, since), fig0, trend, **about))
        raise
    finally:
        soak.close()


def _stop_on_signals() -> None:
    """SIGTERM / SIGHUP / SIGINT: end the run with its figures (SoakStopped); once only."""

    def stop(signum: int, frame: object) -> None:
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
            signal.signal(sig, signal.SIG_IGN)  # the cleanup must finish
        raise SoakStopped(f"signal {signal.Signals(signum).name}")

    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        signal.signal(sig, stop)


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
    ap.add_argument("--json", type=Path, metavar="OUT",
                    help="write the report as JSON (rewritten every minute while it runs)")  # fmt: skip
    args = ap.parse_args()

    def out(line: str) -> None:
        print(line, flush=True)

    last: list[dict[str, Any]] = []

    def checkpoint(report: dict[str, Any]) -> None:
        last[:] = [report]
        if args.json:
            write_json(args.json, report)

    _stop_on_signals()
    out(machine_line())
    out("command: " + shlex.join([Path(sys.executable).name, *sys.argv]))
    out(f"started {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}, pid {os.getpid()}")
    try:
        report = run_soak(args.minutes, args.seed, args.faults, out, args.mode, checkpoint)
    except (SoakStopped, Exception) as exc:
        out(f"soak ended early at {time.strftime('%H:%M:%S UTC', time.gmtime())}: "
            f"{type(exc).__name__}: {exc}")  # fmt: skip
        if last:
            print_report(last[0], out)
        return 1
    checkpoint(report)
    print_report(report, out)
    out(f"ended {time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
