"""Pose files: a trajectory as stamps, poses and covariances, and its CSV form.

``write_poses_csv`` writes ``stamp,x,y,yaw`` plus the upper triangle of the 3×3 covariance over
[x, y, yaw] (what ``tb3-bridge replay --out`` produces); ``read_poses_csv`` reads that, or any
CSV with a ``stamp,x,y,yaw`` header, or plain ``stamp x y yaw`` rows (ground-truth files).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["CSV_COLUMNS", "PoseTrack", "read_poses_csv", "write_poses_csv"]


@dataclass(frozen=True, slots=True)
class PoseTrack:
    """Poses over time: stamps (N,), poses (N, 3) [x, y, yaw], covariances (N, 3, 3) or None."""

    stamps: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.stamps)


CSV_COLUMNS = (
    "stamp",
    "x",
    "y",
    "yaw",
    "cov_xx",
    "cov_xy",
    "cov_xyaw",
    "cov_yy",
    "cov_yyaw",
    "cov_yawyaw",
)
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


def write_poses_csv(path: str | Path, track: PoseTrack) -> Path:
    """``stamp,x,y,yaw`` + the upper triangle of the 3×3 covariance over [x, y, yaw]."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS if track.covariances is not None else CSV_COLUMNS[:4])
        for k in range(len(track)):
            row = [f"{track.stamps[k]:.9f}"] + [f"{v:.9f}" for v in track.poses[k]]
            if track.covariances is not None:
                row += [f"{track.covariances[k][i, j]:.9g}" for i, j in _UPPER]
            w.writerow(row)
    return path


def read_poses_csv(path: str | Path) -> PoseTrack:
    """A pose file: CSV with a ``stamp,x,y,yaw`` header (covariance columns optional), or plain
    whitespace/comma separated ``stamp x y yaw`` rows (``#`` comments allowed)."""
    path = Path(path)
    try:
        lines = [ln.strip() for ln in path.read_text().splitlines()]
    except OSError as exc:
        raise ValueError(f"{path}: {exc}") from exc
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    if not lines:
        raise ValueError(f"{path}: no poses")
    header = [h.strip().lower() for h in lines[0].replace(",", " ").split()]
    has_header = "stamp" in header or "x" in header
    cols = header if has_header else list(CSV_COLUMNS[: len(header)])
    if not {"stamp", "x", "y", "yaw"} <= set(cols):
        raise ValueError(f"{path}: the header must name stamp, x, y, yaw (it has {cols})")
    rows = []
    for n, ln in enumerate(lines[1:] if has_header else lines, 2 if has_header else 1):
        try:
            rows.append([float(v) for v in ln.replace(",", " ").split()])
        except ValueError as exc:
            raise ValueError(f"{path}:{n}: not a number in {ln!r}") from exc
        if len(rows[-1]) != len(cols):
            raise ValueError(f"{path}:{n}: expected {len(cols)} values, got {len(rows[-1])}")
    a = np.asarray(rows, dtype=np.float64).reshape(-1, len(cols))
    pick = [cols.index(c) for c in ("stamp", "x", "y", "yaw")]
    order = np.argsort(a[:, pick[0]], kind="stable")
    a = a[order]
    covs = None
    if all(c in cols for c in CSV_COLUMNS[4:]):
        covs = np.zeros((len(a), 3, 3))
        for name, (i, j) in zip(CSV_COLUMNS[4:], _UPPER, strict=True):
            covs[:, i, j] = covs[:, j, i] = a[:, cols.index(name)]
    return PoseTrack(a[:, pick[0]], a[:, pick[1:]], covs)
