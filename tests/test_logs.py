"""Reading the real ACES logs: the ROS 1 bag through rosbags, and the CARMEN corrected log."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest

from bridge.logs.readers import LogError, RobotLog, read_log, read_log_bytes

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


# -- corrupt logs (found by benchmarks/fuzz_all.py): a LogError, never another exception -------
_FLASER = "FLASER 3 1.0 1.1 1.2 0.0 0.0 0.0 0.0 0.0 0.0 {t} host {t}\n"


def test_a_corrupt_or_truncated_gzip_carmen_log_is_a_log_error(tmp_path: Path) -> None:
    packed = gzip.compress(("".join(_FLASER.format(t=i) for i in range(50))).encode())
    for name, data in (
        ("truncated.log.gz", packed[: len(packed) // 2]),  # EOFError inside gzip
        ("flipped.log.gz", packed[:12] + bytes(b ^ 0x55 for b in packed[12:40]) + packed[40:]),
    ):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(LogError, match="cannot read CARMEN log"):
            read_log(tmp_path / name)


def test_carmen_lines_without_beams_are_skipped_and_scans_come_in_time_order(
    tmp_path: Path,
) -> None:
    path = tmp_path / "run.log"
    path.write_text(
        "FLASER 0 0.0 0.0 0.0 0.0 0.0 0.0 1.0 host 1.0\n"  # no beams: was a ZeroDivisionError
        + "FLASER 1 2.0 0.0 0.0 0.0 0.0 0.0 0.0 nan host 1.0\n"
        + "".join(_FLASER.format(t=t) for t in (3.0, 1.0, 2.0))
    )
    log = read_log(path)
    assert [s.stamp for s in log.scans] == [1.0, 2.0, 3.0]
    assert log.scan_poses is not None and log.scan_poses.shape == (3, 3)


def test_a_bag_whose_data_is_corrupt_behind_a_good_index_is_a_log_error(tmp_path: Path) -> None:
    from bridge.logs.record import Recorder
    from drivers.samples import OdometrySample
    from drivers.scan import Scan

    bag = tmp_path / "bag"
    with Recorder(bag) as rec:
        for k in range(3):
            rec.write_odometry(OdometrySample(100.0 + k, 0.1 * k, 0.0, 0.0, 0.1, 0.0))
            ranges = np.full(36, 1.5, dtype=np.float32)
            rec.write_scan(
                Scan.from_revolution(
                    stamp=100.0 + k, rpm=300.0, ranges=ranges, intensities=ranges,
                    angle_min=0.0, angle_increment=0.1, range_min=0.1, range_max=3.5,
                )
            )  # fmt: skip
    assert len(read_log(bag).scans) == 3
    (mcap,) = bag.glob("*.mcap")
    data = bytearray(mcap.read_bytes())
    pos = 8  # after the magic: records of opcode (1 byte) and length (u64 LE), MCAP spec
    while data[pos] != 0x06:  # the first Chunk
        pos += 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
    # Chunk: start, end time, uncompressed size (u64), CRC (u32), compression (string), records
    at = pos + 9 + 28
    at += 4 + int.from_bytes(data[at : at + 4], "little") + 8
    while data[at] != 0x05:  # the first Message inside it
        at += 9 + int.from_bytes(data[at + 1 : at + 9], "little")
    data[at + 1 : at + 9] = (1 << 40).to_bytes(8, "little")  # the summary still points here
    mcap.write_bytes(bytes(data))
    with pytest.raises(LogError, match="corrupt bag"):
        read_log(bag)


def _same_log(a: RobotLog, b: RobotLog) -> None:
    assert [s.stamp for s in a.scans] == [s.stamp for s in b.scans]
    pairs = zip(a.scans, b.scans, strict=True)
    assert all(np.array_equal(x.ranges, y.ranges, equal_nan=True) for x, y in pairs)
    assert np.array_equal(a.odom_stamps, b.odom_stamps)
    assert np.array_equal(a.odom_poses, b.odom_poses) and a.topics == b.topics
    assert a.laser_pose == b.laser_pose


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_log_read_in_memory_is_the_log_read_from_disk(tmp_path: Path, storage: str) -> None:
    from bridge.logs.record import Recorder
    from drivers.samples import OdometrySample
    from drivers.scan import Scan

    bag = tmp_path / "bag"
    with Recorder(bag, storage=storage) as rec:
        for k in range(3):
            rec.write_odometry(OdometrySample(100.0 + k, 0.1 * k, 0.0, 0.0, 0.1, 0.0))
            ranges = np.full(36, 1.5 + k, dtype=np.float32)
            rec.write_scan(
                Scan.from_revolution(
                    stamp=100.0 + k, rpm=300.0, ranges=ranges, intensities=ranges,
                    angle_min=0.0, angle_increment=0.1, range_min=0.1, range_max=3.5,
                )
            )  # fmt: skip
    files = {p.name: p.read_bytes() for p in bag.iterdir()}
    _same_log(read_log_bytes("bag", files), read_log(bag))  # the rosbag2 directory
    (store,) = (name for name in files if name != "metadata.yaml")
    _same_log(read_log_bytes(store, files[store]), read_log(bag / store))  # the storage file alone
    with pytest.raises(LogError, match="cannot read as a ROS bag"):
        read_log_bytes("bag", {**files, store: files[store][:100]})
    with pytest.raises(LogError):
        read_log_bytes("bag", {"metadata.yaml": b"\xff\xfe not yaml"})


def test_the_aces_logs_read_in_memory_are_the_logs_read_from_disk() -> None:
    bag = ACES / "aces.orig.bag"
    _same_log(read_log_bytes("aces.orig.bag", bag.read_bytes()), read_log(bag))
    carmen = ACES / "aces-corrected.log.gz"
    _same_log(read_log_bytes(carmen.name, carmen.read_bytes()), read_log(carmen))
    with pytest.raises(LogError, match="cannot read CARMEN log"):
        read_log_bytes("x.log.gz", carmen.read_bytes()[:5000])


def test_a_bag_that_defines_a_standard_type_with_other_fields_is_a_log_error(
    tmp_path: Path,
) -> None:
    # found by benchmarks/fuzz_all.py (bag-mcap): a bag's own definition of LaserScan without
    # its fields made the reader's conversion raise AttributeError instead of LogError
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.EMPTY)
    for name in ("sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry"):
        ts.register(get_types_from_msg("float32 angle_min\n", name))
    bag = tmp_path / "bag"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for k, name in enumerate(("sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry")):
            conn = writer.add_connection(f"/{name.rsplit('/', 1)[-1].lower()}", name, typestore=ts)
            msg = ts.types[name](angle_min=0.5)
            writer.write(conn, 1_000 + k, bytes(ts.serialize_cdr(msg, name)))
    with pytest.raises(LogError, match="is not the sensor_msgs/msg/LaserScan the bridge reads"):
        read_log(bag)


def test_a_sqlite3_bag_naming_a_topic_in_bytes_is_a_log_error(tmp_path: Path) -> None:
    # found by benchmarks/fuzz_all.py (bag-sqlite3, input 26 356 of 100 000): sqlite keeps any
    # value in any column, and a topic name stored as a BLOB made sorting the topics a TypeError
    import sqlite3

    from bridge.logs.record import Recorder
    from drivers.samples import OdometrySample
    from drivers.scan import Scan

    bag = tmp_path / "bag"
    with Recorder(bag, storage="sqlite3") as rec:
        rec.write_odometry(OdometrySample(100.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        ranges = np.full(36, 1.5, dtype=np.float32)
        rec.write_scan(
            Scan.from_revolution(
                stamp=100.0, rpm=300.0, ranges=ranges, intensities=ranges,
                angle_min=0.0, angle_increment=0.1, range_min=0.1, range_max=3.5,
            )
        )  # fmt: skip
    (db3,) = bag.glob("*.db3")
    db = sqlite3.connect(db3)
    with db:
        db.execute("UPDATE topics SET name = CAST(name AS BLOB) WHERE name LIKE '%odom'")
    db.close()
    with pytest.raises(LogError, match="corrupt bag: a topic whose name or type is not text"):
        read_log(db3)  # the storage file alone: the topics come from its table
    with pytest.raises(LogError, match="corrupt bag: a topic whose name or type is not text"):
        read_log_bytes(db3.name, db3.read_bytes())
    # the directory: the topics come from metadata.yaml, and /odom's rows are not found
    with pytest.raises(LogError, match="has no messages"):
        read_log(bag)
