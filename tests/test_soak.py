"""The soak's 1-minute version (benchmarks/soak.py, the same code in-process): the emulator with its
faults on, ``tb3-bridge run`` against it (and ``tb3-bridge sim`` with the same faults), a client
driving over Zenoh; the soak's goals hold."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import soak  # noqa: E402
import soak_figures  # noqa: E402
import soak_report  # noqa: E402


@pytest.mark.slow
@pytest.mark.timeout(420)
@pytest.mark.parametrize("mode", ["run", "sim"])
def test_one_minute_soak_meets_its_goals(mode: str) -> None:
    lines: list[str] = []
    report = soak.run_soak(1.0, seed=0, out=lines.append, mode=mode)
    soak.print_report(report, out=lines.append)
    print("\n".join(lines))
    # faults of most kinds were injected, and every window that ended recovered before the next
    assert len(report["faults"]) >= 3, report["faults"]
    failed = [r for r in report["recoveries"] if not r["recovered"]]
    assert not failed, failed
    # nothing lost outside the fault windows that was not counted: revolutions the bridge shed
    # for load (NS/status overload) or that never arrived whole (the lidar driver's missing
    # packets: on a loaded machine the emulator itself runs late and skips ahead)
    counters = report["counters"]
    shed = (counters.get("overload") or {}).get("dropped_revolutions") or 0
    shed += (counters["lidar"].get("missing_packets") or 0) // 60
    assert report["lost_outside"] <= shed, (report["lost_outside"], report["gaps_outside"], shed)
    # resources flat: the same fds and threads, no task left behind, no growing memory
    for who in report["start"]:
        start, end = report["start"][who], report["end"][who]
        assert end["fds"] == start["fds"], (who, start, end)
        assert end["threads"] == start["threads"], (who, start, end)
        assert end["rss_mb"] - start["rss_mb"] < 10.0, (who, start, end)
    b0, b1 = report["start"]["bridge"], report["end"]["bridge"]
    assert b1["asyncio_tasks"] <= b0["asyncio_tasks"] + 2, (b0, b1)  # a reply or two in flight
    # and it kept localizing between the faults
    errors = report["errors_outside"]
    assert errors["n"] > 50 and errors["position_cm"]["p50"] < 10.0, errors


def test_figures_count_gaps_outside_windows_and_time_recoveries() -> None:
    stamps = np.arange(0.0, 60.0, 0.2)
    stamps = stamps[(stamps < 10.0) | (stamps > 11.0)]  # a 1 s gap, no fault near it
    stamps = stamps[(stamps < 30.0) | (stamps > 34.0)]  # the poses stop during a window...
    windows = [{"kind": "reboot", "n": 1, "start": 30.0, "end": 32.0}]
    spans = soak_figures.excluded(windows, now=60.0)
    lost, gaps = soak_figures.lost_outside(stamps, spans, since=0.0)
    assert (
        lost == 6 and len(gaps) == 1
    )  # 10.0 .. 11.0 missing; the window's own gap is the fault's, not counted
    health = [(t, t < 30.0 or t > 35.0) for t in np.arange(0.0, 60.0, 1.0)]
    (rec,) = soak_figures.recoveries(stamps, windows, health, now=60.0)
    assert rec["recovered"] and rec["ttr_s"] == pytest.approx(4.0, abs=0.01)  # healthy at 36 s
    truth = np.column_stack([stamps, stamps * 0.1, np.zeros_like(stamps), np.zeros_like(stamps)])
    poses = np.column_stack([stamps, stamps, stamps * 0.1 + 0.02, np.zeros((len(stamps), 2))])
    err = soak_figures.pose_errors(poses, truth, spans, since=0.0)
    assert err["position_cm"]["p50"] == pytest.approx(2.0, abs=0.01)


def test_lost_revolutions_are_attributed_to_what_was_counted_meanwhile() -> None:
    # status every 0.5 s: (t, scans received, revolutions dropped, packets missing, published)
    times = np.arange(0.0, 40.0, 0.5)
    dropped = np.where(times > 10.5, 4, 0)  # 4 revolutions shed during the first gap
    missing = np.where(times > 20.5, 120, 0)  # 2 revolutions' packets never arrived: second gap
    published = np.where(times > 30.5, 7, 5)  # 2 poses published in the third, never received
    counts = [(float(t), 0, int(d), int(m), int(p))
              for t, d, m, p in zip(times, dropped, missing, published, strict=True)]  # fmt: skip
    arrivals = np.array([1.0, 2.0])  # none of the third gap's poses arrived here
    gaps = [(10.0, 1.0), (20.0, 0.6), (30.0, 0.6), (35.0, 0.6)]  # 4 + 2 + 2 + 2 revolutions
    by = soak_report.attribute_gaps(gaps, counts, arrivals)
    assert by == {"shed": 4, "not_whole": 2, "not_received": 2, "uncounted": 2}
