"""OpenCR driver cycle latency: the 20 Hz read of 10..181 (172 bytes), request to reply.

    .venv/bin/python benchmarks/bench_opencr.py [--cycles 300] [--period 0.05] [--in-process]

Runs the byte-level OpenCR emulator (``python -m firmware_sim --opencr-link``, a separate
process by default, as a real board would be; ``--in-process`` shares the driver's event
loop) and the OpenCRDriver against it over a PTY, with its heartbeat and cmd_vel traffic.
Prints the machine, the command, then median / p95 / p99 of the read round trip (the
driver's ``await client.read(200, 10, 172)``), the sample rate achieved, and error counts.
``--period 0`` reads back to back (the link's throughput limit instead of the node's rate).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import shlex
import sys
import tempfile
import time
from pathlib import Path

from _machine import machine_line

from drivers.health import percentiles
from drivers.opencr.driver import OpenCRDriver


async def wait_for_path(path: Path, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"emulator did not create {path}")
        await asyncio.sleep(0.05)


@contextlib.asynccontextmanager
async def emulator(link: Path, in_process: bool):  # type: ignore[no-untyped-def]
    if in_process:
        from firmware_sim.emulator import EmulatedRobot, EmulatorConfig

        async with EmulatedRobot(EmulatorConfig(opencr_link=link)):
            yield
        return
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "firmware_sim", "--opencr-link", str(link),
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.DEVNULL,
    )  # fmt: skip
    try:
        await wait_for_path(link)
        yield
    finally:
        proc.terminate()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(proc.wait(), 5)
        if proc.returncode is None:
            proc.kill()
            await proc.wait()


async def measure(cycles: int, period: float, in_process: bool) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "opencr"
        async with emulator(link, in_process):
            driver = OpenCRDriver(str(link), read_period_s=period)
            task = asyncio.create_task(driver.run())
            try:
                while len(driver.read_latencies_s) < 5:  # warm-up: connection, first reads
                    if task.done():
                        task.result()  # raises what ended the driver
                        raise RuntimeError(f"driver stopped: {driver.status()['last_error']}")
                    await asyncio.sleep(0.05)
                driver.read_latencies_s.clear()
                t0, n0 = time.monotonic(), driver.counters.samples
                driver.set_velocity(0.1, 0.3)
                while len(driver.read_latencies_s) < cycles and not task.done():
                    driver.set_velocity(0.1, 0.3)  # cmd_vel traffic, as a teleop would send
                    await asyncio.sleep(0.1)
                elapsed = time.monotonic() - t0
                rate = (driver.counters.samples - n0) / elapsed
                status = driver.status()
            finally:
                await driver.stop()
                await task
    lat = percentiles(list(driver.read_latencies_s)[:cycles], scale=1000)
    print(f"read 10..181 round trip over {cycles} cycles: median {lat['p50']:.2f} ms, "
          f"p95 {lat['p95']:.2f} ms, p99 {lat['p99']:.2f} ms")  # fmt: skip
    print(f"sample rate {rate:.1f} Hz (period {period * 1000:.0f} ms); heartbeats "
          f"{status['heartbeats']}, cmd_vel writes {status['cmd_vel_writes']}")  # fmt: skip
    c, link_c = status["counters"], status["link"]
    print(f"errors: timeouts {c['timeouts']}, protocol {c['protocol_errors']}, "
          f"client retries {link_c.get('retries', 0)}, crc {link_c.get('crc_errors', 0)}")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument(
        "--period", type=float, default=0.05, help="read period s (0: back to back)"
    )
    parser.add_argument("--in-process", action="store_true", help="emulator in the same event loop")
    args = parser.parse_args()
    print(machine_line(python=True))
    print(f"command: {shlex.join([Path(sys.executable).name, *sys.argv])}")
    print(
        f"emulator: {'in-process' if args.in_process else 'separate process'} (python -m firmware_sim)"
    )
    asyncio.run(measure(args.cycles, args.period, args.in_process))


if __name__ == "__main__":
    main()
