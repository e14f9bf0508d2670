"""Every Zenoh inbound payload: the JSON keys (bridge/net/payloads.py) and the ROS 2 CDR
inputs (bridge/net/ros2.py). Each decoder returns a validated value or raises PayloadError.

Checks: whatever is accepted is what the robot may act on, so it must be sane: a CmdVel is
finite and within the sanity bounds; an initial pose is finite, on a plausible map, its yaw
wrapped, its covariance 36 finite numbers with non-negative variances.
"""

from __future__ import annotations

import json
import math
import random
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from bridge.net import payloads, ros2
from bridge.net.payloads import CmdVel, InitialPoseCommand, PayloadError
from fuzz.mutate import Field, Sample
from fuzz.runner import Harness, Target, Violation, plain_build

__all__ = ["TARGETS"]

_CDR_HEADERS = (b"\x00\x01\x00\x00", b"\x00\x00\x00\x00")  # little- and big-endian plain CDR


def check_cmd_vel(value: object) -> None:
    if not isinstance(value, CmdVel):
        raise Violation(f"decoded to {type(value).__name__}, not CmdVel")
    if not (math.isfinite(value.linear) and math.isfinite(value.angular)):
        raise Violation(f"accepted a non-finite {value}")
    if abs(value.linear) > payloads.MAX_ABS_LINEAR_M_S:
        raise Violation(f"accepted {value}: beyond the linear bound")
    if abs(value.angular) > payloads.MAX_ABS_ANGULAR_RAD_S:
        raise Violation(f"accepted {value}: beyond the angular bound")


def check_initialpose(value: object) -> None:
    if not isinstance(value, InitialPoseCommand):
        raise Violation(f"decoded to {type(value).__name__}, not InitialPoseCommand")
    if value.global_localization:
        return
    if not all(math.isfinite(v) for v in (value.x, value.y, value.yaw)):
        raise Violation(f"accepted a non-finite {value}")
    if max(abs(value.x), abs(value.y)) > payloads.MAX_ABS_POSITION_M:
        raise Violation(f"accepted {value}: off any map")
    if not -math.pi < value.yaw <= math.pi:
        raise Violation(f"accepted an unwrapped yaw {value.yaw}")
    cov = value.covariance
    if cov is not None:
        if len(cov) != 36 or not all(math.isfinite(c) for c in cov):
            raise Violation(f"accepted a covariance of {len(cov)} values, some not finite")
        if min(cov[0], cov[7], cov[35]) < 0:
            raise Violation("accepted a negative variance")


class DecoderHarness:
    """One decoder and the check of what it accepts."""

    def __init__(self, decode: Callable[[bytes], Any], check: Callable[[object], None]) -> None:
        self.decode = decode
        self.check = check
        self.accepted = 0

    def run(self, data: bytes) -> None:
        self.check(self.decode(data))
        self.accepted += 1

    def counted(self) -> dict[str, int]:
        return {"(accepted)": self.accepted}


def _json_samples(docs: list[Any]) -> list[Sample]:
    out = []
    for doc in docs:
        for text in (json.dumps(doc), json.dumps(doc, indent=2)):
            out.append(Sample(text.encode(), sync=b"{", text=True))
    return out


_CMD_VEL_DOCS: list[Any] = [
    {"linear": 0.1, "angular": -0.5},
    {"linear": 0, "angular": 0},
    {"angular": 2.84, "linear": -0.22, "frame": "base_link"},
    {"linear": 9.99, "angular": 49.9},
]
_INITIALPOSE_DOCS: list[Any] = [
    {"x": 1.5, "y": -0.5, "yaw": 3.1},
    {"x": 0, "y": 0, "yaw": 0, "covariance": [0.25 if i in (0, 7, 35) else 0.0 for i in range(36)]},
    {"global": True},
    {"x": -2.0, "y": 9999.0, "yaw": -3.14159, "covariance": None},
]


def _cdr_repair(data: bytes, rng: random.Random) -> bytes:
    """Put back a plain-CDR encapsulation header, so that the body reaches the deserializer."""
    return rng.choice(_CDR_HEADERS) + data[4:]


def _cdr_sample(wire: bytes, *fields: Field) -> Sample:
    return Sample(wire, sync=wire[:4], fields=fields, repair=_cdr_repair)


def _twist_samples() -> list[Sample]:
    out = []
    for v, w in ((0.1, -0.5), (0.0, 0.0), (-0.22, 2.84), (9.0, 40.0)):
        out.append(_cdr_sample(ros2.encode_twist(v, w)))
        msg = ros2.typestore().deserialize_cdr(ros2.encode_twist(v, w), ros2.TWIST)
        out.append(
            _cdr_sample(bytes(ros2.typestore().serialize_cdr(msg, ros2.TWIST, little_endian=False)))
        )
    return out


def _twist_stamped_samples() -> list[Sample]:
    ts = ros2.typestore()
    types = ts.types
    out = []
    for v, w, frame in ((0.1, -0.5, ""), (0.2, 1.0, "base_link"), (-0.1, 0.0, "x" * 40)):
        twist = ts.deserialize_cdr(ros2.encode_twist(v, w), ros2.TWIST)
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=1_700_000_000, nanosec=5), frame_id=frame
        )
        msg = types[ros2.TWIST_STAMPED](header=header, twist=twist)
        for little in (True, False):
            wire = bytes(ts.serialize_cdr(msg, ros2.TWIST_STAMPED, little_endian=little))
            # the frame_id string's length field follows the stamp (4 + 8 bytes in)
            out.append(_cdr_sample(wire, Field(12, 4, "little" if little else "big")))
    return out


def _initialpose_samples() -> list[Sample]:
    out = []
    cov = [0.25 if i in (0, 7, 35) else 0.0 for i in range(36)]
    for x, y, yaw, frame in (
        (1.0, 2.0, 0.5, "map"),
        (0.0, 0.0, -3.0, ""),
        (-5.0, 7.5, 3.1, "map" * 9),
    ):
        wire = ros2.encode_pose_with_covariance_stamped(1_700_000_000.25, x, y, yaw, cov, frame)
        out.append(_cdr_sample(wire, Field(12, 4)))
    return out


def _builder(
    decode: Callable[[bytes], Any],
    check: Callable[[object], None],
    samples: Callable[[], list[Sample]],
) -> Callable[[Path], tuple[Harness, Sequence[Sample]]]:
    return plain_build(lambda: DecoderHarness(decode, check), samples)


_ERRORS = (PayloadError,)
TARGETS = (
    Target(
        "json-cmd_vel",
        "structured",
        _ERRORS,
        _builder(payloads.parse_cmd_vel, check_cmd_vel, lambda: _json_samples(_CMD_VEL_DOCS)),
    ),
    Target(
        "json-initialpose",
        "structured",
        _ERRORS,
        _builder(
            payloads.parse_initialpose, check_initialpose, lambda: _json_samples(_INITIALPOSE_DOCS)
        ),
        max_size=10_000,
    ),
    Target(
        "cdr-twist",
        "structured",
        _ERRORS,
        _builder(ros2.decode_twist, check_cmd_vel, _twist_samples),
    ),
    Target(
        "cdr-twist_stamped",
        "structured",
        _ERRORS,
        _builder(ros2.decode_twist_stamped, check_cmd_vel, _twist_stamped_samples),
    ),
    Target(
        "cdr-initialpose",
        "structured",
        _ERRORS,
        _builder(ros2.decode_initialpose, check_initialpose, _initialpose_samples),
    ),
)
