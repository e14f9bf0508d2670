"""Reading recorded robot logs: rosbag2 (sqlite3, MCAP), ROS 1 bags and CARMEN logs.

Everything becomes one :class:`RobotLog`: the laser scans in time order, the odometry as
arrays, and the laser's mounting pose when the log says it (``/tf_static``). Bags are read
with the ``rosbags`` package (no ROS installation); topics are found by message type unless
named. CARMEN logs (``.log``, ``.clf``, optionally gzipped) carry FLASER and ODOM lines
(docs/estimator-models.md §5.1); their FLASER lines also give a (corrected) laser pose per scan.
"""

from __future__ import annotations

import gzip
import io
import math
import threading
import zlib
from collections import OrderedDict
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from bridge.logs.memory import MemoryPath

__all__ = [
    "ODOM_UPDATE_TOPIC",
    "SCAN_DESKEW_TOPIC",
    "SCAN_ODOM_TOPIC",
    "LogError",
    "LogScan",
    "RobotLog",
    "read_log",
    "read_log_bytes",
]

SCAN_TYPE = "sensor_msgs/msg/LaserScan"
ODOM_TYPE = "nav_msgs/msg/Odometry"
TF_TYPE = "tf2_msgs/msg/TFMessage"
# Recordings made by the bridge (bridge/logs/record.py) also carry, for every scan, the odometry
# pose the estimator used for it (stamped at the scan's mid time) on this topic (+ namespace)
SCAN_ODOM_TOPIC = "scan_odom"
# ... and the estimator's odometry-only updates (while the lidar was down); both are logged at
# the time the estimator took them, which orders them against each other
ODOM_UPDATE_TOPIC = "odom_update"
# ... and, for every scan it deskewed, what deskewing took: std_msgs/Float64MultiArray
# [scan mid time s, v m/s, w rad/s, first beam (-1: LaserScan order)] (docs/bridge.md)
SCAN_DESKEW_TOPIC = "scan_deskew"
DESKEW_TYPE = "std_msgs/msg/Float64MultiArray"


class LogError(Exception):
    """The log cannot be used (unreadable, or missing what localization needs)."""


@dataclass(frozen=True, slots=True)
class LogScan:
    stamp: float  # epoch (or log) seconds of the scan
    ranges: np.ndarray  # (B,) float32 metres
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    frame_id: str = "laser"
    time_increment: float = 0.0  # s between beams (LaserScan), 0 when the log does not say

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(len(self.ranges))

    @property
    def stamp_end(self) -> float:
        """Time of the last beam, as drivers.scan.Scan computes it from the same fields."""
        return self.stamp + max(len(self.ranges) - 1, 0) * self.time_increment

    @property
    def mid_stamp(self) -> float:
        """The middle of the revolution: the time the bridge's estimator gives a scan."""
        return 0.5 * (self.stamp + self.stamp_end)


@dataclass
class RobotLog:
    scans: list[LogScan]
    odom_stamps: np.ndarray  # (K,)
    odom_poses: np.ndarray  # (K, 3) x, y, yaw in the odom frame
    laser_pose: tuple[float, float, float] | None = None  # base -> laser, when known
    scan_poses: np.ndarray | None = None  # (N, 3) per-scan laser poses (CARMEN corrected logs)
    source: str = ""
    topics: dict[str, str] = field(default_factory=dict)
    # the bridge's own per-scan odometry (SCAN_ODOM_TOPIC), (S,) stamps and (S, 3) poses, and
    # its odometry-only updates (ODOM_UPDATE_TOPIC), (U,) and (U, 3); *_order: the log times
    scan_odom_stamps: np.ndarray | None = None
    scan_odom_poses: np.ndarray | None = None
    scan_odom_order: np.ndarray | None = None
    odom_update_stamps: np.ndarray | None = None
    odom_update_poses: np.ndarray | None = None
    odom_update_order: np.ndarray | None = None
    scan_deskew: np.ndarray | None = None  # (D, 4) SCAN_DESKEW_TOPIC rows, by mid time

    @property
    def duration(self) -> float:
        if not self.scans:
            return 0.0
        return self.scans[-1].stamp - self.scans[0].stamp


def _yaw(q: object) -> float:
    x, y, z, w = (float(getattr(q, k)) for k in ("x", "y", "z", "w"))
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def _stamp(header: object) -> float:
    st = header.stamp  # type: ignore[attr-defined]
    return float(st.sec) + float(st.nanosec) / 1e9  # exactly as drivers.scan reads a ROS Time


def read_log(
    path: str | Path, scan_topic: str | None = None, odom_topic: str | None = None
) -> RobotLog:
    """Read a bag (ROS 1 ``.bag``, rosbag2 directory / ``.mcap`` / ``.db3``) or a CARMEN log."""
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such log")
    if _is_carmen(p.name):
        return _read_carmen(p)
    return _read_bag(p, scan_topic, odom_topic)


def read_log_bytes(
    name: str,
    data: bytes | Mapping[str, bytes],
    scan_topic: str | None = None,
    odom_topic: str | None = None,
) -> RobotLog:
    """:func:`read_log` of a log held in memory, with no temporary file: one file's ``data``
    named ``name`` (its suffix picks the reader, as a path's does: ``.bag``, ``.mcap``,
    ``.db3``, CARMEN ``.log[.gz]``), or a rosbag2 directory ``name`` given as ``{file name:
    bytes}`` (``metadata.yaml`` and the storage files it lists). Same results, same LogErrors."""
    if isinstance(data, Mapping):
        return _read_bag(MemoryPath(data, root=name), scan_topic, odom_topic)
    if _is_carmen(name):
        return _read_carmen_bytes(name, data)
    return _read_bag(MemoryPath({name: data}, root="memory") / name, scan_topic, odom_topic)


def _is_carmen(name: str) -> bool:
    return name.lower().endswith((".log", ".clf", ".log.gz", ".clf.gz"))


# -- bags ------------------------------------------------------------------------------------
def _pick(connections: Iterable[object], msgtype: str, topic: str | None, what: str) -> str:
    conns = list(connections)
    if topic is not None:
        for c in conns:
            if c.topic == topic:  # type: ignore[attr-defined]
                if c.msgtype != msgtype:  # type: ignore[attr-defined]
                    raise LogError(f"topic {topic} is {c.msgtype}, not {msgtype}")  # type: ignore[attr-defined]
                return topic
        raise LogError(f"no topic {topic} in the log (it has {sorted({c.topic for c in conns})})")  # type: ignore[attr-defined]
    found = sorted({c.topic for c in conns if c.msgtype == msgtype})  # type: ignore[attr-defined]
    if not found:
        raise LogError(f"no {what} topic ({msgtype}) in the log")
    if len(found) > 1:
        # the plain /scan, /odom (or NS/scan, NS/odom) over others, e.g. the bridge's scan_odom
        preferred = [t for t in found if t.rsplit("/", 1)[-1] in ("scan", "odom")]
        if preferred:
            return preferred[0]
        raise LogError(f"several {what} topics {found}: choose one with --{what}-topic")
    return found[0]


def _open_reader(p: Path | MemoryPath):  # type: ignore[no-untyped-def]
    from rosbags.highlevel import AnyReader

    try:
        reader = AnyReader([p])
        reader.open()
    except Exception as exc:  # rosbags raises several unrelated types for a bad file
        raise LogError(f"{p}: cannot read as a ROS bag: {exc}") from exc
    # sqlite stores any value in any column: a damaged bag can name a topic or a type in bytes
    odd = [
        c
        for c in reader.connections
        if not (isinstance(c.topic, str) and isinstance(c.msgtype, str))
    ]
    if odd:
        reader.close()
        raise LogError(
            f"{p}: corrupt bag: a topic whose name or type is not text ({odd[0].topic!r})"
        )
    reader.typestore = _typestore_like(reader.typestore)
    return reader


# rosbags builds a typestore for every bag it opens and generates (compiles) a deserializer for
# each message type the first time it meets it: some 100 ms per bag. A typestore is a function
# of its type definitions alone, so a bag whose definitions are those of a bag read before
# reuses that typestore and its compiled deserializers (what the fuzzer's thousands of reads of
# variations of one bag need; a definition never seen gets its own, compiled afresh).
_TYPESTORES: OrderedDict[str, Any] = OrderedDict()
_TYPESTORES_KEPT = 8
_TYPESTORES_LOCK = threading.Lock()


def _typestore_like(typestore: Any) -> Any:
    key = repr(sorted(typestore.fielddefs.items()))
    with _TYPESTORES_LOCK:
        kept = _TYPESTORES.get(key)
        if kept is not None:
            _TYPESTORES.move_to_end(key)
            return kept
        _TYPESTORES[key] = typestore
        while len(_TYPESTORES) > _TYPESTORES_KEPT:
            _TYPESTORES.popitem(last=False)
        return typestore


def _messages(reader: Any, p: object, connections: list[Any]) -> Iterator[tuple[Any, int, bytes]]:
    """``reader.messages``, with a corrupt file's errors (rosbags and sqlite raise several
    unrelated types while iterating, found by benchmarks/fuzz_all.py) as LogError."""
    it = reader.messages(connections=connections)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:
            raise LogError(f"{p}: corrupt bag: {exc}") from exc
        yield item


def _bridge_topic(connections: Iterable[object], name: str, odom_t: str) -> str | None:
    """The bridge's own Odometry topic ``name`` (any namespace), if the log has it."""
    for c in connections:
        topic = c.topic  # type: ignore[attr-defined]
        if c.msgtype == ODOM_TYPE and topic.rsplit("/", 1)[-1] == name and topic != odom_t:  # type: ignore[attr-defined]
            return str(topic)
    return None


def _laser_scan(msg: Any) -> LogScan:
    return LogScan(
        _stamp(msg.header),
        np.asarray(msg.ranges, dtype=np.float32),
        float(msg.angle_min),
        float(msg.angle_increment),
        float(msg.range_min),
        float(msg.range_max),
        str(msg.header.frame_id),
        float(msg.time_increment),
    )


def _odometry(msg: Any, log_time_ns: int) -> tuple[float, float, float, float, float]:
    """(stamp, x, y, yaw, log time s) of an Odometry message."""
    pose = msg.pose.pose
    return (
        _stamp(msg.header),
        pose.position.x,
        pose.position.y,
        _yaw(pose.orientation),
        log_time_ns * 1e-9,
    )


@dataclass
class _Found:
    """What a bag's messages gave, by kind."""

    scans: list[LogScan] = field(default_factory=list)
    odom: dict[str, list[tuple[float, float, float, float, float]]] = field(default_factory=dict)
    static: list[tuple[str, float, float, float]] = field(default_factory=list)  # frame, x, y, yaw
    deskew: list[tuple[float, ...]] = field(default_factory=list)

    def take(
        self,
        msg: Any,
        conn: Any,
        t_ns: int,
        scan_t: str,
        odom_topics: dict[str, str],
        deskew_t: set[str],
    ) -> None:
        if conn.topic == scan_t:
            self.scans.append(_laser_scan(msg))
        elif conn.topic in odom_topics:
            self.odom.setdefault(odom_topics[conn.topic], []).append(_odometry(msg, t_ns))
        elif conn.topic in deskew_t and len(msg.data) == 4:
            self.deskew.append(tuple(float(v) for v in msg.data))
        elif conn.msgtype == TF_TYPE:
            self.static += [
                (tf.child_frame_id, tf.transform.translation.x, tf.transform.translation.y,
                 _yaw(tf.transform.rotation))
                for tf in msg.transforms
            ]  # fmt: skip


def _read_bag(p: Path | MemoryPath, scan_topic: str | None, odom_topic: str | None) -> RobotLog:
    reader = _open_reader(p)
    found = _Found()
    try:
        scan_t = _pick(reader.connections, SCAN_TYPE, scan_topic, "scan")
        odom_t = _pick(reader.connections, ODOM_TYPE, odom_topic, "odom")
        extra = {
            name: _bridge_topic(reader.connections, name, odom_t)
            for name in (SCAN_ODOM_TOPIC, ODOM_UPDATE_TOPIC)
        }
        odom_topics = {odom_t: "odom", **{t: n for n, t in extra.items() if t is not None}}
        deskew_t = {
            c.topic
            for c in reader.connections
            if c.msgtype == DESKEW_TYPE and c.topic.rsplit("/", 1)[-1] == SCAN_DESKEW_TOPIC
        }
        wanted = [
            c
            for c in reader.connections
            if c.topic in (scan_t, "/tf_static") or c.topic in odom_topics or c.topic in deskew_t
        ]
        for conn, t_ns, raw in _messages(reader, p, wanted):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise LogError(f"{p}: corrupt message on {conn.topic}: {exc}") from exc
            try:  # a bag may define a type under the standard name with other fields
                found.take(msg, conn, t_ns, scan_t, odom_topics, deskew_t)
            except (AttributeError, TypeError, ValueError) as exc:
                raise LogError(
                    f"{p}: a message on {conn.topic} is not the {conn.msgtype} the bridge reads "
                    f"(the bag defines the type otherwise): {exc}"
                ) from exc
    finally:
        reader.close()
    scans, odom, static, deskew = found.scans, found.odom, found.static, found.deskew
    if not scans:
        raise LogError(f"{p}: topic {scan_t} has no messages")
    if not odom.get("odom"):
        raise LogError(f"{p}: topic {odom_t} has no messages")
    scans.sort(key=lambda s: s.stamp)
    laser_pose = next(
        ((x, y, yaw) for child, x, y, yaw in static if child == scans[0].frame_id), None
    )
    o = np.asarray(sorted(odom["odom"]), dtype=np.float64)
    log = RobotLog(
        scans,
        o[:, 0],
        o[:, 1:4],
        laser_pose,
        source=str(p),
        topics={"scan": scan_t, "odom": odom_t},
    )
    for name in (SCAN_ODOM_TOPIC, ODOM_UPDATE_TOPIC):
        if odom.get(name):
            a = np.asarray(sorted(odom[name]), dtype=np.float64)
            setattr(log, f"{name}_stamps", a[:, 0])
            setattr(log, f"{name}_poses", a[:, 1:4])
            setattr(log, f"{name}_order", a[:, 4])
            log.topics[name] = str(extra[name])
    if deskew:
        log.scan_deskew = np.asarray(sorted(deskew), dtype=np.float64)
    return log


# -- CARMEN ----------------------------------------------------------------------------------
def _read_carmen(p: Path) -> RobotLog:
    opener = gzip.open if p.name.lower().endswith(".gz") else open
    try:
        with opener(p, "rt", encoding="ascii", errors="replace") as fh:  # type: ignore[operator]
            return _carmen_lines(fh, str(p))
    except (OSError, EOFError, zlib.error) as exc:  # a truncated or corrupt .gz too
        raise LogError(f"{p}: cannot read CARMEN log: {exc}") from exc


def _read_carmen_bytes(name: str, data: bytes) -> RobotLog:
    raw: IO[bytes] | gzip.GzipFile = io.BytesIO(data)
    if name.lower().endswith(".gz"):
        raw = gzip.GzipFile(fileobj=raw, mode="rb")
    try:
        with io.TextIOWrapper(raw, encoding="ascii", errors="replace") as fh:
            return _carmen_lines(fh, name)
    except (OSError, EOFError, zlib.error) as exc:
        raise LogError(f"{name}: cannot read CARMEN log: {exc}") from exc


def _carmen_lines(fh: Iterable[str], source: str) -> RobotLog:
    """The FLASER and ODOM lines of an open CARMEN log; malformed lines are skipped and counted."""
    scans: list[LogScan] = []
    scan_poses: list[tuple[float, float, float]] = []
    odom: list[tuple[float, float, float, float]] = []
    bad = 0
    for line in fh:
        f = line.split()
        if not f or f[0].startswith("#"):
            continue
        try:
            if f[0] == "FLASER":
                n = int(f[1])
                ranges = np.asarray([float(v) for v in f[2 : 2 + n]], dtype=np.float32)
                x, y, th = (float(v) for v in f[2 + n : 5 + n])
                stamp = float(f[8 + n])
                if n < 1 or not math.isfinite(stamp):
                    raise ValueError(f"FLASER with {n} beams at time {stamp}")
                # FLASER has no field of view: 180° over n beams, from −90°
                # (docs/estimator-models.md §5.1)
                inc = math.pi / n
                scans.append(LogScan(stamp, ranges, -math.pi / 2, inc, 0.0, float(np.max(ranges))))
                scan_poses.append((x, y, th))
            elif f[0] == "ODOM":
                odom.append((float(f[7]), float(f[1]), float(f[2]), float(f[3])))
        except (ValueError, IndexError):
            bad += 1
    if not scans:
        raise LogError(
            f"{source}: no FLASER lines (CARMEN log expected)"
            + (f"; {bad} malformed lines" if bad else "")
        )
    order = sorted(range(len(scans)), key=lambda i: scans[i].stamp)  # in time order, as bags
    scans, scan_poses = [scans[i] for i in order], [scan_poses[i] for i in order]
    o = np.asarray(sorted(odom), dtype=np.float64) if odom else np.zeros((0, 4))
    return RobotLog(
        scans,
        o[:, 0],
        o[:, 1:4],
        laser_pose=(0.0, 0.0, 0.0),
        scan_poses=np.asarray(scan_poses, dtype=np.float64),
        source=source,
        topics={"scan": "FLASER", "odom": "ODOM"},
    )
