"""bridge.cli: every documented flag is there with help, flags land in the typed config."""

from __future__ import annotations

import subprocess
import sys
import types
from pathlib import Path

import pytest

from bridge import cli
from bridge.config import BridgeConfig

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]

# the command-line contract (README "What is in the box", docs/bridge.md)
ZENOH_ROS2 = ["--zenoh-listen", "--zenoh-connect", "--zenoh-config", "--ros2"]
SIM_FLAGS = [
    "--duration",
    "--seed",
    "--model",
    "--lidar",
    "--encoders",
    "--world",
    "--map",
    "--initial-pose",
    "--drive",
    "--namespace",
    "--json",
    *ZENOH_ROS2,
]
RUN_FLAGS = ["--opencr", "--lidar", "--lidar-model", "--motors", "--can", "--map", *ZENOH_ROS2]
REPLAY_FLAGS = ["LOG", "--map", "--out", "--initial-pose"]


def _help(*argv: str, capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as done:
        cli.main([*argv, "--help"])
    assert done.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize(
    ("command", "flags"), [("sim", SIM_FLAGS), ("run", RUN_FLAGS), ("replay", REPLAY_FLAGS)]
)
def test_every_design_flag_is_documented(
    command: str, flags: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    text = _help(command, capsys=capsys)
    for flag in flags:
        assert flag in text, f"{command} --help lacks {flag}"
    # every option has a description: argparse prints the name alone only when help is missing
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("  --") and "  " not in line.strip():
            assert i + 1 < len(lines) and lines[i + 1].startswith(" " * 20), (
                f"undocumented: {line.strip()}"
            )


def test_help_shows_the_defaults_of_the_config(capsys: pytest.CaptureFixture[str]) -> None:
    d = BridgeConfig()
    text = _help("run", capsys=capsys)
    assert f"(default: {d.devices.opencr})" in text and f"(default: {d.devices.lidar})" in text
    assert f"(default: {d.namespace})" in text and f"(default: {d.ros2.mode})" in text
    top = _help(capsys=capsys)
    assert "sim" in top and "run" in top and "replay" in top and "NS/pose" in top


def test_flags_land_in_the_config() -> None:
    _, cfg = cli.parse_args(
        [
            "sim",
            "--duration",
            "12.5",
            "--seed",
            "3",
            "--model",
            "waffle",
            "--lidar",
            "lds02",
            "--world",
            "w.json",
            "--initial-pose",
            "global",
            "--drive",
            "zenoh",
            "--namespace",
            "lab/tb3",
            "--json",
            "--zenoh-listen",
            "tcp/127.0.0.1:7447",
            "--zenoh-listen",
            "tcp/127.0.0.1:7448",
            "--zenoh-connect",
            "tcp/10.0.0.2:7447",
            "--zenoh-multicast",
            "off",
            "--ros2",
            "rmw_zenoh",
            "--ros2-distro",
            "humble",
        ]
    )
    assert cfg.command == "sim" and cfg.sim.duration == 12.5 and cfg.sim.seed == 3
    assert (
        cfg.devices.model == "waffle"
        and cfg.devices.lidar_model == "lds02"
        and cfg.sim.world == "w.json"
    )
    assert cfg.estimator.initial_pose == "global" and cfg.sim.drive == "zenoh"
    assert cfg.namespace == "lab/tb3" and cfg.json is True
    assert cfg.zenoh.listen == (
        "tcp/127.0.0.1:7447",
        "tcp/127.0.0.1:7448",
    ) and cfg.zenoh.connect == ("tcp/10.0.0.2:7447",)
    assert (
        cfg.zenoh.multicast_scouting is False
        and cfg.ros2.mode == "rmw_zenoh"
        and cfg.ros2.distro == "humble"
    )


def test_run_flags_and_the_lidar_port_vs_model() -> None:
    _, cfg = cli.parse_args(
        [
            "run",
            "--opencr",
            "/tmp/opencr",
            "--lidar",
            "/tmp/lidar",
            "--lidar-model",
            "lds02",
            "--map",
            "m.yaml",
            "--initial-pose",
            "1,2,0.5",
            "--can",
            "virtual:bus0",
        ]
    )
    assert (
        cfg.devices.opencr == "/tmp/opencr"
        and cfg.devices.lidar == "/tmp/lidar"
        and cfg.devices.lidar_model == "lds02"
    )
    assert cfg.estimator.map == Path("m.yaml") and cfg.estimator.initial_pose == (1.0, 2.0, 0.5)
    assert cfg.devices.can == "virtual:bus0" and cfg.devices.model is None  # from OpenCR address 2


def test_config_file_then_flags(tmp_path: Path) -> None:
    toml = tmp_path / "b.toml"
    toml.write_text('namespace = "fromfile"\n[devices]\nopencr = "/dev/ttyACM9"\n')
    _, cfg = cli.parse_args(["run", "--config", str(toml), "--namespace", "fromflag"])
    assert cfg.namespace == "fromflag" and cfg.devices.opencr == "/dev/ttyACM9"


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["sim", "--initial-pose", "1,2"], "initial_pose"),
        (["sim", "--namespace", "a/*"], "namespace"),
        (["sim", "--duration", "0"], "duration"),
        (["run", "--zenoh-listen", "localhost"], "tcp/HOST:PORT"),
        (["run", "--can", "vcan0"], "INTERFACE:CHANNEL"),
        (["run", "--config", "/nonexistent.toml"], "not found"),
    ],
)
def test_bad_values_exit_2_with_a_message(
    argv: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        cli.parse_args(argv)
    assert done.value.code == 2
    assert needle in capsys.readouterr().err


def test_bad_choice_is_argparse_error(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as done:
        cli.parse_args(["sim", "--lidar", "lds03"])
    assert done.value.code == 2 and "lds03" in capsys.readouterr().err


def test_replay_says_not_implemented_until_its_module_lands(
    capsys: pytest.CaptureFixture[str],
) -> None:
    plugins = cli._plugins()
    if "replay" in plugins:  # the offline tools have landed: the command is theirs
        assert callable(plugins["replay"].main)
        return
    assert cli.main(["replay", "some.bag", "--map", "m.yaml"]) == 2
    assert "not yet implemented" in capsys.readouterr().err


def test_a_plugin_module_becomes_a_subcommand(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[object, BridgeConfig]] = []
    plugin = types.SimpleNamespace(
        HELP="say hello",
        add_arguments=lambda p: p.add_argument("--name", default="world"),
        main=lambda args, config: seen.append((args.name, config)) or 0,
    )
    monkeypatch.setattr(cli, "_plugins", lambda: {"hello": plugin})
    assert cli.main(["hello", "--name", "tb3"]) == 0
    assert seen[0][0] == "tb3" and seen[0][1].command == "hello"


def test_sim_and_run_dispatch_to_the_service(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[BridgeConfig] = []
    monkeypatch.setattr(cli, "_service", lambda command: lambda cfg: calls.append(cfg) or 0)
    assert cli.main(["sim", "--duration", "1"]) == 0
    assert cli.main(["run"]) == 0
    assert [c.command for c in calls] == ["sim", "run"]


def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).with_name("tb3-bridge")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0 and "tb3-bridge" in out.stdout
    version = subprocess.run(
        [str(exe), "--version"], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert version.returncode == 0 and "tb3-bridge" in version.stdout
