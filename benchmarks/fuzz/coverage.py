"""Coverage-guided fuzzing with atheris (libFuzzer for Python) of fuzz_all's targets.

The ``fuzz_*.py`` harnesses beside this file import their targets under atheris'
instrumentation and hand each libFuzzer input to the same harness, with the same checks, as
``benchmarks/fuzz_all.py`` does: an undocumented exception or a failed check is a crash,
which libFuzzer reports and saves (``crash-<sha1>`` in the working directory). The first byte
of an input picks the target when a harness has several. The harnesses keep their parser's
state from one input to the next, as a serial stream does (the emulators take ~15 ms to
build); a crash input therefore reproduces in the state the run had reached, and a rerun of
just that input may need the inputs before it.

    .venv/bin/pip install -e .[fuzz]
    .venv/bin/python benchmarks/fuzz/fuzz_dynamixel.py -max_total_time=180 CORPUS_DIR
"""

from __future__ import annotations

import importlib
import sys
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["fuzz_main"]


def fuzz_main(module: str, *names: str) -> None:
    """Seed CORPUS_DIR (libFuzzer's first directory argument) with the samples of the targets
    ``names`` of ``module``'s TARGETS (all of them when none is named), then fuzz. The module
    is imported under atheris' instrumentation."""
    import atheris

    with atheris.instrument_imports(include=["drivers", "firmware_sim", "fuzz"]):
        every = importlib.import_module(module).TARGETS
    from fuzz.runner import Target, Violation

    targets = [t for t in every if not names or t.name in names]
    if not targets:
        raise SystemExit(f"{module} has no target {names}")

    workdir = Path(tempfile.mkdtemp(prefix="tb3-atheris-"))
    built: list[list[Any]] = []  # [target, harness, samples]
    for target in targets:
        assert isinstance(target, Target)
        harness, samples = target.build(workdir)
        built.append([target, harness, samples])
    corpus = next((Path(a) for a in sys.argv[1:] if not a.startswith("-")), None)
    if corpus is not None:
        corpus.mkdir(parents=True, exist_ok=True)
        for k, (_, _, samples) in enumerate(built):
            for i, sample in enumerate(samples):
                (corpus / f"seed-{k}-{i}").write_bytes(bytes((k,)) + sample.data)

    def one_input(data: bytes) -> None:
        if not data:
            return
        entry = built[data[0] % len(built)]
        target, harness, _ = entry
        try:
            harness.run(data[1:])
        except target.allowed:
            pass
        except Violation:
            entry[1], _ = target.build(workdir)  # a fresh parser for the inputs after this one
            raise

    atheris.Setup(sys.argv, one_input)
    atheris.Fuzz()
