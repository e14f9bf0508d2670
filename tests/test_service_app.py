"""bridge.service.app: signals, the map and initial pose defaults, the status line."""

from __future__ import annotations

import asyncio
import io
import os
import signal

import pytest

from bridge.config import load_config
from bridge.net.payloads import InitialPoseCommand
from bridge.service import app

pytestmark = pytest.mark.timeout(30)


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
    assert app.run_bridge(cfg) == app.EXIT_USAGE
    assert "map.yaml" in capsys.readouterr().out
