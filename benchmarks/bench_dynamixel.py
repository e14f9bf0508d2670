"""DYNAMIXEL Protocol 2.0 codec throughput: encode and decode rates, median of several repeats.

    .venv/bin/python benchmarks/bench_dynamixel.py [--repeats 7] [--seconds 0.3]

Cases: the OpenCR 20 Hz read reply (addresses 10..181: 172 data bytes, 183 on the wire), a read
request (14 bytes), a ping (10 bytes) and an empty write status (11 bytes). Decoding is measured
one packet per feed (as replies arrive) and as a stream of 100 packets per feed.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from collections.abc import Callable

from _machine import command_line, machine_line

from drivers.dynamixel import protocol as dxl

OPENCR_ID = 200
OPENCR_READ_LENGTH = 172  # addresses 10..181, docs/protocols/opencr.md §4


def rate(fn: Callable[[], None], ops_per_call: int, seconds: float) -> float:
    """Operations per second of ``fn`` over about ``seconds``."""
    calls = 0
    start = time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return calls * ops_per_call / elapsed


def cases() -> dict[str, tuple[Callable[[], bytes], bytes]]:
    reply_data = bytes(range(OPENCR_READ_LENGTH))
    return {
        "opencr_read_reply_183B": (
            lambda: dxl.encode_status(OPENCR_ID, 0, reply_data),
            dxl.encode_status(OPENCR_ID, 0, reply_data),
        ),
        "read_request_14B": (lambda: dxl.read(OPENCR_ID, 10, 172), dxl.read(OPENCR_ID, 10, 172)),
        "ping_10B": (lambda: dxl.ping(1), dxl.ping(1)),
        "write_status_11B": (lambda: dxl.encode_status(1), dxl.encode_status(1)),
    }


def bench_case(
    encode: Callable[[], bytes], wire: bytes, repeats: int, seconds: float
) -> dict[str, float]:
    decoder = dxl.PacketDecoder()

    def decode_one() -> None:
        decoder.feed(wire)
        decoder.next()

    stream = wire * 100

    def decode_stream() -> None:
        decoder.feed(stream)
        for _ in decoder:
            pass

    out = {}
    for name, fn, ops in (
        ("encode", lambda: encode() and None, 1),
        ("decode", decode_one, 1),
        ("decode_stream", decode_stream, 100),
    ):
        out[name] = statistics.median(rate(fn, ops, seconds) for _ in range(repeats))
    assert decoder.counters.errors == 0
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=0.3, help="per measurement")
    args = parser.parse_args()
    print(machine_line())
    print(f"python:  {platform.python_implementation()} {platform.python_version()}")
    print(command_line())
    print(f"median of {args.repeats} runs of {args.seconds} s each\n")
    print(f"{'case':<24} {'op':<14} {'packets/s':>12} {'MB/s':>8}")
    for name, (encode, wire) in cases().items():
        for op, pps in bench_case(encode, wire, args.repeats, args.seconds).items():
            print(f"{name:<24} {op:<14} {pps:>12,.0f} {pps * len(wire) / 1e6:>8.2f}")


if __name__ == "__main__":
    main()
