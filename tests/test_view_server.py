"""The live page's server (bridge/view/server.py) with real WebSocket clients on loopback:
several browsers at once, a browser that stops reading, bad commands, and a page that needs
nothing from the internet."""

from __future__ import annotations

import asyncio
import json
import re
import struct
import time
from collections.abc import Iterator
from importlib import resources
from typing import Any

import aiohttp
import numpy as np
import pytest

from bridge.config import ViewSettings
from bridge.net import payloads
from bridge.view.feed import Feed
from bridge.view.hub import ViewHub
from estimator.maps import builtin_map_path, load_map
from tests.bridge_helpers import free_port
from tests.view_helpers import read_until


class Recorder:
    """Commands as the hub would hand them to Zenoh, recorded."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, Any]] = []

    def initialpose(self, ns: str, doc: dict[str, Any]) -> None:
        self.calls.append(("initialpose", (ns, doc)))

    def cmd_vel(self, ns: str, linear: float, angular: float) -> None:
        self.calls.append(("cmd_vel", (ns, linear, angular)))

    def control(self, doc: dict[str, Any]) -> None:
        raise ValueError("not a replay")

    def state(self) -> None:
        return None


@pytest.fixture
def hub(request: pytest.FixtureRequest) -> Iterator[tuple[ViewHub, Recorder, str]]:
    teleop = getattr(request, "param", False)
    recorder = Recorder()
    port = free_port()

    def attach(feed: Feed, loop: asyncio.AbstractEventLoop) -> Recorder:
        feed.robot("tb3", True)
        return recorder

    h = ViewHub(
        ViewSettings(web=f"127.0.0.1:{port}", teleop=teleop),
        mode="sim",
        grid=load_map(builtin_map_path("turtlebot3_world")),
        attach=attach,
        web_default=None,
    )
    h.start()
    try:
        yield h, recorder, f"http://127.0.0.1:{port}"
    finally:
        h.stop()


def _pose(seq: int) -> bytes:
    return payloads.encode_pose(time.time(), 0.01 * seq, 0.0, 0.0, np.zeros(36), seq)


async def test_several_browsers_and_one_that_stops_reading(hub: Any) -> None:
    h, _, url = hub
    scan = payloads.encode_status({"filler": "x" * 200_000})  # big frames fill socket buffers
    async with (
        aiohttp.ClientSession() as session,
        session.ws_connect(url + "/ws", max_msg_size=0) as reader,
        session.ws_connect(url + "/ws", max_msg_size=0) as stuck,
    ):
        for ws in (reader, stuck):
            hello = await read_until(ws, lambda m: m["t"] == "hello", 5)
            assert hello["robots"] == ["tb3"] and hello["map"]["width"] > 0
        # 400 big status frames and 400 poses: `stuck` never reads another byte
        for seq in range(1, 401):
            h.call(h.feed.push, "tb3", "status", scan)
            h.call(h.feed.push, "tb3", "pose", _pose(seq))
            if seq % 50 == 0:
                await asyncio.sleep(0.02)
        last = await read_until(reader, lambda m: m["t"] == "pose" and m["d"]["seq"] == 400, 20)
        assert last["ns"] == "tb3"  # the reading browser is up to date with the newest pose
        stats = await read_until(reader, lambda m: m["t"] == "view" and m["d"]["dropped"] > 0, 10)
    clients = stats["d"]["clients"]
    assert len(clients) == 2
    assert all(c["queued"] <= 4 for c in clients)  # one slot per topic, never a backlog
    assert max(c["dropped"] for c in clients) > 100  # the stuck one lost the stale ones, counted
    async with aiohttp.ClientSession() as session:
        async with asyncio.timeout(10):
            while (await (await session.get(url + "/stats.json")).json())["clients"]:
                await asyncio.sleep(0.1)  # both browsers gone: the server forgot them


@pytest.mark.parametrize("hub", [False], indirect=True)
async def test_commands_are_checked_and_teleop_needs_the_flag(hub: Any) -> None:
    h, recorder, url = hub
    async with aiohttp.ClientSession() as session, session.ws_connect(url + "/ws") as ws:
        await read_until(ws, lambda m: m["t"] == "hello", 5)
        bad = [
            "not json",
            "[1, 2]",
            json.dumps({"t": "initialpose", "ns": "tb9", "x": 0, "y": 0, "yaw": 0}),
            json.dumps({"t": "initialpose", "ns": "tb3", "x": "1", "y": 0, "yaw": 0}),
            json.dumps({"t": "initialpose", "ns": "tb3", "x": True, "y": 0, "yaw": 0}),
            json.dumps({"t": "cmd_vel", "ns": "tb3", "linear": 0.1, "angular": 0}),
            json.dumps({"t": "replay", "action": "pause"}),
            json.dumps({"t": "launch"}),
        ]
        refusals = []
        for text in bad:
            await ws.send_str(text)
            refusals.append((await read_until(ws, lambda m: m["t"] == "refused", 5))["d"])
        await ws.send_str(json.dumps({"t": "initialpose", "ns": "tb3", "x": 1, "y": -2, "yaw": 3}))
        await ws.send_str(json.dumps({"t": "global", "ns": "tb3"}))
        stats = await read_until(ws, lambda m: m["t"] == "view" and m["d"]["commands_sent"], 5)
    assert stats["d"]["commands_refused"] == len(bad)
    assert "start the bridge with --view-teleop" in refusals[5]
    assert "no robot 'tb9'" in refusals[2]
    assert recorder.calls == [
        ("initialpose", ("tb3", {"x": 1.0, "y": -2.0, "yaw": 3.0})),
        ("initialpose", ("tb3", {"global": True})),
    ]


@pytest.mark.parametrize("hub", [True], indirect=True)
async def test_a_browser_that_goes_away_while_driving_stops_the_robot(hub: Any) -> None:
    h, recorder, url = hub
    async with aiohttp.ClientSession() as session:
        async with session.ws_connect(url + "/ws") as ws:
            await read_until(ws, lambda m: m["t"] == "hello", 5)
            await ws.send_str(
                json.dumps({"t": "cmd_vel", "ns": "tb3", "linear": 0.1, "angular": 0.5})
            )
            async with asyncio.timeout(5):
                while not recorder.calls:
                    await asyncio.sleep(0.02)
        async with asyncio.timeout(5):
            while len(recorder.calls) < 2:
                await asyncio.sleep(0.02)
    assert recorder.calls == [("cmd_vel", ("tb3", 0.1, 0.5)), ("cmd_vel", ("tb3", 0.0, 0.0))]


async def test_the_page_is_self_contained_and_the_map_is_a_png(hub: Any) -> None:
    h, _, url = hub
    async with aiohttp.ClientSession() as session:
        page = await (await session.get(url + "/")).text()
        assets = re.findall(r'(?:src|href)="([^"]+)"', page)
        assert assets and all(a.startswith("/static/") or a.startswith("data:") for a in assets)
        for asset in assets:
            if asset.startswith("/"):
                assert (await session.get(url + asset)).status == 200
        assert (await session.get(url + "/static/../feed.py")).status == 404
        png = await (await session.get(url + "/map.png")).read()
    grid = load_map(builtin_map_path("turtlebot3_world"))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    assert (width, height) == (grid.width, grid.height)
    static = resources.files("bridge.view") / "static"
    for name in ("index.html", "view.js", "view.css"):  # nothing fetched from elsewhere
        text = (static / name).read_text(encoding="utf-8")
        assert not re.search(r"https?://(?!\$\{)", text), name
        assert "@import" not in text and "fonts.g" not in text


async def test_robots_come_and_go_with_their_liveliness_tokens(hub: Any) -> None:
    h, _, url = hub
    async with aiohttp.ClientSession() as session, session.ws_connect(url + "/ws") as ws:
        await read_until(ws, lambda m: m["t"] == "hello" and m["robots"] == ["tb3"], 5)
        h.call(h.feed.robot, "fleet/tb3_2", True)  # a second bridge's NS/alive/bridge appeared
        await read_until(ws, lambda m: m["t"] == "robots" and len(m["robots"]) == 2, 5)
        h.call(h.feed.push, "fleet/tb3_2", "pose", _pose(7))
        pose = await read_until(ws, lambda m: m["t"] == "pose", 5)
        assert pose["ns"] == "fleet/tb3_2" and pose["d"]["seq"] == 7
        h.call(h.feed.robot, "fleet/tb3_2", False)  # its token went away
        await read_until(ws, lambda m: m["t"] == "robots" and m["robots"] == ["tb3"], 5)


async def test_a_websocket_from_another_site_is_refused(hub: Any) -> None:
    h, recorder, url = hub
    async with aiohttp.ClientSession() as session:
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await session.ws_connect(url + "/ws", headers={"Origin": "http://example.com"})
        assert refused.value.status == 403
        own = url.removeprefix("http://")
        async with session.ws_connect(url + "/ws", headers={"Origin": f"http://{own}"}) as ws:
            await read_until(ws, lambda m: m["t"] == "hello", 5)  # the page's own origin
        stats = await (await session.get(url + "/stats.json")).json()
    assert "example.com" in stats["last_refusal"]


def test_the_default_port_taken_means_another_port_an_asked_one_an_error() -> None:
    import socket

    from bridge.view.hub import ViewError

    grid = load_map(builtin_map_path("turtlebot3_world"))
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        busy = holder.getsockname()[1]

        def hub(web: str | None) -> ViewHub:
            return ViewHub(
                ViewSettings(web=web),
                mode="sim",
                grid=grid,
                attach=lambda feed, loop: Recorder(),
                web_default=f"127.0.0.1:{busy}",
            )

        default = hub(None)  # what sim does without --view
        try:
            (line,) = default.start()
            assert f"{busy} was taken" in line and f":{busy}/" not in line
        finally:
            default.stop()
        asked = hub(f"127.0.0.1:{busy}")
        with pytest.raises(ViewError, match=f"--view 127.0.0.1:{busy}"):
            asked.start()
        asked.stop()
