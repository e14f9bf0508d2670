"""Recording: ROS 2 messages into MCAP read back by replay's reader and by rosbags; raw device
bytes over real PTYs, recorded by the serial hook and played back at their recorded pace."""

from __future__ import annotations

import asyncio
import contextlib
import functools
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from bridge.logs.readers import read_log
from bridge.logs.record import Recorder, RecorderError
from bridge.net.ros2 import typestore
from drivers.opencr.driver import ImuSample
from drivers.rawlog import RAW_OPEN, RAW_RX, RAW_TX, RawLogWriter, read_raw
from drivers.samples import OdometrySample
from drivers.scan import Scan
from drivers.serial_io import TapFactory, open_serial
from drivers.wheels.dynamixel import default_client_factory
from estimator.mcl import PoseEstimate
from firmware_sim.pty import PtyDevice
from firmware_sim.raw_replay import RawReplay

T0 = 1_700_000_000.25


def _scan(k: int) -> Scan:
    ranges = np.linspace(0.2, 3.0, 360, dtype=np.float32) + np.float32(0.01 * k)
    ranges[::17] = 0.0  # no return
    ranges[5] = np.nan  # no data
    return Scan.from_revolution(
        stamp=T0 + 0.2 * k,
        rpm=300.0,
        ranges=ranges,
        intensities=np.full(360, 100.0, dtype=np.float32),
        angle_min=0.0,
        angle_increment=2 * math.pi / 360,
        range_min=0.12,
        range_max=3.5,
    )


def test_recorder_writes_an_mcap_that_replay_and_rosbags_read(tmp_path: Path) -> None:
    bag = tmp_path / "run1"
    with Recorder(bag, laser_pose=(-0.032, 0.0, 0.0)) as rec:
        for k in range(10):
            rec.write_scan(_scan(k))
        for k in range(25):
            rec.write_odometry(
                OdometrySample(T0 + 0.08 * k, 0.01 * k, 0.002 * k, 0.01 * k, 0.1, 0.05)
            )
        rec.write_imu(
            ImuSample(T0, (0.0, 0.0, 0.1), (0.0, 0.0, 9.8), (0.0, 0.0, 0.0), (1.0, 0, 0, 0))
        )
        est = PoseEstimate(1.0, 2.0, 0.5, np.diag([0.01, 0.02, 0.003]), 2000, 1500.0)
        rec.write_pose(T0 + 1.0, est)
    assert rec.counts == {
        "scan": 10,
        "odom": 25,
        "imu": 1,
        "pose": 1,
        "scan_odom": 0,
        "odom_update": 0,
        "scan_deskew": 0,
    }
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap"))

    log = read_log(bag)
    assert log.topics == {"scan": "/scan", "odom": "/odom"}
    assert log.laser_pose == pytest.approx((-0.032, 0.0, 0.0))
    assert [s.stamp for s in log.scans] == pytest.approx(
        [T0 + 0.2 * k for k in range(10)], abs=1e-6
    )
    first = _scan(0)
    assert np.array_equal(log.scans[0].ranges, first.ranges, equal_nan=True)
    assert log.scans[0].angle_increment == pytest.approx(first.angle_increment)
    assert log.odom_poses[24] == pytest.approx([0.24, 0.048, 0.24])

    with AnyReader([bag], default_typestore=typestore()) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types["/imu"] == "sensor_msgs/msg/Imu"
        assert types["/amcl_pose"] == "geometry_msgs/msg/PoseWithCovarianceStamped"
        conns = [c for c in reader.connections if c.topic == "/amcl_pose"]
        (_, t, raw), *_ = list(reader.messages(connections=conns))
        msg = reader.deserialize(raw, conns[0].msgtype)
    assert t == 1_700_000_001_250_000_000  # the stamp, to the nanosecond
    assert msg.pose.pose.position.x == 1.0 and msg.header.frame_id == "map"
    assert msg.pose.covariance[35] == pytest.approx(0.003)


def test_scan_deskew_records_read_back_exactly(tmp_path: Path) -> None:
    """What the service deskewed a scan with (twist, first beam) survives the bag bit for bit,
    so replay rebuilds the same beam poses."""
    bag = tmp_path / "deskew"
    rows = [(T0 + 0.1000000001, 0.123456789, -2.8000000001, 359), (T0 + 0.3, 0.0, 1e-17, None)]
    with Recorder(bag) as rec:
        for k in range(3):
            rec.write_odometry(OdometrySample(T0 + 0.2 * k, 0.0, 0.0, 0.0, 0.0, 0.0))
        rec.write_scan(_scan(0))
        for stamp, v, w, first in rows:
            rec.write_scan_deskew(stamp, v, w, first)
    log = read_log(bag)
    assert log.scan_deskew is not None
    assert log.scan_deskew.tolist() == [[t, v, w, -1 if f is None else f] for t, v, w, f in rows]


def test_recorder_refuses_an_existing_path_and_ignores_late_samples(tmp_path: Path) -> None:
    (tmp_path / "taken").mkdir()
    with pytest.raises(RecorderError, match="already exists"):
        Recorder(tmp_path / "taken")
    rec = Recorder(tmp_path / "ns", namespace="tb3")
    rec.write_odometry(OdometrySample(T0, 0, 0, 0, 0, 0))
    rec.close()
    rec.write_odometry(OdometrySample(T0 + 1, 0, 0, 0, 0, 0))  # after close: dropped
    rec.close()
    with AnyReader([tmp_path / "ns"]) as reader:
        assert {c.topic for c in reader.connections} == {"/tb3/odom"}


async def _echo_session(link: Path, out_dir: Path) -> None:
    """A fake device that answers each request twice, 0.3 s apart; the host talks through
    drivers.serial_io on a port whose tap is a RawLogWriter."""
    replies: list[bytes] = []

    def on_data(data: bytes) -> None:
        replies.append(data)

    dev = PtyDevice(link, on_data)
    dev.open()
    try:
        with RawLogWriter(out_dir) as raw:
            port = await open_serial(str(link), 115200, tap=raw.tap)
            try:
                port.write(b"PING")
                while not replies:
                    await asyncio.sleep(0.005)
                dev.write(b"pong-1")
                assert await port.read(2.0) == b"pong-1"
                await asyncio.sleep(0.3)
                dev.write(b"pong-2")
                assert await port.read(2.0) == b"pong-2"
            finally:
                await port.aclose()
    finally:
        dev.close()


@pytest.mark.timeout(30)
async def test_raw_recording_and_replay_at_the_recorded_pace(tmp_path: Path) -> None:
    rec_dir = tmp_path / "raw"
    await _echo_session(tmp_path / "opencr", rec_dir)
    header, records = read_raw(rec_dir / "opencr.tb3raw")
    assert header["baudrate"] == 115200 and header["device"].endswith("opencr")
    kinds = [(k, d) for _, k, d in records]
    assert kinds == [(RAW_OPEN, b""), (RAW_TX, b"PING"), (RAW_RX, b"pong-1"), (RAW_RX, b"pong-2")]
    gap = records[3][0] - records[2][0]
    assert gap >= 0.29

    async with RawReplay(rec_dir, tmp_path / "links") as replay:
        link = tmp_path / "links" / "opencr"
        port = await open_serial(str(link), 115200)
        try:
            await asyncio.sleep(0.2)
            assert await port.read(0.05) == b""  # nothing before the client speaks
            t0 = time.monotonic()
            port.write(b"PING")
            got = b""
            while len(got) < 12:
                chunk = await port.read(3.0)
                assert chunk, "replay stalled"
                got += chunk
            elapsed = time.monotonic() - t0
            await asyncio.wait_for(replay.finished.wait(), 3.0)
        finally:
            await port.aclose()
    assert got == b"pong-1pong-2"
    assert elapsed >= 0.9 * gap  # paced as recorded, not dumped at once
    status = replay.status()["opencr"]
    assert status["bytes_sent"] == 12 and status["bytes_from_client"] == 4


def test_raw_replay_rejects_a_directory_without_recordings(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no \\*.tb3raw"):
        RawReplay(tmp_path)
    (tmp_path / "junk.tb3raw").write_bytes(b"not a recording\n")
    with pytest.raises(ValueError, match="not a tb3-raw"):
        RawReplay(tmp_path)


@pytest.mark.timeout(60)
async def test_firmware_sim_replay_raw_command(tmp_path: Path) -> None:
    rec_dir = tmp_path / "raw"
    await _echo_session(tmp_path / "dev", rec_dir)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "firmware_sim",
            "--replay-raw",
            str(rec_dir),
            "--replay-now",
            "--replay-exit",
            "--replay-speed",
            "4",
        ],
        capture_output=True,
        text=True,
        timeout=45,
    )
    assert proc.returncode == 0, proc.stderr
    assert "replaying dev" in proc.stdout and "played to the end" in proc.stdout
    assert not (rec_dir / "dev").exists()  # link removed on exit


async def _drive_opencr(path: Path, seconds: float, tap: TapFactory | None = None) -> list[int]:
    """Run the real OpenCR driver on ``path`` for a while; the board's millis of each sample."""
    from drivers.opencr.driver import OpenCRDriver, OpenCRSample

    millis: list[int] = []

    def on_sample(s: OpenCRSample) -> None:
        millis.append(s.millis)

    factory = functools.partial(default_client_factory, tap=tap)
    driver = OpenCRDriver(str(path), on_sample=on_sample, client_factory=factory)
    task = asyncio.create_task(driver.run())
    await asyncio.sleep(seconds)
    await driver.stop()
    task.cancel()
    with contextlib.suppress(BaseException):
        await task
    return millis


@pytest.mark.timeout(60)
async def test_opencr_driver_runs_on_recorded_bytes(tmp_path: Path) -> None:
    """Record the emulated OpenCR through the real driver, then run the driver again against
    the recording alone: it sees the same board, sample for sample (lockstep pacing)."""
    from firmware_sim.emulator import EmulatedRobot, EmulatorConfig

    with RawLogWriter(tmp_path / "raw") as raw:
        async with EmulatedRobot(EmulatorConfig(opencr_link=tmp_path / "opencr")):
            recorded = await _drive_opencr(tmp_path / "opencr", 2.0, raw.tap)
    assert len(recorded) >= 10
    async with RawReplay(tmp_path / "raw", tmp_path / "links") as replay:
        replayed = await _drive_opencr(tmp_path / "links" / "opencr", 3.0)
        status = replay.status()["opencr"]
    assert status["bytes_sent"] == status["bytes_total"]
    assert len(replayed) >= 0.9 * len(recorded)
    assert replayed == recorded[: len(replayed)]  # the board's own clock, reply by reply


def _recorded_poses(bag: Path, with_stamps: bool = False) -> np.ndarray:
    """(P, 2) x, y of /amcl_pose (or (P, 3) stamp, x, y)."""
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/amcl_pose"]
        msgs = [reader.deserialize(raw, conns[0].msgtype) for _, _, raw in reader.messages(conns)]
    rows = [
        [
            m.header.stamp.sec + m.header.stamp.nanosec / 1e9,
            m.pose.pose.position.x,
            m.pose.pose.position.y,
        ]
        for m in msgs
    ]
    return np.array(rows) if with_stamps else np.array(rows)[:, 1:]


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_sim_record_then_replay_reproduces_the_online_poses(tmp_path: Path) -> None:
    """`tb3-bridge sim --record`, then `replay` on the recording: with the sim's seed the very
    same poses (the odometry pose and the deskewing the service used per scan are in the
    bag); with another seed, the same trajectory within the filter's own spread."""
    from bridge.offline.replay import ReplayOptions, replay_log
    from estimator.maps import builtin_map_path, load_map
    from tests.bridge_helpers import free_port

    bag, raw = tmp_path / "run1", tmp_path / "raw"
    cmd = [
        sys.executable, "-m", "bridge.cli", "sim", "--duration", "12", "--seed", "0",
        "--record", str(bag), "--record-raw", str(raw), "--json",
        "--zenoh-multicast", "off", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    published = _recorded_poses(bag, with_stamps=True)
    assert len(published) >= 30  # ~5 Hz
    assert sorted(p.name for p in raw.iterdir()) == ["lidar.tb3raw", "opencr.tb3raw"]
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts["/imu"] >= 150 and counts["/odom"] >= 150  # the OpenCR's 20 Hz cycle
    assert counts["/scan"] == counts["/scan_odom"] == counts["/scan_deskew"]  # deskew is on
    log = read_log(bag)
    assert log.scan_odom_stamps is not None and log.laser_pose == pytest.approx((-0.032, 0, 0))
    grid = load_map(builtin_map_path())
    same = replay_log(log, grid, ReplayOptions(initial_pose=(-2.0, -0.5, 0.0), seed=0))
    assert same.odometry == "scan_odom" and len(same.track) == counts["/scan"]
    assert same.deskewed_scans == counts["/scan"]
    # the published poses of scans (others came from odometry while the lidar spun up; the
    # scan being processed at shutdown may have no published pose)
    k = np.clip(np.searchsorted(published[:, 0], same.track.stamps), 0, len(published) - 1)
    matched = np.abs(published[k, 0] - same.track.stamps) < 1e-6
    assert matched.sum() >= len(matched) - 1 and matched[:-1].all()
    online = published[k[matched], 1:]
    # identical up to the yaw's trip through a quaternion in the recorded odometry (~1e-16)
    assert np.max(np.abs(same.track.poses[matched, :2] - online)) < 1e-9
    # not deskewing them gives other poses: replay really applies the recorded deskewing
    raw_scans = replay_log(
        log, grid, ReplayOptions(initial_pose=(-2.0, -0.5, 0.0), seed=0, deskew=False)
    )
    assert raw_scans.deskewed_scans == 0
    assert np.max(np.abs(raw_scans.track.poses[matched, :2] - online)) > 1e-4
    # another seed: the same trajectory within 2 cm once the first seconds' cloud has pulled in
    other = replay_log(log, grid, ReplayOptions(initial_pose=(-2.0, -0.5, 0.0), seed=1))
    gap = np.hypot(*(other.track.poses[matched, :2] - online).T)
    settled = same.track.stamps[matched] >= same.track.stamps[0] + 2.0
    assert settled.sum() >= 40
    # measured on 40 s runs, seeds 1-2 against 0: mean 4 mm, max 1.0-1.1 cm after 2 s
    assert np.mean(gap) < 0.01 and np.max(gap[settled]) < 0.02


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_record_command_records_a_running_bridge_over_zenoh(tmp_path: Path) -> None:
    """`tb3-bridge record OUT` in another process: NS/scan, NS/odom, NS/pose (JSON) into MCAP,
    the lidar mounting from NS/status; replay reads it back."""
    from tests.bridge_helpers import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    zenoh_off = ["--zenoh-multicast", "off"]
    sim = subprocess.Popen(
        [sys.executable, "-m", "bridge.cli", "sim", "--duration", "16", "--json",
         "--zenoh-listen", endpoint, *zenoh_off],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        time.sleep(2.0)
        out = tmp_path / "zrec"
        rec = subprocess.run(
            [sys.executable, "-m", "bridge.cli", "record", str(out), "--duration", "8",
             "--zenoh-connect", endpoint, *zenoh_off],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
    finally:
        _, err = sim.communicate(timeout=60)
    assert rec.returncode == 0, rec.stderr
    assert "0 bad payloads" in rec.stdout and sim.returncode == 0, err[-2000:]
    log = read_log(out)
    assert len(log.scans) >= 20 and len(log.odom_stamps) >= 80  # 5 Hz, 25 Hz, over ~8 s
    assert log.laser_pose == pytest.approx((-0.032, 0.0, 0.0))  # burger, from NS/status
    assert len(_recorded_poses(out)) >= 20


def test_recorder_sqlite3_storage_reads_back(tmp_path: Path) -> None:
    with Recorder(tmp_path / "db", storage="sqlite3") as rec:
        for k in range(3):
            rec.write_scan(_scan(k))
            rec.write_odometry(OdometrySample(T0 + 0.2 * k, 0.1 * k, 0.0, 0.0, 0.5, 0.0))
    assert list((tmp_path / "db").glob("*.db3"))
    log = read_log(tmp_path / "db")
    assert len(log.scans) == 3 and log.odom_poses[-1] == pytest.approx([0.2, 0.0, 0.0])
    with pytest.raises(RecorderError, match="mcap or sqlite3"):
        Recorder(tmp_path / "x", storage="csv")
