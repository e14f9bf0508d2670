"""``python -m firmware_sim`` as a user runs it: a separate process, its links, clean signals."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import dynamixel_sdk as sdk
import pytest
from procs import Proc

from firmware_sim.__main__ import build_parser, config_from_args, main
from firmware_sim.robot import WheelNoise

pytestmark = pytest.mark.timeout(90)


def start(*args: str) -> Proc:
    return Proc([sys.executable, "-m", "firmware_sim", *args])


def sdk_ping(path: Path, id: int) -> tuple[int, int]:
    port = sdk.PortHandler(str(path))
    try:
        assert port.openPort() and port.setBaudRate(1_000_000)
        model, result, _ = sdk.PacketHandler(2.0).ping(port, id)
        return model, result
    finally:
        port.closePort()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_standalone_emulator_answers_the_sdk_and_removes_its_links_on_a_signal(
    tmp_path: Path, sig: signal.Signals
) -> None:
    opencr, motors = tmp_path / "tb3" / "opencr", tmp_path / "tb3" / "motors"
    with start(
        "--opencr-link",
        str(opencr),
        "--motors-link",
        str(motors),
        "--model",
        "waffle",
        "--seed",
        "7",
    ) as proc:
        proc.wait_paths([opencr, motors], 45)
        assert sdk_ping(opencr, 200) == (0x5000, sdk.COMM_SUCCESS)
        assert sdk_ping(motors, 1) == (1030, sdk.COMM_SUCCESS)  # Waffle: XM430-W210
        assert sdk_ping(motors, 2) == (1030, sdk.COMM_SUCCESS)
        code = proc.stop(sig, timeout=30)
    assert code == 0, proc.output()
    assert not os.path.lexists(opencr) and not os.path.lexists(motors)
    out = proc.text()
    assert "ready" in out and "stopped" in out and str(opencr) in out


def test_help_lists_the_flags() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--help"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 0
    for flag in (
        "--opencr-link",
        "--motors-link",
        "--model",
        "--seed",
        "--start-pose",
        "--wheel-noise",
        "--faults",
    ):
        assert flag in result.stdout


@pytest.mark.parametrize(
    "args",
    [
        [],  # no device at all
        ["--opencr-link", "/tmp/x", "--faults", "explode=3"],
        ["--opencr-link", "/tmp/x", "--start-pose", "1,2"],
        ["--opencr-link", "/tmp/x", "--wheel-noise", "0.1,0.1,-1,0"],
        ["--opencr-link", "/tmp/x", "--model", "rover"],
        # a fleet (--robots, --link-dir: firmware_sim/fleet_cli.py)
        ["--robots", "2"],  # no --link-dir
        ["--link-dir", "/tmp/x", "--opencr-link", "/tmp/y"],
        ["--link-dir", "/tmp/x", "--start-pose", "0,0,0"],
        ["--link-dir", "/tmp/x", "--robots", "0"],
        ["--link-dir", "/tmp/x", "--robots", "2", "--robot-names", "a"],
        ["--link-dir", "/tmp/x", "--robot-names", "a,a"],
        ["--link-dir", "/tmp/x", "--robot-models", "burger,rover"],
        ["--link-dir", "/tmp/x", "--start-poses", "1,2"],
        ["--link-dir", "/tmp/x", "--robots", "2", "--start-poses", "1,2,0"],
        ["--link-dir", "/tmp/x", "--namespace", "lab"],
        ["--link-dir", "/tmp/x", "--can", "socketcan:can"],
    ],
)
def test_bad_arguments_are_usage_errors(
    args: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 2
    assert "usage: python -m firmware_sim" in capsys.readouterr().err


def test_flags_become_the_emulator_config() -> None:
    args = build_parser().parse_args(
        [
            "--opencr-link",
            "/tmp/tb3/opencr",
            "--start-pose",
            "1.5,-2,0.25",
            "--wheel-noise",
            "0.1,0.01,0.01,0.1",
            "--seed",
            "9",
            "--faults",
            "drop=5",
        ]
    )
    config = config_from_args(args)
    assert config.opencr_link == Path("/tmp/tb3/opencr") and config.motors_link is None
    assert config.start_pose == (1.5, -2.0, 0.25) and config.seed == 9 and config.model == "burger"
    assert config.wheel_noise == WheelNoise(0.1, 0.01, 0.01, 0.1) and config.faults == "drop=5"


@pytest.mark.timeout(30)
async def test_map_world_and_moving_obstacles_reach_the_emulated_world(tmp_path: Path) -> None:
    from firmware_sim.emulator import EmulatedRobot
    from firmware_sim.grid_world import GridWorld

    root = Path(__file__).resolve().parents[1]
    args = build_parser().parse_args(
        [
            "--lidar-link",
            str(tmp_path / "lidar"),
            "--map",
            str(root / "data/maps/turtlebot3_world/map.yaml"),
        ]
    )
    async with EmulatedRobot(config_from_args(args)) as emu:
        assert isinstance(emu.world, GridWorld)
    args = build_parser().parse_args(
        ["--lidar-link", str(tmp_path / "lidar"), "--moving-obstacles", "3", "--seed", "2"]
    )
    config = config_from_args(args)
    assert config.moving_obstacles == 3
    async with EmulatedRobot(config) as emu:
        assert len(emu.world.moving) == 3
    with pytest.raises(SystemExit):
        main(["--lidar-link", str(tmp_path / "lidar"), "--moving-obstacles", "-1"])
    with pytest.raises(SystemExit):
        main(["--lidar-link", str(tmp_path / "lidar"), "--map", "m.yaml", "--world", "other.json"])
