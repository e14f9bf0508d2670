"""Hostile Zenoh input while ``tb3-bridge sim`` runs (real processes on 127.0.0.1, scouting off).

One sim for the module; each test runs one kind of hostile peer (tests/hostile_peers.py) in its own
process(es) for a few seconds and checks what a user would notice: poses keep coming at the scan
rate, memory stays flat, every rejected message is counted by its reason, and the robot obeys only
valid commands (clamped to the burger's limits) and stops on the deadman when they end.
benchmarks/hostile.py runs all of them together for a minute and prints the figures.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.hostile_harness import BURGER_MAX_W, AttackedSim, Window

ATTACK_S = 8.0
pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[AttackedSim]:
    s = AttackedSim(Path(tmp_path_factory.mktemp("hostile")))
    try:
        s.wait_ready()
        yield s
    finally:
        s.close()


def _keeps_working(w: Window) -> None:
    assert w.pose_rate_hz >= 4.5, w.summary()
    assert w.pose_gap_max_s < 0.6, w.summary()
    # flat: Zenoh's receive buffers grow once to fit the attack (1 MB payloads: ~45 MB), then
    # nothing grows while it goes on
    assert w.rss_end_mb - w.rss_mid_mb < 8.0, w.summary()
    assert w.rss_end_mb - w.rss_start_mb < 80.0, w.summary()


def _counted(w: Window, source: str) -> int:
    return (
        w.accepted.get(source, 0)
        + w.superseded.get(source, 0)
        + sum(w.rejected.get(source, {}).values())
    )


def test_cmd_vel_flood_from_two_peers(sim: AttackedSim) -> None:
    w = sim.attack(["cmd_vel_flood", "cmd_vel_flood"], ATTACK_S)
    _keeps_working(w)
    sent = sum(p["sent"] for p in w.peers)
    assert sent >= 2 * 5000 * ATTACK_S  # the peers really flooded (≥ 5 kHz each)
    # every message that reached the bridge is counted once, by what became of it; about half
    # of a 20 kHz flood never reaches it (lost in Zenoh's transport, docs/reliability.md)
    assert 0.3 * sent < _counted(w, "cmd_vel") <= sent, (sent, w.summary())
    assert set(w.rejected["cmd_vel"]) >= {
        "not_json", "not_object", "non_finite", "wrong_type", "out_of_range", "missing_field",
    }  # fmt: skip
    # the valid commands were obeyed, clamped: a gentle turn and a 20 rad/s one (→ 2.84)
    assert w.accepted["cmd_vel"] > 0
    assert 0.2 < w.max_turn_rad_s <= BURGER_MAX_W * 1.15, w.summary()
    time.sleep(1.0)  # the deadman (0.5 s) and the wheel loop: the robot has stopped
    assert sim.still_after(0.4) < 0.05


def test_big_payloads(sim: AttackedSim) -> None:
    w = sim.attack(["big_payloads"], 2 * ATTACK_S)  # Zenoh's 1 MB buffers take seconds to grow
    _keeps_working(w)
    for source in ("cmd_vel", "initialpose"):
        assert w.rejected[source].get("too_large", 0) > 0, w.summary()  # the 1 MB ones
        assert w.rejected[source].get("not_json", 0) > 0, w.summary()  # the 8 kB ones
        assert w.accepted.get(source, 0) == 0


def test_malformed_cdr_on_every_ros2_input(sim: AttackedSim) -> None:
    w = sim.attack(["bad_cdr"], ATTACK_S)
    _keeps_working(w)
    for source in ("ros2_cmd_vel", "ros2_initialpose"):
        assert sum(w.rejected.get(source, {}).values()) > 0.9 * ATTACK_S * 500 * 0.8, w.summary()
        assert w.accepted.get(source, 0) == 0, w.summary()
    assert sim.still_after(0.5) < 0.05  # nothing malformed moved the robot


def test_initialpose_spam_at_100_hz(sim: AttackedSim) -> None:
    w = sim.attack(["initialpose_spam"], ATTACK_S)
    _keeps_working(w)
    assert w.accepted["initialpose"] + w.superseded["initialpose"] > 0.5 * 0.9 * 100 * ATTACK_S
    assert w.rejected["initialpose"].get("wrong_type", 0) > 0


def test_a_subscriber_that_never_reads(sim: AttackedSim) -> None:
    w = sim.attack(["sleepy_subscriber"], ATTACK_S)
    _keeps_working(w)
