"""``tb3-bridge sim --robots 4 --duration 30 --json`` as a real process: four emulated robots in
one world, four bridge stacks under tb3_1 … tb3_4 on one Zenoh session (loopback, scouting off),
and the live view fed by all of them. One start-up shared by the tests (module fixture)."""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path

import aiohttp
import pytest
from bridge_helpers import free_port
from procs import Proc
from view_helpers import read_until

pytestmark = [pytest.mark.slow]
BIN = Path(sys.executable).parent
NAMES = ["tb3_1", "tb3_2", "tb3_3", "tb3_4"]


@pytest.fixture(scope="module")
def sim() -> Iterator[tuple[Proc, str]]:
    view = f"127.0.0.1:{free_port()}"
    proc = Proc(
        [
            str(BIN / "tb3-bridge"),
            "sim",
            "--robots",
            "4",
            "--duration",
            "30",
            "--json",
            "--view",
            view,
            "--zenoh-listen",
            f"tcp/127.0.0.1:{free_port()}",
            "--zenoh-multicast",
            "off",
        ]  # fmt: skip
    )
    try:
        proc.wait_line("live view: http://", 60)
        yield proc, f"http://{view}"
    finally:
        proc.stop(timeout=60)


@pytest.mark.timeout(120)
async def test_the_live_view_offers_every_robot_of_the_fleet(sim: tuple[Proc, str]) -> None:
    _, url = sim
    async with aiohttp.ClientSession() as session, session.ws_connect(url + "/ws") as ws:
        await read_until(ws, lambda m: m.get("robots") == NAMES, 60)
        seen: set[str] = set()
        await read_until(
            ws, lambda m: m["t"] == "pose" and (seen.add(m["ns"]) or seen == set(NAMES)), 60
        )


@pytest.mark.timeout(180)
def test_every_robot_localizes_within_6cm_rms(sim: tuple[Proc, str]) -> None:
    proc, _ = sim
    proc.wait_line('{"summary"', 150)
    assert proc.p.wait(30) == 0, proc.output()
    docs = [json.loads(ln) for ln in proc.lines if ln.startswith("{")]
    summary = docs[-1]["summary"]
    assert summary["fleet"]["robots"] == 4 and list(summary["robots"]) == NAMES
    for name, robot in summary["robots"].items():
        assert robot["poses"] > 0, name
        assert robot["rms_position_error_m"] < 0.06, (name, robot)
    # a live JSON line per robot, each with its own estimate and truth
    live = {d["robot"] for d in docs if "robot" in d and "estimate" in d}
    assert live == set(NAMES)
