"""``tb3-bridge replay --view``: the replay paced at real time (or ``--speed X``), shown live.

A :class:`ReplayPacer` is the replay's per-scan hook (bridge/offline/replay.py ``on_scan``): after
each scan's filter cycle it hands that scan, the odometry pose, the estimate and (at most
:data:`PARTICLES_HZ`) the particles to the views as the same JSON payloads the bridge publishes
on Zenoh (bridge/net/payloads.py), then waits until the scan's log time is due on the wall clock
at the chosen speed. The page's Pause / Play / Step / speed arrive through :meth:`control`; an
initial pose dragged on the page is validated by bridge/net/payloads.py as any ``NS/initialpose``
and applied before the next scan. The replay runs on the caller's thread; the views on theirs.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import threading
import time
from collections.abc import Callable, Iterator
from types import SimpleNamespace
from typing import Any

import numpy as np

from bridge.config import BridgeConfig
from bridge.net import payloads
from bridge.view.feed import Feed
from bridge.view.hub import ViewHub

__all__ = ["PARTICLES_HZ", "ReplayPacer", "replay_views"]

PARTICLES_HZ = 2.0
STATUS_PERIOD_S = 1.0


class ReplayPacer:
    """Pacing, pause and step of one replay, and its data for the views (see the module doc)."""

    def __init__(
        self, namespace: str, speed: float | None, *, laser: tuple[float, float, float]
    ) -> None:
        self.ns = namespace
        self.speed = speed  # None: as fast as possible
        self.laser = laser
        self.done = 0
        self.total = 0
        self.log_s = 0.0
        self.finished = False
        self.paused = False
        self._steps = 0  # scans allowed while paused (Step)
        self._cond = threading.Condition()
        self._pending: payloads.InitialPoseCommand | None = None
        self._t0: tuple[float, float] | None = None  # (log stamp, wall time) pacing starts from
        self._last_particles = -math.inf
        self._last_status = -math.inf
        self._seq = 0
        self._first: float | None = None
        self._feed: Feed | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self.initializations = 0

    # -- the views' side (their thread) -------------------------------------------------------

    def attach(self, feed: Feed, loop: asyncio.AbstractEventLoop) -> ReplayPacer:
        """bridge/view/hub.py's ``attach``: the replay is the one robot of this feed."""
        self._feed, self._loop = feed, loop
        feed.robot(self.ns, True)
        return self

    def initialpose(self, ns: str, doc: dict[str, Any]) -> None:
        command = payloads.parse_initialpose(json.dumps(doc))  # PayloadError is a ValueError
        with self._cond:
            self._pending = command

    def cmd_vel(self, ns: str, linear: float, angular: float) -> None:
        raise ValueError("a replay has no robot to drive")

    def control(self, doc: dict[str, Any]) -> None:
        action = doc.get("action")
        with self._cond:
            if action == "pause":
                self.paused = True
            elif action == "play":
                self.paused = False
                self._t0 = None  # pace on from where it is, not from where it was
            elif action == "step":
                self.paused = True
                self._steps += 1
            elif action == "speed":
                speed = doc.get("speed")
                if isinstance(speed, bool) or not isinstance(speed, int | float):
                    raise ValueError("speed must be a number")
                if not (math.isfinite(speed) and 0 < speed <= 1000):
                    raise ValueError(f"speed {speed} is not in (0, 1000]")
                self.speed = float(speed)
                self._t0 = None
            else:
                raise ValueError(f"unknown replay action {action!r}")
            self._cond.notify_all()

    def state(self) -> dict[str, Any]:
        return {
            "paused": self.paused,
            "speed": self.speed,
            "done": self.done,
            "total": self.total,
            "log_s": round(self.log_s, 2),
            "finished": self.finished,
        }

    # -- the replay's side (its thread) ---------------------------------------------------------

    def __call__(
        self,
        index: int,
        total: int,
        scan: Any,
        odom: tuple[float, float, float],
        result: Any,
        localizer: Any,
    ) -> None:
        """After scan ``index`` of ``total``: show it, apply a dragged pose, wait until due."""
        self.done, self.total = index + 1, total
        stamp = float(result.stamp)
        if self._first is None:
            self._first = stamp
        self.log_s = stamp - self._first
        self._publish(scan, odom, result, localizer)
        with self._cond:
            pending, self._pending = self._pending, None
        if pending is not None:
            _initialize(localizer, pending)
            self.initializations += 1
        self._wait(stamp)
        if index + 1 == total:
            self.finished = True

    def _wait(self, stamp: float) -> None:
        with self._cond:
            while self.paused and self._steps == 0:
                self._cond.wait(0.2)
            if self._steps:
                self._steps -= 1
                self._t0 = None
                return
            if self.speed is None:
                return
            if self._t0 is None:
                self._t0 = (stamp, time.monotonic())
            due = self._t0[1] + (stamp - self._t0[0]) / self.speed
            while not self.paused and (delay := due - time.monotonic()) > 0:
                self._cond.wait(min(delay, 0.2))
                if self._t0 is None:  # the speed changed: pace on from here
                    return

    def _push(self, topic: str, payload: bytes) -> None:
        if self._feed is not None and self._loop is not None:
            with contextlib.suppress(RuntimeError):  # the view's loop has stopped
                self._loop.call_soon_threadsafe(self._feed.push, self.ns, topic, payload)

    def _publish(self, scan: Any, odom: tuple[float, float, float], result: Any, loc: Any) -> None:
        stamp = float(result.stamp)
        n = len(scan.ranges)
        view = SimpleNamespace(
            stamp=float(scan.stamp),
            frame_id=scan.frame_id,
            angle_min=float(scan.angle_min),
            angle_increment=float(scan.angle_increment),
            time_increment=float(scan.time_increment),
            scan_time=float(scan.time_increment) * n,
            range_min=float(scan.range_min),
            range_max=float(scan.range_max),
            ranges=np.asarray(scan.ranges, dtype=np.float64),
            intensities=np.zeros(0),
        )
        self._push("scan", payloads.encode_scan(view))
        self._push("odom", payloads.encode_odom(stamp, *odom, 0.0, 0.0))
        self._seq += 1
        self._push(
            "pose",
            payloads.encode_pose(
                stamp, result.x, result.y, result.yaw, result.covariance, self._seq
            ),
        )
        now = time.monotonic()
        if now - self._last_particles >= 1.0 / PARTICLES_HZ:
            self._last_particles = now
            particles, weights = loc.mcl.particles, loc.mcl.weights
            self._push("particles", payloads.encode_particles(stamp, particles, weights))
        if now - self._last_status >= STATUS_PERIOD_S:
            self._last_status = now
            status = {
                "stamp": stamp,
                "command": "replay",
                "model": None,
                "devices": {},
                "estimator": {"pose_source": result.source, **loc.status()},
                "replay": self.state(),
            }
            self._push("status", payloads.encode_status(status))


def _initialize(localizer: Any, cmd: payloads.InitialPoseCommand) -> None:
    """A validated initial pose, as the Localizer takes it (x, y, yaw block of the covariance)."""
    if cmd.global_localization:
        localizer.initialize_global()
        return
    cov = None
    if cmd.covariance is not None:
        idx = [0, 1, 5]
        cov = np.asarray(cmd.covariance, dtype=np.float64).reshape(6, 6)[np.ix_(idx, idx)]
    localizer.initialize_pose((cmd.x, cmd.y, cmd.yaw), cov)


@contextlib.contextmanager
def replay_views(
    config: BridgeConfig,
    grid: Any,
    laser: tuple[float, float, float] | None,
    say: Callable[[str], None],
    *,
    linger: bool = False,
) -> Iterator[ReplayPacer | None]:
    """The replay's hook (None without --view, --foxglove and --speed) and its views. With the
    web page and ``linger``, the views stay up after the last scan until Ctrl-C."""
    v = config.view
    web = v.web not in (None, "off")
    views = web or v.foxglove not in (None, "off")
    if not views and v.speed is None:
        yield None
        return
    laser = laser or (0.0, 0.0, 0.0)
    speed = v.speed if v.speed is not None else (1.0 if views else None)
    pacer = ReplayPacer(config.namespace, speed, laser=laser)
    hub = ViewHub(
        v,
        mode="replay",
        grid=grid,
        attach=pacer.attach,
        web_default=None,
        laser={"x": laser[0], "y": laser[1], "yaw": laser[2]},
        namespace=config.namespace,
    )
    for line in hub.start():
        say(line)
    try:
        yield pacer
        if web and linger:
            say("replay finished; the live view stays up (Ctrl-C to quit)")
            with contextlib.suppress(KeyboardInterrupt):
                while True:
                    time.sleep(1.0)
    finally:
        hub.stop()
