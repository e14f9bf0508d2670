"""Helpers for the bridge's Zenoh tests: fresh loopback ports, isolated session pairs (waiting:
tests/waiting.py; leaked sessions: tests/conftest.py)."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import zenoh
from waiting import wait_for_sync

from bridge.net.zenoh_io import close_session, loopback_config, open_session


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
    wait_for_sync(lambda: list(b.info.peers_zid()), timeout, "the two Zenoh peers to connect")


@dataclass
class FakeScan:
    """A ScanLike (bridge/net/payloads.py) for the encoders: 360 beams, one revolution in 0.2 s."""

    stamp: float = 1_700_000_000.0
    angle_min: float = 0.0
    angle_increment: float = 2 * math.pi / 360
    time_increment: float = 0.2 / 360
    scan_time: float = 0.2
    range_min: float = 0.12
    range_max: float = 3.5
    ranges: np.ndarray = field(
        default_factory=lambda: np.linspace(0.2, 3.0, 360).astype(np.float32)
    )
    intensities: np.ndarray = field(default_factory=lambda: np.full(360, 50.0, dtype=np.float32))
    frame_id: str = "base_scan"
