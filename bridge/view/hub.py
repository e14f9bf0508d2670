"""The views' own thread: one asyncio loop holding the feed, the web page and Foxglove.

``sim``, ``run`` and ``replay`` start a :class:`ViewHub` before their work and stop it after.
Everything a browser or a Foxglove client does happens on this thread's loop (and the Foxglove
SDK's own threads), so the bridge's loop, which reads the serial ports and keeps the deadman
fed, never waits for a view. The hub learns what to show and where commands go from
``attach(feed, loop)``: :func:`zenoh_attach` for a live bridge, bridge/view/replay_view.py for a
replay.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from bridge.config import BridgeConfig, ViewSettings, parse_endpoint
from bridge.view.feed import Feed, ZenohSource

if TYPE_CHECKING:  # the page's server (aiohttp) is imported only when a view starts
    from bridge.view.server import Commands

__all__ = ["ViewError", "ViewHub", "ZenohCommands", "start_views", "zenoh_attach"]

log = logging.getLogger(__name__)

START_TIMEOUT_S = 20.0
WEB_DEFAULT_PORT = 8080
FOXGLOVE_DEFAULT_PORT = 8765

Attach = Callable[[Feed, asyncio.AbstractEventLoop], "Commands"]


class ViewError(RuntimeError):
    """A view cannot start (the port is taken, the Foxglove SDK is missing...)."""


class ZenohCommands:
    """The page's commands as Zenoh puts: the bridge validates them as any Zenoh input."""

    def __init__(self, source: ZenohSource) -> None:
        self.source = source

    def initialpose(self, ns: str, doc: dict[str, Any]) -> None:
        self.source.put(ns, "initialpose", doc)

    def cmd_vel(self, ns: str, linear: float, angular: float) -> None:
        self.source.put(ns, "cmd_vel", {"linear": linear, "angular": angular})

    def control(self, doc: dict[str, Any]) -> None:
        raise ValueError("only a replay can be paused or stepped")

    def state(self) -> dict[str, Any] | None:
        return None

    def close(self) -> None:
        self.source.close()


def zenoh_attach(session: Any) -> Attach:
    """The views as one more client of the process's Zenoh session."""

    def attach(feed: Feed, loop: asyncio.AbstractEventLoop) -> Commands:
        return ZenohCommands(ZenohSource(session, feed, loop))

    return attach


class ViewHub:
    """Start with :meth:`start` (returns the lines to print), stop with :meth:`stop`."""

    def __init__(
        self,
        settings: ViewSettings,
        *,
        mode: str,
        grid: Any,
        attach: Attach,
        web_default: str | None,
        laser: dict[str, float] | None = None,
        namespace: str = "tb3",
    ) -> None:
        web = settings.web if settings.web is not None else web_default
        self.default_web = settings.web is None  # not asked for: another port will do
        fox = settings.foxglove
        self.web = parse_endpoint(web, WEB_DEFAULT_PORT) if web and web != "off" else None
        self.foxglove = parse_endpoint(fox, FOXGLOVE_DEFAULT_PORT) if fox and fox != "off" else None
        self.settings = settings
        self.mode = mode
        self.grid = grid
        self.attach = attach
        self.laser = laser
        self.namespace = namespace
        self.loop: asyncio.AbstractEventLoop | None = None
        self.feed: Feed | None = None
        self.commands: Commands | None = None
        self.lines: list[str] = []
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None

    @property
    def enabled(self) -> bool:
        return self.web is not None or self.foxglove is not None

    def start(self) -> list[str]:
        """Bind the servers (raises ViewError when one cannot); the URLs to tell the user."""
        if not self.enabled:
            return []
        self._thread = threading.Thread(target=self._main, name="tb3-view", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise ViewError("the view did not start in time")
        if self._error is not None:
            self._thread.join(5.0)
            raise ViewError(str(self._error)) from self._error
        return self.lines

    def stop(self) -> None:
        if self._thread is None:
            return
        loop, stop = self.loop, self._stop
        if loop is not None and stop is not None:
            with contextlib.suppress(RuntimeError):  # already finished
                loop.call_soon_threadsafe(stop.set)
        self._thread.join(10.0)
        self._thread = None

    def call(self, fn: Callable[..., Any], *args: Any) -> None:
        """Run ``fn(*args)`` on the view's loop (from any thread)."""
        if self.loop is not None:
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(fn, *args)

    def _main(self) -> None:
        loop = asyncio.new_event_loop()
        self.loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:  # reported by start() when it happens while starting
            if not self._ready.is_set():
                self._error = exc
                self._ready.set()
            else:
                log.exception("the view stopped")
        finally:
            loop.close()

    async def _serve(self) -> None:
        from aiohttp import web

        from bridge.view.server import build_app

        self._stop = asyncio.Event()
        self.feed = feed = Feed()
        self.commands = commands = self.attach(feed, asyncio.get_running_loop())
        runner: web.AppRunner | None = None
        fox: Any = None
        try:
            if self.web is not None:
                app = build_app(
                    feed,
                    commands,
                    grid=self.grid,
                    mode=self.mode,
                    teleop=self.settings.teleop,
                    laser=self.laser,
                )
                runner = web.AppRunner(app, access_log=None, handle_signals=False)
                await runner.setup()
                host, port = self.web
                taken = ""
                try:
                    await web.TCPSite(runner, host, port).start()
                except OSError as exc:
                    if not (self.default_web and exc.errno == errno.EADDRINUSE):
                        raise ViewError(f"--view {host}:{port}: {exc.strerror or exc}") from exc
                    # the default port is another program's (another sim, often): any free one
                    await web.TCPSite(runner, host, 0).start()
                    taken = f"; {port} was taken"
                bound = runner.addresses[0][1] if runner.addresses else port
                shown = f"[{host}]" if ":" in host else host
                teleop = (
                    "teleop on" if self.settings.teleop else "teleop off; --view-teleop to drive"
                )
                if self.mode == "replay":
                    teleop = "pause, step and speed on the page"
                self.lines.append(f"live view: http://{shown}:{bound}/  ({teleop}{taken})")
            if self.foxglove is not None:
                from bridge.view.foxglove import FoxgloveOutput

                fox = FoxgloveOutput(
                    feed,
                    self.foxglove,
                    grid=self.grid,
                    laser=self.laser,
                    own_namespace=self.namespace,
                )
                self.lines.append(
                    f"Foxglove: ws://{self.foxglove[0]}:{fox.port} (docs/foxglove-layout.json)"
                )
            self._ready.set()
            await self._stop.wait()
        finally:
            if fox is not None:
                fox.close()
            if runner is not None:
                await runner.cleanup()
            closer = getattr(commands, "close", None)
            if closer is not None:
                closer()


def start_views(
    config: BridgeConfig, session: Any, grid: Any, say: Callable[[str], None]
) -> ViewHub:
    """The views of ``sim``/``run`` on the process's Zenoh session (stop them before closing it);
    ``sim`` serves the page by default. Raises ViewError when a port cannot be bound."""
    hub = ViewHub(
        config.view,
        mode=config.command,
        grid=grid,
        attach=zenoh_attach(session),
        web_default="127.0.0.1:8080" if config.command == "sim" else None,
        namespace=config.namespace,
    )
    for line in hub.start():
        say(line)
    return hub
