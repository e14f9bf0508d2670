"""The soak's figures from what it recorded (benchmarks/soak.py; docs/reliability.md, "Soak"):
fault windows from the emulator's log, poses lost outside them, recoveries, pose errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

REVOLUTION_S = 0.2  # LDS-01 at 300 rpm: one pose per revolution
GRACE_S = 10.0  # after a window ends, the bridge's recovery time is still the fault's
RECOVERED_RUN = 3  # poses in a row, each < 2 revolutions apart (and NS/status healthy): recovered
EPISODE_CM = 50.0  # a pose this far from the truth is part of an error episode (not tracking)


def read_windows(path: Path) -> list[dict[str, Any]]:
    """The fault log's start/end pairs -> windows {kind, n, start, end, device, ...}."""
    opened: dict[tuple[str, int], dict[str, Any]] = {}
    out: list[dict[str, Any]] = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue  # a line being written
        key = (row["fault"], row["n"])
        if row["event"] == "start":
            w = {k: v for k, v in row.items() if k not in ("t", "event")}
            opened[key] = {**w, "kind": row["fault"], "start": row["t"], "end": None}
            out.append(opened[key])
        elif key in opened:
            opened[key]["end"] = row["t"]
    return out


def excluded(windows: list[dict[str, Any]], now: float) -> list[tuple[float, float]]:
    """Fault windows plus the grace after each (an open window runs to ``now``)."""
    return [(w["start"], (w["end"] if w["end"] is not None else now) + GRACE_S) for w in windows]


def _outside(a: float, b: float, spans: list[tuple[float, float]]) -> bool:
    return all(b < s or a > e for s, e in spans)


def lost_outside(
    stamps: np.ndarray, spans: list[tuple[float, float]], since: float
) -> tuple[int, list[tuple[float, float]]]:
    """Revolutions without a pose (gaps in the poses' stamps) that touch no fault window."""
    lost, gaps = 0, []
    for a, b in zip(stamps[:-1], stamps[1:], strict=True):
        gap = b - a
        if a < since or gap < 1.5 * REVOLUTION_S or not _outside(a, b, spans):
            continue
        lost += max(1, round(gap / REVOLUTION_S) - 1)
        gaps.append((round(float(a), 3), round(float(gap), 3)))
    return lost, gaps


def recoveries(
    stamps: np.ndarray, windows: list[dict[str, Any]], health: list[tuple[float, bool]], now: float
) -> list[dict[str, Any]]:
    """Per ended window: when poses flow again (RECOVERED_RUN in a row, each < 2 revolutions
    apart) and NS/status shows both devices connected with scan-based poses."""
    out = []
    for i, w in enumerate(windows):
        if w["end"] is None:
            continue
        limit = windows[i + 1]["start"] if i + 1 < len(windows) else now
        flow = _flow_back(stamps, w["end"], limit)
        healthy = next((t for t, ok in health if w["end"] <= t <= limit and ok), None)
        back = None if flow is None or healthy is None else max(flow, healthy)
        if back is None and w["end"] + GRACE_S > now:
            continue  # ended just now: still within its grace, neither recovered nor failed
        out.append({"kind": w["kind"], "n": w["n"], "device": w.get("device"),
                    "recovered": back is not None,
                    "ttr_s": None if back is None else round(max(0.0, back - w["end"]), 2)})  # fmt: skip
    return out


def _flow_back(stamps: np.ndarray, after: float, limit: float) -> float | None:
    idx = np.flatnonzero((stamps > after) & (stamps <= limit))
    for j in range(len(idx) - RECOVERED_RUN):
        run = stamps[idx[j] : idx[j] + RECOVERED_RUN + 1]
        if np.all(np.diff(run) < 2 * REVOLUTION_S):
            return float(stamps[idx[j]])
    return None


def pose_errors(
    poses: np.ndarray, truth: np.ndarray, spans: list[tuple[float, float]], since: float
) -> dict[str, Any]:
    """Position (cm) and heading (deg) error of the poses outside fault windows, truth
    interpolated at each pose's stamp."""
    if len(poses) == 0 or len(truth) < 2:
        return {"n": 0}
    keep = np.array([p[1] >= since and _outside(p[1], p[1], spans) for p in poses])
    keep &= (poses[:, 1] >= truth[0, 0]) & (poses[:, 1] <= truth[-1, 0])
    p = poses[keep]
    if len(p) == 0:
        return {"n": 0}
    tx = np.interp(p[:, 1], truth[:, 0], truth[:, 1])
    ty = np.interp(p[:, 1], truth[:, 0], truth[:, 2])
    tyaw = np.interp(p[:, 1], truth[:, 0], np.unwrap(truth[:, 3]))
    pos = np.hypot(p[:, 2] - tx, p[:, 3] - ty) * 100.0
    yaw = np.degrees(np.abs(np.angle(np.exp(1j * (p[:, 4] - tyaw)))))

    def pct(a: np.ndarray) -> dict[str, float]:
        return {k: round(float(np.percentile(a, q)), 2) for k, q in (("p50", 50), ("p95", 95))} | {
            "max": round(float(a.max()), 2)
        }

    truth_at = np.column_stack([tx, ty, tyaw])
    return {
        "n": int(len(p)),
        "position_cm": pct(pos),
        "heading_deg": pct(yaw),
        "episodes": error_episodes(p, truth_at, pos),
    }


def error_episodes(
    p: np.ndarray, truth_at: np.ndarray, pos_cm: np.ndarray, limit: int = 20
) -> list[dict[str, Any]]:
    """Runs of consecutive poses (by stamp) more than EPISODE_CM off: when, how long, how far,
    and at the worst pose the estimate against the truth — (−x, −y, θ + π) of the truth is
    TurtleBot3 World's point-symmetric twin."""
    bad = pos_cm > EPISODE_CM
    out: list[dict[str, Any]] = []
    i = 0
    while i < len(bad) and len(out) < limit:
        if not bad[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(bad) and bad[j + 1]:
            j += 1
        k = i + int(np.argmax(pos_cm[i : j + 1]))
        out.append({"start": round(float(p[i, 1]), 2), "end": round(float(p[j, 1]), 2),
                    "poses": j - i + 1, "max_cm": round(float(pos_cm[k]), 1),
                    "estimate": [round(float(v), 2) for v in p[k, 2:5]],
                    "truth": [round(float(v), 2) for v in truth_at[k]]})  # fmt: skip
        i = j + 1
    return out


def ttr_summary(rec: list[dict[str, Any]]) -> dict[str, Any]:
    by: dict[str, dict[str, Any]] = {}
    for r in rec:
        d = by.setdefault(r["kind"], {"ended": 0, "recovered": 0, "ttr_s": []})
        d["ended"] += 1
        if r["recovered"]:
            d["recovered"] += 1
            d["ttr_s"].append(r["ttr_s"])
    for d in by.values():
        t = d.pop("ttr_s")
        d["ttr_median_s"] = round(float(np.median(t)), 2) if t else None
        d["ttr_max_s"] = round(float(max(t)), 2) if t else None
    return by


def device_counters(status: dict[str, Any]) -> dict[str, Any]:
    dev = status.get("devices") or {}
    wheels, lidar = dev.get("wheels") or {}, dev.get("lidar") or {}
    lidar_keys = ("reconnects", "stalls", "stalled_episodes", "checksum_errors",
                  "dropped_packets", "missing_packets", "start_commands", "scans")  # fmt: skip
    est = status.get("estimator") or {}
    return {
        "wheels": {**(wheels.get("counters") or {}), "link": wheels.get("link")},
        "lidar": {k: lidar.get(k) for k in lidar_keys},
        "estimator": {
            k: est.get(k) for k in ("scans_received", "scans_dropped", "odometry_waits_expired")
        },  # fmt: skip
        "overload": status.get("overload"),
    }


def healthy(status: dict[str, Any]) -> bool:
    dev = status.get("devices") or {}
    wheels, lidar = dev.get("wheels") or {}, dev.get("lidar") or {}
    pose_source = (status.get("estimator") or {}).get("pose_source")
    return bool(wheels.get("connected") and lidar.get("connected") and pose_source == "mcl")
