"""LDS-02 (LD08) codec, angles, transform, assembler and driver (docs/protocols/lds.md §5–§8)."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lidar_helpers import decode_all
from waiting import wait_for

from drivers.lds02 import (
    CRC8_TABLE,
    FRAME_SIZE,
    LDS02Assembler,
    LDS02Codec,
    LDS02Driver,
    LDS02Frame,
    crc8,
    encode_frame,
    point_angles_deg,
    to_rotation_centre,
)
from drivers.scan import Scan
from firmware_sim.pty import PtyDevice

STEP = 94  # 0.94° between points: 2162°/s at 2.3 kHz


def frames_from(
    start: int, count: int, dist: Callable[[int], list[int]] | None = None, t0: int = 0
) -> list[bytes]:
    out = []
    a = start
    for f in range(count):
        end = (a + 11 * STEP) % 36000
        d = dist(f) if dist else [1000 + (a // 100) % 50] * 12
        stamp_ms = round(t0 + f * 12 / 2.3)  # the frame's last point, 12 samples at 2.3 kHz apart
        out.append(encode_frame(2162, a, d, [200] * 12, end, stamp_ms & 0xFFFF))
        a = (a + 12 * STEP) % 36000
    return out


# -- CRC, layout, angles ----------------------------------------------------------------------
def test_crc8_is_poly_0x4d_msb_first() -> None:
    assert CRC8_TABLE[:5] == (0x00, 0x4D, 0x9A, 0xD7, 0x79)  # §7
    assert crc8(b"123456789") == 0xC3
    assert crc8(b"") == 0


def test_emanual_example_fields_and_integer_division_of_the_angle_step() -> None:
    # §6: speed 68 08, start AB 7E, end BE 82, timestamp 3A 1A, points 1, 2 and 12
    distances = [0xE0, 0xDC] + [0xC0] * 9 + [0xB0]
    conf = [0xE4, 0xE2] + [0xE0] * 9 + [0xEA]
    raw = encode_frame(0x0868, 0x7EAB, distances, conf, 0x82BE, 0x1A3A)
    assert len(raw) == FRAME_SIZE and raw[:6] == bytes.fromhex("542C6808AB7E")
    assert raw[6:12] == bytes.fromhex("E000E4DC00E2") and raw[39:42] == bytes.fromhex("B000EA")
    assert raw[42:46] == bytes.fromhex("BE823A1A") and raw[46] == crc8(raw[:46])
    (frame,) = decode_all(LDS02Codec(), raw)
    assert (frame.speed, frame.start_angle, frame.end_angle, frame.timestamp_ms) == (
        2152,
        32427,
        33470,
        6714,
    )
    assert frame.distances_mm[0] == 224 and frame.confidences[0] == 228 and frame.plausible
    a = frame.point_angles_deg()
    # (33470 - 32427) = 1043; 1043 // 11 = 94 → 0.94° (not 0.948): the last point is 334.61°
    assert a[1] - a[0] == pytest.approx(0.94) and a[-1] == pytest.approx(334.61)
    assert "start=324.27°" in repr(frame)


def test_point_angles_wrap_at_360() -> None:
    a = point_angles_deg(35500, (35500 + 11 * STEP) % 36000)
    assert a[0] == pytest.approx(355.0) and a[-1] == pytest.approx((355.0 + 11 * 0.94) - 360.0)
    assert (a >= 0).all() and (a < 360).all()


def test_transform_to_the_centre_of_rotation() -> None:
    angle, r = to_rotation_centre(np.array([10.0, 10.0]), np.array([1000.0, 0.0]))
    x, y = 1000 + 5.9, 1000 * 0.11923 - 20.14
    assert r[0] == pytest.approx(math.hypot(x, y)) and r[1] == 0.0
    assert angle[0] == pytest.approx(350.0 + math.degrees(math.atan(y / x)) * math.pi / 3.14159)
    assert angle[1] == pytest.approx(350.0)


def test_frame_validation_and_ver_len_variants() -> None:
    with pytest.raises(ValueError):
        encode_frame(2162, 0, [0] * 11, [0] * 12, 100, 0)
    with pytest.raises(ValueError):
        LDS02Frame(2162, 0, (0,) * 12, (256,) + (0,) * 11, 100, 0)
    with pytest.raises(ValueError):
        LDS02Frame(2162, 0, (0,) * 12, (0,) * 12, 100, 0, ver_len=0x2D)
    alt = encode_frame(2162, 0, [500] * 12, [9] * 12, 11 * STEP, 0, ver_len=0xEC)
    (frame,) = decode_all(LDS02Codec(), alt)
    assert frame.ver_len == 0xEC and frame.encode() == alt


# -- codec: whole, split, junk, errors -------------------------------------------------------------
@pytest.mark.parametrize("chunk", [None, 1, 5, 46, 48, 200])
def test_decodes_whole_and_in_chunks(chunk: int | None) -> None:
    raw = frames_from(0, 40)
    frames = decode_all(LDS02Codec(), b"".join(raw), chunk)
    assert [f.encode() for f in frames] == raw


def test_resyncs_through_junk_and_bad_crc_as_the_ld08_parser() -> None:
    raw = frames_from(1000, 10)
    bad = bytearray(raw[3])
    bad[10] ^= 0x01
    junk = [b"\x00\x54", b"\x54\x2c" + bytes(10), bytes(range(256)), b"\x54"]
    stream = (
        b"".join(f + junk[i % 4] for i, f in enumerate(raw[:3])) + bytes(bad) + b"".join(raw[4:])
    )
    codec = LDS02Codec()
    got = decode_all(codec, stream)
    assert [f.encode() for f in got] == raw[:3] + raw[4:]
    assert codec.counters.crc_errors >= 2 and codec.counters.garbage_bytes > 0
    assert [f.encode() for f in decode_all(LDS02Codec(), stream, 1)] == raw[:3] + raw[4:]


def test_implausible_frame_is_counted_and_skipped() -> None:
    wide = encode_frame(2162, 0, [500] * 12, [9] * 12, 3000, 0)  # 30° in 12 samples at 2162°/s
    codec = LDS02Codec()
    assert decode_all(codec, wide + frames_from(0, 1)[0]) and codec.counters.implausible_frames == 1
    assert codec.counters.frames == 1


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=600), chunk=st.integers(1, 64))
def test_fuzz_arbitrary_bytes_give_frames_or_nothing(data: bytes, chunk: int) -> None:
    codec = LDS02Codec()
    for f in decode_all(codec, data, chunk):
        assert isinstance(f, LDS02Frame) and len(f.encode()) == FRAME_SIZE
    assert codec.buffered < FRAME_SIZE


frame_st = st.builds(
    lambda s, d, c: encode_frame(2162, s, d, c, (s + 11 * STEP) % 36000, 0),
    st.integers(0, 35999),
    st.lists(st.integers(0, 0xFFFF), min_size=12, max_size=12),
    st.lists(st.integers(0, 255), min_size=12, max_size=12),
)


@settings(max_examples=200, deadline=None)
@given(
    frames=st.lists(frame_st, min_size=1, max_size=8),
    junk=st.lists(
        st.binary(max_size=50).map(lambda b: b.replace(b"\x54", b"")), min_size=8, max_size=8
    ),
    chunk=st.integers(1, 100),
)
def test_fuzz_frames_between_junk_all_come_back(
    frames: list[bytes], junk: list[bytes], chunk: int
) -> None:
    stream = b"".join(j + f for j, f in zip(junk, frames, strict=False))
    whole = decode_all(LDS02Codec(), stream)
    split = decode_all(LDS02Codec(), stream, chunk)
    assert [f.encode() for f in whole] == [f.encode() for f in split] == frames


# -- assembler ---------------------------------------------------------------------------------
def assemble(raw: list[bytes], t0: float = 100.0) -> tuple[list[Scan], LDS02Assembler]:
    asm = LDS02Assembler()
    scans: list[Scan] = []
    for i, f in enumerate(decode_all(LDS02Codec(), b"".join(raw))):
        scans += asm.add(f, t0 + (i + 1) * 12 / 2300 + 47 * 10 / 115200)
    return scans, asm


def test_revolutions_split_on_the_angle_wrap() -> None:
    scans, asm = assemble(frames_from(0, 34 * 3 + 5))  # 383 points a revolution, ~32 frames
    assert (
        len(scans) == 3
        and asm.counters.missing_points == 0
        and asm.counters.partial_revolutions == 0
    )
    for s in scans:
        raw_first = s.points.angles[0] if s.points else None
        assert raw_first is not None and len(s.points) in (382, 383, 384)  # type: ignore[arg-type]
        assert s.rpm == pytest.approx(2162 / 6, rel=1e-6) and len(s) == 360
        assert s.range_min == pytest.approx(0.16) and s.range_max == pytest.approx(8.0)
    # the stamps run on: each revolution starts 383 samples after the previous one
    assert scans[1].stamp - scans[0].stamp == pytest.approx(360 / 2162, abs=2e-3)


def test_a_stalled_sensor_cannot_grow_a_revolution_without_bound() -> None:
    # found by benchmarks/fuzz_all.py: speed-0 frames at one angle are plausible, the angle
    # never wraps, and the frames came faster than a revolution's time: held forever
    asm = LDS02Assembler()
    frame = LDS02Frame(0, 9000, (700,) * 12, (90,) * 12, 9000, 1)
    scans = []
    for k in range(2000):
        scans += asm.add(frame, 1_700_000_000.0 + k * 0.004)
        assert len(asm._angles) < LDS02Assembler.MAX_POINTS
    assert len(scans) == 2000 * 12 // LDS02Assembler.MAX_POINTS - 1  # the first: a partial one
    assert asm.counters.partial_revolutions == 1


def test_leading_partial_revolution_is_dropped() -> None:
    scans, asm = assemble(frames_from(18000, 50))
    assert asm.counters.partial_revolutions == 1 and len(scans) == 1


def test_binning_nearest_point_wins_zero_means_no_return_empty_is_nan() -> None:
    def dist(f: int) -> list[int]:
        if f == 5:
            return [0] * 12  # no return for the whole frame
        if f == 9:
            return [2000, 500] + [2000] * 10
        return [2000] * 12

    frames = frames_from(0, 33, dist)
    del frames[20]  # lost on the line: ~11° without any point
    scans, asm = assemble(frames)
    s = scans[0]
    pts = s.points
    assert pts is not None
    beams = np.rint(np.degrees(pts.angles)).astype(int) % 360
    for b in range(360):
        here = pts.ranges[beams == b]
        hit = here[here > 0]
        if hit.size:
            assert s.ranges[b] == hit.min()
        elif here.size:
            assert s.ranges[b] == 0.0
        else:
            assert np.isnan(s.ranges[b])
    # zero points carry no shift, so ~6° of them fall under shifted hits from other frames
    assert (s.ranges == 0).sum() >= 3 and np.isnan(s.ranges).sum() >= 10
    assert asm.counters.missing_points == 12
    near = pts.ranges[np.argmin(np.where(pts.ranges > 0, pts.ranges, 99))]
    assert near == pytest.approx(math.hypot(505.9, 500 * 0.11923 - 20.14) / 1000, abs=1e-6)


# -- driver on a real PTY ------------------------------------------------------------------------
async def play(pty: PtyDevice, data: bytes, chunks: int, pause: float = 0.003) -> None:
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.choice(np.arange(1, len(data)), size=chunks, replace=False))
    for part in np.split(np.frombuffer(data, dtype=np.uint8), cuts):
        pty.write(part.tobytes())
        await asyncio.sleep(pause)


@pytest.mark.timeout(30)
async def test_driver_survives_junk_lost_bytes_stall_and_port_loss(tmp_path: Path) -> None:
    path = tmp_path / "lds02"
    pty = PtyDevice(path, lambda data: None)
    pty.open()
    scans: list[Scan] = []
    driver = LDS02Driver(
        str(path), on_scan=scans.append, stall_timeout_s=0.3, backoff_s=(0.05, 0.2)
    )
    task = asyncio.create_task(driver.run())
    raw = frames_from(0, 34 * 4)
    raw[40] = raw[40][:30] + raw[40][31:]  # a byte lost on the line
    raw[70] = raw[70] + b"\x54\x2c\x01\x02junk"
    try:
        await wait_for(lambda: driver.connected, timeout=10)
        await play(pty, b"".join(raw), chunks=300)
        await wait_for(lambda: len(scans) >= 3, timeout=10)
        await asyncio.sleep(0.5)  # stalled: reported, not fatal
        assert driver.status()["stalls"] >= 1 and driver.connected
        pty.unplug()
        await wait_for(lambda: not driver.connected, timeout=10)
        pty.plug()
        await wait_for(lambda: driver.connected, timeout=10)
        n = len(scans)
        await play(pty, b"".join(frames_from(0, 34 * 3)), chunks=200)
        await wait_for(lambda: len(scans) >= n + 2, timeout=10)
        status = driver.status()
    finally:
        await driver.stop()
        await task
        pty.close()
    assert (
        status["reconnects"] >= 1 and status["crc_errors"] >= 1 and status["missing_points"] >= 12
    )
    assert all(np.nanmax(s.ranges) < 1.1 for s in scans)
