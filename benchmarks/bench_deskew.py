"""Deskewing on vs off in ``tb3-bridge sim``: the burger spinning in place and driving arcs.

Each run starts ``tb3-bridge sim --drive zenoh --json --record BAG`` (deskewing on) in its own
process and drives it from here over Zenoh (``NS/cmd_vel`` at 10 Hz, loopback only) while
keeping its true pose (``NS/sim/ground_truth``, 25 Hz). Three figures per run, from 10 s on:
"live" is the sim's own summary (every published pose against the emulator's true pose);
"replay on/off" replays that very recording (``bridge.offline.replay``, seed 0) with deskewing
on and off and scores both against the recorded truth — the same scans and odometry, so the
difference is deskewing alone, whatever the machine's load did to the live run. Usage::

    python benchmarks/bench_deskew.py [--duration 40] [--seeds 0] [--drives spin:1.0,arc:0.2:1.5,...]
        [--world data/maps/turtlebot3_world/map.yaml] [--live-off]

``--world data/maps/turtlebot3_world/map.yaml`` lets the emulated lidar sense the map the
bridge localizes on, which removes the map's own 1-8 cm offset from the figures (docs/bridge.md).
``--live-off`` also runs each drive live with ``--deskew off``. The machine is shared: a loaded
CPU delays scans (the live run's dropped scans say so).
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from _machine import command_line, machine_line

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the bridge itself, for the replays
SETTLE_S = 10.0  # as the sim's summary: errors before this are convergence
START_POSE = (-2.0, -0.5, 0.0)  # the sim's default start (firmware_sim.emulator)
DEFAULT_DRIVES = "spin:1.0,spin:2.0,spin:2.8,arc:0.2:1.5"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _command(drive: str) -> tuple[float, float]:
    """(v m/s, w rad/s) of ``spin:W`` or ``arc:V:W``."""
    kind, *values = drive.split(":")
    if kind == "spin" and len(values) == 1:
        return 0.0, float(values[0])
    if kind == "arc" and len(values) == 2:
        return float(values[0]), float(values[1])
    raise ValueError(f"drive {drive!r}: spin:W or arc:V:W")


def run_once(
    drive: str,
    deskew: str,
    duration: float,
    seed: int,
    world: str | None = None,
    record: Path | None = None,
) -> tuple[dict[str, object], np.ndarray]:
    """One sim run, driven with a constant (v, w): its JSON summary and the true poses
    (stamp, x, y, yaw) it published; ``record``: a bag of the run (sim --record)."""
    v, w = _command(drive)
    port = _free_port()
    cmd = [
        sys.executable, "-m", "bridge.cli", "sim", "--drive", "zenoh", "--json",
        "--duration", str(duration), "--seed", str(seed), "--deskew", deskew,
        "--namespace", "bench", "--zenoh-multicast", "off", "--view", "off",
        "--zenoh-listen", f"tcp/127.0.0.1:{port}",
    ]  # fmt: skip
    if world is not None:
        cmd += ["--world", world]
    if record is not None:
        cmd += ["--record", str(record)]
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    done = threading.Event()
    streams: dict[str, list[tuple[float, float, float, float]]] = {"sim/ground_truth": []}
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")

    def drive_robot() -> None:
        session = None
        while session is None and not done.is_set():
            try:
                session = zenoh.open(conf)
            except zenoh.ZError:
                time.sleep(0.2)  # the sim is still starting its router
        if session is None:
            return
        for key, rows in streams.items():
            session.declare_subscriber(f"bench/{key}", functools.partial(_keep, rows))
        pub = session.declare_publisher("bench/cmd_vel")
        payload = json.dumps({"linear": v, "angular": w})
        while not done.is_set():
            pub.put(payload)
            time.sleep(0.1)
        pub.put(json.dumps({"linear": 0.0, "angular": 0.0}))
        session.close()

    driver = threading.Thread(target=drive_robot, daemon=True)
    driver.start()
    try:
        out, err = proc.communicate(timeout=duration + 120)
    finally:
        done.set()
        driver.join(5)
    if proc.returncode != 0:
        raise RuntimeError(f"sim exited {proc.returncode}: {err[-1500:]}")
    for line in reversed(out.splitlines()):
        if line.startswith('{"summary"'):
            summary: dict[str, object] = json.loads(line)["summary"]
            return summary, np.array(streams["sim/ground_truth"], dtype=np.float64)
    raise RuntimeError(f"no summary in the sim's output: {out[-1500:]}")


def _keep(rows: list[tuple[float, float, float, float]], sample: zenoh.Sample) -> None:
    doc = json.loads(sample.payload.to_bytes())
    rows.append((doc["stamp"], doc["x"], doc["y"], doc["yaw"]))


def errors_against_truth(
    stamps: np.ndarray, poses: np.ndarray, truth: np.ndarray, skip_s: float = SETTLE_S
) -> tuple[float, float, float]:
    """(position RMS m, heading RMS rad, mean signed heading error rad) of poses (N, 3) at
    stamps (N,) against the truth rows (stamp, x, y, yaw) interpolated there, from skip_s on."""
    truth = truth[np.argsort(truth[:, 0])]
    keep = (stamps >= truth[0, 0] + skip_s) & (stamps <= truth[-1, 0])
    t, p = stamps[keep], poses[keep]
    tx = np.interp(t, truth[:, 0], truth[:, 1])
    ty = np.interp(t, truth[:, 0], truth[:, 2])
    tyaw = np.interp(t, truth[:, 0], np.unwrap(truth[:, 3]))
    dyaw = np.angle(np.exp(1j * (p[:, 2] - tyaw)))
    pos = np.hypot(p[:, 0] - tx, p[:, 1] - ty)
    return (
        float(np.sqrt(np.mean(pos**2))),
        float(np.sqrt(np.mean(dyaw**2))),
        float(np.mean(dyaw)),
    )


def replay_errors(bag: Path, truth: np.ndarray, deskew: bool) -> tuple[float, float, float]:
    """Replay the recording (seed 0, from the sim's start pose) and score it against the truth."""
    from bridge.logs.readers import read_log
    from bridge.offline.replay import ReplayOptions, replay_log
    from estimator.maps import builtin_map_path, load_map

    log = read_log(bag)
    opts = ReplayOptions(initial_pose=START_POSE, seed=0, deskew=deskew)
    r = replay_log(log, load_map(builtin_map_path()), opts)
    return errors_against_truth(r.track.stamps, r.track.poses, truth)


def offline_run(
    drive: str,
    duration: float,
    seed: int,
    deskew: bool,
    world_name: str | None = None,
    mcl: dict[str, object] | None = None,
) -> tuple[float, float, float]:
    """The same scenario in simulated time, free of the machine's load: a SimRobot with the
    sim's wheel slip on the TurtleBot3 World geometry, an LDS-01 whose reading k is cast at
    its own time into beam 359 - k (σ 1 cm, 2 % lost), encoder odometry at 20 Hz, and the
    service's own path (OdometryHistory, revolution_motion, the Localizer with the "auto" ray
    caster and the default [mcl]). (position RMS m, heading RMS rad, mean heading error rad)."""
    from bridge.config import SimSettings
    from bridge.service.localizer import Localizer, OdometryHistory, revolution_motion
    from drivers.samples import OdometrySample
    from drivers.tb3_models import MODELS
    from estimator.maps import builtin_map_path, load_map
    from estimator.mcl import MCLConfig
    from estimator.raycast import make_ray_caster
    from firmware_sim.robot import SimRobot, WheelNoise, integrate_arc
    from firmware_sim.world import load_world

    v, w = _command(drive)
    model, world, grid = (
        MODELS["burger"],
        load_world(world_name or "turtlebot3_world"),
        load_map(builtin_map_path()),
    )
    rng = np.random.default_rng(seed)
    clock = [1.0e9]
    robot = SimRobot(
        model,
        START_POSE,
        WheelNoise(*SimSettings().wheel_noise),
        np.random.default_rng(seed + 1),
        clock=lambda: clock[0],
    )
    robot.set_body_velocity(v, w, now=clock[0])
    laser = model.laser_pose if hasattr(model, "laser_pose") else (model.lidar_offset_x_m, 0.0, 0.0)
    loc = Localizer(
        grid,
        laser_pose=laser,
        range_min=0.12,
        range_max=3.5,
        config=MCLConfig(**{"seed": 0, **(mcl or {})}),  # type: ignore[arg-type]
        caster=make_ray_caster(grid, 3.5, "auto"),
    )
    loc.initialize_pose(START_POSE)
    history, odom, t_odom = OdometryHistory(), (0.0, 0.0, 0.0), clock[0]
    history.add(OdometrySample(t_odom, *odom, v, w))
    dt, angles = 0.2 / 360, np.arange(360) * (2 * math.pi / 360)
    rows: list[tuple[float, float, float, float]] = []
    truth: list[tuple[float, ...]] = []  # SimRobot keeps 10 s of history: taken as it goes
    for i in range(round(duration / 0.2)):
        t0 = clock[0] + 0.2 * i
        times = t0 + np.arange(360) * dt
        robot.advance(times[-1])
        poses = np.array([robot.pose_at(float(t)) for t in times])
        ox = poses[:, 0] + np.cos(poses[:, 2]) * laser[0]
        oy = poses[:, 1] + np.sin(poses[:, 2]) * laser[0]
        beams = 359 - np.arange(360)
        z = world.raycast(ox, oy, poses[:, 2] + angles[beams], 3.5)
        z = z + 0.01 * rng.standard_normal(360)
        z[~np.isfinite(z) | (z > 3.5) | (z < 0.12) | (rng.random(360) < 0.02)] = 0.0
        ranges = np.zeros(360, dtype=np.float32)
        ranges[beams] = z
        while t_odom + 0.05 <= times[-1]:  # the 20 Hz encoder odometry read so far
            t_odom += 0.05
            odom = integrate_arc(odom, v, w, 0.05)
            history.add(OdometrySample(t_odom, *odom, v, w))
        mid = 0.5 * (t0 + times[-1])
        motion = revolution_motion(history, t0, times[-1], dt, 360, 359, mid) if deskew else None
        r = loc.scan_update(mid, history.at(mid) or odom, ranges, angles, motion=motion)
        rows.append((mid, r.x, r.y, r.yaw))
        truth.extend((float(t), *robot.pose_at(float(t))) for t in times[::20])
    est = np.array(rows)
    return errors_against_truth(est[:, 0], est[:, 1:], np.array(truth))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=40.0, help="s per run (default 40)")
    ap.add_argument("--seeds", default="0", help="comma-separated sim seeds (default 0)")
    ap.add_argument("--drives", default=DEFAULT_DRIVES, help=f"default {DEFAULT_DRIVES}")
    ap.add_argument(
        "--world",
        help="what the emulated lidar senses (sim --world; default: the TurtleBot3 World geometry)",
    )
    ap.add_argument(
        "--live-off", action="store_true", help="also run the sim live with --deskew off"
    )
    ap.add_argument(
        "--offline",
        action="store_true",
        help="only the simulated-time runs (offline_run): no sim process, no load effects",
    )
    args = ap.parse_args()
    if args.offline:
        return offline_table(args)
    print(machine_line(python=True, numpy=True, load=True))
    print(command_line())
    print(
        "errors from 10 s on, cm / ° RMS; live = the sim's own summary, replay = the recording "
        "of that run replayed (seed 0) with deskew on / off against the recorded truth"
    )
    print(
        f"{'drive':<12} {'seed':>4} {'live on':>13} {'replay on':>13} {'replay off':>13} "
        f"{'bias on/off °':>14} {'dropped':>7}" + (f" {'live off':>13}" if args.live_off else "")
    )
    with tempfile.TemporaryDirectory(prefix="bench-deskew-") as tmp:
        for drive in args.drives.split(","):
            for seed in (int(x) for x in args.seeds.split(",")):
                bag = Path(tmp) / f"{drive.replace(':', '_')}-{seed}"
                live, truth = run_once(drive, "on", args.duration, seed, args.world, bag)
                on = replay_errors(bag, truth, True)
                off = replay_errors(bag, truth, False)
                row = (
                    f"{drive:<12} {seed:>4} {_cell(live['rms_position_error_m'], live['rms_yaw_error_rad']):>13} "
                    f"{_cell(on[0], on[1]):>13} {_cell(off[0], off[1]):>13} "
                    f"{math.degrees(on[2]):>+6.2f}/{math.degrees(off[2]):>+6.2f} {live['scans_dropped']:>7}"
                )
                if args.live_off:
                    live_off, _ = run_once(drive, "off", args.duration, seed, args.world, None)
                    row += f" {_cell(live_off['rms_position_error_m'], live_off['rms_yaw_error_rad']):>13}"
                print(row, flush=True)
    print(f"load after: {machine_line(load=True).rsplit(', ', 1)[-1]}")


def offline_table(args: argparse.Namespace) -> None:
    print(machine_line(python=True, numpy=True))
    print(command_line())
    print("simulated time (offline_run); errors from 10 s on, cm / ° RMS, mean heading error °")
    print(f"{'drive':<12} {'seed':>4} {'deskew on':>13} {'deskew off':>13} {'bias on/off °':>14}")
    for drive in args.drives.split(","):
        for seed in (int(x) for x in args.seeds.split(",")):
            on = offline_run(drive, args.duration, seed, True, args.world)
            off = offline_run(drive, args.duration, seed, False, args.world)
            print(
                f"{drive:<12} {seed:>4} {_cell(on[0], on[1]):>13} {_cell(off[0], off[1]):>13} "
                f"{math.degrees(on[2]):>+6.2f}/{math.degrees(off[2]):>+6.2f}",
                flush=True,
            )


def _cell(pos: object, yaw: object) -> str:
    return f"{100 * float(pos):.1f} / {math.degrees(float(yaw)):.2f}"  # type: ignore[arg-type]


if __name__ == "__main__":
    main()
