"""The flags of ``tb3-bridge``'s commands and the option groups they share (bridge/cli.py's
command table names these functions).

Every flag that configures the bridge has the dotted name of its field in
:class:`~bridge.config.BridgeConfig` as ``dest``; its default is shown from that class, where it
is written once. Each group is a table of rows (bridge/flags.py). Like
bridge/offline/arguments.py (the offline tools' flags), this module imports nothing but
argparse and bridge.config: ``tb3-bridge --help`` builds every parser.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from bridge.config import (
    DRIVE_MODES,
    ENCODER_SOURCES,
    LIDAR_MODELS,
    LOG_LEVELS,
    ROS2_DISTROS,
    ROS2_MODES,
    TB3_MODELS,
    ZENOH_MODES,
    BridgeConfig,
)
from bridge.flags import (
    BAUD,
    COUNT,
    ENDPOINTS,
    ON_OFF,
    PORT,
    SECONDS,
    SWITCH,
    Flag,
    add_flags,
    choice,
    path,
    value,
)
from bridge.offline.arguments import replay_options

__all__ = [
    "config_options",
    "estimator_options",
    "record_arguments",
    "recording_options",
    "replay_arguments",
    "ros2_options",
    "run_arguments",
    "service_options",
    "sim_arguments",
    "view_options",
    "zenoh_options",
]

D = BridgeConfig()  # the defaults, shown in --help (written once, in bridge/config.py)


def service_options(p: argparse.ArgumentParser) -> None:
    """Options of the service commands (sim, run): configuration, Zenoh, recording, ROS 2."""
    config_options(p)
    zenoh_options(p, commands=True)
    recording_options(p)
    ros2_options(p)


def config_options(
    p: argparse.ArgumentParser, *, namespace: bool = True, json: bool = True
) -> None:
    """--config and --log-level; --namespace and --json for the commands that use them."""
    rows = [
        Flag("--config", path("FILE.toml"), "config_file",
             "read settings from a TOML file first; flags given here override it"),
        Flag("--namespace", value("NS"), "namespace",
             f"first chunk(s) of every Zenoh key (default: {D.namespace})"),
        Flag("--json", SWITCH, "json",
             "print machine-readable JSON status lines on stdout instead of the live line"),
        Flag("--log-level", choice(LOG_LEVELS), "log_level",
             f"log messages on stderr from this level (default: {D.log_level})"),
    ]  # fmt: skip
    skip = {"--namespace"} if not namespace else set()
    skip |= {"--json"} if not json else set()
    add_flags(p, "configuration", [f for f in rows if f.name not in skip])


# the Zenoh session's flags; each command that has them shows its own help beside them
ZENOH_FLAGS = (
    Flag("--zenoh-listen", ENDPOINTS, "zenoh.listen",
         "listen on ENDPOINT, e.g. tcp/0.0.0.0:7447 (repeatable; default: Zenoh's, any free port)"),
    Flag("--zenoh-connect", ENDPOINTS, "zenoh.connect",
         "connect to a peer or router, e.g. tcp/192.168.1.10:7447 (repeatable)"),
    Flag("--zenoh-config", path("FILE.json5"), "zenoh.config_file",
         "a Zenoh config file passed through (routers, TLS, access control); flags win"),
    Flag("--zenoh-mode", choice(ZENOH_MODES), "zenoh.mode",
         "Zenoh session mode (default: the config file's, else peer)"),
    Flag("--zenoh-multicast", ON_OFF, "zenoh.multicast_scouting",
         "multicast scouting to find peers on the LAN (default: the config file's, else on)"),
)  # fmt: skip
CMD_VEL_FLAG = Flag(
    "--cmd-vel", ON_OFF, "zenoh.cmd_vel",
    "obey NS/cmd_vel (and the ROS 2 cmd_vel); off rejects every motion command "
    "(default: on; docs/security.md)",
)  # fmt: skip


def zenoh_options(p: argparse.ArgumentParser, *, commands: bool = False) -> None:
    """The Zenoh session's flags; ``commands``: also --cmd-vel (a bridge that obeys NS/cmd_vel)."""
    title = "Zenoh (one session per process; peer mode unless told otherwise)"
    add_flags(p, title, [*ZENOH_FLAGS, CMD_VEL_FLAG] if commands else ZENOH_FLAGS)


def recording_options(p: argparse.ArgumentParser) -> None:
    add_flags(p, "recording (docs/offline.md)", [
        Flag("--record", path("OUT"), "record.out",
             "record scans, odometry, IMU and poses as ROS 2 messages into a new rosbag2 "
             "directory OUT (MCAP), for tb3-bridge replay, ros2 bag and Foxglove"),
        Flag("--record-raw", path("DIR"), "record.raw",
             "record every serial device's bytes into DIR (python -m firmware_sim --replay-raw DIR)"),
    ])  # fmt: skip


def ros2_options(p: argparse.ArgumentParser) -> None:
    add_flags(p, "ROS 2 (CDR messages besides the JSON keys)", [
        Flag("--ros2", choice(ROS2_MODES), "ros2.mode",
             "off; bridge: zenoh-bridge-ros2dds keys under NS (NS/amcl_pose, ...); "
             f"rmw_zenoh: rmw_zenoh keys, attachments and liveliness tokens (default: {D.ros2.mode})"),
        Flag("--ros2-domain", value("ID", int), "ros2.domain_id",
             f"ROS_DOMAIN_ID for --ros2 rmw_zenoh (default: {D.ros2.domain_id})"),
        Flag("--ros2-namespace", value("NS"), "ros2.namespace",
             "ROS namespace of the rmw_zenoh topics (default: none: /amcl_pose, /odom, /scan ...)"),
        Flag("--ros2-node", value("NAME"), "ros2.node_name",
             f"node name rmw_zenoh tools show (default: {D.ros2.node_name})"),
        Flag("--ros2-distro", choice(ROS2_DISTROS), "ros2.distro",
             "jazzy: RIHS01 type hashes, TwistStamped cmd_vel; humble: TypeHashNotSupported, "
             f"Twist cmd_vel (default: {D.ros2.distro})"),
    ])  # fmt: skip


def estimator_options(p: argparse.ArgumentParser, *, initial_default: str) -> None:
    add_flags(p, "localization", [
        Flag("--map", path("MAP.yaml"), "estimator.map",
             "map_server YAML + image to localize on (default: the built-in TurtleBot3 World map)"),
        Flag("--initial-pose", value("X,Y,YAW|global"), "estimator.initial_pose",
             f"initial pose guess in the map frame (m, m, rad), or global (default: {initial_default})"),
        Flag("--particles", COUNT, "estimator.particles",
             "particle count (default: the estimator's MCLConfig)"),
        Flag("--deskew", ON_OFF, "estimator.deskew",
             "undo the robot's motion during each lidar revolution (default: on)"),
    ])  # fmt: skip


def view_options(p: argparse.ArgumentParser, *, web_default: str, replay: bool = False) -> None:
    """The live views (README.md "Live view", "Foxglove")."""
    view = Flag(
        "--view", value("[HOST:]PORT|off"), "view.web",
        f"serve the live web page; --view alone: 127.0.0.1:8080 (default: {web_default})",
        {"nargs": "?", "const": "127.0.0.1:8080"},
    )  # fmt: skip
    teleop = Flag(
        "--view-teleop", SWITCH, "view.teleop",
        "let the page drive the robot (NS/cmd_vel: arrow keys, WASD, buttons; "
        "in sim this means --drive zenoh)",
    )  # fmt: skip
    foxglove = Flag(
        "--foxglove", value("[HOST:]PORT"), "view.foxglove",
        "a Foxglove WebSocket server (docs/foxglove-layout.json); alone: 127.0.0.1:8765",
        {"nargs": "?", "const": "127.0.0.1:8765"},
    )  # fmt: skip
    speed = Flag(
        "--speed", value("X", float), "view.speed",
        "play the log at X times real time (default: 1 with --view, else as fast as possible)",
    )  # fmt: skip
    rows = [view, foxglove, speed] if replay else [view, teleop, foxglove]
    add_flags(p, "live views (README.md: Live view, Foxglove)", rows)


def sim_arguments(p: argparse.ArgumentParser) -> None:
    noise = ",".join(f"{a:g}" for a in D.sim.wheel_noise)
    add_flags(p, "simulation", [
        Flag("--duration", value("SECONDS", float), "sim.duration",
             "stop after this long and print a summary (default: until Ctrl-C)"),
        Flag("--seed", COUNT, "sim.seed", f"random seed (default: {D.sim.seed})"),
        Flag("--model", choice(TB3_MODELS), "devices.model",
             "TurtleBot3 model (default: the emulator's, burger)"),
        Flag("--lidar", choice(LIDAR_MODELS), "devices.lidar_model",
             f"emulated lidar (default: {D.devices.lidar_model})"),
        Flag("--encoders", choice(ENCODER_SOURCES), "devices.encoders",
             f"wheel encoders from the OpenCR or from CAN encoders (default: {D.devices.encoders})"),
        Flag("--world", value("NAME|PATH"), "sim.world",
             f"world the emulated lidar senses (default: {D.sim.world})"),
        Flag("--drive", choice(DRIVE_MODES), "sim.drive",
             f"patrol: scripted loop; zenoh: obey NS/cmd_vel (default: {D.sim.drive})"),
        Flag("--start-pose", value("X,Y,YAW"), "sim.start_pose",
             "where the emulated robot starts (default: the world's spawn point)"),
        Flag("--moving-obstacles", value("N"), "sim.moving_obstacles",
             "N seeded people (r 0.2 m, ~0.5 m/s) walking in the world: the beam model's "
             f"unexpected objects (default: {D.sim.moving_obstacles})"),
        Flag("--faults", value("SPEC"), "sim.faults",
             "the emulator's faults, as python -m firmware_sim --faults (docs/firmware_sim.md)"),
        Flag("--fault-log", value("PATH"), "sim.fault_log",
             "append one JSON line per fault window start and end"),
        Flag("--wheel-noise", value("A1,A2,A3,A4"), "sim.wheel_noise",
             "wheel-speed noise α1..α4: std of each wheel's ground speed per |u_l|, "
             "|u_r| (slip the encoders do not see; 0,0,0,0 for exact odometry) "
             f"(default: {noise})"),
    ])  # fmt: skip
    estimator_options(p, initial_default="the emulated robot's start pose")
    view_options(p, web_default="127.0.0.1:8080")
    service_options(p)


def run_arguments(p: argparse.ArgumentParser) -> None:
    dev = D.devices
    add_flags(p, "devices", [
        Flag("--opencr", PORT, "devices.opencr", f"OpenCR serial port (default: {dev.opencr})"),
        Flag("--opencr-baud", BAUD, "devices.opencr_baud", f"(default: {dev.opencr_baud})"),
        Flag("--motors", PORT, "devices.motors",
             "XL430/XM430 wheel motors (IDs 1, 2) through a U2D2, instead of an OpenCR"),
        Flag("--motors-baud", BAUD, "devices.motors_baud", f"(default: {dev.motors_baud})"),
        Flag("--lidar", PORT, "devices.lidar", f"lidar serial port (default: {dev.lidar})"),
        Flag("--lidar-model", choice(LIDAR_MODELS), "devices.lidar_model",
             f"(default: {dev.lidar_model})"),
        Flag("--lidar-baud", BAUD, "devices.lidar_baud",
             "(default: the model's: LDS-01 230400, LDS-02 115200)"),
        Flag("--model", choice(TB3_MODELS), "devices.model",
             "override the model the OpenCR reports (control table address 2)"),
        Flag("--can", value("INTERFACE:CHANNEL"), "devices.can",
             "wheel encoders on CAN: socketcan:vcan0, socketcand:HOST:PORT:CHANNEL, virtual:NAME"),
        Flag("--use-imu", SWITCH, "devices.use_imu",
             "fuse the OpenCR IMU's yaw rate into odometry"),
    ])  # fmt: skip
    estimator_options(p, initial_default="global localization until NS/initialpose")
    view_options(p, web_default="off")
    service_options(p)


def replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("replay.log", metavar="LOG", type=Path, help="the recorded log")
    add_flags(p, None, [
        Flag("--out", path("POSES.csv"), "replay.out", "write stamp,x,y,yaw per scan"),
    ])  # fmt: skip
    estimator_options(p, initial_default="global localization")
    view_options(p, web_default="off", replay=True)
    replay_options(p)
    config_options(p, namespace=False, json=False)


def record_arguments(p: argparse.ArgumentParser) -> None:
    """What ``record`` honours: where to write, how long, and the Zenoh session to listen on."""
    p.add_argument("out", metavar="OUT", type=Path, help="new rosbag2 directory to write")
    add_flags(p, None, [Flag("--duration", SECONDS, None, "stop after S seconds")])
    config_options(p, json=False)
    zenoh_options(p)
