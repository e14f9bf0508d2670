"""SerialLink on a real PTY: the read timeout (a loop timer kept across reads) and the consumer."""

from __future__ import annotations

import asyncio
import os
import tty

import pytest

from drivers.serial_io import PortClosedError, SerialLink, open_serial


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    name = os.ttyname(slave)
    yield master, name
    os.close(slave)
    os.close(master)


async def _open(name: str) -> SerialLink:
    return await open_serial(name, 115200)


async def test_read_times_out_then_returns_bytes(pty_pair) -> None:
    master, name = pty_pair
    link = await _open(name)
    try:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        assert await link.read(0.05) == b""
        assert 0.04 <= loop.time() - t0 < 1.0
        os.write(master, b"abc")
        data = b""
        while len(data) < 3:
            data += await link.read(1.0)
        assert data == b"abc"
        # the timer left pending by the read that got bytes is moved on, not fired early,
        # and a shorter timeout than the pending timer's is honoured
        t0 = loop.time()
        assert await link.read(0.3) == b""
        assert loop.time() - t0 >= 0.29
        os.write(master, b"d")
        assert await link.read(5.0) == b"d"
        t0 = loop.time()
        assert await link.read(0.02) == b""
        assert loop.time() - t0 < 1.0
    finally:
        await link.aclose()


async def test_consumer_gets_buffered_then_new_bytes_and_its_error_is_raised(pty_pair) -> None:
    master, name = pty_pair
    link = await _open(name)
    try:
        os.write(master, b"early")
        for _ in range(100):  # wait until the transport buffered them
            if link.counters.bytes_in >= 5:
                break
            await asyncio.sleep(0.01)
        got: list[bytes] = []
        link.set_consumer(got.append)
        assert b"".join(got) == b"early"
        os.write(master, b"late")
        while b"".join(got) != b"earlylate":
            assert await link.read(0.05) == b""  # reads only wait while a consumer takes the bytes

        def broken(data: bytes) -> None:
            raise ValueError("consumer bug")

        link.set_consumer(broken)
        os.write(master, b"x")
        with pytest.raises(ValueError, match="consumer bug"):
            for _ in range(100):
                await link.read(0.05)
        os.write(master, b"y")  # the failed consumer was dropped: bytes are buffered again
        data = b""
        while not data.endswith(b"y"):
            data += await link.read(1.0)
    finally:
        await link.aclose()


async def test_read_raises_once_closed(pty_pair) -> None:
    _, name = pty_pair
    link = await _open(name)
    link.set_consumer(lambda data: None)
    await link.aclose()
    with pytest.raises(PortClosedError):
        await link.read(0.05)
