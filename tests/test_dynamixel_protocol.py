"""DYNAMIXEL Protocol 2.0 codec: e-manual vectors, stuffing, streaming decode, fuzzing."""

from __future__ import annotations

import json
import random
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.dynamixel import protocol as dxl
from drivers.dynamixel.errors import ProtocolError, StatusError
from drivers.dynamixel.protocol import Instruction, Packet, PacketDecoder

VECTORS_PATH = (
    Path(__file__).resolve().parents[1] / "data" / "dynamixel" / "protocol2_emanual_vectors.json"
)
VECTORS = json.loads(VECTORS_PATH.read_text())["vectors"]


def h(text: str) -> bytes:
    return bytes.fromhex(text)


def u32(value: int) -> bytes:
    return value.to_bytes(4, "little")


# Each e-manual instruction vector, rebuilt from its meaning with the codec's builders.
BUILT = {
    "ping_id1_instruction": lambda: dxl.ping(1),
    "ping_broadcast_instruction": lambda: dxl.ping(dxl.BROADCAST_ID),
    "read_present_position_instruction": lambda: dxl.read(1, 132, 4),
    "write_goal_position_instruction": lambda: dxl.write(1, 116, u32(512)),
    "reg_write_goal_velocity_instruction": lambda: dxl.reg_write(1, 104, u32(200)),
    "action_instruction": lambda: dxl.action(1),
    "factory_reset_instruction": lambda: dxl.factory_reset(1, dxl.RESET_EXCEPT_ID),
    "reboot_instruction": lambda: dxl.reboot(1),
    "clear_multiturn_instruction": lambda: dxl.clear(1, dxl.CLEAR_MULTI_TURN),
    "sync_read_present_position_instruction": lambda: dxl.sync_read(132, 4, [1, 2]),
    "sync_write_goal_position_instruction": lambda: dxl.sync_write(
        116, 4, {1: u32(150), 2: u32(170)}
    ),
    "bulk_read_instruction": lambda: dxl.bulk_read([(1, 144, 2), (2, 146, 1)]),
    "bulk_write_instruction": lambda: dxl.bulk_write(
        [(1, 32, (160).to_bytes(2, "little")), (2, 31, bytes([80]))]
    ),
}

# The status vectors, rebuilt from (id, error, data).
STATUS_DATA = {
    "ping_id1_status": (1, h("06 04 26")),
    "ping_broadcast_status_id1": (1, h("06 04 26")),
    "ping_broadcast_status_id2": (2, h("06 04 26")),
    "read_present_position_status": (1, u32(166)),
    "sync_read_status_id1": (1, u32(166)),
    "sync_read_status_id2": (2, u32(2079)),
    "bulk_read_status_id1": (1, (119).to_bytes(2, "little")),
    "bulk_read_status_id2": (2, bytes([36])),
}

FAST_SYNC_READ_REPLY = h(
    "FF FF FD 00 FE 19 00 55 00 03 A6 00 00 00 84 08 00 07 1F 08 00 00 16 CA 00 04 FF 03 00 00 D1 9E"
)


def test_there_are_27_vectors_all_covered() -> None:
    assert len(VECTORS) == 27
    for v in VECTORS:
        if v["packet"] == "instruction":
            assert v["name"] in BUILT, v["name"]
        else:
            assert (
                v["name"] in STATUS_DATA
                or v["conditions"] in ("", "no error, no params")
                or ("ERR byte" in v["conditions"])
            ), v["name"]


def test_crc16_check_value_and_running_form() -> None:
    assert dxl.crc16(b"123456789") == 0xFEE8  # docs/protocols/dynamixel.md §2
    assert dxl.crc16(b"56789", dxl.crc16(b"1234")) == 0xFEE8


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_vector_decodes_and_reencodes(vector: dict) -> None:
    wire = h(vector["hex"])
    packet = dxl.decode_packet(wire)
    assert packet.id == vector["id"]
    assert packet.is_status == (vector["packet"] == "status")
    assert packet.encode() == wire
    if packet.is_status:
        want_id, want_data = STATUS_DATA.get(vector["name"], (vector["id"], b""))
        assert (packet.id, packet.error, packet.data) == (want_id, 0, want_data)
        assert packet.status_error is None
        assert dxl.encode_status(want_id, 0, want_data) == wire
    else:
        assert BUILT[vector["name"]]() == wire


@pytest.mark.parametrize("vector", VECTORS, ids=[v["name"] for v in VECTORS])
def test_vector_decodes_byte_by_byte_and_in_junk(vector: dict) -> None:
    wire = h(vector["hex"])
    expected = dxl.decode_packet(wire)
    dec = PacketDecoder()
    for b in wire:
        assert dec.next() is None
        dec.feed(bytes([b]))
    assert dec.next() == expected
    assert dec.buffered == 0
    junk = h("00 FF FF 12 FF FF FD 34 FF")
    dec.feed(junk + wire + junk[:3] + wire + b"\xff\xff")
    assert list(dec) == [expected, expected]
    assert dec.counters.crc_errors == 0


def test_newer_emanual_vectors() -> None:
    # Fast Sync Read and Control Table Backup (newer e-Manual, docs/protocols/dynamixel.md §3 / §9).
    assert dxl.fast_sync_read(132, 4, [3, 7, 4]) == h(
        "FF FF FD 00 FE 0A 00 8A 84 00 04 00 03 07 04 20 F2"
    )
    assert dxl.control_table_backup(1) == h("FF FF FD 00 01 08 00 20 01 43 54 52 4C 16 F5")
    replies = [(3, 0, u32(166)), (7, 0, u32(2079)), (4, 0, u32(1023))]
    assert dxl.encode_fast_sync_read_status(replies) == FAST_SYNC_READ_REPLY
    packet = dxl.decode_packet(FAST_SYNC_READ_REPLY)
    expected = {id: (err, data) for id, err, data in replies}
    assert dxl.decode_fast_sync_read(packet) == expected
    assert dxl.decode_fast_sync_read(packet, 4) == expected
    assert list(dxl.decode_fast_sync_read(packet)) == [3, 7, 4]  # order of the request


def test_fast_sync_read_bad_inner_crc_is_protocol_error() -> None:
    broken = bytearray(FAST_SYNC_READ_REPLY)
    broken[14] ^= 0x01  # first inner CRC; the packet CRC is recomputed so framing passes
    body = bytes(broken[:-2])
    crc = dxl.crc16(body)
    packet = dxl.decode_packet(body + bytes((crc & 0xFF, crc >> 8)))
    with pytest.raises(ProtocolError):
        dxl.decode_fast_sync_read(packet, 4)
    with pytest.raises(ProtocolError):
        dxl.decode_fast_sync_read(dxl.decode_packet(dxl.encode_status(1, 0, b"")))


def test_computed_stuffing_example() -> None:
    # docs/protocols/dynamixel.md §4: data FF FF FD 00 written to ID 1, address 116.
    wire = dxl.write(1, 116, h("FF FF FD 00"))
    assert wire == h("FF FF FD 00 01 0A 00 03 74 00 FF FF FD FD 00 21 E7")
    assert dxl.decode_packet(wire).params == h("74 00 FF FF FD 00")


def test_opencr_identity_replies() -> None:
    # Computed in docs/protocols/opencr.md §2.
    assert dxl.ping(200) == h("FF FF FD 00 C8 03 00 01 3B FA")
    assert dxl.encode_status(200, 0, h("00 50 05")) == h(
        "FF FF FD 00 C8 07 00 55 00 00 50 05 4C B7"
    )
    assert dxl.encode_status(200) == h("FF FF FD 00 C8 04 00 55 00 19 2D")


# -- stuffing ---------------------------------------------------------------------------------------
STUFFING_CASES = [
    h("FF FF FD"),
    h("FF FF FD FD"),
    h("FF FF FF FD"),
    h("FF FF FD FF FF FD"),
    h("00 FF FF FD 00 FF FF FD FD FD"),
    h("FF FF FD") * 20,
]


@pytest.mark.parametrize("data", STUFFING_CASES, ids=lambda d: d.hex())
def test_stuffing_round_trip_inside_parameters(data: bytes) -> None:
    wire = dxl.write(7, 0x1234, data)
    region = wire[7:-2]
    assert dxl.remove_stuffing(region) == bytes([Instruction.WRITE]) + h("34 12") + data
    # On the wire no FF FF FD is followed by anything but the stuffing FD.
    for i in range(7, len(wire) - 5):
        if wire[i : i + 3] == b"\xff\xff\xfd":
            assert wire[i + 3] == 0xFD
    assert dxl.decode_packet(wire) == Packet(7, Instruction.WRITE, h("34 12") + data)
    status = dxl.encode_status(7, 0, data)
    assert dxl.decode_packet(status).data == data


def test_stuffing_pattern_may_start_at_the_err_byte() -> None:
    # D2A looks back across INST/ERR (docs/protocols/dynamixel.md §4): ERR FF, then FF FD data.
    wire = dxl.encode_status(3, 0xFF, h("FF FD 01"))
    assert h("FF FF FD FD 01") in wire
    packet = dxl.decode_packet(wire)
    assert (packet.error, packet.data) == (0xFF, h("FF FD 01"))


def test_unstuffed_parameters_are_accepted() -> None:
    # The Python SDK sends FF FF FD unstuffed with LEN/CRC over the unstuffed bytes (same §4).
    params = h("74 00 FF FF FD 00")
    wire = dxl.encode_packet(1, Instruction.WRITE, params, stuff=False)
    assert wire == h("FF FF FD 00 01 09 00 03") + params + wire[-2:]
    dec = PacketDecoder()
    dec.feed(b"\x00" + wire)
    assert dec.next() == Packet(1, Instruction.WRITE, params)
    assert dec.counters.errors == 0


def test_fast_sync_read_reply_is_not_unstuffed() -> None:
    # FF FF FD FD inside the data of a Fast Sync Read reply must survive (it is never stuffed).
    replies = [(1, 0, h("FF FF FD FD")), (2, 0, h("00 01 02 03"))]
    wire = dxl.encode_fast_sync_read_status(replies)
    packet = dxl.decode_packet(wire)
    assert dxl.decode_fast_sync_read(packet, 4) == {
        1: (0, h("FF FF FD FD")),
        2: (0, h("00 01 02 03")),
    }


# -- streaming decoder: resynchronisation and counted errors ----------------------------------------
def test_bad_crc_is_counted_and_the_next_packet_found() -> None:
    good = dxl.encode_status(1, 0, u32(166))
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    dec = PacketDecoder()
    dec.feed(bytes(bad) + good)
    assert list(dec) == [dxl.decode_packet(good)]
    assert dec.counters.crc_errors == 1
    assert dec.counters.packets == 1


def test_truncated_packet_followed_by_a_good_one() -> None:
    good = dxl.read(1, 132, 4)
    dec = PacketDecoder()
    dec.feed(good[:9] + good)  # the first one lost its tail
    assert list(dec) == [dxl.decode_packet(good)]
    assert dec.counters.crc_errors == 1
    assert dec.buffered == 0


def test_truncated_tail_is_dropped_by_reset() -> None:
    dec = PacketDecoder()
    dec.feed(dxl.read(1, 132, 4)[:10])
    assert dec.next() is None and dec.buffered == 10
    assert dec.reset() == 10
    assert dec.counters.truncated == 1 and dec.buffered == 0


@pytest.mark.parametrize(
    ("bad_header", "counter"),
    [
        (h("FF FF FD 00 01 02 00"), "length_errors"),  # LEN < 3
        (h("FF FF FD 00 01 03 00 55 AA BB"), "length_errors"),  # status without ERR
        (h("FF FF FD 00 01 FF 7F"), "length_errors"),  # LEN beyond the bound
        (h("FF FF FD 00 FD 03 00"), "header_errors"),  # 0xFD is never an ID
        (h("FF FF FD 00 FF 03 00"), "header_errors"),
        (h("FF FF FD 01 01 03 00"), "header_errors"),  # reserved byte must be 0 (SDK)
    ],
)
def test_bad_lengths_and_ids_are_counted_and_skipped(bad_header: bytes, counter: str) -> None:
    good = dxl.encode_status(2, 0, u32(2079))
    dec = PacketDecoder()
    dec.feed(bad_header + good)
    assert list(dec) == [dxl.decode_packet(good)]
    assert getattr(dec.counters, counter) == 1


def test_stuffed_sequence_is_not_a_header() -> None:
    good = dxl.ping(1)
    dec = PacketDecoder()
    dec.feed(h("FF FF FD FD 01 03 00") + good)
    assert list(dec) == [dxl.decode_packet(good)]
    assert dec.counters.errors == 0 and dec.counters.garbage_bytes == 7


def test_pending_queue_is_bounded() -> None:
    dec = PacketDecoder(max_pending=4)
    dec.feed(b"".join(dxl.ping(i) for i in range(10)))
    assert [p.id for p in dec] == [6, 7, 8, 9]
    assert dec.counters.overflows == 6 and dec.counters.packets == 10


def test_opencr_sized_read_reply_decodes() -> None:
    # The 20 Hz read of 10..181 (docs/protocols/opencr.md §4): 172 data bytes, 183 on the wire.
    data = bytes(range(172))
    wire = dxl.encode_status(200, 0, data)
    assert len(wire) == 183
    assert dxl.decode_packet(wire).data == data


# -- status errors (docs/protocols/dynamixel.md §6) --------------------------------------------------
@pytest.mark.parametrize("code", range(1, 8))
def test_status_error_byte_is_typed(code: int) -> None:
    packet = dxl.decode_packet(dxl.encode_status(5, 0x80 | code))
    err = packet.status_error
    assert isinstance(err, StatusError)
    assert (err.alert, err.code, err.id) == (True, code, 5)
    assert err.name == dxl_error_names()[code]
    plain = dxl.decode_packet(dxl.encode_status(5, code)).status_error
    assert plain is not None and not plain.alert and plain.code == code


def dxl_error_names() -> dict[int, str]:
    from drivers.dynamixel.errors import STATUS_ERROR_NAMES

    return STATUS_ERROR_NAMES


def test_alert_only_and_access_error_names() -> None:
    alert = StatusError(0x80, id=1)
    assert (alert.alert, alert.code, alert.name) == (True, 0, "Hardware Alert")
    assert StatusError(7).name == "Access Error"
    assert "Data Range Error" in str(StatusError(4, id=200)) and "200" in str(
        StatusError(4, id=200)
    )


def test_instruction_packet_has_no_status_fields() -> None:
    packet = dxl.decode_packet(dxl.ping(1))
    assert not packet.is_status
    with pytest.raises(ValueError):
        _ = packet.error


# -- being called wrongly is a ValueError ------------------------------------------------------------
@pytest.mark.parametrize(
    "call",
    [
        lambda: dxl.ping(253),
        lambda: dxl.ping(-1),
        lambda: dxl.read(1, 70000, 1),
        lambda: dxl.sync_read(0, 4, []),
        lambda: dxl.sync_read(0, 4, [1, 1]),
        lambda: dxl.sync_read(0, 4, [dxl.BROADCAST_ID]),
        lambda: dxl.sync_write(0, 4, {1: b"\x00"}),
        lambda: dxl.factory_reset(1, 0x03),
        lambda: dxl.clear(1, 0x05),
        lambda: dxl.encode_status(1, 256),
        lambda: Packet(1, Instruction.STATUS, b""),
        lambda: dxl.encode_fast_sync_read_status([(1, 0, b"\x00"), (2, 0, b"")]),
    ],
)
def test_wrong_calls_raise_value_error(call) -> None:
    with pytest.raises(ValueError):
        call()


def test_decode_packet_rejects_non_packets() -> None:
    with pytest.raises(ProtocolError):
        dxl.decode_packet(b"\x00\x01\x02")
    with pytest.raises(ProtocolError):
        dxl.decode_packet(b"\x00" + dxl.ping(1))
    with pytest.raises(ProtocolError):
        dxl.decode_packet(dxl.ping(1) + dxl.ping(2))


def test_packet_repr_shows_hex() -> None:
    assert "84 00 04 00" in repr(dxl.decode_packet(dxl.read(1, 132, 4)))


# -- properties ----------------------------------------------------------------------------------------
ids = st.one_of(st.integers(0, dxl.MAX_ID), st.just(dxl.BROADCAST_ID))
instructions = st.sampled_from([i for i in Instruction if i != Instruction.STATUS]) | st.integers(
    0, 255
)
params = st.binary(max_size=300) | st.lists(
    st.sampled_from([h("FF"), h("FF FF FD"), h("FD"), h("00"), h("FF FF FD FD")]), max_size=40
).map(b"".join)


@settings(max_examples=300, deadline=None)
@given(id=ids, instruction=instructions, params=params)
def test_round_trip_encode_decode(id: int, instruction: int, params: bytes) -> None:
    if instruction == Instruction.STATUS and not params:
        params = b"\x00"
    wire = dxl.encode_packet(id, instruction, params)
    if instruction == Instruction.STATUS and id == dxl.BROADCAST_ID:
        # a Fast Sync Read reply (from 0xFE) is never stuffed: docs/protocols/dynamixel.md §4
        wire = dxl.encode_packet(id, instruction, params, stuff=False)
    assert dxl.decode_packet(wire) == Packet(id, instruction, params)


@settings(max_examples=300, deadline=None)
@given(chunks=st.lists(st.binary(max_size=64), max_size=40), max_buffer=st.integers(11, 300))
def test_fuzz_arbitrary_bytes_give_packets_or_counted_errors(
    chunks: list[bytes], max_buffer: int
) -> None:
    dec = PacketDecoder(max_buffer, max_pending=8)
    for chunk in chunks:
        dec.feed(chunk)
        assert dec.buffered <= max_buffer
        for packet in dec:
            assert isinstance(packet, Packet)
    dec.reset()
    assert dec.buffered == 0


@settings(max_examples=200, deadline=None)
@given(
    junk=st.lists(
        st.binary(max_size=20) | st.sampled_from([h("FF FF FD 00"), h("FF FF FD 00 01 FF")]),
        max_size=6,
    ),
    packet_params=st.lists(params, min_size=1, max_size=4),
    split_seed=st.integers(0, 2**32 - 1),
)
def test_fuzz_packets_survive_junk_and_any_chunking(
    junk: list[bytes], packet_params: list[bytes], split_seed: int
) -> None:
    # Junk is separated from each packet by a reset-like gap: the junk ends before the packet
    # (a junk header can swallow a following packet, as on a real wire, but never crash).
    packets = [Packet(1 + i, Instruction.WRITE, p) for i, p in enumerate(packet_params)]
    stream = b"".join(j for j in junk) + b"".join(p.encode() for p in packets)
    rng = random.Random(split_seed)
    dec = PacketDecoder()
    got = []
    pos = 0
    while pos < len(stream):
        step = rng.randint(1, 40)
        dec.feed(stream[pos : pos + step])
        pos += step
        got.extend(dec)
    dec.feed(b"\x00" * 2048)  # flush any junk header that is waiting for its LEN bytes
    got.extend(dec)
    # Every packet after the junk comes out, in order (possibly preceded by junk-made ones).
    assert got[len(got) - len(packets) :] == packets
