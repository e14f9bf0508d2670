"""What the views show: the latest message of every robot's keys, and where their commands go.

The views (the web page of bridge/view/server.py, Foxglove in bridge/view/foxglove.py) are
outputs of the data the bridge publishes, never a second source of truth:

- :class:`ZenohSource` is one more client of the process's Zenoh session. It subscribes to
  ``**/pose``, ``**/scan``, ... and to the bridges' liveliness tokens (``NS/alive/bridge``), which
  are how robots are discovered (one robot today, a fleet on the same network later). Its
  commands are plain Zenoh puts on ``NS/initialpose`` and ``NS/cmd_vel``, so they take the very
  path of any other Zenoh client: the bridge's ZenohIO decodes, validates and counts them
  (bridge/net/payloads.py) before the service's handler sees them.
- ``tb3-bridge replay`` has no Zenoh session; it hands the same JSON payloads (encoded by
  bridge/net/payloads.py) to :meth:`Feed.push` itself (bridge/view/replay_view.py).

Zenoh calls back on its own threads; the callbacks only hand the bytes to the feed's loop
(``call_soon_threadsafe``), which belongs to the view's own thread, never to the bridge's loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bridge.net.payloads import MAX_INBOUND_BYTES

__all__ = ["TOPICS", "Feed", "Message", "ZenohSource"]

log = logging.getLogger(__name__)

# the view's name of each key → the key under NS (README, "Keys")
TOPICS = {
    "pose": "pose",
    "odom": "odom",
    "scan": "scan",
    "particles": "particles",
    "status": "status",
    "truth": "sim/ground_truth",
}
ALIVE_SUFFIX = "alive/bridge"
MAX_PAYLOAD_BYTES = 4 * 2**20  # a 500-particle set is ~20 kB, a scan ~8 kB: far beyond is garbage


@dataclass(frozen=True, slots=True)
class Message:
    """One payload of one robot's key: the raw JSON text (checked to be an object) and its doc."""

    ns: str
    topic: str
    raw: str
    doc: dict[str, Any]
    received: float = field(default_factory=time.monotonic)


Listener = Callable[[Message], None]
RobotListener = Callable[[str, bool], None]


class Feed:
    """The latest message per (robot, topic), handed to every listener; runs on one loop."""

    def __init__(self) -> None:
        self.latest: dict[tuple[str, str], Message] = {}
        self.robots: dict[str, float] = {}  # namespace → monotonic time it was discovered
        self.listeners: list[Listener] = []
        self.robot_listeners: list[RobotListener] = []
        self.received = 0
        self.bad_payloads = 0
        self.last_bad: str | None = None

    def push(self, ns: str, topic: str, payload: bytes | str) -> Message | None:
        """A payload arrived: decode and check it, keep it, tell the listeners."""
        try:
            if len(payload) > MAX_PAYLOAD_BYTES:
                raise ValueError(f"{len(payload)} bytes")
            raw = payload.decode() if isinstance(payload, bytes) else payload
            doc = json.loads(raw)
            if not isinstance(doc, dict):
                raise ValueError("not a JSON object")
        except (ValueError, RecursionError) as exc:  # UnicodeDecodeError, JSONDecodeError
            self.bad_payloads += 1
            self.last_bad = f"{ns}/{topic}: {exc}"[:200]
            return None
        self.received += 1
        msg = Message(ns, topic, raw, doc)
        self.latest[(ns, topic)] = msg
        for listener in list(self.listeners):
            try:
                listener(msg)
            except Exception:
                log.exception("view listener failed")
        return msg

    def robot(self, ns: str, alive: bool) -> None:
        """A bridge's liveliness token appeared (alive) or went away."""
        if alive == (ns in self.robots):
            return
        if alive:
            self.robots[ns] = time.monotonic()
        else:
            self.robots.pop(ns, None)
        for listener in list(self.robot_listeners):
            try:
                listener(ns, alive)
            except Exception:
                log.exception("view robot listener failed")

    def stats(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "bad_payloads": self.bad_payloads,
            "last_bad": self.last_bad,
            "robots": sorted(self.robots),
        }


class ZenohSource:
    """Feeds a :class:`Feed` from the process's Zenoh session and puts the views' commands."""

    def __init__(self, session: Any, feed: Feed, loop: asyncio.AbstractEventLoop) -> None:
        self.session = session
        self.feed = feed
        self.loop = loop
        self.puts = 0
        self._subs: list[Any] = []
        for topic, suffix in TOPICS.items():
            self._subs.append(
                session.declare_subscriber(f"**/{suffix}", self._callback(topic, suffix))
            )
        self._alive = session.liveliness().declare_subscriber(
            f"**/{ALIVE_SUFFIX}", self._on_alive, history=True
        )

    def _handoff(self, fn: Callable[..., Any], *args: Any) -> None:
        with contextlib.suppress(RuntimeError):  # the view's loop is closed: shutting down
            self.loop.call_soon_threadsafe(fn, *args)

    def _callback(self, topic: str, suffix: str) -> Callable[[Any], None]:
        cut = len(suffix) + 1

        def callback(sample: Any) -> None:  # a Zenoh thread
            ns = str(sample.key_expr)[:-cut]
            if ns:  # "pose" alone (no namespace) is not a bridge's key
                self._handoff(self.feed.push, ns, topic, sample.payload.to_bytes())

        return callback

    def _on_alive(self, sample: Any) -> None:  # a Zenoh thread
        ns = str(sample.key_expr)[: -len(ALIVE_SUFFIX) - 1]
        alive = str(sample.kind).endswith("PUT")
        self._handoff(self.feed.robot, ns, alive)

    def put(self, ns: str, name: str, doc: dict[str, Any]) -> None:
        """``NS/<name>`` with a JSON payload, as any Zenoh client would send it."""
        payload = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
        if len(payload) > MAX_INBOUND_BYTES:
            raise ValueError("command too large")
        self.session.put(f"{ns}/{name}", payload)
        self.puts += 1

    def close(self) -> None:
        if self.session.is_closed():
            return
        for sub in self._subs:
            sub.undeclare()
        self._alive.undeclare()
