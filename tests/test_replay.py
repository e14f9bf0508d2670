"""replay: a synthetic robot in a known room is tracked; a wrong map or pose is refused with a
clear message; poses go to CSV and to an MCAP; a recording made by Recorder replays."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bridge.cli import main as cli_main
from bridge.logs.poses import PoseTrack, read_poses_csv, write_poses_csv
from bridge.logs.readers import LogScan, RobotLog
from bridge.logs.record import Recorder
from bridge.offline.replay import (
    Progress,
    ReplayError,
    ReplayOptions,
    check_initial_pose,
    replay_log,
    scan_fit,
)
from drivers.samples import OdometrySample
from drivers.scan import Scan
from estimator.mapping import write_map_server_map
from estimator.maps import OccupancyGrid
from estimator.raycast import make_ray_caster

LASER = (-0.032, 0.0, 0.0)  # TurtleBot3 burger base_scan offset


def room() -> OccupancyGrid:
    """6 m × 4 m walled room at 5 cm with two blocks inside (so no pose is ambiguous)."""
    d = np.zeros((80, 120), dtype=np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    d[30:45, 70:75] = 100
    d[55:60, 20:40] = 100
    return OccupancyGrid(d, 0.05, (-3.0, -2.0, 0.0))


def true_path(n: int) -> np.ndarray:
    """(n, 3) a gentle S through the free part of the room, 0.2 s apart."""
    t = np.linspace(0.0, 1.0, n)
    x = -2.0 + 3.0 * t
    y = -0.9 + 0.4 * np.sin(2 * np.pi * t)
    yaw = np.arctan2(np.gradient(y), np.gradient(x))
    return np.column_stack([x, y, yaw])


def synthetic_log(grid: OccupancyGrid, n: int = 60, seed: int = 3) -> tuple[RobotLog, np.ndarray]:
    """Scans ray-cast from the true laser poses (+1 cm noise, 360 beams over 360°, 0 = no
    return past 3.5 m) and odometry in a frame rotated/shifted from the map, 25 Hz."""
    rng = np.random.default_rng(seed)
    truth = true_path(n)
    stamps = 100.0 + 0.2 * np.arange(n)
    caster = make_ray_caster(grid, 3.5, "exact")
    c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
    laser = np.column_stack([truth[:, 0] + LASER[0] * c, truth[:, 1] + LASER[0] * s, truth[:, 2]])
    angles = np.arange(360) * (2 * math.pi / 360)
    z = caster.cast_poses(laser, angles) + rng.normal(0.0, 0.01, (n, 360))
    z = np.where(z >= 3.49, 0.0, z).astype(np.float32)
    scans = [
        LogScan(float(stamps[k]), z[k], 0.0, 2 * math.pi / 360, 0.12, 3.5, "base_scan")
        for k in range(n)
    ]
    # odometry: the true path in an odom frame 1 m away and turned by 0.3 rad, at 25 Hz
    t_odom = np.arange(stamps[0] - 0.1, stamps[-1] + 0.1, 0.04)
    ox = np.interp(t_odom, stamps, truth[:, 0])
    oy = np.interp(t_odom, stamps, truth[:, 1])
    oyaw = np.interp(t_odom, stamps, np.unwrap(truth[:, 2]))
    r = 0.3
    odom = np.column_stack(
        [math.cos(r) * ox - math.sin(r) * oy + 1.0, math.sin(r) * ox + math.cos(r) * oy, oyaw + r]
    )
    log = RobotLog(
        scans, t_odom, odom, LASER, source="synthetic", topics={"scan": "/scan", "odom": "/odom"}
    )
    return log, truth


OPTS = ReplayOptions(particles=300, beams=40, ray_caster="march", initial_std=(0.1, 0.1, 0.1))


def test_replay_tracks_the_synthetic_robot() -> None:
    grid = room()
    log, truth = synthetic_log(grid)
    res = replay_log(log, grid, ReplayOptions(**{**_fields(OPTS), "initial_pose": tuple(truth[0])}))
    err = np.hypot(*(res.track.poses[:, :2] - truth[:, :2]).T)
    assert res.scans_used == 60 and res.scans_skipped == 0
    assert np.mean(err[10:]) < 0.05 and np.max(err[10:]) < 0.12
    assert res.laser_pose == LASER and res.max_range == 3.5
    assert res.initial_fit is not None and res.initial_fit > 0.9 and res.final_fit > 0.9
    assert res.track.covariances is not None and res.track.covariances.shape == (60, 3, 3)


def test_same_seed_same_poses_and_window() -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=30)
    opts = ReplayOptions(**{**_fields(OPTS), "initial_pose": tuple(truth[0])})
    a = replay_log(log, grid, opts)
    b = replay_log(log, grid, opts)
    assert np.array_equal(a.track.poses, b.track.poses)
    part = replay_log(log, grid, ReplayOptions(**{**_fields(opts), "start": 1.0, "duration": 2.0}))
    assert part.scans_used == 11 and part.track.stamps[0] == pytest.approx(101.0)


def _fields(o: ReplayOptions) -> dict[str, object]:
    return {k: getattr(o, k) for k in o.__slots__}  # type: ignore[attr-defined]


def test_wrong_map_or_pose_is_refused_clearly() -> None:
    grid = room()
    with pytest.raises(ReplayError, match="off the map"):
        check_initial_pose(grid, (10.0, 0.0, 0.0))
    with pytest.raises(ReplayError, match="occupied cell"):
        check_initial_pose(grid, (-3.0 + 0.025, 0.0, 0.0))
    log, truth = synthetic_log(grid, n=10)
    fit_true = scan_fit(grid, truth[0], LASER, log.scans[0].ranges, log.scans[0].angles(), 3.5)
    assert fit_true > 0.95
    assert (
        scan_fit(
            grid, truth[0] + [0, 0, 2.0], LASER, log.scans[0].ranges, log.scans[0].angles(), 3.5
        )
        < 0.6
    )
    # the same log on a map of a much bigger, empty hall: returns end in unknown space
    hall = np.full((200, 200), -1, dtype=np.int8)
    hall[50:150, 50:150] = 0
    big = OccupancyGrid(hall, 0.05, (-5.0, -5.0, 0.0))
    with pytest.raises(ReplayError, match="does not match the log"):
        replay_log(log, big, ReplayOptions(**{**_fields(OPTS), "initial_pose": tuple(truth[0])}))
    unchecked = {**_fields(OPTS), "initial_pose": tuple(truth[0]), "map_check": False}
    assert replay_log(log, big, ReplayOptions(**unchecked)).final_fit < 0.1


def test_no_usable_scans_or_odometry() -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=10)
    short = RobotLog(log.scans, log.odom_stamps[:1], log.odom_poses[:1])
    with pytest.raises(ReplayError, match="fewer than two odometry"):
        replay_log(short, grid, OPTS)
    late = RobotLog(log.scans, log.odom_stamps + 1000.0, log.odom_poses)
    with pytest.raises(ReplayError, match="no scan inside the odometry"):
        replay_log(late, grid, OPTS)


def test_poses_csv_round_trip_and_plain_files(tmp_path: Path) -> None:
    cov = np.stack([np.diag([0.01, 0.02, 0.003])] * 3)
    cov[:, 0, 1] = cov[:, 1, 0] = 0.001
    track = PoseTrack(
        np.array([1.5, 2.0, 2.5]), np.array([[0, 1, 0.1], [1, 2, 0.2], [2, 3, -3.1]]), cov
    )
    back = read_poses_csv(write_poses_csv(tmp_path / "p.csv", track))
    assert np.allclose(back.stamps, track.stamps) and np.allclose(back.poses, track.poses)
    assert back.covariances is not None and np.allclose(back.covariances, cov)
    plain = tmp_path / "gt.txt"
    plain.write_text("# t x y yaw\n2.0 1 2 0.2\n1.0 0 1 0.1\n")
    gt = read_poses_csv(plain)
    assert list(gt.stamps) == [1.0, 2.0] and gt.covariances is None
    bad = tmp_path / "bad.csv"
    bad.write_text("stamp,x,y,yaw\n1,2,three,4\n")
    with pytest.raises(ValueError, match="bad.csv:2: not a number"):
        read_poses_csv(bad)


def test_progress_line_shows_rate_and_real_time_factor() -> None:
    out = io.StringIO()
    p = Progress(out, every_s=0.0)
    p(1, 10, 0.0)
    p(10, 10, 5.0)
    last = out.getvalue().strip().splitlines()[-1]
    assert "10/10 scans" in last and "scans/s" in last and "x real time" in last


def _record_synthetic(path: Path, log: RobotLog) -> None:
    with Recorder(path, laser_pose=LASER) as rec:
        for s in log.scans:
            rec.write_scan(
                Scan.from_revolution(
                    stamp=s.stamp,
                    rpm=300.0,
                    ranges=s.ranges,
                    intensities=np.zeros(len(s.ranges)),
                    angle_min=s.angle_min,
                    angle_increment=s.angle_increment,
                    range_min=s.range_min,
                    range_max=s.range_max,
                )
            )
        for t, (x, y, yaw) in zip(log.odom_stamps, log.odom_poses, strict=True):
            rec.write_odometry(OdometrySample(float(t), x, y, yaw, 0.0, 0.0))


@pytest.mark.timeout(90)
def test_cli_replays_a_recording_into_csv_and_mcap(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = room()
    log, truth = synthetic_log(grid, n=40)
    bag = tmp_path / "rec"
    _record_synthetic(bag, log)
    yaml = write_map_server_map(grid.data, grid.resolution, grid.origin[:2], tmp_path / "room.yaml")
    x, y, yaw = truth[0]
    argv = [
        "replay",
        str(bag),
        "--map",
        str(yaml),
        f"--initial-pose={x},{y},{yaw}",
        "--particles",
        "300",
        "--beams",
        "40",
        "--ray-caster",
        "march",
        "--initial-std=0.1,0.1,0.1",
        "--out",
        str(tmp_path / "p.csv"),
        "--out-bag",
        str(tmp_path / "poses"),
        "--quiet",
    ]
    assert cli_main(argv) == 0
    out = capsys.readouterr().out
    assert "laser pose -0.032,0,0 (/tf_static)" in out and "done: 40 scans" in out
    est = read_poses_csv(tmp_path / "p.csv")
    assert np.mean(np.hypot(*(est.poses[10:, :2] - truth[10:, :2]).T)) < 0.05
    with AnyReader([tmp_path / "poses"]) as reader:
        (conn,) = reader.connections
        assert conn.topic == "/amcl_pose" and conn.msgcount == 40
        msgs = [reader.deserialize(raw, conn.msgtype) for _, _, raw in reader.messages()]
    assert msgs[-1].pose.pose.position.x == pytest.approx(est.poses[-1, 0])


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["replay", str(tmp_path / "nope.bag"), "--quiet"]) == 1
    assert "tb3-bridge replay: error:" in capsys.readouterr().err
    bag = tmp_path / "odom_only"
    with Recorder(bag) as rec:
        rec.write_odometry(OdometrySample(1.0, 0, 0, 0, 0, 0))
    assert cli_main(["replay", str(bag), "--quiet"]) == 1
    assert "no scan topic (sensor_msgs/msg/LaserScan)" in capsys.readouterr().err


def test_offline_localizer_is_the_service_localizer_with_its_own_sensor_model() -> None:
    """Big maps get another ray caster, but the very same Localizer (and MCL config)."""
    from bridge.offline.replay import build_localizer
    from bridge.service.localizer import Localizer

    d = np.zeros((12, 12), dtype=np.int8)
    d[0, :] = d[-1, :] = d[:, 0] = d[:, -1] = 100
    tiny = OccupancyGrid(d, 0.05, (0.0, 0.0, 0.0))
    service = build_localizer(tiny, max_range=3.5, ray_caster="lut")
    offline = build_localizer(tiny, max_range=3.5, ray_caster="march")
    assert type(service) is Localizer and type(offline) is Localizer
    assert set(vars(offline)) == set(vars(service))
    assert service.mcl.config == offline.mcl.config and offline.mcl.config.seed == 0
    assert (
        offline.sensor_model.caster.method == "march"
        and service.sensor_model.caster.method == "lut"
    )


@pytest.mark.slow
@pytest.mark.timeout(400)
async def test_run_and_replay_choose_the_same_ray_caster_on_a_building_sized_map(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """800 × 800 cells (an office floor, half of it free): the service (`run`, `sim`) builds its
    caster before the devices start, replay builds its own; both ask make_ray_caster(...,
    "auto"), so they get the same caster with the same accuracy, which NS/status shows."""
    import asyncio
    from concurrent.futures import ThreadPoolExecutor

    from bridge.config import BridgeConfig
    from bridge.net.payloads import InitialPoseCommand
    from bridge.offline.replay import build_localizer
    from bridge.service.core import BridgeService
    from estimator.raycast import office_map

    monkeypatch.setenv("TB3_BRIDGE_CACHE", str(tmp_path / "cache"))  # a fresh table
    grid = office_map(seed=1, size=800)
    assert grid.width >= 800 and grid.height >= 800
    service = BridgeService(
        BridgeConfig(command="run"),
        None,  # type: ignore[arg-type]  # no Zenoh: only the caster is built
        grid,
        initial_pose=InitialPoseCommand(global_localization=True),
    )
    service._loop = asyncio.get_running_loop()
    service._executor = ThreadPoolExecutor(max_workers=1)
    try:
        await service._build_ray_caster()
    finally:
        service._executor.shutdown()
    online = service.status()["estimator"]["ray_caster"]
    service._caster = None  # the table is large: one at a time
    offline = build_localizer(grid, max_range=3.5).sensor_model.caster.describe()
    assert online["from_cache"] is False and offline["from_cache"] is True  # the same table
    same = ("method", "parameters", "memory_bytes", "accuracy_within_one_cell")
    assert {k: online[k] for k in same} == {k: offline[k] for k in same}
    # a building-sized map: not the TurtleBot3 World's layout (2 sub-cells, 1024 θ bins)
    assert online["method"] == "lut" and online["parameters"]["theta_bins"] <= 512
    assert online["accuracy_within_one_cell"] > 0.9
