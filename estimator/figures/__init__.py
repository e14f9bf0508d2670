"""Scripts that reproduce the lecture's figures as PNG files (matplotlib: the 'plot' extra).

The lecture and its figures' parameters: docs/estimator-models.md §6.

``python -m estimator.figures OUTDIR`` writes every figure. Each module keeps the numbers
behind its figure in a plain function (tests check those statistics, not the pictures):
- :mod:`.diff_drive`: diff_drive_clouds — the three differential-drive sampling examples;
- :mod:`.motion_map`: motion_with_map_samples — free-space vs map-aware samples;
- :mod:`.landmark_mcl`: landmark_mcl_run — MCL with six landmarks;
- :mod:`.range_mcl`: range_mcl_run — MCL with a range finder on the TurtleBot3 World map.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .diff_drive import diff_drive_clouds, plot_diff_drive
from .landmark_mcl import landmark_mcl_run, plot_landmark_mcl
from .motion_map import motion_with_map_samples, plot_motion_with_map
from .range_mcl import plot_range_mcl, range_mcl_run

__all__ = [
    "FIGURES",
    "diff_drive_clouds",
    "landmark_mcl_run",
    "motion_with_map_samples",
    "plot_diff_drive",
    "plot_landmark_mcl",
    "plot_motion_with_map",
    "plot_range_mcl",
    "range_mcl_run",
    "write_all",
]

FIGURES: dict[str, Callable[[Path, int], Path]] = {
    "diff_drive": plot_diff_drive,
    "motion_with_map": plot_motion_with_map,
    "mcl_landmarks": plot_landmark_mcl,
    "mcl_range_finder": plot_range_mcl,
}


def write_all(outdir: Path, seed: int = 0, only: list[str] | None = None) -> list[Path]:
    """Write the figures (all, or the names in ``only``) into outdir; returns their paths."""
    names = only or list(FIGURES)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; choose from {sorted(FIGURES)}")
    return [FIGURES[n](Path(outdir), seed) for n in names]
