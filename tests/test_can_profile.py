"""The CAN profile: CRC-8 SAE J1850, DBC round trips for every frame, E2E checks, fuzzing."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.can.profile import (
    DEFAULT_DBC,
    CanCodec,
    CanFrame,
    CanProfile,
    CanProtocolError,
    ChecksumError,
    CounterError,
    DlcError,
    crc8_j1850,
    unwrap_signed,
)

DB = cantools.database.load_file(str(DEFAULT_DBC))


# -- CRC ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("data", "crc"),
    [
        (b"123456789", 0x4B),  # the CRC catalogue's check value of CRC-8/SAE-J1850
        # AUTOSAR "Specification of CRC Routines", 8-bit SAE J1850 check table
        (bytes.fromhex("00000000"), 0x59),
        (bytes.fromhex("F20183"), 0x37),
        (bytes.fromhex("0FAA0055"), 0x79),
        (bytes.fromhex("00FF5511"), 0xB8),
        (bytes.fromhex("332255AABBCCDDEEFF"), 0xCB),
        (bytes.fromhex("926B55"), 0x8C),
        (bytes.fromhex("FFFFFFFF"), 0x74),
    ],
)
def test_crc8_sae_j1850_known_vectors(data: bytes, crc: int) -> None:
    assert crc8_j1850(data) == crc


def test_unwrap_follows_the_int32_wrap() -> None:
    assert unwrap_signed(2**31 - 10, -(2**31) + 5, 32) == 2**31 + 5
    assert unwrap_signed(-(2**31) + 5, 2**31 - 10, 32) == -(2**31) - 10
    assert unwrap_signed(100, 90, 32) == 90
    assert unwrap_signed(0, 0xFF, 8) == -1


# -- DBC round trips -------------------------------------------------------------------------------
def _value_for(signal, draw_fraction: float) -> float:
    """A physical value inside the signal's range, on its scale grid."""
    lo = signal.minimum if signal.minimum is not None else 0
    hi = signal.maximum if signal.maximum is not None else 1
    raw = round((lo + draw_fraction * (hi - lo) - signal.offset) / signal.scale)
    return raw * signal.scale + signal.offset


@pytest.mark.parametrize("name", [m.name for m in DB.messages])
@given(fractions=st.lists(st.floats(0.0, 1.0), min_size=8, max_size=8))
@settings(max_examples=40, deadline=None)
def test_every_frame_round_trips_through_cantools(name: str, fractions: list[float]) -> None:
    tx, rx = CanCodec(), CanCodec()
    msg = DB.get_message_by_name(name)
    signals = {
        s.name: _value_for(s, f)
        for s, f in zip(msg.signals, fractions, strict=False)
        if s.name not in ("AliveCounter", "Crc")
    }
    for _ in range(3):  # the counter advances, the CRC follows
        arbitration_id, data = tx.encode(name, signals)
        assert arbitration_id == msg.frame_id and len(data) == msg.length == 8
        frame = rx.decode(arbitration_id, data)
        assert isinstance(frame, CanFrame) and frame.name == name
        for key, value in signals.items():
            assert frame.signals[key] == pytest.approx(
                value, abs=msg.get_signal_by_name(key).scale / 2
            )
        # plain cantools reads the same bytes the same way
        assert DB.decode_message(arbitration_id, data)["Crc"] == data[7]
    assert rx.counters.frames == 3 and rx.counters.rejected == 0


def test_the_profile_matches_the_documented_layout() -> None:
    codec = CanCodec()
    ids = {m.name: m.frame_id for m in codec.db.messages}
    assert ids == {
        "VELOCITY_COMMAND": 0x110,
        "HEARTBEAT": 0x111,
        "MOTOR_CONTROL": 0x112,
        "WHEEL_LEFT": 0x120,
        "WHEEL_RIGHT": 0x121,
        "ROBOT_STATUS": 0x122,
        "SIM_GROUND_TRUTH": 0x1F0,
    }
    assert codec.period_s("WHEEL_LEFT", 0) == 0.02 and codec.period_s("HEARTBEAT", 0) == 0.1
    assert codec.period_s("MOTOR_CONTROL", 1.5) == 1.5  # no cycle time: on request
    _, data = codec.encode("WHEEL_LEFT", {"Ticks": -2, "Velocity": 1.5})
    # Ticks int32 LE, Velocity int16 LE in mrad/s, counter 0 in byte 6, CRC over ID + bytes 0..6
    assert data[:7] == bytes.fromhex("feffffffdc0500")
    assert data[7] == crc8_j1850(bytes.fromhex("2001") + data[:7])


# -- E2E checks ----------------------------------------------------------------------------------------
def test_wrong_length_and_any_single_bit_flip_are_rejected() -> None:
    tx, rx = CanCodec(), CanCodec()
    arbitration_id, data = tx.encode("WHEEL_RIGHT", {"Ticks": 123456, "Velocity": -0.5})
    for bad in (data[:7], data + b"\x00", b""):
        with pytest.raises(DlcError):
            rx.decode(arbitration_id, bad)
    for bit in range(64):
        flipped = bytearray(data)
        flipped[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(ChecksumError):
            rx.decode(arbitration_id, bytes(flipped))
    assert rx.counters.dlc_errors == 3 and rx.counters.crc_errors == 64
    for a, b in itertools.combinations(range(64), 2):  # every double-bit error too
        flipped = bytearray(data)
        flipped[a // 8] ^= 1 << (a % 8)
        flipped[b // 8] ^= 1 << (b % 8)
        with pytest.raises(ChecksumError):
            rx.decode(arbitration_id, bytes(flipped))
    # the same bytes under another ID (a masquerading frame) fail: the ID is in the CRC
    with pytest.raises(ChecksumError):
        rx.decode(0x120, data)
    assert rx.decode(arbitration_id, data) is not None


def test_alive_counter_repeats_gaps_and_jumps() -> None:
    tx, rx = CanCodec(), CanCodec()
    frames = [tx.encode("WHEEL_LEFT", {"Ticks": k}) for k in range(40)]
    assert rx.decode(*frames[0]).counter == 0
    with pytest.raises(CounterError) as err:
        rx.decode(*frames[0])  # stale copy
    assert err.value.kind == "repeated"
    assert rx.decode(*frames[2]).lost == 1  # one lost frame: within max_counter_delta 2
    with pytest.raises(CounterError) as err:
        rx.decode(*frames[6])  # 3 missing: a jump, dropped ...
    assert err.value.kind == "counter_jumps"
    assert rx.decode(*frames[7]).signals["Ticks"] == 7  # ... and the sequence resynchronised
    # the 4-bit counter wraps 15 → 0 without complaint
    for k in range(8, 40):
        assert rx.decode(*frames[k]).counter == k % 16
    rx.resync()
    assert rx.decode(*frames[20]) is not None  # after a resync anything starts a sequence
    c = rx.counters
    assert (c.repeated, c.counter_jumps, c.lost_frames) == (1, 1, 1)


def test_unknown_ids_are_ignored_not_errors() -> None:
    rx = CanCodec()
    assert rx.decode(0x7FF, bytes(8)) is None
    assert rx.decode(0x120, bytes(8), is_extended_id=True) is None
    assert rx.counters.unknown_ids == 2 and rx.counters.rejected == 0


@given(
    arbitration_id=st.one_of(
        st.sampled_from([0x110, 0x111, 0x112, 0x120, 0x121, 0x122, 0x1F0]), st.integers(0, 0x7FF)
    ),
    data=st.binary(max_size=64),
)
@settings(max_examples=400, deadline=None)
def test_fuzzed_frames_decode_or_fail_with_the_codecs_own_error(
    arbitration_id: int, data: bytes
) -> None:
    rx = CanCodec()
    try:
        frame = rx.decode(arbitration_id, data)
    except CanProtocolError as exc:
        assert exc.kind in rx.counters.as_dict()
        assert rx.counters.rejected == 1
        return
    assert frame is None or (frame.arbitration_id == arbitration_id and len(frame.data) == 8)


@given(
    ticks=st.integers(-(2**31), 2**31 - 1),
    flips=st.lists(st.integers(0, 63), min_size=1, max_size=2, unique=True),
)
@settings(max_examples=200, deadline=None)
def test_fuzzed_corruption_of_valid_frames_is_caught(ticks: int, flips: list[int]) -> None:
    tx, rx = CanCodec(), CanCodec()
    arbitration_id, data = tx.encode("WHEEL_LEFT", {"Ticks": ticks, "Velocity": 0.25})
    bad = bytearray(data)
    for bit in flips:
        bad[bit // 8] ^= 1 << (bit % 8)
    # CRC-8 0x1D has Hamming distance 3 at this length: every 1- and 2-bit error is caught
    with pytest.raises(ChecksumError):
        rx.decode(arbitration_id, bytes(bad))
    assert rx.decode(arbitration_id, data).signals["Ticks"] == ticks


# -- a user's own DBC and mapping ------------------------------------------------------------------
_USER_DBC = """VERSION ""
NS_ :
BS_:
BU_: DRIVE HOST
BO_ 1025 AXIS0_STATE: 6 DRIVE
 SG_ Position : 0|32@1- (1,0) [-2147483648|2147483647] "count" HOST
 SG_ Speed : 32|16@1- (0.1,0) [-3276.8|3276.7] "rpm" HOST
BO_ 1026 AXIS1_STATE: 6 DRIVE
 SG_ Position : 0|32@1- (1,0) [-2147483648|2147483647] "count" HOST
 SG_ Speed : 32|16@1- (0.1,0) [-3276.8|3276.7] "rpm" HOST
BO_ 1281 DRIVE_CMD: 4 HOST
 SG_ V : 0|16@1- (0.001,0) [-1|1] "m/s" DRIVE
 SG_ W : 16|16@1- (0.001,0) [-3|3] "rad/s" DRIVE
"""


def test_a_user_dbc_with_a_json_mapping_and_no_e2e(tmp_path: Path) -> None:
    (tmp_path / "drive.dbc").write_text(_USER_DBC)
    mapping = {
        "dbc": "drive.dbc",
        "left_frame": "AXIS0_STATE",
        "right_frame": "AXIS1_STATE",
        "ticks_signal": "Position",
        "velocity_signal": "Speed",
        "ticks_per_rev": 8192,
        "velocity_to_rad_s": 2 * math.pi / 60,
        "right_sign": -1,
        "wheel_radius_m": 0.05,
        "wheel_separation_m": 0.3,
        "command_frame": "DRIVE_CMD",
        "linear_signal": "V",
        "angular_signal": "W",
        "heartbeat_frame": None,
        "torque_frame": None,
        "status_frame": None,
        "ground_truth_frame": None,
    }
    (tmp_path / "drive.json").write_text(json.dumps(mapping))
    profile = CanProfile.load(tmp_path / "drive.json")
    assert profile.dbc_path == tmp_path / "drive.dbc" and profile.ticks_per_rev == 8192
    tx, rx = CanCodec(profile), CanCodec(profile)
    arbitration_id, data = tx.encode("AXIS1_STATE", {"Position": -4096, "Speed": 60.0})
    assert arbitration_id == 1026 and len(data) == 6
    frame = rx.decode(arbitration_id, data)
    assert frame is not None and frame.counter is None  # no E2E signals: nothing to check
    assert frame.signals["Position"] == -4096 and frame.signals["Speed"] == pytest.approx(60.0)
    assert rx.decode(arbitration_id, data) is not None  # repeats are fine without a counter


@pytest.mark.parametrize(
    "mapping",
    [
        {"ticks_per_rev": "4096"},
        {"max_counter_delta": None},
        {"left_sign": True},
        {"velocity_to_rad_s": "fast"},
        {"dbc": 5},
        {"left_frame": 7},
        {"wheel_radius_m": [0.033]},
    ],
)
def test_a_mapping_value_of_the_wrong_type_is_a_value_error(mapping: dict[str, object]) -> None:
    # found by benchmarks/fuzz_all.py: TypeErrors escaped __post_init__ or went unnoticed
    key = next(iter(mapping)).replace("dbc", "dbc_path")
    with pytest.raises(ValueError, match=f"key '{key}' must be"):
        CanProfile.from_mapping(mapping)


def test_a_mapping_file_that_is_not_json_is_a_value_error_naming_it(tmp_path: Path) -> None:
    # found by benchmarks/fuzz_all.py: deep nesting raised RecursionError out of json
    for name, data in (("deep.json", b"[" * 100_000), ("latin1.json", b'{"dbc": "\xe9"}')):
        (tmp_path / name).write_bytes(data)
        with pytest.raises(ValueError, match=f"{name}: cannot read CAN profile"):
            CanProfile.load(tmp_path / name)


def test_profile_errors_name_what_is_wrong(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown CAN profile keys"):
        CanProfile.from_mapping({"tick_per_rev": 1})
    (tmp_path / "drive.dbc").write_text(_USER_DBC)
    with pytest.raises(ValueError, match="WHEEL_LEFT.Ticks"):
        CanCodec(CanProfile(dbc_path=tmp_path / "drive.dbc"))
    with pytest.raises(ValueError, match="cannot load DBC"):
        CanCodec(CanProfile(dbc_path=tmp_path / "missing.dbc"))
    (tmp_path / "bad.json").write_text("[1]")
    with pytest.raises(ValueError, match="JSON object"):
        CanProfile.load(tmp_path / "bad.json")
    with pytest.raises(ValueError):
        CanProfile(ticks_per_rev=0)
