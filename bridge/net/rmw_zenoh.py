"""``--ros2 rmw_zenoh``: publish as an rmw_zenoh node would (docs/protocols/zenoh-ros2.md §2.2;
a bare §N below is a section of that page).

What a ROS 2 machine running ``rmw_zenoh_cpp`` needs to see our topics:

- data keys ``<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<type hash>`` carrying the same CDR bytes
  as DDS (:func:`topic_key`);
- on every put a 33-byte attachment: int64 sequence number (LE, from 1), int64 source timestamp
  (ns since epoch, LE), one byte 16, the 16-byte publisher GID (:class:`Attachment`); rmw_zenoh
  subscribers drop samples without it;
- liveliness tokens for the graph (``ros2 node list``, ``ros2 topic list``): one ``NN`` token for
  the node and one ``MP``/``MS`` token per publisher/subscription (:func:`node_token`,
  :func:`entity_token`), with ``/`` mangled to ``%`` and the QoS chunk of :func:`qos_to_keyexpr`;
- type hashes: RIHS01 (Jazzy and later, computed by rosbags) or the literal
  ``TypeHashNotSupported`` for Humble (``--ros2-distro humble``; corroborated, UNCONFIRMED §2.2).

Topics use the TurtleBot3 names of bridge/net/ros2.py :data:`~bridge.net.ros2.TOPICS` under the ROS
namespace of ``--ros2-namespace`` (root by default, so ``ros2 topic echo /amcl_pose`` works).
"""

from __future__ import annotations

import hashlib
import itertools
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from bridge.net.ros2 import (
    CMD_VEL,
    INITIALPOSE,
    TWIST,
    TWIST_STAMPED,
    Deliver,
    Qos,
    Ros2Output,
    Ros2Topic,
    declare_cdr_publisher,
    decode_initialpose,
    decode_twist,
    decode_twist_stamped,
    typestore,
)

__all__ = [
    "ATTACHMENT_SIZE",
    "HASH_NOT_SUPPORTED",
    "Attachment",
    "RmwZenohOutput",
    "dds_type_name",
    "entity_token",
    "fully_qualified",
    "make_gid",
    "mangle",
    "node_token",
    "qos_to_keyexpr",
    "topic_key",
    "type_hash",
]

HASH_NOT_SUPPORTED = "TypeHashNotSupported"
ATTACHMENT_SIZE = 33
_GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB")  # seq, source timestamp ns, GID length (attachment_helpers.cpp)
_LIVELINESS_ROOT = "@ros2_lv"

# rmw_zenoh's QoS defaults, written as empty fields in the token (qos.cpp)
_DEFAULT_DEPTH = 42
# ros2/rmw types.h enum values
_RELIABLE, _BEST_EFFORT = 1, 2
_TRANSIENT_LOCAL, _VOLATILE = 1, 2


def dds_type_name(typename: str) -> str:
    """``geometry_msgs/msg/Twist`` → ``geometry_msgs::msg::dds_::Twist_``."""
    pkg, kind, name = typename.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(typename: str, distro: str = "jazzy") -> str:
    """``RIHS01_<sha256>`` as rosidl computes it (Jazzy+), or ``TypeHashNotSupported`` (Humble)."""
    if distro == "humble":
        return HASH_NOT_SUPPORTED
    return str(typestore().hash_rihs01(typename))


def fully_qualified(namespace: str, topic: str) -> str:
    """ROS namespace + relative topic → ``/ns/topic`` (``/topic`` at the root)."""
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


def mangle(name: str) -> str:
    """Liveliness chunks cannot contain ``/``: rmw_zenoh writes ``%``; empty → ``%``."""
    return name.replace("/", "%") if name else "%"


def topic_key(domain_id: int, fq_topic: str, typename: str, hash_: str) -> str:
    """The data key expression (liveliness_utils.cpp ``TopicInfo``)."""
    return f"{domain_id}/{fq_topic.strip('/')}/{dds_type_name(typename)}/{hash_}"


def qos_to_keyexpr(qos: Qos) -> str:
    """``R:D:H,depth:deadline:lifespan:liveliness``; fields equal to rmw_zenoh's defaults empty."""
    rel = "" if qos.reliable else str(_BEST_EFFORT)
    dur = str(_TRANSIENT_LOCAL) if qos.transient_local else ""
    depth = "" if qos.depth == _DEFAULT_DEPTH else str(qos.depth)
    # history KEEP_LAST (default → empty); deadline, lifespan infinite; liveliness AUTOMATIC
    return f"{rel}:{dur}:,{depth}:,:,:,,"


def node_token(
    domain_id: int, zid: str, node_id: int, enclave: str, namespace: str, node_name: str
) -> str:
    """``@ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>``."""
    return f"{_LIVELINESS_ROOT}/{domain_id}/{zid}/{node_id}/{node_id}/NN/{mangle(enclave)}/{mangle(namespace)}/{node_name}"


def entity_token(
    kind: str,
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    enclave: str,
    namespace: str,
    node_name: str,
    fq_topic: str,
    typename: str,
    hash_: str,
    qos: Qos,
) -> str:
    """Publisher (``MP``) or subscription (``MS``) token (liveliness_utils.cpp ``Entity``)."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"entity kind must be MP or MS, not {kind!r}")
    return (
        f"{_LIVELINESS_ROOT}/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
        f"{node_name}/{mangle(fq_topic)}/{dds_type_name(typename)}/{hash_}/{qos_to_keyexpr(qos)}"
    )


def make_gid(token_key: str) -> bytes:
    """A stable 16-byte GID for an entity. rmw_zenoh hashes the token key with XXH3-128; any
    stable 16 bytes appear acceptable for topics (§2.2, UNCONFIRMED), so a BLAKE2b digest of the
    same key is used (no extra dependency)."""
    return hashlib.blake2b(token_key.encode(), digest_size=_GID_SIZE).digest()


@dataclass(frozen=True, slots=True)
class Attachment:
    """The 33 bytes rmw_zenoh expects on every sample (attachment_helpers.cpp)."""

    sequence_number: int
    source_timestamp_ns: int
    gid: bytes

    def __post_init__(self) -> None:
        if len(self.gid) != _GID_SIZE:
            raise ValueError(f"a GID has {_GID_SIZE} bytes, not {len(self.gid)}")

    def __repr__(self) -> str:
        return f"Attachment(seq={self.sequence_number}, ts_ns={self.source_timestamp_ns}, gid={self.gid.hex()})"

    def encode(self) -> bytes:
        return (
            _ATTACHMENT.pack(self.sequence_number, self.source_timestamp_ns, _GID_SIZE) + self.gid
        )

    @classmethod
    def decode(cls, data: bytes) -> Attachment:
        if len(data) != ATTACHMENT_SIZE:
            raise ValueError(
                f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, not {len(data)}"
            )
        seq, ts, n = _ATTACHMENT.unpack_from(data)
        if n != _GID_SIZE:
            raise ValueError(f"attachment GID length byte is {n}, not {_GID_SIZE}")
        return cls(seq, ts, bytes(data[_ATTACHMENT.size :]))


class _RmwPublisher:
    """One topic: a Zenoh publisher on the rmw key, its MP token, and the attachment sequence."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        token: str,
        topic: Ros2Topic,
        clock_ns: Callable[[], int],
    ) -> None:
        # rmw_publisher_data.cpp: TRANSIENT_LOCAL → cache of `depth` + publisher detection
        self._pub: Any = declare_cdr_publisher(session, key, topic)
        self._token = session.liveliness().declare_token(token)
        self._gid = make_gid(token)
        self._seq = itertools.count(1)
        self._clock_ns = clock_ns

    def put(self, payload: bytes, stamp: float) -> None:
        att = Attachment(next(self._seq), self._clock_ns(), self._gid)
        self._pub.put(payload, attachment=att.encode())

    def undeclare(self) -> None:
        self._pub.undeclare()
        self._token.undeclare()


class _Undeclare:
    """Subscriber + its MS token, undeclared together."""

    def __init__(self, *entities: Any) -> None:
        self._entities = entities

    def undeclare(self) -> None:
        for e in self._entities:
            e.undeclare()


class RmwZenohOutput(Ros2Output):
    """A Zenoh-native ROS 2 node named ``node_name`` in ``namespace`` on ``domain_id``."""

    def __init__(
        self,
        session: zenoh.Session,
        deliver: Deliver,
        *,
        domain_id: int = 0,
        namespace: str = "",
        node_name: str = "tb3_bridge",
        distro: str = "jazzy",
        enclave: str = "",
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.domain_id = domain_id
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.node_name = node_name
        self.distro = distro
        self.enclave = enclave
        self.zid = str(session.zid())
        self._clock_ns = clock_ns
        self._entity_ids = itertools.count(1)  # 0 is the node itself
        self.node_token_key = node_token(domain_id, self.zid, 0, enclave, self.namespace, node_name)
        self._node_token = session.liveliness().declare_token(self.node_token_key)
        super().__init__(session, deliver)

    def key(self, topic: Ros2Topic, typename: str | None = None) -> str:
        typename = typename or topic.typename
        return topic_key(self.domain_id, self.fq(topic), typename, type_hash(typename, self.distro))

    def fq(self, topic: Ros2Topic) -> str:
        return fully_qualified(self.namespace, topic.name)

    def token(self, kind: str, topic: Ros2Topic, typename: str | None = None) -> str:
        typename = typename or topic.typename
        return entity_token(
            kind,
            self.domain_id,
            self.zid,
            0,
            next(self._entity_ids),
            self.enclave,
            self.namespace,
            self.node_name,
            self.fq(topic),
            typename,
            type_hash(typename, self.distro),
            topic.qos,
        )

    def _declare_publisher(self, topic: Ros2Topic) -> _RmwPublisher:
        return _RmwPublisher(
            self._session, self.key(topic), self.token("MP", topic), topic, self._clock_ns
        )

    def _declare_subscribers(self) -> list[Any]:
        # cmd_vel is a Twist on Humble and a TwistStamped on Jazzy (turtlebot3 param files, §4);
        # take either, whatever the hash, and decode by the type chunk of the key
        cmd_type = TWIST if self.distro == "humble" else TWIST_STAMPED
        cmd_key = f"{self.domain_id}/{self.fq(CMD_VEL).strip('/')}/*/*"
        init_key = f"{self.domain_id}/{self.fq(INITIALPOSE).strip('/')}/{dds_type_name(INITIALPOSE.typename)}/*"
        stamped = dds_type_name(TWIST_STAMPED)

        def on_cmd_vel(sample: zenoh.Sample) -> None:
            decoder = (
                decode_twist_stamped if f"/{stamped}/" in str(sample.key_expr) else decode_twist
            )
            self._deliver("ros2_cmd_vel", decoder, sample.payload, str(sample.key_expr))

        def on_initialpose(sample: zenoh.Sample) -> None:
            self._deliver(
                "ros2_initialpose", decode_initialpose, sample.payload, str(sample.key_expr)
            )

        s = self._session
        liveliness = s.liveliness()
        return [
            _Undeclare(
                s.declare_subscriber(cmd_key, on_cmd_vel),
                liveliness.declare_token(self.token("MS", CMD_VEL, cmd_type)),
            ),
            _Undeclare(
                s.declare_subscriber(init_key, on_initialpose),
                liveliness.declare_token(self.token("MS", INITIALPOSE)),
            ),
        ]

    def close(self) -> None:
        super().close()
        self._node_token.undeclare()
