"""``replay --view``: the replay paced by the clock, paused, stepped and re-initialised from the
page (a WebSocket client speaking what the page speaks), on the synthetic log of test_replay."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from typing import Any

import aiohttp
import pytest

from bridge.config import load_config
from bridge.offline.replay import ReplayOptions, replay_log
from bridge.view.replay_view import ReplayPacer, replay_views
from tests.bridge_helpers import free_port
from tests.test_replay import LASER, OPTS, _fields, room, synthetic_log
from tests.view_helpers import read_until

SPEED = 4.0


async def _drive_the_page(url: str, pacer: ReplayPacer) -> dict[str, Any]:
    seen: dict[str, Any] = {}
    async with aiohttp.ClientSession() as session, session.ws_connect(url) as ws:
        hello = await read_until(ws, lambda m: m["t"] == "hello", 10)
        seen["hello"] = hello
        await read_until(ws, lambda m: m["t"] == "pose", 20)
        await ws.send_str(json.dumps({"t": "replay", "action": "pause"}))
        await asyncio.sleep(0.5)
        paused_at = pacer.done
        await asyncio.sleep(1.0)
        seen["moved_while_paused"] = pacer.done - paused_at
        await ws.send_str(json.dumps({"t": "replay", "action": "step"}))
        await asyncio.sleep(0.5)
        seen["stepped"] = pacer.done - paused_at
        # a dragged pose: garbage is refused, a good one is applied at the next scan
        await ws.send_str(json.dumps({"t": "initialpose", "ns": "tb3", "x": 1e9, "y": 0, "yaw": 0}))
        seen["refused"] = (await read_until(ws, lambda m: m["t"] == "refused", 5))["d"]
        await ws.send_str(
            json.dumps({"t": "initialpose", "ns": "tb3", "x": -1.0, "y": -0.8, "yaw": 0.2})
        )
        await ws.send_str(json.dumps({"t": "replay", "action": "play"}))
        await ws.send_str(json.dumps({"t": "replay", "action": "speed", "speed": SPEED}))
        seen["status"] = await read_until(ws, lambda m: m["t"] == "status", 10)
    return seen


@pytest.mark.timeout(90)
def test_replay_view_paces_pauses_steps_and_takes_a_dragged_pose() -> None:
    grid = room()
    log, truth = synthetic_log(grid)  # 60 scans, 0.2 s apart: 11.8 s of log
    port = free_port()
    config = load_config("replay", {"view.web": f"127.0.0.1:{port}", "view.speed": SPEED})
    opts = ReplayOptions(**{**_fields(OPTS), "initial_pose": tuple(truth[0])})
    lines: list[str] = []
    result: dict[str, Any] = {}
    with replay_views(config, grid, LASER, lines.append) as pacer:
        assert isinstance(pacer, ReplayPacer) and pacer.speed == SPEED
        assert any(f"http://127.0.0.1:{port}/" in line for line in lines)

        def run() -> None:
            t0 = time.monotonic()
            result["replay"] = replay_log(log, grid, opts, on_scan=pacer)
            result["wall_s"] = time.monotonic() - t0

        worker = threading.Thread(target=run, name="replay")
        worker.start()
        try:
            seen = asyncio.run(_drive_the_page(f"http://127.0.0.1:{port}/ws", pacer))
        finally:
            pacer.control({"action": "play"})
            worker.join(60)
    assert not worker.is_alive()
    assert seen["hello"]["mode"] == "replay" and seen["hello"]["robots"] == ["tb3"]
    assert seen["moved_while_paused"] == 0 and seen["stepped"] == 1
    assert "beyond" in seen["refused"]  # bridge/net/payloads.py's own check of NS/initialpose
    assert pacer.initializations == 1 and pacer.finished and pacer.done == 60
    assert seen["status"]["d"]["estimator"]["initializations"] >= 2  # the start and the drag
    # never ahead of the clock: 11.8 s of log at 4x is at least 2.95 s, plus the 1.5 s paused
    assert result["wall_s"] >= 11.8 / SPEED + 1.0
    assert result["replay"].scans_used == 60


def test_without_views_or_speed_there_is_no_hook() -> None:
    config = load_config("replay", {})
    with replay_views(config, room(), LASER, print) as hook:
        assert hook is None
