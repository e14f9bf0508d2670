"""bridge.service.app: the process shell (ordered shutdown on Ctrl-C and on a failure), signals,
the map and initial pose defaults, the status line.

The shutdown tests run the real BridgeService (estimator, Zenoh on 127.0.0.1) with stand-in
device drivers that write down when they are stopped: the order "motors zeroed, then the lidar
stopped" is what they check, and a real device cannot be made to fail on cue.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import logging
import os
import signal
from typing import Any

import pytest
from bridge_helpers import free_port
from waiting import wait_for

from bridge.config import BridgeConfig, load_config
from bridge.net.payloads import InitialPoseCommand
from bridge.net.zenoh_io import close_session, open_session
from bridge.service import app, core
from bridge.service.core import FATAL_DEVICE_ERRORS, BridgeService
from bridge.service.supervisor import Supervised
from drivers.opencr.driver import WrongDeviceError

pytestmark = pytest.mark.timeout(30)


class StandIn:
    """A device driver that runs until stopped (or fails after ``fail_after_s``) and writes
    its stop into the shared ``events`` list: the wheels as "wheels: cmd_vel 0"."""

    def __init__(self, name: str, events: list[str], fail_after_s: float | None = None) -> None:
        self.name, self.events, self.fail_after_s = name, events, fail_after_s
        self.connected = False
        self._stop = asyncio.Event()

    async def run(self) -> None:
        self.connected = True
        if self.fail_after_s is None:
            await self._stop.wait()
            return
        await asyncio.sleep(self.fail_after_s)
        raise WrongDeviceError(f"{self.name}: not the device this bridge expects")

    async def stop(self) -> None:
        self.events.append(
            "wheels: cmd_vel 0" if self.name == "wheels" else f"{self.name}: stopped"
        )
        self._stop.set()

    @property
    def ready(self) -> bool:  # the WheelSource contract: can take velocity commands now
        return self.connected and not self._stop.is_set()

    def set_velocity(self, v: float, w: float) -> None:
        self.events.append(f"wheels: cmd_vel {v:g}")

    def status(self) -> dict[str, Any]:
        return {"connected": self.connected}


def _config() -> BridgeConfig:
    return load_config(
        "run",
        {
            "devices.model": "burger",  # the stand-in wheels report no model
            "zenoh.listen": [f"tcp/127.0.0.1:{free_port()}"],
            "zenoh.multicast_scouting": "off",
        },
    )


def _service(shell: app.Shell, events: list[str], failing: str | None = None) -> BridgeService:
    service = BridgeService(
        shell.config, shell.session, shell.grid, initial_pose=InitialPoseCommand(-2.0, -0.5, 0.0)
    )
    for name in ("wheels", "lidar"):
        fail = 0.3 if name == failing else None
        device = Supervised(
            name, lambda n=name, f=fail: StandIn(n, events, f), fatal=FATAL_DEVICE_ERRORS
        )
        setattr(service, name, device)
    return service


def _stop_lines(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "stop" in r.getMessage()]


@pytest.mark.parametrize("failing", ["lidar", "wheels"])
def test_a_fatal_device_error_stops_motors_then_lidar_and_exits_3(
    failing: str, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="bridge")
    events: list[str] = []

    async def body(shell: app.Shell) -> int:
        status = await shell.serve(_service(shell, events, failing))
        return 0 if status is None else status

    assert app.run_command("tb3-bridge test", _config(), body) == app.EXIT_DEVICE
    assert events == ["wheels: cmd_vel 0", "lidar: stopped"]
    failure = [r.getMessage() for r in caplog.records if "failed" in r.getMessage()]
    assert failure and "WrongDeviceError" in failure[0] and f"tb3-{failing}" in failure[0]
    assert _stop_lines(caplog)[-2:] == ["wheels stopped (cmd_vel 0)", "lidar stopped ('e' sent)"]


def test_ctrl_c_stops_the_commands_tasks_then_motors_then_lidar(
    caplog: pytest.LogCaptureFixture, capsys: pytest.CaptureFixture[str]
) -> None:
    caplog.set_level(logging.INFO, logger="bridge")
    events: list[str] = []

    async def drive(service: BridgeService) -> None:
        """A patrol: commands the wheels until cancelled, as the sim's does."""
        try:
            while True:
                if service.wheels_ready():
                    service.set_velocity(0.1, 0.0)
                await asyncio.sleep(0.05)
        except asyncio.CancelledError:
            events.append("patrol: cancelled")
            raise

    async def body(shell: app.Shell) -> int:
        service = _service(shell, events)
        loop = asyncio.get_running_loop()
        loop.call_later(1.0, os.kill, os.getpid(), signal.SIGINT)  # Ctrl-C
        status = await shell.serve(service, [("tb3-test-patrol", lambda: drive(service))])
        return 0 if status is None else status

    assert app.run_command("tb3-bridge test", _config(), body) == 0
    assert "stopping (Ctrl-C again to force)" in capsys.readouterr().out
    # the patrol commanded the wheels until it was cancelled; only then were the motors zeroed
    assert "wheels: cmd_vel 0.1" in events
    assert events[-3:] == ["patrol: cancelled", "wheels: cmd_vel 0", "lidar: stopped"]
    assert _stop_lines(caplog)[-2:] == ["wheels stopped (cmd_vel 0)", "lidar stopped ('e' sent)"]


def test_a_failing_command_task_shuts_down_in_order_and_exits_1(
    capsys: pytest.CaptureFixture[str],
) -> None:
    events: list[str] = []

    async def broken() -> None:
        await asyncio.sleep(0.5)
        raise RuntimeError("the patrol lost its way")

    async def body(shell: app.Shell) -> int:
        status = await shell.serve(_service(shell, events), [("tb3-test-broken", broken)])
        return 0 if status is None else status

    assert app.run_command("tb3-bridge test", _config(), body) == app.EXIT_FAILURE
    assert events == ["wheels: cmd_vel 0", "lidar: stopped"]
    assert "tb3-bridge test: the patrol lost its way" in capsys.readouterr().out


async def test_a_failing_device_stop_is_logged_and_the_lidar_still_stops(
    caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(core, "DEVICE_STOP_S", 0.5)  # how long a stuck driver is waited for
    events: list[str] = []

    class StuckWheels(StandIn):
        async def stop(self) -> None:
            raise OSError("the port is gone")

    config = _config()
    session = open_session(config.zenoh)
    try:
        printer = app.StatusPrinter(False)
        shell = app.Shell("t", config, printer, asyncio.Event(), app.load_grid(config), session)
        service = _service(shell, events)
        service.wheels = Supervised("wheels", lambda: StuckWheels("wheels", events))
        task = asyncio.create_task(service.run(shell.stop))
        await wait_for(lambda: service.lidar.driver is not None and service.lidar.driver.connected)
        shell.stop.set()
        await asyncio.wait_for(task, 10)  # the stuck wheel driver is given up on, not waited for
    finally:
        close_session(session)
    assert events == ["lidar: stopped"]
    messages = [r.getMessage() for r in caplog.records]
    assert "wheels: ordered stop failed: OSError: the port is gone" in messages
    assert any("tb3-wheels did not end" in m for m in messages)


async def test_first_signal_stops_second_forces_the_exit(monkeypatch: pytest.MonkeyPatch) -> None:
    exits: list[int] = []
    monkeypatch.setattr(app.os, "_exit", exits.append)
    stop = asyncio.Event()
    notes: list[str] = []
    app.install_signal_handlers(stop, lambda: notes.append("stopping"))
    loop = asyncio.get_running_loop()
    try:
        os.kill(os.getpid(), signal.SIGINT)
        await asyncio.wait_for(stop.wait(), 5)
        assert notes == ["stopping"] and exits == []
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(100):
            if exits:
                break
            await asyncio.sleep(0.01)
        assert exits == [app.FORCED_EXIT]
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)


def test_initial_pose_defaults() -> None:
    default = InitialPoseCommand(1.0, 2.0, 3.0)
    assert app.initial_pose_command(None, default) is default
    assert app.initial_pose_command("global", default).global_localization
    assert app.initial_pose_command((0.5, -0.5, 0.1), default) == InitialPoseCommand(0.5, -0.5, 0.1)


def test_the_built_in_map_is_the_default() -> None:
    grid = app.load_grid(load_config("run"))
    assert (grid.width, grid.height, grid.resolution) == (384, 384, 0.05)


def test_status_printer_modes() -> None:
    plain = io.StringIO()
    p = app.StatusPrinter(json_lines=False, stream=plain)
    p.show("line one", {"a": 1})
    p.message("a message")
    assert plain.getvalue() == "line one\na message\n"  # not a terminal: whole lines
    js = io.StringIO()
    app.StatusPrinter(json_lines=True, stream=js).show("ignored", {"a": 1, "b": [1.5]})
    assert js.getvalue() == '{"a":1,"b":[1.5]}\n'


def test_service_line() -> None:
    status = {
        "devices": {
            "wheels": {"connected": True, "rate_hz": 20.0},
            "lidar": {"connected": False, "rate_hz": 0},
        },
        "pose": {
            "last": {"x": 0.5, "y": -1.25, "yaw": 1.5707963},
            "rate_hz": 5.0,
            "latency_ms": {"p50": 9.4},
        },
        "estimator": {"pose_source": "odometry"},
    }
    line = app.service_line(status)
    assert (
        line
        == "wheels ok 20.0 Hz | lidar DOWN  0.0 Hz | pose (+0.50, -1.25,  +90°) 5.0 Hz odometry | latency   9 ms"
    )


def test_run_reports_a_bad_map_and_exits_2(
    tmp_path: object, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = load_config("run", {"estimator.map": "/nonexistent/map.yaml"})
    assert app.run_bridge(argparse.Namespace(), cfg) == app.EXIT_USAGE
    assert "map.yaml" in capsys.readouterr().out
