"""The flags of ``tb3-bridge``'s commands and the option groups they share (bridge/cli.py's
command table names these functions).

Every flag that configures the bridge has the dotted name of its field in
:class:`~bridge.config.BridgeConfig` as ``dest``; its default is shown from that class, where it
is written once. Like bridge/offline/arguments.py (the offline tools' flags), this module
imports nothing but argparse and bridge.config: ``tb3-bridge --help`` builds every parser.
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
    g = p.add_argument_group("configuration")
    g.add_argument(
        "--config",
        metavar="FILE.toml",
        type=Path,
        dest="config_file",
        help="read settings from a TOML file first; flags given here override it",
    )
    if namespace:
        g.add_argument(
            "--namespace",
            metavar="NS",
            dest="namespace",
            help=f"first chunk(s) of every Zenoh key (default: {D.namespace})",
        )
    if json:
        g.add_argument(
            "--json",
            action="store_const",
            const=True,
            dest="json",
            help="print machine-readable JSON status lines on stdout instead of the live line",
        )
    g.add_argument(
        "--log-level",
        choices=LOG_LEVELS,
        dest="log_level",
        help=f"log messages on stderr from this level (default: {D.log_level})",
    )


def zenoh_options(p: argparse.ArgumentParser, *, commands: bool = False) -> None:
    """The Zenoh session's flags; ``commands``: also --cmd-vel (a bridge that obeys NS/cmd_vel)."""
    z = p.add_argument_group("Zenoh (one session per process; peer mode unless told otherwise)")
    z.add_argument(
        "--zenoh-listen",
        metavar="ENDPOINT",
        action="append",
        dest="zenoh.listen",
        help="listen on ENDPOINT, e.g. tcp/0.0.0.0:7447 (repeatable; default: Zenoh's, any free port)",
    )
    z.add_argument(
        "--zenoh-connect",
        metavar="ENDPOINT",
        action="append",
        dest="zenoh.connect",
        help="connect to a peer or router, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    z.add_argument(
        "--zenoh-config",
        metavar="FILE.json5",
        type=Path,
        dest="zenoh.config_file",
        help="a Zenoh config file passed through (routers, TLS, access control); flags win",
    )
    z.add_argument(
        "--zenoh-mode",
        choices=ZENOH_MODES,
        dest="zenoh.mode",
        help="Zenoh session mode (default: the config file's, else peer)",
    )
    z.add_argument(
        "--zenoh-multicast",
        choices=("on", "off"),
        dest="zenoh.multicast_scouting",
        help="multicast scouting to find peers on the LAN (default: the config file's, else on)",
    )
    if commands:
        z.add_argument(
            "--cmd-vel",
            choices=("on", "off"),
            dest="zenoh.cmd_vel",
            help="obey NS/cmd_vel (and the ROS 2 cmd_vel); off rejects every motion command "
            "(default: on; docs/security.md)",
        )


def recording_options(p: argparse.ArgumentParser) -> None:
    rec = p.add_argument_group("recording (docs/offline.md)")
    rec.add_argument(
        "--record",
        metavar="OUT",
        type=Path,
        dest="record.out",
        help="record scans, odometry, IMU and poses as ROS 2 messages into a new rosbag2 "
        "directory OUT (MCAP), for tb3-bridge replay, ros2 bag and Foxglove",
    )
    rec.add_argument(
        "--record-raw",
        metavar="DIR",
        type=Path,
        dest="record.raw",
        help="record every serial device's bytes into DIR (python -m firmware_sim --replay-raw DIR)",
    )


def ros2_options(p: argparse.ArgumentParser) -> None:
    r = p.add_argument_group("ROS 2 (CDR messages besides the JSON keys)")
    r.add_argument(
        "--ros2",
        choices=ROS2_MODES,
        dest="ros2.mode",
        help="off; bridge: zenoh-bridge-ros2dds keys under NS (NS/amcl_pose, ...); "
        f"rmw_zenoh: rmw_zenoh keys, attachments and liveliness tokens (default: {D.ros2.mode})",
    )
    r.add_argument(
        "--ros2-domain",
        metavar="ID",
        type=int,
        dest="ros2.domain_id",
        help=f"ROS_DOMAIN_ID for --ros2 rmw_zenoh (default: {D.ros2.domain_id})",
    )
    r.add_argument(
        "--ros2-namespace",
        metavar="NS",
        dest="ros2.namespace",
        help="ROS namespace of the rmw_zenoh topics (default: none: /amcl_pose, /odom, /scan ...)",
    )
    r.add_argument(
        "--ros2-node",
        metavar="NAME",
        dest="ros2.node_name",
        help=f"node name rmw_zenoh tools show (default: {D.ros2.node_name})",
    )
    r.add_argument(
        "--ros2-distro",
        choices=ROS2_DISTROS,
        dest="ros2.distro",
        help="jazzy: RIHS01 type hashes, TwistStamped cmd_vel; humble: TypeHashNotSupported, "
        f"Twist cmd_vel (default: {D.ros2.distro})",
    )


def estimator_options(p: argparse.ArgumentParser, *, initial_default: str) -> None:
    e = p.add_argument_group("localization")
    e.add_argument(
        "--map",
        metavar="MAP.yaml",
        type=Path,
        dest="estimator.map",
        help="map_server YAML + image to localize on (default: the built-in TurtleBot3 World map)",
    )
    e.add_argument(
        "--initial-pose",
        metavar="X,Y,YAW|global",
        dest="estimator.initial_pose",
        help=f"initial pose guess in the map frame (m, m, rad), or global (default: {initial_default})",
    )
    e.add_argument(
        "--particles",
        metavar="N",
        type=int,
        dest="estimator.particles",
        help="particle count (default: the estimator's MCLConfig)",
    )
    e.add_argument(
        "--deskew",
        choices=("on", "off"),
        dest="estimator.deskew",
        help="undo the robot's motion during each lidar revolution (default: on)",
    )


def view_options(p: argparse.ArgumentParser, *, web_default: str, replay: bool = False) -> None:
    """The live views (README.md "Live view", "Foxglove")."""
    v = p.add_argument_group("live views (README.md: Live view, Foxglove)")
    v.add_argument(
        "--view",
        metavar="[HOST:]PORT|off",
        nargs="?",
        const="127.0.0.1:8080",
        dest="view.web",
        help=f"serve the live web page; --view alone: 127.0.0.1:8080 (default: {web_default})",
    )
    if not replay:
        v.add_argument(
            "--view-teleop",
            action="store_const",
            const=True,
            dest="view.teleop",
            help="let the page drive the robot (NS/cmd_vel: arrow keys, WASD, buttons; "
            "in sim this means --drive zenoh)",
        )
    v.add_argument(
        "--foxglove",
        metavar="[HOST:]PORT",
        nargs="?",
        const="127.0.0.1:8765",
        dest="view.foxglove",
        help="a Foxglove WebSocket server (docs/foxglove-layout.json); alone: 127.0.0.1:8765",
    )
    if replay:
        v.add_argument(
            "--speed",
            metavar="X",
            type=float,
            dest="view.speed",
            help="play the log at X times real time (default: 1 with --view, else as fast as possible)",
        )


def sim_arguments(p: argparse.ArgumentParser) -> None:
    s = p.add_argument_group("simulation")
    s.add_argument(
        "--duration",
        metavar="SECONDS",
        type=float,
        dest="sim.duration",
        help="stop after this long and print a summary (default: until Ctrl-C)",
    )
    s.add_argument(
        "--seed",
        metavar="N",
        type=int,
        dest="sim.seed",
        help=f"random seed (default: {D.sim.seed})",
    )
    s.add_argument(
        "--model",
        choices=TB3_MODELS,
        dest="devices.model",
        help="TurtleBot3 model (default: the emulator's, burger)",
    )
    s.add_argument(
        "--lidar",
        choices=LIDAR_MODELS,
        dest="devices.lidar_model",
        help=f"emulated lidar (default: {D.devices.lidar_model})",
    )
    s.add_argument(
        "--encoders",
        choices=ENCODER_SOURCES,
        dest="devices.encoders",
        help=f"wheel encoders from the OpenCR or from CAN encoders (default: {D.devices.encoders})",
    )
    s.add_argument(
        "--world",
        metavar="NAME|PATH",
        dest="sim.world",
        help=f"world the emulated lidar senses (default: {D.sim.world})",
    )
    s.add_argument(
        "--drive",
        choices=DRIVE_MODES,
        dest="sim.drive",
        help=f"patrol: scripted loop; zenoh: obey NS/cmd_vel (default: {D.sim.drive})",
    )
    s.add_argument(
        "--start-pose",
        metavar="X,Y,YAW",
        dest="sim.start_pose",
        help="where the emulated robot starts (default: the world's spawn point)",
    )
    s.add_argument(
        "--moving-obstacles",
        metavar="N",
        dest="sim.moving_obstacles",
        help="N seeded people (r 0.2 m, ~0.5 m/s) walking in the world: the beam model's "
        f"unexpected objects (default: {D.sim.moving_obstacles})",
    )
    s.add_argument(
        "--faults",
        metavar="SPEC",
        dest="sim.faults",
        help="the emulator's faults, as python -m firmware_sim --faults (docs/firmware_sim.md)",
    )
    s.add_argument(
        "--fault-log",
        metavar="PATH",
        dest="sim.fault_log",
        help="append one JSON line per fault window start and end",
    )
    s.add_argument(
        "--wheel-noise",
        metavar="A1,A2,A3,A4",
        dest="sim.wheel_noise",
        help="wheel-speed noise α1..α4: std of each wheel's ground speed per |u_l|, "
        "|u_r| (slip the encoders do not see; 0,0,0,0 for exact odometry) (default: "
        + ",".join(f"{a:g}" for a in D.sim.wheel_noise)
        + ")",
    )
    estimator_options(p, initial_default="the emulated robot's start pose")
    view_options(p, web_default="127.0.0.1:8080")
    service_options(p)


def run_arguments(p: argparse.ArgumentParser) -> None:
    d = p.add_argument_group("devices")
    d.add_argument(
        "--opencr",
        metavar="PORT",
        dest="devices.opencr",
        help=f"OpenCR serial port (default: {D.devices.opencr})",
    )
    d.add_argument(
        "--opencr-baud",
        metavar="BAUD",
        type=int,
        dest="devices.opencr_baud",
        help=f"(default: {D.devices.opencr_baud})",
    )
    d.add_argument(
        "--motors",
        metavar="PORT",
        dest="devices.motors",
        help="XL430/XM430 wheel motors (IDs 1, 2) through a U2D2, instead of an OpenCR",
    )
    d.add_argument(
        "--motors-baud",
        metavar="BAUD",
        type=int,
        dest="devices.motors_baud",
        help=f"(default: {D.devices.motors_baud})",
    )
    d.add_argument(
        "--lidar",
        metavar="PORT",
        dest="devices.lidar",
        help=f"lidar serial port (default: {D.devices.lidar})",
    )
    d.add_argument(
        "--lidar-model",
        choices=LIDAR_MODELS,
        dest="devices.lidar_model",
        help=f"(default: {D.devices.lidar_model})",
    )
    d.add_argument(
        "--lidar-baud",
        metavar="BAUD",
        type=int,
        dest="devices.lidar_baud",
        help="(default: the model's: LDS-01 230400, LDS-02 115200)",
    )
    d.add_argument(
        "--model",
        choices=TB3_MODELS,
        dest="devices.model",
        help="override the model the OpenCR reports (control table address 2)",
    )
    d.add_argument(
        "--can",
        metavar="INTERFACE:CHANNEL",
        dest="devices.can",
        help="wheel encoders on CAN: socketcan:vcan0, socketcand:HOST:PORT:CHANNEL, virtual:NAME",
    )
    d.add_argument(
        "--use-imu",
        action="store_const",
        const=True,
        dest="devices.use_imu",
        help="fuse the OpenCR IMU's yaw rate into odometry",
    )
    estimator_options(p, initial_default="global localization until NS/initialpose")
    view_options(p, web_default="off")
    service_options(p)


def replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("replay.log", metavar="LOG", type=Path, help="the recorded log")
    p.add_argument(
        "--out",
        metavar="POSES.csv",
        type=Path,
        dest="replay.out",
        help="write stamp,x,y,yaw per scan",
    )
    estimator_options(p, initial_default="global localization")
    view_options(p, web_default="off", replay=True)
    replay_options(p)
    config_options(p, namespace=False, json=False)


def record_arguments(p: argparse.ArgumentParser) -> None:
    """What ``record`` honours: where to write, how long, and the Zenoh session to listen on."""
    p.add_argument("out", metavar="OUT", type=Path, help="new rosbag2 directory to write")
    p.add_argument("--duration", metavar="S", type=float, help="stop after S seconds")
    config_options(p, json=False)
    zenoh_options(p)
