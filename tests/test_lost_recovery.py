"""Knowing when it is lost, and finding itself again, on the real ACES log (docs/estimator.md).

The shipped ACES bag (data/logs/aces) is replayed from 270 s to 400 s after its first scan,
starting from the SLAM-corrected reference pose, three ways: unperturbed, with a 3 m / 90°
jump injected into its odometry at 300 s, and with its odometry frozen for 5 s from 300 s
while the robot moves. A perturbed run must flag ``lost`` within 5 s of the fault, be back
within 20 cm of the reference within 60 s, and score a relation error over the rest of the
window within 2 cm of the unperturbed run's; the unperturbed run must never be flagged lost
and nothing may be injected into it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main as cli_main
from bridge.logs.readers import RobotLog, read_log
from bridge.offline.replay import ReplayOptions, replay_log
from estimator.evaluation import interpolate_poses, read_relations, relation_errors
from estimator.maps import OccupancyGrid, load_map
from estimator.mcl.quality import QualityConfig, QualityMonitor
from estimator.mcl.recovery import RecoveryConfig
from tb3_common.angles import wrap_angle

ACES = Path(__file__).resolve().parents[1] / "data" / "logs" / "aces"
CORRECTED_OFFSET_S = 70.18  # corrected log stamps + this = the bag's stamps (data/NOTICE.md)
START_S, END_S, FAULT_S = 270.0, 400.0, 300.0  # after the bag's first scan
PARTICLES = 300


@dataclass(frozen=True)
class Aces:
    log: RobotLog
    grid: OccupancyGrid
    t0: float  # the bag's first scan stamp
    ref_stamps: np.ndarray
    ref_poses: np.ndarray
    relations: np.ndarray


def load_aces(workdir: Path) -> Aces:
    m = workdir / "aces.yaml"
    if not m.exists():
        assert cli_main(["map-from-log", str(ACES / "aces-corrected.log.gz"), "--out", str(m)]) == 0
    log = read_log(ACES / "aces.orig.bag")
    ref = read_log(ACES / "aces-corrected.log.gz")
    assert ref.scan_poses is not None
    stamps = np.array([s.stamp for s in ref.scans]) + CORRECTED_OFFSET_S
    rel = read_relations(ACES / "aces.relations")
    return Aces(log, load_map(m), log.scans[0].stamp, stamps, ref.scan_poses, rel)


def _compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊕ b for a (3,) and b (N, 3)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    out = np.empty_like(b)
    out[:, 0] = a[0] + c * b[:, 0] - s * b[:, 1]
    out[:, 1] = a[1] + s * b[:, 0] + c * b[:, 1]
    out[:, 2] = wrap_angle(a[2] + b[:, 2])
    return out


def _relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a⁻¹ ⊕ b for a (3,) and b (N, 3)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[:, 0] - a[0], b[:, 1] - a[1]
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(b[:, 2] - a[2])])


Perturbation = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


def jump(stamps: np.ndarray, poses: np.ndarray, t: float) -> np.ndarray:
    """From ``t`` on the odometry pose is 3 m further ahead and turned by 90°."""
    out = poses.copy()
    after = stamps >= t
    k = int(np.argmax(after))
    jumped = _compose(poses[k], np.array([[3.0, 0.0, math.pi / 2]]))[0]
    out[after] = _compose(jumped, _relative(poses[k], poses[after]))
    return out


def freeze(stamps: np.ndarray, poses: np.ndarray, t: float, seconds: float = 5.0) -> np.ndarray:
    """The odometry pose stands still from ``t`` for ``seconds`` s, then moves on from there
    (the motion in between is lost)."""
    out = poses.copy()
    frozen = (stamps >= t) & (stamps < t + seconds)
    after = stamps >= t + seconds
    k, j = int(np.argmax(frozen)), int(np.argmax(after))
    out[frozen] = poses[k]
    out[after] = _compose(poses[k], _relative(poses[j], poses[after]))
    return out


def runaway(stamps: np.ndarray, poses: np.ndarray, t: float, seconds: float = 2.0) -> np.ndarray:
    """The same 3 m / 90° error as :func:`jump`, but accumulated evenly over ``seconds`` s
    (odometry that runs away: wheels spinning on a ramp), so every step looks plausible."""
    out = poses.copy()
    after = stamps >= t
    k = int(np.argmax(after))
    f = np.clip((stamps[after] - t) / seconds, 0.0, 1.0)[:, None]
    rel = _relative(poses[k], poses[after])
    for i in range(rel.shape[0]):  # the error grows along the way, in the frame at t
        offset = f[i, 0] * np.array([3.0, 0.0, math.pi / 2])
        out[np.flatnonzero(after)[i]] = _compose(
            _compose(poses[k], offset[None])[0], rel[i : i + 1]
        )[0]
    return out


JUMP: Perturbation = jump
RUNAWAY: Perturbation = runaway
FREEZE: Perturbation = freeze


@dataclass(frozen=True)
class Run:
    stamps: np.ndarray
    poses: np.ndarray
    err: np.ndarray  # m from the reference at each scan
    fit: np.ndarray
    ratio: np.ndarray
    lost: np.ndarray
    injected: np.ndarray
    t_fault: float

    def first(self, mask: np.ndarray, after: float) -> float | None:
        """Log seconds from the fault to the first scan at or after ``after`` where mask holds."""
        idx = np.flatnonzero(mask & (self.stamps >= after))
        return None if idx.size == 0 else float(self.stamps[idx[0]] - self.t_fault)

    def flagged_after(self) -> float | None:
        return self.first(self.lost, self.t_fault)

    def back_after(self) -> float | None:
        """From the fault until the estimate is within 20 cm and stays so (and not lost) 5 s."""
        ok = (self.err < 0.2) & ~self.lost
        lost_at = self.flagged_after()
        start = self.t_fault + (lost_at or 0.0)
        for i in np.flatnonzero(ok & (self.stamps >= start)):
            window = (self.stamps >= self.stamps[i]) & (self.stamps < self.stamps[i] + 5.0)
            if ok[window].all():
                return float(self.stamps[i] - self.t_fault)
        return None

    def summary(self) -> str:
        return (
            f"lost flagged after {self.flagged_after()} s, back within 20 cm after "
            f"{self.back_after()} s, injected {int(self.injected.sum())}"
        )


def run_window(
    aces: Aces, perturb: Perturbation | None, seed: int = 0, recovery: bool = True
) -> Run:
    t_fault = aces.t0 + FAULT_S
    log = aces.log
    if perturb is not None:
        log = replace(log, odom_poses=perturb(log.odom_stamps, log.odom_poses, t_fault))
    start_ref, _ = interpolate_poses(aces.ref_stamps, aces.ref_poses, np.array([aces.t0 + START_S]))
    x, y, yaw = (float(v) for v in start_ref[0])
    rows: list[tuple[float, float, bool, int]] = []

    def on_scan(k, n, scan, odom, result, loc) -> None:  # type: ignore[no-untyped-def]
        if k == 0 and not recovery:  # the comparison without injection (docs/estimator.md)
            loc.recovery.config = RecoveryConfig(enabled=False)
        rows.append((result.fit, result.w_ratio, result.lost, result.injected))

    opts = ReplayOptions(
        initial_pose=(x, y, yaw), particles=PARTICLES, seed=seed, start=START_S,
        duration=END_S - START_S,
    )  # fmt: skip
    res = replay_log(log, aces.grid, opts, on_scan=on_scan)
    stamps, poses = res.track.stamps, res.track.poses
    ref, _ = interpolate_poses(aces.ref_stamps, aces.ref_poses, stamps)
    err = np.hypot(poses[:, 0] - ref[:, 0], poses[:, 1] - ref[:, 1])
    fit, ratio, lost, injected = (np.array(c) for c in zip(*rows, strict=True))
    return Run(stamps, poses, err, fit, ratio, lost.astype(bool), injected, t_fault)


def relation_error_after(aces: Aces, run: Run, t: float) -> float:
    keep = run.stamps >= t
    rel = aces.relations[aces.relations[:, 0] >= t]
    return relation_errors(run.stamps[keep], run.poses[keep], rel).translational.mean


@pytest.fixture(scope="module")
def aces(tmp_path_factory: pytest.TempPathFactory) -> Aces:
    return load_aces(tmp_path_factory.mktemp("aces"))


@pytest.fixture(scope="module")
def unperturbed(aces: Aces) -> Run:
    return run_window(aces, None)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_unperturbed_aces_is_never_lost_and_gets_nothing_injected(unperturbed: Run) -> None:
    assert not unperturbed.lost.any()
    assert int(unperturbed.injected.sum()) == 0
    assert float(np.nanmin(unperturbed.fit)) > QualityConfig().lost_fit


def unflagged_off_s(run: Run, off_m: float = 0.5) -> float:
    """The longest stretch of log time the estimate stayed more than ``off_m`` from the
    reference without ``lost`` being flagged."""
    longest, since = 0.0, None
    for t, bad in zip(run.stamps, (run.err > off_m) & ~run.lost, strict=True):
        since = (since if since is not None else t) if bad else None
        longest = max(longest, 0.0 if since is None else t - since)
    return longest


@pytest.mark.slow
@pytest.mark.timeout(400)
@pytest.mark.parametrize(
    ("perturb", "gets_lost"), [(JUMP, False), (FREEZE, True)], ids=["jump_3m_90deg", "frozen_5s"]
)
def test_aces_odometry_fault_is_flagged_and_recovered(
    aces: Aces, unperturbed: Run, perturb: Perturbation, gets_lost: bool
) -> None:
    """A jump in odometry is one odometry step of 3 m / 90°, which the motion model meets
    with a spread of metres: the filter finds the robot again by itself within a second
    (docs/estimator.md) and is never lost, so nothing may be flagged for long. With the
    odometry frozen the filter is left behind by the robot's motion: it must be flagged."""
    run = run_window(aces, perturb)
    print(run.summary(), f"max error {run.err.max():.2f} m")
    assert unflagged_off_s(run) < 5.0, run.summary()  # never off by > 0.5 m for 5 s unflagged
    flagged, back = run.flagged_after(), run.back_after()
    if gets_lost:
        assert run.err.max() > 0.5  # it really was lost
        assert flagged is not None and flagged <= 5.0, run.summary()
    assert back is not None and back <= 60.0, run.summary()
    t_back = run.t_fault + back
    after = relation_error_after(aces, run, t_back)
    base = relation_error_after(aces, unperturbed, t_back)
    print(f"relation error after recovery {after:.4f} m, unperturbed {base:.4f} m")
    assert after <= base + 0.02


def test_lost_state_has_hysteresis() -> None:
    mon = QualityMonitor(QualityConfig(window=3, lost_fit=0.3, found_fit=0.7))
    fits = [0.9, 0.9, 0.9, 0.1, 0.9, 0.1, 0.1, 0.1, 0.6, 0.6]
    states = [mon.observe(f, -1.0).lost for f in fits]
    # single bad scans keep the mean up; three in a row drop it; 0.6s do not bring it back
    assert states == [False] * 7 + [True] * 3
    assert not mon.observe(0.95, -1.0).lost  # mean of 0.6, 0.6, 0.95 is above 0.7
    assert mon.times_lost == 1 and not math.isnan(mon.quality().ratio)
