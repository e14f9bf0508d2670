"""What a browser on the live view costs the bridge: ``tb3-bridge sim`` without a view, with the
view served but nobody watching, and with headless Chromium showing the page; pose latency (last
byte of a revolution → pose put) and pose rate from the sim's own summary, medians over runs.

    .venv/bin/python benchmarks/bench_view.py [--runs 3] [--duration 30]

The three cases are interleaved run by run, so a change in the machine's load hits them alike;
"view off" is the baseline. Needs Chromium (Debian ``chromium``) and Playwright for the third case.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _machine import command_line, machine_line

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _sim(duration: float, view: str) -> list[str]:
    return [
        sys.executable, "-m", "bridge.cli", "sim", "--json", "--duration", str(duration),
        "--zenoh-multicast", "off", "--zenoh-listen", f"tcp/127.0.0.1:{_port()}", "--view", view,
    ]  # fmt: skip


def _summary(out: str) -> dict[str, Any]:
    for line in reversed(out.splitlines()):
        if line.startswith('{"summary"'):
            return json.loads(line)["summary"]  # type: ignore[no-any-return]
    raise RuntimeError(f"no summary in the sim's output:\n{out[-2000:]}")


def _run(duration: float, case: str) -> dict[str, Any]:
    port = _port()
    view = "off" if case == "view off" else f"127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "TMPDIR": tmp}
        proc = subprocess.Popen(
            _sim(duration, view), cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True
        )
        if case == "browser watching":
            _watch(f"http://127.0.0.1:{port}/", duration, Path(tmp))
        out, _ = proc.communicate(timeout=duration + 120)
    return _summary(out)


def _watch(url: str, duration: float, tmp: Path) -> None:
    """Headless Chromium on the page for the sim's whole run."""
    from playwright.sync_api import sync_playwright

    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run"]
    deadline = time.monotonic() + duration
    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp / "profile"), executable_path="/usr/bin/chromium", headless=True, args=flags
        )
        page = ctx.new_page()
        while time.monotonic() < deadline:
            try:
                page.goto(url)
                break
            except Exception:  # the sim has not bound its port yet
                time.sleep(0.3)
        while time.monotonic() < deadline - 1:
            time.sleep(1.0)
        ctx.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=30.0)
    args = ap.parse_args()
    print(machine_line(python=True, load=True))
    print(command_line())
    cases = ["view off", "view, nobody watching", "browser watching"]
    rows: dict[str, list[dict[str, Any]]] = {c: [] for c in cases}
    for _ in range(args.runs):
        for case in cases:
            rows[case].append(_run(args.duration, case))
    print(
        f"{'case':24} {'pose Hz':>8} {'latency p50':>12} {'p95':>8} {'p99':>8}  (ms, medians of {args.runs})"
    )
    for case in cases:
        r = rows[case]

        def med(key: str, sub: str | None = None, r: list[dict[str, Any]] = r) -> float:
            return statistics.median(x[key][sub] if sub else x[key] for x in r)

        print(
            f"{case:24} {med('pose_rate_hz'):8.2f} {med('latency_ms', 'p50'):12.1f} "
            f"{med('latency_ms', 'p95'):8.1f} {med('latency_ms', 'p99'):8.1f}"
        )


if __name__ == "__main__":
    main()
