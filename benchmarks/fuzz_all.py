"""Fuzz every parser of the project with random and mutated inputs, and count what was tried.

    .venv/bin/python benchmarks/fuzz_all.py --inputs N [--seconds S] [--only NAME[,NAME]]
        [--structured-inputs N] [--structured-seconds S] [--seed K] [--bound-s 1] [--json FILE]

``--inputs``/``--seconds`` apply to the byte-level codecs, and to the other (structured)
parsers unless ``--structured-inputs``/``--structured-seconds`` say otherwise.

Per parser: the inputs tried, inputs/s, the error types seen (the parser's documented errors,
and the counters of the codecs, which count instead of raising), the slowest input, the RSS
growth, and every violation: an undocumented exception, a hang or an input slower than the
bound, a failed check (buffer bound, uncounted bytes, invalid reply, accepted value out of
range). Exits 1 on any violation. ``--list`` names the parsers. Results are in
docs/reliability.md ("Fuzzing") with the command that produced them.
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

from _machine import command_line, machine_line
from fuzz.runner import Result, Target, fuzz_target
from fuzz.targets_dynamixel import TARGETS as DYNAMIXEL
from fuzz.targets_files import TARGETS as FILES
from fuzz.targets_net import TARGETS as NET
from fuzz.targets_serial import TARGETS as SERIAL


def all_targets() -> list[Target]:
    return [*DYNAMIXEL, *SERIAL, *NET, *FILES]


def _scratch_dir() -> Path:
    """A scratch directory for the file parsers' inputs, in RAM when the machine has /dev/shm."""
    shm = Path("/dev/shm")
    base = shm if shm.is_dir() and shutil.disk_usage(shm).free > 256 * 2**20 else None
    return Path(tempfile.mkdtemp(prefix="tb3-fuzz-", dir=base))


def _print_result(r: Result) -> None:
    status = "ok" if not r.violations else f"{r.violations} VIOLATION(S)"
    print(
        f"{r.name:<20} {r.kind:<10} {r.inputs:>10} {r.rate:>11.0f} {r.wall_s:>8.1f}"
        f" {r.slowest_cpu_ms:>7.1f}/{r.slowest_ms:<7.1f} {r.rss_growth_mib:>8.1f}  {status}"
    )
    errors = ", ".join(f"{kind} {n}" for kind, n in r.errors.most_common())
    print(f"{'':<20} errors seen: {errors or '-'}", flush=True)
    for kind, n in r.kinds.most_common():
        print(f"{'':<20} ! {n} x {kind}")
    for ex in r.examples:
        where = f" (saved to {ex['file']})" if "file" in ex else ""
        print(f"{'':<20} ! e.g. input {ex['input']}: {ex['problem'][:300]}{where}")
        print(f"{'':<20}   hex: {ex['hex'][:160]}")


def _arguments(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--inputs", type=int, default=10_000, help="inputs per parser")
    parser.add_argument("--seconds", type=float, default=float("inf"), help="time cap per parser")
    parser.add_argument("--structured-inputs", type=int, help="inputs per structured parser")
    parser.add_argument("--structured-seconds", type=float, help="time cap per structured parser")
    parser.add_argument("--only", action="append", help="parser names (comma-separated)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--bound-s", type=float, default=1.0, help="CPU time bound per input")
    parser.add_argument("--max-rss-growth-mib", type=float, default=64.0)
    parser.add_argument("--crash-dir", type=Path, help="save each violating input here")
    parser.add_argument("--json", type=Path, help="write the results as JSON")
    parser.add_argument("--list", action="store_true", help="name the parsers and exit")
    args = parser.parse_args(argv)
    names = {t.name for t in all_targets()}
    args.wanted = {n.strip() for item in args.only or [] for n in item.split(",") if n.strip()}
    if args.wanted - names:
        parser.error(f"unknown parser(s) {sorted(args.wanted - names)}; --list names them")
    return args


def _fuzz(target: Target, args: argparse.Namespace, workdir: Path) -> Result:
    structured = target.kind != "byte"
    return fuzz_target(
        target,
        inputs=args.structured_inputs if structured and args.structured_inputs else args.inputs,
        seconds=args.structured_seconds if structured and args.structured_seconds else args.seconds,
        seed=args.seed,
        workdir=workdir,
        bound_s=args.bound_s,
        max_rss_growth_mib=args.max_rss_growth_mib,
        crash_dir=args.crash_dir,
    )


def main(argv: list[str] | None = None) -> int:
    args = _arguments(argv)
    targets = [t for t in all_targets() if not args.wanted or t.name in args.wanted]
    if args.list:
        for t in targets:
            print(f"{t.name:<20} {t.kind:<10} {', '.join(e.__name__ for e in t.allowed) or '-'}")
        return 0
    # the parsers log what they drop; millions of such lines would only measure the terminal
    logging.disable(logging.CRITICAL)
    warnings.simplefilter("ignore", RuntimeWarning)  # numpy's overflow notes on huge values
    print(machine_line(python=True, load=True))
    print(command_line())
    print(
        f"{'parser':<20} {'kind':<10} {'inputs':>10} {'inputs/s':>11} {'wall s':>8}"
        f" {'slowest ms cpu/wall':>15} {'RSS +MiB':>8}  violations"
    )
    workdir = _scratch_dir()
    results: list[Result] = []
    started = time.perf_counter()
    try:
        for target in targets:
            results.append(_fuzz(target, args, workdir))
            _print_result(results[-1])
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    total = time.perf_counter() - started
    bad = sum(r.violations for r in results)
    print(f"total: {sum(r.inputs for r in results)} inputs in {total:.1f} s, {bad} violation(s)")
    if args.json is not None:
        doc = {"seed": args.seed, "wall_s": round(total, 2)}
        doc["results"] = [r.as_dict() for r in results]
        args.json.write_text(json.dumps(doc, indent=1))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
