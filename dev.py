#!/usr/bin/env python3
"""Set up the project in ./.venv on first use, then run the main job or the test suite.

    python3 dev.py sim [ARGS...]   # tb3-bridge sim: emulated robot + bridge + Zenoh
    python3 dev.py test [ARGS...]  # ruff, mypy and the whole pytest suite
    python3 dev.py bench           # the benchmark scripts in benchmarks/

Only needs Python >= 3.11. Re-installs when pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
STAMP = VENV / ".tb3-installed"
PACKAGES = ["bridge", "drivers", "estimator", "firmware_sim", "tb3_common"]


def run(*cmd: str | Path) -> None:
    result = subprocess.run([str(c) for c in cmd], cwd=ROOT)
    if result.returncode != 0:
        sys.exit(result.returncode)


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"tb3-bridge needs Python >= 3.11 (this is {sys.version.split()[0]})")
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text() == digest and PY.exists():
        return
    if not PY.exists():
        print("dev.py: creating .venv ...", flush=True)
        run(sys.executable, "-m", "venv", VENV)
    print("dev.py: installing tb3-bridge and its test tools into .venv ...", flush=True)
    run(PY, "-m", "pip", "install", "--quiet", "--upgrade", "pip")
    run(PY, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[test]")
    STAMP.write_text(digest)


def main(argv: list[str]) -> None:
    if not argv or argv[0] not in ("sim", "test", "bench"):
        sys.exit(__doc__)
    ensure_venv()
    cmd, rest = argv[0], argv[1:]
    if cmd == "sim":
        os.execv(BIN / "tb3-bridge", [str(BIN / "tb3-bridge"), "sim", *rest])
    elif cmd == "test":
        run(BIN / "ruff", "check", *PACKAGES, "tests", "benchmarks")
        run(BIN / "mypy", *PACKAGES)
        run(PY, "-m", "pytest", *rest)
    else:
        for script in sorted((ROOT / "benchmarks").glob("bench_*.py")):
            print(f"== {script.name}", flush=True)
            run(PY, script)


if __name__ == "__main__":
    main(sys.argv[1:])
