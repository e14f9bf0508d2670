"""``tb3-bridge router``: a Zenoh router for a fleet (docs/fleet.md).

zenoh-python opens a session in router mode: the router routes every key between the sessions
connected to it (robots as clients or peers, fleet tools, ROS 2 machines), answers liveliness
queries for every token it knows, and meshes with other routers given by ``--zenoh-connect``.
``--zenoh-config`` takes the same JSON5 file as the official ``zenohd``; the mode is forced to
router and ``--listen`` (default tcp/0.0.0.0:7447) goes on top.

While it runs, it prints what it sees every 5 s (a JSON line every second with ``--json``):
the sessions connected to it and the robots alive on the network.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import threading
import time
from typing import Any

import zenoh

from bridge.config import BridgeConfig
from bridge.fleet.arguments import DEFAULT_ROUTER_LISTEN
from bridge.net.zenoh_io import ZenohSetupError, close_session, open_session, zenoh_config
from bridge.service.console import EXIT_USAGE, StatusPrinter, install_signal_handlers
from bridge.view.feed import ALIVE_SUFFIX

__all__ = ["RobotRegistry", "main", "router_config"]

log = logging.getLogger(__name__)

PROG = "tb3-bridge router"


def router_config(args: argparse.Namespace, config: BridgeConfig) -> zenoh.Config:
    """The config file's settings (zenohd's format), mode router, ``--listen`` on top."""
    cfg = zenoh_config(config.zenoh)
    cfg.insert_json5("mode", json.dumps("router"))
    listen = list(args.listen or ())
    if not listen and config.zenoh.config_file is None:
        listen = [DEFAULT_ROUTER_LISTEN]
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(listen))
    return cfg


class RobotRegistry:
    """The bridges' liveliness tokens (``NS/alive/bridge``) as a set of namespaces; Zenoh's
    threads add and remove, anyone reads :meth:`names`."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._alive: set[str] = set()

    def on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        ns = key[: -len(ALIVE_SUFFIX) - 1] if key.endswith("/" + ALIVE_SUFFIX) else ""
        if not ns:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(ns)
            else:
                self._alive.discard(ns)

    def names(self) -> list[str]:
        with self._lock:
            return sorted(self._alive)


def main(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        cfg = router_config(args, config)
        session = open_session(cfg)
    except ZenohSetupError as exc:
        print(f"{PROG}: {exc}", flush=True)
        return EXIT_USAGE
    try:
        return asyncio.run(_serve(session, cfg, args, config))
    finally:
        close_session(session)


async def _serve(
    session: zenoh.Session, cfg: zenoh.Config, args: argparse.Namespace, config: BridgeConfig
) -> int:
    printer = StatusPrinter(config.json)
    stop = asyncio.Event()
    install_signal_handlers(stop, lambda: printer.message("stopping (Ctrl-C again to force)..."))
    registry = RobotRegistry()
    tokens = session.liveliness().declare_subscriber(
        f"**/{ALIVE_SUFFIX}", registry.on_sample, history=True
    )
    listen = json.loads(cfg.get_json("listen/endpoints"))
    if isinstance(listen, dict):  # Zenoh's default: per mode
        listen = listen.get("router", [])
    printer.message(
        f"{PROG}: listening on {', '.join(listen)} (zid {session.info.zid()}); robots connect "
        "with --zenoh-connect tcp/THIS_HOST:PORT (Ctrl-C to stop)"
    )
    started = time.monotonic()
    period = 1.0 if config.json else 5.0
    try:
        while not stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), period)
            if args.duration is not None and time.monotonic() - started >= args.duration:
                break
            doc = _state(session, registry, started)
            printer.show(_line(doc), doc)
    finally:
        tokens.undeclare()
        printer.end_line()
    printer.message(f"{PROG}: stopped")
    return 0


def _state(session: zenoh.Session, registry: RobotRegistry, started: float) -> dict[str, Any]:
    robots = registry.names()
    return {
        "uptime_s": round(time.monotonic() - started, 1),
        "peers": len(list(session.info.peers_zid())),
        "routers": len(list(session.info.routers_zid())),
        "robots": robots,
    }


def _line(doc: dict[str, Any]) -> str:
    robots = doc["robots"]
    shown = ", ".join(robots[:8]) + (" …" if len(robots) > 8 else "")
    return (
        f"{doc['uptime_s']:7.1f} s  {len(robots)} robots alive ({shown or 'none'})  "
        f"{doc['peers']} peers, {doc['routers']} routers connected"
    )
