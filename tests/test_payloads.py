"""bridge.net.payloads: the README's JSON payloads and validation of untrusted inbound commands."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from bridge_helpers import FakeScan
from hypothesis import given, settings
from hypothesis import strategies as st

from bridge.net.payloads import (
    MAX_INBOUND_BYTES,
    CmdVel,
    InboundCounters,
    InitialPoseCommand,
    PayloadError,
    encode_ground_truth,
    encode_odom,
    encode_particles,
    encode_pose,
    encode_scan,
    encode_status,
    normalize_angle,
    parse_cmd_vel,
    parse_initialpose,
)

pytestmark = pytest.mark.timeout(60)
COV = [float(i) / 100 for i in range(36)]


# --- outbound --------------------------------------------------------------------------------


def test_pose_payload_has_the_design_fields() -> None:
    doc = json.loads(encode_pose(1_700_000_000.123456, 1.5, -2.25, 3.0, COV, seq=42))
    assert doc == {
        "stamp": 1_700_000_000.123456,
        "frame_id": "map",
        "x": 1.5,
        "y": -2.25,
        "yaw": 3.0,
        "covariance": COV,
        "seq": 42,
    }


def test_pose_accepts_a_numpy_covariance_and_rejects_a_wrong_size() -> None:
    doc = json.loads(encode_pose(0.0, 0, 0, 0, np.eye(6), seq=1))
    assert (
        doc["covariance"][0] == 1.0 and doc["covariance"][7] == 1.0 and len(doc["covariance"]) == 36
    )
    with pytest.raises(ValueError):
        encode_pose(0.0, 0, 0, 0, [0.0] * 9, seq=1)


def test_non_finite_numbers_go_out_as_null_never_as_invalid_json() -> None:
    raw = encode_pose(float("nan"), float("inf"), 0, 0, [float("nan")] * 36, seq=1)
    doc = json.loads(raw)  # strict JSON parsers would choke on NaN
    assert b"NaN" not in raw and b"Infinity" not in raw
    assert doc["stamp"] is None and doc["x"] is None and doc["covariance"] == [None] * 36


@pytest.mark.parametrize(
    ("yaw", "wrapped"),
    [
        (0.0, 0.0),
        (math.pi, math.pi),
        (-math.pi, math.pi),
        (3 * math.pi / 2, -math.pi / 2),
        (-7.0, -7.0 + 2 * math.pi),
    ],
)
def test_yaw_is_wrapped_to_minus_pi_pi(yaw: float, wrapped: float) -> None:
    assert normalize_angle(yaw) == pytest.approx(wrapped)
    assert json.loads(encode_odom(0, 0, 0, yaw, 0, 0))["yaw"] == pytest.approx(wrapped)


def test_odom_and_ground_truth_payloads() -> None:
    assert json.loads(encode_odom(5.0, 1, 2, 0.5, 0.2, -0.1)) == {
        "stamp": 5.0,
        "frame_id": "odom",
        "x": 1,
        "y": 2,
        "yaw": 0.5,
        "v": 0.2,
        "w": -0.1,
    }
    assert json.loads(encode_ground_truth(5.0, -2.0, -0.5, 0.1)) == {
        "stamp": 5.0,
        "x": -2.0,
        "y": -0.5,
        "yaw": 0.1,
    }


def test_scan_payload_keeps_no_return_and_marks_missing_beams_null() -> None:
    scan = FakeScan()
    scan.ranges[3] = 0.0
    scan.ranges[4] = np.nan
    doc = json.loads(encode_scan(scan))
    assert (
        doc["frame_id"] == "base_scan"
        and len(doc["ranges"]) == 360
        and len(doc["intensities"]) == 360
    )
    assert doc["ranges"][3] == 0.0 and doc["ranges"][4] is None
    assert doc["ranges"][0] == pytest.approx(0.2, abs=1e-4)
    assert doc["angle_max"] == pytest.approx(359 * 2 * math.pi / 360)
    for name in (
        "angle_min",
        "angle_increment",
        "time_increment",
        "scan_time",
        "range_min",
        "range_max",
    ):
        assert doc[name] == pytest.approx(getattr(scan, name))


def test_particles_are_thinned_to_500_with_weights_summing_to_one() -> None:
    rng = np.random.default_rng(0)
    particles = rng.normal(size=(2000, 3))
    doc = json.loads(encode_particles(1.0, particles, rng.random(2000)))
    assert doc["count"] == 2000 and len(doc["poses"]) == 500 and len(doc["weights"]) == 500
    assert sum(doc["weights"]) == pytest.approx(1.0, abs=1e-3)
    assert doc["poses"][0] == pytest.approx(particles[0], abs=1e-3)
    small = json.loads(
        encode_particles(1.0, np.zeros((3, 3)), np.zeros(3))
    )  # zero weights stay zero
    assert small["count"] == 3 and small["weights"] == [0.0, 0.0, 0.0]


def test_status_accepts_numpy_values_and_nan() -> None:
    doc = json.loads(
        encode_status(
            {
                "a": np.float32(1.5),
                "b": np.int64(3),
                "c": [float("nan"), 1.0],
                "d": np.arange(2),
                "e": None,
            }
        )
    )
    assert doc == {"a": 1.5, "b": 3, "c": [None, 1.0], "d": [0, 1], "e": None}


# --- inbound: cmd_vel ------------------------------------------------------------------------


def test_cmd_vel_accepted() -> None:
    assert parse_cmd_vel(b'{"linear": 0.1, "angular": -0.5}') == CmdVel(0.1, -0.5)
    assert parse_cmd_vel('{"linear": 0, "angular": 1, "extra": "ignored"}') == CmdVel(0.0, 1.0)
    # beyond the model's limits but sane: accepted here, clamped by the velocity deadman
    assert parse_cmd_vel(b'{"linear": 1.0, "angular": 5.0}') == CmdVel(1.0, 5.0)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"", "not_json"),
        (b"{", "not_json"),
        (b"\xff\xfe\x00", "not_json"),
        (
            b'{"linear": 1' + b"0" * 5000 + b', "angular": 0}',
            "not_json",
        ),  # Python's int digit limit
        (b"[0.1, 0.2]", "not_object"),
        (b"0.1", "not_object"),
        (b"null", "not_object"),
        (b'{"angular": 0}', "missing_field"),
        (b'{"linear": 0.1}', "missing_field"),
        (b'{"linear": "0.1", "angular": 0}', "wrong_type"),
        (b'{"linear": true, "angular": 0}', "wrong_type"),
        (b'{"linear": null, "angular": 0}', "wrong_type"),
        (b'{"linear": [0.1], "angular": 0}', "wrong_type"),
        (b'{"linear": NaN, "angular": 0}', "non_finite"),
        (b'{"linear": 0, "angular": Infinity}', "non_finite"),
        (b'{"linear": -Infinity, "angular": 0}', "non_finite"),
        (b'{"linear": 1e999, "angular": 0}', "non_finite"),
        (b'{"linear": 1' + b"0" * 400 + b', "angular": 0}', "out_of_range"),
        (b'{"linear": 1e6, "angular": 0}', "out_of_range"),
        (b'{"linear": 0, "angular": -51}', "out_of_range"),
        (b'{"linear": 0.1, "angular": 0, "pad": "' + b"x" * MAX_INBOUND_BYTES + b'"}', "too_large"),
        (b"[" * 100_000, "too_large"),
    ],
)
def test_cmd_vel_rejected_with_a_reason(payload: bytes, reason: str) -> None:
    with pytest.raises(PayloadError) as err:
        parse_cmd_vel(payload)
    assert err.value.reason == reason


def test_deeply_nested_json_within_the_size_limit_is_rejected_not_a_crash() -> None:
    with pytest.raises(PayloadError) as err:
        parse_cmd_vel(b"[" * (MAX_INBOUND_BYTES - 1))
    assert err.value.reason in ("not_json", "not_object")


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_arbitrary_bytes_give_a_command_or_a_payload_error(data: bytes) -> None:
    try:
        cmd = parse_cmd_vel(data)
    except PayloadError:
        return
    assert math.isfinite(cmd.linear) and math.isfinite(cmd.angular)


_json = st.recursive(
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=10,
)


@settings(max_examples=300, deadline=None)
@given(
    st.dictionaries(
        st.sampled_from(["linear", "angular", "x", "y", "yaw", "covariance", "global"]),
        _json,
        max_size=6,
    )
)
def test_arbitrary_json_objects_give_a_valid_value_or_a_payload_error(doc: dict) -> None:
    raw = json.dumps(doc).encode()
    for parse in (parse_cmd_vel, parse_initialpose):
        try:
            value = parse(raw)
        except PayloadError:
            continue
        if isinstance(value, CmdVel):
            assert abs(value.linear) <= 10 and abs(value.angular) <= 50
        else:
            assert value.global_localization or all(
                math.isfinite(v) for v in (value.x, value.y, value.yaw)
            )


# --- inbound: initialpose --------------------------------------------------------------------


def test_initialpose_accepted_forms() -> None:
    assert parse_initialpose(b'{"x": 1, "y": 2, "yaw": 0.5}') == InitialPoseCommand(
        1.0, 2.0, 0.5, None
    )
    cov = [0.0] * 36
    cov[0] = cov[7] = 0.25
    p = parse_initialpose(json.dumps({"x": 1, "y": 2, "yaw": 7.0, "covariance": cov}))
    assert p.covariance == tuple(cov) and p.yaw == pytest.approx(7.0 - 2 * math.pi)
    assert parse_initialpose(b'{"global": true}') == InitialPoseCommand(global_localization=True)


@pytest.mark.parametrize(
    ("doc", "reason"),
    [
        ({"global": 1}, "wrong_type"),
        ({"global": False}, "wrong_type"),
        ({"x": 1, "y": 2}, "missing_field"),
        ({"x": 1, "y": 2, "yaw": "north"}, "wrong_type"),
        ({"x": 1e5, "y": 2, "yaw": 0}, "out_of_range"),
        ({"x": 1, "y": 2, "yaw": 1e4}, "out_of_range"),
        ({"x": 1, "y": 2, "yaw": 0, "covariance": [0.0] * 35}, "wrong_type"),
        ({"x": 1, "y": 2, "yaw": 0, "covariance": "diag"}, "wrong_type"),
        ({"x": 1, "y": 2, "yaw": 0, "covariance": [True] * 36}, "wrong_type"),
        ({"x": 1, "y": 2, "yaw": 0, "covariance": [-1.0] + [0.0] * 35}, "out_of_range"),
        ({"x": 1, "y": 2, "yaw": 0, "covariance": [1e12] + [0.0] * 35}, "out_of_range"),
    ],
)
def test_initialpose_rejected(doc: dict, reason: str) -> None:
    with pytest.raises(PayloadError) as err:
        parse_initialpose(json.dumps(doc))
    assert err.value.reason == reason


def test_initialpose_nan_covariance_rejected() -> None:
    with pytest.raises(PayloadError) as err:
        parse_initialpose(b'{"x": 0, "y": 0, "yaw": 0, "covariance": [NaN' + b", 0" * 35 + b"]}")
    assert err.value.reason == "non_finite"


def test_counters_per_source_and_reason() -> None:
    c = InboundCounters()
    c.accept("cmd_vel")
    for payload in (b"{", b"{", b"[]"):
        try:
            parse_cmd_vel(payload)
        except PayloadError as exc:
            c.reject("cmd_vel", exc)
    c.reject("initialpose", PayloadError("wrong_type", "bad"))
    assert c.rejected_total() == 4 and c.rejected_total("cmd_vel") == 3
    d = c.as_dict()
    assert d["cmd_vel"]["accepted"] == 1 and d["cmd_vel"]["rejected"] == {
        "not_json": 2,
        "not_object": 1,
    }
    assert d["initialpose"] == {
        "accepted": 0,
        "rejected": {"wrong_type": 1},
        "superseded": 0,
        "last_error": "bad",
    }
    c.supersede("cmd_vel")
    assert c.as_dict()["cmd_vel"]["superseded"] == 1
