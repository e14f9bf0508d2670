"""Several replays of one log in parallel processes: ``tb3-bridge replay --seeds/--vary --jobs``.

A parameter study replays the same log with several seeds (``--seeds 0-4``) and parameter
sets (``--vary particles=500,2000``, repeatable: every combination of the values, each with
every seed). Each job is one ``replay_log`` in a worker process (``--jobs N`` at a time);
the log and the map are read once, and the workers are forked from the
command, so they start with both in memory. The ray caster is built once by the command
before the workers start: its table lands in the disk cache (estimator/raycast/lut.py), and
each worker loads it from there. Each worker reports its progress to the command, which
prints one line for all jobs; at the end one table lists every job's figures and, with
``--relations FILE``, its relation errors (Kümmerle et al. 2009, as ``tb3-bridge eval``).
``--out poses.csv`` writes one file per job: poses-seed0.csv, poses-particles500-seed0.csv …
"""

from __future__ import annotations

import itertools
import math
import multiprocessing
import os
import queue
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import IO, Any

from bridge.logs.poses import write_poses_csv
from bridge.logs.readers import RobotLog
from bridge.offline.replay import (
    Progress,
    ReplayError,
    ReplayOptions,
    ReplayResult,
    replay_log,
    replay_max_range,
)
from estimator.maps import OccupancyGrid

__all__ = [
    "JobResult",
    "JobSpec",
    "JobsProgress",
    "job_out_path",
    "job_specs",
    "parse_seeds",
    "parse_vary",
    "run_jobs",
    "StudyArgs",
    "run_study",
    "summary_table",
    "with_relations",
]

MAX_JOBS_LISTED = 1000  # a study larger than this is a typing mistake
_INT_KEYS = (
    "particles",
    "beams",
)  # --vary keys of ReplayOptions itself; others: mcl.*, beam_model.*
_SECTIONS = ("mcl", "beam_model")


@dataclass(frozen=True, slots=True)
class JobSpec:
    """One replay of a study: its seed and its settings (KEY, value) beside the base's."""

    index: int
    seed: int
    settings: tuple[tuple[str, Any], ...] = ()

    @property
    def label(self) -> str:
        """'particles=500 seed=0': what tells this job from the others."""
        return " ".join([*(f"{k}={v}" for k, v in self.settings), f"seed={self.seed}"])

    def options(self, base: ReplayOptions) -> ReplayOptions:
        """base with this job's seed and settings."""
        opts = replace(base, seed=self.seed)
        sections: dict[str, dict[str, Any]] = {s: dict(getattr(base, s)) for s in _SECTIONS}
        for key, value in self.settings:
            section, _, name = key.partition(".")
            if section in _SECTIONS:
                sections[section][name] = value
            else:
                opts = replace(opts, **{key: value})
        return replace(opts, mcl=sections["mcl"], beam_model=sections["beam_model"])


@dataclass(frozen=True, slots=True)
class JobResult:
    spec: JobSpec
    result: ReplayResult | None
    error: str = ""  # why the job failed (its ReplayError), "" when it ran
    relations: dict[str, float] | None = None  # translational/rotational mean, std, max


def parse_seeds(text: str) -> list[int]:
    """'0-4' → [0, 1, 2, 3, 4]; '0,3,7-9' → [0, 3, 7, 8, 9] (each seed once, in order)."""
    seeds: list[int] = []
    for part in text.split(","):
        part = part.strip()
        lo, dash, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise ValueError(f"--seeds: {part!r} is not a seed or a range like 0-4") from None
        if first < 0 or last < first:
            raise ValueError(f"--seeds: {part!r}: seeds are ≥ 0 and a range goes up")
        if last - first >= MAX_JOBS_LISTED:
            raise ValueError(f"--seeds: {part!r} is more than {MAX_JOBS_LISTED} seeds")
        seeds += [s for s in range(first, last + 1) if s not in seeds]
    return seeds


def _value(key: str, text: str) -> Any:
    text = text.strip()
    if key in _INT_KEYS:
        number = int(text)
        if number < 1:
            raise ValueError(f"{key} must be ≥ 1")
        return number
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    try:
        return int(text)
    except ValueError:
        return float(text)  # a ValueError here is reported with the item


def parse_vary(items: Sequence[str]) -> list[tuple[str, list[Any]]]:
    """['particles=500,2000', 'beam_model.z_hit=0.8,0.9'] → [(key, values), …].

    Keys: particles, beams, mcl.NAME, beam_model.NAME (MCLConfig / BeamModelParams fields,
    checked when a job builds its filter)."""
    out: list[tuple[str, list[Any]]] = []
    for item in items:
        key, eq, values = item.partition("=")
        key = key.strip()
        section, dot, name = key.partition(".")
        if not eq or not (key in _INT_KEYS or (dot and section in _SECTIONS and name)):
            raise ValueError(
                f"--vary {item!r}: give KEY=V1,V2,… with KEY particles, beams, mcl.NAME "
                "or beam_model.NAME"
            )
        if any(key == k for k, _ in out):
            raise ValueError(f"--vary: {key} is given twice")
        try:
            parsed = [_value(key, v) for v in values.split(",") if v.strip()]
        except ValueError as exc:
            raise ValueError(f"--vary {item!r}: {exc}") from None
        if not parsed:
            raise ValueError(f"--vary {item!r}: no values")
        out.append((key, parsed))
    return out


def job_specs(seeds: Sequence[int], vary: Sequence[tuple[str, list[Any]]]) -> list[JobSpec]:
    """Every combination of the varied values, each with every seed (seeds vary fastest)."""
    keys = [k for k, _ in vary]
    combos = list(itertools.product(*(values for _, values in vary)))
    if len(combos) * len(seeds) > MAX_JOBS_LISTED:
        raise ValueError(f"{len(combos) * len(seeds)} jobs: at most {MAX_JOBS_LISTED}")
    specs: list[JobSpec] = []
    for combo in combos:
        for seed in seeds:
            specs.append(JobSpec(len(specs), seed, tuple(zip(keys, combo, strict=True))))
    return specs


def job_out_path(base: Path, spec: JobSpec) -> Path:
    """poses.csv → poses-particles500-seed0.csv (the job's label, without '=' and spaces)."""
    tag = "-".join(f"{k.rpartition('.')[2]}{v}" for k, v in spec.settings)
    tag = f"{tag}-seed{spec.seed}" if tag else f"seed{spec.seed}"
    return base.with_name(f"{base.stem}-{tag}{base.suffix}")


# -- the workers -----------------------------------------------------------------------------
# set by run_jobs before the workers are forked: what every job reads
_SHARED: dict[str, Any] = {}
_REPORT_EVERY_S = 0.5  # a worker's progress messages at most this often


def _worker(spec: JobSpec) -> tuple[ReplayResult | None, str]:
    log: RobotLog = _SHARED["log"]
    grid: OccupancyGrid = _SHARED["grid"]
    messages: Any = _SHARED["queue"]
    last = [-math.inf]

    def report(done: int, total: int, log_s: float) -> None:
        now = time.perf_counter()
        if now - last[0] >= _REPORT_EVERY_S or done >= total:
            last[0] = now
            messages.put((spec.index, done, total, log_s))

    try:
        return replay_log(log, grid, spec.options(_SHARED["base"]), report), ""
    except ReplayError as exc:
        messages.put((spec.index, -1, 0, 0.0))
        return None, str(exc)


# -- progress --------------------------------------------------------------------------------
class JobsProgress:
    """One line for all jobs on stderr: jobs done, and per running job its scans, rate, ETA.

    On a terminal the line is redrawn in place; otherwise a line is printed every
    ``every_s`` seconds (as replay's own Progress)."""

    def __init__(self, specs: Sequence[JobSpec], stream: IO[str] | None = None, *,
                 every_s: float = 10.0) -> None:  # fmt: skip
        self.specs = list(specs)
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = 0.25 if self.tty else every_s
        # index → scans done, total, and the first report's (scans done, time)
        self.state: dict[int, tuple[int, int, tuple[int, float]]] = {}
        self.finished: set[int] = set()
        self._last = -math.inf

    def update(self, index: int, done: int, total: int) -> None:
        first = self.state.get(index, (0, 0, (done, time.perf_counter())))[2]
        self.state[index] = (done, total, first)
        if done < 0 or done >= total:
            self.finished.add(index)

    def line(self) -> str:
        now = time.perf_counter()
        parts = [f"replay jobs {len(self.finished)}/{len(self.specs)} done"]
        for index, (done, total, (done0, t0)) in sorted(self.state.items()):
            if index in self.finished:
                continue
            rate = (done - done0) / (now - t0) if now > t0 and done > done0 else 0.0
            eta = (total - done) / rate if rate > 0 else math.inf
            eta_text = (
                "--:--" if not math.isfinite(eta) else f"{int(eta) // 60}:{int(eta) % 60:02d}"
            )
            parts.append(
                f"[{self.specs[index].label}: {done}/{total} {rate:.0f} scans/s ETA {eta_text}]"
            )
        return "  ".join(parts)

    def draw(self, force: bool = False) -> None:
        now = time.perf_counter()
        if not force and now - self._last < self.period:
            return
        self._last = now
        if self.tty:
            self.stream.write("\r\x1b[K" + self.line() + ("\n" if force else ""))
        else:
            self.stream.write(self.line() + "\n")
        self.stream.flush()


# -- the study -------------------------------------------------------------------------------
def run_jobs(
    log: RobotLog,
    grid: OccupancyGrid,
    base: ReplayOptions,
    specs: Sequence[JobSpec],
    jobs: int,
    progress: JobsProgress | None = None,
    on_done: Callable[[JobResult], None] | None = None,
) -> list[JobResult]:
    """Run every job, ``jobs`` at a time in forked worker processes (in this process when
    jobs is 1); results in the order of specs. The ray caster is built first, once.
    on_done: called in this process with each job's result as soon as it is there (so a
    study stopped half-way keeps the jobs that finished)."""
    if jobs < 1:
        raise ValueError(f"--jobs must be ≥ 1, not {jobs}")
    _prepare_caster(log, grid, base)
    if jobs == 1 or len(specs) == 1 or "fork" not in multiprocessing.get_all_start_methods():
        return _run_here(log, grid, base, specs, progress, on_done)
    ctx = multiprocessing.get_context("fork")
    messages = ctx.Queue()
    _SHARED.update(log=log, grid=grid, base=base, queue=messages)
    try:
        with ProcessPoolExecutor(max_workers=min(jobs, len(specs)), mp_context=ctx) as pool:
            futures = [pool.submit(_worker, spec) for spec in specs]
            results = _follow(specs, futures, messages, progress, on_done)
    finally:
        _SHARED.clear()
    return results


def _outcome(future: Future[Any]) -> tuple[ReplayResult | None, str]:
    """A job's (result, error); a worker that died (killed, out of memory) fails its job."""
    try:
        result: tuple[ReplayResult | None, str] = future.result()
        return result
    except BrokenProcessPool as exc:
        return None, f"its worker process ended without a result ({exc})"


def _prepare_caster(log: RobotLog, grid: OccupancyGrid, base: ReplayOptions) -> None:
    """Build (or load) the base settings' ray caster once, so its table is in the disk cache
    before the workers start (they would otherwise all build it at the same time)."""
    from estimator.raycast import make_ray_caster

    z_max = base.beam_model.get("max_range", replay_max_range(log, base))
    try:
        make_ray_caster(grid, float(z_max), base.ray_caster)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"ray caster: {exc}") from exc


def _run_here(
    log: RobotLog,
    grid: OccupancyGrid,
    base: ReplayOptions,
    specs: Sequence[JobSpec],
    progress: JobsProgress | None,
    on_done: Callable[[JobResult], None] | None,
) -> list[JobResult]:
    out = []
    for spec in specs:
        bar = None if progress is None else Progress(progress.stream)
        try:
            out.append(JobResult(spec, replay_log(log, grid, spec.options(base), bar)))
        except ReplayError as exc:
            out.append(JobResult(spec, None, str(exc)))
        if on_done is not None:
            on_done(out[-1])
    return out


def _follow(
    specs: Sequence[JobSpec],
    futures: list[Future[Any]],
    messages: Any,
    progress: JobsProgress | None,
    on_done: Callable[[JobResult], None] | None,
) -> list[JobResult]:
    """Read the workers' progress until every job is done, redraw the line, hand each
    finished job to on_done; the results in the order of specs."""
    results: dict[int, JobResult] = {}
    while len(results) < len(futures):
        for index, f in enumerate(futures):
            if index not in results and f.done():
                results[index] = JobResult(specs[index], *_outcome(f))
                if on_done is not None:
                    on_done(results[index])
        try:
            index, done, total, _ = messages.get(timeout=0.2)
        except queue.Empty:
            continue
        if progress is not None:
            progress.update(index, done, total)
            progress.draw()
    if progress is not None:
        for index in range(len(futures)):
            if index not in progress.finished:
                progress.update(index, 1, 1)
        progress.draw(force=True)
    return [results[i] for i in range(len(futures))]


def with_relations(
    results: Sequence[JobResult], relations: Any, max_gap: float = 0.5
) -> list[JobResult]:
    """Each job's relation errors (estimator.evaluation.relation_errors) added to it."""
    from estimator.evaluation import relation_errors

    out = []
    for r in results:
        if r.result is None:
            out.append(r)
            continue
        e = relation_errors(r.result.track.stamps, r.result.track.poses, relations, max_gap)
        t, rot = e.translational, e.rotational
        figures = {"trans_mean": t.mean, "trans_std": t.std, "trans_max": t.max,
                   "rot_mean": rot.mean, "rot_std": rot.std, "count": float(t.count)}  # fmt: skip
        out.append(replace(r, relations=figures))
    return out


def run_study(
    log: RobotLog,
    grid: OccupancyGrid,
    base: ReplayOptions,
    study: StudyArgs,
    quiet: bool = False,
) -> int:
    """The command: run the study, write each job's poses, print the table (exit status)."""
    from estimator.evaluation import read_relations

    try:
        seeds = parse_seeds(study.seeds) if study.seeds else [base.seed or 0]
        specs = job_specs(seeds, parse_vary(study.vary))
        relations = read_relations(study.relations) if study.relations is not None else None
    except ValueError as exc:
        raise ReplayError(str(exc)) from exc
    if study.jobs < 1:
        raise ReplayError(f"--jobs must be ≥ 1, not {study.jobs}")
    jobs = min(study.jobs, len(specs))
    print(f"study: {len(specs)} jobs ({', '.join(s.label for s in specs[:6])}"
          f"{', …' if len(specs) > 6 else ''}), {jobs} at a time")  # fmt: skip
    out = study.out

    def write(r: JobResult) -> None:
        if r.result is not None and out is not None:
            path = job_out_path(out, r.spec)
            write_poses_csv(path, r.result.track)
            print(f"wrote {path} ({len(r.result.track)} poses)", flush=True)

    t0 = time.perf_counter()
    progress = None if quiet else JobsProgress(specs)
    results = run_jobs(log, grid, base, specs, jobs, progress, on_done=write)
    wall = time.perf_counter() - t0
    if relations is not None:
        results = with_relations(results, relations)
    ok = [r for r in results if r.result is not None]
    if ok:
        print(f"ray caster: {ok[0].result.ray_caster}")  # type: ignore[union-attr]
    print(summary_table(results, wall, jobs))
    return 0 if len(ok) == len(results) else 1


@dataclass(frozen=True, slots=True)
class StudyArgs:
    """The study's flags: --seeds, --vary (repeatable), --jobs, --relations, and --out."""

    seeds: str | None = None
    vary: tuple[str, ...] = ()
    jobs: int = 1
    relations: Path | None = None
    out: Path | None = None

    @classmethod
    def from_namespace(cls, args: Any, out: Path | None) -> StudyArgs:
        """From the command line's namespace (bridge/offline/arguments.py: study_* flags)."""
        return cls(
            seeds=getattr(args, "study_seeds", None),
            vary=tuple(getattr(args, "study_vary", None) or ()),
            jobs=getattr(args, "study_jobs", None) or 1,
            relations=getattr(args, "study_relations", None),
            out=out,
        )

    @property
    def wanted(self) -> bool:
        """A study rather than one replay: --seeds, --vary or --jobs was given."""
        return bool(self.seeds or self.vary or self.jobs > 1)


def summary_table(results: Sequence[JobResult], wall_s: float, jobs: int) -> str:
    """The study's table (markdown), and a line: wall time, the jobs' own time, speed-up."""
    rel = any(r.relations for r in results)
    head = "| job | settings | scans | s | scans/s | × real time | fit at the end |"
    if rel:
        head += " relation error m, mean ± std | max m | rotation °, mean ± std |"
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    own = 0.0
    for r in results:
        if r.result is None:
            lines.append(f"| {r.spec.index} | {r.spec.label} | failed: {r.error} |")
            continue
        res = r.result
        own += res.wall_time_s
        row = (
            f"| {r.spec.index} | {r.spec.label} | {res.scans_used} | {res.wall_time_s:.1f} "
            f"| {res.scans_per_s:.1f} | {res.real_time_factor:.1f} | {res.final_fit:.0%} |"
        )
        if rel and r.relations:
            e = r.relations
            row += (
                f" {e['trans_mean']:.4f} ± {e['trans_std']:.4f} | {e['trans_max']:.3f} "
                f"| {e['rot_mean']:.2f} ± {e['rot_std']:.2f} |"
            )
        lines.append(row)
    cpus = os.cpu_count() or 1
    lines.append(
        f"{len(results)} jobs, {jobs} at a time on {cpus} CPUs: {wall_s:.1f} s wall; the jobs' "
        f"own replay times add up to {own:.1f} s ({own / max(wall_s, 1e-9):.2f}× in parallel); "
        f"load {os.getloadavg()[0]:.2f}"
    )
    return "\n".join(lines)
