"""Suite-wide fixtures: every test is checked for what it leaves behind: Python threads, asyncio
tasks, PTY and file descriptors, and Zenoh sessions (every ``zenoh.open`` of the test process is
counted, whoever calls it: bridge.net.zenoh_io or a test's own client)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import contextmanager
from typing import Any

import pytest
import zenoh

LEAK_GRACE_S = 2.0  # what a test stops is given this long to end (threads join, fds close)


def _device_fds() -> dict[int, str]:
    """Open fds that point at PTYs or regular files (sockets are Zenoh's own business)."""
    out: dict[int, str] = {}
    for name in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{name}")
        except OSError:
            continue
        if target.startswith(("/dev/pts/", "/dev/ptmx")) or (
            target.startswith("/")
            and not target.startswith(("/dev/", "/proc/"))
            and "(deleted)" not in target
        ):
            out[int(name)] = target
    return out


def _python_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if t.is_alive()}


_zenoh_sessions: list[zenoh.Session] = []  # every session zenoh.open gave during the run


def _counting(real_open: Callable[..., zenoh.Session]) -> Callable[..., zenoh.Session]:
    def open_counted(*args: Any, **kwargs: Any) -> zenoh.Session:
        session = real_open(*args, **kwargs)
        _zenoh_sessions.append(session)
        return session

    return open_counted


def _open_zenoh_sessions() -> list[zenoh.Session]:
    _zenoh_sessions[:] = [s for s in _zenoh_sessions if not s.is_closed()]
    return list(_zenoh_sessions)


@pytest.fixture(autouse=True, scope="session")
def count_zenoh_sessions() -> Iterator[None]:
    """Route every ``zenoh.open`` of the run through a counter (no_leaks reads it)."""
    real_open = zenoh.open
    zenoh.open = _counting(real_open)
    try:
        yield
    finally:
        zenoh.open = real_open


@pytest.fixture(autouse=True)
def no_leaks() -> Iterator[None]:
    """Fail a test that leaves threads running, PTY/file descriptors or Zenoh sessions open
    behind it (the sessions are closed, so one leak does not fail the tests after it)."""
    threads_before = _python_threads()
    fds_before = _device_fds()
    sessions_before = {id(s) for s in _open_zenoh_sessions()}
    yield
    deadline = time.monotonic() + LEAK_GRACE_S
    while True:
        leaked_threads = [
            t
            for t in _python_threads() - threads_before
            if not t.daemon or t.name.startswith("tb3")
        ]
        leaked_fds = {fd: p for fd, p in _device_fds().items() if fds_before.get(fd) != p}
        # pytest's own capture/log files and .pyc writes are not leaks
        leaked_fds = {
            fd: p
            for fd, p in leaked_fds.items()
            if "/.pytest_cache/" not in p and not p.endswith(".pyc")
        }
        leaked_sessions = [s for s in _open_zenoh_sessions() if id(s) not in sessions_before]
        if not leaked_threads and not leaked_fds and not leaked_sessions:
            return
        if time.monotonic() > deadline:
            break
        time.sleep(0.05)
    problems = []
    if leaked_threads:
        problems.append(f"threads left running: {[t.name for t in leaked_threads]}")
    if leaked_fds:
        problems.append(f"descriptors left open: {sorted(leaked_fds.values())}")
    if leaked_sessions:
        for session in leaked_sessions:
            session.close()
        problems.append(f"{len(leaked_sessions)} Zenoh session(s) left open")
    pytest.fail("; ".join(problems), pytrace=False)


@pytest.fixture(autouse=True)
async def no_task_leaks() -> AsyncIterator[None]:
    """Fail a test that leaves asyncio tasks running on its loop (they are cancelled first).
    For a plain test this runs on a loop of its own, which the test does not use."""
    before = asyncio.all_tasks()
    yield
    me = asyncio.current_task()
    deadline = time.monotonic() + LEAK_GRACE_S
    while True:
        leaked = [t for t in asyncio.all_tasks() - before if t is not me and not t.done()]
        if not leaked or time.monotonic() > deadline:
            break
        await asyncio.sleep(0.02)
    if leaked:
        for task in leaked:
            task.cancel()
        await asyncio.gather(*leaked, return_exceptions=True)
        names = sorted(t.get_name() for t in leaked)
        pytest.fail(f"asyncio tasks left running: {names}", pytrace=False)


@pytest.fixture(autouse=True, scope="session")
def warm_ray_casting_cache() -> None:
    """Build the TurtleBot3 World lookup table once, before any real-time test runs.

    On a machine's first run the table takes 10-20 s to build (then it loads from its disk
    cache in milliseconds). Every `sim` and bridge process of the suite needs it; without this,
    whichever real-time test came first would spend its time budget building it.
    """
    from estimator.maps import builtin_map_path, load_map
    from estimator.raycast import make_ray_caster
    from firmware_sim.lidar_kernels import warm_up

    make_ray_caster(load_map(builtin_map_path()), 3.5, "auto")  # what the service and replay use
    # the emulated lidars' compiled kernels: on a fresh clone the first emulator to start would
    # compile them (about 5 CPU-s) inside some test's wait for its "ready" line
    warm_up()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--cpu-burners",
        type=int,
        default=0,
        metavar="N",
        help="run the whole session with N processes that each keep one core busy beside it "
        "(a loaded machine: `python3 dev.py test --cpu-burners 2`, or any real-time test file)",
    )


@contextmanager
def _burning(n: int) -> Iterator[list[subprocess.Popen[bytes]]]:
    """``n`` processes that each keep one core busy; always killed and reaped afterwards."""
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        yield burners
    finally:
        for proc in burners:
            proc.kill()
        for proc in burners:
            proc.wait(10)


@pytest.fixture(autouse=True, scope="session")
def session_cpu_burners(request: pytest.FixtureRequest) -> Iterator[None]:
    """``--cpu-burners N``: the machine loaded for every test of the session."""
    with _burning(max(0, int(request.config.getoption("--cpu-burners")))):
        yield


@pytest.fixture
def cpu_burners() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Two processes that each keep one core busy for the whole test (a loaded machine, e.g. a
    2-core host running other work beside the bridge), whatever ``--cpu-burners`` says."""
    with _burning(2) as burners:
        yield burners
