"""Run one fuzz target: inputs from the mutator, a per-input time bound, RSS and error tallies.

A target names the error types its parser documents (``allowed``). Per input, the runner
tells apart:

- an allowed error: tallied by type (and ``reason``/``kind`` when the error carries one);
- :class:`Violation`: a check of the target failed (a buffer over its bound, bytes not
  counted, a reply that is not a valid packet, an accepted value out of range...);
- anything else escaping the parser, or an input taking longer than the time bound (a
  SIGALRM watchdog interrupts a hang, the measured time catches a slow C call): violations.
  The bound is on the CPU time of the input, so that a loaded machine, which stalls the
  process, is not taken for a slow parser; a wall time of ten bounds is a hang whatever the
  CPU did (a parser blocked on something).

RSS is read from /proc after a warm-up and at the end; growth past ``max_rss_growth_mib`` is
a violation too (unbounded buffering or caching).
"""

from __future__ import annotations

import os
import random
import signal
import time
import traceback
import zlib
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from fuzz.mutate import Mutator, Sample

__all__ = [
    "Harness",
    "InputTimeout",
    "Result",
    "Target",
    "Violation",
    "fuzz_target",
    "plain_build",
    "rss_mib",
]


class Violation(Exception):
    """A target's own check failed on an input."""


class InputTimeout(BaseException):
    """Raised by the watchdog in the middle of an input that overran the time bound.

    A BaseException, so that a parser's ``except Exception`` cannot swallow it.
    """


class Harness(Protocol):
    def run(self, data: bytes) -> None:
        """Parse one input; raise :class:`Violation` when a check fails."""

    def counted(self) -> dict[str, int]:
        """The parser's own error counters (codecs count instead of raising)."""


@dataclass(frozen=True)
class Target:
    """A parser to fuzz. ``build(workdir)`` → a fresh harness and the valid samples."""

    name: str
    kind: str  # "byte" (a byte-level codec) or "structured"
    allowed: tuple[type[BaseException], ...]
    build: Callable[[Path], tuple[Harness, Sequence[Sample]]]
    max_size: int = 4096
    about: str = ""


def plain_build(
    harness: Callable[[], Harness], samples: Callable[[], Sequence[Sample]]
) -> Callable[[Path], tuple[Harness, Sequence[Sample]]]:
    """A :attr:`Target.build` for a harness that needs no scratch directory."""

    def build(workdir: Path) -> tuple[Harness, Sequence[Sample]]:
        return harness(), samples()

    return build


@dataclass
class Result:
    name: str
    kind: str
    inputs: int = 0
    wall_s: float = 0.0
    slowest_ms: float = 0.0  # wall time: includes the stalls of a loaded machine
    slowest_cpu_ms: float = 0.0  # CPU time, what the bound applies to
    rss_start_mib: float = 0.0
    rss_growth_mib: float = 0.0
    errors: Counter[str] = field(default_factory=Counter)
    violations: int = 0
    kinds: Counter[str] = field(default_factory=Counter)  # violations by kind and place
    examples: list[dict[str, Any]] = field(default_factory=list)  # the first of each kind

    @property
    def rate(self) -> float:
        return self.inputs / self.wall_s if self.wall_s > 0 else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "inputs": self.inputs,
            "wall_s": round(self.wall_s, 3),
            "inputs_per_s": round(self.rate, 1),
            "slowest_ms": round(self.slowest_ms, 3),
            "slowest_cpu_ms": round(self.slowest_cpu_ms, 3),
            "rss_growth_mib": round(self.rss_growth_mib, 2),
            "errors": dict(self.errors.most_common()),
            "violations": self.violations,
            "violation_kinds": dict(self.kinds.most_common()),
            "examples": self.examples,
        }


def rss_mib() -> float:
    """This process's resident set size now (not the peak), in MiB."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def _label(exc: BaseException) -> str:
    """The error's type, with the reason or counter the project's own errors carry."""
    name = type(exc).__name__
    if type(exc).__module__ == "builtins":  # UnicodeDecodeError has a ``reason`` too
        return name
    tag = getattr(exc, "reason", None) or getattr(exc, "kind", None)
    return f"{name}:{tag}" if isinstance(tag, str) else name


def _where(exc: BaseException) -> str:
    """file:line of the innermost frame of the traceback (where the parser broke)."""
    frames = list(traceback.extract_tb(exc.__traceback__))
    if isinstance(exc, InputTimeout):
        frames = frames[:-1]  # the watchdog's own frame: show where the input was
    if not frames:
        return "?"
    last = frames[-1]
    return f"{Path(last.filename).name}:{last.lineno} in {last.name}"


class _Watchdog:
    """SIGALRM every ``tick_s``; raises InputTimeout in an input past its bound (module doc)."""

    def __init__(self, bound_s: float, tick_s: float = 0.1) -> None:
        self.bound_s = bound_s
        self.tick_s = min(tick_s, bound_s / 4)
        self.started: float | None = None  # perf_counter at the input's start
        self.started_cpu = 0.0  # thread_time at the input's start

    def _on_alarm(self, signum: int, frame: object) -> None:
        started = self.started
        if started is None:
            return
        cpu = time.thread_time() - self.started_cpu
        if cpu > self.bound_s or time.perf_counter() - started > 10 * self.bound_s:
            self.started = None
            raise InputTimeout

    @contextmanager
    def armed(self) -> Iterator[_Watchdog]:
        previous = signal.signal(signal.SIGALRM, self._on_alarm)
        signal.setitimer(signal.ITIMER_REAL, self.tick_s, self.tick_s)
        try:
            yield self
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)


def _target_seed(seed: int, name: str) -> int:
    return (seed << 32) ^ zlib.crc32(name.encode())


def fuzz_target(
    target: Target,
    *,
    inputs: int,
    seconds: float,
    seed: int,
    workdir: Path,
    bound_s: float = 1.0,
    max_rss_growth_mib: float = 64.0,
    crash_dir: Path | None = None,
    max_examples: int = 5,
) -> Result:
    """Fuzz ``target`` until ``inputs`` inputs or ``seconds`` seconds, whichever comes first."""
    result = Result(target.name, target.kind)
    harness, samples = target.build(workdir)
    mutator = Mutator(samples, random.Random(_target_seed(seed, target.name)), target.max_size)
    warmup = max(1, min(inputs // 20, 2000))
    dog = _Watchdog(bound_s)
    start = time.perf_counter()
    deadline = start + seconds
    rss_start = rss_mib()
    n = 0
    with dog.armed():
        while n < inputs and time.perf_counter() <= deadline:
            data = mutator.next()
            found = _one_input(harness, data, target.allowed, dog, result)
            n += 1
            if found is not None:
                _record(result, *found, data, n, crash_dir, max_examples)
                _add_counted(result, harness)
                harness, _ = target.build(workdir)  # a fresh parser: no cascade of failures
            if n == warmup:
                rss_start = rss_mib()
    result.wall_s = time.perf_counter() - start
    result.inputs = n
    result.rss_start_mib = rss_start
    result.rss_growth_mib = rss_mib() - rss_start
    _add_counted(result, harness)
    if result.rss_growth_mib > max_rss_growth_mib:
        problem = f"memory: RSS grew {result.rss_growth_mib:.1f} MiB after the warm-up"
        _record(result, "memory", problem, b"", n, None, max_examples)
    return result


def _one_input(
    harness: Harness,
    data: bytes,
    allowed: tuple[type[BaseException], ...],
    dog: _Watchdog,
    result: Result,
) -> tuple[str, str] | None:
    """Run one input: None, or (kind, problem) of the violation it caused."""
    bound_s = dog.bound_s
    found: tuple[str, str] | None = None
    cpu0 = time.thread_time()
    t0 = time.perf_counter()
    try:
        dog.started_cpu = cpu0
        dog.started = t0
        try:
            harness.run(data)
        finally:
            dog.started = None
    except Violation as exc:
        found = f"check at {_where(exc)}", f"check failed: {exc}"
    except InputTimeout as exc:
        found = f"hang at {_where(exc)}", f"hang: interrupted after {bound_s:g} s"
    except allowed as exc:
        result.errors[_label(exc)] += 1
    except Exception as exc:
        name = type(exc).__name__
        found = f"{name} at {_where(exc)}", f"undocumented {name}: {exc} ({_where(exc)})"
    elapsed = time.perf_counter() - t0
    cpu = time.thread_time() - cpu0
    if found is None and cpu > bound_s:
        found = "slow input", f"slow: {cpu:.2f} s of CPU for one input (bound {bound_s:g} s)"
    result.slowest_ms = max(result.slowest_ms, elapsed * 1000)
    result.slowest_cpu_ms = max(result.slowest_cpu_ms, cpu * 1000)
    return found


def _add_counted(result: Result, harness: Harness) -> None:
    for kind, count in harness.counted().items():
        if count:
            result.errors[kind] += count


def _record(
    result: Result,
    kind: str,
    problem: str,
    data: bytes,
    n: int,
    crash_dir: Path | None,
    limit: int,
) -> None:
    result.violations += 1
    result.kinds[kind] += 1
    if result.kinds[kind] > 1 or len(result.examples) >= limit:
        return
    example: dict[str, Any] = {"input": n, "problem": problem, "hex": data[:256].hex()}
    if crash_dir is not None and data:
        crash_dir.mkdir(parents=True, exist_ok=True)
        path = crash_dir / f"{result.name}-{n}.bin"
        path.write_bytes(data)
        example["file"] = str(path)
    result.examples.append(example)
