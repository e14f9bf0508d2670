"""The live page in headless Chromium against ``tb3-bridge sim``, used as a person would.

Everything is checked from the page itself (its canvas and its ``window.tb3view`` state, which
is what it draws from): the map drew, the robot marker follows the emulated robot, arrow keys
drive it and key-up stops it, and dragging an initial pose re-initialises the filter through
the bridge's own validated ``NS/initialpose`` path. A screenshot lands in the test's tmp dir.
"""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from estimator.maps import builtin_map_path, load_map
from tests.bridge_helpers import free_port
from tests.procs import Proc
from tests.view_browser import browser_page, wait_js
from tests.view_helpers import standalone_view

FREE_RGB = (250, 250, 247)  # bridge/view/mapimage.py's free-cell colour


def _sim(tmp: Path, web_port: int, *extra: str) -> tuple[list[str], dict[str, str]]:
    argv = [
        sys.executable, "-m", "bridge.cli", "sim",
        "--view", f"127.0.0.1:{web_port}",
        "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
        "--zenoh-multicast", "off",
        "--duration", "110",
        *extra,
    ]  # fmt: skip
    return argv, {**os.environ, "TMPDIR": str(tmp)}  # its own PTY links


def _truth(page: Any) -> dict[str, float]:
    return page.evaluate("tb3view.robots.tb3.truth")  # type: ignore[no-any-return]


def _moved(a: dict[str, float], b: dict[str, float]) -> float:
    return math.hypot(b["x"] - a["x"], b["y"] - a["y"])


def _free_target(start: dict[str, float]) -> tuple[float, float]:
    """A free cell with 0.3 m of clearance, 1.6-2.4 m from the robot: far enough that the
    particles placed around it (σ 0.5 m) cannot see the true pose's scan fit at once."""
    grid = load_map(builtin_map_path("turtlebot3_world"))
    for r in (2.0, 1.8, 2.2, 1.6, 2.4):
        for k in range(16):
            a = 2 * math.pi * k / 16
            x, y = start["x"] + r * math.cos(a), start["y"] + r * math.sin(a)
            ring = [
                (x + 0.3 * math.cos(b), y + 0.3 * math.sin(b))
                for b in (i * math.pi / 4 for i in range(8))
            ]
            if all(int(grid.value_at(px, py)) == 0 for px, py in [(x, y), *ring]):
                return x, y
    raise AssertionError("no free target cell near the robot")


@pytest.mark.timeout(150)
def test_page_shows_and_drives_the_sim(tmp_path: Path) -> None:
    port = free_port()
    argv, env = _sim(tmp_path, port, "--view-teleop")
    with Proc(argv, env=env) as sim, browser_page(tmp_path / "profile") as page:
        sim.wait_line(f"http://127.0.0.1:{port}/", 60)
        page.goto(f"http://127.0.0.1:{port}/")
        # the map drew, with the estimate and the truth on it
        wait_js(
            page,
            "tb3view.mapDrawn && tb3view.markers.tb3 && tb3view.robots.tb3.truth",
            60,
            "the robot",
        )
        assert page.evaluate("tb3view.teleop") and page.is_visible("#teleop")
        tx, ty = _free_target(page.evaluate("tb3view.robots.tb3.pose"))
        patch = page.evaluate(
            """([x, y]) => {
                const s = tb3view.worldToScreen(x, y), d = window.devicePixelRatio || 1;
                const c = document.getElementById('map').getContext('2d');
                return Array.from(c.getImageData((s.x - 6) * d, (s.y - 6) * d, 12 * d, 12 * d).data);
            }""",
            [tx, ty],
        )  # around a free cell: the map's free colour, not the backdrop the canvas starts with
        pixels = [patch[i : i + 3] for i in range(0, len(patch), 4)]
        assert any(max(abs(p - q) for p, q in zip(px, FREE_RGB, strict=True)) < 4 for px in pixels)
        page.screenshot(path=str(tmp_path / "view-sim.png"))
        assert (tmp_path / "view-sim.png").stat().st_size > 10_000

        # teleop: hold the up arrow; the emulated robot and the marker move ahead together
        wait_js(
            page, "tb3view.robots.tb3?.status?.devices?.wheels?.connected", 30, "the wheels connected"
        )
        page.click("#map")  # focus the page (a click, not a drag: no pan)
        page.evaluate("tb3view.follow = true")
        before, marker0 = _truth(page), page.evaluate("tb3view.markers.tb3")
        page.keyboard.down("ArrowUp")  # held until the robot has gone 0.2 m (0.15 m/s)
        x0, y0 = before["x"], before["y"]
        wait_js(
            page,
            f"Math.hypot(tb3view.robots.tb3.truth.x - {x0}, tb3view.robots.tb3.truth.y - {y0}) > 0.2",
            15,
            "the robot driving",
        )
        page.keyboard.up("ArrowUp")
        after = _truth(page)
        ahead = (after["x"] - x0) * math.cos(before["yaw"]) + (after["y"] - y0) * math.sin(
            before["yaw"]
        )
        assert ahead > 0.18  # forwards, along its heading
        wait_js(
            page,
            f"Math.hypot(tb3view.markers.tb3.wx - {marker0['wx']}, tb3view.markers.tb3.wy - {marker0['wy']}) > 0.15",
            5,
            "the marker moving",
        )
        last = page.evaluate("tb3view.sent.filter(c => c.t === 'cmd_vel').slice(-1)[0]")
        assert last == {"t": "cmd_vel", "ns": "tb3", "linear": 0, "angular": 0}
        time.sleep(1.0)  # key-up sent a stop: the robot stays where it is
        stopped = _truth(page)
        time.sleep(1.5)
        assert _moved(stopped, _truth(page)) < 0.02
        est = page.evaluate("tb3view.robots.tb3.pose")
        assert _moved(est, _truth(page)) < 0.3  # the marker is where the robot is

        # drag an initial pose: Set pose, press on the map, drag towards +x
        inits = page.evaluate("tb3view.robots.tb3.status.estimator.initializations")
        tx, ty = _free_target(stopped)
        page.evaluate("tb3view.follow = false; document.getElementById('follow').checked = false")
        page.click("#setpose")
        s = page.evaluate(f"tb3view.worldToScreen({tx}, {ty})")
        page.mouse.move(s["x"], s["y"])
        page.mouse.down()
        page.mouse.move(s["x"] + 40, s["y"], steps=5)
        page.mouse.up()
        sent = page.evaluate("tb3view.sent.filter(c => c.t === 'initialpose').slice(-1)[0]")
        assert math.hypot(sent["x"] - tx, sent["y"] - ty) < 0.05 and abs(sent["yaw"]) < 0.05
        wait_js(
            page,
            f"tb3view.robots.tb3.status.estimator.initializations > {inits}",
            10,
            "a re-initialised filter",
        )
        accepted = page.evaluate("tb3view.robots.tb3.status.zenoh.inbound.initialpose.accepted")
        assert accepted >= 1  # through ZenohIO's validated NS/initialpose
        wait_js(
            page,
            f"tb3view.robots.tb3.poses.some(p => Math.hypot(p.x - {tx}, p.y - {ty}) < 0.4)",
            5,
            "the estimate at the dragged pose",
        )


@pytest.mark.timeout(120)
def test_without_teleop_the_page_says_so_and_the_bridge_refuses_cmd_vel(tmp_path: Path) -> None:
    port = free_port()
    argv, env = _sim(tmp_path, port)
    with Proc(argv, env=env) as sim, browser_page(tmp_path / "profile") as page:
        line = sim.wait_line(f"http://127.0.0.1:{port}/", 60)
        assert "teleop off" in line
        page.goto(f"http://127.0.0.1:{port}/")
        wait_js(page, "tb3view.markers.tb3", 60, "the robot")
        assert page.is_visible("#teleop-off") and not page.is_visible("#teleop")
        assert "--view-teleop" in page.inner_text("#teleop-off")
        before = _truth(page)
        page.click("#map")
        page.keyboard.down("ArrowUp")
        time.sleep(0.5)
        page.keyboard.up("ArrowUp")
        assert page.evaluate("tb3view.sent.filter(c => c.t === 'cmd_vel').length") == 0
        page.evaluate("tb3view.teleop = true")  # a page that ignores the server's word
        page.evaluate("document.dispatchEvent(new Event('x'))")
        page.evaluate(
            "tb3view.ws.send(JSON.stringify({t: 'cmd_vel', ns: 'tb3', linear: 0.2, angular: 0}))"
        )
        wait_js(page, "tb3view.refused.some(r => r.includes('teleop is off'))", 5, "the refusal")
        # the patrol drives it, and the page's marker follows the emulated robot
        x0, y0 = before["x"], before["y"]
        wait_js(page, f"Math.hypot(tb3view.robots.tb3.truth.x - {x0}, tb3view.robots.tb3.truth.y - {y0}) > 0.3", 30, "the patrol driving")  # fmt: skip
        wait_js(page, f"Math.hypot(tb3view.markers.tb3.wx - {x0}, tb3view.markers.tb3.wy - {y0}) > 0.3", 5, "the marker following")  # fmt: skip
        assert _moved(page.evaluate("tb3view.robots.tb3.pose"), _truth(page)) < 0.3


def _odometry_only_poses(feed: Any, stop: float) -> None:
    """A bridge whose lidar is down: poses keep coming (from odometry), no scan."""
    import asyncio

    import numpy as np

    from bridge.net import payloads

    t = time.time()
    feed.robot("tb3", True)
    feed.push("tb3", "pose", payloads.encode_pose(t, -2.0, -0.5, 0.0, np.eye(6).ravel() * 0.01, 1))
    status = {"model": "burger", "devices": {"lidar": {"connected": False, "last_error": "gone"}},
              "estimator": {"pose_source": "odometry"}}  # fmt: skip
    feed.push("tb3", "status", payloads.encode_status(status))
    if time.monotonic() < stop:
        asyncio.get_running_loop().call_later(0.2, _odometry_only_poses, feed, stop)


@pytest.mark.timeout(60)
def test_lidar_down_shows_the_odometry_only_pose(tmp_path: Path) -> None:
    from bridge.config import ViewSettings

    port = free_port()
    with standalone_view(ViewSettings(web=f"127.0.0.1:{port}")) as (hub, _):
        hub.call(_odometry_only_poses, hub.feed, time.monotonic() + 30)
        with browser_page(tmp_path / "profile") as page:
            page.goto(f"http://127.0.0.1:{port}/")
            wait_js(
                page, "tb3view.markers.tb3 && tb3view.markers.tb3.odometry", 20, "odometry only"
            )
            # the banner is drawn on the next frame after the pose (at most 20 redraws a second)
            page.wait_for_selector("#banner", state="visible", timeout=5000)
            assert "odometry" in page.inner_text("#banner")
            assert "odometry only" in page.inner_text("#source")
            assert "DOWN" in page.inner_text("#devices") and "gone" in page.inner_text("#devices")
