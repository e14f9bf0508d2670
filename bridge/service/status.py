"""The service's ``NS/status`` document (docs/bridge.md) and the plain-words device problems
it logs once each (bridge/service/core.py publishes both every status period).
"""

from __future__ import annotations

import asyncio
import logging
import time
from typing import TYPE_CHECKING, Any

from bridge.service.supervisor import Supervised
from drivers.health import percentiles

if TYPE_CHECKING:
    from bridge.service.core import BridgeService

__all__ = ["ProblemReporter", "service_status"]

log = logging.getLogger(__name__)

LIDAR_SILENT_AFTER_S = 5.0  # a connected lidar with no revolution this long after start: say why


def service_status(svc: BridgeService) -> dict[str, Any]:
    """The whole status document of a running (or starting) service."""
    last = svc.last_pose
    model = svc.model
    return {
        "stamp": svc.clock(),
        "uptime_s": round(time.monotonic() - svc.started, 1),
        "command": svc.config.command,
        "model": model.name if model else None,
        "asyncio_tasks": _asyncio_tasks(),  # a soak watches this stay flat
        "devices": {"wheels": _safe_status(svc.wheels), "lidar": _safe_status(svc.lidar)},
        "estimator": _estimator_status(svc),
        "pose": {
            "published": svc.poses_published,
            "rate_hz": round(svc.pose_rate_hz(), 2),
            "latency_ms": percentiles(svc.latencies_ms),
            "last": {"stamp": last.stamp, "x": last.x, "y": last.y, "yaw": last.yaw}
            if last
            else None,
        },
        "overload": svc.overload.status(svc.queued_scans),
        "zenoh": svc.io.status() if svc.io else None,
    }


def _estimator_status(svc: BridgeService) -> dict[str, Any]:
    last, caster = svc.last_pose, svc.ray_caster
    return {
        "ready": svc.localizer is not None,
        "pose_source": last.source if last else None,
        "update_ms": percentiles(svc.update_ms),
        "scans_received": svc.scans_received,
        "scans_dropped": svc.scans_dropped,
        "odometry_waits_expired": svc.odometry_waits_expired,
        "revolutions_hz": svc.overload.revolutions_hz(),
        "deskew": svc.config.estimator.deskew,
        # what make_ray_caster(..., "auto") chose, with its accuracy_within_one_cell
        "ray_caster": caster.describe() if caster is not None else None,
        **(svc.localizer.status() if svc.localizer else {}),
    }


class ProblemReporter:
    """First-day help: say once, in plain words, what each device's new problem is."""

    def __init__(self, lidar_model: str) -> None:
        self.lidar_model = lidar_model
        self._started = time.monotonic()
        self._reported: dict[str, str | None] = {}

    def report(self, devices: dict[str, dict[str, Any]]) -> None:
        """Log each device's problem when it differs from the one last said (the ``devices``
        section of the status document)."""
        for name, st in devices.items():
            problem = st.get("last_error") if not st.get("connected") else None
            if name == "lidar" and self._silent_lidar(st):
                problem = (
                    f"{st.get('port')}: the lidar sends no valid revolutions: is it spinning, and is it an "
                    f"{self.lidar_model.upper()} (--lidar-model lds01 at 230400 baud, lds02 at 115200)?"
                )
            if problem and problem != self._reported.get(name):
                log.warning("%s: %s", name, problem)
            self._reported[name] = problem

    def _silent_lidar(self, st: dict[str, Any]) -> bool:
        since_start = time.monotonic() - self._started
        return (
            bool(st.get("connected"))
            and st.get("rate_hz", 0) == 0
            and since_start > LIDAR_SILENT_AFTER_S
        )


def _safe_status(device: Supervised[Any]) -> dict[str, Any]:
    try:
        return device.status()
    except Exception as exc:  # a status bug must not stop NS/status
        return {"connected": False, "status_error": str(exc)}


def _asyncio_tasks() -> int | None:
    """Tasks alive on the running event loop (None off the loop)."""
    try:
        return len(asyncio.all_tasks())
    except RuntimeError:
        return None
