"""The soak's report (benchmarks/soak.py): what it recorded → the figures, the progress line,
the printed report and the JSON file, which is rewritten every minute so that a run stopped
early still leaves its figures (docs/reliability.md, "Soak")."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from soak_figures import (
    GRACE_S,
    REVOLUTION_S,
    excluded,
    lost_outside,
    pose_errors,
    recoveries,
    ttr_summary,
)

__all__ = ["analyse", "attribute_gaps", "print_report", "progress_line", "write_json"]


def analyse(
    windows: list[dict[str, Any]],
    poses: np.ndarray,
    truth: np.ndarray,
    health: list[tuple[float, bool]],
    counts: list[tuple[float, int, int, int, int]],
    since: float,
    now: float,
) -> dict[str, Any]:
    """The figures so far: poses (N, 5) (arrival, stamp, x, y, yaw), truth (M, 4), health
    (t, healthy) and counts (t, scans received, revolutions dropped, packets missing, poses
    published) from every NS/status."""
    poses = poses[np.argsort(poses[:, 1], kind="stable")]
    stamps = poses[:, 1]
    spans = excluded(windows, now)
    lost, gaps = lost_outside(stamps, spans, since)
    per_kind: dict[str, int] = {}
    for w in windows:
        per_kind[w["kind"]] = per_kind.get(w["kind"], 0) + 1
    errors = pose_errors(poses, truth, spans, since)
    for ep in errors.get("episodes", []):
        before = [w for w in windows if w["end"] is not None and w["end"] <= ep["start"]]
        if before:  # the fault it followed (it began after that window's grace)
            w = before[-1]
            ep["after"] = {"kind": w["kind"], "n": w["n"], "s": round(ep["start"] - w["end"], 1)}
    return {
        "faults": per_kind,
        "windows": windows,
        "recoveries": recoveries(stamps, windows, health, now),
        "poses": int(len(poses)),
        "lost_outside": lost,
        "lost_outside_by_cause": attribute_gaps(gaps, counts, poses[:, 0]),
        "gaps_outside": gaps[:50],
        "errors_outside": errors,
    }


def attribute_gaps(
    gaps: list[tuple[float, float]],
    counts: list[tuple[float, int, int, int, int]],
    arrivals: np.ndarray | None = None,
) -> dict[str, int]:
    """Each gap's lost revolutions by what was counted meanwhile (from the NS/status just
    before the gap to the first one a second after it), in this order: ``shed`` — revolutions
    the bridge received and dropped (overload: queue full, stale odometry, mistimed);
    ``not_whole`` — revolutions the lidar driver never got whole (missing packets / 60: the
    emulator, starved, skipped ahead); ``not_received`` — poses the bridge published that
    never reached this client (``arrivals``: the poses' arrival times here); ``uncounted`` —
    the rest, lost without any counter saying why."""
    out = {"shed": 0, "not_whole": 0, "not_received": 0, "uncounted": 0}
    if not counts:
        return out
    t = np.array([c[0] for c in counts])
    c = np.array([c[1:] for c in counts], dtype=np.int64)
    arrived = np.sort(arrivals) if arrivals is not None else None

    def at(when: float) -> tuple[float, np.ndarray]:
        i = max(int(np.searchsorted(t, when, side="right")) - 1, 0)
        return float(t[i]), c[i]

    for start, length in gaps:
        n = max(1, round(length / REVOLUTION_S) - 1)
        (t0, before), (t1, after) = at(start), at(start + length + 1.0)
        delta = np.maximum(after - before, 0)
        shed = min(n, int(delta[1]))
        not_whole = min(n - shed, -(-int(delta[2]) // 60))
        lost_here = 0
        if arrived is not None:
            got = int(np.searchsorted(arrived, t1, "right") - np.searchsorted(arrived, t0, "right"))
            lost_here = min(n - shed - not_whole, max(0, int(delta[3]) - got))
        out["shed"] += shed
        out["not_whole"] += not_whole
        out["not_received"] += lost_here
        out["uncounted"] += n - shed - not_whole - lost_here
    return out


def progress_line(
    minute: float, total: float, a: dict[str, Any], fig: dict[str, Any], fig0: dict[str, Any]
) -> str:
    b, b0 = fig["bridge"], fig0["bridge"]
    e = a["errors_outside"]
    err = (f"err p50 {e['position_cm']['p50']} cm p95 {e['position_cm']['p95']} cm "
           f"episodes >50 cm {len(e['episodes'])}" if e.get("n") else "err -")  # fmt: skip
    return (f"[soak] {minute:.0f}/{total:g} min: faults {json.dumps(a['faults'], sort_keys=True)} "
            f"poses {a['poses']} lost-outside {a['lost_outside']} {json.dumps(a['lost_outside_by_cause'])} {err} | "
            f"bridge rss {b0['rss_mb']}→{b['rss_mb']} MB fds {b0['fds']}→{b['fds']} "
            f"threads {b0['threads']}→{b['threads']} tasks {b0['asyncio_tasks']}→{b['asyncio_tasks']}"
            + (f" | emulator rss {fig0['emulator']['rss_mb']}→{fig['emulator']['rss_mb']} MB"
               if "emulator" in fig else "")
            + f" | load {os.getloadavg()[0]:.1f} | recovered {_recovered_text(ttr_summary(a['recoveries']))}")  # fmt: skip


def _recovered_text(by: dict[str, Any]) -> str:
    return " ".join(f"{k} {d['recovered']}/{d['ended']} (ttr max {d['ttr_max_s']} s)"
                    for k, d in sorted(by.items()))  # fmt: skip


def print_report(r: dict[str, Any], out: Callable[[str], None] = print) -> None:
    state = "" if r.get("complete") else f" (PARTIAL: {r.get('stopped') or 'still running'})"
    out(f"\nsoak: {r['minutes_done']:.1f} of {r['minutes']:g} min of faults{state}, "
        f"{r['poses']} poses, {r['commands_sent']} cmd_vel sent")  # fmt: skip
    out(f"faults injected: {json.dumps(r['faults'], sort_keys=True)}")
    for kind, d in sorted(r["recovery"].items()):
        out(f"  {kind}: {d['recovered']}/{d['ended']} recovered, time to recover median "
            f"{d['ttr_median_s']} s, max {d['ttr_max_s']} s")  # fmt: skip
    out(f"poses lost outside fault windows (+{GRACE_S:g} s grace): {r['lost_outside']} "
        f"{json.dumps(r['lost_outside_by_cause'])}"
        + (f"  gaps (stamp, s): {r['gaps_outside'][:10]}" if r["gaps_outside"] else ""))  # fmt: skip
    errors = dict(r["errors_outside"])
    episodes = errors.pop("episodes", [])
    out(f"pose error outside fault windows: {json.dumps(errors)}")
    for ep in episodes:
        out(f"  off by {ep['max_cm']} cm for {ep['poses']} poses from {ep['start']}: estimate "
            f"{ep['estimate']} truth {ep['truth']}, after {ep.get('after')}")  # fmt: skip
    for who in r["start"]:
        s, e = r["start"][who], r["end"][who]
        out(f"{who}: " + ", ".join(f"{k} {s.get(k)} → {e.get(k)}" for k in s))
    out(f"bridge counters at the end: {json.dumps(r['counters'])}")


def write_json(path: Path, report: dict[str, Any]) -> None:
    """Replace ``path`` atomically: a reader (or a kill) never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, path)
