"""``tb3-bridge fleet``: every robot on the Zenoh network, as a live table, JSON lines or an echo.

Robots are the bridges' liveliness tokens (``NS/alive/bridge``, declared by
bridge/net/zenoh_io.py): a robot joins the table when its token appears and leaves it when the
token goes away. Zenoh withdraws a token as soon as its session is gone (closed, or its
transport to the router lost), so a dead robot disappears within the router's link-loss
detection, never by guessing from silence (docs/fleet.md). Per robot the table shows the last
``NS/pose``, the pose rate this tool receives (last 2 s), the bridge's own latency from
``NS/status`` (revolution's last byte → pose put, p50), each device's health and how long ago
anything arrived from it.

``--echo KEY`` prints every robot's ``NS/KEY`` instead (``pose``, ``status``,
``sim/ground_truth``...), one line per message.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import zenoh

from bridge.config import BridgeConfig
from bridge.net.zenoh_io import ZenohSetupError, close_session, open_session
from bridge.service.console import EXIT_USAGE, StatusPrinter, install_signal_handlers
from bridge.view.feed import ALIVE_SUFFIX

__all__ = ["FleetTable", "RobotRow", "main", "table_text"]

PROG = "tb3-bridge fleet"
RATE_WINDOW_S = 2.0
MAX_ECHO_BYTES = 4096  # an --echo line shows at most this much of a payload (scans are ~10 kB)


@dataclass
class RobotRow:
    """What the table knows of one robot (times are time.monotonic())."""

    name: str
    joined: float
    pose: dict[str, Any] | None = None
    status: dict[str, Any] | None = None
    last_seen: float | None = None
    pose_times: deque[float] = field(default_factory=lambda: deque(maxlen=200))

    def doc(self, now: float) -> dict[str, Any]:
        recent = [t for t in self.pose_times if t > now - RATE_WINDOW_S]
        status = self.status or {}
        pose = self.pose
        return {
            "name": self.name,
            "pose": {k: pose.get(k) for k in ("stamp", "x", "y", "yaw")} if pose else None,
            "rate_hz": round(len(recent) / RATE_WINDOW_S, 2),
            "latency_ms": status.get("pose", {}).get("latency_ms", {}).get("p50"),
            "devices": {n: _health(d) for n, d in status.get("devices", {}).items()},
            "last_seen_s": round(now - self.last_seen, 2) if self.last_seen is not None else None,
        }


def _health(device: dict[str, Any]) -> str:
    if not device.get("connected"):
        return "down"
    return "stalled" if device.get("stalled") else "ok"


def _namespace(key: str, suffix: str) -> str | None:
    tail = "/" + suffix
    return key[: -len(tail)] if key.endswith(tail) and len(key) > len(tail) else None


class FleetTable:
    """The robots and their latest data; Zenoh's threads write, the printer reads."""

    def __init__(self, clock: Any = time.monotonic) -> None:
        self.clock = clock
        self._lock = threading.Lock()
        self.rows: dict[str, RobotRow] = {}
        self.bad_payloads = 0  # pose/status messages that were not a JSON object

    def on_alive(self, sample: zenoh.Sample) -> None:
        ns = _namespace(str(sample.key_expr), ALIVE_SUFFIX)
        if ns is None:
            return
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.rows.setdefault(ns, RobotRow(ns, self.clock()))
            else:
                self.rows.pop(ns, None)

    def on_data(self, suffix: str) -> Any:
        def callback(sample: zenoh.Sample) -> None:
            ns = _namespace(str(sample.key_expr), suffix)
            if ns is None:
                return
            doc = _json_object(sample.payload.to_bytes())
            now = self.clock()
            with self._lock:
                row = self.rows.get(ns)
                if row is None:  # not (or no longer) a live bridge
                    return
                row.last_seen = now
                if doc is None:
                    self.bad_payloads += 1
                elif suffix == "pose":
                    row.pose = doc
                    row.pose_times.append(now)
                else:
                    row.status = doc

        return callback

    def alive(self, ns: str) -> bool:
        with self._lock:
            return ns in self.rows

    def snapshot(self) -> list[dict[str, Any]]:
        now = self.clock()
        with self._lock:
            return [self.rows[name].doc(now) for name in sorted(self.rows)]


def _json_object(raw: bytes) -> dict[str, Any] | None:
    try:
        doc = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return None
    return doc if isinstance(doc, dict) else None


def table_text(rows: list[dict[str, Any]]) -> str:
    """The table as text, one robot a line."""
    head = f"{'robot':<12} {'pose (x, y, yaw)':<26} {'rate':>7} {'latency':>8}  {'devices':<22} {'seen':>6}"
    lines = [head]
    for r in rows:
        p = r["pose"]
        where = (
            f"({p['x']:+6.2f}, {p['y']:+6.2f}, {math.degrees(p['yaw']):+4.0f}°)"
            if p and None not in (p["x"], p["y"], p["yaw"])
            else "(none yet)"
        )
        lat = "-" if r["latency_ms"] is None else f"{r['latency_ms']:.0f} ms"
        devices = " ".join(f"{n} {h}" for n, h in r["devices"].items()) or "-"
        seen = "-" if r["last_seen_s"] is None else f"{r['last_seen_s']:.1f} s"
        lines.append(
            f"{r['name']:<12} {where:<26} {r['rate_hz']:4.1f} Hz {lat:>8}  {devices:<22} {seen:>6}"
        )
    if not rows:
        lines.append("(no robots: no NS/alive/bridge token on this network)")
    return "\n".join(lines)


def main(args: argparse.Namespace, config: BridgeConfig) -> int:
    if not (args.period > 0 and math.isfinite(args.period)):
        print(f"{PROG}: --period must be a positive number of seconds")
        return EXIT_USAGE
    try:
        session = open_session(config.zenoh)
    except ZenohSetupError as exc:
        print(f"{PROG}: {exc}", flush=True)
        return EXIT_USAGE
    try:
        return asyncio.run(_serve(session, args, config))
    finally:
        close_session(session)


async def _serve(session: zenoh.Session, args: argparse.Namespace, config: BridgeConfig) -> int:
    printer = StatusPrinter(config.json)
    stop = asyncio.Event()
    install_signal_handlers(stop)
    table = FleetTable()
    declared: list[Any] = [
        session.liveliness().declare_subscriber(f"**/{ALIVE_SUFFIX}", table.on_alive, history=True)
    ]
    try:
        if args.echo is not None:
            gone = _when_output_closes(stop)
            declared.append(_echo(session, args.echo, table, printer, gone))
        else:
            declared += [
                session.declare_subscriber(f"**/{s}", table.on_data(s)) for s in ("pose", "status")
            ]
    except zenoh.ZError as exc:
        for d in declared:
            d.undeclare()
        printer.message(f"{PROG}: --echo {args.echo!r}: {exc}")
        return EXIT_USAGE
    try:
        await _print_loop(table, printer, args, stop, show=args.echo is None)
    except BrokenPipeError:  # `tb3-bridge fleet --json | head`: the reader has gone
        pass
    finally:
        for d in declared:
            d.undeclare()
    return 0


async def _print_loop(
    table: FleetTable,
    printer: StatusPrinter,
    args: argparse.Namespace,
    stop: asyncio.Event,
    *,
    show: bool,
) -> None:
    started = time.monotonic()
    while not stop.is_set():
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(stop.wait(), args.period)
        if args.duration is not None and time.monotonic() - started >= args.duration:
            break
        if not show or stop.is_set():
            continue
        rows = table.snapshot()
        if printer.json_lines:
            printer.show("", {"t": round(time.time(), 3), "robots": rows})
        elif printer.tty:
            printer.stream.write("\x1b[H\x1b[J" + table_text(rows) + "\n")
            printer.stream.flush()
        else:
            printer.message(table_text(rows) + "\n")


def _when_output_closes(stop: asyncio.Event) -> Any:
    """A function for Zenoh's threads: stop once stdout's reader has gone (``| head``)."""
    loop = asyncio.get_running_loop()

    def gone() -> None:
        with contextlib.suppress(RuntimeError):  # the loop has already finished
            loop.call_soon_threadsafe(stop.set)

    return gone


def _echo(
    session: zenoh.Session, key: str, table: FleetTable, printer: StatusPrinter, gone: Any
) -> Any:
    """Every live robot's ``NS/KEY``, one line per message (JSON lines with --json)."""
    suffix = key.strip("/")
    lock = threading.Lock()
    closed = threading.Event()

    def callback(sample: zenoh.Sample) -> None:
        ns = _namespace(str(sample.key_expr), suffix)
        if closed.is_set() or ns is None or not table.alive(ns):
            return
        raw = sample.payload.to_bytes()[:MAX_ECHO_BYTES]
        text = raw.decode("utf-8", "replace")
        with lock:
            try:
                if printer.json_lines:
                    payload: Any = _json_object(raw) or text
                    printer.show("", {"robot": ns, "key": str(sample.key_expr), "payload": payload})
                else:
                    printer.message(f"{ns}  {text}")
            except OSError:  # BrokenPipeError: the reader has gone
                closed.set()
                gone()

    return session.declare_subscriber(f"**/{suffix}", callback)
