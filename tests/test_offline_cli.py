"""map-from-log, eval and calibrate from the command line, on synthetic logs whose answers are
known: the room comes out where it is, errors match a shifted trajectory, EM finds the
parameters the readings were drawn with."""

from __future__ import annotations

import gzip
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bridge.cli import main as cli_main
from bridge.config import load_config
from bridge.logs.poses import PoseTrack, write_poses_csv
from estimator.maps import load_map
from estimator.raycast import make_ray_caster
from estimator.sensors import BeamModelParams, sample_beam_range_finder_model
from tests.test_replay import LASER, _record_synthetic, room, synthetic_log, true_path


@pytest.fixture(scope="module", autouse=True)
def _matplotlib_fonts(tmp_path_factory: pytest.TempPathFactory) -> None:
    """matplotlib keeps the font files it has used open for the whole process; opening them
    here, before the per-test descriptor check starts, keeps that from looking like a leak."""
    from bridge.offline.tools import plot_trajectories

    track = PoseTrack(np.array([0.0, 1.0]), np.array([[-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]]))
    plot_trajectories(tmp_path_factory.mktemp("mpl") / "warm.png", track, track, room())


def _carmen_log(path: Path, n: int = 40) -> np.ndarray:
    """A CARMEN log of the test room: FLASER lines (180 beams, 1° from −90°) at known laser
    poses, plus ODOM lines; returns the laser poses (n, 3)."""
    grid = room()
    poses = true_path(n)
    caster = make_ray_caster(grid, 8.0, "exact")
    angles = -math.pi / 2 + np.arange(180) * (math.pi / 180)
    z = caster.cast_poses(poses, angles)
    with gzip.open(path, "wt") as fh:
        fh.write("# synthetic\nPARAM robot_frontlaser_offset 0.0 nohost 0\n")
        for k in range(n):
            t = 10.0 + 0.2 * k
            x, y, th = poses[k]
            fh.write(f"ODOM {x:.4f} {y:.4f} {th:.5f} 0 0 0 {t:.3f} host {t:.3f}\n")
            ranges = " ".join(f"{r:.3f}" for r in z[k])
            fh.write(
                f"FLASER 180 {ranges} {x:.5f} {y:.5f} {th:.5f} {x:.5f} {y:.5f} {th:.5f} "
                f"{t:.3f} host {t:.3f}\n"
            )
    return poses


def _wall_near(grid, x: float, y: float) -> bool:  # type: ignore[no-untyped-def]
    """An occupied cell within one cell of (x, y) (ray ends fall on a cell boundary)."""
    r = grid.resolution
    return any(
        grid.value_at(x + dx * r, y + dy * r) == 100 for dx in (-1, 0, 1) for dy in (-1, 0, 1)
    )


def test_map_from_carmen_log_finds_the_room(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "room-corrected.log.gz"
    _carmen_log(log)
    out = tmp_path / "maps" / "room.yaml"
    assert cli_main(["map-from-log", str(log), "--out", str(out), "--resolution", "0.05"]) == 0
    assert "40 scans" in capsys.readouterr().out
    grid = load_map(out)
    assert (out.with_suffix(".pgm")).is_file()
    # walls the forward-looking laser saw (x = +3, y = ±2), the block at x ∈ [0.5, 0.75], free inside
    assert (
        _wall_near(grid, 2.95, -0.5)
        and _wall_near(grid, 0.0, 1.95)
        and _wall_near(grid, 0.0, -1.95)
    )
    assert _wall_near(grid, 0.5, -0.25)
    assert not _wall_near(grid, 1.5, 0.8)
    assert grid.value_at(-1.0, -0.9) == 0 and grid.value_at(1.5, -1.0) == 0


def test_map_from_bag_with_a_pose_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=30)
    bag = tmp_path / "rec"
    _record_synthetic(bag, log)
    poses = write_poses_csv(
        tmp_path / "poses.csv", PoseTrack(np.array([s.stamp for s in log.scans]), truth)
    )
    out = tmp_path / "m.yaml"
    assert cli_main(["map-from-log", str(bag), "--poses", str(poses), "--out", str(out)]) == 0
    built = load_map(out)
    assert _wall_near(built, 2.95, -0.5) and built.value_at(-1.0, -0.9) == 0
    # a bag without poses, and poses that do not cover the scans, are refused
    assert cli_main(["map-from-log", str(bag), "--out", str(out)]) == 1
    assert "carries no poses: give --poses" in capsys.readouterr().err
    far = write_poses_csv(tmp_path / "far.csv", PoseTrack(np.array([1.0, 2.0]), truth[:2]))
    assert cli_main(["map-from-log", str(bag), "--poses", str(far), "--out", str(out)]) == 1
    assert "lies within the poses' span" in capsys.readouterr().err


def _relations(stamps: np.ndarray, poses: np.ndarray, path: Path) -> Path:
    lines = []
    for i in range(0, len(stamps) - 3, 2):
        a, b = poses[i], poses[i + 3]
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[0] - a[0], b[1] - a[1]
        dyaw = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
        lines.append(
            f"{stamps[i]:.6f} {stamps[i + 3]:.6f} {c * dx + s * dy:.6f} {-s * dx + c * dy:.6f} 0 0 0 {dyaw:.6f}"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def test_eval_relations_ground_truth_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    stamps = 50.0 + 0.2 * np.arange(40)
    truth = true_path(40)
    rel = _relations(stamps, truth, tmp_path / "room.relations")
    # the same trajectory seen in another frame: relations are frame-free, so no error
    moved = truth.copy()
    moved[:, 0] += 5.0
    moved[:, 2] += 0.0
    est = write_poses_csv(tmp_path / "est.csv", PoseTrack(stamps, moved))
    assert cli_main(["eval", str(est), "--relations", str(rel), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["relations"]["translational_m"]["count"] == 19
    assert doc["relations"]["translational_m"]["max"] < 1e-5
    # against ground truth the 5 m shift is the absolute error
    gt = write_poses_csv(tmp_path / "gt.csv", PoseTrack(stamps, truth))
    png = tmp_path / "plot.png"
    argv = ["eval", str(est), "--ground-truth", str(gt), "--plot", str(png)]
    assert cli_main(argv) == 0
    text = capsys.readouterr().out
    assert "position: RMSE 5.0000 m" in text and "over 40 of 40 poses" in text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # a time offset moves the estimate out of the relations' span
    assert cli_main(["eval", str(est), "--relations", str(rel), "--time-offset", "1000"]) == 0
    assert "0 evaluated (19 outside the estimate)" in capsys.readouterr().out
    assert cli_main(["eval", str(tmp_path / "missing.csv"), "--relations", str(rel)]) == 1


@pytest.mark.timeout(90)
def test_calibrate_recovers_the_beam_parameters(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=40)
    true_params = BeamModelParams(
        z_hit=0.7,
        z_short=0.15,
        z_max=0.05,
        z_rand=0.1,
        sigma_hit=0.05,
        lambda_short=1.0,
        max_range=3.5,
    )
    caster = make_ray_caster(grid, 3.5, "march")
    rng = np.random.default_rng(7)
    for k, s in enumerate(log.scans):
        laser = np.array(
            [
                [
                    truth[k, 0] + LASER[0] * math.cos(truth[k, 2]),
                    truth[k, 1] + LASER[0] * math.sin(truth[k, 2]),
                    truth[k, 2],
                ]
            ]
        )
        z_star = caster.cast_poses(laser, s.angles())[0]
        z = sample_beam_range_finder_model(z_star, true_params, rng)
        object.__setattr__(s, "ranges", np.where(z >= 3.5, 0.0, z).astype(np.float32))
    bag = tmp_path / "rec"
    _record_synthetic(bag, log)
    poses = write_poses_csv(
        tmp_path / "poses.csv", PoseTrack(np.array([s.stamp for s in log.scans]), truth)
    )
    yaml = tmp_path / "room.yaml"
    from estimator.mapping import write_map_server_map

    write_map_server_map(grid.data, grid.resolution, grid.origin[:2], yaml)
    out = tmp_path / "beam.toml"
    argv = [
        "calibrate",
        str(bag),
        "--map",
        str(yaml),
        "--poses",
        str(poses),
        "--beams",
        "360",
        "--out",
        str(out),
    ]
    assert cli_main(argv) == 0
    assert "sigma_hit" in capsys.readouterr().out
    learned = tomllib.loads(out.read_text())["beam_model"]
    assert learned["z_hit"] == pytest.approx(0.7, abs=0.05)
    assert learned["z_rand"] == pytest.approx(0.1, abs=0.04)
    assert learned["z_max"] == pytest.approx(0.05, abs=0.02)
    assert learned["sigma_hit"] == pytest.approx(0.05, rel=0.25)
    assert sum(learned[k] for k in ("z_hit", "z_short", "z_max", "z_rand")) == pytest.approx(1.0)
    # the snippet is a --config file the bridge accepts, and replay uses it
    cfg = load_config("replay", {}, out)
    assert cfg.beam_model["sigma_hit"] == learned["sigma_hit"] and "max_range" not in cfg.beam_model
