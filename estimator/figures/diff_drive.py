"""The lecture's differential-drive sampling example: 100 robots, three command/noise settings.

The example and its parameters: docs/estimator-models.md §6.1.

x0 = (0, 0, π/4), L = 0.3 m, r = 0.05 m, N = 100; u = (3, 3) with α = 0.05; u = (3, −3) with
α = 0.05; u = (3, −3) with α1,2 = 0.05 and α3,4 = 0.15. The samples are propagated over a few
steps of Δt (each step draws fresh wheel noise). Headings use the physical sign (u_r − u_l):
u = (3, −3) spins the robot clockwise; the lecture's figure (u_l − u_r) spins it the other way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..motion import sample_diff_drive
from ._plot import draw_poses, pyplot, save

__all__ = ["CASES", "DiffDriveCase", "diff_drive_clouds", "plot_diff_drive"]

X0 = (0.0, 0.0, math.pi / 4)
WHEEL_RADIUS, WHEEL_SEPARATION, N_ROBOTS = 0.05, 0.3, 100
STEPS, DT = 4, 1.0


@dataclass(frozen=True)
class DiffDriveCase:
    title: str
    u: tuple[float, float]
    alphas: tuple[float, float, float, float]


CASES = (
    DiffDriveCase("u = (3, 3), α = 0.05", (3.0, 3.0), (0.05, 0.05, 0.05, 0.05)),
    DiffDriveCase("u = (3, −3), α = 0.05", (3.0, -3.0), (0.05, 0.05, 0.05, 0.05)),
    DiffDriveCase("u = (3, −3), α1,2 = 0.05, α3,4 = 0.15", (3.0, -3.0), (0.05, 0.05, 0.15, 0.15)),
)


def diff_drive_clouds(
    case: DiffDriveCase,
    rng: np.random.Generator,
    n: int = N_ROBOTS,
    steps: int = STEPS,
    dt: float = DT,
) -> np.ndarray:
    """Poses of n robots after 0..steps steps: (steps + 1, n, 3)."""
    out = np.empty((steps + 1, n, 3))
    out[0] = X0
    for k in range(steps):
        out[k + 1] = sample_diff_drive(
            case.u, out[k], dt, WHEEL_RADIUS, WHEEL_SEPARATION, case.alphas, rng
        )
    return out


def plot_diff_drive(outdir: Path, seed: int = 0) -> Path:
    plt = pyplot()
    rng = np.random.default_rng(seed)
    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    colors = plt.cm.viridis(np.linspace(0.1, 0.9, STEPS))
    for ax, case in zip(axes, CASES, strict=True):
        clouds = diff_drive_clouds(case, rng)
        arrow = (
            0.04 if case.u[0] == case.u[1] else 0.012
        )  # the spinning clouds are ten times smaller
        for k in range(1, STEPS + 1):
            draw_poses(ax, clouds[k], colors[k - 1], arrow, label=f"t = {k * DT:g} s")
        draw_poses(ax, clouds[:1, :1].reshape(1, 3), "red", 2 * arrow, label="x0")
        ax.set_title(case.title)
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"sample differential drive: N = {N_ROBOTS}, L = {WHEEL_SEPARATION}, r = {WHEEL_RADIUS}, x0 = (0, 0, π/4)"
    )
    return save(fig, outdir, "diff_drive_samples")
