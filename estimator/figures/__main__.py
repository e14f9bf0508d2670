"""``python -m estimator.figures OUTDIR [--seed N] [--only NAME ...]``: write the figures."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import FIGURES, write_all


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m estimator.figures", description=__doc__)
    parser.add_argument("outdir", type=Path, help="directory for the PNG files (created)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--only", nargs="+", choices=sorted(FIGURES), help="just these figures")
    args = parser.parse_args(argv)
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(
            "matplotlib is needed for the figures: pip install 'tb3-bridge[plot]'", file=sys.stderr
        )
        return 2
    for path in write_all(args.outdir, args.seed, args.only):
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
