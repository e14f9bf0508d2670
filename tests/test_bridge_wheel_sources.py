"""End to end with the other wheel sources: CAN encoders and XL430 motors, and the LDS-01 autostart.

- ``tb3-bridge sim --encoders can`` localizes as well as the OpenCR path: both
  runs as subprocesses, the same bound on the summary's RMS error, and the CAN odometry checked
  against the true path over Zenoh so a broken encoder path cannot hide behind the lidar.
- ``tb3-bridge run --can SPEC`` and ``tb3-bridge run --motors LINK`` against ``python -m
  firmware_sim`` in another process: poses at the scan rate, the wheel
  source connected in ``NS/status``, and ``NS/cmd_vel`` moving the emulated robot
  (``NS/sim/ground_truth``).
- ``python -m firmware_sim --lidar-autostart``: the LDS-01 streams from power-up (units built
  after Oct 2017), so a raw serial read sees packets without sending 'b'.

The emulated lidar in the two-process runs senses the built-in map (``--world MAP``), as in
tests/test_sim_e2e.py, so the accuracy check measures the bridge rather than the map's error.
"""

from __future__ import annotations

import json
import math
import re
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import serial
import zenoh
from bridge_helpers import free_port
from procs import Proc, procs
from waiting import wait_for_sync

from drivers.lds01 import PACKETS_PER_REVOLUTION, LDS01Codec, LDS01Packet
from estimator.maps import builtin_map_path

BIN = Path(sys.executable).parent
MAP = str(builtin_map_path("turtlebot3_world"))
START = "-2.0,-0.5,0.0"
# One bound for both wheel sources (measured 3.8-4.4 cm RMS from 10 s on, both paths, seeds 0-4,
# 25 s runs, on this loaded 2-core machine; the map itself is 1-8 cm off the world: docs/bridge.md)
RMS_BOUND_M = 0.06
MIN_POSE_RATE_HZ = 4.5  # one pose per LDS-01 revolution (5 Hz), with a margin for load


class Listener:
    """A plain Zenoh peer on 127.0.0.1 (multicast and gossip off) collecting ``PREFIX/**``."""

    def __init__(self, endpoints: list[str], prefix: str = "tb3") -> None:
        doc = {
            "mode": "peer",
            "connect": {"endpoints": endpoints},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
        self.prefix = prefix
        self.session = zenoh.open(zenoh.Config.from_json5(json.dumps(doc)))
        self._lock = threading.Lock()
        self._samples: dict[str, list[tuple[float, Any]]] = {}
        self._sub = self.session.declare_subscriber(f"{prefix}/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            doc = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self._samples.setdefault(str(sample.key_expr), []).append((time.monotonic(), doc))

    def docs(self, key: str, since: float = 0.0) -> list[Any]:
        with self._lock:
            return [d for t, d in self._samples.get(f"{self.prefix}/{key}", []) if t >= since]

    def last(self, key: str) -> Any:
        got = self.docs(key)
        return got[-1] if got else {}

    def rate(self, key: str, window: float) -> float:
        return len(self.docs(key, since=time.monotonic() - window)) / window

    def wheels(self) -> dict[str, Any]:
        return self.last("status").get("devices", {}).get("wheels", {})

    def put(self, key: str, doc: Any) -> None:
        self.session.put(f"{self.prefix}/{key}", json.dumps(doc))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


@contextmanager
def listening(*endpoints: str, prefix: str = "tb3") -> Iterator[Listener]:
    """Peers do not forward for each other: connect to every process whose keys we read."""
    client = Listener(list(endpoints), prefix)
    try:
        yield client
    finally:
        client.close()


def _path_length(docs: list[dict[str, float]]) -> float:
    return sum(
        math.hypot(b["x"] - a["x"], b["y"] - a["y"]) for a, b in zip(docs, docs[1:], strict=False)
    )


def _zenoh(port: int) -> list[str]:
    return ["--zenoh-listen", f"tcp/127.0.0.1:{port}", "--zenoh-multicast", "off"]


# -- 1. tb3-bridge sim --encoders can localizes as well as the OpenCR path ---------------------------


SIM_S = 25  # the summary's RMS leaves out the first 10 s (bridge.service.sim.SETTLE_S): 15 s of tracking


def _sim(encoders: str, port: int) -> list[str]:
    return [
        str(BIN / "tb3-bridge"), "sim", "--duration", str(SIM_S), "--json", "--seed", "1",
        "--encoders", encoders, "--namespace", encoders, *_zenoh(port),
    ]  # fmt: skip


@pytest.mark.slow
@pytest.mark.timeout(90)
def test_sim_with_can_encoders_localizes_as_well_as_the_opencr_path() -> None:
    ports = {"opencr": free_port(), "can": free_port()}
    summaries: dict[str, dict[str, Any]] = {}
    odometry: dict[str, tuple[float, float, dict[str, Any]]] = {}
    with procs() as running:
        # both at once (half the wall time); each under its own namespace and Zenoh port
        sims = {enc: Proc(_sim(enc, port)) for enc, port in ports.items()}
        running.extend(sims.values())
        for proc in sims.values():
            proc.wait_line("tb3-bridge sim:")
        with (
            listening(f"tcp/127.0.0.1:{ports['opencr']}", prefix="opencr") as a,
            listening(f"tcp/127.0.0.1:{ports['can']}", prefix="can") as b,
        ):
            clients = {"opencr": a, "can": b}
            wait_for_sync(lambda: all(c.docs("odom") for c in (a, b)), 30, "odometry from both")
            time.sleep(10.0)  # the patrol drives about 2 m meanwhile
            for enc, c in clients.items():
                odom, truth = c.docs("odom"), c.docs("sim/ground_truth")
                odometry[enc] = (_path_length(odom), _path_length(truth), c.wheels())
        for enc, proc in sims.items():
            proc.p.wait(SIM_S + 40)
            assert proc.p.returncode == 0, proc.output()
            last = [ln for ln in proc.lines if ln.startswith('{"summary"')]
            assert last, proc.output()
            summaries[enc] = json.loads(last[-1])["summary"]
    for enc in ports:
        s, (odom_m, truth_m, wheels) = summaries[enc], odometry[enc]
        print(
            f"{enc}: {s['pose_rate_hz']} Hz, RMS {100 * s['rms_position_error_m']:.1f} cm, max "
            f"{100 * s['max_position_error_m']:.1f} cm, yaw RMS {math.degrees(s['rms_yaw_error_rad']):.2f} deg; "
            f"odometry path {odom_m:.2f} m vs true {truth_m:.2f} m"
        )
        assert s["pose_rate_hz"] >= MIN_POSE_RATE_HZ, s
        assert s["odometry_only_poses"] <= 3, s  # the lidar kept up (a stall on a loaded host)
        assert s["rms_position_error_m"] < RMS_BOUND_M, s
        assert s["rms_yaw_error_rad"] < math.radians(3.0), s
        # the wheel odometry itself follows the true path (wheel slip is on: a few % apart)
        assert truth_m > 1.0 and abs(odom_m - truth_m) < 0.1 * truth_m, (enc, odom_m, truth_m)
        assert wheels.get("connected") and wheels.get("rate_hz", 0) >= 15, wheels
    can_wheels = odometry["can"][2]
    assert can_wheels["bus"].startswith("virtual:") and can_wheels["counters"]["samples"] > 200
    assert can_wheels["rate_hz"] >= 40  # 50 Hz WHEEL_LEFT/RIGHT pairs (docs/can.md)


# -- 2, 3. tb3-bridge run with CAN encoders or XL430 motors, against python -m firmware_sim ------------


def _firmware(*devices: str, port: int) -> list[str]:
    return [
        sys.executable, "-m", "firmware_sim", *devices, "--world", MAP, f"--start-pose={START}",
        *_zenoh(port),
    ]  # fmt: skip


def _bridge(*wheels: str, lidar: Path, port: int) -> list[str]:
    return [
        str(BIN / "tb3-bridge"), "run", *wheels, "--lidar", str(lidar), f"--initial-pose={START}",
        *_zenoh(port),
    ]  # fmt: skip


def _check_poses_and_driving(client: Listener, bridge: Proc) -> None:
    """Poses at the scan rate near the truth; cmd_vel moves the robot; a zero command stops it."""
    wait_for_sync(lambda: client.rate("pose", 2.0) > 0, 60, "the first poses")
    wait_for_sync(lambda: client.wheels().get("connected"), 20, "the wheel source connected")
    time.sleep(3.0)
    assert client.rate("pose", 3.0) >= MIN_POSE_RATE_HZ, bridge.output()
    assert client.rate("sim/ground_truth", 3.0) >= 15
    assert client.last("status")["estimator"]["pose_source"] == "mcl"

    before = client.last("sim/ground_truth")
    end = time.monotonic() + 3.0
    while time.monotonic() < end:  # 0.1 m/s and a slow turn, repeated inside the 0.5 s deadman
        client.put("cmd_vel", {"linear": 0.1, "angular": 0.2})
        time.sleep(0.1)
    client.put("cmd_vel", {"linear": 0.0, "angular": 0.0})
    time.sleep(1.5)  # stops within 0.6 s (the 0.5 s deadman); then the last poses settle
    after = client.last("sim/ground_truth")
    moved = math.hypot(after["x"] - before["x"], after["y"] - before["y"])
    turned = abs(math.remainder(after["yaw"] - before["yaw"], 2 * math.pi))
    print(f"cmd_vel 0.1 m/s, 0.2 rad/s for 3 s: moved {moved:.3f} m, turned {turned:.3f} rad")
    assert 0.15 < moved < 0.45 and 0.3 < turned < 0.9, (before, after)  # 0.3 m, 0.6 rad asked
    time.sleep(1.0)
    still = client.last("sim/ground_truth")
    assert math.hypot(still["x"] - after["x"], still["y"] - after["y"]) < 1e-3  # it stopped
    inbound = client.last("status")["zenoh"]["inbound"]["cmd_vel"]
    assert inbound["accepted"] >= 10 and not inbound["rejected"], inbound
    # the estimate followed the motion (the robot stands still at the end)
    pose = client.last("pose")
    assert math.hypot(pose["x"] - still["x"], pose["y"] - still["y"]) < 0.10, (pose, still)
    assert abs(math.remainder(pose["yaw"] - still["yaw"], 2 * math.pi)) < math.radians(5), (
        pose,
        still,
    )
    assert bridge.p.poll() is None


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_run_with_can_encoders_against_the_emulator_process(tmp_path: Path) -> None:
    fw_port, br_port = free_port(), free_port()
    lidar = tmp_path / "lidar"
    with procs() as running:
        fw = Proc(
            _firmware("--can", "socketcand:127.0.0.1:0", "--lidar-link", str(lidar), port=fw_port)
        )
        running.append(fw)
        fw.wait_line("ready")
        # port 0 asked: the printed spec carries the real port (and the channel)
        spec = next(
            m.group(1) for ln in fw.lines if (m := re.search(r"can on (socketcand:\S+)", ln))
        )
        assert re.fullmatch(r"socketcand:127\.0\.0\.1:[1-9]\d*:\w+", spec), spec
        br = Proc(_bridge("--can", spec, lidar=lidar, port=br_port))
        running.append(br)
        with listening(f"tcp/127.0.0.1:{br_port}", f"tcp/127.0.0.1:{fw_port}") as client:
            _check_poses_and_driving(client, br)
            wheels = client.wheels()
            assert wheels["bus"] == spec and wheels["ready"], wheels
            assert wheels["rate_hz"] >= 40 and wheels["counters"]["crc_errors"] == 0, wheels
        assert br.stop(signal.SIGINT) == 0, br.output()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_run_with_xl430_motors_against_the_emulator_process(tmp_path: Path) -> None:
    fw_port, br_port = free_port(), free_port()
    motors, lidar = tmp_path / "motors", tmp_path / "lidar"
    with procs() as running:
        fw = Proc(_firmware("--motors-link", str(motors), "--lidar-link", str(lidar), port=fw_port))
        running.append(fw)
        fw.wait_line("ready")
        br = Proc(_bridge("--motors", str(motors), lidar=lidar, port=br_port))
        running.append(br)
        with listening(f"tcp/127.0.0.1:{br_port}", f"tcp/127.0.0.1:{fw_port}") as client:
            _check_poses_and_driving(client, br)
            wheels = client.wheels()
            assert wheels["port"] == str(motors) and wheels["rate_hz"] >= 15, wheels
        assert br.stop(signal.SIGINT) == 0, br.output()


# -- 4. under CPU load: every wheel source, no refused command, no down/up transition -------------

LOAD_S = 30.0  # cmd_vel at 10 Hz for this long, beside two CPU-burning processes


def _start_pair(source: str, tmp_path: Path, running: list[Proc]) -> tuple[Proc, int, int]:
    """``python -m firmware_sim`` offering ``source`` and a lidar, then ``tb3-bridge run`` on
    them; returns the bridge and both Zenoh ports."""
    fw_port, br_port = free_port(), free_port()
    lidar, link = tmp_path / "lidar", tmp_path / source
    device = {
        "can": ["--can", "socketcand:127.0.0.1:0"],
        "opencr": ["--opencr-link", str(link)],
        "motors": ["--motors-link", str(link)],
    }[source]
    fw = Proc(_firmware(*device, "--lidar-link", str(lidar), port=fw_port))
    running.append(fw)
    fw.wait_line("ready")
    if source == "can":
        spec = next(
            m.group(1) for ln in fw.lines if (m := re.search(r"can on (socketcand:\S+)", ln))
        )
        wheels = ["--can", spec]
    else:
        wheels = [f"--{source}", str(link)]
    br = Proc(_bridge(*wheels, lidar=lidar, port=br_port))
    running.append(br)
    return br, fw_port, br_port


TRANSITIONS = ("stalls", "recoveries", "silences", "losses", "connect_failures", "reconnects")


@pytest.mark.slow
@pytest.mark.timeout(180)
@pytest.mark.parametrize("source", ["can", "opencr", "motors"])
def test_wheel_source_under_cpu_load_takes_every_command_and_never_flaps(
    tmp_path: Path, source: str, cpu_burners: list[Any]
) -> None:
    """Two CPU-burning processes beside the emulator and the bridge for 30 s of cmd_vel at
    10 Hz: poses at >= 4.5 Hz, zero refused commands, and the wheel source never went down
    (not ready, stalled, reconnected) in any NS/status of the window."""
    with procs() as running:
        br, fw_port, br_port = _start_pair(source, tmp_path, running)
        with listening(f"tcp/127.0.0.1:{br_port}", f"tcp/127.0.0.1:{fw_port}") as client:
            wait_for_sync(lambda: client.rate("pose", 2.0) > 0, 90, "the first poses")
            wait_for_sync(lambda: client.wheels().get("ready"), 30, "the wheel source ready")
            time.sleep(2.0)
            before = client.wheels()["counters"]
            t0 = time.monotonic()
            sent = 0
            while time.monotonic() - t0 < LOAD_S:  # turn on the spot, nodding back and forth
                forward = 0.04 if int(time.monotonic() - t0) % 4 < 2 else -0.04
                client.put("cmd_vel", {"linear": forward, "angular": 0.3})
                sent += 1
                time.sleep(0.1)
            t1 = time.monotonic()
            client.put("cmd_vel", {"linear": 0.0, "angular": 0.0})
            sent += 1

            def inbound() -> dict[str, Any]:
                return client.last("status")["zenoh"]["inbound"]["cmd_vel"]

            def counted() -> int:  # superseded: a newer command replaced it before the loop ran
                c = inbound()
                return c["accepted"] + c["superseded"] + sum(c["rejected"].values())

            wait_for_sync(
                lambda: counted() >= sent,
                10,
                "the counts",
            )
            window = [d for d in client.docs("status", since=t0) if d]
            poses = len(client.docs("pose", since=t0)) - len(client.docs("pose", since=t1))
            after = client.wheels()["counters"]
            flaps = [
                (d["devices"]["wheels"].get("ready"), d["devices"]["wheels"].get("stalled"))
                for d in window
                if not d["devices"]["wheels"].get("ready") or d["devices"]["wheels"].get("stalled")
            ]
            counts = inbound()
        assert br.p.poll() is None, br.output()
    rate = poses / (t1 - t0)
    changed = {k: after[k] - before[k] for k in TRANSITIONS if after.get(k) != before.get(k)}
    print(
        f"{source} under load: {sent} cmd_vel sent, accepted {counts['accepted']}, superseded "
        f"{counts['superseded']}, rejected {counts['rejected']}; {poses} poses in {t1 - t0:.1f} s = {rate:.2f} Hz; "
        f"{len(window)} status docs, not ready/stalled in {len(flaps)}; counter changes {changed}"
    )
    assert counts["accepted"] + counts["superseded"] == sent and not counts["rejected"], counts
    assert not flaps and not changed, (flaps, changed)
    assert rate >= MIN_POSE_RATE_HZ, rate


# -- 4. python -m firmware_sim --lidar-autostart ----------------------------------------------------


@pytest.mark.timeout(60)
@pytest.mark.parametrize("autostart", [True, False])
def test_lidar_autostart_streams_from_power_up(tmp_path: Path, autostart: bool) -> None:
    lidar = tmp_path / "lidar"
    argv = [sys.executable, "-m", "firmware_sim", "--lidar-link", str(lidar)]
    with procs() as running:
        fw = Proc(argv + (["--lidar-autostart"] if autostart else []))
        running.append(fw)
        fw.wait_line("ready")
        codec = LDS01Codec(checksum="strict")
        packets: list[LDS01Packet] = []
        with serial.Serial(str(lidar), 230400, timeout=0.2) as port:  # nothing written to it
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and len(packets) < 2 * PACKETS_PER_REVOLUTION:
                codec.feed(port.read(4096))
                packets.extend(codec)
        if autostart:
            # good 0xFA packets, every index of a revolution (docs/protocols/lds.md §2)
            assert len(packets) >= 2 * PACKETS_PER_REVOLUTION, codec.counters
            assert {p.index for p in packets} == set(range(PACKETS_PER_REVOLUTION))
            assert codec.counters.dropped_packets == 0
        else:
            assert not packets and codec.counters.garbage_bytes == 0  # an older unit waits for 'b'
        assert fw.stop(signal.SIGINT) == 0, fw.output()
