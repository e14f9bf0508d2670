"""The bag readers' fuzz targets: small valid bags to corrupt, and the harness that reads them.

Samples: rosbag2 (MCAP, sqlite3) written by the bridge's own Recorder, a ROS 1 bag written with
rosbags, and the first bytes of the ACES ROS 1 bag in data/. A rosbag2 input is
``metadata.yaml`` + a split line + the storage file, so that a mutation can hit either, and is
read as a rosbag2 directory; an input without the split line is a storage file alone
(``.mcap`` / ``.db3``, which read_log takes as it takes the directory).

Every input is read in memory (:func:`bridge.logs.readers.read_log_bytes`): rosbags' own
readers parse it exactly as from disk, without the temporary files. Three steps rosbags takes
for every bag are functions of a bag's text parts alone, and are memoized while the harness runs
(:func:`memoize_text_parsers`): parsing the message definitions, registering the types they
define (Python code generated and executed) and loading the metadata YAML. Most mutations leave
those texts as they were, and a text met before gives the same result again; a text a mutation
changed is new and goes through in full, as does every byte of the storage file. Together with
the reader's own reuse of compiled deserializers (bridge/logs/readers.py) this takes an input
from 40-60 ms of CPU to a few.
"""

from __future__ import annotations

import copy
import functools
import math
import shutil
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from bridge.logs.readers import RobotLog, read_log_bytes
from bridge.logs.record import Recorder
from drivers.samples import OdometrySample
from drivers.scan import Scan
from fuzz.mutate import Sample
from fuzz.runner import Violation

__all__ = ["SPLIT", "BagHarness", "build_bag", "check_log", "make_bag", "memoize_text_parsers"]

SPLIT = b"\n#--fuzz: storage file follows--\n"
_REPO = Path(__file__).resolve().parents[2]
_T0 = 1_700_000_000.0
_BEAMS = 90  # a quarter of an LDS scan keeps each input small and each read quick
_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _scan(k: int) -> Scan:
    ranges = np.array([1.0 + 0.01 * ((i + k) % 50) for i in range(_BEAMS)], dtype=np.float32)
    return Scan.from_revolution(
        stamp=_T0 + 0.2 * k,
        rpm=300.0,
        ranges=ranges,
        intensities=np.full(_BEAMS, 100.0, dtype=np.float32),
        angle_min=0.0,
        angle_increment=2 * math.pi / 360,
        range_min=0.12,
        range_max=3.5,
    )


def _record(path: Path, storage: str) -> None:
    with Recorder(path, storage=storage, laser_pose=(-0.032, 0.0, 0.0)) as rec:
        for k in range(3):
            rec.write_odometry(OdometrySample(_T0 + 0.2 * k - 0.01, 0.01 * k, 0.0, 0.0, 0.05, 0.0))
            rec.write_scan(_scan(k))
            rec.write_scan_odometry(_T0 + 0.2 * k + 0.1, (0.01 * k, 0.0, 0.0))


def _ros1_bag(path: Path) -> None:
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    t = ts.types
    with Writer(path) as writer:
        scans = writer.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        odom = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for k in range(3):
            stamp = t["builtin_interfaces/msg/Time"](sec=int(_T0) + k, nanosec=1000 * k)
            header = t["std_msgs/msg/Header"](seq=k, stamp=stamp, frame_id="laser")
            scan = t["sensor_msgs/msg/LaserScan"](
                header=header,
                angle_min=-1.5,
                angle_max=1.5,
                angle_increment=3.0 / (_BEAMS - 1),
                time_increment=0.0,
                scan_time=0.2,
                range_min=0.1,
                range_max=8.0,
                ranges=np.full(_BEAMS, 2.0, dtype=np.float32),
                intensities=np.zeros(0, dtype=np.float32),
            )
            pose = t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=0.0),
                orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            )
            zero = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
            msg = t["nav_msgs/msg/Odometry"](
                header=header,
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](linear=zero, angular=zero),
                    covariance=np.zeros(36),
                ),
            )
            ns = int((_T0 + k) * 1e9)
            writer.write(scans, ns, bytes(ts.serialize_ros1(scan, "sensor_msgs/msg/LaserScan")))
            writer.write(odom, ns + 1, bytes(ts.serialize_ros1(msg, "nav_msgs/msg/Odometry")))


def make_bag(kind: str, workdir: Path) -> tuple[dict[str, bytes], list[Sample]]:
    """The files of one valid bag of ``kind`` (bag-ros1, bag-mcap, bag-sqlite3) and samples."""
    where = workdir / f"sample-{kind}"
    shutil.rmtree(where, ignore_errors=True)
    where.mkdir(parents=True)
    if kind == "bag-ros1":
        _ros1_bag(where / "log.bag")
        data = (where / "log.bag").read_bytes()
        samples = [Sample(data, sync=b"#ROSBAG V2.0\n")]
        aces = _REPO / "data" / "logs" / "aces" / "aces.orig.bag"
        if aces.exists():
            with aces.open("rb") as f:
                samples.append(Sample(f.read(16_384), sync=b"#ROSBAG V2.0\n"))
        return {"log.bag": data}, samples
    bag = where / "bag"
    _record(bag, "mcap" if kind == "bag-mcap" else "sqlite3")
    files = {p.name: p.read_bytes() for p in bag.iterdir()}
    meta = files["metadata.yaml"]
    storage = next(data for name, data in files.items() if name != "metadata.yaml")
    sync = _MCAP_MAGIC if kind == "bag-mcap" else b"SQLite format 3\x00"
    samples = [Sample(storage, sync=sync), Sample(meta + SPLIT + storage, sync=sync)]
    return files, samples


def check_log(log: RobotLog) -> None:
    """What read_log promises of a log it returns: scans in time order, (K, 3) odometry."""
    stamps = np.array([s.stamp for s in log.scans])
    if not len(stamps) or np.any(np.diff(stamps) < 0):
        raise Violation(f"{len(stamps)} scans, not in time order")
    if log.odom_poses.ndim != 2 or log.odom_poses.shape[1] != 3:
        raise Violation(f"odometry of shape {log.odom_poses.shape}")


_MEMO_SIZE = 256  # texts kept per parser: bounded, so memory stays flat however many mutate
_STORES_KEPT = 16  # registered type sets kept (each holds its generated classes)


def memoize_text_parsers() -> None:
    """Make rosbags remember the message definitions it parsed, the types it registered and the
    metadata YAML it loaded, by their text (module doc). Idempotent; for this process only (the
    fuzzer's): results are shared, which the readers allow (they read them, never change them)."""
    import rosbags.highlevel.anyreader as anyreader
    import rosbags.rosbag2.reader as rosbag2_reader
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.store import Typestore

    if getattr(anyreader.get_types_from_msg, "memoized", False):
        return
    for name in ("get_types_from_msg", "get_types_from_idl"):
        parse = functools.lru_cache(maxsize=_MEMO_SIZE)(getattr(anyreader, name))
        parse.memoized = True  # type: ignore[attr-defined]
        setattr(anyreader, name, parse)
    rosbag2_reader.YAML = _MemoYAML  # type: ignore[misc]
    register = Typestore.register
    registered: OrderedDict[str, Typestore] = OrderedDict()  # the most recent _STORES_KEPT
    fresh = set(get_typestore(Stores.EMPTY).fielddefs)  # what AnyReader's new store holds

    def register_once(self: Typestore, typs: Any) -> None:
        if set(self.fielddefs) != fresh:  # only a new store (AnyReader's) is memoized
            register(self, typs)
            return
        key = repr(sorted(typs.items()))
        done = registered.get(key)
        if done is None:
            register(self, typs)
            registered[key] = self
            while len(registered) > _STORES_KEPT:
                registered.popitem(last=False)
            return
        registered.move_to_end(key)
        self.fielddefs.update(done.fielddefs)
        self.types.update(done.types)

    Typestore.register = register_once  # type: ignore[method-assign]


class _MemoYAML:
    """ruamel's ``YAML(typ="safe").load`` with the parsed documents remembered by their text
    (a deep copy handed out each time: the reader may keep parts of it)."""

    def __init__(self, typ: str = "safe") -> None:
        self.typ = typ

    def load(self, text: str) -> Any:
        return copy.deepcopy(_load_yaml(self.typ, text))


@functools.lru_cache(maxsize=_MEMO_SIZE)
def _load_yaml(typ: str, text: str) -> Any:
    from ruamel.yaml import YAML

    return YAML(typ=typ).load(text)


class BagHarness:
    """``read_log_bytes`` of one fuzzed bag (module doc): a ROS 1 bag; a rosbag2 directory
    (metadata + storage file) or its storage file alone."""

    def __init__(self, storage: str | None) -> None:
        self.storage = storage  # the rosbag2 storage file's name (.mcap, .db3); None: ROS 1

    def run(self, data: bytes) -> None:
        if self.storage is None:
            log = read_log_bytes("log.bag", data)
        else:
            meta, sep, store = data.partition(SPLIT)
            if sep:
                log = read_log_bytes("bag", {"metadata.yaml": meta, self.storage: store})
            else:
                log = read_log_bytes(self.storage, data)
        check_log(log)

    def counted(self) -> dict[str, int]:
        return {}


def build_bag(kind: str, workdir: Path) -> tuple[BagHarness, list[Sample]]:
    """The harness and samples of ``kind`` (bag-ros1, bag-mcap, bag-sqlite3)."""
    memoize_text_parsers()
    files, samples = make_bag(kind, workdir)
    if kind == "bag-ros1":
        return BagHarness(None), samples
    # the storage file's name as the metadata lists it (its suffix picks the storage reader)
    return BagHarness(next(name for name in files if name != "metadata.yaml")), samples
