"""bridge.cli: every documented flag is there with help, flags land in the typed config."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import types
from pathlib import Path

import pytest

from bridge import cli, cli_options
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


HEAVY = ("numpy", "zenoh", "rosbags", "estimator")


@pytest.mark.parametrize("argv", [["--help"], ["record", "--help"], ["replay", "--help"]])
def test_help_imports_neither_numpy_zenoh_rosbags_nor_the_estimator(argv: list[str]) -> None:
    code = (
        "import sys\n"
        "from bridge.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit as done:\n"
        "    assert done.code == 0, done.code\n"
        f"print(sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == "[]", out.stdout.splitlines()[-1]


def test_record_help_shows_only_the_options_record_honours(
    capsys: pytest.CaptureFixture[str],
) -> None:
    text = _help("record", capsys=capsys)
    for flag in (
        "OUT",
        "--duration",
        "--namespace",
        "--zenoh-connect",
        "--zenoh-listen",
        "--config",
    ):
        assert flag in text, flag
    # the service's flags do nothing in a recorder: not offered
    for flag in ("--json", "--ros2", "--record", "--cmd-vel", "--map", "--opencr"):
        assert flag not in text, flag


def test_every_command_names_an_importable_function() -> None:
    assert {"sim", "run", "replay", "record", "map-from-log", "eval", "calibrate"} <= set(
        cli.COMMANDS
    )
    for name, command in cli.COMMANDS.items():
        assert callable(command.load()), name


def test_a_command_is_one_table_entry(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[tuple[object, BridgeConfig]] = []
    module = types.ModuleType("tb3_hello_command")
    module.main = lambda args, config: seen.append((args.name, config)) or 0  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "tb3_hello_command", module)
    monkeypatch.setitem(
        cli.COMMANDS,
        "hello",
        cli.Command(
            "tb3_hello_command:main",
            "say hello",
            lambda p: (p.add_argument("--name", default="world"), cli_options.zenoh_options(p)),
        ),
    )
    assert cli.main(["hello", "--name", "tb3", "--zenoh-connect", "tcp/127.0.0.1:7447"]) == 0
    name, config = seen[0]
    assert name == "tb3" and config.command == "hello"
    assert config.zenoh.connect == ("tcp/127.0.0.1:7447",)


def test_sim_and_run_dispatch_to_the_service(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[BridgeConfig] = []
    for name in ("sim", "run"):
        fake = types.ModuleType(f"tb3_fake_{name}")
        fake.main = lambda args, cfg: calls.append(cfg) or 0  # type: ignore[attr-defined]
        monkeypatch.setitem(sys.modules, fake.__name__, fake)
        monkeypatch.setitem(
            cli.COMMANDS,
            name,
            dataclasses.replace(cli.COMMANDS[name], entry=f"{fake.__name__}:main"),
        )
    assert cli.main(["sim", "--duration", "1"]) == 0
    assert cli.main(["run"]) == 0
    assert [c.command for c in calls] == ["sim", "run"]


def test_replay_flags_and_its_config_file_land_in_the_config(tmp_path: Path) -> None:
    toml = tmp_path / "replay.toml"
    toml.write_text('[replay]\nbeams = 30\nray_caster = "march"\nscan_topic = "/base_scan"\n')
    argv = ["replay", "run1.mcap", "--config", str(toml), "--seed", "4", "--no-map-check"]
    _, cfg = cli.parse_args([*argv, "--laser-pose", "0.1,0,0", "--initial-std", "0.2,0.2,0.1"])
    r = cfg.replay
    assert r.log == Path("run1.mcap") and r.beams == 30 and r.ray_caster == "march"
    assert r.scan_topic == "/base_scan" and r.seed == 4 and r.map_check is False
    assert r.laser_pose == (0.1, 0.0, 0.0) and r.initial_std == (0.2, 0.2, 0.1)
    _, cfg = cli.parse_args([*argv, "--beams", "90"])  # the flag wins over the file
    assert cfg.replay.beams == 90


@pytest.mark.parametrize(
    ("flags", "needle"),
    [
        (["--initial-std=-1,0,0"], "initial_std"),
        (["--laser-pose", "1,2"], "laser_pose"),
        (["--beams", "0"], "beams"),
        (["--duration=-3"], "duration"),
    ],
)
def test_bad_replay_values_exit_2_with_a_message(
    flags: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        cli.parse_args(["replay", "log.bag", *flags])
    assert done.value.code == 2 and needle in capsys.readouterr().err


def test_console_script_is_installed() -> None:
    exe = Path(sys.executable).with_name("tb3-bridge")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0 and "tb3-bridge" in out.stdout
    version = subprocess.run(
        [str(exe), "--version"], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert version.returncode == 0 and "tb3-bridge" in version.stdout
