"""The live web page (``--view``): one aiohttp server, one WebSocket per browser.

aiohttp serves the page, its assets (bridge/view/static/, shipped in the package), the map as a
PNG and the WebSocket in one asyncio application. It runs on the view's own thread and loop
(bridge/view/hub.py), so whatever a browser does, the bridge's loop never waits for it.

Per browser, :class:`Client` keeps one slot per (robot, topic): a new message replaces the one
not sent yet (latest-value semantics; the replaced one is counted as dropped), and a single
sender task empties the slots, so a slow or vanished browser holds at most one message per
topic and never more. Particles go out at most every 0.5 s, odometry and the true pose at most
every 0.1 s; pose and scan as they come (5 Hz from an LDS-01). A send that does not finish in
:data:`SEND_TIMEOUT_S` closes that browser's connection.

From the page: ``initialpose``, ``global`` and ``cmd_vel`` (only with ``--view-teleop``) are
handed to the hub's :class:`Commands` — in ``sim``/``run`` Zenoh puts on ``NS/initialpose`` and
``NS/cmd_vel``, validated by the bridge as any Zenoh input — and ``replay`` controls the replay's
pacing. A browser that goes away while driving gets a stop sent for it.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from importlib import resources
from typing import Any, Protocol
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from bridge.view.feed import Feed, Message
from bridge.view.mapimage import map_meta, map_png
from drivers.tb3_models import MODELS

__all__ = ["MIN_PERIOD_S", "SEND_TIMEOUT_S", "Client", "Commands", "build_app"]

log = logging.getLogger(__name__)

SEND_TIMEOUT_S = 5.0
MAX_WS_MESSAGE_BYTES = 16 * 1024  # a browser's command is ~100 bytes
# per browser: at most one message per this many seconds on these topics (the rest: as they come)
MIN_PERIOD_S = {"particles": 0.5, "odom": 0.1, "truth": 0.1}
STATS_PERIOD_S = 1.0


class Commands(Protocol):
    """Where the page's commands go (bridge/view/hub.py: Zenoh; bridge/view/replay_view.py)."""

    def initialpose(self, ns: str, doc: dict[str, Any]) -> None: ...
    def cmd_vel(self, ns: str, linear: float, angular: float) -> None: ...
    def control(self, doc: dict[str, Any]) -> None: ...
    def state(self) -> dict[str, Any] | None: ...


class Client:
    """One browser: one slot per (robot, topic), one sender task."""

    def __init__(self, ws: web.WebSocketResponse, number: int) -> None:
        self.ws = ws
        self.number = number
        self.slots: dict[tuple[str, str], str] = {}
        self.last_sent: dict[tuple[str, str], float] = {}
        self.wake = asyncio.Event()
        self.sent = 0
        self.dropped = 0
        self.thinned = 0
        self.dropped_by_topic: dict[str, int] = {}
        self.driving: str | None = None  # the namespace this browser last sent a moving cmd_vel to

    def offer(self, key: tuple[str, str], text: str) -> None:
        if key in self.slots:
            # replaced before it went out: on a rate-limited topic that is the limit at work
            # (thinned); elsewhere this browser has not taken the last one yet (dropped: it, or
            # its network, is slower than the data)
            if key[1] in MIN_PERIOD_S:
                self.thinned += 1
            else:
                self.dropped += 1
                self.dropped_by_topic[key[1]] = self.dropped_by_topic.get(key[1], 0) + 1
        self.slots[key] = text
        self.wake.set()

    async def pump(self) -> None:
        """Send what is in the slots, oldest topic rule first; returns when the socket fails."""
        loop = asyncio.get_running_loop()
        while not self.ws.closed:
            await self.wake.wait()
            self.wake.clear()
            now = time.monotonic()
            for key in list(self.slots):
                period = MIN_PERIOD_S.get(key[1], 0.0)
                wait = self.last_sent.get(key, -math.inf) + period - now
                if wait > 0:
                    loop.call_later(wait, self.wake.set)
                    continue
                text = self.slots.pop(key)
                self.last_sent[key] = now
                try:
                    await asyncio.wait_for(self.ws.send_str(text), SEND_TIMEOUT_S)
                except (TimeoutError, ConnectionError) as exc:  # too slow, or gone
                    log.info("view: closing browser %d: %r", self.number, exc)
                    with contextlib.suppress(Exception):
                        await asyncio.wait_for(self.ws.close(code=1013, message=b"too slow"), 1.0)
                    return
                self.sent += 1


def _frame(kind: str, ns: str | None, raw: str) -> str:
    """``{"t": kind, "ns": ns, "d": <raw JSON>}`` without decoding the payload again."""
    return f'{{"t":{json.dumps(kind)},"ns":{json.dumps(ns)},"d":{raw}}}'


class _State:
    def __init__(
        self, feed: Feed, commands: Commands, grid: Any, mode: str, teleop: bool, laser: Any
    ) -> None:
        self.feed = feed
        self.commands = commands
        self.grid = grid
        self.mode = mode
        self.teleop = teleop
        self.laser = laser  # {"x":..., "y":..., "yaw":...} when known to the process (replay)
        self.clients: set[Client] = set()
        self.numbers = 0
        self.commands_sent = 0
        self.commands_refused = 0
        self.last_refusal: str | None = None
        self.png: bytes | None = None

    def hello(self) -> dict[str, Any]:
        return {
            "t": "hello",
            "mode": self.mode,
            "teleop": self.teleop,
            "robots": sorted(self.feed.robots),
            "map": map_meta(self.grid) if self.grid is not None else None,
            "laser": self.laser,
            # base_footprint → base_scan per model, for NS/status's "model" (scan drawn at the lidar)
            "lidar_offsets": {name: m.lidar_offset_x_m for name, m in MODELS.items()},
            "replay": self.commands.state(),
        }

    def stats(self) -> dict[str, Any]:
        return {
            "clients": [
                {
                    "n": c.number,
                    "sent": c.sent,
                    "dropped": c.dropped,
                    "dropped_by_topic": c.dropped_by_topic,
                    "thinned": c.thinned,
                    "queued": len(c.slots),
                }
                for c in sorted(self.clients, key=lambda c: c.number)
            ],
            "dropped": sum(c.dropped for c in self.clients),
            "commands_sent": self.commands_sent,
            "commands_refused": self.commands_refused,
            "last_refusal": self.last_refusal,
            "feed": self.feed.stats(),
            "replay": self.commands.state(),
        }

    def broadcast(self, msg: Message) -> None:
        text = _frame(msg.topic, msg.ns, msg.raw)
        for client in self.clients:
            client.offer((msg.ns, msg.topic), text)

    def robot_changed(self, ns: str, alive: bool) -> None:
        text = json.dumps({"t": "robots", "robots": sorted(self.feed.robots)})
        for client in self.clients:
            client.offer(("", "robots"), text)


def build_app(
    feed: Feed,
    commands: Commands,
    *,
    grid: Any,
    mode: str,
    teleop: bool,
    laser: dict[str, float] | None = None,
) -> web.Application:
    """The aiohttp application of the page (run on the view's loop)."""
    state = _State(feed, commands, grid, mode, teleop, laser)
    feed.listeners.append(state.broadcast)
    feed.robot_listeners.append(state.robot_changed)
    static = resources.files("bridge.view") / "static"
    app = web.Application()

    async def index(request: web.Request) -> web.Response:
        return web.Response(
            text=(static / "index.html").read_text(encoding="utf-8"), content_type="text/html"
        )

    async def asset(request: web.Request) -> web.Response:
        name = request.match_info["name"]
        types = {"js": "text/javascript", "css": "text/css", "svg": "image/svg+xml"}
        kind = types.get(name.rpartition(".")[2])
        item = static / name
        if kind is None or "/" in name or not item.is_file():
            raise web.HTTPNotFound()
        return web.Response(body=item.read_bytes(), content_type=kind)

    async def png(request: web.Request) -> web.Response:
        if state.grid is None:
            raise web.HTTPNotFound()
        if state.png is None:
            state.png = map_png(state.grid.data)
        return web.Response(body=state.png, content_type="image/png")

    async def stats(request: web.Request) -> web.Response:
        return web.json_response(state.stats())

    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", asset)
    app.router.add_get("/map.png", png)
    app.router.add_get("/stats.json", stats)

    async def websocket(request: web.Request) -> web.WebSocketResponse:
        return await _websocket(request, state)

    app.router.add_get("/ws", websocket)
    app.on_startup.append(lambda app: _start_stats(app, state))
    app.on_shutdown.append(lambda app: _close_clients(state))
    return app


async def _start_stats(app: web.Application, state: _State) -> None:
    async def loop() -> None:
        while True:
            await asyncio.sleep(STATS_PERIOD_S)
            text = json.dumps({"t": "view", "d": state.stats()}, default=str)
            for client in state.clients:
                client.offer(("", "view"), text)

    task = asyncio.create_task(loop())

    async def stop(app: web.Application) -> None:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task

    app.on_cleanup.append(stop)


async def _close_clients(state: _State) -> None:
    for client in list(state.clients):
        with contextlib.suppress(Exception):
            await client.ws.close(code=1001, message=b"server shutdown")


async def _websocket(request: web.Request, state: _State) -> web.WebSocketResponse:
    # A WebSocket is not bound by the browser's same-origin policy: without this check any web
    # page open in the user's browser could connect to 127.0.0.1 and drive the robot. Browsers
    # always send Origin; other clients (tests, scripts) may leave it out.
    origin = request.headers.get("Origin")
    if origin is not None and urlsplit(origin).netloc != request.host:
        state.commands_refused += 1
        state.last_refusal = f"WebSocket from another site refused: {origin}"[:200]
        raise web.HTTPForbidden(text="the live view accepts WebSockets from its own page only")
    # no permessage-deflate: a scan is ~8 kB at 5 Hz, and compressing costs the host CPU
    ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_WS_MESSAGE_BYTES, compress=False)
    await ws.prepare(request)
    state.numbers += 1
    client = Client(ws, state.numbers)
    client.offer(("", "hello"), json.dumps(state.hello(), default=str))
    for (ns, topic), msg in list(state.feed.latest.items()):
        client.offer((ns, topic), _frame(topic, ns, msg.raw))
    state.clients.add(client)
    pump = asyncio.create_task(client.pump())
    try:
        async for frame in ws:
            if frame.type == WSMsgType.TEXT:
                _command(state, client, frame.data)
            elif frame.type == WSMsgType.ERROR:
                break
    finally:
        state.clients.discard(client)
        pump.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await pump
        if client.driving is not None:  # it went away while driving: stop the robot
            _apply(state, client, {"t": "cmd_vel", "ns": client.driving, "linear": 0, "angular": 0})
    return ws


def _command(state: _State, client: Client, text: str) -> None:
    try:
        doc = json.loads(text)
        if not isinstance(doc, dict):
            raise ValueError("a command is a JSON object")
        _apply(state, client, doc)
    except (ValueError, TypeError, KeyError) as exc:
        state.commands_refused += 1
        state.last_refusal = str(exc)[:200]
        client.offer(("", "refused"), json.dumps({"t": "refused", "d": state.last_refusal}))


def _number(doc: dict[str, Any], name: str) -> float:
    value = doc[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise TypeError(f"{name} must be a number")
    return float(value)


def _apply(state: _State, client: Client, doc: dict[str, Any]) -> None:
    """One command of the page; raises ValueError/TypeError/KeyError when it is refused."""
    kind = doc.get("t")
    if kind == "replay":
        state.commands.control(doc)
    elif kind in ("initialpose", "global", "cmd_vel"):
        ns = doc["ns"]
        if not isinstance(ns, str) or ns not in state.feed.robots:
            raise ValueError(f"no robot {ns!r} on the network")
        if kind == "global":
            state.commands.initialpose(ns, {"global": True})
        elif kind == "initialpose":
            pose = {k: _number(doc, k) for k in ("x", "y", "yaw")}
            state.commands.initialpose(ns, pose)
        else:
            if not state.teleop:
                raise ValueError("teleop is off: start the bridge with --view-teleop")
            linear, angular = _number(doc, "linear"), _number(doc, "angular")
            state.commands.cmd_vel(ns, linear, angular)
            client.driving = ns if (linear, angular) != (0.0, 0.0) else None
    else:
        raise ValueError(f"unknown command {kind!r}")
    state.commands_sent += 1
