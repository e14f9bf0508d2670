"""Foxglove, live (``--foxglove [HOST:]PORT``): the bridge's data as Foxglove messages.

The official Foxglove SDK (the ``foxglove-sdk`` package, an optional extra: ``pip install
tb3-bridge[foxglove]``) runs a server of the Foxglove WebSocket protocol
(``foxglove.websocket.v1``). What it serves is converted from the feed (bridge/view/feed.py),
the same data the web page shows, with the topics and frames of the bridge's MCAP recordings
(bridge/logs/record.py), so a live session and a recording look alike in Foxglove:

==================  =======================  =====================================================
topic               schema                   from
==================  =======================  =====================================================
``/map``            foxglove.Grid (RGBA)     the process's map, sent to each new subscriber
``/scan``           foxglove.LaserScan       ``NS/scan`` (frame ``base_scan``)
``/amcl_pose``      foxglove.PoseInFrame     ``NS/pose`` (frame ``map``)
``/particlecloud``  foxglove.PosesInFrame    ``NS/particles`` (frame ``map``)
``/tf``             foxglove.FrameTransforms map → odom → base_footprint → base_scan
``/ground_truth``   foxglove.PoseInFrame     ``NS/sim/ground_truth`` (sim only)
``/status``         JSON                     ``NS/status``
==================  =======================  =====================================================

map → odom is the estimate composed with the inverse of the odometry pose at the estimate's
stamp (the nearest ``NS/odom`` sample), as nav2_amcl publishes it; odom → base_footprint is
each ``NS/odom``; base_footprint → base_scan is the lidar's mounting (``NS/status``). Robots
other than the process's own namespace get ``/NS/...`` topics and ``NS/...`` frames.
"""

from __future__ import annotations

import bisect
import json
import logging
import math
from collections import deque
from typing import Any

import numpy as np

from bridge.view.feed import Feed, Message
from bridge.view.mapimage import map_rgba
from drivers.tb3_models import MODELS

__all__ = ["FoxgloveOutput", "TOPICS"]

log = logging.getLogger(__name__)

TOPICS = {
    "map": "/map",
    "scan": "/scan",
    "pose": "/amcl_pose",
    "particles": "/particlecloud",
    "tf": "/tf",
    "truth": "/ground_truth",
    "status": "/status",
}
STATUS_SCHEMA = {"type": "object", "title": "tb3-bridge NS/status"}
ODOM_HISTORY = 200  # ~4 s of 50 Hz odometry: enough to find the sample at a pose's stamp


def _sdk() -> Any:
    try:
        import foxglove
    except ImportError as exc:
        raise RuntimeError(
            "--foxglove needs the Foxglove SDK: pip install 'tb3-bridge[foxglove]' (foxglove-sdk)"
        ) from exc
    return foxglove


def _stamp(m: Any, t: float) -> Any:
    return m.Timestamp.from_epoch_secs(t)


def _quaternion(m: Any, yaw: float) -> Any:
    return m.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _pose(m: Any, x: float, y: float, yaw: float) -> Any:
    return m.Pose(position=m.Vector3(x=x, y=y, z=0.0), orientation=_quaternion(m, yaw))


def _compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, ...]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2])


def _inverse(a: tuple[float, float, float]) -> tuple[float, float, float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return (-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2])


class _Robot:
    """The channels and the odometry history of one namespace."""

    def __init__(self, out: FoxgloveOutput, ns: str, own: bool) -> None:
        fg, ch = out.fg, out.fg.channels
        prefix = "" if own else "/" + ns
        self.frame = lambda f: f if own or f == "map" else f"{ns}/{f}"  # one map, many odoms
        ctx = out.context
        self.scan = ch.LaserScanChannel(prefix + TOPICS["scan"], context=ctx)
        self.pose = ch.PoseInFrameChannel(prefix + TOPICS["pose"], context=ctx)
        self.particles = ch.PosesInFrameChannel(prefix + TOPICS["particles"], context=ctx)
        self.tf = ch.FrameTransformsChannel(prefix + TOPICS["tf"], context=ctx)
        self.truth = ch.PoseInFrameChannel(prefix + TOPICS["truth"], context=ctx)
        self.status = fg.Channel(prefix + TOPICS["status"], schema=STATUS_SCHEMA, context=ctx)
        self.odom_stamps: deque[float] = deque(maxlen=ODOM_HISTORY)
        self.odom_poses: deque[tuple[float, float, float]] = deque(maxlen=ODOM_HISTORY)
        self.laser: tuple[float, float, float] = out.laser

    def odom_at(self, t: float) -> tuple[float, float, float] | None:
        if not self.odom_stamps:
            return None
        stamps = list(self.odom_stamps)
        k = bisect.bisect_left(stamps, t)
        best = min(
            (j for j in (k - 1, k) if 0 <= j < len(stamps)), key=lambda j: abs(stamps[j] - t)
        )
        return self.odom_poses[best]


class FoxgloveOutput:
    """A Foxglove WebSocket server fed by a :class:`Feed` (runs on the feed's loop)."""

    def __init__(
        self,
        feed: Feed,
        endpoint: tuple[str, int],
        *,
        grid: Any,
        laser: dict[str, float] | None = None,
        own_namespace: str = "tb3",
    ) -> None:
        self.fg = fg = _sdk()
        import foxglove.messages as messages

        self.m = messages
        self.grid = grid
        self.own = own_namespace
        self.laser = (laser["x"], laser["y"], laser["yaw"]) if laser else (0.0, 0.0, 0.0)
        self.errors = 0
        self.context = fg.Context()
        self.robots: dict[str, _Robot] = {}
        self.map_channel = fg.channels.GridChannel(TOPICS["map"], context=self.context)
        self._map_msg = self._grid_message() if grid is not None else None
        host, port = endpoint
        self.server = fg.start_server(
            name="tb3-bridge",
            host=host,
            port=port,
            context=self.context,
            server_listener=self._listener(),
        )
        self.port = self.server.port
        feed.listeners.append(self.on_message)

    def _listener(self) -> Any:
        output = self

        class Listener(self.fg.ServerListener):  # type: ignore[misc,name-defined]
            def on_subscribe(self, client: Any, channel: Any) -> None:  # an SDK thread
                if channel.topic == TOPICS["map"] and output._map_msg is not None:
                    output.map_channel.log(output._map_msg)  # the map is sent once, to who asks

        return Listener()

    def _grid_message(self) -> Any:
        m, g = self.m, self.grid
        h, w = np.asarray(g.data).shape
        ox, oy, oyaw = (float(v) for v in g.origin)
        u8 = m.PackedElementFieldNumericType.Uint8
        fields = [
            m.PackedElementField(name=n, offset=i, type=u8)
            for i, n in enumerate(("red", "green", "blue", "alpha"))
        ]
        return m.Grid(
            timestamp=m.Timestamp.now(),
            frame_id="map",
            pose=_pose(m, ox, oy, oyaw),
            column_count=int(w),
            cell_size=m.Vector2(x=float(g.resolution), y=float(g.resolution)),
            row_stride=int(w) * 4,
            cell_stride=4,
            fields=fields,
            data=map_rgba(g.data),
        )

    def robot(self, ns: str) -> _Robot:
        if ns not in self.robots:
            self.robots[ns] = _Robot(self, ns, own=ns == self.own)
        return self.robots[ns]

    def on_message(self, msg: Message) -> None:
        try:
            self._convert(self.robot(msg.ns), msg.topic, msg.doc)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            self.errors += 1
            log.debug("foxglove: cannot convert %s/%s: %s", msg.ns, msg.topic, exc)

    def _convert(self, r: _Robot, topic: str, d: dict[str, Any]) -> None:
        m = self.m
        if topic == "status":
            lp = (d.get("estimator") or {}).get("laser_pose")
            if isinstance(lp, list) and len(lp) == 3:
                r.laser = (float(lp[0]), float(lp[1]), float(lp[2]))
            elif d.get("model") in MODELS:
                r.laser = (MODELS[d["model"]].lidar_offset_x_m, 0.0, 0.0)
            r.status.log(d)
            return
        t = float(d["stamp"])
        ns_time = int(t * 1e9)
        if topic == "scan":
            ranges = [math.inf if v is None else float(v) for v in d["ranges"]]
            intens = [0.0 if v is None else float(v) for v in d.get("intensities") or []]
            r.scan.log(
                m.LaserScan(
                    timestamp=_stamp(m, t),
                    frame_id=r.frame(str(d.get("frame_id") or "base_scan")),
                    pose=_pose(m, 0.0, 0.0, 0.0),
                    start_angle=float(d["angle_min"]),
                    end_angle=float(d["angle_max"]),
                    ranges=ranges,
                    intensities=intens,
                ),
                log_time=ns_time,
            )
        elif topic == "pose":
            x, y, yaw = float(d["x"]), float(d["y"]), float(d["yaw"])
            r.pose.log(
                m.PoseInFrame(timestamp=_stamp(m, t), frame_id="map", pose=_pose(m, x, y, yaw)),
                log_time=ns_time,
            )
            odom = r.odom_at(t)
            if odom is not None:
                map_odom = _compose((x, y, yaw), _inverse(odom))
                self._transforms(r, t, [("map", "odom", map_odom)])
        elif topic == "particles":
            poses = [_pose(m, float(p[0]), float(p[1]), float(p[2])) for p in d["poses"]]
            r.particles.log(
                m.PosesInFrame(timestamp=_stamp(m, t), frame_id="map", poses=poses),
                log_time=ns_time,
            )
        elif topic == "odom":
            pose = (float(d["x"]), float(d["y"]), float(d["yaw"]))
            r.odom_stamps.append(t)
            r.odom_poses.append(pose)
            self._transforms(
                r, t, [("odom", "base_footprint", pose), ("base_footprint", "base_scan", r.laser)]
            )
        elif topic == "truth":
            x, y, yaw = float(d["x"]), float(d["y"]), float(d["yaw"])
            r.truth.log(
                m.PoseInFrame(timestamp=_stamp(m, t), frame_id="map", pose=_pose(m, x, y, yaw)),
                log_time=ns_time,
            )

    def _transforms(self, r: _Robot, t: float, links: list[tuple[str, str, Any]]) -> None:
        m = self.m
        transforms = []
        for parent, child, (x, y, yaw) in links:
            transforms.append(
                m.FrameTransform(
                    timestamp=_stamp(m, t),
                    parent_frame_id=r.frame(parent),
                    child_frame_id=r.frame(child),
                    translation=m.Vector3(x=x, y=y, z=0.0),
                    rotation=_quaternion(m, yaw),
                )
            )
        r.tf.log(m.FrameTransforms(transforms=transforms), log_time=int(t * 1e9))

    def close(self) -> None:
        self.server.stop()


def layout_json() -> str:
    """The Foxglove layout of docs/foxglove-layout.json: a 3D panel with every topic above (and
    the recordings' ``/scan``/``/amcl_pose``), top-down on the map frame, beside the status.
    Regenerate with ``python -m bridge.view.foxglove > docs/foxglove-layout.json``."""
    import foxglove.layouts as fl

    topics: dict[str, Any] = {
        TOPICS["map"]: fl.BaseRendererGridTopicSettings(
            visible=True, color_mode="rgba-fields", draw_behind=True
        ),
        TOPICS["scan"]: fl.BaseRendererLaserScanTopicSettings(
            visible=True, point_size=4, color_mode="flat", flat_color="#dc2626"
        ),
        TOPICS["particles"]: fl.BaseRendererPosesTopicSettings(
            visible=True, type="arrow", arrow_scale=(0.12, 0.02, 0.02)
        ),
        TOPICS["pose"]: fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color="#2563eb", show_covariance=True
        ),
        TOPICS["truth"]: fl.BaseRendererPoseTopicSettings(
            visible=True, type="arrow", color="#16a34a"
        ),
    }
    three_d = fl.ThreeDeePanel(
        title="tb3-bridge: map, scan, particles, pose",
        config=fl.ThreeDeeConfig(
            follow_tf="map",
            fixed_frame="map",
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(perspective=False, distance=12.0, phi=0.0),
            topics=topics,
        ),
    )
    panel = json.loads(three_d.to_json())
    # the file format Foxglove exports and imports (Layouts → Import from file): panel configs by
    # "Type!id", and the split between them; the 3D panel's config is the SDK's own
    return (
        json.dumps(
            {
                "configById": {
                    "3D!tb3bridge": panel["config"],
                    "RawMessages!tb3status": {"topicPath": TOPICS["status"]},
                },
                "globalVariables": {},
                "userNodes": {},
                "playbackConfig": {"speed": 1},
                "layout": {
                    "first": "3D!tb3bridge",
                    "second": "RawMessages!tb3status",
                    "direction": "row",
                    "splitPercentage": 72,
                },
            },
            indent=2,
        )
        + "\n"
    )


if __name__ == "__main__":
    print(layout_json(), end="")
