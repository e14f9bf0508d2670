"""``tb3-bridge record OUT``: record a running bridge from anywhere on the network, over Zenoh.

Subscribes to ``NS/scan``, ``NS/odom`` and ``NS/pose`` (their JSON payloads, README.md) and
``NS/status`` (for the model, hence the lidar mounting on ``/tf_static``), and writes them with :class:`bridge.logs.record.Recorder` as ROS 2 messages into a new rosbag2 (MCAP),
until Ctrl-C or ``--duration`` (flags: bridge/cli.py, the namespace and Zenoh ones only). The JSON scan carries ranges to 0.1 mm, so a replay of this
recording is close to, not identical with, the bridge's own poses; for an exact record use
``tb3-bridge sim|run --record OUT`` in the bridge process itself (docs/offline.md).
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from bridge.config import BridgeConfig
from bridge.logs.record import Recorder, RecorderError
from bridge.net.zenoh_io import Keys, ZenohSetupError, close_session, open_session
from drivers.samples import OdometrySample
from drivers.scan import Scan
from drivers.tb3_models import model_by_name

__all__ = ["ZenohRecording", "main"]


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


class ZenohRecording:
    """Zenoh samples → Recorder; callbacks run on Zenoh's threads (the Recorder is thread-safe).
    A payload that does not decode is counted in ``errors`` and skipped."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.errors = 0
        self.model: str | None = None

    def on_status(self, sample: Any) -> None:
        """The first status naming the model gives the lidar mounting (base_footprint → base_scan)."""

        def write(d: dict[str, Any]) -> None:
            if self.model is None and isinstance(d.get("model"), str):
                offset = model_by_name(d["model"]).lidar_offset_x_m
                self.model = d["model"]
                stamp = float(d.get("stamp", time.time()))
                self.recorder.write_static_transform(
                    self.recorder.base_frame, self.recorder.scan_frame, (offset, 0.0, 0.0), stamp
                )

        self._guard(write, sample)

    def _guard(self, fn: Any, sample: Any) -> None:
        try:
            fn(json.loads(sample.payload.to_bytes()))
        except (ValueError, KeyError, TypeError, AttributeError):
            self.errors += 1

    def on_scan(self, sample: Any) -> None:
        def write(d: dict[str, Any]) -> None:
            fields = {
                **d,
                "header": {"stamp": float(d["stamp"]), "frame_id": d.get("frame_id", "base_scan")},
                "ranges": [_num(v) for v in d["ranges"]],
                "intensities": [_num(v) for v in d.get("intensities") or []],
            }
            self.recorder.write_scan(Scan.from_laserscan_fields(fields))

        self._guard(write, sample)

    def on_odom(self, sample: Any) -> None:
        def write(d: dict[str, Any]) -> None:
            values = (d["stamp"], d["x"], d["y"], d["yaw"], d.get("v", 0.0), d.get("w", 0.0))
            self.recorder.write_odometry(OdometrySample(*(float(v) for v in values)))

        self._guard(write, sample)

    def on_pose(self, sample: Any) -> None:
        def write(d: dict[str, Any]) -> None:
            cov = np.asarray([_num(v) for v in d["covariance"]], dtype=np.float64).reshape(6, 6)
            pose = np.array([d["x"], d["y"], d["yaw"]], dtype=np.float64)
            self.recorder.write_pose_values(
                float(d["stamp"]), pose, cov[np.ix_([0, 1, 5], [0, 1, 5])]
            )

        self._guard(write, sample)


def main(args: argparse.Namespace, config: BridgeConfig) -> int:
    try:
        recorder = Recorder(args.out)
    except RecorderError as exc:
        print(f"tb3-bridge record: error: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    keys, rec = Keys(config.namespace), ZenohRecording(recorder)
    try:
        session = open_session(config.zenoh)
    except ZenohSetupError as exc:
        recorder.close()
        print(f"tb3-bridge record: error: {exc}", file=sys.stderr)
        return 1
    try:
        subs = [
            session.declare_subscriber(keys.scan, rec.on_scan),
            session.declare_subscriber(keys.odom, rec.on_odom),
            session.declare_subscriber(keys.pose, rec.on_pose),
            session.declare_subscriber(keys.status, rec.on_status),
        ]
        print(
            f"tb3-bridge record: {keys.namespace}/scan, /odom, /pose → {args.out} (Ctrl-C to stop)"
        )
        deadline = math.inf if args.duration is None else time.monotonic() + args.duration
        while not stop.is_set() and time.monotonic() < deadline:
            stop.wait(min(0.2, max(0.0, deadline - time.monotonic())))
        for s in subs:
            s.undeclare()
    finally:
        close_session(session)
        recorder.close()
        signal.signal(signal.SIGINT, previous)
    counts = ", ".join(f"{n} {k}" for k, n in recorder.counts.items() if n)
    print(f"tb3-bridge record: wrote {args.out} ({counts or 'nothing'}; {rec.errors} bad payloads)")
    return 0
