"""A live view with no bridge behind it, for the page and Foxglove tests: a
:class:`~bridge.view.hub.ViewHub` on the TurtleBot3 World map that refuses every command,
fed the payloads a bridge would publish by the test itself (``hub.call(...)``); and
:func:`read_until` for a test that talks to the page's WebSocket."""

from __future__ import annotations

import asyncio
import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import aiohttp

from bridge.config import ViewSettings
from bridge.view.hub import ViewHub
from estimator.maps import builtin_map_path, load_map

__all__ = ["NoCommands", "read_until", "standalone_view"]


class NoCommands:
    """The command side of a bridge that takes none (the page's teleop and initial pose)."""

    def initialpose(self, ns: str, doc: dict[str, Any]) -> None:
        raise ValueError("no commands in this test")

    cmd_vel = control = initialpose  # type: ignore[assignment]

    def state(self) -> None:
        return None


@contextmanager
def standalone_view(
    settings: ViewSettings, mode: str = "run"
) -> Iterator[tuple[ViewHub, list[str]]]:
    """The hub, started, and the lines it printed (its addresses); stopped afterwards."""
    hub = ViewHub(
        settings,
        mode=mode,
        grid=load_map(builtin_map_path("turtlebot3_world")),
        attach=lambda feed, loop: NoCommands(),
        web_default=None,
    )
    lines = hub.start()
    try:
        yield hub, lines
    finally:
        hub.stop()


async def read_until(
    ws: aiohttp.ClientWebSocketResponse, pred: Callable[[Any], object], timeout: float
) -> Any:
    """The first JSON message from the view's WebSocket for which ``pred`` holds (TimeoutError
    after ``timeout`` s)."""
    async with asyncio.timeout(timeout):
        while True:
            msg = json.loads((await ws.receive()).data)
            if pred(msg):
                return msg
