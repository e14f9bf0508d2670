"""A ``tb3-bridge sim`` under attack, watched from outside: for tests/test_hostile_input.py and
benchmarks/hostile.py.

:class:`AttackedSim` starts ``tb3-bridge sim --drive zenoh --ros2 bridge`` on a loopback endpoint and
a watcher session that records every pose (arrival time), the true pose at 25 Hz, every NS/status
document and the sim's resident memory. :meth:`AttackedSim.attack` runs hostile peers
(tests/hostile_peers.py) as separate processes and returns a :class:`Window` of what the bridge did
meanwhile.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from tests.bridge_helpers import free_port
from tests.procs import Proc

ROOT = Path(__file__).resolve().parents[1]
BURGER_MAX_V, BURGER_MAX_W = 0.22, 2.84  # drivers/tb3_models.py


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


@dataclass
class Window:
    """What the bridge did during one attack (or a quiet period)."""

    seconds: float
    pose_rate_hz: float
    pose_gap_max_s: float
    latency_p99_ms: float | None  # the bridge's own last byte → put, from NS/status
    rss_start_mb: float
    rss_mid_mb: float  # half-way: Zenoh's buffers have grown to what the attack needs
    rss_end_mb: float
    max_speed_m_s: float
    max_turn_rad_s: float
    rejected: dict[str, dict[str, int]]  # per source: reason → count during the window
    superseded: dict[str, int]
    accepted: dict[str, int]
    peers: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items()}


def _max_rates(truth: np.ndarray, span_s: float = 0.5) -> tuple[float, float]:
    """The largest true speed (m/s) and turn rate (rad/s) over any ``span_s`` of the window:
    averaged over half a second, so the emulator's wheel-slip noise on single 40 ms steps does
    not read as disobeying the clamp. ``truth``: (N, 4) [stamp, x, y, yaw]."""
    t, yaw = truth[:, 0], np.unwrap(truth[:, 3])
    j = np.searchsorted(t, t + span_s)
    i = np.flatnonzero(j < len(t))
    if i.size == 0:
        return 0.0, 0.0
    dt = t[j[i]] - t[i]
    dist = np.hypot(truth[j[i], 1] - truth[i, 1], truth[j[i], 2] - truth[i, 2])
    return float(np.max(dist / dt)), float(np.max(np.abs(yaw[j[i]] - yaw[i]) / dt))


class AttackedSim:
    def __init__(self, workdir: Path, *extra: str) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        argv = [sys.executable, "-m", "bridge.cli", "sim", "--drive", "zenoh", "--ros2", "bridge"]
        argv += [
            "--json",
            "--zenoh-multicast",
            "off",
            "--zenoh-listen",
            self.endpoint,
            "--view",
            "off",
            *extra,
        ]
        env = {**os.environ, "TMPDIR": str(workdir)}
        self.sim = Proc(argv, env=env, cwd=ROOT, output="stderr")
        self.poses: list[float] = []
        self.truth: list[tuple[float, float, float, float]] = []
        self.status: list[tuple[float, dict[str, Any]]] = []
        self._lock = threading.Lock()
        self.session = self._connect()
        self._subs = [
            self.session.declare_subscriber("tb3/pose", self._on_pose),
            self.session.declare_subscriber("tb3/sim/ground_truth", self._on_truth),
            self.session.declare_subscriber("tb3/status", self._on_status),
        ]

    def _connect(self, timeout: float = 60.0) -> zenoh.Session:
        deadline = time.monotonic() + timeout
        while True:
            if not self.sim.running():
                self.sim.stop()
                raise RuntimeError("the sim exited: " + self.sim.output(20))
            cfg = zenoh.Config()
            cfg.insert_json5("mode", '"peer"')
            cfg.insert_json5("connect/endpoints", json.dumps([self.endpoint]))
            cfg.insert_json5("connect/timeout_ms", "1000")
            cfg.insert_json5("connect/exit_on_failure", "true")
            cfg.insert_json5("scouting/multicast/enabled", "false")
            try:
                return zenoh.open(cfg)
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    def _on_pose(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self.poses.append(time.monotonic())

    def _on_truth(self, sample: zenoh.Sample) -> None:
        d = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.truth.append((float(d["stamp"]), float(d["x"]), float(d["y"]), float(d["yaw"])))

    def _on_status(self, sample: zenoh.Sample) -> None:
        doc = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.status.append((time.monotonic(), doc))

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until poses flow at the scan rate."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                recent = [t for t in self.poses if t > time.monotonic() - 2.0]
            if len(recent) >= 8:
                return
            if not self.sim.running():
                raise RuntimeError("the sim exited: " + self.sim.output(20))
            time.sleep(0.1)
        raise AssertionError("no steady poses from the sim: " + self.sim.output(20))

    def attack(self, kinds: list[str], seconds: float, nice: int = 0) -> Window:
        """Run one peer process per entry of ``kinds`` (repeat a kind for two peers), each at
        scheduling priority ``nice`` (19: the attackers take only the CPU the bridge leaves,
        as peers on other machines would)."""
        t0, wall0 = time.monotonic(), time.time()
        rss0 = rss_mb(self.sim.pid)
        inbound0 = self._inbound()
        peers = [
            subprocess.Popen(
                [
                    "nice",
                    "-n",
                    str(nice),
                    sys.executable,
                    "-m",
                    "tests.hostile_peers",
                    k,
                    self.endpoint,
                    str(seconds),
                ],
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )  # fmt: skip
            for k in kinds
        ]
        time.sleep(seconds / 2)
        rss_mid = rss_mb(self.sim.pid)  # after the attack's start-up: buffers have grown
        results = []
        if not peers:  # a quiet window: as long as an attack
            time.sleep(seconds / 2)
        for p in peers:
            out, err = p.communicate(timeout=seconds + 60)
            results.append(
                json.loads(out.strip().splitlines()[-1]) if out.strip() else {"error": err[-500:]}
            )
        t1, wall1 = time.monotonic(), time.time()
        self._settle()
        return self._window(t0, t1, wall0, wall1, (rss0, rss_mid), inbound0, results)

    def _settle(self, timeout: float = 15.0) -> None:
        """Until two status documents in a row count the same inbound totals: every message
        the peers sent and Zenoh delivered has been counted (a flood leaves a backlog)."""
        deadline = time.monotonic() + timeout
        last = None
        while time.monotonic() < deadline:
            time.sleep(1.1)  # NS/status is published at 1 Hz
            totals = json.dumps(self._inbound(), sort_keys=True)
            if totals == last:
                return
            last = totals

    def _inbound(self) -> dict[str, Any]:
        with self._lock:
            doc = self.status[-1][1] if self.status else {}
        return ((doc.get("zenoh") or {}).get("inbound")) or {}

    def _window(
        self, t0: float, t1: float, wall0: float, wall1: float, rss: tuple[float, float],
        inbound0: dict[str, Any], peers: list[dict[str, Any]],
    ) -> Window:  # fmt: skip
        with self._lock:
            poses = [t for t in self.poses if t0 <= t <= t1]
            truth = np.array([p for p in self.truth if wall0 <= p[0] <= wall1])
            latest = self.status[-1][1] if self.status else {}
        gaps = np.diff(poses) if len(poses) > 1 else np.array([t1 - t0])
        speed, turn = _max_rates(truth) if len(truth) > 2 else (0.0, 0.0)
        inbound1 = ((latest.get("zenoh") or {}).get("inbound")) or {}
        rejected: dict[str, dict[str, int]] = {}
        superseded: dict[str, int] = {}
        accepted: dict[str, int] = {}
        for src, d in inbound1.items():
            before = inbound0.get(src, {})
            reasons = {
                r: n - before.get("rejected", {}).get(r, 0)
                for r, n in d.get("rejected", {}).items()
            }
            rejected[src] = {r: n for r, n in reasons.items() if n}
            superseded[src] = d.get("superseded", 0) - before.get("superseded", 0)
            accepted[src] = d.get("accepted", 0) - before.get("accepted", 0)
        lat = ((latest.get("pose") or {}).get("latency_ms") or {}).get("p99")
        return Window(
            seconds=round(t1 - t0, 2),
            pose_rate_hz=round(len(poses) / (t1 - t0), 2),
            pose_gap_max_s=round(float(gaps.max()), 3),
            latency_p99_ms=lat,
            rss_start_mb=round(rss[0], 1),
            rss_mid_mb=round(rss[1], 1),
            rss_end_mb=round(rss_mb(self.sim.pid), 1),
            max_speed_m_s=round(speed, 3),
            max_turn_rad_s=round(turn, 3),
            rejected=rejected,
            superseded=superseded,
            accepted=accepted,
            peers=peers,
        )

    def still_after(self, seconds: float) -> float:
        """The largest true turn rate (rad/s) over the last ``seconds``."""
        with self._lock:
            truth = np.array(self.truth[-int(seconds * 25) :])
        if len(truth) < 3:
            return math.nan
        dt = np.maximum(np.diff(truth[:, 0]), 1e-3)
        return float(np.max(np.abs(np.angle(np.exp(1j * np.diff(truth[:, 3])))) / dt))

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()
        self.sim.stop(timeout=15)
