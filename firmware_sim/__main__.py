"""``python -m firmware_sim``: the emulated TurtleBot3 on its own, for a client in another process.

Each ``--*-link`` becomes a symlink to the slave side of a PTY that any serial client
(pyserial, the ROBOTIS DYNAMIXEL SDK, minicom, tb3-bridge run) opens as it would open
/dev/ttyACM0. The robot moves only when commanded through its devices. SIGINT/SIGTERM
stop it cleanly (links removed); a second signal forces the exit. With ``--link-dir DIR``
it emulates a fleet in one world instead (firmware_sim.fleet, docs/firmware_sim.md).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

import zenoh

from drivers.can.bus import parse_bus_spec
from drivers.tb3_models import MODELS
from firmware_sim import fleet_cli, ground_truth
from firmware_sim.dxl_slave import FaultSpec
from firmware_sim.emulator import DEFAULT_START_POSE, EmulatedRobot, EmulatorConfig
from firmware_sim.faults import split_faults
from firmware_sim.fleet import EmulatedFleet
from firmware_sim.lidar_noise import LidarNoise
from firmware_sim.robot import WheelNoise

__all__ = ["build_parser", "config_from_args", "main"]


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what}: expected {n} comma-separated numbers, got {text!r}"
        ) from None
    if len(values) != n:
        raise argparse.ArgumentTypeError(
            f"{what}: expected {n} comma-separated numbers, got {text!r}"
        )
    return values


def _pose(text: str) -> tuple[float, float, float]:
    x, y, yaw = _floats(text, 3, "start pose X,Y,YAW")
    return (x, y, yaw)


def _noise(text: str) -> WheelNoise:
    a = _floats(text, 4, "wheel noise A1,A2,A3,A4")
    if any(v < 0 for v in a):
        raise argparse.ArgumentTypeError("wheel noise: the alphas must be >= 0")
    return WheelNoise(*a)


def _lidar_noise(text: str) -> LidarNoise:
    try:
        return LidarNoise.parse(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _faults(text: str) -> str:
    try:
        FaultSpec.parse(split_faults(text).reply)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _can_spec(text: str) -> str:
    try:
        parse_bus_spec(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m firmware_sim",
        description="Emulate a TurtleBot3's devices byte for byte on PTYs (OpenCR board, "
        "wheel motors); each --*-link is a path a serial client opens like /dev/ttyACM0.",
        epilog="Example: python -m firmware_sim --opencr-link /tmp/tb3/opencr --seed 1",
    )
    links = p.add_argument_group("devices (at least one)")
    links.add_argument(
        "--opencr-link", type=Path, metavar="PATH", help="OpenCR board (DYNAMIXEL ID 200, 1 Mbps)"
    )
    links.add_argument(
        "--motors-link",
        type=Path,
        metavar="PATH",
        help="the two wheel motors directly (IDs 1 and 2), as a U2D2 exposes them",
    )
    links.add_argument(
        "--lidar-link",
        type=Path,
        metavar="PATH",
        help="the lidar (LDS-01 230400 / LDS-02 115200 baud)",
    )
    links.add_argument(
        "--can",
        type=_can_spec,
        metavar="SPEC",
        help="wheel encoders on CAN: socketcand:127.0.0.1:29536 (serve the bus as a socketcand "
        "server; port 0 = any free one), socketcan:vcan0, virtual:NAME",
    )
    lidar = p.add_argument_group("lidar")
    lidar.add_argument(
        "--lidar", choices=("lds01", "lds02"), default="lds01", help="lidar model (default: lds01)"
    )
    lidar.add_argument(
        "--lidar-noise",
        type=_lidar_noise,
        default=LidarNoise(),
        metavar="SPEC",
        help=f"beam errors: off, default ({LidarNoise().describe()}), or any of those "
        "KEY=VALUE items, e.g. sigma_hit=0.02,p_short=0.05",
    )
    lidar.add_argument(
        "--lidar-autostart",
        action="store_true",
        help="the LDS-01 streams from power-up, as units built after Oct 2017 do (default: it "
        "waits for 'b'); the LDS-02 always does",
    )
    robot = p.add_argument_group("robot")
    robot.add_argument(
        "--model",
        choices=sorted(MODELS),
        default="burger",
        help="TurtleBot3 model (default: burger)",
    )
    robot.add_argument(
        "--start-pose",
        type=_pose,
        default=DEFAULT_START_POSE,
        metavar="X,Y,YAW",
        help="true start pose in m, m, rad (default: %(default)s, the TurtleBot3 World spawn)",
    )
    robot.add_argument(
        "--seed", type=int, default=0, help="seed of every random choice (default: 0)"
    )
    robot.add_argument(
        "--world",
        default=EmulatorConfig.world,
        metavar="NAME|PATH",
        help="what the lidar senses: a built-in world, a world JSON or a map YAML (default: %(default)s)",
    )
    robot.add_argument(
        "--map",
        metavar="MAP.yaml",
        help="a map_server map as the world (the same as --world MAP.yaml): rays stop at its occupied cells",
    )
    robot.add_argument(
        "--moving-obstacles",
        type=int,
        default=0,
        metavar="N",
        help="N seeded people (r 0.2 m, ~0.5 m/s) walking in a geometry world, the beam model's "
        "'unexpected objects' (default: 0)",
    )
    robot.add_argument(
        "--wheel-noise",
        type=_noise,
        default=WheelNoise(),
        metavar="A1,A2,A3,A4",
        help="wheel speed noise std = a1|u_l|+a2|u_r| (left), a3|u_l|+a4|u_r| (right); default 0,0,0,0 (exact)",
    )
    p.add_argument(
        "--faults",
        type=_faults,
        metavar="SPEC",
        help="damage DYNAMIXEL replies on purpose, e.g. drop=10,corrupt=7,truncate=13,garbage=5[,garbage_bytes=8]: "
        "every Nth reply dropped / CRC flipped / cut short / preceded by random bytes; and scheduled "
        "windows KIND=EVERY[:FOR] s, KIND one of lidar_stall, lidar_corrupt, unplug, reboot, bus_off, "
        "slow_lidar, time_jump (docs/firmware_sim.md, Faults)",
    )
    p.add_argument(
        "--fault-log",
        type=Path,
        metavar="PATH",
        help="append one JSON line per fault window start and end (t, fault, event, n, device...)",
    )
    from firmware_sim import raw_replay  # --replay-raw DIR: recorded bytes instead of emulation

    raw_replay.add_arguments(p)
    fleet_cli.add_arguments(p)  # --link-dir DIR, --robots N...: a fleet in one world
    ground_truth.add_arguments(p)  # --zenoh-*: the true pose on NS/sim/ground_truth
    return p


def config_from_args(args: argparse.Namespace) -> EmulatorConfig:
    return EmulatorConfig(
        model=args.model,
        seed=args.seed,
        start_pose=args.start_pose,
        wheel_noise=args.wheel_noise,
        opencr_link=args.opencr_link,
        motors_link=args.motors_link,
        lidar_link=args.lidar_link,
        lidar=args.lidar,
        lidar_noise=args.lidar_noise,
        lidar_autostart=args.lidar_autostart,
        can=args.can,
        faults=args.faults,
        fault_log=args.fault_log,
        world=args.map if args.map else args.world,
        moving_obstacles=args.moving_obstacles,
    )


def _has_device(config: EmulatorConfig) -> bool:
    return any(
        getattr(config, name) is not None
        for name in ("opencr_link", "motors_link", "lidar_link", "can")
    )


def _install_stop(loop: asyncio.AbstractEventLoop) -> asyncio.Event:
    """SIGINT/SIGTERM set the returned event; a second signal exits at once."""
    stop = asyncio.Event()
    signals = 0

    def on_signal() -> None:
        nonlocal signals
        signals += 1
        if signals > 1:
            os._exit(130)  # second Ctrl-C: no more waiting
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    return stop


async def _serve(
    stop: asyncio.Event,
    args: argparse.Namespace | None,
    truths: Sequence[tuple[str, Callable[[], tuple[float, float, float, float]]]],
) -> None:
    """Wait for a signal, publishing each (namespace, ground_truth) when Zenoh is asked for."""
    if args is None or not ground_truth.wanted(args):
        await stop.wait()
        return
    with zenoh.open(ground_truth.zenoh_config(args)) as session:
        tasks = [
            asyncio.create_task(ground_truth.publish_ground_truth(session, ns, truth))
            for ns, truth in truths
        ]
        for ns, _ in truths:
            print(f"firmware_sim: true pose on {ns}/sim/ground_truth", flush=True)
        await stop.wait()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task


def _print_links(emu: EmulatedRobot, prefix: str = "") -> None:
    for name, path in emu.links().items():
        print(f"firmware_sim: {prefix}{name} on {path} -> {os.path.realpath(path)}", flush=True)
    if "can" in emu.devices:
        print(f"firmware_sim: {prefix}can on {emu.devices['can'].spec}", flush=True)


async def _run(config: EmulatorConfig, args: argparse.Namespace | None = None) -> None:
    loop = asyncio.get_running_loop()
    stop = _install_stop(loop)
    try:
        async with EmulatedRobot(config) as emu:
            x, y, yaw = config.start_pose
            print(
                f"firmware_sim: {emu.model.name} at ({x:.3f}, {y:.3f}, {yaw:.3f}), seed {config.seed}",
                flush=True,
            )
            _print_links(emu)
            print("firmware_sim: ready (Ctrl-C to stop)", flush=True)
            namespace = args.namespace if args is not None else "tb3"
            await _serve(stop, args, [(namespace, emu.ground_truth)])
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("firmware_sim: stopped, links removed", flush=True)


async def _run_fleet(fleet: EmulatedFleet, args: argparse.Namespace) -> None:
    loop = asyncio.get_running_loop()
    stop = _install_stop(loop)
    try:
        async with fleet:
            print(
                f"firmware_sim: fleet of {len(fleet.names)} in {fleet.world.name}, "
                f"seed {fleet.config.seed}, links in {fleet.config.link_dir}",
                flush=True,
            )
            for name, emu in fleet.robots.items():
                x, y, yaw = fleet.start_poses[name]
                print(
                    f"firmware_sim: {name} {emu.model.name} at ({x:.3f}, {y:.3f}, {yaw:.3f})",
                    flush=True,
                )
                _print_links(emu, f"{name} ")
            print("firmware_sim: ready (Ctrl-C to stop)", flush=True)
            await _serve(stop, args, [(n, e.ground_truth) for n, e in fleet.robots.items()])
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
    print("firmware_sim: stopped, links removed", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    fleet_cli.check_arguments(parser, args)
    if args.replay_raw is not None:
        from firmware_sim import raw_replay

        return raw_replay.main(args)
    if args.moving_obstacles < 0:
        parser.error("--moving-obstacles takes a count >= 0")
    if args.map and args.world != EmulatorConfig.world:
        parser.error("give the world either as --world or as --map, not both")
    config = config_from_args(args)
    if fleet_cli.wanted(args):
        return _main_fleet(parser, args, config)
    if not _has_device(config):
        parser.error("give at least one device link, e.g. --opencr-link /tmp/tb3/opencr")
    try:
        asyncio.run(_run(config, args))
    except OSError as exc:
        print(f"firmware_sim: {exc}", file=sys.stderr)
        return 1
    return 0


def _main_fleet(
    parser: argparse.ArgumentParser, args: argparse.Namespace, config: EmulatorConfig
) -> int:
    try:
        fleet = EmulatedFleet(fleet_cli.fleet_config_from_args(args, config))
    except OSError as exc:  # a world file that cannot be read
        print(f"firmware_sim: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # names, models, poses, CAN spec, a malformed world
        parser.error(str(exc))
    try:
        asyncio.run(_run_fleet(fleet, args))
    except OSError as exc:
        print(f"firmware_sim: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
