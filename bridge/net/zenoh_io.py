"""Zenoh I/O: the one session of the process, the keys and JSON payloads documented in the README.

- :func:`open_session` builds the Zenoh config from :class:`~bridge.config.ZenohSettings` (peer mode
  unless told otherwise; ``--zenoh-config`` passed through, flags on top).
- :class:`ZenohIO` declares every publisher at start-up, the bridge's liveliness token, and the
  ``cmd_vel``/``initialpose`` subscriptions. Zenoh runs its callbacks on its own threads; they only
  hand the raw bytes to the asyncio loop (``call_soon_threadsafe``), where they are decoded,
  validated, counted and passed to the service's handlers.
- ``NS/pose`` is an advanced publisher with a one-sample cache, so late joiners get the last pose
  (docs/protocols/zenoh-ros2.md §1.6): advanced subscribers with ``detect_late_publishers``, or a
  plain ``get("NS/pose/@adv/**")``. A bare §N in this module is a section of that page.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from zenoh import ext

from bridge.config import Ros2Settings, ZenohSettings, validate_namespace
from bridge.net import payloads
from bridge.net.payloads import CmdVel, InboundCounters, InitialPoseCommand, PayloadError, ScanLike
from bridge.net.rmw_zenoh import RmwZenohOutput
from bridge.net.ros2 import BridgeOutput, Deliver, GridLike, Ros2Output
from tb3_common.zenoh_shared import GROUND_TRUTH_SUFFIX
from tb3_common.zenoh_shared import zenoh_config as shared_zenoh_config

__all__ = [
    "Keys",
    "ZenohIO",
    "ZenohSetupError",
    "close_session",
    "loopback_config",
    "open_session",
    "zenoh_config",
]

log = logging.getLogger(__name__)

# Inbound messages decoded per source and second, and the burst allowed above that: far more
# than any teleop (10-50 Hz) or RViz sends; a flood beyond it is counted as rate_limited.
INBOUND_RATE_HZ = 1000.0
INBOUND_BURST = 200.0


class ZenohSetupError(RuntimeError):
    """The Zenoh session cannot be opened (bad config file, port in use, no router reachable)."""


def zenoh_config(settings: ZenohSettings) -> zenoh.Config:
    """The Zenoh config: ``settings.config_file`` if given (else Zenoh's defaults), flags on top."""
    try:
        return shared_zenoh_config(
            settings.config_file,
            mode=settings.mode,
            listen=settings.listen,
            connect=settings.connect,
            multicast_scouting=settings.multicast_scouting,
        )
    except (zenoh.ZError, OSError, ValueError) as exc:
        raise ZenohSetupError(f"cannot read Zenoh config {settings.config_file}: {exc}") from exc


def loopback_config(listen: Sequence[str] = (), connect: Sequence[str] = ()) -> zenoh.Config:
    """An isolated peer for tests and examples: given endpoints only, multicast and gossip off."""
    doc = {
        "mode": "peer",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return zenoh.Config.from_json5(json.dumps(doc))


def open_session(config: ZenohSettings | zenoh.Config) -> zenoh.Session:
    """Open the process's Zenoh session (close it with :func:`close_session` or ``with``)."""
    cfg = zenoh_config(config) if isinstance(config, ZenohSettings) else config
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise ZenohSetupError(f"cannot open the Zenoh session: {exc}") from exc
    return session


def close_session(session: zenoh.Session) -> None:
    if not session.is_closed():
        session.close()


@dataclass(frozen=True, slots=True)
class Keys:
    """The Zenoh keys (README, "Keys") under the namespace ``NS``."""

    namespace: str = "tb3"

    def __post_init__(self) -> None:
        validate_namespace(self.namespace)

    def _k(self, suffix: str) -> str:
        return f"{self.namespace}/{suffix}"

    @property
    def pose(self) -> str:
        return self._k("pose")

    @property
    def odom(self) -> str:
        return self._k("odom")

    @property
    def scan(self) -> str:
        return self._k("scan")

    @property
    def particles(self) -> str:
        return self._k("particles")

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def cmd_vel(self) -> str:
        return self._k("cmd_vel")

    @property
    def initialpose(self) -> str:
        return self._k("initialpose")

    @property
    def ground_truth(self) -> str:
        return self._k(GROUND_TRUTH_SUFFIX)

    @property
    def alive(self) -> str:
        """Liveliness token of the bridge: present while it runs."""
        return self._k("alive/bridge")


CmdVelHandler = Callable[[CmdVel], None]
InitialPoseHandler = Callable[[InitialPoseCommand], None]


class ZenohIO:
    """Publishers and subscriptions of one bridge on an open session.

    Publish methods may be called from any thread (Zenoh puts are thread-safe). Handlers for
    inbound commands run on ``loop``; a handler that raises ``ValueError`` counts as a rejection.
    """

    def __init__(
        self,
        session: zenoh.Session,
        namespace: str = "tb3",
        *,
        loop: asyncio.AbstractEventLoop,
        on_cmd_vel: CmdVelHandler | None = None,
        on_initialpose: InitialPoseHandler | None = None,
        ros2: Ros2Settings | None = None,
    ) -> None:
        self.session = session
        self.keys = Keys(namespace)
        self.counters = InboundCounters()
        self._loop = loop
        self._on_cmd_vel = on_cmd_vel
        self._on_initialpose = on_initialpose
        self._pose_seq = itertools.count(1)
        self._closed = False
        self._mailbox: dict[str, tuple[Callable[[Any], None], Any]] = {}
        self._mailbox_lock = threading.Lock()
        self._tokens: dict[str, tuple[float, float]] = {}  # source → (tokens, last refill)
        json_enc = zenoh.Encoding.APPLICATION_JSON
        k = self.keys
        self._pose_pub: Any = ext.declare_advanced_publisher(
            session,
            k.pose,
            encoding=json_enc,
            express=True,
            cache=ext.CacheConfig(max_samples=1),
            # sequence numbers instead of timestamps, so no `timestamping` needed (§1.6)
            sample_miss_detection=ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=0.5),
            publisher_detection=True,
        )
        self._pubs: dict[str, Any] = {
            name: session.declare_publisher(getattr(k, name), encoding=json_enc, express=True)
            for name in ("odom", "scan", "particles", "status")
        }
        self._ground_truth_pub: Any = None  # declared by the first publish_ground_truth (sim only)
        self._token = session.liveliness().declare_token(k.alive)
        self._subs = [
            session.declare_subscriber(k.cmd_vel, self._handoff("cmd_vel", payloads.parse_cmd_vel)),
            session.declare_subscriber(
                k.initialpose, self._handoff("initialpose", payloads.parse_initialpose)
            ),
        ]
        self.ros2: Ros2Output | None = _make_ros2_output(session, namespace, ros2, self._deliver)

    # -- inbound: Zenoh thread → loop -------------------------------------------------------

    def _handoff(
        self, source: str, decoder: Callable[[bytes], Any]
    ) -> Callable[[zenoh.Sample], None]:
        def callback(sample: zenoh.Sample) -> None:
            self._deliver(source, decoder, sample.payload, str(sample.key_expr))

        return callback

    def _deliver(
        self,
        source: str,
        decoder: Callable[[bytes], Any],
        payload: bytes | zenoh.ZBytes,
        key_expr: str | None = None,
    ) -> None:
        """Runs on a Zenoh thread; the one gate of every inbound message.

        A put on a wildcard key expression (``*/cmd_vel``, ``**``, ``tb3_$*/cmd_vel``) reaches
        every subscriber it intersects, with the wildcard as its ``key_expr``: it is refused
        (``wildcard``), so one put can never drive several robots (docs/fleet.md). An
        oversized payload is refused before it is copied; the rest are decoded and
        validated here (pure functions), so every message is counted by what became of it.
        A valid command waits in a one-slot mailbox per source for the loop: a flood costs the
        loop one wake-up per turn, never a growing queue, and a command replaced before the
        loop read it counts as ``superseded`` (a newer velocity or pose makes it moot)."""
        if self._closed:
            return
        try:
            if key_expr is not None and "*" in key_expr:
                raise PayloadError(
                    "wildcard", f"a put on {key_expr!r} is not addressed to one robot"
                )
            if len(payload) > payloads.MAX_INBOUND_BYTES:
                raise PayloadError(
                    "too_large", f"{len(payload)} bytes exceed {payloads.MAX_INBOUND_BYTES}"
                )
            if not self._budget(source):
                raise PayloadError(
                    "rate_limited", f"more than {INBOUND_RATE_HZ:.0f} {source} messages a second"
                )
            value = decoder(payload if isinstance(payload, bytes) else payload.to_bytes())
            handler = self._on_cmd_vel if isinstance(value, CmdVel) else self._on_initialpose
            if handler is None:  # e.g. --cmd-vel off: motion input is refused, not ignored
                raise PayloadError("disabled", f"{source} is not accepted by this bridge")
        except PayloadError as exc:
            self.counters.reject(source, exc)
            log.debug("rejected %s: %s", source, exc)
            return
        with self._mailbox_lock:
            waiting = source in self._mailbox
            self._mailbox[source] = (handler, value)
        if waiting:  # the loop has not read the previous one: it takes this one instead
            self.counters.supersede(source)
            return
        with contextlib.suppress(RuntimeError):  # loop closed: we are shutting down
            self._loop.call_soon_threadsafe(self._drain, source)

    def _budget(self, source: str) -> bool:
        """A token bucket per source (INBOUND_RATE_HZ, INBOUND_BURST): a flood beyond it is
        counted without being decoded, so it cannot take the bridge's CPU."""
        now = time.monotonic()
        with self._mailbox_lock:
            tokens, last = self._tokens.get(source, (INBOUND_BURST, now))
            tokens = min(INBOUND_BURST, tokens + (now - last) * INBOUND_RATE_HZ)
            allowed = tokens >= 1.0
            self._tokens[source] = (tokens - 1.0 if allowed else tokens, now)
        return allowed

    def _drain(self, source: str) -> None:
        """On the loop: hand the newest valid command of ``source`` to the service."""
        with self._mailbox_lock:
            item = self._mailbox.pop(source, None)
        if item is None or self._closed:
            return
        handler, value = item
        try:
            handler(value)
        except ValueError as exc:  # the handler refused it (e.g. the wheels are not ready)
            self.counters.reject(source, PayloadError("refused", str(exc)))
            return
        self.counters.accept(source)

    # -- outbound -------------------------------------------------------------------------------

    def publish_pose(
        self,
        stamp: float,
        x: float,
        y: float,
        yaw: float,
        covariance: Sequence[float],
        quality: payloads.PoseQuality | None = None,
    ) -> int:
        """``NS/pose`` (and ``amcl_pose`` with --ros2); returns the pose's ``seq``."""
        seq = next(self._pose_seq)
        self._pose_pub.put(payloads.encode_pose(stamp, x, y, yaw, covariance, seq, quality=quality))
        if self.ros2 is not None:
            self.ros2.publish_pose(stamp, x, y, yaw, covariance)
        return seq

    def publish_odom(
        self, stamp: float, x: float, y: float, yaw: float, v: float, w: float
    ) -> None:
        self._pubs["odom"].put(payloads.encode_odom(stamp, x, y, yaw, v, w))
        if self.ros2 is not None:
            self.ros2.publish_odom(stamp, x, y, yaw, v, w)

    def publish_scan(self, scan: ScanLike) -> None:
        self._pubs["scan"].put(payloads.encode_scan(scan))
        if self.ros2 is not None:
            self.ros2.publish_scan(scan)

    def publish_particles(self, stamp: float, particles: np.ndarray, weights: np.ndarray) -> None:
        self._pubs["particles"].put(payloads.encode_particles(stamp, particles, weights))
        if self.ros2 is not None:
            self.ros2.publish_particles(stamp, payloads.thin_particles(particles, weights)[0])

    def publish_status(self, doc: dict[str, Any]) -> None:
        self._pubs["status"].put(payloads.encode_status(doc))

    def publish_map(self, grid: GridLike, stamp: float | None = None) -> None:
        """The map for ROS 2 users (latched ``map``); plain clients read the map file itself."""
        if self.ros2 is not None:
            self.ros2.publish_map(grid, time.time() if stamp is None else stamp)

    def publish_ground_truth(self, stamp: float, x: float, y: float, yaw: float) -> None:
        if self._ground_truth_pub is None:
            self._ground_truth_pub = self.session.declare_publisher(
                self.keys.ground_truth, encoding=zenoh.Encoding.APPLICATION_JSON, express=True
            )
        self._ground_truth_pub.put(payloads.encode_ground_truth(stamp, x, y, yaw))

    def status(self) -> dict[str, Any]:
        """Inbound counters, for ``NS/status``."""
        return {
            "inbound": self.counters.as_dict(),
            "ros2": type(self.ros2).__name__ if self.ros2 else None,
        }

    # -- lifecycle ------------------------------------------------------------------------------

    def close(self) -> None:
        """Undeclare everything, subscribers first (the session itself belongs to the caller)."""
        if self._closed:
            return
        self._closed = True
        if self.session.is_closed():
            return
        for sub in self._subs:
            sub.undeclare()
        if self.ros2 is not None:
            self.ros2.close()
        for pub in (self._pose_pub, *self._pubs.values(), self._ground_truth_pub):
            if pub is not None:
                pub.undeclare()
        self._token.undeclare()

    def __enter__(self) -> ZenohIO:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _make_ros2_output(
    session: zenoh.Session,
    namespace: str,
    settings: Ros2Settings | None,
    deliver: Deliver,
) -> Ros2Output | None:
    if settings is None or settings.mode == "off":
        return None
    if settings.mode == "bridge":
        return BridgeOutput(session, namespace, deliver)
    return RmwZenohOutput(
        session,
        deliver,
        domain_id=settings.domain_id,
        namespace=settings.namespace,
        node_name=settings.node_name,
        distro=settings.distro,
    )
