"""The asyncio LDS-02 (LD08) driver: the serial lidar base (drivers/serial_lidar.py) with the
LD08's codec and assembler; the sensor takes no commands (docs/protocols/lds.md §5)."""

from __future__ import annotations

import time
from collections.abc import Callable

from drivers.health import BACKOFF_INITIAL_S, BACKOFF_MAX_S
from drivers.lds02.assembler import LDS02Assembler
from drivers.lds02.codec import BAUDRATE, LDS02Codec
from drivers.serial_lidar import ScanCallback, SerialLidarDriver

__all__ = ["LDS02Driver"]


class LDS02Driver(SerialLidarDriver):
    """Asyncio LDS-02 driver: ``await run()`` until ``await stop()``; scans go to ``on_scan``.

    The LD08 takes no commands, so a stalled stream is only reported (``stalls`` in
    :meth:`status`); a vanished port is reopened with backoff.
    """

    codec: LDS02Codec
    assembler: LDS02Assembler

    def __init__(
        self,
        path: str,
        *,
        baudrate: int = BAUDRATE,
        on_scan: ScanCallback | None = None,
        frame_id: str = "base_scan",
        clock: Callable[[], float] = time.time,
        stall_timeout_s: float = 1.0,
        backoff_s: tuple[float, float] = (BACKOFF_INITIAL_S, BACKOFF_MAX_S),
    ) -> None:
        super().__init__(
            path,
            codec=LDS02Codec(),
            assembler=LDS02Assembler(frame_id=frame_id),
            baudrate=baudrate,
            on_scan=on_scan,
            clock=clock,
            stall_timeout_s=stall_timeout_s,
            backoff_s=backoff_s,
        )

    def _protocol_status(self) -> dict[str, object]:
        c, a = self.codec.counters, self.assembler.counters
        return {
            "frames": c.frames,
            "crc_errors": c.crc_errors,
            "implausible_frames": c.implausible_frames,
            "garbage_bytes": c.garbage_bytes,
            "overflows": c.overflows,
            "missing_points": a.missing_points,
            "partial_revolutions": a.partial_revolutions,
            "resyncs": a.resyncs,
            "device_clock": self.assembler.clock.status(),
        }
