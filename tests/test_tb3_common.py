"""tb3_common: the one angle wrap, and the Zenoh pieces the emulator and the bridge share."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tb3_common.angles import wrap_angle
from tb3_common.zenoh_shared import encode_ground_truth, ground_truth_key, zenoh_config


@pytest.mark.parametrize("a", [0.0, 0.1, -0.1, 1.0, 3.1, -math.pi, math.pi - 1e-15, -3.0])
def test_an_angle_in_range_comes_back_bit_for_bit(a: float) -> None:
    assert wrap_angle(a) == a
    assert wrap_angle(np.array([a]))[0] == a


def test_float_and_array_paths_agree_and_stay_in_range() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(-50.0, 50.0, 2000)
    arr = wrap_angle(a)
    assert np.all(arr >= -math.pi) and np.all(arr < math.pi)
    assert np.allclose(np.sin(arr), np.sin(a)) and np.allclose(np.cos(arr), np.cos(a))
    assert [wrap_angle(float(x)) for x in a] == arr.tolist()
    assert wrap_angle(math.pi) == -math.pi and -wrap_angle(-math.pi) == math.pi
    assert isinstance(wrap_angle(7.0), float) and math.isnan(wrap_angle(math.inf))


def test_ground_truth_payload_and_key() -> None:
    doc = json.loads(encode_ground_truth(5.0, -2.0, float("nan"), -math.pi))
    assert doc == {"stamp": 5.0, "x": -2.0, "y": None, "yaw": math.pi}  # (−π, π], NaN → null
    assert ground_truth_key("tb3_2") == "tb3_2/sim/ground_truth"


def test_zenoh_config_puts_the_flags_on_top_of_the_defaults() -> None:
    cfg = zenoh_config(
        listen=["tcp/127.0.0.1:0"], connect=["tcp/127.0.0.1:7447"], multicast_scouting=False
    )
    assert json.loads(cfg.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(cfg.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(cfg.get_json("scouting/multicast/enabled")) is False
