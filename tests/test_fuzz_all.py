"""The short fuzz run CI does on every commit: every parser for 0.3 s.

The full runs (a million inputs per byte-level codec) and their figures are in
docs/reliability.md; this one only proves that nothing undocumented escapes the parsers on a
first few thousand inputs, and that the fuzzer itself still runs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "fuzz_all.py"


def _parsers() -> list[str]:
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--list"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


@pytest.mark.timeout(120)
def test_a_short_fuzz_run_of_every_parser_finds_no_violation(tmp_path: Path) -> None:
    report = tmp_path / "fuzz.json"
    # a SIGALRM watchdog inside: its own process, away from pytest-timeout's alarm
    run = subprocess.run(
        [sys.executable, str(SCRIPT), "--inputs", "2000", "--seconds", "0.3", "--seed", "1",
         "--json", str(report), "--crash-dir", str(tmp_path / "crashes")],
        capture_output=True, text=True, timeout=110,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    results = {r["name"]: r for r in json.loads(report.read_text())["results"]}
    assert sorted(results) == sorted(_parsers())
    for name, r in results.items():
        assert r["violations"] == 0, (name, r["examples"])
        assert r["inputs"] >= 3, (name, r["inputs"])  # it ran (a rosbag read takes 30-60 ms)
        if r["inputs"] >= 200:
            assert r["errors"], name  # the mutations reached the parser's error paths
    assert "0 violation(s)" in run.stdout
