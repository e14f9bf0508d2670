"""tests/conftest.py's leak checks fire: a test leaving a Zenoh session, an asyncio task or a
thread behind fails, with what it left named (run in a child pytest on a copy of the conftest)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)
TESTS = Path(__file__).resolve().parent

LEAKY = """
import asyncio
import json
import threading

import zenoh


def _isolated() -> zenoh.Config:
    doc = {"mode": "peer", "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    return zenoh.Config.from_json5(json.dumps(doc))


def test_leaves_a_zenoh_session_open() -> None:
    zenoh.open(_isolated())


def test_closes_its_zenoh_session() -> None:
    with zenoh.open(_isolated()):
        pass


async def test_leaves_a_task_running() -> None:
    asyncio.create_task(asyncio.sleep(3600), name="forgotten")


async def test_awaits_its_task() -> None:
    await asyncio.create_task(asyncio.sleep(0.01))


def test_leaves_a_thread_running() -> None:
    stop = threading.Event()
    threading.Thread(target=stop.wait, name="tb3-forgotten", daemon=True).start()
    threading.Timer(3.0, stop.set).start()  # ends it after the check, so the run can finish
"""


def test_leaks_fail_the_test_that_made_them(tmp_path: Path) -> None:
    shutil.copy(TESTS / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_leaky.py").write_text(LEAKY)
    (tmp_path / "pytest.ini").write_text("[pytest]\nasyncio_mode = auto\n")
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rN", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=100,
        cwd=tmp_path,
    )
    report = out.stdout
    # a leak check fails the test at its teardown: pytest reports an ERROR of that test, with
    # the check's message on the line under its "ERROR at teardown of NAME" header
    lines = report.splitlines()
    failed = {
        line.split(" of ")[1].split(" ")[0]: lines[i + 1]
        for i, line in enumerate(lines)
        if "ERROR at teardown of " in line
    }
    assert set(failed) == {
        "test_leaves_a_zenoh_session_open",
        "test_leaves_a_task_running",
        "test_leaves_a_thread_running",
    }, report
    assert "1 Zenoh session(s) left open" in failed["test_leaves_a_zenoh_session_open"]
    assert "asyncio tasks left running: ['forgotten']" in failed["test_leaves_a_task_running"]
    assert "tb3-forgotten" in failed["test_leaves_a_thread_running"]
    assert "3 errors" in report, report
