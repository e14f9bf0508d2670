"""bridge.config: one typed object, defaults < TOML file < flags, every bad value named."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from bridge.config import (
    BridgeConfig,
    ConfigError,
    DeviceSettings,
    ReplaySettings,
    ZenohSettings,
    load_config,
    parse_initial_pose,
    validate_namespace,
)

pytestmark = pytest.mark.timeout(30)


def test_defaults_are_the_dataclass_defaults() -> None:
    cfg = load_config("run")
    assert cfg == BridgeConfig(command="run")
    assert cfg.namespace == "tb3" and cfg.zenoh == ZenohSettings() and cfg.ros2.mode == "off"
    assert (cfg.devices.opencr, cfg.devices.opencr_baud, cfg.devices.lidar) == (
        "/dev/ttyACM0",
        1_000_000,
        "/dev/ttyUSB0",
    )


def test_toml_overrides_defaults_and_flags_override_toml(tmp_path: Path) -> None:
    toml = tmp_path / "bridge.toml"
    toml.write_text(
        'namespace = "robot7"\n'
        "json = true\n"
        "[zenoh]\n"
        'listen = ["tcp/0.0.0.0:7447"]\n'
        "multicast_scouting = false\n"
        "[devices]\n"
        'lidar_model = "lds02"\n'
        "opencr_baud = 115200\n"
        "[estimator]\n"
        "initial_pose = [1.0, 2.0, 0.5]\n"
        "[sim]\n"
        "duration = 30\n"
    )
    cfg = load_config(
        "sim", {"devices.lidar_model": "lds01", "zenoh.connect": ["tcp/10.0.0.1:7447"]}, toml
    )
    assert cfg.namespace == "robot7" and cfg.json is True
    assert cfg.zenoh.listen == ("tcp/0.0.0.0:7447",) and cfg.zenoh.connect == ("tcp/10.0.0.1:7447",)
    assert cfg.zenoh.multicast_scouting is False
    assert cfg.devices.lidar_model == "lds01"  # the flag wins
    assert cfg.devices.opencr_baud == 115200  # the file's, no flag
    assert cfg.estimator.initial_pose == (1.0, 2.0, 0.5)
    assert cfg.sim.duration == 30.0 and isinstance(cfg.sim.duration, float)
    assert cfg.devices.opencr == DeviceSettings().opencr  # untouched default


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[nonsense]\nx = 1\n", "nonsense"),
        ("[devices]\nopencr_port = '/dev/ttyACM1'\n", "devices.opencr_port"),
        ("colour = 'red'\n", "colour"),
        ("[devices]\nopencr_baud = 'fast'\n", "devices.opencr_baud"),
        ("[devices]\nopencr_baud = true\n", "devices.opencr_baud"),
        ("[devices]\nlidar_model = 'lds03'\n", "lds03"),
        ("[zenoh]\nlisten = [1, 2]\n", "zenoh.listen"),
        ("[zenoh]\nlisten = ['localhost']\n", "tcp/HOST:PORT"),
        ("[ros2]\nmode = 'dds'\n", "ros2.mode"),
        ("[ros2]\ndomain_id = 300\n", "domain_id"),
        ("[sim]\nduration = -1\n", "sim.duration"),
        ("[estimator]\ninitial_pose = [1, 2]\n", "initial_pose"),
        ("[estimator]\ninitial_pose = 'nan,0,0'\n", "finite"),
        ("namespace = 'a/*'\n", "namespace"),
        ("this is not toml", "bridge.toml"),
    ],
)
def test_bad_toml_values_name_the_culprit(tmp_path: Path, text: str, needle: str) -> None:
    toml = tmp_path / "bridge.toml"
    toml.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config("run", {}, toml)
    assert needle in str(err.value)


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        (b"namespace = '\xff\xfe'\n", "bridge.toml"),  # not UTF-8
        (b"[sim]\nseed = " + b"9" * 5000 + b"\n", "bridge.toml"),  # tomllib: ValueError
        (b"namespace = " + b"[" * 5000 + b"\n", "bridge.toml"),  # tomllib: RecursionError
        (b"[sim]\nduration = " + b"9" * 400 + b"\n", "sim.duration"),  # float(): OverflowError
        (b"[sim]\nstart_pose = [1, 2, " + b"9" * 400 + b"]\n", "sim.start_pose"),
        (b"[beam_model]\nz_hit = " + b"9" * 400 + b"\n", "[beam_model]"),
    ],
)
def test_hostile_toml_files_are_config_errors(tmp_path: Path, data: bytes, needle: str) -> None:
    # found by benchmarks/fuzz_all.py: each escaped as something other than ConfigError
    toml = tmp_path / "bridge.toml"
    toml.write_bytes(data)
    with pytest.raises(ConfigError) as err:
        load_config("run", {}, toml)
    assert needle in str(err.value)


def test_missing_config_file() -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config("run", {}, "/nonexistent/bridge.toml")


def test_unknown_override_is_an_error() -> None:
    with pytest.raises(ConfigError, match="devices.nonsense"):
        load_config("run", {"devices.nonsense": 1})
    with pytest.raises(ConfigError, match="section"):
        load_config("run", {"nope.x": 1})


def test_string_values_from_the_command_line_are_converted() -> None:
    cfg = load_config(
        "run",
        {
            "zenoh.multicast_scouting": "off",
            "devices.use_imu": "true",
            "sim.seed": "7",
            "estimator.map": "~/m.yaml",
        },
    )
    assert (
        cfg.zenoh.multicast_scouting is False and cfg.devices.use_imu is True and cfg.sim.seed == 7
    )
    assert cfg.estimator.map == Path("~/m.yaml").expanduser()


@pytest.mark.parametrize(
    ("value", "expected"),
    [
        ("global", "global"),
        (" GLOBAL ", "global"),
        ("1,2,0.5", (1.0, 2.0, 0.5)),
        ("-2.0, -0.5, 0", (-2.0, -0.5, 0.0)),
        ([0, 0, math.pi], (0.0, 0.0, math.pi)),
    ],
)
def test_initial_pose_forms(value: object, expected: object) -> None:
    assert parse_initial_pose(value) == expected


@pytest.mark.parametrize("value", ["", "1,2", "1,2,3,4", "a,b,c", "1,inf,0", None, 5])
def test_initial_pose_rejects(value: object) -> None:
    with pytest.raises(ValueError):
        parse_initial_pose(value)


@pytest.mark.parametrize("ns", ["tb3", "fleet/tb3_1", "lab-2/robot.a"])
def test_namespace_accepts(ns: str) -> None:
    assert validate_namespace(ns) == ns


@pytest.mark.parametrize(
    "ns", ["", "/tb3", "tb3/", "a//b", "a/*", "a/**", "@tb3", "tb3/$x", "a b", "tb3?x", "a#b"]
)
def test_namespace_rejects(ns: str) -> None:
    with pytest.raises(ConfigError):
        validate_namespace(ns)


def test_settings_validate_on_construction() -> None:
    with pytest.raises(ConfigError, match="zenoh.mode"):
        ZenohSettings(mode="server")
    with pytest.raises(ConfigError, match="devices.can"):
        DeviceSettings(can="vcan0")
    with pytest.raises(ConfigError, match="log_level"):
        BridgeConfig(log_level="loud")


def test_estimator_sections_are_passed_through_and_validated(tmp_path: Path) -> None:
    toml = tmp_path / "b.toml"
    toml.write_text(
        "[mcl]\nparticles = 500\nalphas = [0.1, 0.1, 0.1, 0.1]\n[beam_model]\nsigma_hit = 0.1\n"
    )
    cfg = load_config("run", {}, toml)
    assert cfg.mcl == {"particles": 500, "alphas": [0.1, 0.1, 0.1, 0.1]} and cfg.beam_model == {
        "sigma_hit": 0.1
    }
    toml.write_text("[mcl]\nparticle_count = 500\n")
    with pytest.raises(ConfigError, match=r"\[mcl\]"):
        load_config("run", {}, toml)
    toml.write_text("[beam_model]\nz_hit = 2.0\n")
    with pytest.raises(ConfigError, match=r"\[beam_model\]"):
        load_config("run", {}, toml)


def test_replay_section_from_toml_with_its_poses_converted(tmp_path: Path) -> None:
    toml = tmp_path / "replay.toml"
    toml.write_text(
        '[replay]\nlog = "~/run1.mcap"\nbeams = 90\nlaser_pose = [-0.032, 0, 0]\n'
        'initial_std = "0.2,0.2,0.1"\nray_caster = "march"\nmap_check = false\n'
    )
    r = load_config("replay", toml_path=toml).replay
    assert r.log == Path("~/run1.mcap").expanduser() and r.beams == 90
    assert r.laser_pose == (-0.032, 0.0, 0.0) and r.initial_std == (0.2, 0.2, 0.1)
    assert r.ray_caster == "march" and r.map_check is False
    assert load_config("replay").replay == ReplaySettings()  # the defaults, written once


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('[replay]\nray_caster = "fast"\n', "replay.ray_caster"),
        ("[replay]\nbeams = 0\n", "replay.beams"),
        ("[replay]\nstart = -1.0\n", "replay.start"),
        ('[replay]\nlaser_pose = "1,2"\n', "replay.laser_pose"),
        ("[replay]\ninitial_std = [0.1, -0.1, 0.0]\n", "replay.initial_std"),
    ],
)
def test_bad_replay_values_name_the_culprit(tmp_path: Path, text: str, needle: str) -> None:
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_config("replay", toml_path=toml)
