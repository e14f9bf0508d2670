"""Child processes for the tests and benchmarks: a command whose output lines a daemon thread
collects, so that waiting for a line never blocks on a pipe and a full pipe never stalls the
child. One class for every place that starts ``tb3-bridge`` or ``python -m firmware_sim``:
tests/test_sim_e2e.py, tests/test_security.py, tests/hostile_harness.py,
tests/test_view_browser.py and benchmarks/bench_fleet.py (which puts tests/ on ``sys.path``).

    with Proc([sys.executable, "-m", "bridge.cli", "sim", ...]) as sim:
        sim.wait_line("tb3-bridge sim:", 60)

On leaving the ``with`` block the process is stopped (SIGINT, then SIGKILL) and reaped, and
its reader thread joined; on an exception its last lines are printed first (pytest shows
them with the failure). :func:`procs` does the same for several processes started in turn.
"""

from __future__ import annotations

import re
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType

__all__ = ["Proc", "procs"]

POLL_S = 0.05


# A process's start-up line: python, numpy, numba's cached kernels and Zenoh load in 2-3 CPU-s,
# which beside two CPU-burning processes and other work (load 8) took 20 s of wall time for
# firmware_sim. This bounds the start, not anything the tests measure.
START_TIMEOUT_S = 60.0


class Proc:
    """``argv`` started with its output read line by line into :attr:`lines` (newlines
    stripped). ``output="stdout"``: stdout and stderr together; ``"stderr"``: stderr only,
    stdout discarded (a ``--json`` status stream nobody reads)."""

    def __init__(
        self,
        argv: list[str],
        *,
        env: dict[str, str] | None = None,
        cwd: Path | str | None = None,
        output: str = "stdout",
    ) -> None:
        if output not in ("stdout", "stderr"):
            raise ValueError(f"output must be 'stdout' or 'stderr', not {output!r}")
        self.argv = argv
        merged = output == "stdout"
        self.p = subprocess.Popen(
            argv,
            stdout=subprocess.PIPE if merged else subprocess.DEVNULL,
            stderr=subprocess.STDOUT if merged else subprocess.PIPE,
            text=True,
            bufsize=1,
            env=env,
            cwd=cwd,
        )
        self._stream = self.p.stdout if merged else self.p.stderr
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self._stream is not None
        for line in self._stream:
            self.lines.append(line.rstrip("\n"))

    @property
    def pid(self) -> int:
        return self.p.pid

    def running(self) -> bool:
        return self.p.poll() is None

    def output(self, last: int = 40) -> str:
        """The last ``last`` lines, for a failure message."""
        return "\n".join(self.lines[-last:])

    def wait_line(self, needle: str, timeout: float = START_TIMEOUT_S) -> str:
        """The first line containing ``needle``, waiting up to ``timeout`` s for it;
        AssertionError (with the output so far) when the process ends or time runs out."""
        return self.wait_match(re.escape(needle), timeout).string

    def wait_match(self, pattern: str, timeout: float = START_TIMEOUT_S) -> re.Match[str]:
        """:meth:`wait_line` for a regular expression: its first match in a line."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        seen = 0
        while True:
            exited = not self.running() and not self._reader.is_alive()
            lines = self.lines[:]  # the reader appends meanwhile
            for line in lines[seen:]:
                if m := rx.search(line):
                    return m
            seen = len(lines)
            if exited or time.monotonic() > deadline:
                state = (
                    f"exited with {self.p.returncode}" if exited else f"no line in {timeout:g} s"
                )
                raise AssertionError(
                    f"{pattern!r} not printed by {' '.join(self.argv[:4])} ({state}):\n"
                    + self.output()
                )
            time.sleep(POLL_S)

    def wait_paths(self, paths: list[Path], timeout: float = 60.0) -> None:
        """Until every path exists (an emulator's links); AssertionError (with the output so
        far) when the process ends first or time runs out."""
        deadline = time.monotonic() + timeout
        while not all(p.exists() for p in paths):
            if not self.running() or time.monotonic() > deadline:
                state = f"exited with {self.p.poll()}" if not self.running() else "timed out"
                missing = [str(p) for p in paths if not p.exists()]
                raise AssertionError(f"{missing} never appeared ({state}):\n{self.output()}")
            time.sleep(POLL_S)

    def text(self) -> str:
        """Everything it printed so far."""
        return "\n".join(self.lines)

    def stop(self, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
        """Send ``sig`` (when still running), wait up to ``timeout`` s, then SIGKILL; reap,
        join the reader, close the pipe. The exit status (negative: killed by a signal)."""
        if self.running():
            self.p.send_signal(sig)
        try:
            code = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            code = self.p.wait(5)
        self._reader.join(5)
        if self._stream is not None:
            self._stream.close()
        return code

    def __enter__(self) -> Proc:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is not None:
            print(f"--- output of {' '.join(self.argv[:4])} ...:\n{self.output(80)}")
        self.stop()


@contextmanager
def procs(sig: int = signal.SIGKILL, timeout: float = 5.0) -> Iterator[list[Proc]]:
    """A list to append started processes to; at the end each one still running is sent
    ``sig`` (the last started first) and reaped; on an exception their output is printed."""
    started: list[Proc] = []
    try:
        yield started
    except BaseException:
        for proc in started:
            print(f"--- output of {' '.join(proc.argv[:4])} ...:\n{proc.output(80)}")
        raise
    finally:
        for proc in reversed(started):
            proc.stop(sig, timeout)
