"""JSON payloads of the Zenoh keys (README, "Keys"), sans-I/O.

Outbound: ``encode_*`` build the UTF-8 JSON bytes of each key's payload. Non-finite floats are not
valid JSON, so they go out as ``null`` (documented in README.md, "Zenoh keys and payloads").

Inbound (``NS/cmd_vel``, ``NS/initialpose``): ``parse_*`` turn untrusted bytes into a validated
:class:`CmdVel` / :class:`InitialPoseCommand` or raise :class:`PayloadError` carrying a short
``reason`` (``too_large``, ``not_json``, ``not_object``, ``missing_field``, ``wrong_type``,
``non_finite``, ``out_of_range``...). :class:`InboundCounters` counts both outcomes per source so
that ``NS/status`` can show them. Nothing here raises anything else on bad input.
"""

from __future__ import annotations

import json
import math
import threading
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import orjson

from tb3_common.angles import wrap_angle
from tb3_common.zenoh_shared import encode_ground_truth

__all__ = [
    "MAX_ABS_ANGULAR_RAD_S",
    "MAX_ABS_LINEAR_M_S",
    "MAX_ABS_POSITION_M",
    "MAX_INBOUND_BYTES",
    "CmdVel",
    "InboundCounters",
    "InitialPoseCommand",
    "PayloadError",
    "PoseQuality",
    "ScanLike",
    "encode_ground_truth",
    "encode_odom",
    "encode_particles",
    "encode_pose",
    "encode_scan",
    "encode_status",
    "normalize_angle",
    "parse_cmd_vel",
    "parse_initialpose",
    "validate_cmd_vel",
    "validate_initialpose",
]

# Sanity bounds for inbound commands. Values between a model's limit (burger 0.22 m/s, 2.84 rad/s)
# and these are clamped by the velocity deadman (drivers/velocity.py); beyond them the sender is
# broken (wrong units, garbage), so the command is rejected rather than run at full speed.
MAX_ABS_LINEAR_M_S = 10.0
MAX_ABS_ANGULAR_RAD_S = 50.0
# An initial pose farther than this from the map origin is garbage, not a pose on any TB3 map.
MAX_ABS_POSITION_M = 10_000.0
# A cmd_vel is ~40 bytes and an initialpose with covariance ~1 kB; refuse to parse anything huge.
MAX_INBOUND_BYTES = 8192
# Published particle sets are thinned to this many (the payload stays ~20 kB at a few Hz).
MAX_PUBLISHED_PARTICLES = 500


class PayloadError(ValueError):
    """An inbound payload was rejected; ``reason`` is the counter it is filed under."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class CmdVel:
    """A velocity command: forward m/s, counter-clockwise rad/s (REP-103), finite and sane."""

    linear: float
    angular: float


@dataclass(frozen=True, slots=True)
class InitialPoseCommand:
    """Either a pose guess (x m, y m, yaw rad, 6x6 covariance or None) or global localization."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    covariance: tuple[float, ...] | None = None  # 36 floats, ROS row-major, or None (default)
    global_localization: bool = False


class InboundCounters:
    """What became of every inbound message, per source (``cmd_vel``, ``initialpose``,
    ``ros2_cmd_vel``...): accepted, rejected by reason, or superseded by a newer one before it
    was read (latest-value hand-off, bridge/net/zenoh_io.py). Safe to update from any thread."""

    def __init__(self) -> None:
        self.accepted: Counter[str] = Counter()
        self.rejected: Counter[tuple[str, str]] = Counter()
        self.superseded: Counter[str] = Counter()
        self.last_error: dict[str, str] = {}
        self._lock = threading.Lock()

    def accept(self, source: str) -> None:
        with self._lock:
            self.accepted[source] += 1

    def reject(self, source: str, error: PayloadError) -> None:
        with self._lock:
            self.rejected[(source, error.reason)] += 1
            self.last_error[source] = str(error)

    def supersede(self, source: str) -> None:
        with self._lock:
            self.superseded[source] += 1

    def rejected_total(self, source: str | None = None) -> int:
        with self._lock:
            return sum(
                n for (src, _), n in self.rejected.items() if source is None or src == source
            )

    def as_dict(self) -> dict[str, Any]:
        with self._lock:
            sources = sorted(
                {*self.accepted, *self.superseded, *(src for src, _ in self.rejected)}
            )
            return {
                src: {
                    "accepted": self.accepted[src],
                    "rejected": {
                        reason: n for (s, reason), n in sorted(self.rejected.items()) if s == src
                    },
                    "superseded": self.superseded[src],
                    "last_error": self.last_error.get(src),
                }
                for src in sources
            }


class ScanLike(Protocol):
    """What encoders need from a scan (drivers/scan.py ``Scan`` has it); read-only."""

    @property
    def stamp(self) -> float: ...
    @property
    def angle_min(self) -> float: ...
    @property
    def angle_increment(self) -> float: ...
    @property
    def time_increment(self) -> float: ...
    @property
    def scan_time(self) -> float: ...
    @property
    def range_min(self) -> float: ...
    @property
    def range_max(self) -> float: ...
    @property
    def ranges(self) -> np.ndarray: ...
    @property
    def intensities(self) -> np.ndarray: ...
    @property
    def frame_id(self) -> str: ...


# ---------------------------------------------------------------------------------------------
# outbound


def normalize_angle(a: float) -> float:
    """Wrap to (-π, π] (the wire's convention)."""
    return -wrap_angle(-a)


def _dumps(doc: Mapping[str, Any]) -> bytes:
    # orjson (README, "Libraries"): compact UTF-8 JSON with the shortest round-trip form of
    # every float, as json.dumps writes them; float64 numpy arrays go out without a tolist,
    # their NaN and infinities as null
    return orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY)


def _num(v: float, digits: int | None = None) -> float | None:
    """A JSON-safe float: ``None`` for NaN/inf (JSON has no such numbers)."""
    f = float(v)
    if not math.isfinite(f):
        return None
    return round(f, digits) if digits is not None else f


def _num_list(values: Any, digits: int | None = None) -> np.ndarray:
    """A flat float64 array for :func:`_dumps` (rounded to ``digits``; NaN and inf go out as null)."""
    arr = np.ascontiguousarray(values, dtype=np.float64).ravel()
    if digits is not None:
        arr = np.round(arr, digits)
    return arr


def encode_pose(
    stamp: float,
    x: float,
    y: float,
    yaw: float,
    covariance: Sequence[float],
    seq: int,
    frame_id: str = "map",
    quality: PoseQuality | None = None,
) -> bytes:
    """``NS/pose``: the estimate at the time of the scan it was computed from; with
    ``quality`` also ``fit``, ``w_ratio`` and ``lost`` (docs/estimator.md, "Knowing when it
    is lost"; NaN as null)."""
    cov = _num_list(covariance)
    if len(cov) != 36:
        raise ValueError(f"covariance must have 36 entries, got {len(cov)}")
    doc: dict[str, Any] = {
        "stamp": _num(stamp),
        "frame_id": frame_id,
        "x": _num(x),
        "y": _num(y),
        "yaw": _num(normalize_angle(yaw)),
        "covariance": cov,
        "seq": int(seq),
    }
    if quality is not None:
        doc |= {
            "fit": _num(quality.fit, 3),
            "w_ratio": _num(quality.w_ratio, 4),
            "lost": bool(quality.lost),
        }
    return _dumps(doc)


@dataclass(frozen=True, slots=True)
class PoseQuality:
    """The localization-quality fields of ``NS/pose``: share of beams the map explains at
    the estimate, w_fast / w_slow, and the lost state."""

    fit: float
    w_ratio: float
    lost: bool


def encode_odom(
    stamp: float, x: float, y: float, yaw: float, v: float, w: float, frame_id: str = "odom"
) -> bytes:
    """``NS/odom``: wheel odometry in the odom frame and the body velocity."""
    return _dumps(
        {
            "stamp": _num(stamp),
            "frame_id": frame_id,
            "x": _num(x),
            "y": _num(y),
            "yaw": _num(normalize_angle(yaw)),
            "v": _num(v),
            "w": _num(w),
        }
    )


def encode_scan(scan: ScanLike) -> bytes:
    """``NS/scan``: the LaserScan fields as JSON; ranges in m to 0.1 mm, ``null`` = no data (NaN)."""
    n = len(scan.ranges)
    return _dumps(
        {
            "stamp": _num(scan.stamp),
            "frame_id": scan.frame_id,
            "angle_min": _num(scan.angle_min),
            "angle_max": _num(scan.angle_min + (n - 1) * scan.angle_increment),
            "angle_increment": _num(scan.angle_increment),
            "time_increment": _num(scan.time_increment),
            "scan_time": _num(scan.scan_time),
            "range_min": _num(scan.range_min),
            "range_max": _num(scan.range_max),
            "ranges": _num_list(scan.ranges, 4),
            "intensities": _num_list(scan.intensities, 1),
        }
    )


def thin_particles(
    particles: np.ndarray, weights: np.ndarray, limit: int = MAX_PUBLISHED_PARTICLES
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``limit`` particles, evenly strided (deterministic), weights renormalised."""
    particles = np.asarray(particles, dtype=np.float64).reshape(-1, 3)
    weights = np.asarray(weights, dtype=np.float64).ravel()
    if len(particles) > limit:
        idx = np.linspace(0, len(particles) - 1, limit).astype(np.intp)
        particles, weights = particles[idx], weights[idx]
    total = weights.sum()
    if len(weights) and math.isfinite(total) and total > 0:
        weights = weights / total
    return particles, weights


def _rows(arr: np.ndarray, digits: int) -> np.ndarray:
    """A C-ordered float64 (N, 3) array rounded to ``digits``, written as rows by :func:`_dumps`."""
    return np.round(np.ascontiguousarray(arr, dtype=np.float64), digits)


def encode_particles(
    stamp: float, particles: np.ndarray, weights: np.ndarray, frame_id: str = "map"
) -> bytes:
    """``NS/particles``: ``poses`` = [[x, y, yaw], ...] (mm / mrad precision), ``weights`` sum to 1."""
    total = len(np.asarray(particles).reshape(-1, 3))
    poses, w = thin_particles(particles, weights)
    return _dumps(
        {
            "stamp": _num(stamp),
            "frame_id": frame_id,
            "count": total,
            "poses": _rows(poses, 3),
            "weights": _num_list(w, 6),
        }
    )


def encode_status(doc: Mapping[str, Any]) -> bytes:
    """``NS/status``: any JSON-able health document; non-finite floats become ``null``."""
    return _dumps(_json_safe(doc))


def _json_safe(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, bool | str | int) or value is None:
        return value
    if isinstance(value, float | np.floating):
        return _num(float(value))
    if isinstance(value, np.integer):
        return int(value)
    return str(value)


# ---------------------------------------------------------------------------------------------
# inbound


def _load_object(data: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    if len(data) > MAX_INBOUND_BYTES:
        raise PayloadError("too_large", f"payload of {len(data)} bytes exceeds {MAX_INBOUND_BYTES}")
    try:
        doc = json.loads(bytes(data) if not isinstance(data, str) else data)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError, bad UTF-8, int too long
        raise PayloadError("not_json", f"not JSON: {exc}") from None
    if not isinstance(doc, dict):
        raise PayloadError("not_object", f"expected a JSON object, got {type(doc).__name__}")
    return doc


def _number(
    doc: Mapping[str, Any], name: str, *, required: bool = True, default: float = 0.0
) -> float:
    if name not in doc:
        if required:
            raise PayloadError("missing_field", f"missing field {name!r}")
        return default
    value = doc[name]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PayloadError(
            "wrong_type", f"field {name!r} must be a number, not {type(value).__name__}"
        )
    try:
        f = float(value)
    except OverflowError:  # a JSON integer with hundreds of digits
        raise PayloadError("out_of_range", f"field {name!r} is out of range") from None
    if not math.isfinite(f):
        raise PayloadError("non_finite", f"field {name!r} is not finite")
    return f


def validate_cmd_vel(linear: float, angular: float) -> CmdVel:
    """Finite and within the sanity bounds, else :class:`PayloadError`."""
    if not (math.isfinite(linear) and math.isfinite(angular)):
        raise PayloadError("non_finite", "cmd_vel values must be finite")
    if abs(linear) > MAX_ABS_LINEAR_M_S or abs(angular) > MAX_ABS_ANGULAR_RAD_S:
        raise PayloadError(
            "out_of_range",
            f"cmd_vel ({linear:g} m/s, {angular:g} rad/s) beyond ±{MAX_ABS_LINEAR_M_S} m/s / ±{MAX_ABS_ANGULAR_RAD_S} rad/s",
        )
    return CmdVel(linear, angular)


def parse_cmd_vel(data: bytes | bytearray | memoryview | str) -> CmdVel:
    """``NS/cmd_vel``: ``{"linear": m/s, "angular": rad/s}``."""
    doc = _load_object(data)
    return validate_cmd_vel(_number(doc, "linear"), _number(doc, "angular"))


def validate_initialpose(
    x: float, y: float, yaw: float, covariance: Sequence[float] | None
) -> InitialPoseCommand:
    """Finite, on a plausible map, covariance 36 finite values with a non-negative x/y/yaw diagonal."""
    for name, v in (("x", x), ("y", y), ("yaw", yaw)):
        if not math.isfinite(v):
            raise PayloadError("non_finite", f"initialpose {name} is not finite")
    if abs(x) > MAX_ABS_POSITION_M or abs(y) > MAX_ABS_POSITION_M:
        raise PayloadError(
            "out_of_range", f"initialpose ({x:g}, {y:g}) is beyond ±{MAX_ABS_POSITION_M:g} m"
        )
    if abs(yaw) > 1000.0:  # radians; anything this large is a unit or encoding bug
        raise PayloadError("out_of_range", f"initialpose yaw {yaw:g} rad is implausible")
    cov: tuple[float, ...] | None = None
    if covariance is not None:
        cov = tuple(float(c) for c in covariance)
        if len(cov) != 36:
            raise PayloadError("wrong_type", f"covariance must have 36 numbers, got {len(cov)}")
        if not all(math.isfinite(c) for c in cov):
            raise PayloadError("non_finite", "covariance contains non-finite values")
        if any(cov[i * 7] < 0 for i in (0, 1, 5)) or max(abs(c) for c in cov) > 1e6:
            raise PayloadError("out_of_range", "covariance has a negative variance or huge values")
    return InitialPoseCommand(x, y, normalize_angle(yaw), cov)


def parse_initialpose(data: bytes | bytearray | memoryview | str) -> InitialPoseCommand:
    """``NS/initialpose``: ``{"x", "y", "yaw", "covariance"?}`` or ``{"global": true}``."""
    doc = _load_object(data)
    if "global" in doc:
        if doc["global"] is not True:
            raise PayloadError("wrong_type", 'field "global" must be true')
        return InitialPoseCommand(global_localization=True)
    cov = doc.get("covariance")
    if cov is not None:
        if not isinstance(cov, list) or len(cov) != 36:
            raise PayloadError("wrong_type", "covariance must be a list of 36 numbers")
        if any(isinstance(c, bool) or not isinstance(c, int | float) for c in cov):
            raise PayloadError("wrong_type", "covariance must be a list of 36 numbers")
        try:
            cov = [float(c) for c in cov]
        except OverflowError:
            raise PayloadError("out_of_range", "covariance value out of range") from None
    return validate_initialpose(_number(doc, "x"), _number(doc, "y"), _number(doc, "yaw"), cov)
