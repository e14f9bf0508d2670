"""Trajectory accuracy: Kümmerle et al. 2009 relation errors and absolute trajectory error.

Kümmerle, Steder, Dornhege, Ruhnke, Grisetti, Stachniss, Kleiner, "On measuring the accuracy
of SLAM algorithms", Autonomous Robots 27:397–407 (2009): for each ground-truth relation
δ*_ij between the poses at stamps t_i and t_j, the error is δ_ij ⊖ δ*_ij where δ_ij is the
same relation taken from the estimate; translational and rotational parts are reported
separately (mean, standard deviation, maximum), absolute (|·|) and squared (·²).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tb3_common.angles import wrap_angle

__all__ = [
    "ErrorStats",
    "RelationErrors",
    "TrajectoryError",
    "absolute_trajectory_error",
    "interpolate_poses",
    "read_relations",
    "relation_errors",
    "relative_pose",
]


def relative_pose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """δ = a⁻¹ ⊕ b: pose b expressed in the frame of pose a.

    a, b: (N, 3) or (3,) float64 [x, y, theta] → same shape.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    dx = b[..., 0] - a[..., 0]
    dy = b[..., 1] - a[..., 1]
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[..., 2] - a[..., 2])], axis=-1)


def interpolate_poses(
    stamps: np.ndarray, poses: np.ndarray, t: np.ndarray, max_gap: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Poses at times ``t`` by linear interpolation (yaw unwrapped first).

    stamps: (K,) increasing; poses: (K, 3); t: (N,). Returns (poses (N, 3), valid (N,) bool):
    a time outside [stamps[0], stamps[-1]], or whose neighbours are more than ``max_gap``
    seconds apart, is invalid (its pose is the nearest one, for convenience).
    """
    stamps = np.asarray(stamps, dtype=np.float64)
    poses = np.asarray(poses, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    if len(stamps) == 0:
        return np.zeros((len(t), 3)), np.zeros(len(t), dtype=bool)
    yaw = np.unwrap(poses[:, 2])
    out = np.stack(
        [
            np.interp(t, stamps, poses[:, 0]),
            np.interp(t, stamps, poses[:, 1]),
            np.interp(t, stamps, yaw),
        ],
        axis=-1,
    )
    out[:, 2] = wrap_angle(out[:, 2])
    valid = (t >= stamps[0]) & (t <= stamps[-1])
    if max_gap is not None and len(stamps) > 1:
        hi = np.clip(np.searchsorted(stamps, t, side="left"), 1, len(stamps) - 1)
        gap = stamps[hi] - stamps[hi - 1]
        exact = np.isclose(stamps[hi], t) | np.isclose(stamps[hi - 1], t)
        valid &= (gap <= max_gap) | exact
    return out, valid


def read_relations(path: str | Path) -> np.ndarray:
    """A Kümmerle ``.relations`` file: lines ``t1 t2 x y z roll pitch yaw`` → (R, 5) [t1, t2, x, y, yaw]."""
    rows = []
    for lineno, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 8:
            raise ValueError(
                f"{path}:{lineno}: expected 't1 t2 x y z roll pitch yaw', got {line!r}"
            )
        try:
            v = [float(f) for f in fields[:8]]
        except ValueError as exc:
            raise ValueError(f"{path}:{lineno}: not a number in {line!r}") from exc
        rows.append([v[0], v[1], v[2], v[3], v[7]])
    if not rows:
        raise ValueError(f"{path}: no relations")
    return np.asarray(rows, dtype=np.float64)


@dataclass(frozen=True, slots=True)
class ErrorStats:
    mean: float
    std: float
    max: float
    count: int

    @classmethod
    def of(cls, values: np.ndarray) -> ErrorStats:
        if len(values) == 0:
            return cls(float("nan"), float("nan"), float("nan"), 0)
        return cls(
            float(np.mean(values)), float(np.std(values)), float(np.max(values)), len(values)
        )


@dataclass(frozen=True, slots=True)
class RelationErrors:
    """Kümmerle relation errors: translational in metres, rotational in degrees."""

    translational: ErrorStats
    rotational: ErrorStats
    translational_squared: ErrorStats  # m²
    rotational_squared: ErrorStats  # deg²
    skipped: int  # relations whose stamps the estimate does not cover

    def as_dict(self) -> dict[str, object]:
        return {
            "translational_m": _d(self.translational),
            "rotational_deg": _d(self.rotational),
            "translational_squared_m2": _d(self.translational_squared),
            "rotational_squared_deg2": _d(self.rotational_squared),
            "skipped": self.skipped,
        }


def _d(s: ErrorStats) -> dict[str, float | int]:
    return {"mean": s.mean, "std": s.std, "max": s.max, "count": s.count}


def relation_errors(
    stamps: np.ndarray, poses: np.ndarray, relations: np.ndarray, max_gap: float = 0.5
) -> RelationErrors:
    """Errors of an estimated trajectory against ground-truth relations.

    stamps: (K,), poses: (K, 3) the estimate; relations: (R, 5) [t1, t2, dx, dy, dyaw].
    The estimate's poses at t1 and t2 are interpolated (neighbours at most ``max_gap`` s apart).
    """
    rel = np.asarray(relations, dtype=np.float64)
    p1, ok1 = interpolate_poses(stamps, poses, rel[:, 0], max_gap)
    p2, ok2 = interpolate_poses(stamps, poses, rel[:, 1], max_gap)
    ok = ok1 & ok2
    estimated = relative_pose(p1[ok], p2[ok])
    error = relative_pose(rel[ok][:, 2:5], estimated)  # δ* ⊖ δ, in the frame of δ*
    trans = np.hypot(error[:, 0], error[:, 1])
    rot = np.degrees(np.abs(wrap_angle(error[:, 2])))
    return RelationErrors(
        ErrorStats.of(trans),
        ErrorStats.of(rot),
        ErrorStats.of(trans**2),
        ErrorStats.of(rot**2),
        int((~ok).sum()),
    )


@dataclass(frozen=True, slots=True)
class TrajectoryError:
    """Absolute trajectory error (no alignment: both trajectories are in the map frame)."""

    position_rmse_m: float
    position: ErrorStats  # m
    yaw_rmse_deg: float
    yaw: ErrorStats  # deg


def absolute_trajectory_error(
    stamps: np.ndarray,
    poses: np.ndarray,
    gt_stamps: np.ndarray,
    gt_poses: np.ndarray,
    max_gap: float = 0.5,
) -> TrajectoryError:
    """ATE of ``poses`` (K, 3) at ``stamps`` against a ground truth interpolated to the same stamps."""
    gt, ok = interpolate_poses(gt_stamps, gt_poses, stamps, max_gap)
    est = np.asarray(poses, dtype=np.float64)[ok]
    gt = gt[ok]
    d = np.hypot(est[:, 0] - gt[:, 0], est[:, 1] - gt[:, 1])
    dyaw = np.degrees(np.abs(wrap_angle(est[:, 2] - gt[:, 2])))
    rmse = float(np.sqrt(np.mean(d**2))) if len(d) else float("nan")
    yaw_rmse = float(np.sqrt(np.mean(dyaw**2))) if len(d) else float("nan")
    return TrajectoryError(rmse, ErrorStats.of(d), yaw_rmse, ErrorStats.of(dyaw))
