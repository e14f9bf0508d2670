"""The live page in headless Firefox, driven over W3C WebDriver BiDi (Firefox's built-in remote
protocol on ``--remote-debugging-port``; no geckodriver, no extra package beyond ``websockets``).

BiDi: JSON commands ``{"id", "method", "params"}`` over a WebSocket at ``/session``;
``session.new``, ``session.subscribe`` (``log.entryAdded`` carries the page's console errors),
``browsingContext.getTree`` / ``navigate`` / ``captureScreenshot``, ``script.evaluate``.
Firefox is optional here (Debian ``firefox-esr``): the test skips without it.
"""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from bridge.config import ViewSettings
from bridge.net import payloads
from tests.bridge_helpers import FakeScan, free_port
from tests.procs import Proc
from tests.view_helpers import standalone_view

FIREFOX = shutil.which("firefox-esr") or shutil.which("firefox")


def _bridge_payloads(feed: Any, stop: float) -> None:
    t = time.time()
    scan = FakeScan(stamp=t, ranges=np.full(360, 1.0), intensities=np.zeros(360))
    feed.robot("tb3", True)
    feed.push("tb3", "scan", payloads.encode_scan(scan))
    feed.push("tb3", "pose", payloads.encode_pose(t, -2.0, -0.5, 0.3, np.eye(6).ravel() * 0.01, 1))
    feed.push("tb3", "status", payloads.encode_status({"model": "burger", "devices": {}}))
    if time.monotonic() < stop:
        asyncio.get_running_loop().call_later(0.2, _bridge_payloads, feed, stop)


class Bidi:
    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.n = 0
        self.errors: list[str] = []

    async def call(self, method: str, **params: Any) -> dict[str, Any]:
        self.n += 1
        await self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(await self.ws.recv())
            if msg.get("method") == "log.entryAdded" and msg["params"].get("level") == "error":
                self.errors.append(str(msg["params"].get("text")))
            if msg.get("id") == self.n:
                assert msg["type"] == "success", msg
                return msg["result"]  # type: ignore[no-any-return]


async def _drive(bidi_port: int, url: str, shot: Path) -> str:
    import websockets

    deadline = time.monotonic() + 30
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{bidi_port}/session", max_size=2**25)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)
    async with ws:
        b = Bidi(ws)
        await b.call("session.new", capabilities={})
        await b.call("session.subscribe", events=["log.entryAdded"])
        ctx = (await b.call("browsingContext.getTree"))["contexts"][0]["context"]
        await b.call("browsingContext.navigate", context=ctx, url=url, wait="complete")
        state = ""
        for _ in range(80):
            expr = (
                "JSON.stringify({c: tb3view.connected, map: tb3view.mapDrawn, m: tb3view.markers})"
            )
            res = await b.call(
                "script.evaluate", expression=expr, target={"context": ctx}, awaitPromise=False
            )
            state = res["result"].get("value", "")
            if '"map":true' in state and '"tb3"' in state:
                break
            await asyncio.sleep(0.25)
        png = await b.call("browsingContext.captureScreenshot", context=ctx)
        shot.write_bytes(base64.b64decode(png["data"]))
        assert not b.errors, b.errors
        return state


@pytest.mark.skipif(
    FIREFOX is None, reason="Firefox not installed (Debian: apt-get install firefox-esr)"
)
@pytest.mark.timeout(90)
def test_the_page_works_in_firefox(tmp_path: Path) -> None:
    port, bidi_port = free_port(), free_port()
    assert FIREFOX is not None
    argv = [FIREFOX, "--headless", "--no-remote", "--profile", str(tmp_path / "profile"),
            f"--remote-debugging-port={bidi_port}", "about:blank"]  # fmt: skip
    env = {**os.environ, "HOME": str(tmp_path), "MOZ_CRASHREPORTER_DISABLE": "1"}
    settings = ViewSettings(web=f"127.0.0.1:{port}")
    with standalone_view(settings) as (hub, _), Proc(argv, env=env):
        (tmp_path / "profile").mkdir(exist_ok=True)
        hub.call(_bridge_payloads, hub.feed, time.monotonic() + 60)
        shot = tmp_path / "view-firefox.png"
        state = json.loads(asyncio.run(_drive(bidi_port, f"http://127.0.0.1:{port}/", shot)))
    assert state["c"] and state["map"]
    assert state["m"]["tb3"]["wx"] == pytest.approx(-2.0) and state["m"]["tb3"][
        "yaw"
    ] == pytest.approx(0.3)
    assert shot.stat().st_size > 10_000
