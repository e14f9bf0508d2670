"""Helpers for the bridge's Zenoh tests: fresh loopback ports, isolated session pairs, waiting."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
import zenoh

from bridge.net.zenoh_io import close_session, loopback_config, open_session, open_sessions


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (each test takes its own)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def session_pair() -> Iterator[tuple[zenoh.Session, zenoh.Session, str]]:
    """Two peers on 127.0.0.1 (A listens, B connects), multicast and gossip off; both closed after."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = open_session(loopback_config(listen=[endpoint]))
    try:
        b = open_session(loopback_config(connect=[endpoint]))
    except BaseException:
        close_session(a)
        raise
    try:
        _wait_connected(b)
        yield a, b, endpoint
    finally:
        close_session(b)
        close_session(a)


def _wait_connected(b: zenoh.Session, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not list(b.info.peers_zid()):
        if time.monotonic() > deadline:
            raise AssertionError("the two Zenoh peers did not connect")
        time.sleep(0.01)


async def wait_for(
    predicate: Callable[[], bool], timeout: float = 5.0, what: str = "condition"
) -> None:
    """Poll ``predicate`` on the loop (so call_soon_threadsafe work runs) until true or fail."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


def wait_for_sync(
    predicate: Callable[[], bool], timeout: float = 5.0, what: str = "condition"
) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def no_zenoh_leaks() -> Iterator[None]:
    """Fail a test that leaves a Zenoh session of bridge.net.zenoh_io open."""
    before = set(map(id, open_sessions()))
    yield
    leaked = [s for s in open_sessions() if id(s) not in before]
    for s in leaked:
        close_session(s)
    assert not leaked, f"{len(leaked)} Zenoh session(s) left open"
