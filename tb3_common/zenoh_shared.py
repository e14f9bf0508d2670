"""What ``python -m firmware_sim`` and ``tb3-bridge`` say alike on Zenoh.

- :func:`zenoh_config`: a Zenoh config from a JSON5 file (or Zenoh's defaults) with the
  command-line flags on top. ``Config.insert_json5`` takes JSON5 text, not Python values, so
  every value is passed through ``json.dumps``.
- :func:`ground_truth_key` and :func:`encode_ground_truth`: ``NS/sim/ground_truth``, the
  emulated robot's true pose, JSON ``{"stamp", "x", "y", "yaw"}`` (epoch s, m, m, rad in
  (−π, π]; a non-finite number is ``null``, JSON has no NaN). README, "Zenoh keys and payloads".
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import zenoh

from tb3_common.angles import wrap_angle

__all__ = ["GROUND_TRUTH_SUFFIX", "encode_ground_truth", "ground_truth_key", "zenoh_config"]

GROUND_TRUTH_SUFFIX = "sim/ground_truth"


def zenoh_config(
    config_file: str | Path | None = None,
    *,
    mode: str | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    multicast_scouting: bool | None = None,
) -> zenoh.Config:
    """``config_file`` (else Zenoh's defaults) with the given values on top; None keeps the file's.

    A file Zenoh cannot read raises ``zenoh.ZError``, ``OSError`` or ``ValueError``.
    """
    cfg = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    if mode is not None:
        cfg.insert_json5("mode", json.dumps(mode))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if multicast_scouting is not None:
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    return cfg


def ground_truth_key(namespace: str) -> str:
    return f"{namespace}/{GROUND_TRUTH_SUFFIX}"


def encode_ground_truth(stamp: float, x: float, y: float, yaw: float) -> bytes:
    """The ``NS/sim/ground_truth`` payload (map frame)."""

    def num(v: float) -> float | None:
        f = float(v)
        return f if math.isfinite(f) else None

    doc = {"stamp": num(stamp), "x": num(x), "y": num(y), "yaw": num(-wrap_angle(-float(yaw)))}
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode()
