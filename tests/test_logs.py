"""Reading the real ACES logs: the ROS 1 bag through rosbags, and the CARMEN corrected log."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from bridge.logs.readers import LogError, read_log

ACES = Path(__file__).resolve().parents[1] / "data" / "logs" / "aces"


def test_aces_bag_topics_found_by_type() -> None:
    log = read_log(ACES / "aces.orig.bag")
    assert log.topics == {"scan": "/scan", "odom": "/odom"}
    assert len(log.scans) == 7374 and log.odom_poses.shape == (7375, 3)
    s = log.scans[0]
    assert len(s.ranges) == 180 and s.range_max == pytest.approx(50.0)
    assert np.all(np.diff([sc.stamp for sc in log.scans]) > 0)
    assert log.laser_pose is not None and log.duration == pytest.approx(1365.5, abs=1.0)


def test_aces_corrected_carmen_log() -> None:
    log = read_log(ACES / "aces-corrected.log.gz")
    assert len(log.scans) == 440 and log.scan_poses is not None and log.scan_poses.shape == (440, 3)
    assert log.scans[0].angles()[0] == pytest.approx(-np.pi / 2)


def test_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no such log"):
        read_log(tmp_path / "missing.bag")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(LogError, match="cannot read"):
        read_log(junk)
    empty = tmp_path / "empty.log.gz"
    with gzip.open(empty, "wt") as fh:
        fh.write("ODOM 0 0 0 0 0 0 1.0 host 1.0\nFLASER 3 1 2\n")
    with pytest.raises(LogError, match="no FLASER"):
        read_log(empty)
    with pytest.raises(LogError, match="no topic /nope"):
        read_log(ACES / "aces.orig.bag", scan_topic="/nope")
