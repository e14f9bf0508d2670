"""Command-line value types that ``tb3-bridge`` and ``python -m firmware_sim`` parse alike.
Imports nothing but argparse (the bridge builds every command's parser for ``--help``)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

__all__ = ["robot_count"]


def robot_count(maximum: int | None = None) -> Callable[[str], int]:
    """An argparse type for ``--robots N``: a whole number from 1 (to ``maximum``)."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a whole number of robots, got {text!r}"
            ) from None
        if maximum is not None and not 1 <= n <= maximum:
            raise argparse.ArgumentTypeError(f"--robots must be 1..{maximum}, got {n}")
        if n < 1:
            raise argparse.ArgumentTypeError(f"a fleet needs at least one robot, got {n}")
        return n

    return parse
