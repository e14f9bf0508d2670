"""Acceptance on the real ACES log (docs/offline.md): map from the SLAM-corrected poses, replay the
raw bag's odometry + scans with the beam-model MCL from the first corrected pose, and score
against the Kümmerle et al. 2009 relations.

The test replays the first 240 s after that pose (1496 scans, 236 relations inside) with 300
particles, to stay under two minutes on a loaded machine; the README figures are full runs
(docs/offline.md). Measured on this part (seeds 0, 1, 2): translational error mean 0.0529,
0.0531, 0.0529 m (max 0.17–0.23 m), rotational mean 0.355–0.357°. The bounds leave ~50 %.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bridge.cli import main as cli_main
from bridge.logs.poses import read_poses_csv
from estimator.evaluation import read_relations, relation_errors

ACES = Path(__file__).resolve().parents[1] / "data" / "logs" / "aces"
# first FLASER pose of aces-corrected.log.gz; its scan is the bag's at 70.18 + 21.02 s,
# 20.9 s after the bag's first scan (data/NOTICE.md: corrected stamps + 70.18 s = bag stamps)
FIRST_POSE = "0.89706,-0.180771,-0.454003"
START_S = "20.9"


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_aces_relation_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    m = tmp_path / "aces.yaml"
    assert cli_main(["map-from-log", str(ACES / "aces-corrected.log.gz"), "--out", str(m)]) == 0
    poses = tmp_path / "poses.csv"
    argv = [
        "replay", str(ACES / "aces.orig.bag"), "--map", str(m), "--initial-pose", FIRST_POSE,
        "--start", START_S, "--duration", "240", "--particles", "300", "--seed", "0",
        "--quiet", "--out", str(poses),
    ]  # fmt: skip
    assert cli_main(argv) == 0
    out = capsys.readouterr().out
    assert "laser pose 0,0,0 (/tf_static)" in out and "range_max 50 m" in out
    est = read_poses_csv(poses)
    assert len(est) == 1496
    errors = relation_errors(est.stamps, est.poses, read_relations(ACES / "aces.relations"))
    assert errors.translational.count >= 230
    assert errors.translational.mean < 0.08  # m; measured 0.053
    assert errors.translational.max < 0.5  # m; measured 0.17-0.23
    assert errors.rotational.mean < 0.6  # deg; measured 0.36
