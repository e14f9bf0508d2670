"""One typed configuration for the bridge: defaults < TOML file (``--config``) < command-line flags.

Every default is written once, here, as a dataclass field default; ``tb3-bridge --help`` reads them
from these classes. The TOML file mirrors the sections below::

    namespace = "tb3"

    [zenoh]
    listen = ["tcp/0.0.0.0:7447"]

    [devices]
    opencr = "/dev/ttyACM0"
    lidar_model = "lds02"

A value of ``None`` means "decided elsewhere" and each such field says by whom (the device, the
emulator's own default, Zenoh's own default...), so that no default is duplicated.
"""

from __future__ import annotations

import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

__all__ = [
    "BridgeConfig",
    "ConfigError",
    "DeviceSettings",
    "EstimatorSettings",
    "InitialPose",
    "RecordSettings",
    "ReplaySettings",
    "Ros2Settings",
    "SimSettings",
    "ViewSettings",
    "ZenohSettings",
    "load_config",
    "parse_endpoint",
    "parse_initial_pose",
    "parse_pose",
    "validate_namespace",
]

ZENOH_MODES = ("peer", "client", "router")
ROS2_MODES = ("off", "bridge", "rmw_zenoh")
ROS2_DISTROS = ("jazzy", "humble")
TB3_MODELS = ("burger", "waffle", "waffle_pi")
LIDAR_MODELS = ("lds01", "lds02")
ENCODER_SOURCES = ("opencr", "can")
DRIVE_MODES = ("patrol", "zenoh")
LOG_LEVELS = ("debug", "info", "warning", "error")
RAY_CASTERS = ("auto", "lut", "march", "exact")  # replay's; auto: estimator.raycast picks by map size

# x, y, yaw (m, m, rad), or "global" for global localization
InitialPose = tuple[float, float, float] | Literal["global"]


class ConfigError(ValueError):
    """A configuration value (flag or TOML entry) is not acceptable; the message names it."""


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    # None: the --zenoh-config file's value, else Zenoh's own default ("peer")
    mode: str | None = None
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    config_file: Path | None = None  # a Zenoh JSON5 config, passed through (routers, TLS, ACL)
    # None: the --zenoh-config file's value, else Zenoh's own default (on)
    multicast_scouting: bool | None = None
    # obey motion commands (NS/cmd_vel and its ROS 2 twin); off: every one is rejected, counted
    cmd_vel: bool = True

    def __post_init__(self) -> None:
        _choice("zenoh.mode", self.mode, ZENOH_MODES, optional=True)
        for endpoint in (*self.listen, *self.connect):
            if "/" not in endpoint:
                raise ConfigError(f"zenoh endpoint {endpoint!r} must look like tcp/HOST:PORT")


@dataclass(frozen=True, slots=True)
class Ros2Settings:
    mode: str = "off"  # off | bridge (zenoh-bridge-ros2dds keys) | rmw_zenoh
    # ROS_DOMAIN_ID, the first chunk of rmw_zenoh keys (docs/protocols/zenoh-ros2.md §2.2)
    domain_id: int = 0
    namespace: str = ""  # ROS namespace of the rmw_zenoh topics; "" = root (/amcl_pose)
    node_name: str = "tb3_bridge"  # the node rmw_zenoh tools show (ros2 node list)
    distro: str = "jazzy"  # jazzy: RIHS01 type hashes; humble: TypeHashNotSupported

    def __post_init__(self) -> None:
        _choice("ros2.mode", self.mode, ROS2_MODES)
        _choice("ros2.distro", self.distro, ROS2_DISTROS)
        if not 0 <= self.domain_id <= 232:  # ROS 2 domain ids that map to valid DDS ports
            raise ConfigError(f"ros2.domain_id {self.domain_id} is not in 0..232")
        if self.namespace and not re.fullmatch(
            r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*", self.namespace.strip("/")
        ):
            raise ConfigError(f"ros2.namespace {self.namespace!r} is not a ROS namespace")
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", self.node_name):
            raise ConfigError(f"ros2.node_name {self.node_name!r} is not a ROS node name")


@dataclass(frozen=True, slots=True)
class DeviceSettings:
    opencr: str = "/dev/ttyACM0"  # TurtleBot3 OpenCR (USB CDC)
    opencr_baud: int = 1_000_000  # OpenCR firmware DYNAMIXEL port speed
    motors: str | None = None  # XL430/XM430 through a U2D2 instead of an OpenCR
    motors_baud: int = 1_000_000  # TurtleBot3 motors are set to 1 Mbps (factory: 57600)
    lidar: str = "/dev/ttyUSB0"  # the lidar's USB-serial adapter
    lidar_model: str = "lds01"
    lidar_baud: int | None = None  # None: the model's (LDS-01 230400, LDS-02 115200)
    model: str | None = None  # None: OpenCR model information (run), emulator default (sim)
    encoders: str = "opencr"  # opencr | can
    can: str | None = None  # INTERFACE:CHANNEL, e.g. socketcan:vcan0, virtual:NAME
    use_imu: bool = False  # fuse the OpenCR IMU yaw rate into odometry

    def __post_init__(self) -> None:
        _choice("devices.lidar_model", self.lidar_model, LIDAR_MODELS)
        _choice("devices.model", self.model, TB3_MODELS, optional=True)
        _choice("devices.encoders", self.encoders, ENCODER_SOURCES)
        for name in ("opencr_baud", "motors_baud", "lidar_baud"):
            baud = getattr(self, name)
            if baud is not None and baud <= 0:
                raise ConfigError(f"devices.{name} must be positive, not {baud}")
        if self.can is not None and ":" not in self.can:
            raise ConfigError(f"devices.can {self.can!r} must look like INTERFACE:CHANNEL")


@dataclass(frozen=True, slots=True)
class EstimatorSettings:
    map: Path | None = None  # None: the built-in TurtleBot3 World map
    # None: the emulator's start pose (sim), global localization (run)
    initial_pose: InitialPose | None = None
    particles: int | None = None  # None: MCLConfig's default
    # undo the robot's motion during each lidar revolution before weighting (docs/bridge.md)
    deskew: bool = True
    particles_hz: float = 2.0  # NS/particles: at most a few Hz (README, "Keys")
    status_hz: float = 1.0  # NS/status: 1 Hz (README, "Keys")

    def __post_init__(self) -> None:
        if self.particles is not None and self.particles < 1:
            raise ConfigError(f"estimator.particles must be >= 1, not {self.particles}")
        for name in ("particles_hz", "status_hz"):
            rate = getattr(self, name)
            if not (math.isfinite(rate) and 0 < rate <= 50):
                raise ConfigError(f"estimator.{name} must be in (0, 50] Hz, not {rate}")


@dataclass(frozen=True, slots=True)
class SimSettings:
    duration: float | None = None  # seconds; None: until Ctrl-C
    seed: int = 0
    world: str = "turtlebot3_world"  # built-in name or a world JSON path
    drive: str = "patrol"  # patrol | zenoh (take NS/cmd_vel)
    start_pose: tuple[float, float, float] | None = None  # None: the emulator's default spawn
    ground_truth_hz: float = 25.0  # NS/sim/ground_truth, >= 20 Hz (README, "Keys")
    # the lecture's α1..α4 (docs/estimator-models.md §6.1) as std of each wheel's ground speed
    # per |u_l|, |u_r| (firmware_sim.robot):
    # slip that the encoders do not see, so odometry drifts from the truth as on a real floor
    wheel_noise: tuple[float, float, float, float] = (0.1, 0.02, 0.02, 0.1)
    moving_obstacles: int = 0  # seeded people walking in the world (geometry worlds)
    faults: str | None = None  # the emulator's --faults SPEC (docs/firmware_sim.md, "Faults")
    fault_log: str | None = None  # JSON lines, one per fault window start / end

    def __post_init__(self) -> None:
        _choice("sim.drive", self.drive, DRIVE_MODES)
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(
                f"sim.duration must be a positive number of seconds, not {self.duration}"
            )
        if not 0 <= self.moving_obstacles <= 50:
            raise ConfigError(f"sim.moving_obstacles must be 0..50, not {self.moving_obstacles}")
        if len(self.wheel_noise) != 4 or not all(
            math.isfinite(a) and 0 <= a <= 1 for a in self.wheel_noise
        ):
            raise ConfigError(
                f"sim.wheel_noise must be four numbers in [0, 1], not {self.wheel_noise}"
            )
        if not (math.isfinite(self.ground_truth_hz) and 20 <= self.ground_truth_hz <= 200):
            raise ConfigError(
                f"sim.ground_truth_hz must be in [20, 200], not {self.ground_truth_hz}"
            )


@dataclass(frozen=True, slots=True)
class ReplaySettings:
    """``tb3-bridge replay`` (bridge/offline/replay.py ReplayOptions takes these)."""

    log: Path | None = None  # rosbag2 (sqlite3/MCAP), ROS 1 bag or CARMEN log
    out: Path | None = None  # poses CSV: stamp,x,y,yaw
    out_bag: Path | None = None  # the poses as /amcl_pose into a new rosbag2 (MCAP)
    scan_topic: str | None = None  # None: the log's LaserScan topic, found by type
    odom_topic: str | None = None  # None: the log's Odometry topic, found by type
    laser_pose: tuple[float, float, float] | None = None  # None: the log's /tf_static, else 0
    beams: int = 60  # beams per scan for the beam model (replay.py's DEFAULT_BEAMS)
    seed: int = 0  # the MCL's seed, as the sim's
    # None: nav2_amcl's initial covariance (replay.py DEFAULT_INITIAL_STD); m, m, rad
    initial_std: tuple[float, float, float] | None = None
    max_range: float | None = None  # beam model z_max; None: the first scan's range_max
    ray_caster: str = "auto"
    start: float = 0.0  # s of log skipped
    duration: float | None = None  # s of log replayed; None: to the end
    map_check: bool = True  # refuse a first scan that does not fit the map at the initial pose
    quiet: bool = False  # no progress bar

    def __post_init__(self) -> None:
        _choice("replay.ray_caster", self.ray_caster, RAY_CASTERS)
        if self.beams < 1:
            raise ConfigError(f"replay.beams must be >= 1, not {self.beams}")
        if self.initial_std is not None and min(self.initial_std) < 0:
            raise ConfigError(f"replay.initial_std must be >= 0, not {self.initial_std}")
        for name in ("max_range", "duration"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ConfigError(f"replay.{name} must be a positive number, not {value}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ConfigError(f"replay.start must be >= 0 s, not {self.start}")


@dataclass(frozen=True, slots=True)
class RecordSettings:
    out: Path | None = None  # new rosbag2 (MCAP) of scans, odometry, IMU, poses (bridge/logs/record.py)
    raw: Path | None = None  # directory for each serial port's raw bytes (firmware_sim/raw_replay)


@dataclass(frozen=True, slots=True)
class ViewSettings:
    """The live views (docs in README.md, "Live view" and "Foxglove")."""

    # "[HOST:]PORT" or "off"; None: the command's default (sim 127.0.0.1:8080, run/replay off)
    web: str | None = None
    teleop: bool = False  # the page may send NS/cmd_vel (arrow keys, WASD, buttons)
    foxglove: str | None = None  # "[HOST:]PORT" of a Foxglove WebSocket server; None: none
    # replay pacing, × real time; None: real time with a web view, else as fast as possible
    speed: float | None = None

    def __post_init__(self) -> None:
        if self.web is not None and self.web != "off":
            parse_endpoint(self.web, 8080)
        if self.foxglove is not None and self.foxglove != "off":
            parse_endpoint(self.foxglove, 8765)
        if self.speed is not None and not (math.isfinite(self.speed) and 0 < self.speed <= 1000):
            raise ConfigError(f"view.speed must be in (0, 1000], not {self.speed}")


def parse_endpoint(text: str, default_port: int) -> tuple[str, int]:
    """``PORT``, ``HOST:PORT``, ``HOST`` or ``[IPv6]:PORT`` → (host, port); host 127.0.0.1 when
    not given (loopback: a view is open to whoever reaches the port)."""
    host, port_text = "127.0.0.1", str(default_port)
    text = text.strip()
    if text.startswith("["):
        inner, _, rest = text[1:].partition("]")
        host, port_text = inner, rest.removeprefix(":") or port_text
    elif text.isdigit():
        port_text = text
    elif text.count(":") == 1:
        host, port_text = text.split(":")
    elif text:
        host = text
    if not host or not port_text.isdigit() or not 0 <= int(port_text) <= 65535:
        raise ConfigError(f"{text!r} is not [HOST:]PORT")
    return host, int(port_text)


@dataclass(frozen=True, slots=True)
class BridgeConfig:
    command: str = "sim"
    namespace: str = "tb3"  # first chunk(s) of every Zenoh key (README, "Zenoh keys and payloads")
    json: bool = False  # machine-readable status lines on stdout instead of the live line
    log_level: str = "warning"
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    ros2: Ros2Settings = field(default_factory=Ros2Settings)
    devices: DeviceSettings = field(default_factory=DeviceSettings)
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    sim: SimSettings = field(default_factory=SimSettings)
    replay: ReplaySettings = field(default_factory=ReplaySettings)
    record: RecordSettings = field(default_factory=RecordSettings)
    view: ViewSettings = field(default_factory=ViewSettings)
    # passed as keyword arguments to estimator.mcl.MCLConfig, estimator.sensors.BeamModelParams,
    # estimator.mcl.QualityConfig and RecoveryConfig (TOML sections [mcl], [beam_model],
    # [quality], [recovery]); their defaults live there
    mcl: dict[str, Any] = field(default_factory=dict)
    beam_model: dict[str, Any] = field(default_factory=dict)
    quality: dict[str, Any] = field(default_factory=dict)
    recovery: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.command:
            raise ConfigError("command must not be empty")
        _choice("log_level", self.log_level, LOG_LEVELS)
        validate_namespace(self.namespace)
        for name in ESTIMATOR_SECTIONS:
            if getattr(self, name):
                try:
                    _estimator_sections()[name](**getattr(self, name))
                except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: a huge int
                    raise ConfigError(f"[{name}]: {exc}") from exc


# free-form sections handed to the estimator's own parameter classes
ESTIMATOR_SECTIONS = ("mcl", "beam_model", "quality", "recovery")


def _estimator_sections() -> dict[str, type]:
    # imported only to validate those sections: the CLI must start without the estimator
    from estimator.mcl import MCLConfig
    from estimator.mcl.quality import QualityConfig
    from estimator.mcl.recovery import RecoveryConfig
    from estimator.sensors import BeamModelParams

    return {
        "mcl": MCLConfig,
        "beam_model": BeamModelParams,
        "quality": QualityConfig,
        "recovery": RecoveryConfig,
    }


SECTIONS: dict[str, type] = {
    "zenoh": ZenohSettings,
    "ros2": Ros2Settings,
    "devices": DeviceSettings,
    "estimator": EstimatorSettings,
    "sim": SimSettings,
    "replay": ReplaySettings,
    "record": RecordSettings,
    "view": ViewSettings,
}


def load_config(
    command: str = "sim",
    overrides: Mapping[str, Any] | None = None,
    toml_path: Path | str | None = None,
) -> BridgeConfig:
    """Build the configuration: dataclass defaults, then the TOML file, then ``overrides``.

    ``overrides`` maps dotted names (``"zenoh.listen"``, ``"namespace"``) to values, as the CLI
    produces them; a name that is not a configuration field is a ``ConfigError``.
    """
    values: dict[str, Any] = {}
    if toml_path is not None:
        values.update(_read_toml(Path(toml_path)))
    values.update(overrides or {})
    top: dict[str, Any] = {"command": command}
    per_section: dict[str, dict[str, Any]] = {name: {} for name in SECTIONS}
    for dotted, value in values.items():
        section, _, name = dotted.rpartition(".")
        if section == "":
            top[name] = _coerce(BridgeConfig, name, value)
        elif section in ESTIMATOR_SECTIONS:
            top.setdefault(section, {})[name] = value  # validated by the estimator's class
        elif section in SECTIONS:
            per_section[section][name] = _coerce(SECTIONS[section], dotted, value)
        else:
            raise ConfigError(f"unknown configuration section {section!r} (in {dotted!r})")
    try:
        base = BridgeConfig(**top)
        built = {name: replace(getattr(base, name), **kw) for name, kw in per_section.items() if kw}
        return replace(base, **built)
    except TypeError as exc:  # a field name that does not exist
        raise ConfigError(str(exc)) from exc


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"config file {path} not found") from None
    except (OSError, ValueError, RecursionError) as exc:  # TOMLDecodeError, bad UTF-8, a
        # 5000-digit integer (ValueError) or arrays nested thousands deep (found by fuzzing)
        raise ConfigError(f"config file {path}: {exc}") from exc
    flat: dict[str, Any] = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            if key not in SECTIONS and key not in ESTIMATOR_SECTIONS:
                raise ConfigError(f"config file {path}: unknown section [{key}]")
            flat.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            flat[key] = value
    flat.pop("command", None)  # the subcommand always comes from the command line
    return flat


def _coerce(cls: type, dotted: str, value: Any) -> Any:
    """Convert a TOML/CLI value to the type the field is annotated with."""
    name = dotted.rpartition(".")[2]
    hints = typing.get_type_hints(cls)
    if name not in hints or name in SECTIONS or name in ESTIMATOR_SECTIONS:
        raise ConfigError(f"unknown configuration option {dotted!r}")
    hint = hints[name]
    try:
        return _convert(hint, value, dotted)
    except (TypeError, ValueError, OverflowError) as exc:  # OverflowError: float(10**400)
        raise ConfigError(f"{dotted}: {exc}") from exc


def _convert(hint: Any, value: Any, dotted: str) -> Any:
    if dotted.endswith("initial_pose"):
        return None if value is None else parse_initial_pose(value)
    if dotted.endswith("wheel_noise"):
        return parse_wheel_noise(value)
    args = typing.get_args(hint)
    if typing.get_origin(hint) is tuple and args == (float, float, float):  # a pose, a std
        return parse_pose(value)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _convert(inner, value, dotted)
    if hint is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in (
            "true",
            "on",
            "yes",
            "1",
            "false",
            "off",
            "no",
            "0",
        ):
            return value.lower() in ("true", "on", "yes", "1")
        raise ValueError(f"expected true or false, not {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int | str):
            raise ValueError(f"expected an integer, not {value!r}")
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise ValueError(f"expected a number, not {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"expected a string, not {value!r}")
        return value
    if hint is Path:
        if not isinstance(value, str | Path):
            raise ValueError(f"expected a path, not {value!r}")
        return Path(value).expanduser()
    if typing.get_origin(hint) is tuple and args[-1] is Ellipsis:  # tuple[str, ...]
        items = [value] if isinstance(value, str) else value
        if not isinstance(items, list | tuple) or not all(isinstance(i, str) for i in items):
            raise ValueError(f"expected a list of strings, not {value!r}")
        return tuple(i.strip() for i in items if i.strip())
    raise TypeError(f"no conversion for {hint!r}")  # a field type this module forgot


def parse_pose(value: Any) -> tuple[float, float, float]:
    """``"X,Y,YAW"`` or a 3-sequence of numbers → (x m, y m, yaw rad), all finite."""
    parts = value.split(",") if isinstance(value, str) else value
    if not isinstance(parts, list | tuple) or len(parts) != 3:
        raise ValueError(f"a pose is X,Y,YAW (three numbers), not {value!r}")
    try:
        x, y, yaw = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(f"a pose is X,Y,YAW (three numbers), not {value!r}") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise ValueError(f"pose values must be finite, not {value!r}")
    return (x, y, yaw)


def parse_wheel_noise(value: Any) -> tuple[float, float, float, float]:
    """``"A1,A2,A3,A4"`` or four numbers → the wheel-noise α1..α4."""
    parts = value.split(",") if isinstance(value, str) else value
    try:
        a1, a2, a3, a4 = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(f"wheel noise is A1,A2,A3,A4 (four numbers), not {value!r}") from None
    return (a1, a2, a3, a4)


def parse_initial_pose(value: Any) -> InitialPose:
    """``"global"`` or a pose (see :func:`parse_pose`)."""
    if isinstance(value, str) and value.strip().lower() == "global":
        return "global"
    return parse_pose(value)


_CHUNK = re.compile(r"[A-Za-z0-9_\-.]+")


def validate_namespace(namespace: str) -> str:
    """NS must be plain Zenoh key chunks: no wildcards, no ``@`` (hermetic), no empty chunk."""
    chunks = namespace.split("/")
    if not namespace or not all(_CHUNK.fullmatch(c) for c in chunks):
        raise ConfigError(
            f"namespace {namespace!r} must be one or more '/'-separated chunks of letters, digits, '_', '-', '.'"
        )
    return namespace


def _choice(name: str, value: Any, choices: tuple[str, ...], *, optional: bool = False) -> None:
    if value is None and optional:
        return
    if value not in choices:
        raise ConfigError(f"{name} must be one of {', '.join(choices)}, not {value!r}")

