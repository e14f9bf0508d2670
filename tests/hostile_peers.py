"""Hostile Zenoh peers, each in its own process: ``python -m tests.hostile_peers KIND ENDPOINT SECONDS``.

Used by tests/test_hostile_input.py and benchmarks/hostile.py against a running
``tb3-bridge sim --drive zenoh --ros2 bridge``. Each peer connects to ENDPOINT (loopback, multicast
scouting off), attacks for SECONDS, then prints one JSON line: what it sent and how fast.

Kinds:
- ``cmd_vel_flood``: 10 kHz on NS/cmd_vel, a mix of valid commands (a gentle turn, and one far
  beyond the burger's limits that must be clamped) and invalid ones (not JSON, NaN, wrong types,
  absurd values), so the robot must obey the valid ones only.
- ``big_payloads``: 8 kB and 1 MB payloads at 1 kHz on NS/cmd_vel and NS/initialpose.
- ``bad_cdr``: malformed CDR at 1 kHz on every ROS 2 input (NS/cmd_vel_ros, NS/initialpose_ros):
  truncations, a wrong encapsulation header, random bytes, huge sequence lengths.
- ``initialpose_spam``: 100 Hz of valid initial poses at the robot's true pose, read from
  NS/sim/ground_truth (so the spam is obeyed but does not delocalize the robot), plus invalid ones.
- ``sleepy_subscriber``: subscribes to NS/** with a bounded channel and never reads it.
"""

from __future__ import annotations

import json
import random
import struct
import sys
import threading
import time
from collections.abc import Callable

import zenoh

NS = "tb3"

VALID_CMD = json.dumps({"linear": 0.05, "angular": 0.3}).encode()
OVER_LIMIT_CMD = json.dumps({"linear": 0.05, "angular": 20.0}).encode()  # clamped to 2.84 rad/s
INVALID_CMDS = [
    b"{",
    b"[1, 2]",
    b'{"linear": NaN, "angular": 0}',
    b'{"linear": "fast", "angular": 0}',
    b'{"linear": 1e6, "angular": 0}',
    b'{"angular": 1}',
    b"\xff\xfe\x00",
]


def _session(endpoint: str) -> zenoh.Session:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    return zenoh.open(cfg)


def _paced(rate_hz: float, seconds: float, send: Callable[[int], None]) -> dict[str, float]:
    """Call ``send(i)`` at ``rate_hz`` (in batches, so Python's sleep granularity does not cap it)."""
    start = time.monotonic()
    sent = 0
    while (now := time.monotonic()) - start < seconds:
        due = int((now - start) * rate_hz) + 1
        while sent < due:
            send(sent)
            sent += 1
        time.sleep(0.001)
    elapsed = time.monotonic() - start
    return {"sent": sent, "rate_hz": round(sent / elapsed, 1)}


def cmd_vel_flood(session: zenoh.Session, seconds: float) -> dict[str, float]:
    # BLOCK: the sender waits rather than dropping, so every message reaches the bridge
    pub = session.declare_publisher(
        f"{NS}/cmd_vel", congestion_control=zenoh.CongestionControl.BLOCK
    )
    mix = [VALID_CMD, *INVALID_CMDS, OVER_LIMIT_CMD, *INVALID_CMDS]

    def send(i: int) -> None:
        pub.put(mix[i % len(mix)])

    return _paced(10_000, seconds, send)


def big_payloads(session: zenoh.Session, seconds: float) -> dict[str, float]:
    pubs = [
        session.declare_publisher(f"{NS}/cmd_vel"),
        session.declare_publisher(f"{NS}/initialpose"),
    ]
    small, huge = zenoh.ZBytes(b"{" * 8192), zenoh.ZBytes(b"x" * 1_000_000)

    def send(i: int) -> None:
        pubs[i % 2].put(huge if i % 4 < 2 else small)

    return _paced(1000, seconds, send)


def _bad_cdr(rng: random.Random) -> bytes:
    header = b"\x00\x01\x00\x00"
    kind = rng.randrange(5)
    if kind == 0:  # a truncated Twist
        return header + struct.pack("<3d", 0.1, 0.0, 0.0)[: rng.randrange(24)]
    if kind == 1:  # an encapsulation kind that no CDR flavour uses (00 00 / 00 01 are valid)
        return bytes([rng.choice([0x12, 0x7F, 0xFF]), rng.randrange(256), 0, 0]) + bytes(48)
    if kind == 2:  # a frame_id string claiming 4 GB
        return header + struct.pack("<iII", 0, 0, 0xFFFFFFF0) + b"map"
    if kind == 3:  # NaN velocities
        return header + struct.pack("<6d", *([float("nan")] * 6))
    return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400)))


def bad_cdr(session: zenoh.Session, seconds: float) -> dict[str, float]:
    pubs = [
        session.declare_publisher(f"{NS}/cmd_vel_ros"),
        session.declare_publisher(f"{NS}/initialpose_ros"),
    ]
    rng = random.Random(7)

    def send(i: int) -> None:
        pubs[i % 2].put(_bad_cdr(rng))

    return _paced(1000, seconds, send)


def initialpose_spam(session: zenoh.Session, seconds: float) -> dict[str, float]:
    truth: list[bytes] = []
    sub = session.declare_subscriber(
        f"{NS}/sim/ground_truth", lambda s: truth.append(s.payload.to_bytes())
    )
    pub = session.declare_publisher(f"{NS}/initialpose")
    deadline = time.monotonic() + 10.0
    while not truth and time.monotonic() < deadline:
        time.sleep(0.05)

    def send(i: int) -> None:
        if i % 10 == 9:
            pub.put(b'{"x": "here", "y": 0, "yaw": 0}')  # invalid: counted, never obeyed
            return
        t = json.loads(truth[-1]) if truth else {"x": 0.0, "y": 0.0, "yaw": 0.0}
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.02**2
        cov[35] = 0.03**2
        pub.put(json.dumps({"x": t["x"], "y": t["y"], "yaw": t["yaw"], "covariance": cov}))

    out = _paced(100, seconds, send)
    sub.undeclare()
    return out


def sleepy_subscriber(session: zenoh.Session, seconds: float) -> dict[str, float]:
    sub = session.declare_subscriber(f"{NS}/**", zenoh.handlers.FifoChannel(4))
    time.sleep(seconds)  # never reads: the channel fills and stays full
    sub.undeclare()
    return {"sent": 0, "rate_hz": 0.0}


ATTACKS: dict[str, Callable[[zenoh.Session, float], dict[str, float]]] = {
    "cmd_vel_flood": cmd_vel_flood,
    "big_payloads": big_payloads,
    "bad_cdr": bad_cdr,
    "initialpose_spam": initialpose_spam,
    "sleepy_subscriber": sleepy_subscriber,
}


def main(argv: list[str]) -> int:
    kind, endpoint, seconds = argv[0], argv[1], float(argv[2])
    with _session(endpoint) as session:
        time.sleep(0.5)  # let the bridge's subscriptions reach us
        result = ATTACKS[kind](session, seconds)
    print(json.dumps({"kind": kind, **result}), flush=True)
    threading.Event().wait(0)  # nothing left running
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
