"""The emulator's scheduled faults (firmware_sim/faults.py): parsing, the seeded timetable and its
log, and for each kind, byte-level: the real driver sees the fault and recovers."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
import uuid
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import pytest
from waiting import wait_for
from wheel_helpers import running

from drivers.can.driver import CanWheelDriver
from drivers.lds01 import LDS01Driver
from drivers.opencr.driver import OpenCRDriver
from drivers.samples import OdometrySample
from drivers.scan import Scan
from firmware_sim.__main__ import build_parser
from firmware_sim.emulator import EmulatedRobot, EmulatorConfig
from firmware_sim.faults import FaultLog, FaultScheduler, ScheduledFault, split_faults
from tb3_common.angles import wrap_angle

NEVER = 100000  # a period so long the timetable never fires during a test: windows by inject()


# -- parsing -----------------------------------------------------------------------------------
def test_split_faults_separates_reply_damage_from_scheduled_windows() -> None:
    rest, sched, after, gap = split_faults(
        "corrupt=7,lidar_stall=120:3,unplug=60,after=30,drop=5,gap=9"
    )
    assert rest == "corrupt=7,drop=5" and after == 30.0 and gap == 9.0
    assert sched == (ScheduledFault("lidar_stall", 120.0, 3.0), ScheduledFault("unplug", 60.0, 3.0))
    assert split_faults(None) == ("", (), 0.0, 5.0)


@pytest.mark.parametrize(
    "bad",
    ["lidar_stall=abc", "unplug=10:20", "reboot=0", "slow_lidar=-5:1", "after=x",
     "bus_off=10,bus_off=20", "lidar_stall=10:nan", "gap=-1"],
)  # fmt: skip
def test_bad_scheduled_faults_are_usage_errors(
    bad: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(ValueError):
        split_faults(bad)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--opencr-link", "/tmp/x", "--faults", bad])
    assert "fault" in capsys.readouterr().err


def test_cli_takes_every_kind_and_a_fault_log() -> None:
    args = build_parser().parse_args(
        ["--opencr-link", "/tmp/x", "--faults", "corrupt=9,lidar_stall=60,lidar_corrupt=60,unplug=60,"
         "reboot=60,bus_off=60,slow_lidar=60,time_jump=60:2", "--fault-log", "/tmp/f.jsonl"]
    )  # fmt: skip
    assert args.fault_log == Path("/tmp/f.jsonl") and "bus_off=60" in args.faults


# -- the timetable ---------------------------------------------------------------------------------
async def _timetable(seed: int, path: Path) -> list[dict[str, Any]]:
    faults = (ScheduledFault("a", 0.3, 0.05), ScheduledFault("b", 0.4, 0.05))
    state = {"active": 0, "overlaps": 0}

    def begin(rng: Any, for_s: float) -> dict[str, Any]:
        state["overlaps"] += state["active"]
        state["active"] += 1
        return {"device": "x"}

    def end(detail: dict[str, Any]) -> None:
        state["active"] -= 1

    log = FaultLog(path)
    sched = FaultScheduler(
        faults, {"a": (begin, end), "b": (begin, end)}, log, seed=seed, gap_s=0.05
    )
    task = asyncio.create_task(sched.run())
    await asyncio.sleep(2.0)
    task.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await task
    log.close()
    assert state["overlaps"] == 0
    return log.events


@pytest.mark.timeout(30)
async def test_windows_are_seeded_logged_and_never_overlap(tmp_path: Path) -> None:
    events = await _timetable(3, tmp_path / "log.jsonl")
    assert {e["fault"] for e in events} == {"a", "b"} and len(events) >= 6
    # start, end, start, end ...; each window's end before the next start, 0.05 s gap at least
    assert [e["event"] for e in events[: len(events) // 2 * 2]] == ["start", "end"] * (
        len(events) // 2
    )
    for prev_end, nxt in zip(events[1::2], events[2::2], strict=False):
        assert nxt["t"] - prev_end["t"] >= 0.04
    lines = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert lines == events
    order = [e["fault"] for e in events if e["event"] == "start"][:4]
    again = await _timetable(3, tmp_path / "again.jsonl")
    assert [e["fault"] for e in again if e["event"] == "start"][:4] == order


# -- each kind, through the real drivers ------------------------------------------------------------
@contextlib.asynccontextmanager
async def emulated(tmp_path: Path, faults: str, **cfg: Any) -> AsyncIterator[EmulatedRobot]:
    config = EmulatorConfig(faults=faults, fault_log=tmp_path / "faults.jsonl", **cfg)
    async with EmulatedRobot(config) as emu:
        assert emu.fault_scheduler is not None
        yield emu


@contextlib.asynccontextmanager
async def lidar_driver(path: Path) -> AsyncIterator[tuple[LDS01Driver, list[Scan]]]:
    scans: list[Scan] = []
    driver = LDS01Driver(str(path), on_scan=scans.append, backoff_s=(0.05, 0.2))
    task = asyncio.create_task(driver.run())
    try:
        yield driver, scans
    finally:
        await driver.stop()
        await task


def _lidar_faults() -> str:
    return f"lidar_stall={NEVER}:1.5,lidar_corrupt={NEVER}:1,slow_lidar={NEVER}:3,unplug={NEVER}:1"


@pytest.mark.timeout(90)
async def test_lidar_stall_corrupt_slow_and_unplug_are_seen_and_recovered(tmp_path: Path) -> None:
    link = tmp_path / "lidar"
    async with emulated(tmp_path, _lidar_faults(), lidar_link=link) as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        async with lidar_driver(link) as (driver, scans):
            await wait_for(lambda: len(scans) >= 3, timeout=20, what="first scans")
            await sched.inject(
                "lidar_stall"
            )  # silent 1.5 s: the driver calls it a stall, sends 'b'
            n = len(scans)
            await wait_for(lambda: len(scans) >= n + 3, timeout=20, what="scans after the stall")
            assert driver.status()["stalls"] >= 1
            await sched.inject("lidar_corrupt")  # one flipped byte per packet: checksum errors
            n = len(scans)
            await wait_for(lambda: len(scans) >= n + 3, timeout=20, what="scans after corruption")
            assert driver.status()["checksum_errors"] >= 50
            await sched.inject("slow_lidar")  # 250 rpm: revolutions keep coming, slower
            n = len(scans)
            await wait_for(lambda: len(scans) >= n + 3, timeout=20, what="scans after slowing")
            assert driver.status()["rpm"] > 280
            await sched.inject("unplug")  # the only serial device here: the lidar's link goes
            n = len(scans)
            await wait_for(lambda: len(scans) >= n + 3, timeout=20, what="scans after the replug")
            assert driver.status()["reconnects"] >= 1
    kinds = [(e["fault"], e["event"]) for e in emu.fault_log.events] if emu.fault_log else []
    assert kinds == [(k, ev) for k in ("lidar_stall", "lidar_corrupt", "slow_lidar", "unplug")
                     for ev in ("start", "end")]  # fmt: skip


async def _moves(emu: EmulatedRobot, driver: OpenCRDriver) -> float:
    """Drive 1 s at 0.1 m/s through the driver; the true distance covered."""
    _, x0, y0, _ = emu.ground_truth()
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        driver.set_velocity(0.1, 0.0)
        await asyncio.sleep(0.05)
    driver.set_velocity(0.0, 0.0)
    _, x1, y1, _ = emu.ground_truth()
    return float(((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5)


@pytest.mark.timeout(90)
async def test_opencr_reboot_and_unplug_driver_reconnects_and_drives_again(tmp_path: Path) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(
        tmp_path, f"reboot={NEVER}:1.5,unplug={NEVER}:1", opencr_link=tmp_path / "opencr"
    ) as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        old_board = emu.devices["opencr"]
        driver = OpenCRDriver(str(tmp_path / "opencr"), on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: driver.ready, timeout=20, what="driver ready")
            assert await _moves(emu, driver) > 0.03
            await sched.inject("reboot")
            board = emu.devices["opencr"]
            assert board is not old_board and board.get("millis") < 1000  # uptime restarted
            await wait_for(lambda: driver.counters.losses >= 1 and driver.ready, timeout=30,
                           what="reconnected after the reboot")  # fmt: skip
            assert await _moves(emu, driver) > 0.03  # a fresh board obeys cmd_vel again
            await sched.inject("unplug")
            await wait_for(lambda: driver.counters.losses >= 2 and driver.ready, timeout=30,
                           what="reconnected after the unplug")  # fmt: skip
            n = len(odoms)
            await wait_for(lambda: len(odoms) >= n + 5, timeout=10, what="odometry again")
    assert driver.counters.reconnects >= 2


@pytest.mark.timeout(90)
async def test_a_reboot_while_driving_stops_the_wheels_so_odometry_still_matches(
    tmp_path: Path,
) -> None:
    """Power off = torque off: the robot stands still through the reboot. (It used to keep its
    last wheel speeds for the whole window, motion the driver cannot see: it drops the encoder
    delta across a reboot, as a real board's motors restart their count.)"""
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path, f"reboot={NEVER}:1.5", opencr_link=tmp_path / "opencr") as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        driver = OpenCRDriver(str(tmp_path / "opencr"), on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: driver.ready, timeout=20, what="driver ready")
            _, x0, y0, yaw0 = emu.ground_truth()
            odom0 = odoms[-1]
            end = time.monotonic() + 1.0
            while time.monotonic() < end:  # turning along an arc when the board resets
                driver.set_velocity(0.1, 0.8)
                await asyncio.sleep(0.05)
            await sched.inject("reboot")
            driver.set_velocity(0.0, 0.0)
            await wait_for(lambda: driver.counters.losses >= 1 and driver.ready, timeout=30,
                           what="reconnected after the reboot")  # fmt: skip
            n = len(odoms)
            await wait_for(lambda: len(odoms) >= n + 5, timeout=10, what="odometry again")
            _, x1, y1, yaw1 = emu.ground_truth()
            odom1 = odoms[-1]
    turned_truth, turned_odom = wrap_angle(yaw1 - yaw0), wrap_angle(odom1.yaw - odom0.yaw)
    assert abs(turned_truth) > 0.5  # it did turn before the reset
    assert abs(wrap_angle(turned_odom - turned_truth)) < 0.15, (turned_odom, turned_truth)
    moved_truth = ((x1 - x0) ** 2 + (y1 - y0) ** 2) ** 0.5
    moved_odom = ((odom1.x - odom0.x) ** 2 + (odom1.y - odom0.y) ** 2) ** 0.5
    assert abs(moved_odom - moved_truth) < 0.03, (moved_odom, moved_truth)


@pytest.mark.timeout(90)
async def test_a_reboot_does_not_turn_the_imu_odometry(tmp_path: Path) -> None:
    """The rebooted board's IMU heading starts again at 0: odometry with --use-imu must not
    take that for the robot turning (it used to turn by the whole heading reached so far)."""
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path, f"reboot={NEVER}:1", opencr_link=tmp_path / "opencr") as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        driver = OpenCRDriver(str(tmp_path / "opencr"), use_imu=True, on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: driver.ready, timeout=20, what="driver ready")
            end = time.monotonic() + 1.5  # turn about 1.5 rad: the IMU's heading is far from 0
            while time.monotonic() < end:
                driver.set_velocity(0.0, 1.0)
                await asyncio.sleep(0.05)
            driver.set_velocity(0.0, 0.0)
            await asyncio.sleep(0.5)  # standing
            truth0, odom0 = emu.ground_truth()[3], odoms[-1].yaw
            await sched.inject("reboot")
            await wait_for(lambda: driver.counters.losses >= 1 and driver.ready, timeout=30,
                           what="reconnected after the reboot")  # fmt: skip
            n = len(odoms)
            await wait_for(lambda: len(odoms) >= n + 5, timeout=10, what="odometry again")
            turned_truth = wrap_angle(emu.ground_truth()[3] - truth0)
            turned_odom = wrap_angle(odoms[-1].yaw - odom0)
    assert abs(wrap_angle(odom0)) > 0.5  # the heading was far from the IMU's power-up 0
    assert abs(wrap_angle(turned_odom - turned_truth)) < 0.05, (turned_odom, turned_truth)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("step", [5.0, -5.0])
async def test_time_jump_keeps_odometry_stamped_near_host_time(tmp_path: Path, step: float) -> None:
    odoms: list[OdometrySample] = []
    async with emulated(tmp_path, f"time_jump={NEVER}:5", opencr_link=tmp_path / "opencr") as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        driver = OpenCRDriver(str(tmp_path / "opencr"), on_odometry=odoms.append)
        async with running(driver):
            await wait_for(lambda: len(odoms) >= 20, timeout=20, what="odometry")
            before = emu.devices["opencr"].get("millis")
            sched.rng = _FixedSign(step)  # the step's sign, chosen here instead of by the seed
            await sched.inject("time_jump")
            await asyncio.sleep(0.1)  # the table's millis is refreshed every 20 ms
            jumped = emu.devices["opencr"].get("millis")
            n = len(odoms)
            await wait_for(lambda: len(odoms) >= n + 20, timeout=20, what="odometry after the jump")
            lag = time.time() - odoms[-1].stamp
    stepped = ((jumped - before + 2**31) % 2**32 - 2**31) / 1000.0  # millis is a uint32
    assert abs(stepped - step) < 1.0  # the board's clock did step
    assert 0.0 <= lag < 1.0, f"odometry stamped {lag:.2f} s from host time after a {step:+g} s step"
    stamps = [o.stamp for o in odoms[n:]]
    assert stamps == sorted(stamps)


class _FixedSign:
    def __init__(self, step: float) -> None:
        self.step = step

    def random(self) -> float:
        return 0.0 if self.step > 0 else 1.0


@pytest.mark.timeout(60)
async def test_can_bus_off_is_a_stall_then_the_encoders_come_back() -> None:
    spec = f"virtual:tb3-faults-{uuid.uuid4().hex[:8]}"
    async with EmulatedRobot(EmulatorConfig(can=spec, faults=f"bus_off={NEVER}:1.5")) as emu:
        sched = emu.fault_scheduler
        assert sched is not None
        driver = CanWheelDriver(spec)
        task = asyncio.create_task(driver.run())
        try:
            await wait_for(lambda: driver.ready, timeout=20, what="encoders up")
            window = asyncio.create_task(sched.inject("bus_off"))
            await wait_for(lambda: driver.stalled, timeout=5, what="stalled while bus-off")
            await window
            await wait_for(lambda: driver.ready, timeout=10, what="encoders back after bus-off")
            counters = driver.status()["counters"]
        finally:
            await driver.stop()
            await asyncio.wait_for(task, 10)
    assert counters["stalls"] >= 1 and counters["recoveries"] >= 1


@pytest.mark.parametrize(
    ("faults", "cfg"),
    [("bus_off=10", {"opencr_link": Path("/tmp/x")}), ("reboot=10", {"lidar_link": Path("/tmp/x")}),
     ("slow_lidar=10", {"lidar_link": Path("/tmp/x"), "lidar": "lds02"}),
     ("time_jump=10", {"lidar_link": Path("/tmp/x")})],
)  # fmt: skip
def test_a_kind_without_its_device_stops_the_emulator_before_it_starts(
    faults: str, cfg: dict[str, Any]
) -> None:
    with pytest.raises(ValueError, match=faults.split("=")[0]):
        EmulatedRobot(EmulatorConfig(faults=faults, **cfg))


def test_a_kind_without_its_device_is_refused() -> None:
    with pytest.raises(ValueError, match="bus_off"):
        FaultScheduler((ScheduledFault("bus_off", 10, 1),), {}, FaultLog())
