"""A starved bridge loses rate, never accuracy (docs/overload.md, docs/clock.md).

The emulated OpenCR and LDS-01 run on their own event loop in a thread (devices are not
starved); the bridge's loop is blocked on purpose in bursts of 50-300 ms with short gaps
between them, while the patrol drives the robot. Then: the poses it publishes stay within
6 cm / 2° RMS of the truth at their stamps, revolutions per second (by their stamps) stay at
the lidar's rate, the OpenCR's ROS link (its heartbeat watchdog) never lapses, and the robot
stops on the cmd_vel deadman in time.
"""

from __future__ import annotations

import asyncio
import bisect
import math
import random
import threading
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from waiting import wait_for

from bridge.config import load_config
from bridge.net.payloads import InitialPoseCommand
from bridge.net.zenoh_io import close_session, loopback_config, open_session
from bridge.service.core import BridgeService, PoseEvent
from drivers.velocity import DEADMAN_TIMEOUT_S
from estimator.maps import builtin_map_path, load_map
from firmware_sim.emulator import DEFAULT_START_POSE, EmulatedRobot, EmulatorConfig
from firmware_sim.patrol import default_patrol

pytestmark = pytest.mark.timeout(150)

MIN_BLOCK_S, MAX_BLOCK_S = 0.05, 0.3
STARVE_S = 30.0
SETTLE_S = 6.0
# the deadman zeroes the command 0.5 s after the last one; the write of that zero can wait one
# block of the loop and one 50 ms pass of the driver's cycle
STOP_WITHIN_S = DEADMAN_TIMEOUT_S + MAX_BLOCK_S + 0.1


@dataclass
class Devices:
    """The emulator on its own loop and thread; what the test reads of it, recorded there."""

    emu: EmulatedRobot | None = None
    truth: list[tuple[float, float, float, float]] = field(default_factory=list)
    link_lapses: list[float] = field(default_factory=list)  # epoch times the ROS link dropped
    revolutions: int = 0  # the emulated lidar's own count of the revolutions it sent
    ready: threading.Event = field(default_factory=threading.Event)
    loop: asyncio.AbstractEventLoop | None = None
    stop: asyncio.Event | None = None

    def truth_at(self, t: float) -> tuple[float, float, float] | None:
        i = bisect.bisect_left(self.truth, (t,))
        if i == 0 or i >= len(self.truth):
            return None
        (t0, x0, y0, a0), (t1, x1, y1, a1) = self.truth[i - 1], self.truth[i]
        f = (t - t0) / (t1 - t0) if t1 > t0 else 0.0
        da = math.atan2(math.sin(a1 - a0), math.cos(a1 - a0))
        return x0 + f * (x1 - x0), y0 + f * (y1 - y0), a0 + f * da


async def _serve_devices(dev: Devices, tmp: Path) -> None:
    dev.loop, dev.stop = asyncio.get_running_loop(), asyncio.Event()
    cfg = EmulatorConfig(
        opencr_link=tmp / "opencr", lidar_link=tmp / "lidar", world=str(builtin_map_path())
    )
    async with EmulatedRobot(cfg) as emu:
        dev.emu = emu
        dev.ready.set()
        opencr, lidar = emu.devices["opencr"], emu.devices["lidar"]
        connected = False
        while not dev.stop.is_set():
            dev.truth.append(emu.ground_truth())
            # whole revolutions sent, and the ones it cut short when its own thread ran late
            dev.revolutions = lidar.revolutions + lidar.skipped_units
            if connected and not opencr.ros2_connected:
                dev.link_lapses.append(time.time())
            connected = opencr.ros2_connected
            await asyncio.sleep(0.01)


@contextmanager
def devices(tmp: Path) -> Iterator[Devices]:
    dev = Devices()
    thread = threading.Thread(target=lambda: asyncio.run(_serve_devices(dev, tmp)), daemon=True)
    thread.start()
    assert dev.ready.wait(20), "the emulator did not start"
    try:
        yield dev
    finally:
        assert dev.loop is not None and dev.stop is not None
        dev.loop.call_soon_threadsafe(dev.stop.set)
        thread.join(20)


@asynccontextmanager
async def bridge(tmp: Path) -> AsyncIterator[tuple[BridgeService, list[PoseEvent]]]:
    grid = load_map(builtin_map_path("turtlebot3_world"))
    session = open_session(loopback_config())
    try:
        cfg = load_config(
            "run", {"devices.opencr": str(tmp / "opencr"), "devices.lidar": str(tmp / "lidar")}
        )
        service = BridgeService(
            cfg, session, grid, initial_pose=InitialPoseCommand(*DEFAULT_START_POSE)
        )
        poses: list[PoseEvent] = []
        service.listeners.append(poses.append)
        stop = asyncio.Event()
        task = asyncio.create_task(service.run(stop))
        try:
            await wait_for(lambda: len(poses) > 3, timeout=40, what="the first poses")
            yield service, poses
        finally:
            stop.set()
            await asyncio.wait_for(task, 20)
    finally:
        close_session(session)


async def _starve(until: float, rng: random.Random) -> None:
    """Block the loop (no await) in bursts of 50-300 ms, with 50-250 ms between them."""
    while time.monotonic() < until:
        time.sleep(rng.uniform(MIN_BLOCK_S, MAX_BLOCK_S))
        await asyncio.sleep(rng.uniform(0.05, 0.25))


async def _patrol(service: BridgeService, dev: Devices, last_command: list[float]) -> None:
    patrol = default_patrol("turtlebot3_world")
    while True:
        if dev.truth and service.wheels_ready():
            _, x, y, yaw = dev.truth[-1]
            service.set_velocity(*patrol.command((x, y, yaw)))
            last_command[:] = [time.time()]
        await asyncio.sleep(0.1)


def _errors(poses: list[PoseEvent], dev: Devices, t0: float, t1: float) -> np.ndarray:
    rows = []
    for e in poses:
        r = e.result
        if r.source != "mcl" or not t0 <= r.stamp <= t1:
            continue
        truth = dev.truth_at(r.stamp)
        if truth is not None:
            d_yaw = math.atan2(math.sin(r.yaw - truth[2]), math.cos(r.yaw - truth[2]))
            rows.append((math.hypot(r.x - truth[0], r.y - truth[1]), d_yaw))
    return np.array(rows)


def _stopped_after(dev: Devices, t: float) -> float | None:
    """Seconds from ``t`` until the true robot is still (< 1 cm/s and < 0.02 rad/s over 0.2 s)."""
    samples = [s for s in list(dev.truth) if s[0] >= t]
    for i, (ts, x, y, yaw) in enumerate(samples):
        later = [s for s in samples[i:] if s[0] <= ts + 0.2]
        span = later[-1][0] - ts
        if span < 0.15:
            continue  # the emulator's own thread ran late: too few samples here
        moved = math.hypot(later[-1][1] - x, later[-1][2] - y) / span
        turned = abs(math.atan2(math.sin(later[-1][3] - yaw), math.cos(later[-1][3] - yaw))) / span
        if moved < 0.01 and turned < 0.02:
            return ts - t
    return None


def _revolutions(service: BridgeService, dev: Devices) -> tuple[int, int, float]:
    """(revolutions the bridge received, revolutions the lidar sent, the newest one's stamp)."""
    driver: Any = service.lidar.driver
    assert driver is not None and driver.latest_scan is not None
    return service.scans_received, dev.revolutions, float(driver.latest_scan.stamp)


async def test_a_starved_bridge_loses_rate_not_accuracy(tmp_path: Path) -> None:
    rng = random.Random(7)
    with devices(tmp_path) as dev:
        async with bridge(tmp_path) as (service, poses):
            last_command: list[float] = []
            drive = asyncio.create_task(_patrol(service, dev, last_command))
            await asyncio.sleep(SETTLE_S)
            n0, sent0, s0 = _revolutions(service, dev)
            t0, published0 = time.time(), len(poses)
            await _starve(time.monotonic() + STARVE_S, rng)
            n1, sent1, s1 = _revolutions(service, dev)
            t1, published = time.time(), len(poses) - published0
            # the deadman: no more commands, and the loop still starved
            drive.cancel()
            await asyncio.gather(drive, return_exceptions=True)
            commanded = last_command[0]
            await _starve(time.monotonic() + 2.0, rng)
            overload = service.status()["overload"]
    err = _errors(poses, dev, t0, t1)
    rate = published / (t1 - t0)
    stop_s = _stopped_after(dev, commanded)
    print(
        f"starved {t1 - t0:.0f} s: {published} poses ({rate:.2f} Hz) from {n1 - n0} revolutions "
        f"({sent1 - sent0} sent), "
        f"{(n1 - n0) / (s1 - s0):.3f} rev/s by stamp; RMS {100 * np.sqrt(np.mean(err[:, 0] ** 2)):.1f} cm "
        f"{math.degrees(np.sqrt(np.mean(err[:, 1] ** 2))):.2f}°; stopped {stop_s} s after the last "
        f"command; overload {overload}"
    )
    assert len(err) > 0.3 * STARVE_S  # the rate may fall, but poses keep coming
    assert np.sqrt(np.mean(err[:, 0] ** 2)) <= 0.06
    assert math.degrees(np.sqrt(np.mean(err[:, 1] ** 2))) <= 2.0
    # every revolution the lidar sent arrived once: none split by a late burst, none merged
    assert (n1 - n0) == pytest.approx(sent1 - sent0, rel=0.02, abs=1)
    assert dev.link_lapses == []  # the OpenCR's heartbeat watchdog never fired
    assert stop_s is not None and stop_s <= STOP_WITHIN_S
    assert overload["loop_lag_ms"]["max"] >= 1000 * MIN_BLOCK_S  # the starving was seen
