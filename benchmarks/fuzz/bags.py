"""Small valid bags to corrupt: rosbag2 (MCAP, sqlite3) written by the bridge's own Recorder,
and a ROS 1 bag written with rosbags; plus the first bytes of the ACES ROS 1 bag in data/.

A rosbag2 input is ``metadata.yaml`` + a split line + the storage file, so that a mutation can
hit either; an input without the split line is a storage file under the sample's metadata.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np

from bridge.logs.record import Recorder
from drivers.samples import OdometrySample
from drivers.scan import Scan
from fuzz.mutate import Sample

__all__ = ["SPLIT", "make_bag"]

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
