"""LDS-01 codec, assembler and driver (docs/protocols/lds.md): bytes whole, split, in junk, fuzzed;
revolutions with lost packets; the driver on a real PTY through junk, stalls and port loss."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from lidar_helpers import decode_all
from waiting import wait_for

from drivers.lds01 import (
    PACKET_SIZE,
    LDS01Assembler,
    LDS01Codec,
    LDS01Driver,
    LDS01Packet,
    checksum_a,
    encode_packet,
    reading_angle_deg,
)
from drivers.scan import Scan
from firmware_sim.pty import PtyDevice


def revolution_bytes(rev: int = 0, speed: int = 3000) -> list[bytes]:
    """60 packets whose range of reading k is 1000 + k + rev mm, intensity 2000 + k."""
    out = []
    for n in range(60):
        k = [6 * n + j for j in range(6)]
        out.append(encode_packet(n, speed, [1000 + x + rev for x in k], [2000 + x for x in k]))
    return out


def assemble(packets: list[tuple[LDS01Packet, float]]) -> tuple[list[Scan], LDS01Assembler]:
    asm = LDS01Assembler()
    scans: list[Scan] = []
    for p, t in packets:
        scans += asm.add(p, t)
    return scans, asm


# -- codec ------------------------------------------------------------------------------------
def test_packet_layout_and_checksum_variant_a() -> None:
    raw = encode_packet(
        5, 3012, [100, 200, 300, 400, 500, 3500], [7, 8, 9, 10, 11, 65535], [1, 2, 3, 4, 5, 6]
    )
    assert len(raw) == PACKET_SIZE and raw[0] == 0xFA and raw[1] == 0xA5
    assert raw[2:4] == (3012).to_bytes(2, "little")
    assert raw[4:10] == bytes.fromhex("0700 6400 0100")  # intensity, range, reserved of reading 0
    # §4 (a): both bytes are the one's complement of the byte sum of bytes 0..39
    assert raw[40] == raw[41] == (~sum(raw[:40])) & 0xFF == checksum_a(raw)
    p = LDS01Packet(
        5, 3012, (7, 8, 9, 10, 11, 65535), (100, 200, 300, 400, 500, 3500), (1, 2, 3, 4, 5, 6)
    )
    assert p.encode() == raw and p.rpm == pytest.approx(301.2)
    assert "index=0xA5" in repr(p) and raw.hex(" ") in repr(p)


def test_packet_validates_its_fields() -> None:
    with pytest.raises(ValueError):
        encode_packet(60, 3000, [0] * 6, [0] * 6)
    with pytest.raises(ValueError):
        encode_packet(0, 3000, [70000] + [0] * 5, [0] * 6)
    with pytest.raises(ValueError):
        LDS01Packet(0, 3000, (0,) * 5, (0,) * 6)
    with pytest.raises(ValueError, match="checksum mode"):
        LDS01Codec("sometimes")  # type: ignore[arg-type]


@pytest.mark.parametrize("mode", ["count", "strict", "off"])
@pytest.mark.parametrize("chunk", [None, 1, 7, 41, 43, 100])
def test_decodes_whole_and_in_chunks(mode: str, chunk: int | None) -> None:
    data = (
        b"".join(revolution_bytes()) + revolution_bytes(1)[0]
    )  # a trailing 0xFA confirms the last
    codec = LDS01Codec(mode)  # type: ignore[arg-type]
    packets = decode_all(codec, data, chunk)
    # "off" confirms a packet by the next 0xFA, so the trailing one waits; the others check it
    assert [p.index for p in packets] == list(range(60)) + ([] if mode == "off" else [0])
    assert packets[7].ranges_mm == tuple(1000 + 42 + j for j in range(6))
    assert all(p.checksum_ok for p in packets)
    assert codec.counters.garbage_bytes == 0 and codec.counters.checksum_errors == 0


def test_resyncs_through_junk_including_false_starts() -> None:
    pk = revolution_bytes()
    junk = [
        b"\x00\x01\x02",
        b"\xfa",  # lone sync
        b"\xfa\x10",  # sync + impossible index
        b"\xfa\xa3" + bytes(20),  # false start, cut short by the next real packet
        bytes(range(256)),
        b"\xfa\xdb" + bytes(60),  # false start longer than a packet
    ]
    stream = b"".join(p + junk[i % len(junk)] for i, p in enumerate(pk)) + pk[0]
    for mode in ("count", "strict"):
        codec = LDS01Codec(mode)  # type: ignore[arg-type]
        got = [p.index for p in decode_all(codec, stream)]
        assert got[:60] == list(range(60)), mode
        assert codec.counters.garbage_bytes > 0
    assert [p.index for p in decode_all(LDS01Codec(), stream, chunk=1)][:60] == list(range(60))


def test_checksum_modes() -> None:
    pk = revolution_bytes()
    bad = bytearray(pk[3])
    bad[6] ^= 0x40  # corrupt a range byte: the checksum no longer matches
    stream = pk[2] + bytes(bad) + pk[4] + pk[5]
    strict = LDS01Codec("strict")
    assert [p.index for p in decode_all(strict, stream)] == [2, 4, 5]
    assert strict.counters.checksum_errors == 1 and strict.counters.dropped_packets == 1
    count = LDS01Codec("count")
    got = decode_all(count, stream)
    assert [p.index for p in got] == [2, 3, 4, 5]  # 3 kept: the stream is aligned after it
    assert not got[1].checksum_ok and count.counters.checksum_errors == 1
    off = LDS01Codec("off")  # 5 waits for a following 0xFA
    assert [p.index for p in decode_all(off, stream)] == [
        2,
        3,
        4,
    ] and off.counters.checksum_errors == 0


def test_count_mode_takes_a_wrong_checksum_only_when_the_stream_stays_aligned() -> None:
    pk = revolution_bytes()
    other = bytearray(pk[3])
    other[40:42] = b"\x12\x34"  # e.g. a unit using another checksum (§4 variant b)
    codec = LDS01Codec("count")
    assert [p.index for p in decode_all(codec, pk[2] + bytes(other) + pk[4])] == [2, 3, 4]
    assert codec.counters.checksum_errors == 1
    # the same packet followed by junk is not trusted
    codec = LDS01Codec("count")
    assert [p.index for p in decode_all(codec, pk[2] + bytes(other) + b"\x00" + pk[4] + pk[5])] == [
        2,
        4,
        5,
    ]


def test_dropped_bytes_cost_only_the_damaged_packet() -> None:
    pk = revolution_bytes()
    damaged = pk[10][:20] + pk[10][21:]  # one byte lost on the line
    stream = b"".join(pk[:10]) + damaged + b"".join(pk[11:]) + pk[0]
    codec = LDS01Codec()
    got = [p.index for p in decode_all(codec, stream)]
    assert got == [i for i in range(60) if i != 10] + [0]


def test_buffer_is_bounded_when_nobody_drains() -> None:
    codec = LDS01Codec(max_buffer=1000)
    for _ in range(10):
        codec.feed(bytes(500))
    assert codec.buffered == 1000 and codec.counters.overflows == 4000


# -- hypothesis -----------------------------------------------------------------------------
packet_st = st.builds(
    lambda n, s, r, i: encode_packet(n, s, r, i),
    st.integers(0, 59),
    st.integers(0, 0xFFFF),
    st.lists(st.integers(0, 0xFFFF), min_size=6, max_size=6),
    st.lists(st.integers(0, 0xFFFF), min_size=6, max_size=6),
)


@settings(max_examples=300, deadline=None)
@given(
    data=st.binary(max_size=600),
    mode=st.sampled_from(["count", "strict", "off"]),
    chunk=st.integers(1, 64),
)
def test_fuzz_arbitrary_bytes_give_packets_or_nothing(data: bytes, mode: str, chunk: int) -> None:
    codec = LDS01Codec(mode)  # type: ignore[arg-type]
    for p in decode_all(codec, data, chunk):
        assert isinstance(p, LDS01Packet) and len(p.encode()) == PACKET_SIZE
    assert codec.buffered <= PACKET_SIZE  # never more than one candidate waiting


@settings(max_examples=200, deadline=None)
@given(
    packets=st.lists(packet_st, min_size=1, max_size=8),
    junk=st.lists(
        st.binary(max_size=50).map(lambda b: b.replace(b"\xfa", b"")), min_size=8, max_size=8
    ),
    chunk=st.integers(1, 100),
)
def test_fuzz_packets_between_junk_all_come_back(
    packets: list[bytes], junk: list[bytes], chunk: int
) -> None:
    stream = b"".join(j + p for j, p in zip(junk, packets, strict=False)) + b"\xfa"
    whole = decode_all(LDS01Codec(), stream)
    split = decode_all(LDS01Codec(), stream, chunk)
    assert [p.encode() for p in whole] == [p.encode() for p in split] == packets


# -- assembler ------------------------------------------------------------------------------
def timed(
    packets: list[bytes], t0: float = 1000.0, rpm: float = 300.0
) -> list[tuple[LDS01Packet, float]]:
    codec = LDS01Codec("off")
    decoded = decode_all(codec, b"".join(packets) + b"\xfa")
    dt = 60 / rpm / 360
    period = 60 / rpm
    return [
        (p, t0 + (6 * p.index + 5) * dt + 42 * 10 / 230400 + period * (i // 60))
        for i, p in enumerate(decoded)
    ]


def test_revolution_maps_reading_k_to_beam_359_minus_k() -> None:
    scans, asm = assemble(timed(revolution_bytes()))
    assert len(scans) == 1 and asm.counters.missing_packets == 0
    s = scans[0]
    k = np.arange(360)
    beams = np.array([reading_angle_deg(int(x)) for x in k])
    assert np.allclose(s.ranges[beams], (1000 + k) / 1000.0)
    assert np.array_equal(s.intensities[beams], 2000 + k)
    assert s.range_min == pytest.approx(0.12) and s.range_max == pytest.approx(3.5)
    assert s.rpm == pytest.approx(300.0, rel=1e-6) and s.first_beam == 359
    assert s.stamp == pytest.approx(1000.0, abs=1e-6)  # reading 0's time, recovered from arrivals


def test_missing_packet_leaves_its_six_beams_nan_and_keeps_the_revolution() -> None:
    pk = revolution_bytes()
    pk[30] = pk[30][:25]  # cut short: checksum wrong and misaligned, dropped by the codec
    del pk[17]
    scans, asm = assemble(timed(pk))
    assert len(scans) == 1
    s = scans[0]
    lost = [359 - (6 * n + j) for n in (17, 30) for j in range(6)]
    assert np.isnan(s.ranges[lost]).all() and np.isnan(s.intensities[lost]).all()
    assert np.isfinite(np.delete(s.ranges, lost)).all()
    assert asm.counters.missing_packets == 2


def test_revolution_boundaries_on_wrap_last_packet_and_time_gap() -> None:
    r0, r1, r2 = revolution_bytes(0), revolution_bytes(1), revolution_bytes(2)
    # r0 without its last packet: the wrap to r1's packet 0 closes it
    packets = timed(r0[:59], t0=1000.0) + timed(r1, t0=1000.2)
    scans, asm = assemble(packets)
    assert len(scans) == 2 and asm.counters.missing_packets == 1
    assert scans[0].ranges[359] == pytest.approx(1.0) and scans[1].ranges[359] == pytest.approx(
        1.001
    )
    # packets 0..9, then 20..59 of a revolution 5 s later: not merged
    packets = timed(r0[:10], t0=1000.0) + timed(r2[20:], t0=1005.0)
    scans, asm = assemble(packets)
    assert len(scans) == 2 and asm.counters.missing_packets == 50 + 20


def test_leading_partial_revolution_is_dropped() -> None:
    packets = timed(revolution_bytes(0)[25:], t0=1000.0) + timed(revolution_bytes(1), t0=1000.2)
    scans, asm = assemble(packets)
    assert len(scans) == 1 and asm.counters.partial_revolutions == 1
    assert np.isfinite(scans[0].ranges).all()


def test_stamp_is_the_least_delayed_estimate_and_speed_the_mean() -> None:
    pk = [encode_packet(n, 2900 + 4 * (n % 2), [1000] * 6, [1] * 6) for n in range(60)]
    packets = timed(pk, t0=50.0, rpm=290.2)
    rng = np.random.default_rng(3)
    delayed = [(p, t + float(rng.uniform(0.001, 0.05))) for p, t in packets]
    delayed[33] = (packets[33][0], packets[33][1] + 0.0001)
    scans, _ = assemble(delayed)
    assert scans[0].rpm == pytest.approx(290.2, rel=1e-6)
    assert scans[0].stamp == pytest.approx(50.0001, abs=2e-6)


# -- driver on a real PTY -----------------------------------------------------------------------
class ScriptedLDS:
    """A PTY that plays prepared bytes after each 'b', at about the real pace."""

    def __init__(self, path: Path, script: Callable[[int], list[bytes]]) -> None:
        self.pty = PtyDevice(path, self._on_data)
        self.script = script
        self.received = bytearray()
        self.starts = 0
        self._task: asyncio.Task[None] | None = None

    def _on_data(self, data: bytes) -> None:
        self.received += data
        for _ in range(data.count(b"b")):
            self.starts += 1
            if self._task is None or self._task.done():
                self._task = asyncio.get_running_loop().create_task(
                    self._play(self.script(self.starts))
                )

    async def _play(self, chunks: list[bytes]) -> None:
        for c in chunks:
            self.pty.write(c)
            await asyncio.sleep(0.002)

    async def aclose(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)
        self.pty.close()


def damaged_stream(revs: int) -> list[bytes]:
    """Revolutions with junk between packets, a packet missing a byte, and random splits."""
    rng = np.random.default_rng(7)
    data = bytearray()
    for r in range(revs):
        for n, p in enumerate(revolution_bytes(r)):
            if n == 10:
                p = p[:5] + p[6:]  # dropped byte
            data += p
            if n % 7 == 3:
                junk = bytes(rng.integers(0, 256, int(rng.integers(1, 30)), dtype=np.uint8))
                data += junk.replace(b"\xfa", b"")  # false starts: see test_resyncs_through_junk
    data += revolution_bytes()[0]
    cuts = np.sort(rng.choice(np.arange(1, len(data)), size=len(data) // 25, replace=False))
    return [bytes(c) for c in np.split(np.frombuffer(bytes(data), dtype=np.uint8), cuts)]


@pytest.mark.timeout(30)
async def test_driver_sends_b_assembles_through_damage_and_sends_e(tmp_path: Path) -> None:
    dev = ScriptedLDS(tmp_path / "lds", lambda start: damaged_stream(4))
    dev.pty.open()
    scans: list[Scan] = []
    driver = LDS01Driver(str(tmp_path / "lds"), on_scan=scans.append)
    task = asyncio.create_task(driver.run())
    try:
        await wait_for(lambda: len(scans) >= 4, timeout=10)
        status = driver.status()
    finally:
        await driver.stop()
        await task
        await dev.aclose()
    assert dev.received.startswith(b"b") and dev.received.endswith(b"e")
    for r, s in enumerate(scans[:4]):
        lost = [359 - (60 + j) for j in range(6)]  # packet 10
        assert np.isnan(s.ranges[lost]).all()
        good = np.delete(np.arange(360), lost)
        assert np.allclose(s.ranges[good], (1000 + (359 - good) + r) / 1000.0)
    assert status["missing_packets"] == 4 and status["garbage_bytes"] > 0 and status["connected"]


@pytest.mark.timeout(30)
async def test_driver_resends_b_when_the_stream_stalls(tmp_path: Path) -> None:
    # the first 'b' yields one revolution then silence; the next 'b' streams again
    dev = ScriptedLDS(tmp_path / "lds", lambda start: revolution_bytes(start))
    dev.pty.open()
    scans: list[Scan] = []
    driver = LDS01Driver(str(tmp_path / "lds"), on_scan=scans.append, stall_timeout_s=0.3)
    task = asyncio.create_task(driver.run())
    try:
        await wait_for(lambda: len(scans) >= 3, timeout=10)
    finally:
        await driver.stop()
        await task
        await dev.aclose()
    assert dev.starts >= 3 and driver.status()["stalls"] >= 2 and driver.start_commands >= 3
    assert [round(float(s.ranges[359]), 3) for s in scans[:3]] == [1.001, 1.002, 1.003]


@pytest.mark.timeout(30)
async def test_driver_reconnects_when_the_port_disappears_and_returns(tmp_path: Path) -> None:
    path = tmp_path / "lds"
    dev = ScriptedLDS(path, lambda start: [p for _ in range(200) for p in revolution_bytes(start)])
    driver_scans: list[Scan] = []
    driver = LDS01Driver(str(path), on_scan=driver_scans.append, backoff_s=(0.05, 0.2))
    task = asyncio.create_task(driver.run())
    try:
        await asyncio.sleep(0.3)  # port missing at first: the driver keeps trying
        assert driver.status()["open_failures"] >= 1 and not driver.connected
        dev.pty.open()
        await wait_for(lambda: len(driver_scans) >= 2, timeout=10)
        dev.pty.unplug()
        await wait_for(lambda: not driver.connected, timeout=10)
        n = len(driver_scans)
        dev.pty.plug()
        await wait_for(lambda: len(driver_scans) >= n + 2, timeout=10)
        status = driver.status()
    finally:
        await driver.stop()
        await task
        await dev.aclose()
    assert status["reconnects"] >= 1 and status["connected"] and dev.starts >= 2
    assert "closed" in (status["last_error"] or "") or status["open_failures"] >= 1


@pytest.mark.timeout(10)
async def test_a_failing_callback_does_not_stop_the_driver(tmp_path: Path) -> None:
    dev = ScriptedLDS(
        tmp_path / "lds",
        lambda start: [p for r in range(3) for p in revolution_bytes(r)] + [b"\xfa"],
    )
    dev.pty.open()
    seen: list[Scan] = []

    def bad(scan: Scan) -> None:
        seen.append(scan)
        raise RuntimeError("consumer bug")

    driver = LDS01Driver(str(tmp_path / "lds"), on_scan=bad)
    task = asyncio.create_task(driver.run())
    try:
        await wait_for(lambda: len(seen) >= 3, timeout=10)
    finally:
        await driver.stop()
        await task
        await dev.aclose()
    assert driver.status()["callback_errors"] >= 3
