"""Start time of ``tb3-bridge --help`` (and ``tb3-bridge record --help``): median of N runs.

    .venv/bin/python benchmarks/bench_cli_start.py [--runs 10] [--tree DIR ...]

Each run is a fresh interpreter doing what the console script does (``from bridge.cli import
main; main()``), for this checkout and for each ``--tree DIR`` (put first on ``sys.path``), so an
older tree (``git archive COMMIT | tar -x -C DIR``) is measured in the same run. The baseline is a bare ``python -c pass`` measured in the same loop; runs of the trees and
the baseline are interleaved, so a change in the machine's load hits them alike.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _machine import command_line, machine_line

ROOT = Path(__file__).resolve().parents[1]
HELP = "import sys; from bridge.cli import main; sys.argv = ['tb3-bridge', *sys.argv[1:]]; main()"


def _once(argv: list[str], tree: Path | None) -> float:
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    t0 = time.perf_counter()
    subprocess.run(argv, env=env, cwd=tree or ROOT, stdout=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--tree", type=Path, action="append", default=[], help="source tree to time")
    args = ap.parse_args()
    trees: list[Path | None] = [None, *args.tree]  # this checkout first
    cases: dict[str, tuple[list[str], Path | None]] = {
        "python -c pass": ([sys.executable, "-c", "pass"], None)
    }
    for tree in trees:
        label = str(tree) if tree is not None else "this checkout"
        for sub in ([], ["record"]):
            name = " ".join(["tb3-bridge", *sub, "--help"]) + f" [{label}]"
            cases[name] = ([sys.executable, "-c", HELP, *sub, "--help"], tree)
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.runs):
        for name, (argv, tree) in cases.items():
            try:
                times[name].append(_once(argv, tree))
            except subprocess.CalledProcessError:
                times[name].append(float("nan"))  # e.g. a tree without the `record` command
    print(machine_line(python=True, load=True))
    print(command_line())
    for name, ts in times.items():
        ms = sorted(1000 * t for t in ts)
        print(
            f"{name:60s} median {statistics.median(ms):6.0f} ms  (min {ms[0]:.0f}, max {ms[-1]:.0f}, n {len(ms)})"
        )


if __name__ == "__main__":
    main()
