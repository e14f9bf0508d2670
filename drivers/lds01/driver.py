"""The asyncio LDS-01 driver: the serial lidar base (drivers/serial_lidar.py) with the
LDS-01's codec, assembler and 'b' / 'e' commands (docs/protocols/lds.md §1)."""

from __future__ import annotations

import time
from collections.abc import Callable

from drivers.health import BACKOFF_INITIAL_S, BACKOFF_MAX_S
from drivers.lds01.assembler import LDS01Assembler
from drivers.lds01.codec import BAUDRATE, CMD_START, CMD_STOP, ChecksumMode, LDS01Codec
from drivers.serial_lidar import ScanCallback, SerialLidarDriver

__all__ = ["LDS01Driver"]


class LDS01Driver(SerialLidarDriver):
    """Asyncio LDS-01 driver: ``await run()`` until ``await stop()``; scans go to ``on_scan``.

    Sends 'b' on every open and again whenever no valid packet arrived for
    ``stall_timeout_s`` (a unit that stopped, or one that missed the first 'b'); sends 'e'
    on stop. Reconnects with backoff when the port goes away (see :meth:`status`).
    """

    codec: LDS01Codec
    assembler: LDS01Assembler

    def __init__(
        self,
        path: str,
        *,
        baudrate: int = BAUDRATE,
        on_scan: ScanCallback | None = None,
        checksum: ChecksumMode = "count",
        frame_id: str = "base_scan",
        clock: Callable[[], float] = time.time,
        stall_timeout_s: float = 1.0,
        backoff_s: tuple[float, float] = (BACKOFF_INITIAL_S, BACKOFF_MAX_S),
    ) -> None:
        super().__init__(
            path,
            codec=LDS01Codec(checksum),
            assembler=LDS01Assembler(frame_id=frame_id),
            baudrate=baudrate,
            on_scan=on_scan,
            clock=clock,
            stall_timeout_s=stall_timeout_s,
            backoff_s=backoff_s,
        )
        self.start_commands = 0

    def _on_open(self) -> None:
        self._send_start()

    def _on_stall(self) -> None:
        self._send_start()

    def _on_stopping(self) -> None:
        self._write(CMD_STOP)

    def _send_start(self) -> None:
        if self._write(CMD_START):
            self.start_commands += 1

    def _protocol_status(self) -> dict[str, object]:
        c, a = self.codec.counters, self.assembler.counters
        return {
            "checksum_mode": self.codec.checksum,
            "packets": c.packets,
            "checksum_errors": c.checksum_errors,
            "dropped_packets": c.dropped_packets,
            "garbage_bytes": c.garbage_bytes,
            "overflows": c.overflows,
            "missing_packets": a.missing_packets,
            "partial_revolutions": a.partial_revolutions,
            "resyncs": a.resyncs,
            "gaps": a.gaps,
            "device_clock": self.assembler.clock.status(),
            "start_commands": self.start_commands,
        }
