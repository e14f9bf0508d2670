"""replay's parameter study (bridge/offline/replay_jobs.py): seeds and --vary sets parsed into
jobs, run in parallel worker processes with the same poses as one replay each, one table."""

from __future__ import annotations

import io
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_replay import _record_synthetic, room, synthetic_log

from bridge.cli import main as cli_main
from bridge.logs.poses import read_poses_csv
from bridge.offline.replay import ReplayOptions, replay_log
from bridge.offline.replay_jobs import (
    JobSpec,
    JobsProgress,
    job_out_path,
    job_specs,
    parse_seeds,
    parse_vary,
    run_jobs,
    summary_table,
)
from estimator.mapping import write_map_server_map


def test_seeds_and_sets_make_every_combination() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3, 0,7-8,3") == [3, 0, 7, 8]
    for bad in ("", "a", "4-2", "-1", "0-100000"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)
    vary = parse_vary(["particles=500,2000", "beam_model.z_hit=0.8,0.9", "mcl.kld=true"])
    assert vary == [
        ("particles", [500, 2000]),
        ("beam_model.z_hit", [0.8, 0.9]),
        ("mcl.kld", [True]),
    ]
    for bad in ("particles", "speed=3", "particles=0", "particles=", "beam_model.=1", "beams=x"):
        with pytest.raises(ValueError, match="--vary"):
            parse_vary([bad])
    with pytest.raises(ValueError, match="twice"):
        parse_vary(["beams=1", "beams=2"])
    specs = job_specs([0, 1], vary[:2])
    assert len(specs) == 8 and [s.index for s in specs] == list(range(8))
    assert specs[1].label == "particles=500 beam_model.z_hit=0.8 seed=1"
    opts = specs[3].options(ReplayOptions(beam_model={"z_rand": 0.1}))
    assert (opts.seed, opts.particles, opts.beam_model) == (1, 500, {"z_rand": 0.1, "z_hit": 0.9})
    assert job_out_path(Path("out/p.csv"), specs[3]) == Path(
        "out/p-particles500-z_hit0.9-seed1.csv"
    )
    assert job_out_path(Path("p.csv"), JobSpec(0, 4)) == Path("p-seed4.csv")


OPTS = ReplayOptions(particles=200, beams=30, ray_caster="march", initial_std=(0.1, 0.1, 0.1))


@pytest.mark.timeout(180)
def test_jobs_in_processes_give_the_poses_of_one_replay_each() -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=30)
    base = replace(OPTS, initial_pose=tuple(truth[0]))
    specs = job_specs([0, 1], parse_vary(["particles=150,250"]))
    stream = io.StringIO()
    progress = JobsProgress(specs, stream, every_s=0.0)
    finished: list[int] = []  # handed over as each job ends, before run_jobs returns
    results = run_jobs(
        log, grid, base, specs, jobs=2, progress=progress,
        on_done=lambda r: finished.append(r.spec.index),
    )  # fmt: skip
    assert [r.spec for r in results] == specs and all(r.error == "" for r in results)
    assert sorted(finished) == [0, 1, 2, 3]
    for r in results:
        alone = replay_log(log, grid, r.spec.options(base))
        assert r.result is not None and r.result.particles == r.spec.settings[0][1]
        np.testing.assert_array_equal(r.result.track.poses, alone.track.poses)
    assert not np.array_equal(results[0].result.track.poses, results[1].result.track.poses)  # type: ignore[union-attr]
    assert "replay jobs 4/4 done" in stream.getvalue()
    table = summary_table(results, 3.0, 2)
    assert table.count("\n| ") == 4 and "2 at a time" in table and "× in parallel" in table


def test_a_failing_job_is_reported_and_the_others_run() -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=10)
    base = replace(OPTS, initial_pose=tuple(truth[0]))
    specs = job_specs([0], parse_vary(["beam_model.z_hit=0.8,-5"]))
    results = run_jobs(log, grid, base, specs, jobs=2)
    assert results[0].result is not None and results[1].result is None
    assert "estimator settings" in results[1].error
    assert "failed: estimator settings" in summary_table(results, 1.0, 2)
    with pytest.raises(ValueError, match="--jobs"):
        run_jobs(log, grid, base, specs, jobs=0)


@pytest.mark.timeout(240)
def test_cli_study_writes_one_file_per_job_and_one_table(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=30)
    bag = tmp_path / "rec"
    _record_synthetic(bag, log)
    yaml = write_map_server_map(grid.data, grid.resolution, grid.origin[:2], tmp_path / "room.yaml")
    x, y, yaw = truth[0]
    argv = [
        "replay", str(bag), "--map", str(yaml), f"--initial-pose={x},{y},{yaw}",
        "--particles", "200", "--beams", "30", "--ray-caster", "march",
        "--initial-std=0.1,0.1,0.1", "--out", str(tmp_path / "p.csv"),
        "--seeds", "0-2", "--jobs", "2",
    ]  # fmt: skip
    assert cli_main(argv) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert "study: 3 jobs (seed=0, seed=1, seed=2), 2 at a time" in out
    assert out.count("\n| ") == 4 and "3 jobs, 2 at a time" in out  # the header, 3 rows
    assert "replay jobs 3/3 done" in captured.err  # the progress line
    for seed in range(3):
        est = read_poses_csv(tmp_path / f"p-seed{seed}.csv")
        assert len(est) == 30
        assert np.mean(np.hypot(*(est.poses[10:, :2] - truth[10:, :2]).T)) < 0.05
    assert cli_main([*argv[:-4], "--seeds", "3-1"]) == 1
    assert "tb3-bridge replay: error: --seeds" in capsys.readouterr().err
